"""A ROS 2 robot on real Zenoh for the live-ingestion tests (issue 15).

A zenoh-python session in router mode stands in for zenohd; the app connects to it as a
client, and so does the "robot" (an :class:`~hcbench_ros.sim.RosSimPublisher`), all on
127.0.0.1 with scouting off. One :func:`ros_bus` per test module and route: the app, the
router and the database are shared by the module's tests (each makes its own study).
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import sqlalchemy as sa
import zenoh
from fastapi.testclient import TestClient
from sqlmodel import Session, select

from app.bus.bridge import RobotBridge
from app.config import Settings
from app.db import make_engine
from app.main import create_app
from app.models import RobotDeadLetter, RobotSummary, Study, Trial, TrialStatus
from app.services.protocols import load_template
from app.services.robot_context import trial_command_context
from app.services.studies import freeze_protocol
from hcbench_robot.sim.kinematics import CartonTaskSim, SimResult, SimTask
from hcbench_ros.config import RosRobot
from hcbench_wire.clock import utcnow
from hcbench_wire.zenoh_config import close_quietly, open_session
from tests import factories
from tests.support.bus import loopback_endpoint
from tests.support.databases import fresh_sqlite_copy, truncate_all
from tests.support.waiting import wait_until

TEST_SECRET = "test-secret-key-that-is-long-enough-0123456789"
BUS_TIMEOUT_S = 20.0
"""Waiting for the bus: subscribers matching, a few hundred samples decoded, a summary stored."""
WINDOW_SAMPLES = 60
"""The motion published: 6 s of the simulated run (10 Hz samples), 50 Hz odometry."""
_slugs = itertools.count(1)


@dataclass
class RosBus:
    """The app with its bus, the stand-in router and a robot's client session."""

    route: str
    client: TestClient
    engine: sa.Engine
    robot_session: zenoh.Session
    viewer_headers: dict[str, str]
    """A viewer's bearer token (one per module: hashing a password costs a second)."""

    @property
    def bridge(self) -> RobotBridge:
        return self.client.app.state.robot_bridge  # type: ignore[attr-defined]

    def db(self) -> Session:
        return Session(self.engine, expire_on_commit=False)


def database_for(
    backend: str, tmp: Path, sqlite_template: Path, postgres_database: str | None
) -> str:
    if backend == "postgresql" and postgres_database is not None:
        truncate_all(postgres_database)
        return postgres_database
    return fresh_sqlite_copy(sqlite_template, tmp)


@contextmanager
def ros_bus(route: str, database_url: str, data_dir: Path) -> Iterator[RosBus]:
    endpoint = loopback_endpoint()
    router = open_session(mode="router", listen=[endpoint])
    robot_session = None
    engine = make_engine(database_url)
    try:
        settings = Settings(
            environment="test",
            database_url=database_url,
            secret_key=TEST_SECRET,
            data_dir=data_dir,
            zenoh_enabled=True,
            zenoh_mode="client",
            zenoh_listen=[],
            zenoh_connect=[endpoint],
            zenoh_retry_max_s=0.5,
            robot_telemetry_event_hz=0.0,
        )
        with TestClient(create_app(settings), base_url="http://127.0.0.1") as client:
            robot_session = open_session(mode="client", connect=[endpoint])
            with Session(engine) as db:
                viewer = factories.make_user(db, "viewer")
                headers = factories.bearer(factories.make_token(db, viewer))
            yield RosBus(route, client, engine, robot_session, headers)
    finally:
        close_quietly(robot_session)
        close_quietly(router)
        engine.dispose()


def ros_block(route: str, **changes: Any) -> dict[str, Any]:
    """The protocol's ros block of a robot under /robot_1 on ``route``."""
    return {"route": route, "namespace": "/robot_1", **changes}


