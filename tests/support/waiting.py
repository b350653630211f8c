"""Waiting for a condition, the one way tests wait (never a fixed sleep on a busy machine)."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import TypeVar

T = TypeVar("T")


def wait_until(
    check: Callable[[], T],
    *,
    timeout_s: float = 10.0,
    what: str = "it",
    interval_s: float = 0.02,
) -> T:
    """Poll ``check`` until it returns something truthy and return that; fail after ``timeout_s``.

    ``check`` may raise AssertionError to stop waiting at once (e.g. a server process that
    exited). ``interval_s`` is the pause between polls, for checks that cost a request.
    """
    deadline = time.monotonic() + timeout_s
    while True:
        value = check()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"waited {timeout_s} s for {what}")
        time.sleep(interval_s)
