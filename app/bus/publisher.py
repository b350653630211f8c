"""What the server publishes to robots: control commands and summary acks."""

from __future__ import annotations

import logging
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import zenoh

from app.bus.session import BusConnection
from app.bus.subscriber import BusCounters
from app.events import RecordedCommand, RobotCommand
from app.services.robot_summaries import SummaryOutcome
from hcbench_wire.clock import utcnow
from hcbench_wire.keys import RobotKeys
from hcbench_wire.schemas import AckMessage, ControlMessage

logger = logging.getLogger(__name__)


def control_message(command: RobotCommand, context: dict[str, Any]) -> ControlMessage:
    """The `hcbench.control/1` message for a command and its trial context."""
    return ControlMessage.model_validate({**context, "command": command, "sent_at": utcnow()})


class ZenohRobotCommands:
    """The robot command sink on the bus: `send` returns at once, a thread publishes.

    A command sent while the session is not open is counted as undelivered; the robot
    catches up through the assignment queryable when it (re)connects.
    """

    def __init__(self, connection: BusConnection, keys: RobotKeys, counters: BusCounters) -> None:
        self._connection, self._keys, self._counters = connection, keys, counters
        self._thread = ThreadPoolExecutor(max_workers=1, thread_name_prefix="hcbench-bus-control")
        self.recent: deque[RecordedCommand] = deque(maxlen=100)

    def send(self, robot_id: str, command: RobotCommand, context: dict[str, Any]) -> None:
        key = self._keys.key(robot_id, "control")  # refuses a malformed robot id here
        payload = control_message(command, context).model_dump_json(by_alias=True)
        self.recent.append(RecordedCommand(robot_id, command, context))
        self._thread.submit(self._put, key, payload)

    def _put(self, key: str, payload: str) -> None:
        session = self._connection.session
        if session is None:
            self._counters.commands_undelivered += 1
            logger.warning("robot command not delivered, the bus is down: %s", key)
            return
        try:
            # Commands are rare and must arrive: wait for room rather than drop.
            session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)
            self._counters.commands_sent += 1
        except Exception:
            self._counters.commands_undelivered += 1
            logger.exception("could not publish the robot command on %s", key)

    def close(self) -> None:
        self._thread.shutdown(wait=True)


ACK_PUT_OPTIONS: dict[str, Any] = {"congestion_control": zenoh.CongestionControl.BLOCK}
"""How acks are put: Zenoh's ``put`` drops when the link is busy by default, and a lost ack
makes the robot resend its summary. Blocking waits for room (on the ingest thread, never the
event loop); ``put`` is always RELIABLE in zenoh-python 1.x (its default, not settable there)."""


def ack_message(outcome: SummaryOutcome) -> AckMessage:
    return AckMessage(
        message_id=outcome.message_id,
        robot_id=outcome.robot_id or "",
        outcome=outcome.outcome,
        status=outcome.status if outcome.outcome != "rejected" else None,  # type: ignore[arg-type]
        summary_id=outcome.summary_id,
        trial_id=outcome.trial_id,
        reason=outcome.reason,
    )


def publish_acks(
    session: zenoh.Session | None, keys: RobotKeys, outcomes: list[SummaryOutcome]
) -> None:
    """Tell each robot what became of its summaries (nothing for telemetry)."""
    if session is None:
        return
    for outcome in outcomes:
        # A robot id that breaks the id rule stays None: there is no key to answer on.
        if outcome.channel != "summary" or outcome.robot_id is None:
            continue
        try:
            payload = ack_message(outcome).model_dump_json(by_alias=True)
            session.put(keys.key(outcome.robot_id, "ack"), payload, **ACK_PUT_OPTIONS)
        except Exception:
            logger.exception("could not publish an ack to %s", outcome.robot_id)
