"""An unpaired tablet knows at once; what it keeps shows on the console; the status is true."""

from __future__ import annotations

import uuid

import pytest
from fastapi.testclient import TestClient
from sqlmodel import Session

from app.routes import sse
from app.services import tablets as tablet_service
from tests import factories
from tests.support.sse import sse_events
from tests.support.tablet import TabletClient


@pytest.fixture
def study(db: Session):  # type: ignore[no-untyped-def]
    return factories.make_study(db, slug="unp")


@pytest.fixture
def visit(db: Session, study):  # type: ignore[no-untyped-def]
    return factories.visit_awaiting_questionnaire(db, study)


def pair(client: TestClient, app, visit, headers: dict[str, str]) -> TabletClient:  # type: ignore[no-untyped-def]
    code = client.post(
        f"/api/studies/unp/sessions/{visit.id}/tablet/pairing", headers=headers
    ).json()["code"]
    device = TabletClient(app)
    assert device.pair(code).status_code == 200
    return device


def tablet_status(client: TestClient, visit, headers: dict[str, str]) -> dict:  # type: ignore[no-untyped-def]
    answer = client.get(f"/api/studies/unp/sessions/{visit.id}/tablet", headers=headers)
    assert answer.status_code == 200, answer.text
    return answer.json()


def unpair(client: TestClient, visit, headers: dict[str, str]) -> None:  # type: ignore[no-untyped-def]
    answer = client.delete(f"/api/studies/unp/sessions/{visit.id}/tablet", headers=headers)
    assert answer.status_code == 200, answer.text


def held(device: TabletClient, items: list[dict]):  # type: ignore[no-untyped-def]
    return device.http.put("/api/tablet/held", json={"items": items}, headers=device.headers())


def submission_item(visit, state: dict, **changes) -> dict:  # type: ignore[no-untyped-def]
    q = state["questionnaire"]
    item = {
        "kind": "submission",
        "session_id": visit.id,
        "block_id": q["block_id"],
        "instrument": q["instrument"]["id"],
        "client_id": q["client_id"],
        "answered": 18,
        "total": 18,
    }
    item.update(changes)
    return item


def submission(state: dict, value: int = 6) -> dict:
    q = state["questionnaire"]
    return {
        "client_id": q["client_id"],
        "block_id": q["block_id"],
        "instrument": q["instrument"]["id"],
        "version": q["instrument"]["version"],
        "item_order_seed": q["item_order_seed"],
        "answers": factories.rosas_answers(value),
    }


def test_the_stream_tells_an_unpaired_tablet_at_once_and_ends(
    client: TestClient, app, visit, experimenter_headers
) -> None:  # type: ignore[no-untyped-def]
    device = pair(client, app, visit, experimenter_headers)
    with device.http.stream("GET", "/api/tablet/events") as stream:
        received = sse_events(stream.iter_lines())
        _id, kind, state = next(received)
        assert kind == "state" and state["state"] == "questionnaire"
        unpair(client, visit, experimenter_headers)
        _id, kind, state = next(received)
        assert kind == "state"
        assert state == {
            "session_id": visit.id,
            "state": "unpaired",
            "message": "This tablet was unpaired; ask the experimenter.",
        }
        with pytest.raises(StopIteration):  # the token is dead: the stream is over
            next(received)


def test_a_heartbeat_rechecks_the_device_when_no_event_says_so(
    client: TestClient, app, db: Session, visit, experimenter_headers, monkeypatch
) -> None:  # type: ignore[no-untyped-def]
    monkeypatch.setattr(sse, "HEARTBEAT_S", 0.2)
    device = pair(client, app, visit, experimenter_headers)
    with device.http.stream("GET", "/api/tablet/events") as stream:
        received = sse_events(stream.iter_lines())
        assert next(received)[1] == "state"
        # Unpaired where this instance publishes nothing (another instance, its relay down).
        tablet_service.unpair_session(db, visit=visit, actor=None)
        _id, kind, state = next(received)
        assert kind == "state" and state["state"] == "unpaired"


