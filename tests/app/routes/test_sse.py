"""The live event log, stream scoping and telemetry thinning."""

from __future__ import annotations

from app.events import Event
from app.services.live import EventLog, StreamScope, _Thinner, sse_message


def event(
    kind: str = "trial.running", study: str = "s", session_id: int | None = 1, **data
) -> Event:  # type: ignore[no-untyped-def]
    return Event(type=kind, study=study, session_id=session_id, data=data)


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


def test_scope_filters_by_study_and_session() -> None:
    study_scope, session_scope = StreamScope("s"), StreamScope("s", 1)
    assert study_scope.wants(event(session_id=2))
    assert not study_scope.wants(event(study="other"))
    assert session_scope.wants(event(session_id=1))
    assert session_scope.wants(event(session_id=None))  # study-wide news, e.g. a robot status
    assert not session_scope.wants(event(session_id=2))


def test_thinner_sends_at_most_one_per_interval_and_ends_on_the_newest() -> None:
    thinner = _Thinner(0.1)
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
        sse_message("state", {"a": 1}, event_id="42") == 'id: 42\nevent: state\ndata: {"a": 1}\n\n'
    )
