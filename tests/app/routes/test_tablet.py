"""The tablet's API: pairing, its limits, drafts, submissions that never duplicate or half-store."""

from __future__ import annotations

import uuid
from concurrent.futures import ThreadPoolExecutor
from datetime import timedelta

import pytest
from fastapi.testclient import TestClient
from sqlmodel import Session, func, select

from app.instruments import load_instrument
from app.models import Answer, AuditEvent, BlockStatus, Response, SessionBlock, TabletDevice
from app.services.questionnaires import item_order
from tests import factories
from tests.support.sse import sse_events
from tests.support.tablet import TabletClient

ROSAS_ITEMS = [item.id for item in load_instrument("rosas").items]


@pytest.fixture
def study(db: Session):  # type: ignore[no-untyped-def]
    return factories.make_study(db, slug="tab")


@pytest.fixture
def visit(db: Session, study):  # type: ignore[no-untyped-def]
    return factories.visit_awaiting_questionnaire(db, study)


@pytest.fixture
def tablet(client: TestClient, app, visit, experimenter_headers):  # type: ignore[no-untyped-def]
    pairing = client.post(
        f"/api/studies/tab/sessions/{visit.id}/tablet/pairing", headers=experimenter_headers
    )
    assert pairing.status_code == 201, pairing.text
    device = TabletClient(app)
    assert device.pair(pairing.json()["code"]).status_code == 200
    return device


def submission(state: dict, value: int = 5, **changes) -> dict:  # type: ignore[no-untyped-def]
    q = state["questionnaire"]
    body = {
        "client_id": q["client_id"],
        "block_id": q["block_id"],
        "instrument": q["instrument"]["id"],
        "version": q["instrument"]["version"],
        "item_order_seed": q["item_order_seed"],
        "answers": factories.rosas_answers(value),
        "total_time_s": 42.5,
    }
    body.update(changes)
    return body


def count(db: Session, model) -> int:  # type: ignore[no-untyped-def]
    return db.exec(select(func.count()).select_from(model)).one()


def test_pairing_code_qr_and_one_time_use(
    client: TestClient, app, db: Session, visit, experimenter_headers
) -> None:  # type: ignore[no-untyped-def]
    pairing = client.post(
        f"/api/studies/tab/sessions/{visit.id}/tablet/pairing", headers=experimenter_headers
    ).json()
    assert len(pairing["code"]) == 6 and pairing["url"].endswith(f"/tablet?code={pairing['code']}")
    assert pairing["qr_svg"].startswith("<svg")
    first = TabletClient(app)
    paired = first.pair(pairing["code"].lower())  # codes are case-insensitive
    assert paired.status_code == 200
    assert (
        "hcbench_tablet" in paired.headers["set-cookie"]
        and "HttpOnly" in paired.headers["set-cookie"]
    )
    second = TabletClient(app)
    reused = second.pair(pairing["code"])
    assert reused.status_code == 401 and "unknown or has expired" in reused.json()["detail"]
    status = client.get(
        f"/api/studies/tab/sessions/{visit.id}/tablet", headers=experimenter_headers
    ).json()
    assert status["paired"] is True and status["devices"] == 1


def test_expired_codes_do_not_pair(
    client: TestClient, app, db: Session, visit, experimenter_headers
) -> None:  # type: ignore[no-untyped-def]
    code = client.post(
        f"/api/studies/tab/sessions/{visit.id}/tablet/pairing", headers=experimenter_headers
    ).json()["code"]
    device = db.exec(select(TabletDevice).where(TabletDevice.pairing_code == code)).one()
    device.code_expires_at = device.code_expires_at - timedelta(hours=1)
    db.add(device)
    db.commit()
    assert TabletClient(app).pair(code).status_code == 401


def test_state_shows_the_questionnaire_without_naming_the_condition(
    tablet, db: Session, visit
) -> None:  # type: ignore[no-untyped-def]
    response = tablet.state()
    assert response.status_code == 200
    state = response.json()
    assert state["state"] == "questionnaire"
    q = state["questionnaire"]
    assert q["block_number"] == 1 and q["blocks_total"] == 5
    ids = [item["id"] for item in q["instrument"]["items"]]
    assert sorted(ids) == sorted(ROSAS_ITEMS)
    assert ids == item_order(ROSAS_ITEMS, q["item_order_seed"])  # the order comes from the seed
    assert q["instrument"]["scale"]["min"] == 1 and q["instrument"]["scale"]["max"] == 9
    text = response.text
    for forbidden in ("SNL", "TDP", "CADRL", "move_base", "Human-human", "Social Navigation"):
        assert forbidden not in text
    uuid.UUID(q["client_id"])
    assert tablet.state().json()["questionnaire"]["item_order_seed"] == q["item_order_seed"]


