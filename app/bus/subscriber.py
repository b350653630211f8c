"""What the server does with messages from robots.

Zenoh calls the callbacks here on its own threads; each one returns within microseconds:

* summaries: :class:`SummaryIngest` copies the payload into :class:`SummaryQueue` (a lane per
  robot, each with a byte budget); :class:`SummaryWriter`, a thread of its own, takes from the
  lanes in turn, validates the messages and stores them many per transaction (halving a batch
  the database refuses), then sends the acks and hands the live events to the event loop;
* telemetry: :class:`TelemetryRelay` validates the (small, size-capped) message, thins it per
  robot and hands the event to the loop through :class:`LoopHandoff`;
* assignment queries: :class:`AssignmentResponder` answers from a small thread pool;
* liveliness tokens: :class:`LivelinessWatch` notes which robots are connected in
  :class:`Presence`, which the writer thread writes to the registry (only valid messages and
  study protocols add robots to it).

Nothing here raises into Zenoh, and the event loop never waits for Zenoh or the database.
"""

from __future__ import annotations

import asyncio
import json
import logging
import threading
import time
from collections import OrderedDict, deque
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass
from datetime import datetime, timedelta
from typing import Any, NamedTuple

import sqlalchemy as sa
import zenoh
from sqlmodel import Session

from app.bus.telemetry_decoder import TelemetryDecoder
from app.db import session_scope
from app.events import TELEMETRY_TYPE, Event
from app.services.robot_summaries import (
    DEAD_LETTER_RAW_BYTES,
    IncomingSummary,
    RejectedMessage,
    SummaryOutcome,
    store_incoming,
)
from app.services.robots import (
    CONNECTED,
    RunningTrial,
    assignment_for,
    expected_robots,
    record_disconnections,
    record_presence,
    running_trials,
)
from hcbench_wire.clock import utcnow
from hcbench_wire.keys import RobotKeys, is_robot_id
from hcbench_wire.schemas import (
    AssignmentMessage,
    MessageRejected,
    check_size,
    decode_summary,
    decode_text,
    message_id_of,
)

logger = logging.getLogger(__name__)

TELEMETRY_MAX_BYTES = 64 * 1024
QUEUE_MAX_BYTES = 256 * 1024 * 1024
"""Payload bytes waiting for the writer before new summaries are dropped (robots resend)."""
ROBOT_QUEUE_MAX_BYTES = 16 * 1024 * 1024
"""The same for one robot (setting HCBENCH_ROBOT_QUEUE_MAX_BYTES): the others still get in."""
UNKNOWN_LANE = ""
"""The lane of messages whose key names no valid robot id (they become dead letters)."""
BATCH_MAX_MESSAGES = 500
BATCH_MAX_BYTES = 16 * 1024 * 1024
TELEMETRY_DEAD_LETTER_EVERY_S = 10.0
"""A robot sending broken telemetry at 20 Hz leaves one dead letter per this many seconds."""
HANDOFF_INTERVAL_S = 0.001
"""While events keep coming, the event loop takes them this often (see LoopHandoff)."""
HANDOFF_MAX_PENDING = 10_000
"""Events waiting for the event loop above which telemetry events are dropped."""
TELEMETRY_CHANNEL_CAPACITY = 1024
"""Telemetry samples Zenoh holds for the relay's thread. When they are all waiting, Zenoh's
receiving thread waits for room (as it waited for a callback before): robots publishing with
congestion control BLOCK slow down, the others' samples are dropped by Zenoh."""
TELEMETRY_BATCH_MAX = 256
"""Samples the relay's thread handles as one batch (only a backlog makes a batch large)."""
TELEMETRY_KEYS_REMEMBERED = 4096
"""Valid telemetry keys whose robot id the relay remembers (250 robots need 250)."""
STRANGERS_MAX = 1000
"""Robot ids heard of only by signs that register nobody (liveliness tokens, assignment
queries, telemetry shed unread) that :class:`Presence` keeps in memory; older ones are
forgotten."""


@dataclass
class BusCounters:
    """Message counts since the server started, for /healthz."""

    summaries_received: int = 0
    summaries_stored: int = 0
    summaries_unassigned: int = 0
    duplicates: int = 0
    dead_letters: int = 0
    dropped_queue_full: int = 0
    dropped_robot_budget: int = 0
    """Summaries dropped unacked because their robot's lane was full (the robot resends)."""
    telemetry_received: int = 0
    telemetry_relayed: int = 0
    telemetry_thinned: int = 0
    telemetry_rejected: int = 0
    telemetry_shed: int = 0
    assignment_queries: int = 0
    liveliness_changes: int = 0
    liveliness_ignored: int = 0
    """Liveliness tokens whose key is not `{prefix}/robot/{robot_id}/alive` with a valid id."""
    commands_sent: int = 0
    commands_undelivered: int = 0
    live_events_received: int = 0
    """Samples on `{prefix}/events/**` from other peers (the relay of other instances)."""
    live_events_relayed: int = 0
    live_events_refused: int = 0
    """Unsigned, wrongly signed, replayed or malformed: never handed to the dashboards."""
    live_events_oversize: int = 0
    live_events_dropped: int = 0
    """Dropped unread: the shared byte budget was spent, or the event loop was behind."""

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


