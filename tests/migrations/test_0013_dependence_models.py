"""Migration 0013: studies.kind (existing studies are 'participants') and dependence_models."""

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
MODELS = sa.table(
    "dependence_models",
    *(sa.column(n) for n in ("id", "benchmark_id", "name", "version", "measure")),
    *(sa.column(n) for n in ("artefact", "training_sha256")),
    sa.column("skill", sa.JSON),
    sa.column("created_at", UTCDateTime),
)


def _model(model_id: int, version: int) -> dict[str, object]:
    return dict(
        id=model_id,
        benchmark_id=1,
        name="m",
        version=version,
        measure="warmth_norm",
        artefact='{"factor": "warmth_norm"}',
        training_sha256="0" * 64,
        skill={"mixed": {}},
        created_at=WHEN,
    )


def test_0013_adds_study_kind_and_dependence_models_and_downgrade_drops_them(
    empty_database_url: str,
) -> None:
    upgrade_database(empty_database_url, "0012")
    engine = make_engine(empty_database_url)
    try:
        with engine.begin() as connection:
            connection.execute(
                STUDIES.insert().values(
                    id=1,
                    slug="lab-a",
                    name="lab-a",
                    description="",
                    target_participants=20,
                    version=1,
                    protocol={},
                    created_at=WHEN,
                )
            )
            connection.execute(
                BENCHMARKS.insert().values(
                    id=1, slug="b", name="B", description="", conditions=["SNL"], created_at=WHEN
                )
            )
        upgrade_database(empty_database_url, "0013")
        with engine.connect() as connection:
            kind = connection.execute(sa.text("SELECT kind FROM studies WHERE id = 1")).scalar()
        assert kind == "participants"  # every study before 0013 had participants
        with engine.begin() as connection:
            connection.execute(MODELS.insert().values(**_model(1, 1)))
            connection.execute(MODELS.insert().values(**_model(2, 2)))
        # One version number per benchmark, measure and name.
        with pytest.raises(sa.exc.IntegrityError), engine.begin() as connection:
            connection.execute(MODELS.insert().values(**_model(3, 2)))
        # Deleting the benchmark removes its models.
        with engine.begin() as connection:
            connection.execute(sa.delete(BENCHMARKS))
        with engine.connect() as connection:
            assert connection.execute(sa.select(sa.func.count()).select_from(MODELS)).scalar() == 0

        downgrade_database(empty_database_url, "0012")
        inspector = sa.inspect(engine)
        assert "dependence_models" not in inspector.get_table_names()
        assert "kind" not in {c["name"] for c in inspector.get_columns("studies")}
    finally:
        engine.dispose()