def test_submission_stores_one_response_and_opens_the_next_block(
    tablet, client: TestClient, db: Session, visit, experimenter_headers
) -> None:  # type: ignore[no-untyped-def]
    state = tablet.state().json()
    body = submission(state, value=7)
    first = tablet.submit(body)
    assert first.status_code == 201, first.text
    ack = first.json()
    assert ack["created"] is True and ack["client_id"] == body["client_id"]
    assert "scores" not in ack and "answers" not in ack  # the participant gets no scores
    stored = client.get(
        f"/api/studies/tab/responses/{ack['id']}", headers=experimenter_headers
    ).json()
    assert stored["scores"]["warmth"] == {"score": 7.0, "score_norm": 0.75}  # (7-1)/(9-1)
    assert stored["total_time_s"] == 42.5 and stored["source"] == "tablet"
    assert {a["item_time_ms"] for a in stored["answers"]} == {900 + i for i in range(18)}
    retry = tablet.submit(body)
    assert retry.status_code == 200 and retry.json()["id"] == stored["id"]
    assert retry.json()["created"] is False
    assert count(db, Response) == 1 and count(db, Answer) == 18

    block = db.get(SessionBlock, state["questionnaire"]["block_id"])
    db.refresh(block)
    assert block.status == BlockStatus.completed and block.override_reason is None
    console = client.get(
        f"/api/studies/tab/sessions/{visit.id}", headers=experimenter_headers
    ).json()
    assert console["blocks"][0]["questionnaire"] == "submitted"
    assert console["next_action"]["kind"] == "start_trial"
    assert tablet.state().json()["state"] == "waiting"


def test_a_double_tap_racing_itself_stores_one_response(tablet, db: Session) -> None:  # type: ignore[no-untyped-def]
    body = submission(tablet.state().json())
    with ThreadPoolExecutor(max_workers=4) as pool:
        results = list(pool.map(lambda _: tablet.submit(body), range(4)))
    assert sorted(r.status_code for r in results).count(201) == 1
    assert {r.status_code for r in results} <= {200, 201}
    assert len({r.json()["id"] for r in results}) == 1
    assert count(db, Response) == 1 and count(db, Answer) == 18


@pytest.mark.parametrize(
    ("change", "status", "message"),
    [
        (
            {"answers": factories.rosas_answers({**dict.fromkeys(ROSAS_ITEMS, 5), "happy": 10})},
            422,
            "outside the scale 1..9 for ['happy']",
        ),
        ({"answers": factories.rosas_answers(0)}, 422, "outside the scale"),
        ({"answers": factories.rosas_answers(5)[:-1]}, 422, "missing answers for ['aggressive']"),
        (
            {"answers": factories.rosas_answers(5) + [{"item": "sleepy", "value": 3}]},
            422,
            "unknown items ['sleepy']",
        ),
        (
            {"answers": factories.rosas_answers(5) + [{"item": "happy", "value": 3}]},
            422,
            "repeated: ['happy']",
        ),
        ({"version": "2"}, 422, "Wrong instrument version: this study uses rosas/1"),
        ({"instrument": "godspeed"}, 422, "does not use instrument 'godspeed'"),
        ({"client_id": "not-a-uuid"}, 422, "client_id must be a UUID"),
        ({"answers": [{"item": "happy", "value": "very"}]}, 422, "answers.0.value"),
    ],
)
def test_bad_submissions_are_refused_whole(tablet, db: Session, change, status, message) -> None:  # type: ignore[no-untyped-def]
    response = tablet.submit(submission(tablet.state().json(), **change))
    assert response.status_code == status, response.text
    assert message in response.json()["detail"]
    assert count(db, Response) == 0 and count(db, Answer) == 0


def test_a_tablet_reaches_only_its_own_visit(
    tablet, client: TestClient, db: Session, study, experimenter_headers
) -> None:  # type: ignore[no-untyped-def]
    other_visit = factories.visit_awaiting_questionnaire(db, study)
    other_block = db.exec(
        select(SessionBlock).where(SessionBlock.session_id == other_visit.id)
    ).first()
    response = tablet.submit(submission(tablet.state().json(), block_id=other_block.id))
    assert response.status_code == 403 and "belongs to another visit" in response.json()["detail"]
    # The device cookie opens nothing else.
    assert tablet.http.get("/api/studies").status_code == 401
    assert tablet.http.get(f"/api/studies/tab/sessions/{other_visit.id}").status_code == 401
    assert count(db, Response) == 0


