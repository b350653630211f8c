"""The robot API: registry, summaries (attach, discard), dead letters, metrics, wire schemas."""

from __future__ import annotations

import base64

from fastapi.testclient import TestClient
from sqlmodel import Session, select

from app.events import Event
from app.models import AuditEvent, TrialStatus
from app.services.robot_summaries import RejectedMessage, store_incoming
from hcbench_wire.clock import utcnow
from tests import factories


def test_reading_needs_a_viewer_and_acting_needs_an_experimenter(
    client: TestClient, db: Session, viewer_headers: dict[str, str]
) -> None:
    summary = factories.store_summary(db)
    for path in ("/api/robots", "/api/robot-summaries", "/api/robot-dead-letters"):
        assert client.get(path).status_code == 401
        assert client.get(path, headers=viewer_headers).status_code == 200
    response = client.post(
        f"/api/robot-summaries/{summary.id}/discard", json={"reason": "x"}, headers=viewer_headers
    )
    assert response.status_code == 403
    assert "needs the experimenter role" in response.json()["detail"]


def test_summaries_are_listed_with_filters(
    client: TestClient, db: Session, viewer_headers: dict[str, str]
) -> None:
    study = factories.make_carton_study(db)
    trial = factories.make_trial(db, study, status=TrialStatus.running)
    factories.store_summary(db, trial_id=trial.id)
    factories.store_summary(db, robot_id="robot-2")

    def listed(**params: str) -> list[dict]:
        response = client.get("/api/robot-summaries", params=params, headers=viewer_headers)
        assert response.status_code == 200, response.text
        return response.json()

    assert len(listed()) == 2
    (assigned,) = listed(study=study.slug)
    assert assigned["status"] == "assigned" and assigned["trial_id"] == trial.id
    assert assigned["study"] == study.slug and assigned["near_speed_samples"] == 1
    assert "raw_payload" not in assigned
    (unassigned,) = listed(status="unassigned")
    assert unassigned["robot_id"] == "robot-2" and "running no trial" in unassigned["status_reason"]
    assert listed(robot="robot-3") == []

    bad = client.get("/api/robot-summaries?status=lost", headers=viewer_headers)
    assert bad.status_code == 422 and "status" in bad.json()["detail"]
    missing = client.get("/api/robot-summaries?study=nope", headers=viewer_headers)
    assert missing.status_code == 404 and "No study with slug 'nope'" in missing.json()["detail"]


def test_an_experimenter_attaches_and_discards_with_audit_and_live_events(
    client: TestClient, db: Session, experimenter_headers: dict[str, str]
) -> None:
    events: list[Event] = []
    client.app.state.events.subscribe(events.append)
    study = factories.make_carton_study(db)
    trial = factories.make_trial(db, study, status=TrialStatus.completed)
    summary = factories.store_summary(db, trial_id=trial.id)  # completed: still fits
    stray = factories.store_summary(db, trial_id=9999)

    conflict = client.post(
        f"/api/robot-summaries/{stray.id}/attach",
        json={"trial_id": trial.id},
        headers=experimenter_headers,
    )
    assert conflict.status_code == 409
    assert f"already has summary #{summary.id}; send replace=true" in conflict.json()["detail"]

    attached = client.post(
        f"/api/robot-summaries/{stray.id}/attach",
        json={"trial_id": trial.id, "replace": True},
        headers=experimenter_headers,
    )
    assert attached.status_code == 200, attached.text
    assert attached.json()["status"] == "assigned" and attached.json()["study"] == study.slug
    assert events[-1].type == "robot.summary" and events[-1].study == study.slug

    discarded = client.post(
        f"/api/robot-summaries/{summary.id}/discard",
        json={"reason": "the robot was pushed by hand"},
        headers=experimenter_headers,
    )
    assert discarded.status_code == 200
    assert discarded.json()["status"] == "discarded"
    actions = db.exec(select(AuditEvent.action).where(AuditEvent.entity_type == "robot_summary"))
    assert sorted(actions) == [
        "robot_summary.attach",
        "robot_summary.discard",
        "robot_summary.unassign",
    ]

    for path, body, status, detail in (
        ("/api/robot-summaries/999/discard", {"reason": "x"}, 404, "No robot summary #999"),
        (f"/api/robot-summaries/{stray.id}/attach", {"trial_id": 424242}, 404, "No trial 424242"),
        (f"/api/robot-summaries/{stray.id}/discard", {}, 422, "reason: Field required"),
        (f"/api/robot-summaries/{stray.id}/attach", {"trial": 1}, 422, "trial_id: Field required"),
    ):
        response = client.post(path, json=body, headers=experimenter_headers)
        assert response.status_code == status, response.text
        assert detail in response.json()["detail"]


