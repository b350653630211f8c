"""Recorded runs: rosbag2 files (MCAP, sqlite3, a lone .mcap, Humble's) give the live summary.

The fixture bags are written here with rosbags' writer from the shared simulated run (50 Hz
odometry as `robot-sim --ros` publishes it); the reference is the summary of a RunRecorder fed
the same messages directly, as the live path feeds it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
from ruamel.yaml import YAML

from hcbench_ros import messages, sim
from hcbench_ros.bag import BagError, read_bag, write_bag
from hcbench_ros.config import RosRobot
from tests.hcbench_ros.conftest import NS, T0_NS, SimRun, record, ros_summary

CAMERA = ("/robot_1/camera/image_raw", "sensor_msgs/msg/Image")
GOAL_ID = b"\x07" * 16


def sim_traffic(sim_run: SimRun, robot: RosRobot) -> list[tuple[str, str, int, Any]]:
    return sim.ros_messages(
        sim_run.result, robot, t0_s=T0_NS / NS, people_frame="base_link", goal_id=GOAL_ID
    )


@pytest.fixture(scope="module")
def traffic(sim_run: SimRun) -> list[tuple[str, str, int, Any]]:
    return sim_traffic(sim_run, sim_run.robot)


@pytest.fixture(scope="module")
def live_summary(sim_run: SimRun, traffic: list[tuple[str, str, int, Any]]) -> dict[str, Any]:
    document = ros_summary(record(sim_run, traffic), sim_run)
    assert document is not None
    return document


def with_camera(traffic: list[tuple[str, str, int, Any]]) -> list[tuple[str, str, int, Any]]:
    """The traffic plus a camera topic whose samples are not even CDR: reading them would fail."""
    topic, msgtype = CAMERA
    return [*traffic, *((topic, msgtype, T0_NS + k * NS, b"\xff" * 64) for k in range(5))]


def assert_same_summary(document: dict[str, Any] | None, reference: dict[str, Any]) -> None:
    assert document is not None
    for name in ("started_at", "ended_at", "collisions"):
        assert document[name] == reference[name], name
    for name in ("duration_s", "path_length_m"):
        assert document[name] == pytest.approx(reference[name], abs=1e-9), name
    assert document["people"] == [pytest.approx(p, abs=1e-9) for p in reference["people"]]
    assert np.allclose(
        document["near_speed_samples_mps"], reference["near_speed_samples_mps"], atol=1e-9, rtol=0
    )
    robot, expected = (
        np.asarray(document["trajectory"]["robot"]),
        np.asarray(reference["trajectory"]["robot"]),
    )
    assert robot.shape == expected.shape and np.abs(robot - expected).max() <= 1e-9
    people = document["trajectory"]["people"]
    assert people.keys() == reference["trajectory"]["people"].keys()
    for track, rows in people.items():
        assert (
            np.abs(np.asarray(rows) - np.asarray(reference["trajectory"]["people"][track])).max()
            <= 1e-9
        )
    assert document["extra"]["finished"] == reference["extra"]["finished"] is True
    assert document["extra"]["ros"]["runs"] == reference["extra"]["ros"]["runs"]


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_a_bag_gives_the_live_summary(
    tmp_path: Path, sim_run: SimRun, traffic: list, live_summary: dict, storage: str
) -> None:
    bag = write_bag(tmp_path / "run", with_camera(traffic), storage=storage)
    recorder = read_bag(bag, sim_run.robot)
    assert_same_summary(ros_summary(recorder, sim_run), live_summary)
    counts = {t.topic: t.messages for t in recorder.tallies}
    assert CAMERA[0] not in counts  # skipped undecoded (its bytes would not decode)
    assert counts["/robot_1/odom"] == sum(1 for m in traffic if m[0] == "/robot_1/odom")


def test_a_lone_mcap_file_is_a_bag(
    tmp_path: Path, sim_run: SimRun, traffic: list, live_summary: dict
) -> None:
    bag = write_bag(tmp_path / "run", traffic)
    (mcap,) = bag.glob("*.mcap")
    lone = mcap.rename(tmp_path / "recorded.mcap")
    assert_same_summary(ros_summary(read_bag(lone, sim_run.robot), sim_run), live_summary)


def test_a_humble_bag(tmp_path: Path, sim_run: SimRun, live_summary: dict) -> None:
    humble = RosRobot(namespace="/robot_1", distro="humble")
    traffic = sim_traffic(sim_run, humble)
    bag = write_bag(tmp_path / "run", traffic, storage="sqlite3", distro="humble")
    # Humble's rosbag2 writes metadata version 5: no type hashes, no ros_distro.
    yaml = YAML(typ="safe")
    metadata = yaml.load((bag / "metadata.yaml").read_text())
    info = metadata["rosbag2_bagfile_information"]
    info["version"] = 5
    info.pop("ros_distro", None)
    for topic in info["topics_with_message_count"]:
        topic["topic_metadata"].pop("type_description_hash", None)
    with (bag / "metadata.yaml").open("w") as stream:
        yaml.dump(metadata, stream)
    assert_same_summary(ros_summary(read_bag(bag, humble), sim_run), live_summary)


def test_a_truncated_sample_is_skipped_and_counted(
    tmp_path: Path, sim_run: SimRun, traffic: list
) -> None:
    odometry = [k for k, m in enumerate(traffic) if m[0] == "/robot_1/odom"]
    broken = list(traffic)
    topic, msgtype, t_ns, message = broken[odometry[10]]
    broken[odometry[10]] = (topic, msgtype, t_ns, messages.encode(message, msgtype)[:40])
    recorder = read_bag(write_bag(tmp_path / "run", broken), sim_run.robot)
    document = ros_summary(recorder, sim_run)
    assert document is not None
    assert len(document["trajectory"]["robot"]) == len(odometry) - 1
    assert document["extra"]["ros"]["rejected"] == {"/robot_1/odom": 1}
    (reason,) = document["extra"]["ros"]["rejection_examples"]["/robot_1/odom"]
    assert "nav_msgs/msg/Odometry" in reason and "40 bytes" in reason


def test_a_bag_whose_odometry_is_all_broken_is_refused(
    tmp_path: Path, sim_run: SimRun, traffic: list
) -> None:
    broken = [
        (t, m, ns, messages.encode(msg, m)[:30]) if t == "/robot_1/odom" else (t, m, ns, msg)
        for t, m, ns, msg in traffic
    ]
    with pytest.raises(
        BagError, match=r"odometry topic /robot_1/odom has \d+ message\(s\), of which 0"
    ):
        read_bag(write_bag(tmp_path / "run", broken), sim_run.robot)


def test_a_bag_without_the_odometry_topic_names_the_topics_it_has(
    tmp_path: Path, sim_run: SimRun, traffic: list
) -> None:
    bag = write_bag(tmp_path / "run", [m for m in traffic if m[0] != "/robot_1/odom"])
    with pytest.raises(BagError) as caught:
        read_bag(bag, sim_run.robot)
    text = str(caught.value)
    assert "no odometry topic /robot_1/odom (nav_msgs/msg/Odometry)" in text
    assert "/robot_1/tf (tf2_msgs/msg/TFMessage)" in text and "ros.topics.odometry.name" in text


def test_a_topic_of_another_type_is_refused(tmp_path: Path, sim_run: SimRun, traffic: list) -> None:
    odometry = next(m for m in traffic if m[0] == "/robot_1/odom")
    string = messages.typestore().types["std_msgs/msg/String"](data="hello")
    bag = write_bag(
        tmp_path / "run",
        [odometry, ("/robot_1/people", "std_msgs/msg/String", odometry[2], string)],
    )
    with pytest.raises(
        BagError,
        match="topic /robot_1/people has type std_msgs/msg/String in run, the protocol expects"
        " people_msgs/msg/People",
    ):
        read_bag(bag, sim_run.robot)


WRONG_HASH = "RIHS01_" + "ab" * 32


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_a_topic_recorded_with_another_type_hash_is_refused_naming_the_expected_type(
    tmp_path: Path, sim_run: SimRun, traffic: list, storage: str
) -> None:
    # A robot whose Odometry definition differs from Jazzy's: rosbag2 records its hash.
    bag = write_bag(
        tmp_path / "run", traffic, storage=storage, type_hashes={"/robot_1/odom": WRONG_HASH}
    )
    expected = messages.type_hash("nav_msgs/msg/Odometry", "jazzy")
    # The reference hash is the ros-z regression vector of tests/hcbench_ros/test_messages.py.
    assert expected.startswith("RIHS01_3cc97dc7fb7502f8")
    with pytest.raises(BagError) as caught:
        read_bag(bag, sim_run.robot)
    assert str(caught.value).startswith(
        f"topic /robot_1/odom was recorded in run as nav_msgs/msg/Odometry with type hash"
        f" {WRONG_HASH}, but ROS 2 jazzy's nav_msgs/msg/Odometry hashes to {expected}"
    )
    assert "ros.distro" in str(caught.value)


def test_recorded_type_hashes_that_match_are_read(
    tmp_path: Path, sim_run: SimRun, traffic: list
) -> None:
    # The hashes rosbags' writer records by default are the types' own: the check passes.
    own = messages.type_hash("nav_msgs/msg/Odometry", "jazzy")
    bag = write_bag(tmp_path / "run", traffic, type_hashes={"/robot_1/odom": own})
    metadata = YAML(typ="safe").load((bag / "metadata.yaml").read_text())
    recorded = {
        t["topic_metadata"]["name"]: t["topic_metadata"]["type_description_hash"]
        for t in metadata["rosbag2_bagfile_information"]["topics_with_message_count"]
    }
    assert recorded["/robot_1/odom"] == own
    assert recorded["/robot_1/tf"] == messages.type_hash("tf2_msgs/msg/TFMessage", "jazzy")
    assert read_bag(bag, sim_run.robot).tallies


@pytest.mark.parametrize(
    "kind", ["garbage mcap", "directory without metadata", "text file", "missing"]
)
def test_what_is_not_a_bag_is_refused_with_a_reason(
    tmp_path: Path, sim_run: SimRun, kind: str
) -> None:
    path = {
        "garbage mcap": tmp_path / "run.mcap",
        "directory without metadata": tmp_path / "run",
        "text file": tmp_path / "run.txt",
        "missing": tmp_path / "nothing.mcap",
    }[kind]
    if kind == "garbage mcap":
        path.write_bytes(b"\x89MCAP0\r\n" + b"\x00" * 100)
    elif kind == "directory without metadata":
        path.mkdir()
    elif kind == "text file":
        path.write_text("hello")
    expected = {
        "garbage mcap": "is not a readable rosbag2",
        "directory without metadata": "without metadata.yaml",
        "text file": "is not a rosbag2",
        "missing": "does not exist",
    }[kind]
    with pytest.raises(BagError, match=expected):
        read_bag(path, sim_run.robot)


def test_write_bag_refuses_an_unknown_storage(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="storage must be one of mcap, sqlite3"):
        write_bag(tmp_path / "run", [], storage="zip")
