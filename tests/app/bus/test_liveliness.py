"""Online means connected: robots' liveliness tokens in the registry.

Real Zenoh sessions on loopback: the robot client declares `hcbench/robot/{id}/alive` while it
is open, the server's subscriber notes it, and the registry says online for as long as the
token exists, however long the robot stays silent; offline once the token goes away. Robots
that declare no token still count by their messages. Presence's rules are also pinned without
Zenoh, with the clock given.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from datetime import datetime, timedelta
from typing import Any

import pytest
import zenoh
from fastapi.testclient import TestClient
from sqlmodel import Session

from app.bus.subscriber import Presence
from app.config import Settings
from app.services.robots import list_robots
from hcbench_robot.client import RobotClient
from hcbench_wire.clock import utcnow
from hcbench_wire.zenoh_config import close_quietly, open_session
from tests import factories
from tests.support.bus import EventLog
from tests.support.waiting import wait_until

OFFLINE_AFTER_S = 2.0


@pytest.fixture
def bus_settings(bus_settings: Settings) -> Settings:
    """The bus on, with a short offline delay so that a test can outlast it."""
    return bus_settings.model_copy(update={"robot_offline_after_s": OFFLINE_AFTER_S})


@pytest.fixture
def viewer(db: Session) -> dict[str, str]:
    return factories.bearer(factories.make_token(db, factories.make_user(db, "viewer")))


@pytest.fixture
def raw_session(bus_client: TestClient, bus_endpoint: str) -> Iterator[zenoh.Session]:
    """A bare Zenoh session on the app's bus: a robot that does not use RobotClient."""
    session = open_session(connect=[bus_endpoint])
    yield session
    close_quietly(session)


def registry(client: TestClient, headers: dict[str, str]) -> dict[str, dict[str, Any]]:
    return {r["robot_id"]: r for r in client.get("/api/robots", headers=headers).json()}


def counters(client: TestClient) -> dict[str, int]:
    return client.get("/healthz").json()["bus"]["counters"]


def when(text: str) -> datetime:
    return datetime.fromisoformat(text)


def test_an_idle_connected_robot_stays_online_until_its_client_closes(
    bus_client: TestClient, bus_endpoint: str, db: Session, viewer: dict[str, str]
) -> None:
    study = factories.make_carton_study(db)  # its protocol names robot-1
    log = EventLog(bus_client.app.state.events)
    with RobotClient("robot-1", connect=[bus_endpoint]):
        first = wait_until(
            lambda: (r := registry(bus_client, viewer).get("robot-1")) and r["online"] and r,
            what="the connected robot to show online",
        )
        # Silent for longer than HCBENCH_ROBOT_OFFLINE_AFTER_S: the server keeps confirming the
        # connection, so the registry still says online.
        later = wait_until(
            lambda: (
                (r := registry(bus_client, viewer)["robot-1"])["online"]
                and when(r["last_seen_at"]) - when(first["last_seen_at"])
                > timedelta(seconds=OFFLINE_AFTER_S * 1.5)
                and r
            ),
            timeout_s=20,
            interval_s=0.2,
            what="the registry to confirm the idle robot past the offline delay",
        )
        assert later["last_channel"] == "alive" and later["current_trial"] is None
        heard = counters(bus_client)
        assert heard["telemetry_received"] == heard["summaries_received"] == 0
        assert heard["liveliness_changes"] == 1
    gone = wait_until(
        lambda: not (r := registry(bus_client, viewer)["robot-1"])["online"] and r,
        what="the robot to show offline once its client closed",
    )
    assert gone["last_channel"] == "disconnected"
    # Both changes reached the study expecting the robot (its consoles), not a nameless one.
    statuses = wait_until(
        lambda: len(events := log.of_type("robot.status")) >= 2 and events,
        what="the robot.status events",
    )
    assert [(e.data["online"], e.data["connected"]) for e in statuses] == [
        (True, True),
        (False, False),
    ]
    assert {(e.study, e.session_id) for e in statuses} == {(study.slug, None)}


def test_a_robot_without_a_token_still_counts_by_its_telemetry(
    bus_client: TestClient, raw_session: zenoh.Session, viewer: dict[str, str]
) -> None:
    """Robots not yet updated: online while heard from, offline after the silence."""

    def heard_and_online() -> dict | None:
        # The robot talks as a robot does, again and again: on a loaded machine one listing
        # can take longer than the offline delay, so a single message could be seen offline.
        raw_session.put("hcbench/robot/robot-9/telemetry", _telemetry_text("robot-9"))
        robot = registry(bus_client, viewer).get("robot-9")
        return robot if robot and robot["online"] else None

    seen = wait_until(heard_and_online, what="the robot heard from to show online")
    assert seen["last_channel"] == "telemetry"
    silent = wait_until(
        lambda: not (r := registry(bus_client, viewer)["robot-9"])["online"] and r,
        timeout_s=20,
        interval_s=0.2,
        what="the silent robot to show offline",
    )
    assert silent["last_channel"] == "telemetry"