def test_an_unpaired_tablet_may_say_what_it_keeps_but_not_deliver_it(
    client: TestClient, app, visit, experimenter_headers
) -> None:  # type: ignore[no-untyped-def]
    device = pair(client, app, visit, experimenter_headers)
    state = device.state().json()
    unpair(client, visit, experimenter_headers)
    assert device.submit(submission(state)).status_code == 401  # nothing delivered

    report = held(device, [submission_item(visit, state)])
    assert report.status_code == 200, report.text
    assert report.json() == {"reported": 1, "ignored": 0}
    status = tablet_status(client, visit, experimenter_headers)
    assert status["paired"] is False and status["summary"] == "No tablet paired."
    (kept,) = status["held"]
    assert kept["holder"] == "unpaired" and kept["kind"] == "submission"
    assert kept["block_number"] == 1 and kept["answered"] == 18
    assert kept["text"] == (
        "Block 1: a submitted rosas/1 questionnaire (18 answers), kept on an unpaired tablet, "
        "not delivered; pair it to this visit again to deliver them."
    )

    # Paired to the same visit again (a new token), it delivers; the console stops saying so.
    again = pair(client, app, visit, experimenter_headers)
    assert again.state().json()["session_id"] == visit.id
    assert again.submit(submission(state)).status_code == 201
    assert tablet_status(client, visit, experimenter_headers)["held"] == []


def test_answers_in_progress_kept_while_unpaired_stop_showing_once_saved_again(
    client: TestClient, app, visit, experimenter_headers
) -> None:  # type: ignore[no-untyped-def]
    device = pair(client, app, visit, experimenter_headers)
    state = device.state().json()
    unpair(client, visit, experimenter_headers)
    draft = submission_item(visit, state, kind="draft", answered=7)
    assert held(device, [draft]).json() == {"reported": 1, "ignored": 0}
    (kept,) = tablet_status(client, visit, experimenter_headers)["held"]
    assert kept["text"].startswith("Block 1: 7 of 18 rosas/1 answers in progress, kept on an")

    again = pair(client, app, visit, experimenter_headers)
    answers = {a["item"]: a["value"] for a in factories.rosas_answers(4)[:7]}
    q = state["questionnaire"]
    saved = again.draft(q["block_id"], "rosas", {"client_id": q["client_id"], "answers": answers})
    assert saved.status_code == 200
    status = tablet_status(client, visit, experimenter_headers)
    assert status["held"] == [] and status["summary"] == "Answering 7/18"


def test_reports_of_questionnaires_the_tablet_was_never_given_are_ignored(
    client: TestClient, app, db: Session, study, visit, experimenter_headers
) -> None:  # type: ignore[no-untyped-def]
    device = pair(client, app, visit, experimenter_headers)
    state = device.state().json()
    other = factories.visit_awaiting_questionnaire(db, study)
    items = [
        submission_item(visit, state, client_id=str(uuid.uuid4())),  # an invented client id
        submission_item(other, state),  # this visit's questionnaire, named as another visit's
    ]
    assert held(device, items).json() == {"reported": 0, "ignored": 2}
    assert tablet_status(client, other, experimenter_headers)["held"] == []
    assert tablet_status(client, visit, experimenter_headers)["held"] == []


def test_only_a_known_device_may_report(client: TestClient, app, visit) -> None:  # type: ignore[no-untyped-def]
    stranger = TabletClient(app)
    refused = held(stranger, [])
    assert refused.status_code == 401 and "not paired" in refused.json()["detail"]
    bad = stranger.http.put(
        "/api/tablet/held", json={"items": [{"kind": "answers"}]}, headers=stranger.headers()
    )
    assert bad.status_code in (401, 422)


