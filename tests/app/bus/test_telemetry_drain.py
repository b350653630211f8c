"""The relay's thread takes telemetry in batches, and under a backlog lets the event loop run.

A channel stands in for Zenoh's FIFO handler (``recv`` blocks, ``try_recv`` says None when
nothing waits, a closed channel raises ``zenoh.ZError``), so that batch boundaries are chosen
by the test; the relay's own ``_drain`` runs in the test's thread.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Iterator
from typing import Any

import pytest
import zenoh

from app.bus import subscriber
from app.bus.subscriber import (
    TELEMETRY_BATCH_MAX,
    BusCounters,
    LoopHandoff,
    Presence,
    TelemetryRelay,
    TelemetrySample,
)
from app.events import Event
from hcbench_wire.keys import RobotKeys
from tests import factories

QUIET = None
"""In a channel's script: nothing waits at this moment (``try_recv`` gives None)."""


class ScriptedChannel:
    """Samples, with QUIET where the channel is momentarily empty; closed at the end."""

    def __init__(self, script: list[TelemetrySample | None]) -> None:
        self._script: Iterator[TelemetrySample | None] = iter(script)

    def recv(self) -> TelemetrySample:
        for item in self._script:
            if item is not QUIET:
                return item
        raise zenoh.ZError("closed")

    def try_recv(self) -> TelemetrySample | None:
        return next(self._script, QUIET)


def samples(count: int) -> list[TelemetrySample | None]:
    return [
        TelemetrySample(
            f"hcbench/robot/robot-{n % 5}/telemetry",
            zenoh.ZBytes(json.dumps(factories.telemetry_document(n, f"robot-{n % 5}")).encode()),
        )
        for n in range(count)
    ]


@pytest.fixture
def yields(monkeypatch: pytest.MonkeyPatch) -> list[float]:
    """The relay thread's ``time.sleep`` calls (other threads still sleep for real)."""
    calls: list[float] = []
    relay_thread, real_sleep = threading.get_ident(), time.sleep

    def recording_sleep(seconds: float) -> None:
        if threading.get_ident() == relay_thread:
            calls.append(seconds)
        real_sleep(seconds)

    monkeypatch.setattr(subscriber.time, "sleep", recording_sleep)
    return calls


def relay_into(events: list[Event]) -> TelemetryRelay:
    return TelemetryRelay(
        keys=RobotKeys("hcbench"),
        counters=BusCounters(),
        presence=Presence(offline_after_s=10),
        handoff=LoopHandoff(None, events.append),
        dead_letters=lambda letter: None,
        events_per_robot_hz=0.0,
    )


def _seqs(events: list[Event]) -> list[Any]:
    return [event.data["seq"] for event in events]


def test_a_backlog_goes_in_full_batches_each_followed_by_a_turn_for_the_loop(
    yields: list[float],
) -> None:
    events: list[Event] = []
    backlog = 2 * TELEMETRY_BATCH_MAX + 10  # two full batches and a short one

    relay_into(events)._drain(ScriptedChannel(samples(backlog)))

    assert _seqs(events) == list(range(backlog))  # every message, in order
    # After each full batch (a backlog) the interpreter lock is handed over; not after the
    # short one, which emptied the channel.
    assert yields == [0, 0]


def test_a_robot_at_its_pace_is_relayed_message_by_message_without_yielding(
    yields: list[float],
) -> None:
    events: list[Event] = []
    one_at_a_time: list[TelemetrySample | None] = []
    for sample in samples(20):
        one_at_a_time += [sample, QUIET]

    relay_into(events)._drain(ScriptedChannel(one_at_a_time))

    assert _seqs(events) == list(range(20))
    assert yields == []  # recv() waits without the lock anyway: nothing to hand over
