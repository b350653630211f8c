"""Live ROS 2 ingestion over real Zenoh, for both routes (zenoh-bridge-ros2dds, rmw_zenoh):
the console's start and stop bound a trial, the robot's CDR traffic between them becomes the
trial's summary through the JSON path's own storing, and bad samples are dead-lettered with
their reason while the next good one is still taken."""

from __future__ import annotations

import json
import math
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh
from fastapi.testclient import TestClient
from sqlmodel import select

from analysis.rcm import summarize_trajectory
from app.models import RobotSummary, SummaryStatus, TrialStatus
from hcbench_robot.sim.kinematics import SimResult
from hcbench_ros import keys, messages
from hcbench_ros.config import RosRobot
from hcbench_ros.sim import RosSimPublisher, ros_messages, sim_trajectory
from tests import factories
from tests.app.bus.ros_support import (
    BUS_TIMEOUT_S,
    RosBus,
    console_start,
    console_stop,
    database_for,
    dead_letters,
    decoded,
    make_ros_study,
    ros_block,
    ros_bus,
    short_run,
    summary_of,
    wait_matched,
)
from tests.support.bus import EventLog, ros2_string
from tests.support.databases import backends
from tests.support.waiting import wait_until

__all__ = ["short_run"]  # the session fixture, imported for pytest

BLOCK = zenoh.CongestionControl.BLOCK

HUMAN_TIME_S = 26.0
T0_S = 1_797_000_000.25
"""The robot's clock at the run's first stamp (2026-12-11): unrelated to the server's clock."""

# One bus per route; with PostgreSQL configured, the rmw_zenoh module runs on it.
ROUTES = [
    ("ros2dds", "sqlite"),
    ("rmw_zenoh", "postgresql" if "postgresql" in backends() else "sqlite"),
]


@pytest.fixture(scope="module", params=ROUTES, ids=[route for route, _ in ROUTES])
def bus(
    request: pytest.FixtureRequest,
    tmp_path_factory: pytest.TempPathFactory,
    sqlite_template: Path,
    postgres_database: str | None,
) -> Iterator[RosBus]:
    route, backend = request.param
    tmp = tmp_path_factory.mktemp(f"ros-{route}")
    url = database_for(backend, tmp, sqlite_template, postgres_database)
    with ros_bus(route, url, tmp) as running:
        yield running


def json_twin(
    result: SimResult, robot_id: str, trial_id: int, parameters: dict[str, float]
) -> dict[str, Any]:
    """The JSON path's summary of the same motion: the 50 Hz map-frame poses the odometry
    encodes (``hcbench_ros.sim.sim_trajectory``), figures as ``hcbench_robot`` computes them."""
    trajectory = sim_trajectory(result)
    figures = summarize_trajectory(
        trajectory["robot"],
        trajectory["people"],
        d_safe=parameters["d_safe_m"],
        d_social=parameters["d_social_m"],
    )
    return factories.summary_document(
        robot_id=robot_id,
        trial_id=trial_id,
        duration_s=figures.duration_s,
        path_length_m=figures.path_length_m,
        people=[person.to_dict() for person in figures.people],
        near_speed_samples_mps=list(figures.near_speed_samples_mps),
        v_max_mps=parameters["v_max_mps"],
        trajectory=trajectory,
        extra={"finished": True},
    )


def metrics_of(client: TestClient, headers: dict[str, str], slug: str, trial_id: int) -> Any:
    response = client.get(f"/api/studies/{slug}/trials/{trial_id}/metrics", headers=headers)
    assert response.status_code == 200, response.text
    return response.json()


