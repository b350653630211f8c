"""Migration 0012: the benchmark tables, their unique member rule and their cascades."""

from __future__ import annotations

from datetime import UTC, datetime

import pytest
import sqlalchemy as sa

from app.db import downgrade_database, make_engine, upgrade_database
from app.models.base import UTCDateTime

WHEN = datetime(2026, 12, 17, 9, 0, tzinfo=UTC)
STUDIES = sa.table(
    "studies",
    *(sa.column(n) for n in ("id", "slug", "name", "description", "target_participants")),
    sa.column("version"),
    sa.column("protocol", sa.JSON),
    sa.column("created_at", UTCDateTime),
)
BENCHMARKS = sa.table(
    "benchmarks",
    *(sa.column(n) for n in ("id", "slug", "name", "description")),
    sa.column("conditions", sa.JSON),
    sa.column("created_at", UTCDateTime),
)
MEMBERS = sa.table(
    "benchmark_studies",
    *(sa.column(n) for n in ("id", "benchmark_id", "study_id", "replication_of_study_id")),
    sa.column("condition_map", sa.JSON),
    sa.column("added_at", UTCDateTime),
)


def test_0012_creates_the_benchmark_tables_and_downgrade_drops_them(
    empty_database_url: str,
) -> None:
    upgrade_database(empty_database_url, "0011")
    engine = make_engine(empty_database_url)
    try:
        assert "benchmarks" not in sa.inspect(engine).get_table_names()
        with engine.begin() as connection:
            for i, slug in enumerate(("lab-a", "lab-b"), start=1):
                connection.execute(
                    STUDIES.insert().values(
                        id=i,
                        slug=slug,
                        name=slug,
                        description="",
                        target_participants=20,
                        version=1,
                        protocol={},
                        created_at=WHEN,
                    )
                )
        upgrade_database(empty_database_url, "0012")
        with engine.begin() as connection:
            connection.execute(
                BENCHMARKS.insert().values(
                    id=1,
                    slug="bench",
                    name="Bench",
                    description="",
                    conditions=["SNL", "MB"],
                    created_at=WHEN,
                )
            )
            connection.execute(
                MEMBERS.insert().values(
                    id=1,
                    benchmark_id=1,
                    study_id=1,
                    condition_map={"SNL": "SNL", "X": None},
                    added_at=WHEN,
                )
            )
            connection.execute(
                MEMBERS.insert().values(
                    id=2,
                    benchmark_id=1,
                    study_id=2,
                    replication_of_study_id=1,
                    condition_map={},
                    added_at=WHEN,
                )
            )
        # A study is a member of a benchmark once.
        with pytest.raises(sa.exc.IntegrityError), engine.begin() as connection:
            connection.execute(
                MEMBERS.insert().values(
                    id=3, benchmark_id=1, study_id=1, condition_map={}, added_at=WHEN
                )
            )
        with engine.connect() as connection:
            stored = connection.execute(
                sa.select(MEMBERS.c.condition_map).where(MEMBERS.c.id == 1)
            ).scalar_one()
            assert stored == {"SNL": "SNL", "X": None}
        # Deleting the original study removes its membership and clears the replication's link.
        with engine.begin() as connection:
            connection.execute(sa.delete(STUDIES).where(STUDIES.c.id == 1))
        with engine.connect() as connection:
            rows = connection.execute(
                sa.select(MEMBERS.c.id, MEMBERS.c.replication_of_study_id)
            ).all()
        assert [tuple(r) for r in rows] == [(2, None)]
        # Deleting the benchmark removes its members.
        with engine.begin() as connection:
            connection.execute(sa.delete(BENCHMARKS))
        with engine.connect() as connection:
            assert connection.execute(sa.select(sa.func.count()).select_from(MEMBERS)).scalar() == 0

        downgrade_database(empty_database_url, "0011")
        tables = set(sa.inspect(engine).get_table_names())
        assert "benchmarks" not in tables and "benchmark_studies" not in tables
    finally:
        engine.dispose()
