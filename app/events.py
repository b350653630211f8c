"""Live events: what happened, for dashboards and tablets; and commands for robots.

Services stay free of side effects; the flows that call them (:mod:`app.flows`) publish an
:class:`Event` afterwards through the app's hub (``EventsDep`` in a route). The default hub
fans events out in-process; the Zenoh bus relays them so that several app instances see the
same events. Every event is also kept in a bounded :class:`EventLog`, from which the
server-sent event streams replay what a reconnecting browser missed. Robot commands go
through a :class:`RobotCommandSink` (``RobotCommandsDep``) on the instance where the
experimenter acted, so a command is sent exactly once whatever the number of instances.
"""

from __future__ import annotations

import contextlib
import logging
import random
import re
import threading
import uuid
from collections import deque
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from datetime import datetime
from typing import Any, Literal, Protocol

from hcbench_wire.clock import utcnow

logger = logging.getLogger(__name__)

RobotCommand = Literal["start", "stop", "abort"]

TELEMETRY_TYPE = "robot.telemetry"
EVENT_LOG_SIZE = 2000
SAFE_TYPES_REMEMBERED = 256
SAFE_FIELD = re.compile(r"[A-Za-z0-9_.:-]{1,64}")
"""What an event's type and id may be: they become `event:` and `id:` lines of an SSE stream,
where a CR or LF would start a line (a forged frame) of its own."""


def is_safe_field(value: object) -> bool:
    if isinstance(value, str) and len(value) <= 64 and value.isascii() and value.isalnum():
        return True  # a subset of SAFE_FIELD (an event id's hex digits) without the regex
    return isinstance(value, str) and SAFE_FIELD.fullmatch(value) is not None


def new_event_id() -> str:
    """128 random bits as 32 hex digits, a uuid4's form. From the interpreter's generator
    (seeded from the OS, reseeded in a forked child), not ``os.urandom`` as uuid4: that system
    call gives up the interpreter lock, and the telemetry relay makes one id per message on
    Zenoh's thread. Event ids need to be unique, not secret (every dashboard sees them)."""
    return random.getrandbits(128).to_bytes(16).hex()


@dataclass(frozen=True)
class Event:
    """A typed, JSON-ready event about one study (and maybe one of its sessions)."""

    type: str
    study: str
    data: dict[str, Any] = field(default_factory=dict)
    session_id: int | None = None
    id: str = field(default_factory=new_event_id)
    at: str = field(default_factory=lambda: utcnow().isoformat())
    # The app instance that made it (set by its hub): the Zenoh relay sends only its own.
    origin: str = ""

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def unchecked(
        cls,
        type: str,
        study: str,
        data: dict[str, Any],
        session_id: int | None,
        at: str,
        origin: str = "",
    ) -> Event:
        """An event with a new id and every other field given, made without the frozen
        dataclass's ``__init__`` (which sets each field through ``object.__setattr__``): at
        a third of its cost, for the telemetry relay, which makes one per message."""
        event = object.__new__(cls)
        fields = {"type": type, "study": study, "data": data, "session_id": session_id}
        event.__dict__.update(fields, id=new_event_id(), at=at, origin=origin)
        return event

    def with_origin(self, origin: str) -> Event:
        """A copy made by ``origin``. Every field copied as it is, as ``dataclasses.replace``
        would, at a third of its cost (the hub stamps each telemetry event)."""
        stamped = object.__new__(Event)
        stamped.__dict__.update(self.__dict__, origin=origin)
        return stamped


Listener = Callable[[Event], None]


class EventPublisher(Protocol):
    def publish(self, event: Event) -> None: ...


class LocalEventHub:
    """In-process fan-out. Listeners must return quickly (hand work to a queue).

    Events published here without an origin are stamped with this hub's (one per app
    instance), so that a relay can tell this instance's events from other instances'.
    """

    def __init__(self, origin: str | None = None) -> None:
        self.origin = origin or uuid.uuid4().hex
        # Replaced, never changed, on (un)subscribing: publishing reads it without the lock.
        self._listeners: tuple[Listener, ...] = ()
        self._lock = threading.Lock()
        self._safe_types: set[str] = set()

    def subscribe(self, listener: Listener) -> Callable[[], None]:
        with self._lock:
            self._listeners = (*self._listeners, listener)

        def unsubscribe() -> None:
            with self._lock:
                listeners = list(self._listeners)
                with contextlib.suppress(ValueError):
                    listeners.remove(listener)
                self._listeners = tuple(listeners)

        return unsubscribe

    def _safe_type(self, kind: object) -> bool:
        """:func:`is_safe_field` for an event's type, remembered: there are a few dozen
        types, and the telemetry relay publishes thousands of events a second."""
        if type(kind) is str and kind in self._safe_types:
            return True
        if not is_safe_field(kind):
            return False
        if len(self._safe_types) < SAFE_TYPES_REMEMBERED:
            self._safe_types.add(kind)  # type: ignore[arg-type]  # a str: is_safe_field
        return True

    def publish(self, event: Event) -> None:
        if not (self._safe_type(event.type) and is_safe_field(event.id)):
            # Never handed on: its type or id could not be framed as one SSE event.
            logger.warning("refused an event with an unsafe type or id: %r", event.type[:80])
            return
        if not event.origin:
            event = event.with_origin(self.origin)
        for listener in self._listeners:
            try:
                listener(event)
            except Exception:  # one broken listener must not stop the others
                logger.exception("event listener failed for %s", event.type)


class EventLog:
    """The most recent events, in publication order, to replay after a dropped connection.

    It listens on the hub (subscribe :meth:`append`), so it is fed from whichever thread
    publishes: the lock makes appends and reads safe across threads.
    """

    def __init__(self, size: int = EVENT_LOG_SIZE) -> None:
        self._events: deque[Event] = deque(maxlen=size)
        self._lock = threading.Lock()

    def append(self, event: Event) -> None:
        if event.type == TELEMETRY_TYPE:
            return  # positions are only interesting live; replaying old ones would mislead
        with self._lock:
            self._events.append(event)

    def since(self, event_id: str) -> list[Event] | None:
        """Events after ``event_id``, or None when it is no longer (or never was) in the log."""
        with self._lock:
            events = list(self._events)
        for index, event in enumerate(events):
            if event.id == event_id:
                return events[index + 1 :]
        return None


class RobotCommandSink(Protocol):
    def send(self, robot_id: str, command: RobotCommand, context: dict[str, Any]) -> None: ...


@dataclass
class RecordedCommand:
    robot_id: str
    command: RobotCommand
    context: dict[str, Any]
    at: datetime = field(default_factory=utcnow)


class RecordingRobotCommands:
    """Keeps commands in memory: the sink when no robot bus is running (and for tests)."""

    def __init__(self) -> None:
        self.sent: list[RecordedCommand] = []

    def send(self, robot_id: str, command: RobotCommand, context: dict[str, Any]) -> None:
        self.sent.append(RecordedCommand(robot_id, command, context))