@dataclass(frozen=True)
class RawMessage:
    """A payload as it came off the bus (cut to the dead-letter size when too large)."""

    key: str
    raw: bytes
    size: int
    received_at: datetime


def rejected(
    key: str,
    channel: str,
    reason: str,
    raw: bytes,
    size: int,
    at: datetime,
    *,
    robot_id: str | None = None,
    message_id: str | None = None,
) -> RejectedMessage:
    return RejectedMessage(
        key=key,
        robot_id=robot_id,
        channel=channel,
        reason=reason,
        raw=raw[:DEAD_LETTER_RAW_BYTES],
        raw_size=size,
        received_at=at,
        message_id=message_id,
    )


def robot_of_key(keys: RobotKeys, key: str, channel: str) -> str:
    """The robot id in a key, or MessageRejected saying what is wrong with the key."""
    parsed = keys.parse(key)
    if parsed is None or parsed.channel != channel:
        raise MessageRejected(f"key {key!r} is not {keys.prefix}/robot/{{robot_id}}/{channel}")
    if not is_robot_id(parsed.robot_id):
        raise MessageRejected(
            f"robot id {parsed.robot_id!r} in the key must be 1-64 letters, digits, '_' or '-'"
        )
    return parsed.robot_id


def decode_summary_message(
    keys: RobotKeys, item: RawMessage, max_bytes: int
) -> IncomingSummary | RejectedMessage:
    """Validate one queued summary payload."""
    robot_id = None
    try:
        robot_id = robot_of_key(keys, item.key, "summary")
        check_size(item.size, max_bytes, "send fewer trajectory samples (10 Hz is plenty)")
        text = decode_text(item.raw)
        message = decode_summary(text, robot_id)
    except MessageRejected as exc:
        return rejected(
            item.key,
            "summary",
            exc.reason,
            item.raw,
            item.size,
            item.received_at,
            robot_id=robot_id,
            message_id=exc.message_id or message_id_of(item.raw),
        )
    return IncomingSummary(key=item.key, text=text, message=message, received_at=item.received_at)


class LoopHandoff:
    """Hands events from bus threads to the event loop, many per wake-up.

    Without a loop (the command line, a benchmark's raw mode) events are published at once.
    """

    def __init__(
        self, loop: asyncio.AbstractEventLoop | None, publish: Callable[[Event], None]
    ) -> None:
        self._loop, self._publish = loop, publish
        self._pending: list[Event] = []
        self._scheduled = False
        self._lock = threading.Lock()

    @property
    def pending(self) -> int:
        """Events waiting for the event loop."""
        return len(self._pending)

    def put(self, event: Event) -> None:
        self.put_all([event])

    def put_all(self, events: list[Event]) -> None:
        """Hand over several events, in order, for one lock and at most one wake-up."""
        if self._loop is None:
            for event in events:
                self._publish(event)
            return
        with self._lock:
            self._pending.extend(events)
            if self._scheduled:
                return
            self._scheduled = True
        try:
            self._loop.call_soon_threadsafe(self._drain)
        except RuntimeError:  # the loop has closed: the server is shutting down
            with self._lock:
                self._pending.clear()
                self._scheduled = False

    def _drain(self) -> None:
        with self._lock:
            events, self._pending = self._pending, []
            if not events:
                self._scheduled = False  # idle: the next event wakes the loop at once
                return
        for event in events:
            self._publish(event)
        # While events keep coming, the loop takes them on a timer instead of being woken
        # through its self-pipe for every few: at 20 Hz x 250 robots that was a wake-up (two
        # system calls and a hand-over of the interpreter lock) per 3 events. The first event
        # after a quiet moment still goes at once, so a paced robot sees no added latency.
        assert self._loop is not None
        self._loop.call_later(HANDOFF_INTERVAL_S, self._drain)


