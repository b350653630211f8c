"""The collector settings `hcbench serve` makes at start-up (app/heap.py)."""

from __future__ import annotations

import gc
import weakref
from collections.abc import Iterator
from pathlib import Path

import pytest

from app import heap
from app.cli import _warm_up
from app.config import Settings


@pytest.fixture
def collector_thresholds() -> Iterator[None]:
    saved = gc.get_threshold()
    yield
    gc.set_threshold(*saved)


class Node:
    """A container the collector tracks, able to sit in a reference cycle."""

    def __init__(self) -> None:
        self.other: Node | None = None


def test_tuning_raises_the_young_threshold_and_keeps_the_older_ratios(
    collector_thresholds: None,
) -> None:
    gc.set_threshold(700, 10, 10)  # CPython's defaults
    heap.tune_collector()
    assert gc.get_threshold() == (heap.YOUNG_GENERATION_THRESHOLD, 10, 10)


def test_freezing_hides_what_is_alive_and_still_collects_later_cycles() -> None:
    alive = Node()
    frozen = heap.freeze_startup_heap()
    assert frozen == gc.get_freeze_count() > 0
    # Alive at the freeze: out of the collector's sight (its walks no longer visit it).
    assert not any(obj is alive for obj in gc.get_objects())
    # A cycle made afterwards is garbage the collector still finds and frees.
    a, b = Node(), Node()
    a.other, b.other = b, a
    gone = weakref.ref(a)
    assert any(obj is a for obj in gc.get_objects())
    del a, b
    gc.collect()
    assert gone() is None
    # Objects without cycles are freed by their reference counts, frozen or not.
    plain = weakref.ref(alive)
    del alive
    assert plain() is None


def test_the_warm_up_freezes_the_heap_after_importing_the_statistics_stack(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    import sys

    seen: list[bool] = []
    # What the warm-up must have imported by the time it freezes.
    monkeypatch.setattr(
        heap, "freeze_startup_heap", lambda: seen.append("analysis.html_report" in sys.modules)
    )
    settings = Settings(
        _env_file=None,
        environment="test",
        database_url=f"sqlite:///{tmp_path / 'unused.sqlite3'}",
        secret_key="w" * 48,
        data_dir=tmp_path,
        warm_results_views=0,
    )
    _warm_up(settings)
    assert seen == [True]
