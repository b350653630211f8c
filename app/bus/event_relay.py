"""Live events over Zenoh, so that every app instance shows the same live state.

Each instance publishes the events it makes on ``{prefix}/events/{study}/{type}`` and
subscribes to ``{prefix}/events/**``; what other instances made is handed to the local hub,
so its dashboards see it as if it had happened here. Events an instance derives from the
robots' own messages (telemetry, online/offline) are not relayed: every instance hears the
robots itself.

Any peer on the Zenoh network can publish on those keys, so an event is taken only when it
is signed by an instance: the payload is ``hcbench-event-v1 <hmac> <json>``, the HMAC-SHA256
of the key expression and the JSON with the key the instances share
(:meth:`app.config.Settings.resolved_event_key`). Without a key nothing is relayed either
way. On Zenoh's thread a sample is only measured (larger than the cap: dropped uncopied),
charged to the bus's shared byte budget (the one summaries wait under, so a flood of events
shows in ``/healthz`` ``bus.load`` and sheds telemetry like any other backlog) and queued; a
worker thread checks the signature, the event's form, its age and that it is not a replay,
and only then hands it to the event loop.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import logging
from collections import OrderedDict
from concurrent.futures import ThreadPoolExecutor
from dataclasses import fields
from datetime import UTC, datetime
from typing import Any

import zenoh

from app.bus.session import BusConnection
from app.bus.subscriber import HANDOFF_MAX_PENDING, BusCounters, ByteBudget, LoopHandoff
from app.events import Event, LocalEventHub, is_safe_field
from hcbench_wire.clock import utcnow

logger = logging.getLogger(__name__)

LOCAL_ONLY = frozenset({"robot.telemetry", "robot.status"})
EVENT_FIELDS = {f.name for f in fields(Event)}
MAGIC = b"hcbench-event-v1 "
SIGNATURE_HEX_CHARS = 64
MAX_EVENT_AGE_S = 300.0
"""An event made longer ago (or later, by a skewed clock) is refused: a recorded one cannot be
replayed after the id it carries has left :data:`REMEMBERED_IDS`."""
REMEMBERED_IDS = 4096


def event_key(prefix: str, event: Event) -> str:
    return f"{prefix}/events/{event.study or '_'}/{event.type}"


def encode_event(event: Event) -> str:
    return json.dumps(event.to_dict(), default=str)


def _is_optional(value: object, kind: type) -> bool:
    return value is None or (isinstance(value, kind) and not isinstance(value, bool))


def decode_event(payload: bytes) -> Event | None:
    """An Event from its JSON, or None for anything that is not one of ours."""
    try:
        data = json.loads(payload)
    except (UnicodeDecodeError, json.JSONDecodeError):
        return None
    if not isinstance(data, dict) or not {"type", "study", "id", "origin"} <= data.keys():
        return None
    if not (is_safe_field(data["type"]) and is_safe_field(data["id"])):
        return None  # could not be framed as one server-sent event
    if not all(isinstance(data.get(k, ""), str) for k in ("study", "origin", "at")):
        return None
    if not isinstance(data.get("data", {}), dict) or not _is_optional(data.get("session_id"), int):
        return None
    return Event(**{k: v for k, v in data.items() if k in EVENT_FIELDS})


def _signature(key: bytes, key_expr: str, body: bytes) -> bytes:
    return hmac.new(key, key_expr.encode() + b"\n" + body, hashlib.sha256).hexdigest().encode()


def sign_event(key: bytes, key_expr: str, event: Event) -> bytes:
    """The payload another instance accepts for ``event`` published on ``key_expr``."""
    body = encode_event(event).encode()
    return MAGIC + _signature(key, key_expr, body) + b" " + body


def open_signed(key: bytes, key_expr: str, payload: bytes) -> bytes | None:
    """The JSON body of a payload signed with ``key`` for ``key_expr``, else None."""
    if not payload.startswith(MAGIC):
        return None
    rest = payload[len(MAGIC) :]
    signature, space, body = (
        rest[:SIGNATURE_HEX_CHARS],
        rest[SIGNATURE_HEX_CHARS : SIGNATURE_HEX_CHARS + 1],
        rest[SIGNATURE_HEX_CHARS + 1 :],
    )
    if space != b" " or not hmac.compare_digest(signature, _signature(key, key_expr, body)):
        return None
    return body


def _age_s(event: Event, now: datetime) -> float | None:
    try:
        at = datetime.fromisoformat(event.at)
    except ValueError:
        return None
    if at.tzinfo is None:
        at = at.replace(tzinfo=UTC)
    return abs((now - at).total_seconds())


class ZenohEventRelay:
    """Sends this instance's events to the others and hands theirs to the local hub."""

    def __init__(
        self,
        connection: BusConnection,
        hub: LocalEventHub,
        prefix: str,
        *,
        key: bytes | None,
        max_bytes: int,
        budget: ByteBudget,
        counters: BusCounters,
        handoff: LoopHandoff,
    ) -> None:
        self._connection, self._hub, self._prefix = connection, hub, prefix
        self._key, self._max_bytes = key, max_bytes
        self._budget, self._counters, self._handoff = budget, counters, handoff
        self._out = ThreadPoolExecutor(max_workers=1, thread_name_prefix="hcbench-bus-events")
        self._in = ThreadPoolExecutor(max_workers=1, thread_name_prefix="hcbench-bus-events-in")
        self._seen: OrderedDict[str, None] = OrderedDict()  # only the one worker touches it
        self._unsubscribe = hub.subscribe(self._outgoing)
        self.sent = self.received = self.ignored = 0

    @property
    def relaying(self) -> bool:
        """False without a key: events neither go to nor come from other instances."""
        return self._key is not None

    def declare(self, session: zenoh.Session) -> Any:
        if self._key is None:
            return None
        return session.declare_subscriber(f"{self._prefix}/events/**", self._incoming)

    def _outgoing(self, event: Event) -> None:
        if self._key is None or event.origin != self._hub.origin or event.type in LOCAL_ONLY:
            return
        # Never on the caller's thread: it may be the event loop or a request.
        self._out.submit(self._put, event)

    def _put(self, event: Event) -> None:
        session = self._connection.session
        if session is None or self._key is None:
            return  # the bus is down: this instance's own pages still got the event
        key = event_key(self._prefix, event)
        try:
            session.put(key, sign_event(self._key, key, event))
            self.sent += 1
        except Exception:
            logger.exception("could not relay a live event on %s", key)

    def _incoming(self, sample: zenoh.Sample) -> None:
        """On Zenoh's thread: measure, charge the budget, copy, queue; never raise."""
        size = 0
        try:
            self._counters.live_events_received += 1
            payload = sample.payload
            size = len(payload)
            if size > self._max_bytes:
                self._counters.live_events_oversize += 1  # dropped before it is copied or read
                size = 0
                return
            if not self._budget.take(size):
                self._counters.live_events_dropped += 1
                size = 0
                return
            self._in.submit(self._take, str(sample.key_expr), payload.to_bytes(), size)
        except Exception:  # never raise into Zenoh's thread
            if size:
                self._budget.give_back(size)
            logger.exception("could not take a live event from the bus")

    def _take(self, key_expr: str, payload: bytes, size: int) -> None:
        try:
            event = self._check(key_expr, payload)
            if event is None:
                return
            if event.origin == self._hub.origin:
                self.ignored += 1  # our own echo
                return
            if self._handoff.pending > HANDOFF_MAX_PENDING:
                self._counters.live_events_dropped += 1  # the event loop is behind
                return
            self.received += 1
            self._counters.live_events_relayed += 1
            self._handoff.put(event)
        except Exception:
            logger.exception("could not relay a live event from %s", key_expr)
        finally:
            self._budget.give_back(size)

    def _check(self, key_expr: str, payload: bytes) -> Event | None:
        """The event if an instance signed it, it is well formed, recent and new; else None."""
        assert self._key is not None
        body = open_signed(self._key, key_expr, payload)
        event = decode_event(body) if body is not None else None
        if event is None or event.type in LOCAL_ONLY or event_key(self._prefix, event) != key_expr:
            self._refuse(key_expr, "unsigned, wrongly signed or not an event")
            return None
        age = _age_s(event, utcnow())
        if age is None or age > MAX_EVENT_AGE_S or event.id in self._seen:
            self._refuse(key_expr, "a replayed or stale event")
            return None
        self._seen[event.id] = None
        if len(self._seen) > REMEMBERED_IDS:
            self._seen.popitem(last=False)
        return event

    def _refuse(self, key_expr: str, why: str) -> None:
        self._counters.live_events_refused += 1
        logger.debug("refused a live event on %s: %s", key_expr, why)

    def health(self) -> dict[str, Any]:
        """The ``bus.live_events`` part of /healthz."""
        report: dict[str, Any] = {
            "relaying": self.relaying,
            "sent": self.sent,
            "received": self.received,
            "refused": self._counters.live_events_refused,
            "oversize": self._counters.live_events_oversize,
            "dropped": self._counters.live_events_dropped,
            "max_bytes": self._max_bytes,
        }
        if not self.relaying:
            report["notice"] = (
                "live events are not shared with other instances: set HCBENCH_EVENT_KEY (or "
                "HCBENCH_SECRET_KEY) to the same value on every instance"
            )
        return report

    def close(self) -> None:
        self._unsubscribe()
        self._out.shutdown(wait=True)
        self._in.shutdown(wait=True, cancel_futures=True)
