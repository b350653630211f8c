"""Live events over Zenoh, so that every app instance shows the same live state.

Each instance publishes the events it makes on ``{prefix}/events/{study}/{type}`` and
subscribes to ``{prefix}/events/**``; what other instances made is handed to the local hub,
so its dashboards see it as if it had happened here. Events an instance derives from the
robots' own messages (telemetry, online/offline) are not relayed: every instance hears the
robots itself.
"""

from __future__ import annotations

import json
import logging
from concurrent.futures import ThreadPoolExecutor
from dataclasses import fields
from typing import Any

import zenoh

from app.bus.session import BusConnection
from app.events import Event, LocalEventHub

logger = logging.getLogger(__name__)

LOCAL_ONLY = frozenset({"robot.telemetry", "robot.status"})
EVENT_FIELDS = {f.name for f in fields(Event)}
MAX_EVENT_BYTES = 256 * 1024


def event_key(prefix: str, event: Event) -> str:
    return f"{prefix}/events/{event.study or '_'}/{event.type}"


def encode_event(event: Event) -> str:
    return json.dumps(event.to_dict(), default=str)


def decode_event(payload: bytes) -> Event | None:
    """An Event from another instance, or None for anything that is not one of ours."""
    if len(payload) > MAX_EVENT_BYTES:
        return None
    try:
        data = json.loads(payload)
    except (UnicodeDecodeError, json.JSONDecodeError):
        return None
    if not isinstance(data, dict) or not {"type", "study", "id", "origin"} <= data.keys():
        return None
    if not isinstance(data.get("data", {}), dict):
        return None
    return Event(**{k: v for k, v in data.items() if k in EVENT_FIELDS})


class ZenohEventRelay:
    """Sends this instance's events to the others and hands theirs to the local hub."""

    def __init__(self, connection: BusConnection, hub: LocalEventHub, prefix: str) -> None:
        self._connection, self._hub, self._prefix = connection, hub, prefix
        self._thread = ThreadPoolExecutor(max_workers=1, thread_name_prefix="hcbench-bus-events")
        self._unsubscribe = hub.subscribe(self._outgoing)
        self.sent = self.received = self.ignored = 0

    def declare(self, session: zenoh.Session) -> Any:
        return session.declare_subscriber(f"{self._prefix}/events/**", self._incoming)

    def _outgoing(self, event: Event) -> None:
        if event.origin != self._hub.origin or event.type in LOCAL_ONLY:
            return
        # Never on the caller's thread: it may be the event loop or a request.
        self._thread.submit(self._put, event_key(self._prefix, event), encode_event(event))

    def _put(self, key: str, payload: str) -> None:
        session = self._connection.session
        if session is None:
            return  # the bus is down: this instance's own pages still got the event
        try:
            session.put(key, payload)
            self.sent += 1
        except Exception:
            logger.exception("could not relay a live event on %s", key)

    def _incoming(self, sample: zenoh.Sample) -> None:
        try:
            event = decode_event(sample.payload.to_bytes())
            if event is None or event.origin == self._hub.origin:
                self.ignored += 1  # our own echo, or not an event at all
                return
            self.received += 1
            self._hub.publish(event)
        except Exception:  # never raise into Zenoh's thread
            logger.exception("could not take a live event from the bus")

    def close(self) -> None:
        self._unsubscribe()
        self._thread.shutdown(wait=True)
