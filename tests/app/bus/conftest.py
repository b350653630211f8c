"""Fixtures of the bus tests."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from typing import Any

import pytest

from app.bus import subscriber


@pytest.fixture
def slow_database(monkeypatch: pytest.MonkeyPatch) -> Iterator[threading.Event]:
    """The writer's database calls wait until the returned event is set (a stalled disk)."""
    gate = threading.Event()
    store = subscriber.store_incoming

    def stalled_store(*args: Any, **kwargs: Any) -> Any:
        gate.wait(timeout=60)
        return store(*args, **kwargs)

    monkeypatch.setattr(subscriber, "store_incoming", stalled_store)
    yield gate
    gate.set()
