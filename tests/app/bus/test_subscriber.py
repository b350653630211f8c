"""The server's subscriber over real Zenoh sessions on loopback: summaries, telemetry, the
assignment queryable, and everything a misbehaving robot can send."""

from __future__ import annotations

import json
import threading
import uuid

import pytest
import zenoh
from fastapi.testclient import TestClient
from sqlmodel import Session, select

from app.models import RobotDeadLetter, RobotSummary, Study, TrialStatus
from app.services.robot_summaries import DEAD_LETTER_RAW_BYTES
from hcbench_robot.client import RobotClient
from hcbench_wire.clock import utcnow
from hcbench_wire.schemas import TELEMETRY_SCHEMA
from tests import factories
from tests.support.bus import EventLog, ros2_string
from tests.support.waiting import wait_until

BLOCK = zenoh.CongestionControl.BLOCK


@pytest.fixture
def study(db: Session) -> Study:
    return factories.make_carton_study(db)


def summaries(db: Session) -> list[RobotSummary]:
    db.expire_all()
    return list(db.exec(select(RobotSummary).order_by(RobotSummary.id)))


def dead_letters(db: Session) -> list[RobotDeadLetter]:
    db.expire_all()
    return list(db.exec(select(RobotDeadLetter).order_by(RobotDeadLetter.id)))


def telemetry(seq: int = 0, robot_id: str = "robot-1", **fields) -> dict:  # type: ignore[no-untyped-def]
    return {
        "schema": TELEMETRY_SCHEMA,
        "robot_id": robot_id,
        "stamp": "2026-12-12T10:00:00+00:00",
        "seq": seq,
        "pose": {"x": 1.0, "y": 2.0, "theta": 0.0},
        "velocity": {"linear_mps": 0.2},
        **fields,
    }


def test_a_valid_summary_is_stored_attached_acked_and_announced(
    bus_client: TestClient, robot: RobotClient, db: Session, study: Study
) -> None:
    trial = factories.make_trial(db, study, status=TrialStatus.running)
    log = EventLog(bus_client.app.state.events)
    document = factories.summary_document()

    ack = robot.publish_summary(document)

    assert ack is not None and ack.outcome == "stored"
    assert (ack.status, ack.trial_id, ack.message_id) == (
        "assigned",
        trial.id,
        document["message_id"],
    )
    (row,) = summaries(db)
    assert row.id == ack.summary_id and row.trial_id == trial.id
    assert json.loads(row.raw_payload) == document
    (event,) = wait_until(lambda: log.of_type("robot.summary"), what="the live event")
    assert event.study == study.slug and event.data["summary_id"] == row.id
    # Events reach listeners on the event loop, never on Zenoh's or the writer's thread.
    assert not any("pyo3" in name or "hcbench-bus" in name for name in log.threads)


def test_the_same_summary_twice_is_stored_once(
    bus_client: TestClient, robot: RobotClient, db: Session
) -> None:
    document = factories.summary_document()
    first = robot.publish_summary(document)
    second = robot.publish_summary(document)
    assert first is not None and second is not None
    assert (first.outcome, second.outcome) == ("stored", "duplicate")
    assert second.summary_id == first.summary_id
    assert len(summaries(db)) == 1


MALFORMED = {
    "not JSON": (b"{this is not json", "payload is not JSON"),
    "not UTF-8": (b'{"schema": "\xff"}', "payload is not UTF-8 text"),
    "wrong schema": (
        json.dumps(factories.summary_document(schema="acme.summary/3")).encode(),
        "schema: Input should be 'hcbench.robot-summary/1' (got 'acme.summary/3')",
    ),
    "negative duration": (
        json.dumps(factories.summary_document(duration_s=-12.0)).encode(),
        "duration_s: Input should be greater than or equal to 0 (got -12.0)",
    ),
    "NaN duration": (
        json.dumps(factories.summary_document(duration_s=float("nan"))).encode(),
        "duration_s: Input should be a finite number",
    ),
}


@pytest.mark.parametrize("case", list(MALFORMED))
def test_a_malformed_summary_is_dead_lettered_and_the_robot_told_why(
    bus_client: TestClient, robot: RobotClient, db: Session, case: str
) -> None:
    payload, reason = MALFORMED[case]

    ack = robot.publish_summary(payload)

    assert ack is not None and ack.outcome == "rejected" and reason in ack.reason
    (letter,) = dead_letters(db)
    assert letter.key == "hcbench/robot/robot-1/summary" and letter.robot_id == "robot-1"
    assert reason in letter.reason and letter.raw == payload and letter.raw_size == len(payload)
    assert summaries(db) == []
    health = bus_client.get("/healthz").json()
    assert health["bus"]["counters"]["dead_letters"] == 1
    assert health["bus"]["dead_letters_total"] == 1


