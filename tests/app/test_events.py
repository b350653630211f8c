"""The in-process event hub and the log the live streams replay from."""

from __future__ import annotations

from app.events import Event, EventLog, LocalEventHub


def event(kind: str = "trial.running", **data: object) -> Event:
    return Event(type=kind, study="s", session_id=1, data=dict(data))


def test_log_replays_what_came_after_an_id_and_forgets_old_ids() -> None:
    log = EventLog(size=3)
    first, second, third, fourth = (event() for _ in range(4))
    for e in (first, second, third):
        log.append(e)
    assert log.since(first.id) == [second, third]
    assert log.since(third.id) == []
    log.append(fourth)  # pushes the first one out
    assert log.since(first.id) is None
    assert log.since("never-seen") is None


def test_telemetry_is_not_replayed() -> None:
    log = EventLog()
    anchor = event()
    log.append(anchor)
    log.append(event("robot.telemetry", robot_id="r1"))
    assert log.since(anchor.id) == []


def test_hub_stamps_its_origin_and_survives_a_broken_listener() -> None:
    hub, received = LocalEventHub(origin="a"), []

    def broken(_event: Event) -> None:
        raise RuntimeError("boom")

    hub.subscribe(broken)
    unsubscribe = hub.subscribe(received.append)
    hub.publish(event())
    assert [e.origin for e in received] == ["a"]
    unsubscribe()
    hub.publish(event())
    assert len(received) == 1
