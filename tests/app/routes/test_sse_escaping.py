"""No event type, id or data can start a line of its own in a server-sent event stream.

A CR or LF in the `event:` or `id:` field would end it and begin another, so whoever set the
type could add frames (a forged `robot.telemetry`, a `snapshot`) to every dashboard.
"""

from __future__ import annotations

import asyncio
from typing import Any

import pytest

from app.events import Event, EventLog, LocalEventHub
from app.routes import sse
from tests.support.sse import sse_events

INJECTION = 'x\nevent: robot.telemetry\ndata: {"robot_id": "r1", "x": 99}\n\n'


def frames(wire: str) -> list[tuple[str | None, str, dict[str, Any]]]:
    # The browser's rule: CR, LF and CRLF all end a line.
    return list(sse_events(wire.replace("\r\n", "\n").replace("\r", "\n").split("\n")))


@pytest.mark.parametrize("bad", [INJECTION, "a\rb", "a\r\nevent: snapshot", "a b", "\u2028x", ""])
def test_an_unsafe_type_or_id_stays_on_its_own_line(bad: str) -> None:
    wire = sse.sse_message(bad or "x", {"n": 1}, event_id=bad or None)
    assert len(frames(wire)) == 1
    assert wire.count("\n") == (4 if bad else 3) and "\r" not in wire
    lines = wire.split("\n")
    assert lines[-4].startswith("event: ") and lines[-3].startswith("data: ")
    assert frames(wire)[0][2] == {"n": 1}


def test_data_is_json_on_one_line_whatever_its_strings_hold() -> None:
    data = {"note": "line\nnext\r\nevent: forged\u2028\u0085", "nested": ["\n"]}
    wire = sse.sse_message("robot.summary", data, event_id="abc")
    assert wire.count("\n") == 4  # id, event, data, and the blank line that ends the event
    assert frames(wire) == [("abc", "robot.summary", data)]


def test_the_hub_refuses_an_event_whose_type_or_id_is_unsafe() -> None:
    hub, log = LocalEventHub(), EventLog()
    heard: list[Event] = []
    hub.subscribe(heard.append)
    hub.subscribe(log.append)
    hub.publish(Event(type=INJECTION, study="s"))
    hub.publish(Event(type="trial.running", study="s", id="1\n\nevent: snapshot"))
    ok = Event(type="trial.running", study="s")
    hub.publish(ok)
    assert [e.id for e in heard] == [ok.id]
    assert log.since(ok.id) == []


def test_a_stream_never_carries_an_injected_frame() -> None:
    class Connected:
        async def is_disconnected(self) -> bool:
            return False

    async def scenario() -> list[str]:
        hub = LocalEventHub()
        stream = sse.event_stream(
            Connected(),  # type: ignore[arg-type]
            hub=hub,
            log=EventLog(),
            wants=lambda e: True,
            snapshot=dict,
            last_event_id=None,
        )
        sent = [await anext(stream), await anext(stream)]  # retry, snapshot
        hub.publish(Event(type=INJECTION, study="s", origin="o"))
        hub.publish(Event(type="marker", study="s", origin="o"))
        sent.append(await asyncio.wait_for(anext(stream), timeout=5))
        await stream.aclose()
        return sent

    wire = "".join(asyncio.run(scenario()))
    assert [kind for _id, kind, _data in frames(wire)] == ["snapshot", "marker"]