def test_a_trial_from_ros_traffic_gets_the_json_paths_six_metrics(
    bus: RosBus, short_run: SimResult
) -> None:
    robot_id = f"ros-{bus.route}-a"
    ros = ros_block(bus.route, distro="jazzy")
    robot = RosRobot.model_validate(ros)
    study = make_ros_study(bus, robot_id, ros)
    with bus.db() as db:
        visit = factories.make_visit(db, study)
        factories.make_trial(
            db,
            study,
            kind="human_baseline",
            condition=None,
            scenario="perpendicular",
            visit=visit,
            robot_id=None,
            status=TrialStatus.completed,
            human_time_s=30.0,
        )
        baseline = factories.make_trial(
            db,
            study,
            kind="robot_baseline",
            condition="CADRL",
            scenario="perpendicular",
            robot_id=robot_id,
            status=TrialStatus.completed,
        )
        factories.store_summary(
            db, robot_id=robot_id, trial_id=baseline.id, duration_s=5.0, path_length_m=1.2
        )
        ros_trial = factories.make_trial(
            db, study, condition="CADRL", scenario="perpendicular", visit=visit, robot_id=robot_id
        )
        json_trial = factories.make_trial(
            db,
            study,
            condition="CADRL",
            scenario="perpendicular",
            visit=visit,
            robot_id=robot_id,
            status=TrialStatus.completed,
            human_time_s=HUMAN_TIME_S,
        )
        parameters = study.protocol["parameters"]
        log = EventLog(bus.client.app.state.events)
        traffic = ros_messages(short_run, robot, t0_s=T0_S, goal_status="succeeded")
        per_role = {
            role: sum(1 for topic, *_ in traffic if topic == robot.topic_name(spec))
            for role, spec in robot.topics.roles().items()
        }
        odometry = per_role["odometry"]
        with RosSimPublisher(bus.robot_session, robot, robot_id) as publisher:
            wait_matched(publisher, robot)
            console_start(bus, db, ros_trial)
            # The localiser's map -> odom first (the live map needs it; topics are not ordered
            # among themselves on arrival, and the summary does not depend on it).
            first_tf = next(m for m in traffic if m[0] == "/robot_1/tf")
            publisher.publish_all([first_tf])
            wait_until(
                lambda: decoded(bus, robot_id, "tf") == 1,
                timeout_s=BUS_TIMEOUT_S,
                what="map -> odom",
            )
            publisher.publish_all([m for m in traffic if m is not first_tf])
            wait_until(
                lambda: all(decoded(bus, robot_id, r) == n for r, n in per_role.items()),
                timeout_s=BUS_TIMEOUT_S,
                what=f"the server to decode all {len(traffic)} messages",
            )
            console_stop(bus, db, ros_trial, HUMAN_TIME_S)
            summary = summary_of(bus, ros_trial.id)
        # The JSON path: the writer's own store function, as a summary off the bus is stored.
        factories.store_summary(db, **json_twin(short_run, robot_id, json_trial.id, parameters))

    assert summary.status == SummaryStatus.assigned and summary.robot_id == robot_id
    document = json.loads(summary.raw_payload)
    assert len(document["trajectory"]["robot"]) == odometry  # every pose, none thinned
    topics = {t["topic"]: t for t in document["extra"]["ros"]["topics"]}
    assert topics["/robot_1/odom"]["messages"] == odometry
    assert document["extra"]["ros"]["gaps"] == 0 and document["extra"]["finished"] is True

    ros_result = metrics_of(bus.client, bus.viewer_headers, study.slug, ros_trial.id)
    json_result = metrics_of(bus.client, bus.viewer_headers, study.slug, json_trial.id)
    assert ros_result["figures_from"] == json_result["figures_from"] == "trajectory"
    for name, metric in json_result["metrics"].items():
        assert metric["reason"] is None, (name, metric)  # all six have a value
        # The reference is the JSON path on the same motion (sim_trajectory's 50 Hz poses).
        assert ros_result["metrics"][name]["value"] == pytest.approx(metric["value"], abs=1e-9)
    for name, value in json_result["inputs"].items():
        if isinstance(value, float):
            assert ros_result["inputs"][name] == pytest.approx(value, abs=1e-9), name
    for name, extra in json_result["extras"].items():
        if isinstance(extra.get("value"), float):
            assert ros_result["extras"][name]["value"] == pytest.approx(extra["value"], abs=1e-9)
    # The motion passes within d_safe: the hazard and social zones are part of the comparison.
    assert 0 < json_result["extras"]["min_distance_m"]["value"] < parameters["d_safe_m"]
    assert 0 < json_result["metrics"]["R_haza"]["value"] < 1

    # The live map got the odometry as telemetry, in the map frame once /tf gave map -> odom.
    telemetry = wait_until(
        lambda: (
            len(
                found := [
                    e for e in log.of_type("robot.telemetry") if e.data["robot_id"] == robot_id
                ]
            )
            == odometry
            and found
        ),
        timeout_s=BUS_TIMEOUT_S,
        what="one telemetry event per odometry message (thinning is off in the tests)",
    )
    log.unsubscribe()
    _t, x, y, theta = sim_trajectory(short_run)["robot"][-1]
    last = telemetry[-1].data
    assert last["pose"] == pytest.approx({"x": x, "y": y, "theta": theta}, abs=1e-9)
    assert last["trial_id"] == ros_trial.id and last["people"][0]["track_id"] == "p1"


