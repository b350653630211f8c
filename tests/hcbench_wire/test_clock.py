"""The one clock: aware UTC, as the database columns and the wire payloads expect."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta

from hcbench_wire.clock import utcnow


def test_utcnow_is_aware_utc_and_now() -> None:
    before = datetime.now(UTC)
    now = utcnow()
    after = datetime.now(UTC)
    assert now.tzinfo is UTC and now.utcoffset() == timedelta(0)
    assert before <= now <= after


def test_utcnow_keeps_microseconds() -> None:
    # Two readings a few microseconds apart differ: the clock is not truncated to seconds.
    readings = {utcnow() for _ in range(1000)}
    assert len(readings) > 1
