"""Server-sent event streams: scoping, thinning, framing, and the two kinds of stream."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator, Callable
from typing import Any

from fastapi.testclient import TestClient
from sqlmodel import Session

from app.events import Event, EventLog, Listener, LocalEventHub
from app.routes import sse
from tests import factories
from tests.support.sse import sse_events

WAIT_S = 5.0  # a stream that should answer at once; the heartbeat would come after 15 s


def event(
    kind: str = "trial.running", study: str = "s", session_id: int | None = 1, **data: Any
) -> Event:
    # With an origin already set, the hub forwards this very object (it stamps only unset ones).
    return Event(type=kind, study=study, session_id=session_id, data=data, origin="test")


class Connected:
    """Stands in for the request: the browser stays until the test closes the stream."""

    async def is_disconnected(self) -> bool:
        return False


class CountingHub(LocalEventHub):
    """A hub that knows how many listeners are subscribed."""

    def __init__(self) -> None:
        super().__init__()
        self.listeners = 0

    def subscribe(self, listener: Listener) -> Callable[[], None]:
        unsubscribe = super().subscribe(listener)
        self.listeners += 1

        def counted() -> None:
            self.listeners -= 1
            unsubscribe()

        return counted


async def next_message(stream: AsyncIterator[str]) -> str:
    return await asyncio.wait_for(anext(stream), timeout=WAIT_S)


def test_scope_filters_by_study_and_session() -> None:
    study_scope, session_scope = sse.StreamScope("s"), sse.StreamScope("s", 1)
    assert study_scope.wants(event(session_id=2))
    assert not study_scope.wants(event(study="other"))
    assert session_scope.wants(event(session_id=1))
    assert session_scope.wants(event(session_id=None))  # study-wide news, e.g. a robot status
    assert not session_scope.wants(event(session_id=2))


def test_thinner_sends_at_most_one_per_interval_and_ends_on_the_newest() -> None:
    thinner = sse.TelemetryThinner(0.1)
    updates = [event("robot.telemetry", robot_id="r1", x=i) for i in range(5)]
    assert thinner.offer(updates[0], now=0.00) is updates[0]
    for i, t in ((1, 0.02), (2, 0.04), (3, 0.06)):
        assert thinner.offer(updates[i], now=t) is None
    assert thinner.next_deadline(0.06) == 0.1 - 0.06
    assert thinner.due(0.08) == []
    assert thinner.due(0.10) == [updates[3]]  # the newest held-back position, not an old one
    other = event("robot.telemetry", robot_id="r2")
    assert thinner.offer(other, now=0.11) is other  # robots are thinned independently
    assert thinner.offer(updates[4], now=0.15) is None
    assert thinner.due(0.21) == [updates[4]]


def test_sse_wire_format() -> None:
    assert (
        sse.sse_message("state", {"a": 1}, event_id="42")
        == 'id: 42\nevent: state\ndata: {"a": 1}\n\n'
    )


def test_bounded_queue_marks_a_browser_that_fell_behind() -> None:
    async def scenario() -> None:
        queue = sse.BoundedQueue(size=2)
        first = event()
        for _ in range(3):
            queue.offer(first)
        assert queue.overflowed
        queue.clear()
        assert not queue.overflowed
        assert await queue.next(timeout=0) is None  # cleared: nothing waits

    asyncio.run(scenario())


def test_state_stream_sends_one_fresh_state_per_burst_and_unsubscribes() -> None:
    async def scenario() -> None:
        hub = CountingHub()
        computed: list[int] = []

        def state() -> dict[str, Any]:
            computed.append(len(computed) + 1)
            return {"n": computed[-1]}

        stream = sse.state_stream(
            Connected(),  # type: ignore[arg-type]
            hub=hub,
            wants=lambda e: e.session_id == 1,
            state=state,
        )
        assert await next_message(stream) == sse.RETRY
        assert await next_message(stream) == sse.sse_message("state", {"n": 1})
        assert hub.listeners == 1  # subscribed before the first state was read
        for _ in range(3):  # a burst, all queued before the stream wakes up
            hub.publish(event(session_id=1))
        hub.publish(event(session_id=2))  # another visit's: not wanted
        assert await next_message(stream) == sse.sse_message("state", {"n": 2})
        hub.publish(event(session_id=1))
        # n == 3: the burst cost one state and the unwanted event none.
        assert await next_message(stream) == sse.sse_message("state", {"n": 3})
        await stream.aclose()
        assert hub.listeners == 0

    asyncio.run(scenario())


def test_event_stream_snapshot_live_then_replay_after_last_event_id() -> None:
    async def scenario() -> None:
        hub, log = CountingHub(), EventLog()
        hub.subscribe(log.append)
        scope = sse.StreamScope("s", 1)

        def open_stream(last_event_id: str | None) -> AsyncIterator[str]:
            return sse.event_stream(
                Connected(),  # type: ignore[arg-type]
                hub=hub,
                log=log,
                wants=scope.wants,
                snapshot=lambda: {"snapshot": True},
                last_event_id=last_event_id,
            )

        stream = open_stream(None)
        assert await next_message(stream) == sse.RETRY
        assert await next_message(stream) == sse.sse_message("snapshot", {"snapshot": True})
        first, elsewhere, second = event(), event(session_id=2), event("trial.completed")
        for published in (first, elsewhere, second):
            hub.publish(published)
        assert await next_message(stream) == sse.event_message(first)
        assert await next_message(stream) == sse.event_message(second)  # not the other visit's
        await stream.aclose()

        resumed = open_stream(first.id)
        assert await next_message(resumed) == sse.RETRY
        assert await next_message(resumed) == sse.event_message(second)  # no snapshot
        await resumed.aclose()
        assert hub.listeners == 1  # only the log is left

    asyncio.run(scenario())


def test_an_open_stream_holds_no_database_connection(
    client: TestClient, db: Session, viewer_headers: dict[str, str]
) -> None:
    study = factories.make_study(db, slug="live")
    visit = factories.started_visit(db, study)
    engine = client.app.state.engine  # type: ignore[attr-defined]
    url = f"/api/studies/live/sessions/{visit.id}/events"
    with client.stream("GET", url, headers=viewer_headers) as response:
        assert response.headers["content-type"].startswith("text/event-stream")
        _id, kind, data = next(sse_events(response.iter_lines()))
        assert kind == "snapshot" and data["session"]["id"] == visit.id
        # Open for hours: it must not keep the pooled connection that authenticated it.
        assert engine.pool.checkedout() == 0
