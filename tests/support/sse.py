"""Reading server-sent event streams in tests."""

from __future__ import annotations

import json
from collections.abc import Iterable, Iterator
from typing import Any


def sse_events(lines: Iterable[str]) -> Iterator[tuple[str | None, str, dict[str, Any]]]:
    """(id, event, data) for each event in the lines of a stream; comments are skipped."""
    current: dict[str, str] = {}
    for line in lines:
        if not line:
            if "event" in current:
                yield current.get("id"), current["event"], json.loads(current["data"])
            current = {}
        elif not line.startswith((":", "retry:")):
            key, _, value = line.partition(": ")
            current[key] = value