class Presence:
    """Which robots are connected and when each was last heard from, kept in memory and
    written to the registry.

    Bus threads call :meth:`seen` (a valid message), :meth:`noticed` (a sign of life that
    proves nothing: an assignment query, telemetry shed unread) and :meth:`connection` (a
    robot's liveliness token appeared or went away); all three only update dicts under a lock.
    The writer thread calls :meth:`flush` about once a second, which writes the sightings and
    disconnections to the registry, confirms there every robot still connected (so the
    registry, read by any instance, shows an idle robot online however long it stays silent),
    refreshes which trial each robot runs and reports robots that came online or went offline.

    Only a valid message or a study protocol naming the robot adds it to the registry; anyone
    on the bus can declare a token or query under a made-up id, so those only update robots
    already registered. Until the registry has one, an id heard of that way is kept among at
    most :data:`STRANGERS_MAX` in memory, and counts neither online nor offline.
    """

    def __init__(self, offline_after_s: float) -> None:
        self.offline_after = timedelta(seconds=offline_after_s)
        # A connected robot's registry row is brought up to date this often: well within
        # offline_after, so that it never looks silent between two flushes.
        self.confirm_every = self.offline_after / 4
        self._pending: dict[str, tuple[datetime, str]] = {}
        self._registering: set[str] = set()
        """Robots with a valid message since the last flush: registered if new."""
        self._last_seen: dict[str, datetime] = {}
        self._written: dict[str, datetime] = {}
        self._connected: set[str] = set()
        self._gone: set[str] = set()
        """Disconnections not yet written to the registry."""
        self._disconnected: set[str] = set()
        """Robots whose token went away and that sent nothing since."""
        self._known: set[str] = set()
        """Robots the registry holds (as of the last flush)."""
        self._strangers: OrderedDict[str, None] = OrderedDict()
        """Robots heard of but not registered, least recently first."""
        self._online: set[str] = set()
        self._running: dict[str, RunningTrial] = {}
        self._lock = threading.Lock()

    def seen(self, robot_id: str, at: datetime, channel: str) -> None:
        """A valid message from the robot: the next flush registers it if it is new."""
        if not is_robot_id(robot_id):
            return
        with self._lock:
            self._registering.add(robot_id)
            self._strangers.pop(robot_id, None)
            self._heard(robot_id, at, channel)

    def seen_all(self, robot_ids: Iterable[str], at: datetime, channel: str) -> None:
        """:meth:`seen` for several robots at once (ids already checked), under one lock."""
        with self._lock:
            for robot_id in robot_ids:
                self._registering.add(robot_id)
                if self._strangers:
                    self._strangers.pop(robot_id, None)
                self._heard(robot_id, at, channel)

    def noticed(self, robot_id: str, at: datetime, channel: str) -> None:
        """A sign of life that registers nobody; it updates the robot if registered."""
        if not is_robot_id(robot_id):
            return
        with self._lock:
            self._remember_stranger(robot_id)
            self._heard(robot_id, at, channel)

    def connection(self, robot_id: str, *, alive: bool, at: datetime) -> None:
        """A robot's liveliness token appeared (``alive``) or went away."""
        if not is_robot_id(robot_id):
            return
        with self._lock:
            self._remember_stranger(robot_id)
            if alive:
                self._connected.add(robot_id)
                self._heard(robot_id, at, CONNECTED)
            else:
                self._connected.discard(robot_id)
                self._disconnected.add(robot_id)
                self._gone.add(robot_id)

    def _heard(self, robot_id: str, at: datetime, channel: str) -> None:
        self._pending[robot_id] = (at, channel)
        self._last_seen[robot_id] = at
        self._disconnected.discard(robot_id)
        self._gone.discard(robot_id)

    def _remember_stranger(self, robot_id: str) -> None:
        if robot_id in self._known or robot_id in self._registering:
            return
        self._strangers[robot_id] = None
        self._strangers.move_to_end(robot_id)
        while len(self._strangers) > STRANGERS_MAX:
            forgotten, _ = self._strangers.popitem(last=False)
            for times in (self._pending, self._last_seen, self._written):
                times.pop(forgotten, None)
            for robots in (self._connected, self._disconnected, self._gone):
                robots.discard(forgotten)

    def trial_of(self, robot_id: str) -> RunningTrial | None:
        return self._running.get(robot_id)

    def flush(self, session: Session, now: datetime) -> list[Event]:
        """Write the pending sightings; return robot.status events for changed robots."""
        never = now - 2 * self.offline_after
        with self._lock:
            pending, self._pending = self._pending, {}
            registering, self._registering = self._registering, set()
            gone, self._gone = self._gone, set()
            for robot_id in self._connected - pending.keys():
                if now - self._written.get(robot_id, never) >= self.confirm_every:
                    pending[robot_id] = (now, CONNECTED)
                    self._last_seen[robot_id] = now
        registered = record_presence(session, pending, registering=registering)
        record_disconnections(session, gone)
        with self._lock:
            self._known |= registered
            for robot_id in registered:
                self._strangers.pop(robot_id, None)
            for robot_id, (at, _channel) in pending.items():
                if robot_id in self._known or robot_id in self._strangers:
                    self._written[robot_id] = max(at, self._written.get(robot_id, at))
            known = set(self._known)
            last_seen = {r: at for r, at in self._last_seen.items() if r in known}
            connected, disconnected = self._connected & known, self._disconnected & known
        self._running = running_trials(session)
        heard = {robot for robot, at in last_seen.items() if now - at <= self.offline_after}
        online = connected | (heard - disconnected)
        changed = sorted(online ^ self._online)
        self._online = online
        if not changed:
            return []
        expected = expected_robots(session)
        events = []
        for robot_id in changed:
            current = self._running.get(robot_id)
            data = {
                "robot_id": robot_id,
                "online": robot_id in online,
                "connected": robot_id in connected,
                "last_seen_at": last_seen[robot_id].isoformat() if robot_id in last_seen else None,
                "current_trial": current.to_dict() if current else None,
            }
            # An idle robot's news goes to every study expecting it (their consoles show it).
            if current is not None:
                places = [(current.study, current.session_id)]
            else:
                places = [(slug, None) for slug in expected.get(robot_id, [])] or [("", None)]
            events.extend(
                Event(type="robot.status", study=slug, session_id=session_id, data=data)
                for slug, session_id in places
            )
        return events