def make_ros_study(bus: RosBus, robot_id: str, ros: dict[str, Any]) -> Study:
    """A frozen carton-task study whose robot ``robot_id`` is a ROS 2 robot; the bus knows it."""
    protocol = load_template("carton-task").model_copy(
        update={"robot_id": robot_id, "ros": RosRobot.model_validate(ros)}
    )
    with bus.db() as db:
        study = factories.make_study(
            db, slug=f"ros-{next(_slugs)}", conditions=list(protocol.conditions)
        )
        study.protocol = protocol.document()
        freeze_protocol(db, study=study, actor=None)
        db.commit()
    bus.bridge.ros.refresh()  # what the periodic poll does within ROS_REFRESH_EVERY_S
    return study


def console_start(bus: RosBus, db: Session, trial: Trial) -> None:
    """What the console does on Start: mark the trial running, tell its robot."""
    trial.status, trial.started_at = TrialStatus.running, utcnow()
    db.add(trial)
    db.commit()
    assert trial.robot_id is not None
    bus.bridge.commands.send(trial.robot_id, "start", trial_command_context(db, trial))


def console_stop(bus: RosBus, db: Session, trial: Trial, human_time_s: float) -> None:
    trial.status, trial.human_time_s = TrialStatus.completed, human_time_s
    db.add(trial)
    db.commit()
    assert trial.robot_id is not None
    bus.bridge.commands.send(trial.robot_id, "stop", trial_command_context(db, trial))


def summary_of(bus: RosBus, trial_id: int) -> RobotSummary:
    def find() -> RobotSummary | None:
        with bus.db() as db:
            return db.exec(select(RobotSummary).where(RobotSummary.trial_id == trial_id)).first()

    return wait_until(find, timeout_s=BUS_TIMEOUT_S, what=f"the summary of trial {trial_id}")


def dead_letters(bus: RosBus, robot_id: str) -> list[RobotDeadLetter]:
    with bus.db() as db:
        query = select(RobotDeadLetter).where(
            RobotDeadLetter.robot_id == robot_id, RobotDeadLetter.channel == "ros"
        )
        return list(db.exec(query.order_by(RobotDeadLetter.id)))


def decoded(bus: RosBus, robot_id: str, role: str) -> int:
    feed = bus.bridge.ros._feeds.get(robot_id)
    counts = feed.counts.get(role) if feed is not None else None
    return counts.decoded if counts is not None else 0


def wait_matched(publisher: Any, robot: RosRobot) -> None:
    """Until the server's subscribers match every topic the robot publishes."""
    topics = list(publisher.keys)
    wait_until(
        lambda: all(publisher.matching(topic) for topic in topics),
        timeout_s=BUS_TIMEOUT_S,
        what=f"the server to subscribe to {topics}",
    )


@pytest.fixture(scope="session")
def short_run() -> SimResult:
    """6 s of a simulated carton-task run around the robot's closest approach to the person
    (so the social and hazard zones count), times from 0, ending with the goal reached."""
    protocol = load_template("carton-task")
    scenario = next(s for s in protocol.scenarios if s.code == "perpendicular")
    task = SimTask(
        waypoints=dict(scenario.waypoints),
        room=(protocol.parameters.room_width_m, protocol.parameters.room_length_m),
        v_max_mps=protocol.parameters.v_max_mps,
        a_max_mps2=protocol.parameters.a_max_mps2,
        round_trips=1,
        profile="CADRL",
        seed=2,  # passes within d_safe of the person (0.18 m), without a collision
    )
    result = CartonTaskSim(task).run()
    assert result.person, "the condition run has a person"
    distances = [
        ((r[1] - p[1]) ** 2 + (r[2] - p[2]) ** 2) ** 0.5
        for r, p in zip(result.robot, result.person, strict=True)
    ]
    closest = distances.index(min(distances))
    start = max(0, min(closest - WINDOW_SAMPLES // 2, len(result.robot) - WINDOW_SAMPLES))
    window = slice(start, start + WINDOW_SAMPLES)
    t0 = result.robot[start][0]
    return dataclasses.replace(
        result,
        robot=[[t - t0, x, y, theta] for t, x, y, theta in result.robot[window]],
        person=[[t - t0, x, y] for t, x, y in result.person[window]],
        finished=True,
        collisions=0,
    )
