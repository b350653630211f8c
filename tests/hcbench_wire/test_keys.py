"""Key expressions of the wire contract: `{prefix}/robot/{robot_id}/{channel}`."""

from __future__ import annotations

import pytest

from hcbench_wire.keys import RobotKey, RobotKeys, is_robot_id


def test_a_key_is_built_and_taken_apart_under_its_prefix() -> None:
    keys = RobotKeys("lab/a")
    key = keys.key("robot-1", "summary")
    assert key == "lab/a/robot/robot-1/summary"
    assert keys.parse(key) == RobotKey(robot_id="robot-1", channel="summary")
    assert keys.every("telemetry") == "lab/a/robot/*/telemetry"


@pytest.mark.parametrize("robot_id", ["", "a/b", "*", "r" * 65, "robot 1", "rôbot"])
def test_a_robot_id_that_cannot_be_one_key_chunk_is_refused(robot_id: str) -> None:
    assert not is_robot_id(robot_id)
    with pytest.raises(ValueError, match="must be 1-64 letters"):
        RobotKeys().key(robot_id, "summary")


def test_keys_of_other_prefixes_or_shapes_are_not_ours() -> None:
    keys = RobotKeys()
    assert keys.parse("other/robot/robot-1/summary") is None
    assert keys.parse("hcbench/robot/robot-1/summary/extra") is None
    # A malformed id comes back as it is, for the caller to name what was wrong.
    assert keys.parse("hcbench/robot/a b/summary") == RobotKey(robot_id="a b", channel="summary")
