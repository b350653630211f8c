"""An experimenter runs a participant's whole visit through the REST API."""

from __future__ import annotations

from fastapi.testclient import TestClient
from sqlmodel import Session

from app.services import participants as participant_service, sessions as session_service
from app.services.studies import get_study
from tests import factories


def test_whole_visit_through_the_api(
    client: TestClient, app, db: Session, experimenter_headers: dict[str, str]
) -> None:  # type: ignore[no-untyped-def]
    h = experimenter_headers
    assert client.post("/api/studies", json={"slug": "walk"}, headers=h).status_code == 201
    for _ in range(20):
        client.post("/api/studies/walk/participants", json={"consent_given": True}, headers=h)
    balance = client.get("/api/studies/walk/allocation", headers=h).json()["balance"]
    assert balance["position_balanced"] and balance["carryover_balanced"]

    state = client.post("/api/studies/walk/participants/P003/sessions", headers=h).json()
    sid = state["id"]
    assert state["next_action"]["kind"] == "start_session"
    assert [b["condition"]["code"] for b in state["blocks"]] == state["sequence"]
    state = client.post(f"/api/studies/walk/sessions/{sid}/start", headers=h).json()
    assert state["protocol_sha256"] and state["status"] == "in_progress"

    aborted_once = False
    overridden = 0
    for _step in range(60):
        state = client.get(f"/api/studies/walk/sessions/{sid}", headers=h).json()
        action = state["next_action"]
        if action["kind"] == "done":
            break
        if action["kind"] == "start_trial":
            response = client.post(
                f"/api/studies/walk/trials/{action['trial_id']}/start", headers=h
            )
        elif action["kind"] == "stop_trial":
            trial_id = action["trial_id"]
            client.post(
                f"/api/studies/walk/trials/{trial_id}/markers",
                json={"kind": "note", "note": "participant hesitated"},
                headers=h,
            )
            if not aborted_once and state["blocks"][0]["status"] == "running":
                response = client.post(
                    f"/api/studies/walk/trials/{trial_id}/abort",
                    json={"reason": "robot stopped mid-way"},
                    headers=h,
                )
                assert response.json()["repeat"]["repeat_of_id"] == trial_id
                aborted_once = True
            else:
                response = client.post(f"/api/studies/walk/trials/{trial_id}/stop", headers=h)
        else:
            assert action["kind"] == "await_questionnaire"
            if overridden % 2:
                # The questionnaire service's hook (the tablet lands with its own issue).
                study = get_study(db, "walk")
                block = session_service.get_block(db, study, action["block_id"])
                session_service.record_questionnaire_submitted(
                    db, study=study, block=block, actor=None
                )
                db.commit()
                overridden += 1
                continue
            response = client.post(
                f"/api/studies/walk/blocks/{action['block_id']}/override",
                json={"reason": "answered on paper"},
                headers=h,
            )
            overridden += 1
        assert response.status_code in (200, 201), response.text
    state = client.get(f"/api/studies/walk/sessions/{sid}", headers=h).json()
    assert state["status"] == "completed" and aborted_once and overridden == 5
    trials = state["baselines"] + [t for b in state["blocks"] for t in b["trials"]]
    assert len(trials) == 13  # 2 baselines + 10 condition trials + 1 repeat
    assert sum(t["status"] == "aborted" for t in trials) == 1
    assert all(t["human_time_s"] is not None for t in trials if t["status"] == "completed")
    participant = client.get("/api/studies/walk/participants/P003", headers=h).json()
    assert participant["status"] == "completed"

    # Robot conditions told their robot to start and stop; the aborted trial to abort.
    sent = app.state.robot_commands.sent
    robot_trials = [t for t in trials if t["robot_id"]]
    aborted_robot = [t for t in trials if t["status"] == "aborted" and t["robot_id"]]
    assert len(robot_trials) == 8 + len(aborted_robot)  # four robot blocks x two scenarios
    assert [c.context["trial_id"] for c in sent if c.command == "abort"] == [
        t["id"] for t in aborted_robot
    ]
    assert len([c for c in sent if c.command == "stop"]) == 8
    starts = [c for c in sent if c.command == "start"]
    assert {c.context["trial_id"] for c in starts} == {t["id"] for t in robot_trials}
    assert all(c.robot_id == "robot-1" for c in sent)
    context = starts[0].context
    assert context["study"] == "walk" and context["protocol"]["v_max_mps"] == 0.3
    assert set(context["protocol"]["waypoints"]) == {"HS", "H1", "H2", "RS", "R1", "R2"}

    audit = client.get("/api/studies/walk/audit", headers=h).json()
    actions = {e["action"] for e in audit}
    assert {"trial.abort", "block.override", "session.complete", "trial.marker"} <= actions

    exported = client.get("/api/studies/walk/protocol", headers=h).json()
    assert exported["sha256"] == state["protocol_sha256"] and exported["study"]["frozen"]


