"""The robot registry: last seen, online or offline, the trial each robot runs."""

from __future__ import annotations

from datetime import timedelta

from sqlmodel import Session

from app.models import TrialStatus
from app.services.robots import assignment_for, list_robots, record_presence
from hcbench_wire.clock import utcnow
from tests import factories


def test_robots_heard_from_or_expected_by_a_protocol_are_listed(db: Session) -> None:
    study = factories.make_carton_study(db, robot_id="robot-1")
    trial = factories.make_trial(db, study, status=TrialStatus.running)
    now = utcnow()
    record_presence(
        db, {"robot-1": (now, "telemetry"), "robot-7": (now - timedelta(minutes=5), "summary")}
    )

    robots = {r.robot_id: r for r in list_robots(db, now=now, offline_after_s=10)}

    assert list(robots) == ["robot-1", "robot-7"]
    one = robots["robot-1"]
    assert one.online and one.last_channel == "telemetry" and one.expected_by == [study.slug]
    assert one.current_trial is not None
    assert one.current_trial["trial_id"] == trial.id and one.current_trial["condition"] == "SNL"
    assert not robots["robot-7"].online and robots["robot-7"].current_trial is None


def test_a_robot_named_by_a_protocol_but_never_heard_from_is_offline(db: Session) -> None:
    study = factories.make_carton_study(db, robot_id="turtle")
    (robot,) = list_robots(db, now=utcnow(), offline_after_s=10)
    assert (robot.robot_id, robot.online, robot.last_seen_at) == ("turtle", False, None)
    assert robot.expected_by == [study.slug]


def test_presence_keeps_the_latest_sighting(db: Session) -> None:
    now = utcnow()
    record_presence(db, {"r": (now, "telemetry")})
    record_presence(db, {"r": (now - timedelta(seconds=3), "summary")})  # older: ignored
    (robot,) = list_robots(db, now=now, offline_after_s=10)
    assert robot.last_seen_at == now and robot.last_channel == "telemetry"


def test_the_assignment_is_the_running_trial_with_its_context(db: Session) -> None:
    study = factories.make_carton_study(db)
    assert assignment_for(db, "robot-1") is None
    trial = factories.make_trial(db, study, status=TrialStatus.running)
    assignment = assignment_for(db, "robot-1")
    assert assignment is not None
    assert assignment["trial_id"] == trial.id and assignment["protocol"]["v_max_mps"] == 0.3
    assert assignment["started_at"] is not None
    assert assignment_for(db, "robot-2") is None
