"""A resent submission is a retry only when its content is the same (issue 13, Integrity).

The same client id with other answers, fewer items or an out-of-range value is a 409 that
names what differs, and nothing changes; two tablets of one visit share the draft's client
id, so when they race with different answers one is stored (201) and the other told so (409).
"""

from __future__ import annotations

import importlib.util
import threading
from pathlib import Path

import httpx
import pytest
from fastapi.testclient import TestClient
from sqlmodel import Session, func, select

from app.config import PROJECT_ROOT
from app.instruments import load_instrument
from app.models import Answer, AuditEvent, Response
from app.services.questionnaires import content_sha256
from tests import factories
from tests.support.tablet import TabletClient

ROSAS_ITEMS = [item.id for item in load_instrument("rosas").items]
RACES = 6


def paired_tablet(app, client: TestClient, visit, headers, slug: str) -> TabletClient:  # type: ignore[no-untyped-def]
    pairing = client.post(
        f"/api/studies/{slug}/sessions/{visit.id}/tablet/pairing", headers=headers
    )
    assert pairing.status_code == 201, pairing.text
    device = TabletClient(app)
    assert device.pair(pairing.json()["code"]).status_code == 200
    return device


@pytest.fixture
def visit(db: Session):  # type: ignore[no-untyped-def]
    study = factories.make_study(db, slug="integrity")
    return factories.visit_awaiting_questionnaire(db, study)


@pytest.fixture
def tablet(app, client: TestClient, visit, experimenter_headers) -> TabletClient:  # type: ignore[no-untyped-def]
    return paired_tablet(app, client, visit, experimenter_headers, "integrity")


def submission(state: dict, answers: list[dict] | None = None) -> dict:  # type: ignore[type-arg]
    q = state["questionnaire"]
    return {
        "client_id": q["client_id"],
        "block_id": q["block_id"],
        "instrument": q["instrument"]["id"],
        "version": q["instrument"]["version"],
        "item_order_seed": q["item_order_seed"],
        "answers": answers if answers is not None else factories.rosas_answers(2),
        "total_time_s": 42.5,
    }


def stored_rows(db: Session) -> tuple[list[tuple], int]:  # type: ignore[type-arg]
    """Every stored response and answer (as plain values) and the number of audit events."""
    db.expire_all()
    responses = [
        (r.id, r.client_id, r.total_time_s, r.content_sha256) for r in db.exec(select(Response))
    ]
    answers = [(a.response_id, a.item, a.value, a.item_time_ms) for a in db.exec(select(Answer))]
    audit = db.exec(select(func.count()).select_from(AuditEvent)).one()
    return sorted(responses) + sorted(answers), audit


def test_a_resend_with_the_same_content_is_a_retry(tablet, db: Session) -> None:  # type: ignore[no-untyped-def]
    body = submission(tablet.state().json())
    first = tablet.submit(body)
    assert first.status_code == 201, first.text
    before = stored_rows(db)
    # The same content in another order, with the language spelled out, is the same content.
    again = {**body, "answers": list(reversed(body["answers"])), "language": "en"}
    retry = tablet.submit(again)
    assert retry.status_code == 200, retry.text
    assert retry.json()["created"] is False and retry.json()["id"] == first.json()["id"]
    assert stored_rows(db) == before


def with_values(changes: dict[str, int]) -> list[dict]:  # type: ignore[type-arg]
    return factories.rosas_answers({**dict.fromkeys(ROSAS_ITEMS, 2), **changes})


@pytest.mark.parametrize(
    ("answers", "named"),
    [
        pytest.param(factories.rosas_answers(9), "the answers to all 18 items differ"),
        pytest.param(
            with_values({"happy": 7, "awkward": 3}), "the answers to items awkward, happy differ"
        ),
        pytest.param(
            factories.rosas_answers(2)[:5],
            "items " + ", ".join(sorted(ROSAS_ITEMS[5:])) + " are missing from this submission",
        ),
        pytest.param(with_values({"happy": 99}), "the answers to items happy differ"),
        pytest.param(
            [
                {**a, "time_ms": a["time_ms"] + 1} if a["item"] == "happy" else a
                for a in factories.rosas_answers(2)
            ],
            "the answer times of items happy differ",
        ),
    ],
    ids=["all-nines", "two-values", "five-items", "out-of-range", "one-time"],
)
def test_a_resend_with_other_content_is_a_conflict_that_names_it(
    tablet, db: Session, answers, named
) -> None:  # type: ignore[no-untyped-def]
    body = submission(tablet.state().json())
    first = tablet.submit(body)
    assert first.status_code == 201, first.text
    before = stored_rows(db)
    refused = tablet.submit({**body, "answers": answers})
    assert refused.status_code == 409, refused.text
    detail = refused.json()["detail"]
    assert named in detail
    assert f"stored response of {first.json()['submitted_at'][:10]}" in detail
    assert "nothing was changed" in detail
    assert stored_rows(db) == before  # no response, answer or audit event written or changed
    # ...and the original, resent, is still a retry.
    assert tablet.submit(body).status_code == 200