def test_conflicts_are_409_with_the_reason(
    client: TestClient, db: Session, experimenter_headers: dict[str, str]
) -> None:
    study = factories.make_study(db, slug="conf")
    visit = factories.started_visit(db, study)
    state = client.get(
        f"/api/studies/conf/sessions/{visit.id}", headers=experimenter_headers
    ).json()
    first, second = state["baselines"]
    client.post(f"/api/studies/conf/trials/{first['id']}/start", headers=experimenter_headers)
    response = client.post(
        f"/api/studies/conf/trials/{second['id']}/start", headers=experimenter_headers
    )
    assert response.status_code == 409
    assert "already running" in response.json()["detail"]
    again = client.post(
        f"/api/studies/conf/sessions/{visit.id}/start", headers=experimenter_headers
    )
    assert again.status_code == 409 and "only a planned visit can start" in again.json()["detail"]
    no_reason = client.post(
        f"/api/studies/conf/trials/{first['id']}/abort",
        json={"reason": ""},
        headers=experimenter_headers,
    )
    assert no_reason.status_code == 422 and "reason" in no_reason.json()["detail"]


def test_viewers_watch_but_cannot_act(
    client: TestClient, db: Session, viewer_headers: dict[str, str]
) -> None:
    study = factories.make_study(db, slug="view")
    visit = factories.started_visit(db, study)
    assert (
        client.get(f"/api/studies/view/sessions/{visit.id}", headers=viewer_headers).status_code
        == 200
    )
    state = client.get(f"/api/studies/view/sessions/{visit.id}", headers=viewer_headers).json()
    trial_id = state["next_action"]["trial_id"]
    response = client.post(f"/api/studies/view/trials/{trial_id}/start", headers=viewer_headers)
    assert response.status_code == 403


def test_ids_from_another_study_are_404(
    client: TestClient, db: Session, experimenter_headers: dict[str, str]
) -> None:
    one = factories.make_study(db, slug="one")
    factories.make_study(db, slug="two")
    visit = factories.started_visit(db, one)
    response = client.get(f"/api/studies/two/sessions/{visit.id}", headers=experimenter_headers)
    assert response.status_code == 404
    assert f"No session {visit.id} in study 'two'" in response.json()["detail"]

    (trial, *_) = session_service.session_trials(db, visit)
    (participant,) = participant_service.list_participants(db, one)
    (block, *_) = session_service.session_blocks(db, visit)
    refused = {
        ("GET", f"/trials/{trial.id}"): f"No trial {trial.id} in study 'two'",
        ("POST", f"/trials/{trial.id}/start"): f"No trial {trial.id} in study 'two'",
        ("POST", f"/sessions/{visit.id}/start"): f"No session {visit.id} in study 'two'",
        ("GET", f"/sessions/{visit.id}/events"): f"No session {visit.id} in study 'two'",
        ("POST", f"/sessions/{visit.id}/tablet/pairing"): f"No session {visit.id} in study 'two'",
        ("POST", f"/blocks/{block.id}/override"): f"No block {block.id} in study 'two'",
        ("GET", f"/participants/{participant.code}"): f"No participant '{participant.code}'",
    }
    for (method, path), detail in refused.items():
        response = client.request(
            method, f"/api/studies/two{path}", json={"reason": "x"}, headers=experimenter_headers
        )
        assert response.status_code == 404, (method, path, response.text)
        assert detail in response.json()["detail"]
    db.refresh(trial)
    assert trial.status == "planned"  # the refused start changed nothing
