"""Bounded dead letters: the row and byte caps keep the newest, old ones expire, made-up robot
ids share one allowance, and /healthz counts it all (services, then over a real Zenoh bus)."""

from __future__ import annotations

import json
import math
import time
from collections.abc import Iterator
from datetime import datetime, timedelta

import pytest
import zenoh
from fastapi.testclient import TestClient
from sqlmodel import Session, select

from app.config import Settings
from app.main import create_app
from app.models import Robot, RobotDeadLetter
from app.services.robot_summaries import (
    DeadLetterAllowance,
    DeadLetterLimits,
    prune_dead_letters,
    registered_robot_ids,
)
from hcbench_robot.client import RobotClient
from hcbench_wire.clock import utcnow
from tests import factories
from tests.support.waiting import wait_until

BLOCK = zenoh.CongestionControl.BLOCK
ROOMY = DeadLetterLimits(max_rows=1000, max_bytes=10**9, retention=timedelta(days=30))


def add_letters(db: Session, times: list[datetime], raw: bytes = b"not json") -> list[int]:
    letters = [
        RobotDeadLetter(
            key="hcbench/robot/robot-1/summary",
            robot_id="robot-1",
            channel="summary",
            reason="payload is not JSON",
            raw=raw,
            raw_size=len(raw),
            received_at=at,
        )
        for at in times
    ]
    db.add_all(letters)
    db.commit()
    return [letter.id for letter in letters if letter.id is not None]


def kept_ids(db: Session) -> list[int]:
    db.expire_all()
    return sorted(l.id for l in db.exec(select(RobotDeadLetter)) if l.id is not None)  # noqa: E741


# --------------------------------------------------------------------------------------------
# Caps and retention (the service)
# --------------------------------------------------------------------------------------------


def test_more_letters_than_the_row_cap_keep_the_newest(db: Session) -> None:
    now = utcnow()
    # Newest last; the three newest share one timestamp (one batch): the id breaks the tie.
    times = [now - timedelta(seconds=30 - n) for n in range(27)] + [now] * 3
    ids = add_letters(db, times)

    pruned = prune_dead_letters(db, limits=DeadLetterLimits(20, 10**9, timedelta(days=30)), now=now)

    assert (pruned.over_cap, pruned.expired, pruned.rows) == (10, 0, 20)
    assert kept_ids(db) == ids[10:]
    again = prune_dead_letters(db, limits=DeadLetterLimits(2, 10**9, timedelta(days=30)), now=now)
    assert again.over_cap == 18 and kept_ids(db) == ids[-2:]  # within the tie: the later ids


def test_the_byte_cap_counts_the_stored_bytes_from_the_newest(db: Session) -> None:
    now = utcnow()
    ids = add_letters(db, [now - timedelta(seconds=10 - n) for n in range(10)], raw=b"x" * 1000)

    pruned = prune_dead_letters(db, limits=DeadLetterLimits(100, 5500, timedelta(days=30)), now=now)

    assert (pruned.over_cap, pruned.rows, pruned.stored_bytes) == (5, 5, 5000)
    assert kept_ids(db) == ids[5:]


def test_letters_older_than_the_retention_are_deleted(db: Session) -> None:
    now = utcnow()
    ids = add_letters(db, [now - timedelta(days=d) for d in (45, 31, 29, 0)])

    pruned = prune_dead_letters(db, limits=ROOMY, now=now)

    assert (pruned.expired, pruned.over_cap, pruned.rows) == (2, 0, 2)
    assert kept_ids(db) == ids[2:]
    assert prune_dead_letters(db, limits=ROOMY, now=now + timedelta(days=2)).expired == 1


def test_an_empty_table_prunes_to_nothing(db: Session) -> None:
    pruned = prune_dead_letters(db, limits=ROOMY, now=utcnow())
    assert (pruned.expired, pruned.over_cap, pruned.rows, pruned.stored_bytes) == (0, 0, 0, 0)


def test_registered_robots_are_the_registry_and_the_protocols(db: Session) -> None:
    factories.make_carton_study(db, robot_id="named-by-protocol")
    db.add(Robot(robot_id="heard-from"))
    db.commit()
    assert registered_robot_ids(db) == {"named-by-protocol", "heard-from"}


# --------------------------------------------------------------------------------------------
# The allowance: keyed on registered robots, not on the id a message claims
# --------------------------------------------------------------------------------------------


class FakeClock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def test_made_up_robot_ids_share_one_allowance() -> None:
    clock = FakeClock()
    allowance = DeadLetterAllowance(10, clock=clock)
    allowance.register(["robot-1"])

    allowed = sum(allowance.allow(f"made-up-{n}") for n in range(2000))
    allowed += sum(allowance.allow(None) for _ in range(5))  # no robot id at all: the same

    assert allowed == 10 and allowance.refused == 1995
    # A registered robot keeps its own allowance, however the made-up ids behave.
    assert sum(allowance.allow("robot-1") for _ in range(20)) == 10
    clock.now += 30  # half a minute: half the allowance is back
    assert sum(allowance.allow(f"made-up-{n}") for n in range(100)) == 5


