"""Server-sent event streams: framing, a bounded queue per browser, heartbeats, thinning.

Two kinds of stream share this machinery:

- :func:`event_stream` (the dashboards) sends a snapshot, or replays from the :class:`EventLog`
  what a browser reconnecting with ``Last-Event-ID`` missed, then forwards every event it
  wants; telemetry is thinned per robot to what a screen can draw (at most 10 updates a
  second), always ending on the newest position.
- :func:`state_stream` (the tablet) sends a freshly computed state on connect and again after
  each burst of events: the page redraws from the state, it never applies events itself.

Both subscribe before they read the snapshot or state, so that nothing published in between
is lost, and both unsubscribe when the browser goes away.
"""

from __future__ import annotations

import asyncio
import json
import re
import time
from collections.abc import AsyncIterator, Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

from fastapi import Request
from fastapi.responses import StreamingResponse
from sqlmodel import Session
from starlette.concurrency import run_in_threadpool

from app.events import TELEMETRY_TYPE, Event, EventLog, LocalEventHub, is_safe_field

SSE_HEADERS = {"Cache-Control": "no-store", "X-Accel-Buffering": "no"}
RETRY = "retry: 2000\n\n"  # how long a browser waits before it reconnects (ms)
KEEP_ALIVE = ": keep-alive\n\n"  # a comment line: proxies do not close an idle stream
HEARTBEAT_S = 15.0
TELEMETRY_MIN_INTERVAL_S = 0.1
QUEUE_SIZE = 5000

Wants = Callable[[Event], bool]
UNSAFE_CHARACTERS = re.compile(r"[^A-Za-z0-9_.:-]")


def sse_field(value: str) -> str:
    """``value`` with every character outside the safe set replaced by ``_``.

    The hub already refuses such event types and ids; this makes the framing safe on its own:
    a CR or LF in a field can never start a line (a forged frame) of its own.
    """
    if is_safe_field(value):
        return value
    return UNSAFE_CHARACTERS.sub("_", value)[:64] or "_"


def sse_message(event: str, data: Any, *, event_id: str | None = None) -> str:
    """One server-sent event in wire format; ``data`` is JSON on one line."""
    head = f"id: {sse_field(event_id)}\n" if event_id else ""
    # json.dumps escapes every control character and non-ASCII one: never a line break.
    return f"{head}event: {sse_field(event)}\ndata: {json.dumps(data, default=str)}\n\n"


def event_message(event: Event) -> str:
    return sse_message(event.type, event.to_dict(), event_id=event.id)


def sse_response(stream: AsyncIterator[str], *, request_db: Session) -> StreamingResponse:
    """The streaming response, after handing the request's database connection back.

    A stream stays open for hours, and the session that authenticated the request and found
    its study would hold a pooled connection all that time: a few open pages would exhaust
    the pool. Snapshots and states open their own short sessions.
    """
    request_db.close()
    return StreamingResponse(stream, media_type="text/event-stream", headers=SSE_HEADERS)


@dataclass(frozen=True)
class StreamScope:
    """The events of one study, or of one of its visits (and the study-wide ones)."""

    study: str
    session_id: int | None = None

    def wants(self, event: Event) -> bool:
        if event.study != self.study:
            return False
        return self.session_id is None or event.session_id in (None, self.session_id)


class BoundedQueue:
    """Events waiting for one browser; one that falls too far behind is marked overflowed."""

    def __init__(self, size: int = QUEUE_SIZE) -> None:
        self._items: asyncio.Queue[Event] = asyncio.Queue(maxsize=size)
        self.overflowed = False

    def offer(self, event: Event) -> None:
        if self._items.full():
            self.overflowed = True
            return
        self._items.put_nowait(event)

    async def next(self, timeout: float) -> Event | None:
        """The next event, or None when none came within ``timeout`` seconds."""
        try:
            return await asyncio.wait_for(self._items.get(), timeout=timeout)
        except TimeoutError:
            return None

    def clear(self) -> None:
        while not self._items.empty():
            self._items.get_nowait()
        self.overflowed = False