class LivelinessWatch:
    """The Zenoh callback for robots' liveliness tokens (`{prefix}/robot/{robot_id}/alive`):
    note that the robot connected (PUT) or went away (DELETE), return.

    A token whose key is not a robot's (a bad robot id, another channel) is counted and
    ignored; nothing is raised into Zenoh's thread.
    """

    def __init__(self, *, keys: RobotKeys, presence: Presence, counters: BusCounters) -> None:
        self._keys, self._presence, self._counters = keys, presence, counters

    def on_sample(self, sample: zenoh.Sample) -> None:
        try:
            parsed = self._keys.parse(str(sample.key_expr))
            if parsed is None or parsed.channel != "alive" or not is_robot_id(parsed.robot_id):
                self._counters.liveliness_ignored += 1
                return
            self._counters.liveliness_changes += 1
            alive = sample.kind == zenoh.SampleKind.PUT
            self._presence.connection(parsed.robot_id, alive=alive, at=utcnow())
        except Exception:  # never raise into Zenoh's thread
            logger.exception("could not note a robot's liveliness token")


class SummaryIngest:
    """The Zenoh callback for summaries: copy the payload, queue it in its robot's lane, return."""

    def __init__(self, work: SummaryQueue, counters: BusCounters, max_bytes: int) -> None:
        self._work, self._counters, self._max_bytes = work, counters, max_bytes

    def on_sample(self, sample: zenoh.Sample) -> None:
        try:
            self._counters.summaries_received += 1
            payload = sample.payload
            size = len(payload)
            raw = payload.to_bytes()
            if size > self._max_bytes:
                raw = raw[:DEAD_LETTER_RAW_BYTES]  # it will be refused: keep only the start
            # Over a budget it is dropped unacked (and counted): the robot sends it again.
            self._work.offer(RawMessage(str(sample.key_expr), raw, size, utcnow()))
        except Exception:  # never raise into Zenoh's thread
            logger.exception("could not queue a robot summary")


class ByteBudget:
    """How many payload bytes may wait in the writer's queue."""

    def __init__(self, limit: int) -> None:
        self.limit, self.used = limit, 0
        self.queued = 0
        """Messages waiting (the writer's queue depth)."""
        self._lock = threading.Lock()

    def take(self, size: int) -> bool:
        with self._lock:
            if self.used + size > self.limit:
                return False
            self.used += size
            self.queued += 1
            return True

    def give_back(self, size: int) -> None:
        with self._lock:
            self.used = max(0, self.used - size)
            self.queued = max(0, self.queued - 1)


class SummaryQueue:
    """The messages waiting for the writer: a lane per robot, served in turn.

    Zenoh's threads :meth:`offer` messages; the writer thread takes a :meth:`next_batch` and
    gives its bytes back with :meth:`done` once it is stored. A message costs its bytes on the
    shared ``budget`` (whose depth the load shedder reads) and on its robot's lane, which holds
    at most ``robot_max_bytes`` (and always one message, however large). Beyond either, the
    message is dropped unacked and counted, and the robot resends it later; the other robots'
    messages still get in. A batch takes one message from each lane in turn, so one robot's
    large summaries never hold up another robot's small one. Thread-safe.
    """

    def __init__(
        self,
        keys: RobotKeys,
        budget: ByteBudget,
        counters: BusCounters,
        robot_max_bytes: int = ROBOT_QUEUE_MAX_BYTES,
    ) -> None:
        self.budget, self.robot_max_bytes = budget, robot_max_bytes
        self._keys, self._counters = keys, counters
        self._lanes: OrderedDict[str, deque[Any]] = OrderedDict()
        """Robot id -> its waiting messages; the next lane to serve first."""
        self._held: dict[str, int] = {}
        """Robot id -> bytes of its messages waiting or being stored."""
        self._stopping = False
        self._changed = threading.Condition()

    def lane_of(self, item: Any) -> str:
        """The robot whose lane a message goes in (:data:`UNKNOWN_LANE` if the key names none)."""
        if isinstance(item, RejectedMessage):
            robot_id = item.robot_id
        else:
            parsed = self._keys.parse(item.key)
            robot_id = parsed.robot_id if parsed is not None else None
        return robot_id if robot_id is not None and is_robot_id(robot_id) else UNKNOWN_LANE

    def offer(self, item: RawMessage | RejectedMessage) -> bool:
        """Queue a message; False (and counted) when its robot's or the shared budget is spent."""
        lane, size = self.lane_of(item), _size(item)
        with self._changed:
            held = self._held.get(lane, 0)
            if held and held + size > self.robot_max_bytes:
                self._counters.dropped_robot_budget += 1
                return False
            if not self.budget.take(size):
                self._counters.dropped_queue_full += 1
                return False
            self._held[lane] = held + size
            self._lanes.setdefault(lane, deque()).append(item)
            self._changed.notify()
        return True

    def next_batch(
        self, timeout: float, max_messages: int, max_bytes: int
    ) -> tuple[list[Any], bool]:
        """Up to ``max_messages`` messages (and about ``max_bytes``), one from each lane in
        turn, waiting up to ``timeout`` for the first; True once :meth:`stop` was called and
        nothing is left after this batch."""
        with self._changed:
            self._changed.wait_for(lambda: self._lanes or self._stopping, timeout)
            batch: list[Any] = []
            size = 0
            while self._lanes and len(batch) < max_messages and size < max_bytes:
                lane = next(iter(self._lanes))
                waiting = self._lanes[lane]
                item = waiting.popleft()
                if waiting:
                    self._lanes.move_to_end(lane)  # the other lanes first
                else:
                    del self._lanes[lane]
                batch.append(item)
                size += _size(item)
            return batch, self._stopping and not self._lanes

    def done(self, batch: list[Any]) -> None:
        """The batch is stored (or given up): its bytes leave both budgets."""
        with self._changed:
            for item in batch:
                lane, size = self.lane_of(item), _size(item)
                left = self._held.get(lane, 0) - size
                if left > 0:
                    self._held[lane] = left
                else:
                    self._held.pop(lane, None)
                self.budget.give_back(size)

    def stop(self) -> None:
        """The writer stores what is queued, then stops."""
        with self._changed:
            self._stopping = True
            self._changed.notify_all()


