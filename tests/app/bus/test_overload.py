"""Overload over a real Zenoh session: while the database is behind, telemetry is shed, never
summaries or answers, and /healthz and the console say so."""

from __future__ import annotations

import json
import threading
import uuid
from collections.abc import Iterator
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlmodel import Session, func, select

from app.bus import subscriber
from app.config import Settings
from app.main import create_app
from app.models import RobotSummary, Role
from app.models.questionnaire import Response as QuestionnaireResponse
from app.security import CSRF_COOKIE, CSRF_HEADER, new_csrf_cookie
from app.services import questionnaires, tablets
from hcbench_robot.client import RobotClient
from tests import factories
from tests.support.waiting import wait_until

SHED_ABOVE = 20
SUMMARIES = 60


@pytest.fixture
def overload_client(bus_settings: Settings, slow_database: threading.Event) -> Iterator[TestClient]:
    settings = bus_settings.model_copy(update={"robot_shed_telemetry_above": SHED_ABOVE})
    with TestClient(create_app(settings), base_url="http://127.0.0.1") as client:
        try:
            yield client
        finally:
            slow_database.set()  # a failed test must not leave the writer waiting at shutdown


def bus_health(client: TestClient) -> dict[str, Any]:
    return client.get("/healthz").json()["bus"]


def test_flood_sheds_telemetry_first_and_keeps_every_summary_and_answer(
    overload_client: TestClient,
    slow_database: threading.Event,
    bus_endpoint: str,
    db: Session,
) -> None:
    client = overload_client
    study = factories.make_study(db, slug="flood")
    visit = factories.visit_awaiting_questionnaire(db, study)
    pairing = tablets.create_pairing(db, visit=visit, public_url="http://x", actor=None)
    _device, device_token = tablets.pair_device(db, code=pairing.code)
    due = questionnaires.tablet_state(db, study=study, visit=visit)["questionnaire"]
    viewer = factories.bearer(factories.make_token(db, factories.make_user(db, Role.viewer)))

    message_ids = [str(uuid.uuid4()) for _ in range(SUMMARIES)]
    with RobotClient("robot-1", connect=[bus_endpoint]) as robot:
        assert robot.wait_for_server()
        assert robot.session is not None
        summary_key = robot.keys.key("robot-1", "summary")
        telemetry_key = robot.keys.key("robot-1", "telemetry")
        for message_id in message_ids:
            robot.session.put(
                summary_key, json.dumps(factories.summary_document(message_id=message_id))
            )
        wait_until(
            lambda: bus_health(client)["load"]["queue_depth"] > SHED_ABOVE,
            what="the summaries to queue up behind the stalled database",
        )
        for seq in range(200):
            robot.session.put(telemetry_key, json.dumps(factories.telemetry_document(seq)))
        health = wait_until(
            lambda: (h := bus_health(client))["counters"]["telemetry_shed"] > 0 and h,
            what="telemetry to be shed",
        )

        # /healthz says so, and the server is degraded rather than down.
        assert health["load"]["state"] == "shedding telemetry"
        assert "shedding telemetry" in health["notice"]
        whole = client.get("/healthz")
        assert whole.status_code == 200
        assert whole.json()["status"] == "degraded"

        # Answers are not shed: a tablet submission is stored while the bus is behind.
        csrf = new_csrf_cookie()
        client.cookies.set(CSRF_COOKIE, csrf)
        client.cookies.set("hcbench_tablet", device_token)
        submitted = client.post(
            "/api/tablet/responses",
            json={
                "client_id": due["client_id"],
                "block_id": due["block_id"],
                "instrument": "rosas",
                "version": "1",
                "item_order_seed": due["item_order_seed"],
                "answers": factories.rosas_answers(5),
            },
            headers={CSRF_HEADER: client.app.state.signer.csrf_token_for(csrf)},
        )
        assert submitted.status_code == 201, submitted.text
        client.cookies.clear()

        # The console carries the banner the health poll fills.
        page = client.get(f"/studies/flood/sessions/{visit.id}", headers=viewer)
        assert 'id="load-notice"' in page.text

        # The database catches up: every summary is stored once, shedding stops.
        slow_database.set()
        wait_until(
            lambda: bus_health(client)["counters"]["summaries_stored"] == SUMMARIES,
            timeout_s=30,
            what="every queued summary to be stored",
        )
        wait_until(
            lambda: bus_health(client)["load"]["state"] == "normal",
            what="shedding to stop",
        )
    counters = bus_health(client)["counters"]
    assert counters["dropped_queue_full"] == 0
    assert counters["dead_letters"] == 0
    assert "notice" not in bus_health(client)
    db.expire_all()
    stored = db.exec(select(RobotSummary.message_id)).all()
    assert sorted(str(m) for m in stored) == sorted(message_ids)
    answers = db.exec(select(func.count()).select_from(QuestionnaireResponse)).one()
    assert answers == 1


def test_load_shedder_starts_above_the_limit_and_stops_below_half() -> None:
    counters = subscriber.BusCounters()
    budget = subscriber.ByteBudget(10_000)
    handoff = subscriber.LoopHandoff(None, lambda event: None)
    shedder = subscriber.LoadShedder(budget, handoff, counters, queue_limit=4)
    for _ in range(4):
        assert budget.take(10)
    assert not shedder.shed_telemetry()
    assert budget.take(10)
    assert shedder.shed_telemetry()
    budget.give_back(10)
    budget.give_back(10)
    assert shedder.shed_telemetry(), "3 waiting is above half the limit: still shedding"
    budget.give_back(10)
    assert not shedder.shed_telemetry()
    assert counters.telemetry_shed == 2
    assert shedder.report()["episodes"] == 1
