"""Robot messages on their way to the database: refused up front when no column could hold
them, a refused batch halved down to the message at fault, one lane per robot served in turn
(each with a byte budget), and a registry that only valid messages and protocols add to.

The writer runs for real (its thread, its queue, both databases); only the count of
transactions is watched, by wrapping ``store_incoming``.
"""

from __future__ import annotations

import json
import math
import threading
import uuid
from collections.abc import Callable
from typing import Any

import pytest
import sqlalchemy as sa
import zenoh
from fastapi.testclient import TestClient
from sqlmodel import Session, select

from app.bus import subscriber
from app.bus.subscriber import (
    BusCounters,
    ByteBudget,
    LoadShedder,
    LoopHandoff,
    Presence,
    RawMessage,
    SummaryQueue,
    SummaryWriter,
    TelemetryRelay,
)
from app.config import Settings
from app.main import create_app
from app.models import Robot, RobotDeadLetter, RobotSummary
from app.services import robot_summaries
from app.services.robot_summaries import SummaryOutcome
from app.services.robots import list_robots
from hcbench_robot.client import RobotClient
from hcbench_wire.clock import utcnow
from hcbench_wire.keys import RobotKeys
from tests import factories
from tests.support.waiting import wait_until

KEYS = RobotKeys("hcbench")
BLOCK = zenoh.CongestionControl.BLOCK


def raw(document: dict[str, Any] | bytes, robot_id: str = "robot-1") -> RawMessage:
    payload = document if isinstance(document, bytes) else json.dumps(document).encode()
    return RawMessage(f"hcbench/robot/{robot_id}/summary", payload, len(payload), utcnow())


class Transactions:
    """Wraps the writer's ``store_incoming``: one call is one transaction. ``refuse`` names
    message ids the database is to refuse (as PostgreSQL refuses a value it cannot take)."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch) -> None:
        self.batches: list[list[str]] = []
        """The robot ids of each transaction's summaries, in order."""
        self.refuse: set[str] = set()
        store = subscriber.store_incoming

        def counted(session: Session, **batch: Any) -> list[SummaryOutcome]:
            summaries = batch.get("summaries", ())
            self.batches.append([item.message.robot_id for item in summaries])
            if self.refuse & {str(item.message.message_id) for item in summaries}:
                raise sa.exc.DataError("INSERT INTO robot_summaries", {}, ValueError("refused"))
            return store(session, **batch)

        monkeypatch.setattr(subscriber, "store_incoming", counted)

    @property
    def count(self) -> int:
        return len(self.batches)


@pytest.fixture
def transactions(monkeypatch: pytest.MonkeyPatch) -> Transactions:
    return Transactions(monkeypatch)


class Writer:
    """A real SummaryWriter with its queue; :meth:`drain` starts it and stops it once the
    queue is empty (stop stores what is queued first)."""

    def __init__(self, engine: sa.Engine, robot_max_bytes: int = 64 * 1024 * 1024) -> None:
        self.counters = BusCounters()
        self.presence = Presence(offline_after_s=10)
        self.queue = SummaryQueue(
            KEYS, ByteBudget(subscriber.QUEUE_MAX_BYTES), self.counters, robot_max_bytes
        )
        self.outcomes: list[SummaryOutcome] = []
        self.writer = SummaryWriter(
            engine=engine,
            keys=KEYS,
            work=self.queue,
            counters=self.counters,
            presence=self.presence,
            max_bytes=4 * 1024 * 1024,
            on_outcomes=self.outcomes.extend,
            on_events=lambda events: None,
            flush_every_s=60,
        )

    def drain(self) -> list[SummaryOutcome]:
        self.writer.start()
        self.writer.stop()
        return self.outcomes


def stored(db: Session) -> list[RobotSummary]:
    db.expire_all()
    return list(db.exec(select(RobotSummary).order_by(RobotSummary.id)))


def letters(db: Session) -> list[RobotDeadLetter]:
    db.expire_all()
    return list(db.exec(select(RobotDeadLetter).order_by(RobotDeadLetter.id)))


# --------------------------------------------------------------------------------------------
# Refused up front; a refused batch halved
# --------------------------------------------------------------------------------------------


