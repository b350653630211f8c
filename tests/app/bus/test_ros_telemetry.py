"""The live map's telemetry from a ROS 2 robot's odometry and people, thinned per robot as JSON
telemetry is (``HCBENCH_ROBOT_TELEMETRY_EVENT_HZ``), without a bus: the samples go into
:class:`~app.bus.ros_ingest.RosIngest`'s queue as Zenoh's callbacks put them there, and the
ingest's clock is a stand-in the test moves, so which samples are relayed is exact."""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from types import SimpleNamespace

import pytest
import sqlalchemy as sa
from sqlmodel import Session

from app.bus import ros_ingest
from app.bus.ros_ingest import RosIngest, RosSample
from app.events import Event
from app.services.protocols import load_template
from hcbench_ros import keys, messages
from hcbench_ros.config import RosRobot
from hcbench_wire.clock import utcnow
from hcbench_wire.keys import RobotKeys
from tests import factories
from tests.support.waiting import wait_until

ROBOT_ID = "ros-thin-1"
EVENT_HZ = 4.0
"""One event per 0.25 s and robot: the stand-in clock moves in 1/16 s, exact in binary."""
STEP_S = 1 / 16
T0_S = 1_797_000_000.0
_slugs = itertools.count(1)


class Clock:
    """``time.monotonic`` for the ingest module only, moved by the test."""

    def __init__(self) -> None:
        self.now = 1000.0

    def monotonic(self) -> float:
        return self.now


@pytest.fixture
def clock(monkeypatch: pytest.MonkeyPatch) -> Clock:
    stand_in = Clock()
    monkeypatch.setattr(ros_ingest, "time", SimpleNamespace(monotonic=stand_in.monotonic))
    return stand_in


@pytest.fixture
def ingest(engine: sa.Engine, clock: Clock) -> Iterator[tuple[RosIngest, list[Event]]]:
    robot = RosRobot(route="rmw_zenoh", namespace="/robot_1")
    protocol = load_template("carton-task").model_copy(update={"robot_id": ROBOT_ID, "ros": robot})
    with Session(engine) as db:
        study = factories.make_study(
            db, slug=f"ros-thin-{next(_slugs)}", conditions=list(protocol.conditions)
        )
        study.protocol, study.frozen_at = protocol.document(), utcnow()
        db.add(study)
        db.commit()
    events: list[Event] = []
    running = RosIngest(
        engine=engine,
        keys=RobotKeys(),
        summaries=lambda _message: True,
        dead_letters=lambda letter: pytest.fail(f"unexpected dead letter: {letter.reason}"),
        telemetry=events.append,
        seen=lambda _robot_id, _at: None,
        trial_of=lambda _robot_id: None,
        events_per_robot_hz=EVENT_HZ,
    )
    running.start()  # reads the frozen protocol's ros block; no bus: nothing is subscribed
    try:
        yield running, events
    finally:
        running.stop()


def offer(ingest: RosIngest, role: str, topic: str, msgtype: str, message: object) -> None:
    """One sample as the subscriber's callback queues it, then wait until it is decoded."""
    robot = RosRobot(route="rmw_zenoh", namespace="/robot_1")
    before = ingest.counters["decoded"]
    ingest.queue.offer(
        RosSample(
            robot_id=ROBOT_ID,
            role=role,
            key=keys.data_key("rmw_zenoh", topic=topic, msgtype=msgtype, distro=robot.distro),
            payload=messages.encode(message, msgtype, robot.distro),
            attachment=None,
            received_at=utcnow(),
        )
    )
    wait_until(lambda: ingest.counters["decoded"] == before + 1, what=f"the {role} sample")


def test_odometry_is_relayed_at_most_at_the_event_rate_with_the_latest_people(
    ingest: tuple[RosIngest, list[Event]], clock: Clock
) -> None:
    running, events = ingest
    assert running.health()["robots"] == [ROBOT_ID]
    offer(
        running,
        "people",
        "/robot_1/people",
        "people_msgs/msg/People",
        messages.people(T0_S, "map", [("alice", 2.0, 1.0)]),
    )
    # 16 odometry messages 1/16 s apart on the ingest's clock: 0, 0.25, 0.5, 0.75 s go out.
    for k in range(16):
        clock.now = 1000.0 + k * STEP_S
        offer(
            running,
            "odometry",
            "/robot_1/odom",
            "nav_msgs/msg/Odometry",
            messages.odometry(T0_S + k * STEP_S, 0.1 * k, 0.0, 0.0, vx=1.6),
        )
    relayed = [e for e in events if e.type == "robot.telemetry"]
    assert [round(e.data["pose"]["x"], 9) for e in relayed] == [0.0, 0.4, 0.8, 1.2]
    assert running.counters["telemetry_relayed"] == 4 and running.counters["decoded"] == 17
    # Every event carries the robot's id and the latest people, in the map frame.
    assert {e.data["robot_id"] for e in relayed} == {ROBOT_ID}
    assert relayed[-1].data["people"] == [{"track_id": "alice", "x": 2.0, "y": 1.0}]
    assert relayed[-1].data["velocity"]["linear_mps"] == pytest.approx(1.6)
