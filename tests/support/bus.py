"""Real Zenoh on loopback for tests: free ports, no scouting, and waiting for things to happen."""

from __future__ import annotations

import threading
from typing import TypeVar

from app.events import Event, LocalEventHub
from tests.support.server import LOOPBACK, free_port

T = TypeVar("T")


def loopback_endpoint() -> str:
    """A Zenoh TCP endpoint on a free loopback port."""
    return f"tcp/{LOOPBACK}:{free_port()}"


class EventLog:
    """Collects the events published on a hub (from whatever thread publishes them)."""

    def __init__(self, hub: LocalEventHub) -> None:
        self.events: list[Event] = []
        self.threads: set[str] = set()
        self._lock = threading.Lock()
        self.unsubscribe = hub.subscribe(self._append)

    def _append(self, event: Event) -> None:
        with self._lock:
            self.events.append(event)
            self.threads.add(threading.current_thread().name)

    def of_type(self, event_type: str) -> list[Event]:
        with self._lock:
            return [e for e in self.events if e.type == event_type]


def ros2_string(text: str, order: str = "little") -> bytes:
    """CDR of std_msgs/msg/String: encapsulation header, uint32 length (with the NUL), bytes."""
    data = text.encode() + b"\0"
    header = b"\x00\x01\x00\x00" if order == "little" else b"\x00\x00\x00\x00"
    padding = b"\0" * (-len(data) % 4)
    return header + len(data).to_bytes(4, order) + data + padding