def test_dead_letters_are_listed_with_a_preview_and_fetched_with_their_bytes(
    client: TestClient, db: Session, viewer_headers: dict[str, str]
) -> None:
    raw = b'{"schema": "nope"' + b"\xff"
    store_incoming(
        db,
        rejected=[
            RejectedMessage(
                key="hcbench/robot/robot-1/summary",
                robot_id="robot-1",
                channel="summary",
                reason="payload is not UTF-8 text (bad byte at 17)",
                raw=raw,
                raw_size=len(raw),
                received_at=utcnow(),
            )
        ],
    )
    (letter,) = client.get("/api/robot-dead-letters", headers=viewer_headers).json()
    assert letter["reason"].startswith("payload is not UTF-8")
    assert letter["preview"].startswith('{"schema": "nope"') and letter["stored_bytes"] == 18
    detail = client.get(f"/api/robot-dead-letters/{letter['id']}", headers=viewer_headers).json()
    assert base64.b64decode(detail["raw_base64"]) == raw
    assert (
        client.get("/api/robot-dead-letters?channel=telemetry", headers=viewer_headers).json() == []
    )
    missing = client.get("/api/robot-dead-letters/77", headers=viewer_headers)
    assert missing.status_code == 404 and "No dead letter #77" in missing.json()["detail"]


def test_the_robot_registry(
    client: TestClient, db: Session, viewer_headers: dict[str, str]
) -> None:
    study = factories.make_carton_study(db)
    (robot,) = client.get("/api/robots", headers=viewer_headers).json()
    assert robot == {
        "robot_id": "robot-1",
        "online": False,
        "last_seen_at": None,
        "last_channel": None,
        "current_trial": None,
        "expected_by": [study.slug],
    }


def test_trial_and_condition_metrics_over_http(
    client: TestClient, db: Session, viewer_headers: dict[str, str]
) -> None:
    study = factories.make_carton_study(db)
    visit = factories.make_visit(db, study)
    trial = factories.make_trial(db, study, visit=visit, status=TrialStatus.running)
    factories.store_summary(db, collisions=1)

    response = client.get(
        f"/api/studies/{study.slug}/trials/{trial.id}/metrics", headers=viewer_headers
    )
    assert response.status_code == 200, response.text
    metrics = response.json()["metrics"]
    assert metrics["R_succ"] == {"value": 0.0, "reason": None}
    assert metrics["R_extra_r"]["value"] is None and "baseline" in metrics["R_extra_r"]["reason"]

    per_condition = client.get(f"/api/studies/{study.slug}/metrics", headers=viewer_headers)
    assert [row["condition"] for row in per_condition.json()] == ["SNL", "TDP", "CADRL", "MB", "HH"]
    assert client.get(f"/api/studies/{study.slug}/metrics").status_code == 401
    missing = client.get(f"/api/studies/{study.slug}/trials/999/metrics", headers=viewer_headers)
    assert missing.status_code == 404 and "No trial 999" in missing.json()["detail"]
    # A trial is read only through its own study.
    other = factories.make_carton_study(db, slug="other-study")
    foreign = client.get(
        f"/api/studies/{other.slug}/trials/{trial.id}/metrics", headers=viewer_headers
    )
    assert foreign.status_code == 404, foreign.text
    unknown = client.get(f"/api/studies/nope/trials/{trial.id}/metrics", headers=viewer_headers)
    assert unknown.status_code == 404 and "nope" in unknown.json()["detail"]


def test_wire_schemas_are_public(client: TestClient) -> None:
    index = client.get("/api/schemas/").json()
    assert set(index) == {"robot-summary", "robot-telemetry", "control", "assignment", "ack"}
    assert index["robot-summary"] == {
        "title": "hcbench.robot-summary/1",
        "url": "/api/schemas/robot-summary",
    }
    for name, entry in index.items():
        schema = client.get(entry["url"])
        assert schema.status_code == 200 and schema.json()["$id"] == f"/api/schemas/{name}"
    missing = client.get("/api/schemas/robot-diary")
    assert missing.status_code == 404 and "available: ['ack'," in missing.json()["detail"]
