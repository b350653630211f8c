"""Key expressions of the wire contract: `{prefix}/robot/{robot_id}/{channel}`.

Every channel is a publication or a query except ``alive``: a Zenoh *liveliness token* the robot
declares for as long as its session is open. It carries no payload; the server watches it to
know which robots are connected, idle or not (a robot's token goes away when its session
closes, or when Zenoh's lease on a crashed robot's session runs out).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Literal

ROBOT_ID_PATTERN = r"^[A-Za-z0-9_-]{1,64}$"
_ROBOT_ID = re.compile(ROBOT_ID_PATTERN)

Channel = Literal["summary", "telemetry", "control", "assignment", "ack", "alive"]


def is_robot_id(value: str) -> bool:
    return bool(_ROBOT_ID.fullmatch(value))


@dataclass(frozen=True)
class RobotKey:
    """A key expression taken apart."""

    robot_id: str
    channel: str


@dataclass(frozen=True)
class RobotKeys:
    """The key expressions under one prefix (default `hcbench`, setting HCBENCH_ZENOH_PREFIX)."""

    prefix: str = "hcbench"

    def key(self, robot_id: str, channel: Channel) -> str:
        if not is_robot_id(robot_id):
            raise ValueError(
                f"robot id {robot_id!r} must be 1-64 letters, digits, '_' or '-' "
                "(it is one chunk of a key expression)"
            )
        return f"{self.prefix}/robot/{robot_id}/{channel}"

    def every(self, channel: Channel) -> str:
        """The key expression matching one channel of every robot."""
        return f"{self.prefix}/robot/*/{channel}"

    def parse(self, key: str) -> RobotKey | None:
        """The robot id and channel of a concrete key, or None if it is not one of ours.

        A robot id that breaks the id rule (or a wildcard chunk) comes back as it is; callers
        check it with :func:`is_robot_id` so that they can say what was wrong.
        """
        head = f"{self.prefix}/robot/"
        if not key.startswith(head):
            return None
        parts = key[len(head) :].split("/")
        if len(parts) != 2:
            return None
        return RobotKey(robot_id=parts[0], channel=parts[1])