def test_unpairing_locks_the_tablet_out_at_once(
    tablet, client: TestClient, visit, experimenter_headers
) -> None:  # type: ignore[no-untyped-def]
    body = submission(tablet.state().json())
    removed = client.delete(
        f"/api/studies/tab/sessions/{visit.id}/tablet", headers=experimenter_headers
    )
    assert removed.json() == {"unpaired": 1}
    refused = tablet.state()
    assert refused.status_code == 401 and "unpaired" in refused.json()["detail"]
    assert tablet.submit(body).status_code == 401


def test_writes_need_the_tablet_pages_csrf_token(tablet) -> None:  # type: ignore[no-untyped-def]
    body = submission(tablet.state().json())
    response = tablet.http.post("/api/tablet/responses", json=body)
    assert response.status_code == 403 and "CSRF" in response.json()["detail"]


def test_a_questionnaire_not_due_is_a_conflict(
    client: TestClient, app, db: Session, study, experimenter_headers
) -> None:  # type: ignore[no-untyped-def]
    visit = factories.started_visit(db, study)
    code = client.post(
        f"/api/studies/tab/sessions/{visit.id}/tablet/pairing", headers=experimenter_headers
    ).json()["code"]
    device = TabletClient(app)
    device.pair(code)
    assert device.state().json()["state"] == "waiting"
    block = db.exec(select(SessionBlock).where(SessionBlock.session_id == visit.id)).first()
    body = {
        "client_id": str(uuid.uuid4()),
        "block_id": block.id,
        "instrument": "rosas",
        "version": "1",
        "answers": factories.rosas_answers(5),
    }
    response = device.submit(body)
    assert response.status_code == 409 and "not due" in response.json()["detail"]


def test_drafts_are_kept_and_resumed_by_another_tablet(
    tablet, client: TestClient, app, visit, experimenter_headers
) -> None:  # type: ignore[no-untyped-def]
    q = tablet.state().json()["questionnaire"]
    saved = tablet.draft(
        q["block_id"],
        "rosas",
        {
            "client_id": q["client_id"],
            "answers": {"happy": 8, "scary": 2},
            "item_times_ms": {"happy": 1200},
        },
    )
    assert saved.status_code == 200 and saved.json() == {"saved": 2, "total": 18}
    bad = tablet.draft(
        q["block_id"], "rosas", {"client_id": q["client_id"], "answers": {"happy": 12}}
    )
    assert bad.status_code == 422
    status = client.get(
        f"/api/studies/tab/sessions/{visit.id}", headers=experimenter_headers
    ).json()
    assert status["tablet"]["progress"]["answered"] == 2

    # The tablet is swapped: a new one pairs and finds the same draft, order and client id.
    code = client.post(
        f"/api/studies/tab/sessions/{visit.id}/tablet/pairing", headers=experimenter_headers
    ).json()["code"]
    replacement = TabletClient(app)
    replacement.pair(code)
    resumed = replacement.state().json()["questionnaire"]
    assert resumed["draft"]["answers"] == {"happy": 8, "scary": 2}
    assert resumed["client_id"] == q["client_id"]
    assert [i["id"] for i in resumed["instrument"]["items"]] == [
        i["id"] for i in q["instrument"]["items"]
    ]


def test_corrections_keep_the_original_and_are_audited(
    tablet, client: TestClient, db: Session, experimenter_headers, viewer_headers
) -> None:  # type: ignore[no-untyped-def]
    stored = tablet.submit(submission(tablet.state().json(), value=5)).json()
    url = f"/api/studies/tab/responses/{stored['id']}/corrections"
    assert (
        client.post(
            url, json={"item": "happy", "value": 6, "reason": ""}, headers=experimenter_headers
        ).status_code
        == 422
    )
    assert (
        client.post(
            url, json={"item": "happy", "value": 6, "reason": "typo"}, headers=viewer_headers
        ).status_code
        == 403
    )
    bad = client.post(
        url, json={"item": "happy", "value": 11, "reason": "x"}, headers=experimenter_headers
    )
    assert bad.status_code == 422
    fixed = client.post(
        url,
        json={"item": "happy", "value": 9, "reason": "participant said 9 aloud"},
        headers=experimenter_headers,
    )
    assert fixed.status_code == 201, fixed.text
    happy = next(a for a in fixed.json()["answers"] if a["item"] == "happy")
    assert (happy["value"], happy["original_value"], happy["corrected"]) == (9, 5, True)
    # warmth: (9 + 5*5) / 6 = 34/6
    assert fixed.json()["scores"]["warmth"]["score"] == pytest.approx(34 / 6)
    stored_answer = db.exec(select(Answer).where(Answer.item == "happy")).one()
    assert stored_answer.value == 5  # the submitted response itself never changes
    event = db.exec(select(AuditEvent).where(AuditEvent.action == "answer.correct")).one()
    assert event.before == {"item": "happy", "value": 5} and event.after["value"] == 9