class LoadShedder:
    """Decides when telemetry is shed: while the writer (the database) or the event loop is
    behind. Summaries and questionnaire answers are never shed; telemetry is only live
    positions, and the next message replaces a dropped one within 50 ms.

    Shedding starts when more than ``queue_limit`` messages wait for the writer (or more than
    ``HANDOFF_MAX_PENDING`` events for the loop) and stops once the backlog is below half.
    """

    def __init__(
        self, budget: ByteBudget, handoff: LoopHandoff, counters: BusCounters, queue_limit: int
    ) -> None:
        self._budget, self._handoff, self._counters = budget, handoff, counters
        self.queue_limit = queue_limit
        self.shedding_since: datetime | None = None
        self.episodes = 0
        self._lock = threading.Lock()

    def _update(self) -> bool:
        """Start or stop shedding from the current backlog; True while shedding."""
        with self._lock:
            return self._update_locked()

    def _update_locked(self) -> bool:
        depth, pending = self._budget.queued, self._handoff.pending
        if self.shedding_since is None:
            if depth > self.queue_limit or pending > HANDOFF_MAX_PENDING:
                self.shedding_since = utcnow()
                self.episodes += 1
                logger.warning(
                    "shedding robot telemetry: %d messages wait for the database, "
                    "%d events for the event loop",
                    depth,
                    pending,
                )
        elif depth <= self.queue_limit // 2 and pending <= HANDOFF_MAX_PENDING // 2:
            logger.warning(
                "stopped shedding robot telemetry (%d messages shed so far)",
                self._counters.telemetry_shed,
            )
            self.shedding_since = None
        return self.shedding_since is not None

    def shed_telemetry(self, count: int = 1) -> bool:
        """True when these ``count`` telemetry messages (one batch) should be dropped unread
        (and counts them)."""
        if (
            self.shedding_since is None
            and self._budget.queued <= self.queue_limit
            and self._handoff.pending <= HANDOFF_MAX_PENDING
        ):
            return False  # nothing to start: the common case needs no lock (once a message)
        if not self._update():
            return False
        self._counters.telemetry_shed += count
        return True

    def report(self) -> dict[str, Any]:
        """The load part of /healthz."""
        shedding = self._update()
        return {
            "state": "shedding telemetry" if shedding else "normal",
            "shedding_since": self.shedding_since.isoformat() if shedding else None,
            "queue_depth": self._budget.queued,
            "queue_limit": self.queue_limit,
            "loop_pending": self._handoff.pending,
            "telemetry_shed": self._counters.telemetry_shed,
            "live_events_dropped": self._counters.live_events_dropped,
            "episodes": self.episodes,
        }


