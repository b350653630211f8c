"""The simulated robot over real Zenoh: it obeys control, resynchronizes, and reports."""

from __future__ import annotations

from collections.abc import Iterator

import pytest
from fastapi.testclient import TestClient
from sqlmodel import Session, select

from app.models import RobotSummary, Study, Trial, TrialStatus
from app.services.robot_context import trial_command_context
from hcbench_robot.client import RobotClient
from hcbench_robot.sim.agent import SimulatedRobot
from tests import factories
from tests.support.bus import EventLog
from tests.support.waiting import wait_until


@pytest.fixture
def study(db: Session) -> Study:
    return factories.make_carton_study(db)


@pytest.fixture
def sim(robot: RobotClient) -> Iterator[SimulatedRobot]:
    simulated = SimulatedRobot(robot, speed=0, report=lambda _line: None)
    yield simulated
    simulated.wait_idle(10)


def start(client: TestClient, db: Session, trial: Trial, command: str = "start") -> None:
    client.app.state.robot_commands.send("robot-1", command, trial_command_context(db, trial))


def stored(db: Session) -> list[RobotSummary]:
    db.expire_all()
    return list(db.exec(select(RobotSummary)))


def test_a_started_trial_is_run_and_its_summary_attached(
    bus_client: TestClient, sim: SimulatedRobot, db: Session, study: Study
) -> None:
    log = EventLog(bus_client.app.state.events)
    sim.listen()
    trial = factories.make_trial(
        db, study, condition="MB", scenario="perpendicular", status=TrialStatus.running
    )
    start(bus_client, db, trial)

    assert sim.runs_reported.acquire(timeout=30)
    (ack,) = sim.acks
    assert ack is not None and ack.outcome == "stored" and ack.trial_id == trial.id
    (summary,) = stored(db)
    assert summary.has_trajectory and summary.disagreements == []
    assert summary.computed is not None
    assert summary.computed["duration_s"] == pytest.approx(summary.duration_s)
    # Telemetry at 10 Hz of simulated time: about ten messages per simulated second.
    relayed = wait_until(
        lambda: len(log.of_type("robot.telemetry")) >= summary.duration_s * 10 - 1 and log,
        what="the run's telemetry",
    )
    assert all(e.data["trial_id"] == trial.id for e in relayed.of_type("robot.telemetry"))


def test_stop_ends_the_run_early_and_abort_sends_nothing(
    bus_client: TestClient, robot: RobotClient, db: Session, study: Study
) -> None:
    slow = SimulatedRobot(robot, speed=20, report=lambda _line: None)
    slow.listen()
    trial = factories.make_trial(db, study, status=TrialStatus.running)
    start(bus_client, db, trial)
    wait_until(lambda: slow._running_trial == trial.id, what="the run to start")
    start(bus_client, db, trial, "stop")
    assert slow.runs_reported.acquire(timeout=20)
    (summary,) = stored(db)
    assert summary.trial_id == trial.id and summary.duration_s < 20  # a full run is ~80 s

    trial.status = TrialStatus.completed  # one running trial per robot at any moment
    db.add(trial)
    db.commit()
    other = factories.make_trial(db, study, status=TrialStatus.running)
    start(bus_client, db, other)
    wait_until(lambda: slow._running_trial == other.id, what="the second run to start")
    start(bus_client, db, other, "abort")
    slow.wait_idle(20)
    assert len(stored(db)) == 1


def test_a_restarted_robot_resumes_the_running_trial(
    bus_client: TestClient, sim: SimulatedRobot, db: Session, study: Study
) -> None:
    trial = factories.make_trial(
        db, study, kind="robot_baseline", condition="SNL", status=TrialStatus.running
    )
    sim.listen()  # asks the assignment queryable first
    assert sim.runs_reported.acquire(timeout=30)
    (summary,) = stored(db)
    assert summary.trial_id == trial.id and summary.people == []  # nobody in a baseline


def test_a_start_during_a_run_waits_for_it_and_an_abort_before_it_runs_drops_it(
    bus_client: TestClient, robot: RobotClient, db: Session, study: Study
) -> None:
    """The console starts the next trial once it sees the summary, which the server stores
    before the robot has its ack: a start that comes while a run is ending runs after it
    (this was ignored, and the next trial never got a summary)."""
    lines: list[str] = []
    slow = SimulatedRobot(robot, speed=20, report=lines.append)
    slow.listen()
    first = factories.make_trial(db, study, status=TrialStatus.running)
    start(bus_client, db, first)
    wait_until(lambda: slow._running_trial == first.id, what="the first run to start")
    second = factories.make_trial(db, study, status=TrialStatus.planned)
    start(bus_client, db, second)  # while the first runs
    wait_until(lambda: slow._next is not None, what="the second start to be taken")
    assert slow._running_trial == first.id
    start(bus_client, db, first, "stop")
    assert slow.runs_reported.acquire(timeout=20)  # the first run's summary
    wait_until(lambda: slow._running_trial == second.id, what="the second run to start")
    first.status, second.status = TrialStatus.completed, TrialStatus.running
    db.add_all([first, second])
    db.commit()

    third = factories.make_trial(db, study, status=TrialStatus.planned)
    start(bus_client, db, third)
    wait_until(lambda: slow._next is not None, what="the third start to be taken")
    start(bus_client, db, third, "abort")  # before it ran: it never will
    wait_until(lambda: slow._next is None, what="the third start to be dropped")
    start(bus_client, db, second, "stop")
    assert slow.runs_reported.acquire(timeout=20)
    slow.wait_idle(20)
    assert [s.trial_id for s in stored(db)] == [first.id, second.id]
    assert any(f"abort trial {third.id} before it ran" in line for line in lines)
