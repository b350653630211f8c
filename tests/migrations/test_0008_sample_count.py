"""Migration 0008: the speed-sample count of existing robot summaries is backfilled from JSON."""

from __future__ import annotations

from datetime import UTC, datetime

import sqlalchemy as sa

from app.db import downgrade_database, make_engine, upgrade_database
from app.models.base import UTCDateTime

# The robot_summaries columns as revision 0007 has them (no sample count yet).
JSON_COLUMNS = ("people", "near_speed_samples_mps", "disagreements")
SUMMARIES_0007 = sa.table(
    "robot_summaries",
    *(sa.column(name, sa.JSON) for name in JSON_COLUMNS),
    *(sa.column(name, UTCDateTime) for name in ("received_at", "started_at", "ended_at")),
    *(
        sa.column(name)
        for name in (
            "message_id",
            "robot_id",
            "status",
            "duration_s",
            "path_length_m",
            "collisions",
            "v_max_mps",
            "has_trajectory",
            "payload_sha256",
            "raw_payload",
        )
    ),
)

# message id -> the near_speed_samples_mps stored (None: a JSON null), and the count expected.
STORED: dict[str, tuple[list[float] | None, int]] = {
    "00000000-0000-4000-8000-000000000001": ([], 0),
    "00000000-0000-4000-8000-000000000002": ([0.1, 0.2, 0.3], 3),
    "00000000-0000-4000-8000-000000000003": ([0.25] * 12_345, 12_345),
    "00000000-0000-4000-8000-000000000004": (None, 0),
}


def stored_counts(engine: sa.Engine) -> dict[str, int]:
    with engine.connect() as connection:
        rows = connection.execute(
            sa.text("SELECT message_id, near_speed_sample_count FROM robot_summaries")
        )
        return {message_id: count for message_id, count in rows}


def test_0008_counts_the_samples_of_existing_summaries(empty_database_url: str) -> None:
    upgrade_database(empty_database_url, "0007")
    engine = make_engine(empty_database_url)
    try:
        when = datetime(2026, 12, 1, 10, 0, tzinfo=UTC)
        with engine.begin() as connection:
            for message_id, (samples, _) in STORED.items():
                connection.execute(
                    SUMMARIES_0007.insert().values(
                        message_id=message_id,
                        robot_id="robot-1",
                        received_at=when,
                        status="unassigned",
                        started_at=when,
                        ended_at=when,
                        duration_s=1.0,
                        path_length_m=1.0,
                        collisions=0,
                        v_max_mps=0.3,
                        people=[],
                        near_speed_samples_mps=samples,
                        has_trajectory=False,
                        disagreements=[],
                        payload_sha256="0" * 64,
                        raw_payload="{}",
                    )
                )

        upgrade_database(empty_database_url, "0008")
        assert stored_counts(engine) == {m: count for m, (_, count) in STORED.items()}

        downgrade_database(empty_database_url, "0007")
        columns = {c["name"] for c in sa.inspect(engine).get_columns("robot_summaries")}
        assert "near_speed_sample_count" not in columns and "near_speed_samples_mps" in columns
    finally:
        engine.dispose()
