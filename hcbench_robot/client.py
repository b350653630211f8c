"""A robot's side of the wire contract, in Python: for `hcbench-robot sim`, `hcbench
robot-publish`, the tests and the benchmark. A real robot speaks the same keys from its own stack.
"""

from __future__ import annotations

import json
import logging
import threading
import time
import uuid
from collections.abc import Callable, Sequence
from typing import Any

import zenoh
from pydantic import ValidationError

from hcbench_wire.keys import RobotKeys
from hcbench_wire.schemas import AckMessage, AssignmentMessage, ControlMessage, message_id_of
from hcbench_wire.zenoh_config import (
    NO_SECURITY,
    Mode,
    ZenohSecurity,
    close_quietly,
    open_session,
)

logger = logging.getLogger(__name__)

DEFAULT_CONNECT = ("tcp/127.0.0.1:7447",)


class RobotClient:
    """One robot on the bus: publish summaries (waiting for the ack) and telemetry, receive
    control commands, and ask which trial to run.

    While open it holds the robot's liveliness token (``{prefix}/robot/{robot_id}/alive``), so
    the server shows the robot online between runs without any telemetry. Use it as a context
    manager: Zenoh sessions must be closed (closing withdraws the token at once).

    ``security`` carries the robot's Zenoh user (its robot id) and password and its TLS files
    when the router asks for them; :meth:`open` raises zenoh.ZError when the router refuses.
    """

    def __init__(
        self,
        robot_id: str,
        *,
        prefix: str = "hcbench",
        mode: Mode = "peer",
        connect: Sequence[str] = DEFAULT_CONNECT,
        listen: Sequence[str] = (),
        security: ZenohSecurity = NO_SECURITY,
    ) -> None:
        self.robot_id = robot_id
        self.keys = RobotKeys(prefix)
        self.keys.key(robot_id, "summary")  # refuses a malformed robot id now
        self._mode, self._connect, self._listen = mode, list(connect), list(listen)
        self._security = security
        self.session: zenoh.Session | None = None
        self._acks: list[tuple[float, AckMessage]] = []
        self._acks_changed = threading.Condition()
        self._entities: list[Any] = []
        self._summary_publisher: zenoh.Publisher | None = None
        self._telemetry_publisher: zenoh.Publisher | None = None

    def __enter__(self) -> RobotClient:
        self.open()
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    def open(self) -> None:
        session = open_session(
            mode=self._mode, listen=self._listen, connect=self._connect, security=self._security
        )
        self.session = session
        self._entities.append(
            session.declare_subscriber(self.keys.key(self.robot_id, "ack"), self._on_ack)
        )
        # "Connected" for the server: the token lives exactly as long as this session.
        self._entities.append(
            session.liveliness().declare_token(self.keys.key(self.robot_id, "alive"))
        )
        self._summary_publisher = session.declare_publisher(
            self.keys.key(self.robot_id, "summary"),
            congestion_control=zenoh.CongestionControl.BLOCK,
        )
        self._telemetry_publisher = session.declare_publisher(
            self.keys.key(self.robot_id, "telemetry")
        )

    def close(self) -> None:
        for entity in self._entities:
            try:
                entity.undeclare()
            except Exception:
                logger.debug("undeclare failed", exc_info=True)
        self._entities.clear()
        close_quietly(self.session)
        self.session = None

    # ---------------------------------------------------------------------------- server

    def wait_for_server(self, timeout_s: float = 5.0) -> bool:
        """True once a subscriber (the server) listens for this robot's summaries."""
        assert self._summary_publisher is not None, "open() the client first"
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self._summary_publisher.matching_status.matching:
                return True
            time.sleep(0.02)
        return False

    # ---------------------------------------------------------------------------- summaries

    def _on_ack(self, sample: zenoh.Sample) -> None:
        try:
            ack = AckMessage.model_validate_json(sample.payload.to_bytes())
        except ValidationError:
            logger.warning("ignoring a malformed ack on %s", sample.key_expr)
            return
        with self._acks_changed:
            self._acks.append((time.monotonic(), ack))
            self._acks_changed.notify_all()

    def _find_ack(self, message_ids: set[str | None], since: float) -> AckMessage | None:
        for at, ack in self._acks:
            if at >= since and ack.message_id in message_ids:
                return ack
        return None

    def publish_summary(
        self,
        payload: bytes | str | dict[str, Any],
        *,
        timeout_s: float = 10.0,
        resend_every_s: float = 2.0,
    ) -> AckMessage | None:
        """Publish a summary and wait for the server's ack, resending the same bytes until it
        comes (the server stores a message id once). None when no ack came in time.
        """
        assert self._summary_publisher is not None, "open() the client first"
        if isinstance(payload, dict):
            payload = json.dumps(payload)
        data = payload.encode() if isinstance(payload, str) else payload
        message_ids = _message_ids_of(data)
        since = time.monotonic()
        deadline = since + timeout_s
        while True:
            self._summary_publisher.put(data)
            resend_at = min(deadline, time.monotonic() + resend_every_s)
            with self._acks_changed:
                while (ack := self._find_ack(message_ids, since)) is None:
                    remaining = resend_at - time.monotonic()
                    if remaining <= 0:
                        break
                    self._acks_changed.wait(remaining)
            if ack is not None:
                return ack
            if time.monotonic() >= deadline:
                return None

    # ---------------------------------------------------------------------------- telemetry

    def publish_telemetry(self, message: dict[str, Any] | str | bytes) -> None:
        assert self._telemetry_publisher is not None, "open() the client first"
        if isinstance(message, dict):
            message = json.dumps(message)
        self._telemetry_publisher.put(message)

    # ---------------------------------------------------------------------------- control

    def on_control(self, callback: Callable[[ControlMessage], None]) -> None:
        """Call ``callback`` (on a Zenoh thread) for every valid control message."""
        assert self.session is not None, "open() the client first"

        def handle(sample: zenoh.Sample) -> None:
            try:
                message = ControlMessage.model_validate_json(sample.payload.to_bytes())
            except ValidationError as exc:
                logger.warning("ignoring a malformed control message: %s", exc)
                return
            try:
                callback(message)
            except Exception:
                logger.exception("control callback failed")

        key = self.keys.key(self.robot_id, "control")
        self._entities.append(self.session.declare_subscriber(key, handle))

    def query_assignment(self, timeout_s: float = 3.0) -> AssignmentMessage | None:
        """The server's answer to "what should I run now?", or None if no server answered."""
        assert self.session is not None, "open() the client first"
        key = self.keys.key(self.robot_id, "assignment")
        for reply in self.session.get(key, timeout=timeout_s):
            if reply.ok is not None:
                return AssignmentMessage.model_validate_json(reply.ok.payload.to_bytes())
            assert reply.err is not None
            logger.warning("assignment query failed: %s", reply.err.payload.to_string())
        return None


def _message_ids_of(data: bytes) -> set[str | None]:
    """The ids an ack for this payload may carry: as written and canonical (None: unreadable)."""
    value = message_id_of(data)
    if value is None:
        return {None}
    try:
        return {value, str(uuid.UUID(value))}
    except ValueError:
        return {value}