WRONG_HASH = "RIHS01_" + "ab" * 32


def test_bad_samples_are_dead_lettered_with_their_reason_and_nothing_stalls(
    bus: RosBus, short_run: SimResult
) -> None:
    robot_id = f"ros-{bus.route}-b"
    ros = ros_block(bus.route)
    robot = RosRobot.model_validate(ros)
    make_ros_study(bus, robot_id, ros)
    odom, tf = "/robot_1/odom", "/robot_1/tf"
    good = messages.encode(
        messages.odometry(T0_S, 1.0, 2.0, 0.5), "nav_msgs/msg/Odometry", robot.distro
    )
    with RosSimPublisher(bus.robot_session, robot, robot_id) as publisher:
        wait_matched(publisher, robot)
        publisher.publish_encoded(odom, good[:20])  # truncated CDR
        publisher.publish_encoded(tf, ros2_string("not a transform"))  # another type's CDR
        if bus.route == "rmw_zenoh":
            # Odometry's CDR on a key announcing another type hash.
            wrong_key = keys.data_key(
                "rmw_zenoh", topic=odom, msgtype="nav_msgs/msg/Odometry", type_hash=WRONG_HASH
            )
            bus.robot_session.put(wrong_key, good, congestion_control=BLOCK)
        publisher.publish_encoded(odom, good)  # after the bad ones: still taken
        wait_until(
            lambda: decoded(bus, robot_id, "odometry") == 1,
            timeout_s=BUS_TIMEOUT_S,
            what="the good odometry after the bad samples",
        )
        expected_letters = 3 if bus.route == "rmw_zenoh" else 2
        letters = wait_until(
            lambda: len(found := dead_letters(bus, robot_id)) >= expected_letters and found,
            timeout_s=BUS_TIMEOUT_S,
            what=f"{expected_letters} dead letters",
        )
        odom_key = publisher.keys[odom]
    assert len(letters) == expected_letters
    truncated = next(letter for letter in letters if letter.raw_size == 20)
    assert truncated.key == odom_key and bytes(truncated.raw) == good[:20]
    assert truncated.reason.startswith(f"{odom}: ") and "nav_msgs/msg/Odometry" in truncated.reason
    (not_tf,) = [letter for letter in letters if letter.reason.startswith(f"{tf}: ")]
    assert "tf2_msgs/msg/TFMessage" in not_tf.reason
    if bus.route == "rmw_zenoh":
        expected = messages.type_hash("nav_msgs/msg/Odometry", robot.distro)
        (mismatch,) = [letter for letter in letters if letter.reason.startswith("expected ")]
        assert mismatch.reason.startswith(
            f"expected nav_msgs/msg/Odometry ({expected}), got nav_msgs/msg/Odometry "
            f"({WRONG_HASH}) on {odom}"
        )
        assert mismatch.key == wrong_key and mismatch.raw_size == len(good)
    health = bus.client.get("/healthz").json()["bus"]["ros"]
    assert health["dead_letters"] >= expected_letters and health["dropped_queue_full"] == 0