def test_a_malformed_liveliness_key_is_counted_and_ignored(
    bus_client: TestClient,
    raw_session: zenoh.Session,
    bus_endpoint: str,
    db: Session,
    viewer: dict[str, str],
) -> None:
    liveliness = raw_session.liveliness()
    tokens = [
        liveliness.declare_token("hcbench/robot/bad.id/alive"),
        liveliness.declare_token(f"hcbench/robot/{'x' * 65}/alive"),
    ]
    wait_until(
        lambda: counters(bus_client)["liveliness_ignored"] == 2,
        what="both malformed tokens to be counted",
    )
    for token in tokens:
        token.undeclare()
    wait_until(
        lambda: counters(bus_client)["liveliness_ignored"] == 4,
        what="their withdrawal to be counted too",
    )
    # Nothing was registered, and the watch still works for a well-formed robot (a token
    # registers nobody: a protocol names robot-2).
    factories.make_carton_study(db, robot_id="robot-2")
    with RobotClient("robot-2", connect=[bus_endpoint]):
        robots = wait_until(
            lambda: (r := registry(bus_client, viewer)).get("robot-2", {}).get("online") and r,
            what="a well-formed robot to show online after the malformed ones",
        )
        assert counters(bus_client)["liveliness_changes"] == 1
    assert set(robots) == {"robot-2"}
    assert bus_client.get("/healthz").json()["bus"]["ok"]


def _telemetry_text(robot_id: str) -> str:
    return json.dumps(factories.telemetry_document(robot_id=robot_id))


# --------------------------------------------------------------------------------------------
# Presence without Zenoh: the clock is given
# --------------------------------------------------------------------------------------------


def test_presence_confirms_a_connected_robot_and_drops_it_when_the_token_goes(
    db: Session,
) -> None:
    study = factories.make_carton_study(db)
    presence = Presence(offline_after_s=10)
    t0 = utcnow()
    presence.connection("robot-1", alive=True, at=t0)
    (event,) = presence.flush(db, t0)
    assert (event.type, event.study, event.data["online"]) == ("robot.status", study.slug, True)

    # A minute without a message: still online, its row confirmed at the last flush.
    for seconds in range(5, 65, 5):
        assert presence.flush(db, t0 + timedelta(seconds=seconds)) == []
    t1 = t0 + timedelta(seconds=60)
    (robot,) = list_robots(db, now=t1 + timedelta(seconds=9), offline_after_s=10)
    assert (robot.online, robot.last_seen_at, robot.last_channel) == (True, t1, "alive")

    # The token goes away: offline at the next flush, although it was confirmed a moment ago.
    presence.connection("robot-1", alive=False, at=t1)
    (event,) = presence.flush(db, t1 + timedelta(seconds=1))
    assert (event.data["online"], event.data["connected"]) == (False, False)
    (robot,) = list_robots(db, now=t1 + timedelta(seconds=1), offline_after_s=10)
    assert (robot.online, robot.last_seen_at, robot.last_channel) == (False, t1, "disconnected")

    # A message brings it back (a robot still on an old client, say).
    t2 = t1 + timedelta(seconds=2)
    presence.seen("robot-1", t2, "telemetry")
    (event,) = presence.flush(db, t2)
    assert event.data["online"] and not event.data["connected"]
    (robot,) = list_robots(db, now=t2, offline_after_s=10)
    assert (robot.online, robot.last_channel) == (True, "telemetry")


def test_presence_writes_a_message_rather_than_a_confirmation(db: Session) -> None:
    presence = Presence(offline_after_s=10)
    t0 = utcnow()
    presence.connection("robot-1", alive=True, at=t0)
    presence.flush(db, t0)
    t1 = t0 + timedelta(seconds=30)
    presence.seen("robot-1", t1, "summary")
    presence.flush(db, t1)
    (robot,) = list_robots(db, now=t1, offline_after_s=10)
    assert (robot.last_seen_at, robot.last_channel) == (t1, "summary")


def test_a_token_that_comes_and_goes_within_one_flush_leaves_the_robot_offline(
    db: Session,
) -> None:
    factories.make_carton_study(db)  # its protocol names robot-1: a token registers nobody
    presence = Presence(offline_after_s=10)
    t0 = utcnow()
    presence.connection("robot-1", alive=True, at=t0)
    presence.connection("robot-1", alive=False, at=t0)
    assert presence.flush(db, t0) == []  # never online as far as anyone saw
    (robot,) = list_robots(db, now=t0, offline_after_s=10)
    assert (robot.online, robot.last_channel) == (False, "disconnected")