def test_a_different_total_time_is_named(tablet, db: Session) -> None:  # type: ignore[no-untyped-def]
    body = submission(tablet.state().json())
    assert tablet.submit(body).status_code == 201
    refused = tablet.submit({**body, "total_time_s": 40.0})
    assert refused.status_code == 409
    assert "the total time differs (40 s, stored: 42.5 s)" in refused.json()["detail"]


def race(bodies: dict[TabletClient, dict]) -> dict[TabletClient, httpx.Response]:  # type: ignore[type-arg]
    """Each tablet sends its body at the same moment (threads released by one barrier)."""
    start = threading.Barrier(len(bodies))
    results: dict[TabletClient, httpx.Response] = {}

    def send(device: TabletClient) -> None:
        start.wait()
        results[device] = device.submit(bodies[device])

    threads = [threading.Thread(target=send, args=(device,)) for device in bodies]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    return results


def test_two_tablets_racing_with_one_client_id_store_exactly_the_winners_answers(
    app, client: TestClient, db: Session, experimenter_headers
) -> None:  # type: ignore[no-untyped-def]
    study = factories.make_study(db, slug="race")
    for attempt in range(RACES):
        visit = factories.visit_awaiting_questionnaire(db, study)
        first = paired_tablet(app, client, visit, experimenter_headers, "race")
        second = paired_tablet(app, client, visit, experimenter_headers, "race")
        state = first.state().json()
        assert (
            second.state().json()["questionnaire"]["client_id"]
            == (state["questionnaire"]["client_id"])
        )  # the draft's client id is shared by both tablets
        bodies = {
            first: submission(state, factories.rosas_answers(2)),
            second: submission(state, factories.rosas_answers(8)),
        }
        results = race(bodies)
        codes = sorted(r.status_code for r in results.values())
        assert codes == [201, 409], (attempt, [r.text for r in results.values()])
        winner = next(d for d, r in results.items() if r.status_code == 201)
        loser = next(d for d, r in results.items() if r.status_code == 409)
        assert "differ" in results[loser].json()["detail"]
        db.expire_all()
        response = db.exec(
            select(Response).where(Response.client_id == state["questionnaire"]["client_id"])
        ).one()
        stored = {
            a.item: a.value
            for a in db.exec(select(Answer).where(Answer.response_id == response.id))
        }
        assert stored == {a["item"]: a["value"] for a in bodies[winner]["answers"]}


def test_bulk_written_responses_without_a_hash_compare_by_their_answers(
    tablet, db: Session
) -> None:  # type: ignore[no-untyped-def]
    body = submission(tablet.state().json())
    assert tablet.submit(body).status_code == 201
    response = db.exec(select(Response)).one()
    response.content_sha256 = None  # as the demo and bundle imports write them
    db.add(response)
    db.commit()
    assert tablet.submit(body).status_code == 200
    refused = tablet.submit({**body, "answers": factories.rosas_answers(9)})
    assert refused.status_code == 409
    assert "the answers to all 18 items differ" in refused.json()["detail"]


def test_the_migration_hashes_as_the_service_does() -> None:
    path = Path(PROJECT_ROOT) / "migrations/versions/20261216_0007_response_content_hash.py"
    spec = importlib.util.spec_from_file_location("migration_0007", path)
    assert spec is not None and spec.loader is not None
    migration = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(migration)
    cases = [
        ("rosas/1", "en", [("happy", 2, 900), ("awkward", 9, None)], 42.5),
        ("godspeed/1", "fr", [("b", 1, 0), ("a", 5, 12)], None),
        ("rosas/1", "en", [], 3),
    ]
    for case in cases:
        assert migration.content_sha256(*case) == content_sha256(*case)