@contextmanager
def subscribed(hub: LocalEventHub, wants: Wants, queue: BoundedQueue) -> Iterator[None]:
    """Feed the hub's wanted events into ``queue`` while the block runs.

    Listeners run on the publisher's thread (a Zenoh thread, a request's worker thread): they
    only hand the event to this event loop, which owns the queue.
    """
    loop = asyncio.get_running_loop()

    def listener(event: Event) -> None:
        if wants(event):
            loop.call_soon_threadsafe(queue.offer, event)

    unsubscribe = hub.subscribe(listener)
    try:
        yield
    finally:
        unsubscribe()


class TelemetryThinner:
    """Keeps at most one telemetry event per robot per interval, holding back the newest."""

    def __init__(self, interval_s: float) -> None:
        self.interval_s = interval_s
        self.last_sent: dict[str, float] = {}
        self.pending: dict[str, Event] = {}

    @staticmethod
    def _robot(event: Event) -> str:
        return str(event.data.get("robot_id", ""))

    def offer(self, event: Event, now: float) -> Event | None:
        """The event if it may go now; otherwise None, and it waits as the newest position."""
        robot = self._robot(event)
        if now - self.last_sent.get(robot, -1e9) >= self.interval_s:
            self.last_sent[robot] = now
            self.pending.pop(robot, None)
            return event
        self.pending[robot] = event
        return None

    def due(self, now: float) -> list[Event]:
        """The held-back positions whose interval has passed."""
        ready = [
            robot
            for robot in self.pending
            if now - self.last_sent.get(robot, -1e9) >= self.interval_s
        ]
        out = []
        for robot in ready:
            out.append(self.pending.pop(robot))
            self.last_sent[robot] = now
        return out

    def next_deadline(self, now: float) -> float | None:
        """Seconds until a held-back position is due, or None when none waits."""
        if not self.pending:
            return None
        return min(self.last_sent.get(r, now) + self.interval_s for r in self.pending) - now


async def event_stream(
    request: Request,
    *,
    hub: LocalEventHub,
    log: EventLog,
    wants: Wants,
    snapshot: Callable[[], dict[str, Any]],
    last_event_id: str | None,
) -> AsyncIterator[str]:
    """Snapshot (or replay since Last-Event-ID), then the live events ``wants`` accepts."""
    queue = BoundedQueue()
    thinner = TelemetryThinner(TELEMETRY_MIN_INTERVAL_S)
    with subscribed(hub, wants, queue):
        yield RETRY
        missed = log.since(last_event_id) if last_event_id else None
        if missed is None:
            yield sse_message("snapshot", await run_in_threadpool(snapshot))
        else:
            for event in missed:
                if wants(event):
                    yield event_message(event)
        while not await request.is_disconnected():
            if queue.overflowed:
                # This browser fell behind: start it again from a fresh snapshot.
                queue.clear()
                yield sse_message("snapshot", await run_in_threadpool(snapshot))
            now = time.monotonic()
            for event in thinner.due(now):
                yield event_message(event)
            deadline = thinner.next_deadline(now)
            received = await queue.next(HEARTBEAT_S if deadline is None else max(deadline, 0.0))
            if received is None:
                if deadline is None:
                    yield KEEP_ALIVE
                continue
            if received.type == TELEMETRY_TYPE:
                received = thinner.offer(received, time.monotonic())
                if received is None:
                    continue
            yield event_message(received)


async def state_stream(
    request: Request,
    *,
    hub: LocalEventHub,
    wants: Wants,
    state: Callable[[], dict[str, Any]],
) -> AsyncIterator[str]:
    """A ``state`` event on connect, and a fresh one after each burst of wanted events."""
    queue = BoundedQueue()
    with subscribed(hub, wants, queue):
        yield RETRY
        yield sse_message("state", await run_in_threadpool(state))
        while not await request.is_disconnected():
            if await queue.next(HEARTBEAT_S) is None:
                yield KEEP_ALIVE
                continue
            queue.clear()  # the events of a burst (or an overflow) need one fresh state
            yield sse_message("state", await run_in_threadpool(state))