class SummaryWriter:
    """A thread that stores queued messages in batches, then acks them and reports events."""

    def __init__(
        self,
        *,
        engine: sa.Engine,
        keys: RobotKeys,
        work: SummaryQueue,
        counters: BusCounters,
        presence: Presence,
        max_bytes: int,
        on_outcomes: Callable[[list[SummaryOutcome]], None],
        on_events: Callable[[list[Event]], None],
        flush_every_s: float = 1.0,
    ) -> None:
        self._engine, self._keys, self._work = engine, keys, work
        self._counters, self._presence, self._max_bytes = counters, presence, max_bytes
        self._on_outcomes, self._on_events = on_outcomes, on_events
        self._flush_every_s = flush_every_s
        self._thread = threading.Thread(target=self._run, name="hcbench-bus-writer", daemon=True)
        self.error: str | None = None

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        """Store what is queued, then stop."""
        self._work.stop()
        self._thread.join(timeout=30)

    def _run(self) -> None:
        next_flush = time.monotonic()
        while True:
            wait = max(0.0, next_flush - time.monotonic())
            batch, stopping = self._work.next_batch(wait, BATCH_MAX_MESSAGES, BATCH_MAX_BYTES)
            if batch:
                try:
                    self._store(batch)
                except Exception:  # never stop the writer: unacked robots send again
                    logger.exception("could not store %d robot messages", len(batch))
                finally:
                    # Only now is the batch off the books: until stored it still waits.
                    self._work.done(batch)
            if stopping or time.monotonic() >= next_flush:
                self._flush_presence()
                next_flush = time.monotonic() + self._flush_every_s
            if stopping:
                return

    def _store(self, batch: list[Any]) -> None:
        summaries: list[IncomingSummary] = []
        refused: list[RejectedMessage] = []
        for item in batch:
            decoded = (
                decode_summary_message(self._keys, item, self._max_bytes)
                if isinstance(item, RawMessage)
                else item
            )
            if isinstance(decoded, IncomingSummary):
                summaries.append(decoded)
            else:
                refused.append(decoded)
        outcomes = self._commit(summaries, refused)
        # A summary stored (or a copy of a stored one) registers its robot; a refused one not.
        kept = {o.message_id for o in outcomes if o.outcome != "rejected"}
        for item in summaries:
            if str(item.message.message_id) in kept:
                self._presence.seen(item.message.robot_id, item.received_at, "summary")
        for outcome in outcomes:
            self._count(outcome)
        try:
            self._on_outcomes(outcomes)
        except Exception:
            logger.exception("could not ack or announce stored robot messages")

    def _commit(
        self, summaries: list[IncomingSummary], refused: list[RejectedMessage]
    ) -> list[SummaryOutcome]:
        """Store the batch in one transaction, or in parts if the database refuses it."""
        try:
            return self._transaction(summaries, refused)
        except Exception as exc:
            # One message the database refuses (or a copy another server instance stored
            # meanwhile) must not sink the batch.
            items: list[IncomingSummary | RejectedMessage] = [*refused, *summaries]
            logger.debug("batch of %d refused; storing it in halves", len(items), exc_info=True)
            return self._commit_refused(items, exc)

    def _transaction(
        self, summaries: list[IncomingSummary], refused: list[RejectedMessage]
    ) -> list[SummaryOutcome]:
        """One transaction, retried while the database is unreachable; other errors raise."""
        delay = 0.1
        while True:
            try:
                with session_scope(self._engine) as session:
                    outcomes = store_incoming(session, summaries=summaries, rejected=refused)
                self.error = None
                return outcomes
            except (sa.exc.OperationalError, sa.exc.InterfaceError) as exc:
                # Locked, restarting or unreachable: the messages wait, robots wait for acks.
                self.error = f"cannot store robot messages: {exc.__class__.__name__}: {exc}"
                logger.warning("%s; retrying in %.1f s", self.error, delay)
                time.sleep(delay)
                delay = min(delay * 2, 5.0)

    def _commit_refused(
        self, items: list[IncomingSummary | RejectedMessage], error: Exception
    ) -> list[SummaryOutcome]:
        """Store messages whose transaction the database refused: each half in its own, and
        the same again for a half that is refused, so that k bad messages among n cost about
        2 k log2(n) transactions rather than n. A summary refused alone becomes a dead letter.
        """
        if len(items) == 1:
            return self._commit_alone(items[0], error)
        middle = len(items) // 2
        outcomes: list[SummaryOutcome] = []
        for half in (items[:middle], items[middle:]):
            try:
                outcomes.extend(self._transaction(*split_batch(half)))
            except Exception as exc:
                outcomes.extend(self._commit_refused(half, exc))
        return outcomes

    def _commit_alone(
        self, item: IncomingSummary | RejectedMessage, error: Exception
    ) -> list[SummaryOutcome]:
        if isinstance(error, sa.exc.IntegrityError):
            # Another instance stored this message id meanwhile: now it is a duplicate.
            try:
                return self._transaction(*split_batch([item]))
            except Exception as exc:
                error = exc
        if isinstance(item, RejectedMessage):
            logger.error("could not store a dead letter (%s): %s", item.reason, error)
            return []
        logger.warning("could not store summary %s: %s", item.message.message_id, error)
        cause = getattr(error, "orig", None) or error  # what the database driver said
        raw = item.text.encode()
        letter = rejected(
            item.key,
            "summary",
            f"the server could not store this summary ({cause.__class__.__name__}: "
            f"{cause}); it is kept here for the experimenter",
            raw,
            len(raw),
            item.received_at,
            robot_id=item.message.robot_id,
            message_id=str(item.message.message_id),
        )
        try:
            return self._transaction([], [letter])
        except Exception:
            logger.exception("could not store the dead letter of summary %s", letter.message_id)
            return []

    def _count(self, outcome: SummaryOutcome) -> None:
        if outcome.outcome == "rejected":
            self._counters.dead_letters += 1
        elif outcome.outcome == "duplicate":
            self._counters.duplicates += 1
        else:
            self._counters.summaries_stored += 1
            if outcome.status == "unassigned":
                self._counters.summaries_unassigned += 1

    def _flush_presence(self) -> None:
        try:
            with session_scope(self._engine) as session:
                events = self._presence.flush(session, utcnow())
        except Exception as exc:  # the registry is refreshed again in a second
            logger.warning("could not update the robot registry: %s", exc)
            return
        if events:
            self._on_events(events)


def split_batch(
    items: list[IncomingSummary | RejectedMessage],
) -> tuple[list[IncomingSummary], list[RejectedMessage]]:
    """The summaries and the dead letters of a batch, as :func:`store_incoming` takes them."""
    summaries = [item for item in items if isinstance(item, IncomingSummary)]
    refused = [item for item in items if isinstance(item, RejectedMessage)]
    return summaries, refused


def _size(item: Any) -> int:
    return len(item.raw) if isinstance(item, RawMessage | RejectedMessage) else 0