def test_a_summary_no_column_can_hold_is_dead_lettered_up_front_and_its_batch_stored_at_once(
    engine: sa.Engine, db: Session, transactions: Transactions
) -> None:
    # Year 1 at +14:00 is year 0 in UTC: it passed validation and failed at INSERT, which
    # sent the whole batch to one transaction per message.
    writer = Writer(engine)
    year_zero = factories.summary_document(started_at="0001-01-01T00:00:00+14:00")
    nul = factories.summary_document(extra={"note": "cut\u0000here"})
    good = [factories.summary_document() for _ in range(62)]
    for document in [*good[:30], year_zero, *good[30:], nul]:
        assert writer.queue.offer(raw(document))

    outcomes = writer.drain()

    assert transactions.count == 1
    assert len(stored(db)) == 62
    by_id = {o.message_id: o for o in outcomes}
    assert by_id[year_zero["message_id"]].outcome == "rejected"
    assert "started_at: timestamp must fall in the years 2000-2100 once converted to UTC" in (
        by_id[year_zero["message_id"]].reason or ""
    )
    assert "contains a NUL character" in (by_id[nul["message_id"]].reason or "")
    assert sorted(json.loads(letter.raw)["message_id"] for letter in letters(db)) == sorted(
        [year_zero["message_id"], nul["message_id"]]
    )
    assert writer.counters.dead_letters == 2 and writer.counters.summaries_stored == 62


@pytest.mark.parametrize("bad", [1, 3])
def test_a_batch_the_database_refuses_is_halved_down_to_the_summaries_at_fault(
    engine: sa.Engine, db: Session, transactions: Transactions, bad: int
) -> None:
    writer = Writer(engine)
    documents = [factories.summary_document() for _ in range(64)]
    refused = {documents[index]["message_id"] for index in (5, 40, 63)[:bad]}
    transactions.refuse = refused
    for document in documents:
        assert writer.queue.offer(raw(document))

    outcomes = writer.drain()

    # One for the batch, two per halving on the way to each bad one, one per dead letter
    # (one by one, as before, it was 1 + 64 + bad).
    assert transactions.count <= 1 + bad * (2 * math.log2(64) + 1)
    assert {o.message_id for o in outcomes if o.outcome == "rejected"} == refused
    assert len(stored(db)) == 64 - bad
    for letter in letters(db):
        assert "the server could not store this summary (ValueError: refused)" in letter.reason
        assert json.loads(letter.raw)["message_id"] in refused


def test_a_copy_another_instance_stored_meanwhile_is_a_duplicate_and_the_rest_stored(
    engine: sa.Engine, db: Session, transactions: Transactions, monkeypatch: pytest.MonkeyPatch
) -> None:
    writer = Writer(engine)
    documents = [factories.summary_document() for _ in range(16)]
    for document in documents:
        assert writer.queue.offer(raw(document))
    split = robot_summaries._split_duplicates
    raced = threading.Event()

    def other_instance_stores_one(session: Session, items: Any) -> Any:
        found = split(session, items)
        if not raced.is_set():  # after the duplicate check, before the INSERT
            raced.set()
            with Session(engine) as other:  # the same bytes: a copy, not a reused id
                factories.store_summary(other, **documents[9])
        return found

    monkeypatch.setattr(robot_summaries, "_split_duplicates", other_instance_stores_one)

    outcomes = writer.drain()

    assert raced.is_set()
    assert sorted(o.outcome for o in outcomes) == ["duplicate"] + ["stored"] * 15
    assert len(stored(db)) == 16 and letters(db) == []


# --------------------------------------------------------------------------------------------
# One lane per robot, served in turn, each with a byte budget
# --------------------------------------------------------------------------------------------


def test_lanes_are_served_in_turn_and_each_keeps_its_robots_order() -> None:
    work = SummaryQueue(KEYS, ByteBudget(10**6), BusCounters())
    for name in ["a1", "a2", "a3", "a4", "a5"]:
        work.offer(raw(name.encode(), "robot-a"))
    work.offer(raw(b"b1", "robot-b"))
    work.offer(raw(b"x1", "robot.bad"))  # no valid robot id: the shared unknown lane
    work.offer(raw(b"c1", "robot-c"))

    first, stopping = work.next_batch(0, max_messages=5, max_bytes=10**6)
    rest, _ = work.next_batch(0, max_messages=5, max_bytes=10**6)

    assert [item.raw for item in first] == [b"a1", b"b1", b"x1", b"c1", b"a2"]
    assert [item.raw for item in rest] == [b"a3", b"a4", b"a5"]
    assert not stopping
    work.stop()
    assert work.next_batch(0, 5, 10**6) == ([], True)