def test_a_10_mb_payload_is_refused_size_capped_and_nothing_stalls(
    bus_client: TestClient, robot: RobotClient, db: Session
) -> None:
    huge = json.dumps(factories.summary_document(extra={"blob": "x" * (10 * 1024 * 1024)}))
    ack = robot.publish_summary(huge, timeout_s=30)
    assert ack is not None and ack.outcome == "rejected"
    assert ack.reason.startswith(f"payload too large: {len(huge.encode())} bytes")
    (letter,) = dead_letters(db)
    assert letter.raw_size == len(huge.encode()) and len(letter.raw) == DEAD_LETTER_RAW_BYTES

    # The subscriber goes on as before.
    assert robot.publish_summary(factories.summary_document()).outcome == "stored"


def test_a_burst_of_bad_and_good_messages_is_all_accounted_for(
    bus_client: TestClient, robot: RobotClient, db: Session
) -> None:
    # 200 summaries published back to back, every fifth one cut short (not JSON), one copy
    # of a good one resent: they reach the writer in batches that mix all three.
    assert robot.session is not None
    documents = [json.dumps(factories.summary_document()).encode() for _ in range(200)]
    payloads = [d[:-1] if i % 5 == 0 else d for i, d in enumerate(documents)] + [documents[1]]
    for payload in payloads:  # BLOCK: wait for room rather than let Zenoh drop one
        robot.session.put("hcbench/robot/robot-1/summary", payload, congestion_control=BLOCK)

    def handled() -> dict | None:
        bus = bus_client.get("/healthz").json()["bus"]["counters"]
        done = bus["summaries_stored"] + bus["dead_letters"] + bus["duplicates"]
        return bus if done == len(payloads) else None

    counters = wait_until(handled, what="every message to be handled")
    assert (counters["summaries_stored"], counters["dead_letters"], counters["duplicates"]) == (
        160,
        40,
        1,
    )
    assert len(summaries(db)) == 160 and len(dead_letters(db)) == 40


def test_a_summary_for_an_unknown_trial_waits_unassigned(
    bus_client: TestClient, robot: RobotClient, db: Session, study: Study
) -> None:
    ack = robot.publish_summary(factories.summary_document(trial_id=4242))
    assert ack is not None and ack.outcome == "stored" and ack.status == "unassigned"
    assert ack.reason == "trial 4242 does not exist"
    (row,) = summaries(db)
    assert row.status == "unassigned" and row.reported_trial_id == 4242


def test_telemetry_is_relayed_live_with_the_running_trial_not_stored(
    bus_client: TestClient, robot: RobotClient, db: Session, study: Study
) -> None:
    visit = factories.make_visit(db, study)
    trial = factories.make_trial(db, study, visit=visit, status=TrialStatus.running)
    log = EventLog(bus_client.app.state.events)
    # The registry learns which trial the robot runs within a flush (about a second).
    robot.publish_telemetry(telemetry(0))
    wait_until(
        lambda: bus_client.app.state.robot_bridge.presence.trial_of("robot-1"),
        what="the running trial to be known",
    )
    for seq in range(1, 6):
        robot.publish_telemetry(telemetry(seq))

    events = wait_until(
        lambda: [e for e in log.of_type("robot.telemetry") if e.data["seq"] == 5],
        what="telemetry events",
    )
    (last,) = events
    assert last.study == study.slug and last.session_id == visit.id
    assert last.data["trial_id"] == trial.id and last.data["pose"]["x"] == 1.0
    assert "schema" not in last.data
    assert summaries(db) == [] and dead_letters(db) == []
    robots = wait_until(
        lambda: [
            r for r in bus_client.get("/api/robots", headers=_viewer(db)).json() if r["online"]
        ],
        what="the robot to show online",
    )
    assert robots[0]["robot_id"] == "robot-1"
    assert robots[0]["current_trial"]["trial_id"] == trial.id


def _viewer(db: Session) -> dict[str, str]:
    return factories.bearer(factories.make_token(db, factories.make_user(db, "viewer")))


def test_broken_telemetry_leaves_one_dead_letter_not_one_per_message(
    bus_client: TestClient, robot: RobotClient, db: Session
) -> None:
    for seq in range(20):
        robot.publish_telemetry(telemetry(seq, pose={"x": 1.0}))  # y and theta missing
    wait_until(
        lambda: bus_client.get("/healthz").json()["bus"]["counters"]["telemetry_rejected"] == 20,
        what="every telemetry message to be judged",
    )
    (letter,) = wait_until(lambda: dead_letters(db), what="the dead letter")
    assert letter.channel == "telemetry" and "pose.y: Field required" in letter.reason