class TelemetrySample(NamedTuple):
    """A telemetry message as the relay takes it (what it reads of a ``zenoh.Sample``)."""

    key_expr: str
    payload: zenoh.ZBytes


class TelemetryRelay:
    """Telemetry from the bus: validate, thin per robot, hand the events to the event loop.

    Zenoh queues the samples in a channel of its own (:meth:`declare`), so its receiving
    thread runs no Python and never waits for the interpreter lock; the relay's thread takes
    what is queued, up to :data:`TELEMETRY_BATCH_MAX` at a time, and handles it as one batch:
    one clock reading, one presence update, one serializer call, one handover to the loop.
    Every message is still judged on its own (the same checks in the same order, the same
    dead letters); a robot sending at 20 Hz waits for nobody, its batch is one message.
    """

    def __init__(
        self,
        *,
        keys: RobotKeys,
        counters: BusCounters,
        presence: Presence,
        handoff: LoopHandoff,
        dead_letters: Callable[[RejectedMessage], None],
        events_per_robot_hz: float,
        shedder: LoadShedder | None = None,
        origin: str = "",
    ) -> None:
        self._keys, self._counters, self._presence = keys, counters, presence
        self._shedder = shedder
        self._handoff, self._dead_letters = handoff, dead_letters
        self._min_interval_s = 1.0 / events_per_robot_hz if events_per_robot_hz > 0 else 0.0
        # The hub's origin, given to the events here: the hub stamps an event without one
        # with its own, and that copy would be one more object per message.
        self._origin = origin
        self._last_relayed: dict[str, float] = {}
        self._last_dead_letter: dict[str, float] = {}
        self._robots_by_key: dict[str, str] = {}
        self._decoder = TelemetryDecoder()
        self._threads: list[threading.Thread] = []

    def declare(self, session: zenoh.Session) -> Any:
        """Subscribe on the session and start the thread relaying what it receives; the
        thread ends when the subscriber is undeclared or the session closes."""
        subscriber = session.declare_subscriber(
            self._keys.every("telemetry"),
            zenoh.handlers.FifoChannel(TELEMETRY_CHANNEL_CAPACITY),
        )
        thread = threading.Thread(
            target=self._drain,
            args=(subscriber.handler,),
            name="hcbench-bus-telemetry",
            daemon=True,
        )
        thread.start()
        self._threads = [t for t in self._threads if t.is_alive()] + [thread]
        return subscriber

    def join(self, timeout_s: float = 5.0) -> None:
        """Wait for the relay's threads (after their subscribers were undeclared)."""
        for thread in self._threads:
            thread.join(timeout_s)

    def _drain(self, channel: Any) -> None:
        closed = False
        while not closed:
            batch: list[Any] = []
            try:
                batch.append(channel.recv())  # waits without holding the interpreter lock
                while len(batch) < TELEMETRY_BATCH_MAX:
                    sample = channel.try_recv()
                    if sample is None:
                        break
                    batch.append(sample)
            except zenoh.ZError:  # undeclared, or the session closed: what was taken still goes
                closed = True
            try:
                if batch:
                    self._relay_batch(batch)
                if len(batch) == TELEMETRY_BATCH_MAX:
                    # A backlog: the channel is not empty, so recv() above returns without
                    # giving up the interpreter lock, and the event loop, which must publish
                    # these events, would wait for the interpreter's switch interval (5 ms)
                    # each time; it fell so far behind that telemetry was shed. sleep(0)
                    # hands it the lock now, once a full batch.
                    time.sleep(0)
            except Exception:  # one bad batch must not stop the relay
                logger.exception("could not relay robot telemetry")

    def on_sample(self, sample: zenoh.Sample) -> None:
        """One sample, as a Zenoh callback (the relay's own subscriber uses :meth:`declare`)."""
        try:
            self._relay_batch([sample])
        except Exception:  # never raise into Zenoh's thread
            logger.exception("could not relay robot telemetry")

    def _relay(self, key: str, payload: zenoh.ZBytes) -> None:
        """One message, as a key and a payload."""
        self._relay_batch([TelemetrySample(key, payload)])

    def _robot_id(self, key: str) -> str:
        """The robot of a telemetry key, or MessageRejected; valid keys are remembered (a
        robot sends on one key 20 times a second), at most :data:`TELEMETRY_KEYS_REMEMBERED`."""
        robot_id = self._robots_by_key.get(key)
        if robot_id is None:
            robot_id = robot_of_key(self._keys, key, "telemetry")
            if len(self._robots_by_key) >= TELEMETRY_KEYS_REMEMBERED:
                self._robots_by_key.clear()  # keys can be anything: bounded
            self._robots_by_key[key] = robot_id
        return robot_id

    def _relay_batch(self, batch: list[Any]) -> None:
        """Samples (a ``key_expr`` and a ``payload`` each) in the order they came."""
        counters = self._counters
        counters.telemetry_received += len(batch)
        if self._shedder is not None and self._shedder.shed_telemetry(len(batch)):
            self._notice_shed(batch)
            return
        now = utcnow()
        at, trial_of = now.isoformat(), self._presence.trial_of
        robots_by_key, fast_event_data = self._robots_by_key, self._decoder.fast_event_data
        thin, last_relayed, origin = self._min_interval_s, self._last_relayed, self._origin
        clock = time.monotonic() if thin else 0.0
        seen: dict[str, None] = {}
        events: list[Event] = []
        for sample in batch:
            key, payload = str(sample.key_expr), sample.payload
            size, raw = len(payload), payload.to_bytes()
            # The fast path takes only what every check below would: a remembered (valid)
            # key, within the size, UTF-8 JSON (not a ROS 2 String), and what the decoder's
            # fast path takes. Anything else goes through the checks one by one, for the
            # reason a robot team reads in the dead letter.
            robot_id = robots_by_key.get(key)
            data = None
            if robot_id is not None and size <= TELEMETRY_MAX_BYTES and raw[:1] != b"\x00":
                try:  # not contextlib.suppress: a context manager per message costs more
                    data = fast_event_data(raw.decode(), robot_id)
                except UnicodeDecodeError:
                    data = None  # not UTF-8: judged below
            if data is None:
                judged = self._judge(key, raw, size, now)
                if judged is None:
                    continue
                robot_id, data = judged
            seen[robot_id] = None
            if thin:
                # Thinned after validating (a malformed message is dead-lettered, a valid one
                # keeps its robot online) but before the event is built.
                if clock - last_relayed.get(robot_id, -1e9) < thin:
                    counters.telemetry_thinned += 1
                    continue
                last_relayed[robot_id] = clock
            current = trial_of(robot_id)
            if current is None:
                events.append(Event.unchecked(TELEMETRY_TYPE, "", data, None, at, origin))
                continue
            if data["trial_id"] is None:
                data["trial_id"] = current.trial_id
            events.append(
                Event.unchecked(TELEMETRY_TYPE, current.study, data, current.session_id, at, origin)
            )
        if seen:
            self._presence.seen_all(seen, now, "telemetry")
        if events:
            self._handoff.put_all(events)
            counters.telemetry_relayed += len(events)

    def _judge(
        self, key: str, raw: bytes, size: int, now: datetime
    ) -> tuple[str, dict[str, Any]] | None:
        """Every check, one by one: the robot and the event data; None once refused."""
        robot_id = None
        try:
            robot_id = self._robot_id(key)
            check_size(size, TELEMETRY_MAX_BYTES)
            return robot_id, self._decoder.event_data(decode_text(raw), robot_id)
        except MessageRejected as exc:
            self._refuse(key, robot_id, exc.reason, raw, size, now)
            return None

    def _notice_shed(self, batch: list[Any]) -> None:
        """Behind on storing summaries: the batch is dropped unread, but a registered robot
        stays online (unread, a message proves nothing: it registers nobody)."""
        robots = set()
        for sample in batch:
            parsed = self._keys.parse(str(sample.key_expr))
            if parsed is not None and parsed.channel == "telemetry":
                robots.add(parsed.robot_id)
        now = utcnow()
        for robot_id in robots:
            self._presence.noticed(robot_id, now, "telemetry")

    def _refuse(
        self, key: str, robot_id: str | None, reason: str, raw: bytes, size: int, at: datetime
    ) -> None:
        self._counters.telemetry_rejected += 1
        clock, source = time.monotonic(), robot_id or key
        if clock - self._last_dead_letter.get(source, -1e9) < TELEMETRY_DEAD_LETTER_EVERY_S:
            return
        if len(self._last_dead_letter) >= STRANGERS_MAX:  # keys can be anything: bounded
            self._last_dead_letter = {
                k: t
                for k, t in self._last_dead_letter.items()
                if clock - t < TELEMETRY_DEAD_LETTER_EVERY_S
            }
        self._last_dead_letter[source] = clock
        self._dead_letters(rejected(key, "telemetry", reason, raw, size, at, robot_id=robot_id))


