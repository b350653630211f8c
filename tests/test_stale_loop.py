"""The suite's own isolation: a test runs with no event loop left marked running.

Playwright's sync API leaves its loop marked as running in the worker's main thread between
browser tests; tests/conftest.py's ``no_stale_running_loop`` lifts that mark for every
other test. Here a module-scoped fixture leaves such a mark, as a browser test would, and the
tests after it must still be able to start an event loop of their own.
"""

from __future__ import annotations

import asyncio
from collections.abc import Iterator

import pytest


@pytest.fixture(scope="module")
def loop_left_marked_running() -> Iterator[asyncio.AbstractEventLoop]:
    # Set up before any function-scoped fixture, as the session's browser is.
    loop = asyncio.new_event_loop()
    asyncio._set_running_loop(loop)
    try:
        yield loop
    finally:
        asyncio._set_running_loop(None)
        loop.close()


async def answer() -> int:
    return 42


def test_asyncio_run_starts_beside_a_stale_mark(loop_left_marked_running) -> None:  # type: ignore[no-untyped-def]
    assert asyncio._get_running_loop() is None
    assert asyncio.run(answer()) == 42


def test_a_second_test_finds_the_mark_lifted_again(loop_left_marked_running) -> None:  # type: ignore[no-untyped-def]
    # The mark was put back after the first test (a browser test next would need it) and is
    # lifted again for this one.
    assert asyncio._get_running_loop() is None
    assert asyncio.run(answer()) == 42