def test_telemetry_is_thinned_per_robot(bus_settings, db: Session, bus_endpoint: str) -> None:  # type: ignore[no-untyped-def]
    from app.main import create_app

    settings = bus_settings.model_copy(update={"robot_telemetry_event_hz": 2.0})
    with TestClient(create_app(settings), base_url="http://127.0.0.1") as client:
        log = EventLog(client.app.state.events)
        with RobotClient("robot-1", connect=[bus_endpoint]) as robot:
            robot.wait_for_server()
            wait_until(lambda: robot.publish_telemetry(telemetry(0)) or log.events, what="first")
            for seq in range(1, 40):
                robot.publish_telemetry(telemetry(seq))
            counters = wait_until(
                lambda: (
                    (c := client.get("/healthz").json()["bus"]["counters"])["telemetry_received"]
                    >= 40
                    and c
                ),
                what="all telemetry",
            )
    # 40 messages within well under a second at 2 events per second and robot.
    assert counters["telemetry_relayed"] <= 3
    assert (
        counters["telemetry_thinned"]
        == counters["telemetry_received"] - counters["telemetry_relayed"]
    )


def test_the_assignment_queryable_answers_the_running_trial(
    bus_client: TestClient, robot: RobotClient, db: Session, study: Study
) -> None:
    idle = robot.query_assignment()
    assert idle is not None and idle.robot_id == "robot-1" and idle.trial is None

    trial = factories.make_trial(db, study, condition="MB", status=TrialStatus.running)
    busy = robot.query_assignment()
    assert busy is not None and busy.trial is not None
    assert (busy.trial.trial_id, busy.trial.condition, busy.trial.study) == (
        trial.id,
        "MB",
        study.slug,
    )
    assert busy.trial.protocol.waypoints["R1"] == (1.25, 3.2)


def test_the_server_restarting_mid_stream_loses_and_doubles_nothing(
    bus_settings, db: Session, bus_endpoint: str
) -> None:  # type: ignore[no-untyped-def]
    from app.main import create_app

    documents = [factories.summary_document() for _ in range(30)]
    acks: list = []
    first_half = threading.Event()

    def publish_all(robot: RobotClient) -> None:
        for index, document in enumerate(documents):
            acks.append(robot.publish_summary(document, timeout_s=30, resend_every_s=0.3))
            if index == 9:
                first_half.set()

    with RobotClient("robot-1", connect=[bus_endpoint]) as robot:
        publisher = threading.Thread(target=publish_all, args=(robot,))
        with TestClient(create_app(bus_settings), base_url="http://127.0.0.1"):
            assert robot.wait_for_server()
            publisher.start()
            assert first_half.wait(20)
        # The server is down now; the robot keeps resending until the new one acks.
        restarted_at = utcnow()
        with TestClient(create_app(bus_settings), base_url="http://127.0.0.1"):
            publisher.join(60)
    assert not publisher.is_alive()

    assert all(ack is not None and ack.outcome in ("stored", "duplicate") for ack in acks)
    stored = summaries(db)
    assert sorted(s.message_id for s in stored) == sorted(d["message_id"] for d in documents)
    # Both servers stored part of the stream.
    assert any(s.received_at < restarted_at for s in stored)
    assert any(s.received_at > restarted_at for s in stored)


def test_a_robot_id_outside_the_rules_is_dead_lettered(
    bus_client: TestClient, robot: RobotClient, db: Session
) -> None:
    assert robot.session is not None
    robot.session.put("hcbench/robot/robot.one/summary", json.dumps(factories.summary_document()))
    (letter,) = wait_until(lambda: dead_letters(db), what="the dead letter")
    assert letter.robot_id is None
    assert "robot id 'robot.one' in the key must be 1-64 letters" in letter.reason


def test_a_message_id_is_kept_as_the_robot_wrote_it_in_acks() -> None:
    # The ack of a refused message carries the id as written, so the robot can match it.
    from hcbench_robot.client import _message_ids_of

    upper = str(uuid.uuid4()).upper()
    assert _message_ids_of(json.dumps({"message_id": upper}).encode()) == {upper, upper.lower()}
    assert _message_ids_of(b"garbage") == {None}


def test_a_summary_in_a_ros2_string_from_the_dds_bridge_is_stored(
    bus_client: TestClient, robot: RobotClient, db: Session
) -> None:
    document = factories.summary_document()
    ack = robot.publish_summary(ros2_string(json.dumps(document)))
    assert ack is not None and ack.outcome == "stored"
    (row,) = summaries(db)
    assert json.loads(row.raw_payload) == document  # the JSON inside, not the CDR around it


def test_a_summary_dated_beyond_the_columns_is_dead_lettered_up_front_not_lost(
    bus_client: TestClient, robot: RobotClient, db: Session
) -> None:
    # Valid ISO 8601, but past the year 9999 once converted to UTC: no database column holds
    # it, so the wire refuses it before the batch's transaction (tests/app/bus/test_fair_ingest).
    odd = factories.summary_document(
        started_at="9999-12-31T22:00:00-05:00", ended_at="9999-12-31T23:00:00-05:00"
    )
    good = factories.summary_document()
    acks = [robot.publish_summary(odd), robot.publish_summary(good)]
    assert [a.outcome for a in acks if a] == ["rejected", "stored"]
    assert "started_at: timestamp must fall in the years 2000-2100 once converted to UTC" in (
        acks[0].reason
    )
    (letter,) = dead_letters(db)
    assert json.loads(letter.raw) == odd