class AssignmentResponder:
    """Answers `{prefix}/robot/{robot_id}/assignment` queries from a small thread pool."""

    def __init__(
        self, *, engine: sa.Engine, keys: RobotKeys, presence: Presence, counters: BusCounters
    ) -> None:
        self._engine, self._keys, self._presence, self._counters = engine, keys, presence, counters
        self._pool = ThreadPoolExecutor(max_workers=2, thread_name_prefix="hcbench-bus-query")

    def on_query(self, query: zenoh.Query) -> None:
        try:
            self._pool.submit(self._answer, query)
        except RuntimeError:  # shutting down: dropping the query tells the robot "no reply"
            query.drop()

    def _answer(self, query: zenoh.Query) -> None:
        with query:
            try:
                self._counters.assignment_queries += 1
                key = str(query.key_expr)
                robot_id = robot_of_key(self._keys, key, "assignment")
                self._presence.noticed(robot_id, utcnow(), "assignment")
                with session_scope(self._engine) as session:
                    trial = assignment_for(session, robot_id)
                answer = AssignmentMessage(robot_id=robot_id, trial=trial)
                query.reply(key, answer.model_dump_json(by_alias=True))
            except MessageRejected as exc:
                query.reply_err(json.dumps({"error": exc.reason}))
            except Exception as exc:
                logger.exception("could not answer an assignment query")
                query.reply_err(json.dumps({"error": f"server error: {exc.__class__.__name__}"}))

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)