def test_a_robot_no_longer_registered_shares_the_common_allowance() -> None:
    allowance = DeadLetterAllowance(3, clock=FakeClock())
    allowance.register(["robot-1"])
    assert sum(allowance.allow("stranger") for _ in range(5)) == 3
    allowance.register([])
    assert not allowance.allow("robot-1")


# --------------------------------------------------------------------------------------------
# Over a real Zenoh bus: the bridge applies all of it, and /healthz counts it
# --------------------------------------------------------------------------------------------

PER_MINUTE = 10


@pytest.fixture
def bus_settings(bus_settings: Settings) -> Settings:
    return bus_settings.model_copy(update={"dead_letters_per_minute": float(PER_MINUTE)})


@pytest.fixture
def capped_robot(
    bus_settings: Settings, bus_endpoint: str
) -> Iterator[tuple[TestClient, RobotClient]]:
    """The app keeping at most 5 dead letters, and robot-1 on its bus."""
    settings = bus_settings.model_copy(update={"dead_letter_max_rows": 5})
    with (
        TestClient(create_app(settings), base_url="http://127.0.0.1") as client,
        RobotClient("robot-1", connect=[bus_endpoint]) as robot,
    ):
        assert robot.wait_for_server(), "the app's summary subscriber never matched"
        yield client, robot


def dead_letter_health(client: TestClient) -> dict:  # type: ignore[type-arg]
    return client.get("/healthz").json()["bus"]["dead_letters"]


def test_written_letters_beyond_the_cap_are_pruned_and_counted_on_healthz(
    capped_robot: tuple[TestClient, RobotClient], db: Session
) -> None:
    bus_client, robot = capped_robot
    for n in range(12):
        ack = robot.publish_summary(f"not json {n}".encode())
        assert ack is not None and ack.outcome == "rejected"

    health = wait_until(
        lambda: (h := dead_letter_health(bus_client))["pruned_over_cap"] == 7 and h,
        what="the oldest seven to be pruned",
    )

    db.expire_all()
    letters = db.exec(select(RobotDeadLetter).order_by(RobotDeadLetter.id)).all()
    assert [letter.raw for letter in letters] == [f"not json {n}".encode() for n in range(7, 12)]
    assert health["rows"] == 5 and health["stored_bytes"] == sum(len(l.raw) for l in letters)  # noqa: E741
    assert (health["max_rows"], health["retention_days"], health["rate_limited"]) == (5, 30, 0)


@pytest.fixture
def registered_robot_1(db: Session) -> None:
    db.add(Robot(robot_id="robot-1"))
    db.commit()


@pytest.fixture
def flooded_client(registered_robot_1: None, bus_settings: Settings) -> Iterator[TestClient]:
    """The app with the bus on, started after robot-1 was registered."""
    with TestClient(create_app(bus_settings), base_url="http://127.0.0.1") as client:
        yield client


def test_2000_made_up_robot_ids_get_one_allowance_not_2000(
    flooded_client: TestClient, bus_endpoint: str, db: Session
) -> None:
    started = time.monotonic()
    with RobotClient("robot-1", connect=[bus_endpoint]) as robot:
        assert robot.wait_for_server()
        assert robot.session is not None
        for n in range(2000):
            robot.session.put(
                f"hcbench/robot/made-up-{n}/telemetry", b"not json", congestion_control=BLOCK
            )
        # The registered robot's broken telemetry is still kept: its allowance is its own.
        robot.publish_telemetry(json.dumps(factories.telemetry_document(pose={"x": 1.0})))

        def all_judged() -> dict | None:  # type: ignore[type-arg]
            bus = flooded_client.get("/healthz").json()["bus"]
            written = bus["counters"]["dead_letters"] + bus["dead_letters"]["rate_limited"]
            return bus if written == 2001 and bus["queued_bytes"] == 0 else None

        bus = wait_until(all_judged, timeout_s=30, what="every message to be judged")
    elapsed_min = (time.monotonic() - started) / 60

    db.expire_all()
    letters = db.exec(select(RobotDeadLetter)).all()
    made_up = [letter for letter in letters if letter.robot_id != "robot-1"]
    allowance = PER_MINUTE + math.ceil(elapsed_min * PER_MINUTE)
    assert 1 <= len(made_up) <= allowance, f"{len(made_up)} made-up letters, not {allowance}"
    assert [letter.channel for letter in letters if letter.robot_id == "robot-1"] == ["telemetry"]
    assert bus["dead_letters"]["rate_limited"] >= 2000 - allowance
    assert bus["dead_letters"]["pruned_over_cap"] == 0  # the caps are not what bounded them
