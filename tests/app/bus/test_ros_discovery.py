"""What a ROS 2 robot offers, from its liveliness tokens over real Zenoh (both routes), as the
experimenter reads it: per configured topic "publishing ... as ...", "offered as X, the
protocol expects Y" or "no ... topic found", on GET /api/robots/{robot_id}/ros."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from markupsafe import escape

from app.bus.ros_ingest import discovery_lines
from hcbench_ros import keys, messages
from hcbench_ros.config import RosRobot
from hcbench_ros.sim import RosSimPublisher
from tests.app.bus.ros_support import (
    BUS_TIMEOUT_S,
    RosBus,
    database_for,
    make_ros_study,
    ros_block,
    ros_bus,
)
from tests.support.databases import backends
from tests.support.waiting import wait_until

ROUTES = [
    ("ros2dds", "postgresql" if "postgresql" in backends() else "sqlite"),
    ("rmw_zenoh", "sqlite"),
]
PEOPLE = "people_msgs/msg/People"
AGENTS = "hunav_msgs/msg/Agents"
STATUS = "action_msgs/msg/GoalStatusArray"
TF = "tf2_msgs/msg/TFMessage"
WRONG_HASH = "RIHS01_" + "cd" * 32


@pytest.fixture(scope="module", params=ROUTES, ids=[route for route, _ in ROUTES])
def bus(
    request: pytest.FixtureRequest,
    tmp_path_factory: pytest.TempPathFactory,
    sqlite_template: Path,
    postgres_database: str | None,
) -> Iterator[RosBus]:
    route, backend = request.param
    tmp = tmp_path_factory.mktemp(f"ros-discovery-{route}")
    url = database_for(backend, tmp, sqlite_template, postgres_database)
    with ros_bus(route, url, tmp) as running:
        yield running


def lines(bus: RosBus, robot_id: str, headers: dict[str, str]) -> dict[str, dict[str, Any]]:
    response = bus.client.get(f"/api/robots/{robot_id}/ros", headers=headers)
    assert response.status_code == 200, response.text
    return {line["role"]: line for line in response.json()["topics"]}


def test_discovery_says_what_is_offered_missing_or_of_another_type(bus: RosBus) -> None:
    robot_id = f"disc-{bus.route}"
    headers = bus.viewer_headers
    # What the robot really runs: HuNavSim's agents, Nav2's navigate_to_pose.
    offered = RosRobot.model_validate(
        ros_block(bus.route, topics={"people": {"name": "people", "type": AGENTS}})
    )
    # What the protocol asks for: people_msgs, and the navigate_through_poses action.
    expected = ros_block(
        bus.route,
        topics={
            "navigation_status": {"name": "navigate_through_poses/_action/status", "type": STATUS}
        },
    )
    # rmw_zenoh: a second tf publisher whose TFMessage definition hashes differently.
    other_tf = bus.robot_session.liveliness().declare_token(
        keys.liveliness_token(
            "rmw_zenoh",
            zid=str(bus.robot_session.info.zid()),
            topic="/robot_1/tf",
            msgtype=TF,
            type_hash=WRONG_HASH,
            node="/robot_1/other_tf",
        )
    )
    with RosSimPublisher(bus.robot_session, offered, robot_id):
        # The tokens exist before the server knows the robot: its liveliness subscriber's
        # history shows them (for the module's first robot; later ones arrive live).
        study = make_ros_study(bus, robot_id, expected)
        found = wait_until(
            lambda: (
                (now := lines(bus, robot_id, headers))["people"]["state"] == "wrong_type" and now
            ),
            timeout_s=BUS_TIMEOUT_S,
            what="the robot's liveliness tokens",
        )
        assert found["odometry"]["state"] == "publishing"
        assert found["odometry"]["text"] == "publishing /robot_1/odom as nav_msgs/msg/Odometry"
        if bus.route == "rmw_zenoh":
            assert found["tf"]["state"] == "wrong_hash"
            assert found["tf"]["text"] == (
                f"/robot_1/tf is offered as {TF} with type hash {WRONG_HASH}; the protocol's "
                f"distro jazzy expects {messages.type_hash(TF, 'jazzy')}"
            )
        else:  # the other route's token is not the bridge's: it does not count
            assert found["tf"]["text"] == f"publishing /robot_1/tf as {TF}"
        assert found["people"]["offered_types"] == [AGENTS]
        assert found["people"]["text"] == (
            f"/robot_1/people is offered as {AGENTS}, the protocol expects {PEOPLE}"
        )
        assert found["navigation_status"]["state"] == "missing"
        assert found["navigation_status"]["text"] == (
            "no navigation status topic found (expected "
            f"/robot_1/navigate_through_poses/_action/status as {STATUS})"
        )
        # The study page's Robots card says the same, line by line.
        page = bus.client.get(f"/studies/{study.slug}", headers=headers)
        assert page.status_code == 200, page.text
        for line in found.values():
            assert f'data-state="{line["state"]}">{escape(line["text"])}</li>' in page.text
    other_tf.undeclare()
    # The robot went away: its tokens with it.
    gone = wait_until(
        lambda: (now := lines(bus, robot_id, headers))["odometry"]["state"] == "missing" and now,
        timeout_s=BUS_TIMEOUT_S,
        what="the tokens to go away",
    )
    assert gone["odometry"]["text"] == (
        "no odometry topic found (expected /robot_1/odom as nav_msgs/msg/Odometry)"
    )


def test_discovery_is_for_signed_in_people_and_names_robots_without_a_block(
    bus: RosBus,
) -> None:
    headers = bus.viewer_headers
    assert bus.client.get("/api/robots/anyone/ros").status_code == 401
    unknown = bus.client.get("/api/robots/json-robot/ros", headers=headers)
    assert unknown.status_code == 404
    assert "has no ros block in the protocol of an active" in unknown.json()["detail"]


def test_a_robot_nothing_was_heard_from_has_every_topic_missing_in_words() -> None:
    # What the console shows (each line's text as it is) before any liveliness token arrived.
    robot = RosRobot.model_validate(ros_block("rmw_zenoh"))
    text = {line["role"]: line["text"] for line in discovery_lines(robot, [], {})}
    assert text["people"] == "no people topic found (expected /robot_1/people as " + PEOPLE + ")"
    assert text["odometry"].startswith("no odometry topic found (expected /robot_1/odom")
    untracked = RosRobot.model_validate(ros_block("ros2dds", topics={"people": None}))
    (people,) = [line for line in discovery_lines(untracked, [], {}) if line["role"] == "people"]
    assert people["state"] == "not_configured"
    assert people["text"] == "no people topic configured: the summary has no people"


def test_the_server_subscribes_to_the_named_topics_only(bus: RosBus) -> None:
    robot_id = f"named-{bus.route}"
    robot = RosRobot.model_validate(ros_block(bus.route))
    # The robot's camera, on the route's key under the same namespace: a `robot_1/**`
    # subscriber would pull it across the network.
    camera = keys.data_key(
        bus.route, topic="/robot_1/camera/image_raw", msgtype="sensor_msgs/msg/Image"
    )
    image = bus.robot_session.declare_publisher(camera)
    try:
        with RosSimPublisher(bus.robot_session, robot, robot_id) as publisher:
            make_ros_study(bus, robot_id, ros_block(bus.route))
            # Every named topic is matched: the server's subscribers (declared together) are in.
            wait_until(
                lambda: all(publisher.matching(topic) for topic in publisher.keys),
                timeout_s=BUS_TIMEOUT_S,
                what="the server to subscribe to the robot's four topics",
            )
            assert not image.matching_status.matching, camera
    finally:
        image.undeclare()