def test_a_goal_outside_any_trial_is_stored_unassigned(bus: RosBus, short_run: SimResult) -> None:
    robot_id = f"ros-{bus.route}-c"
    # A Humble robot: rmw_zenoh keys say TypeHashNotSupported, which is accepted.
    ros = ros_block(bus.route, distro="humble")
    robot = RosRobot.model_validate(ros)
    make_ros_study(bus, robot_id, ros)
    *motion, final_status = ros_messages(
        short_run, robot, t0_s=T0_S + 100, goal_id=uuid.uuid4().bytes
    )
    odometry = sum(1 for topic, *_ in motion if topic == "/robot_1/odom")
    with RosSimPublisher(bus.robot_session, robot, robot_id) as publisher:
        wait_matched(publisher, robot)
        publisher.publish_all(motion)
        # Zenoh calls each subscriber's callback on a thread of its own: the order between
        # topics is not kept. A robot driving in real time sends its goal's end tens of
        # milliseconds after the last odometry; published as fast as the bus takes them, the
        # end is sent once the motion is in.
        wait_until(
            lambda: decoded(bus, robot_id, "odometry") == odometry,
            timeout_s=BUS_TIMEOUT_S,
            what="the motion before the goal's end",
        )
        publisher.publish_all([final_status])

        def stored() -> RobotSummary | None:
            with bus.db() as db:
                query = select(RobotSummary).where(RobotSummary.robot_id == robot_id)
                return db.exec(query).first()

        summary = wait_until(stored, timeout_s=BUS_TIMEOUT_S, what="the goal's own summary")
    assert summary.status == SummaryStatus.unassigned and summary.trial_id is None
    assert "running no trial" in (summary.status_reason or "")
    document = json.loads(summary.raw_payload)
    (run,) = document["extra"]["ros"]["runs"]
    assert run["final_status"] == "succeeded"
    assert document["duration_s"] == pytest.approx(short_run.robot[-1][0], abs=1e-6)
    assert math.isfinite(document["path_length_m"])


def test_lost_samples_are_reported_as_sequence_gaps(bus: RosBus, short_run: SimResult) -> None:
    # Only rmw_zenoh's attachment carries sequence numbers: the same loss on the ros2dds route
    # (whose bridge sends no attachment) cannot be seen, and no gap is made up.
    expected_gaps = (2, 4) if bus.route == "rmw_zenoh" else (0, 0)
    robot_id = f"ros-{bus.route}-d"
    ros = ros_block(bus.route)
    robot = RosRobot.model_validate(ros)
    make_ros_study(bus, robot_id, ros)
    odom = "/robot_1/odom"
    *motion, final_status = ros_messages(
        short_run, robot, t0_s=T0_S + 200, goal_id=uuid.uuid4().bytes
    )
    odometry = [m for m in motion if m[0] == odom]
    # Sequence numbers the network "lost": one jump of three, one of one.
    lost = {5, 6, 7, 20}
    gid = bytes(range(16))
    with RosSimPublisher(bus.robot_session, robot, robot_id) as publisher:
        wait_matched(publisher, robot)
        publisher.publish_all([m for m in motion if m[0] != odom])
        for seq, (_topic, msgtype, t_ns, message) in enumerate(odometry, start=1):
            if seq not in lost:
                # BLOCK as the publishers do: Zenoh's default drops samples of a burst on a
                # busy machine, and only the numbers in `lost` may be missing.
                bus.robot_session.put(
                    publisher.keys[odom],
                    messages.encode(message, msgtype, robot.distro),
                    attachment=(
                        keys.make_attachment(seq, t_ns, gid) if bus.route == "rmw_zenoh" else None
                    ),
                    congestion_control=BLOCK,
                )
        wait_until(
            lambda: decoded(bus, robot_id, "odometry") == len(odometry) - len(lost),
            timeout_s=BUS_TIMEOUT_S,
            what="the odometry that was not lost",
        )
        publisher.publish_all([final_status])

        def stored() -> RobotSummary | None:
            with bus.db() as db:
                query = select(RobotSummary).where(RobotSummary.robot_id == robot_id)
                return db.exec(query).first()

        summary = wait_until(stored, timeout_s=BUS_TIMEOUT_S, what="the goal's own summary")
    document = json.loads(summary.raw_payload)
    ros_extra = document["extra"]["ros"]
    topics = {t["topic"]: t for t in ros_extra["topics"]}
    # rmw_zenoh: two jumps in the numbers (gaps), four numbers never received (missing).
    assert (topics[odom]["gaps"], topics[odom]["missing"]) == expected_gaps
    assert topics[odom]["messages"] == len(odometry) - len(lost)
    assert (ros_extra["gaps"], ros_extra["missing"]) == expected_gaps
    assert len(document["trajectory"]["robot"]) == len(odometry) - len(lost)
    # The robot's ROS report counts them the same way.
    report = bus.client.get(f"/api/robots/{robot_id}/ros", headers=bus.viewer_headers).json()
    (line,) = [t for t in report["topics"] if t["role"] == "odometry"]
    assert (line["gaps"], line["missing"]) == expected_gaps
    assert line["decoded"] == len(odometry) - len(lost)