def test_paper_answers_entered_by_the_experimenter(
    client: TestClient, db: Session, study, experimenter_headers
) -> None:  # type: ignore[no-untyped-def]
    visit = factories.visit_awaiting_questionnaire(db, study)
    block = db.exec(select(SessionBlock).where(SessionBlock.session_id == visit.id)).first()
    body = {
        "client_id": str(uuid.uuid4()),
        "block_id": block.id,
        "instrument": "rosas",
        "version": "1",
        "answers": factories.rosas_answers(3),
    }
    response = client.post(
        f"/api/studies/tab/sessions/{visit.id}/responses", json=body, headers=experimenter_headers
    )
    assert response.status_code == 201 and response.json()["source"] == "paper"
    listed = client.get("/api/studies/tab/responses", headers=experimenter_headers).json()
    assert [r["id"] for r in listed] == [response.json()["id"]]
    assert listed[0]["scores"]["discomfort"]["score_norm"] == pytest.approx(0.25)  # (3-1)/8


def test_a_study_with_rosas_and_godspeed_asks_both_in_turn(
    client: TestClient, app, db: Session, experimenter_headers
) -> None:  # type: ignore[no-untyped-def]
    protocol = factories.carton_protocol(
        instruments=[{"id": "rosas"}, {"id": "godspeed", "language": "fr"}]
    )
    study = factories.make_study(db, slug="two-q", protocol=protocol)
    visit = factories.visit_awaiting_questionnaire(db, study)
    code = client.post(
        f"/api/studies/two-q/sessions/{visit.id}/tablet/pairing", headers=experimenter_headers
    ).json()["code"]
    device = TabletClient(app)
    device.pair(code)
    first = device.state().json()
    assert first["questionnaire"]["instrument"]["id"] == "rosas"
    assert device.submit(submission(first)).status_code == 201
    block = db.get(SessionBlock, first["questionnaire"]["block_id"])
    db.refresh(block)
    assert block.status == BlockStatus.awaiting_questionnaire  # Godspeed still to come

    second = device.state().json()["questionnaire"]
    instrument = second["instrument"]
    assert (instrument["id"], instrument["kind"], instrument["language"]) == (
        "godspeed",
        "semantic_differential",
        "fr",
    )
    assert (instrument["scale"]["min"], instrument["scale"]["max"]) == (1, 5)
    assert len(instrument["items"]) == 24
    assert all(item["left"] and item["right"] for item in instrument["items"])
    answers = [{"item": item["id"], "value": 4} for item in instrument["items"]]
    body = {
        "client_id": second["client_id"],
        "block_id": second["block_id"],
        "instrument": "godspeed",
        "version": instrument["version"],
        "answers": answers,
    }
    ack = device.submit(body)
    assert ack.status_code == 201, ack.text
    stored = client.get(
        f"/api/studies/two-q/responses/{ack.json()['id']}", headers=experimenter_headers
    ).json()
    assert stored["scores"]["likeability"]["score_norm"] == pytest.approx(0.75)  # (4-1)/4
    db.refresh(block)
    assert block.status == BlockStatus.completed


def test_the_tablet_stream_sends_its_state_again_when_the_visit_changes(
    client: TestClient, app, db: Session, tablet, visit, experimenter_headers
) -> None:  # type: ignore[no-untyped-def]
    with tablet.http.stream("GET", "/api/tablet/events") as stream:
        assert stream.headers["content-type"].startswith("text/event-stream")
        received = sse_events(stream.iter_lines())
        _id, kind, state = next(received)
        assert kind == "state" and state == tablet.state().json()
        assert state["state"] == "questionnaire"
        assert app.state.engine.pool.checkedout() == 0  # the stream holds no connection
        block_id = state["questionnaire"]["block_id"]
        # The tablet's own progress is not news to it; the experimenter's paper entry is.
        client_id = state["questionnaire"]["client_id"]
        progress = {"client_id": client_id, "answers": {ROSAS_ITEMS[0]: 5}}
        assert tablet.draft(block_id, "rosas", progress).status_code == 200
        paper = submission(state)
        client.post(
            f"/api/studies/tab/sessions/{visit.id}/responses",
            json={**paper, "client_id": str(uuid.uuid4())},
            headers=experimenter_headers,
        ).raise_for_status()
        _id, kind, state = next(received)
        assert kind == "state" and state["state"] == "waiting"