def test_one_robots_large_summaries_do_not_hold_up_another_robots_small_one(
    engine: sa.Engine, db: Session, transactions: Transactions, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(subscriber, "BATCH_MAX_BYTES", 1024 * 1024)
    writer = Writer(engine)
    for _ in range(40):  # about 100 KiB each: four batches' worth
        large = factories.summary_document(robot_id="robot-a", extra={"blob": "x" * 100_000})
        assert writer.queue.offer(raw(large, "robot-a"))
    small = factories.summary_document(robot_id="robot-b")
    assert writer.queue.offer(raw(small, "robot-b"))

    writer.drain()

    assert transactions.count >= 4, "the test needs robot-a's summaries to fill many batches"
    first_with_b = next(n for n, robots in enumerate(transactions.batches) if "robot-b" in robots)
    assert first_with_b == 0, transactions.batches
    assert len(stored(db)) == 41


def test_a_robot_over_its_budget_is_dropped_unacked_while_others_still_get_in() -> None:
    counters = BusCounters()
    budget = ByteBudget(10**6)
    work = SummaryQueue(KEYS, budget, counters, robot_max_bytes=10_000)
    accepted = [work.offer(raw(b"a" * 3000, "robot-a")) for _ in range(5)]
    assert accepted == [True, True, True, False, False]
    assert counters.dropped_robot_budget == 2 and counters.dropped_queue_full == 0
    assert work.offer(raw(b"b" * 3000, "robot-b"))
    # A message larger than the budget still goes in when its robot has nothing waiting.
    assert work.offer(raw(b"c" * 50_000, "robot-c"))
    assert (budget.queued, budget.used) == (5, 62_000)  # dropped ones cost nothing

    batch, _ = work.next_batch(0, max_messages=500, max_bytes=10**6)
    assert not work.offer(raw(b"a" * 3000, "robot-a")), "taken but not stored: still held"
    work.done(batch)
    assert work.offer(raw(b"a" * 3000, "robot-a")), "stored: robot-a has room again"
    assert (budget.queued, budget.used) == (1, 3000)


def test_over_the_bus_a_flooding_robot_is_dropped_and_counted_and_another_is_stored(
    bus_settings: Settings, bus_endpoint: str, db: Session, slow_database: threading.Event
) -> None:
    settings = bus_settings.model_copy(update={"robot_queue_max_bytes": 1024})
    with TestClient(create_app(settings), base_url="http://127.0.0.1") as client:

        def counters() -> dict[str, int]:
            return client.get("/healthz").json()["bus"]["counters"]

        try:
            with (
                RobotClient("robot-a", connect=[bus_endpoint]) as robot_a,
                RobotClient("robot-b", connect=[bus_endpoint]) as robot_b,
            ):
                assert robot_a.wait_for_server() and robot_b.wait_for_server()
                assert robot_a.session is not None and robot_b.session is not None
                flood = [
                    factories.summary_document(robot_id="robot-a", extra={"log": "x" * 1024})
                    for _ in range(10)
                ]
                for document in flood:  # each over 1 KiB: one waits, the others are dropped
                    robot_a.session.put(
                        "hcbench/robot/robot-a/summary",
                        json.dumps(document),
                        congestion_control=BLOCK,
                    )
                wait_until(lambda: counters()["dropped_robot_budget"] == 9, what="robot-a's drops")
                small = factories.summary_document(robot_id="robot-b")
                robot_b.session.put(
                    "hcbench/robot/robot-b/summary", json.dumps(small), congestion_control=BLOCK
                )
                wait_until(lambda: counters()["summaries_received"] == 11, what="robot-b's summary")
                health = client.get("/healthz").json()["bus"]
                assert health["counters"]["dropped_robot_budget"] == 9
                assert health["load"]["queue_depth"] == 2  # robot-a's first and robot-b's
                slow_database.set()
                wait_until(lambda: counters()["summaries_stored"] == 2, what="both stored")
                # Unacked, robot-a sends the dropped ones again: now they get in.
                acks = [robot_a.publish_summary(document) for document in flood[1:3]]
                assert [a.outcome for a in acks if a] == ["stored", "stored"]
        finally:
            slow_database.set()
    assert {s.message_id for s in stored(db)} == {
        flood[0]["message_id"],
        flood[1]["message_id"],
        flood[2]["message_id"],
        small["message_id"],
    }


# --------------------------------------------------------------------------------------------
# Registration: valid messages and protocols only
# --------------------------------------------------------------------------------------------


def registered(db: Session) -> set[str]:
    db.expire_all()
    return set(db.exec(select(Robot.robot_id)))


def shedding_relay(presence: Presence) -> Callable[[str, bytes], None]:
    """A telemetry relay that sheds everything (the writer is behind)."""
    counters, budget = BusCounters(), ByteBudget(10**6)
    handoff = LoopHandoff(None, lambda event: None)
    shedder = LoadShedder(budget, handoff, counters, queue_limit=0)
    assert budget.take(1)  # one message waits: above the limit of 0
    relay = TelemetryRelay(
        keys=KEYS,
        counters=counters,
        presence=presence,
        handoff=handoff,
        dead_letters=lambda letter: None,
        events_per_robot_hz=0.0,
        shedder=shedder,
    )

    def send(key: str, payload: bytes) -> None:
        relay._relay(key, zenoh.ZBytes(payload))
        assert counters.telemetry_shed > 0

    return send


def test_signs_anyone_can_fake_register_no_robot_and_a_valid_message_or_protocol_does(
    db: Session,
) -> None:
    study = factories.make_carton_study(db, robot_id="turtle")
    presence = Presence(offline_after_s=10)
    send_shed = shedding_relay(presence)
    now = utcnow()
    for n in range(50):
        send_shed(f"hcbench/robot/ghost-{n}/telemetry", b"not json")
        presence.connection(f"token-{n}", alive=True, at=now)
        presence.noticed(f"query-{n}", now, "assignment")
    presence.connection("robot..bad", alive=True, at=now)
    presence.flush(db, now)
    assert registered(db) == set()
    assert list_robots(db, now=now, offline_after_s=10)[0].robot_id == "turtle"

    # The robot a protocol names registers by its token; a valid summary registers its robot.
    presence.connection("turtle", alive=True, at=now)
    presence.seen("robot-1", now, "summary")
    events = presence.flush(db, now)
    assert registered(db) == {"turtle", "robot-1"}
    assert {e.data["robot_id"] for e in events} == {"turtle", "robot-1"}
    robots = {r.robot_id: r for r in list_robots(db, now=now, offline_after_s=10)}
    assert set(robots) == {"turtle", "robot-1"}
    assert robots["turtle"].online and robots["turtle"].expected_by == [study.slug]

    # Once registered, shed telemetry keeps a robot's row up to date.
    later = utcnow()
    send_shed("hcbench/robot/robot-1/telemetry", b"not json")
    presence.flush(db, later)
    db.expire_all()
    row = db.exec(select(Robot).where(Robot.robot_id == "robot-1")).one()
    assert row.last_seen_at >= later and row.last_channel == "telemetry"


def test_strangers_are_kept_in_bounded_memory(db: Session) -> None:
    presence = Presence(offline_after_s=10)
    now = utcnow()
    for n in range(subscriber.STRANGERS_MAX + 500):
        presence.connection(f"token-{n}", alive=True, at=now)
    assert len(presence._last_seen) == len(presence._connected) == subscriber.STRANGERS_MAX
    presence.flush(db, now)
    assert registered(db) == set()


def test_over_the_bus_broken_telemetry_from_unknown_ids_registers_nobody(
    bus_client: TestClient, bus_endpoint: str, db: Session
) -> None:
    with RobotClient("robot-1", connect=[bus_endpoint]) as robot:
        assert robot.wait_for_server() and robot.session is not None
        for n in range(50):
            robot.session.put(
                f"hcbench/robot/ghost-{n}/telemetry", b"not json", congestion_control=BLOCK
            )
        wait_until(
            lambda: (
                bus_client.get("/healthz").json()["bus"]["counters"]["telemetry_rejected"] == 50
            ),
            what="the broken telemetry to be judged",
        )
        ack = robot.publish_summary(factories.summary_document(message_id=str(uuid.uuid4())))
        assert ack is not None and ack.outcome == "stored"
        # robot-1's token and queries alone would not have registered it; its summary does.
        wait_until(lambda: registered(db) == {"robot-1"}, what="robot-1 to be registered")
    assert registered(db) == {"robot-1"}
