"""The one clock: timezone-aware UTC timestamps, for the wire payloads and the database alike."""

from __future__ import annotations

from datetime import UTC, datetime


def utcnow() -> datetime:
    """Now, timezone-aware in UTC, with microseconds (never a naive datetime)."""
    return datetime.now(UTC)