def test_answers_kept_for_a_visit_never_go_to_another_and_the_console_says_where(
    client: TestClient, app, db: Session, study, visit, experimenter_headers
) -> None:  # type: ignore[no-untyped-def]
    device = pair(client, app, visit, experimenter_headers)
    state = device.state().json()
    unpair(client, visit, experimenter_headers)
    other = factories.visit_awaiting_questionnaire(db, study)
    moved = pair(client, app, other, experimenter_headers)  # the same tablet, another visit
    assert moved.state().json()["session_id"] == other.id
    wrong = moved.submit(submission(state))
    assert wrong.status_code == 403 and "another visit" in wrong.json()["detail"]

    assert held(moved, [submission_item(visit, state)]).json() == {"reported": 1, "ignored": 0}
    (kept,) = tablet_status(client, visit, experimenter_headers)["held"]
    participant = client.get(
        f"/api/studies/unp/sessions/{other.id}", headers=experimenter_headers
    ).json()["participant"]
    assert kept["holder"] == "other_visit" and kept["holder_session_id"] == other.id
    assert f"kept on a tablet now paired to another visit ({participant})" in kept["text"]
    assert tablet_status(client, other, experimenter_headers)["held"] == []

    # Saying it holds nothing any more clears what it said.
    assert held(moved, []).json() == {"reported": 0, "ignored": 0}
    assert tablet_status(client, visit, experimenter_headers)["held"] == []


def test_the_console_summary_never_claims_more_than_the_server_knows(
    client: TestClient, app, visit, experimenter_headers
) -> None:  # type: ignore[no-untyped-def]
    assert tablet_status(client, visit, experimenter_headers)["summary"] == "No tablet paired."
    device = pair(client, app, visit, experimenter_headers)
    state = device.state().json()
    q = state["questionnaire"]
    summary = tablet_status(client, visit, experimenter_headers)["summary"]
    assert summary == "Questionnaire of block 1 shown, no answer yet"

    everything = {a["item"]: a["value"] for a in factories.rosas_answers(3)}
    two = dict(list(everything.items())[:2])
    device.draft(q["block_id"], "rosas", {"client_id": q["client_id"], "answers": two})
    assert tablet_status(client, visit, experimenter_headers)["summary"] == "Answering 2/18"

    # All answered: Submit may have been tapped on a tablet that is offline now.
    device.draft(q["block_id"], "rosas", {"client_id": q["client_id"], "answers": everything})
    summary = tablet_status(client, visit, experimenter_headers)["summary"]
    assert "Answering" not in summary
    assert summary.startswith("All 18 answered; submission not received yet")

    assert device.submit(submission(state)).status_code == 201
    assert tablet_status(client, visit, experimenter_headers)["summary"] == "Waiting screen"


def run_to_the_end(client: TestClient, visit, headers: dict[str, str]) -> dict:  # type: ignore[no-untyped-def]
    """Run every trial and override every questionnaire until the visit is complete."""
    base = "/api/studies/unp"
    for _ in range(200):
        state = client.get(f"{base}/sessions/{visit.id}", headers=headers).json()
        action = state["next_action"]
        if state["status"] == "completed":
            return state
        if action["kind"] == "start_trial":
            client.post(f"{base}/trials/{action['trial_id']}/start", headers=headers)
        elif action["kind"] == "stop_trial":
            client.post(f"{base}/trials/{action['trial_id']}/stop", headers=headers)
        elif action["kind"] == "await_questionnaire":
            client.post(
                f"{base}/blocks/{action['block_id']}/override",
                json={"reason": "answered on paper"},
                headers=headers,
            ).raise_for_status()
        else:
            raise AssertionError(f"unexpected next action {action}")
    raise AssertionError("the visit did not complete")


def test_after_the_visit_the_console_says_the_tablet_shows_all_done(
    client: TestClient, app, db: Session, study, visit, experimenter_headers
) -> None:  # type: ignore[no-untyped-def]
    device = pair(client, app, visit, experimenter_headers)
    finished = run_to_the_end(client, visit, experimenter_headers)
    assert device.state().json()["state"] == "finished"
    assert finished["tablet"]["summary"] == "“All done” screen: the visit is complete."

    aborted = factories.started_visit(db, study)
    pair(client, app, aborted, experimenter_headers)
    client.post(
        f"/api/studies/unp/sessions/{aborted.id}/abort",
        json={"reason": "participant left"},
        headers=experimenter_headers,
    ).raise_for_status()
    summary = tablet_status(client, aborted, experimenter_headers)["summary"]
    assert summary == "“All done” screen: the visit was aborted."
