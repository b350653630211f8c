"""Control commands reach the robot on its control key, as the console will send them."""

from __future__ import annotations

import threading

from fastapi.testclient import TestClient
from sqlmodel import Session

from app.config import Settings
from app.events import RecordingRobotCommands
from app.main import create_app
from app.models import TrialStatus
from app.services.robot_context import trial_command_context
from hcbench_robot.client import RobotClient
from hcbench_wire.schemas import ControlMessage
from tests import factories
from tests.support.waiting import wait_until


def test_start_stop_and_abort_are_published_on_the_robot_control_key(
    bus_client: TestClient, robot: RobotClient, db: Session
) -> None:
    received: list[ControlMessage] = []
    arrived = threading.Event()

    def on_control(message: ControlMessage) -> None:
        received.append(message)
        if len(received) == 3:
            arrived.set()

    robot.on_control(on_control)
    study = factories.make_carton_study(db)
    trial = factories.make_trial(db, study, condition="CADRL", status=TrialStatus.running)
    context = trial_command_context(db, trial)
    commands = bus_client.app.state.robot_commands
    wait_until(lambda: bus_client.app.state.robot_bridge.connection.session.info.peers_zid())

    for command in ("start", "stop", "abort"):
        commands.send("robot-1", command, context)

    assert arrived.wait(5), f"received only {received}"
    assert [m.command for m in received] == ["start", "stop", "abort"]
    start = received[0]
    assert start.schema_ == "hcbench.control/1"
    assert (start.trial_id, start.study, start.condition, start.scenario, start.kind) == (
        trial.id,
        study.slug,
        "CADRL",
        "coinciding",
        "condition",
    )
    assert start.protocol.v_max_mps == 0.3 and start.protocol.waypoints["RS"] == (2.2, 3.7)
    assert start.protocol.room.width_m == 2.5
    assert bus_client.get("/healthz").json()["bus"]["counters"]["commands_sent"] == 3


def test_the_lifespan_puts_back_the_recording_sink_when_the_bus_stops(
    bus_settings: Settings,
) -> None:
    app = create_app(bus_settings)
    assert isinstance(app.state.robot_commands, RecordingRobotCommands)
    with TestClient(app, base_url="http://127.0.0.1"):
        assert not isinstance(app.state.robot_commands, RecordingRobotCommands)
    assert isinstance(app.state.robot_commands, RecordingRobotCommands)


def test_a_command_while_the_bus_is_down_is_counted_not_raised(
    bus_settings: Settings, bus_endpoint: str, db: Session
) -> None:
    from hcbench_wire.zenoh_config import close_quietly, open_session

    squatter = open_session(listen=[bus_endpoint])
    try:
        with TestClient(create_app(bus_settings), base_url="http://127.0.0.1") as client:
            study = factories.make_carton_study(db)
            trial = factories.make_trial(db, study, status=TrialStatus.running)
            client.app.state.robot_commands.send(
                "robot-1", "start", trial_command_context(db, trial)
            )
            wait_until(
                lambda: (
                    client.get("/healthz").json()["bus"]["counters"]["commands_undelivered"] == 1
                ),
                what="the undelivered command to be counted",
            )
    finally:
        close_quietly(squatter)
