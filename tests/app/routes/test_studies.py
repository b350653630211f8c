"""GET/POST /api/studies and who may use them."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient
from sqlmodel import Session, select

from app.models import AuditEvent, Condition, Study

NEW_STUDY = {
    "slug": "lab-2026",
    "name": "Lab study 2026",
    "description": "Pilot",
    "target_participants": 12,
    "conditions": [
        {"code": "SNL", "label": "Social Navigation Layers"},
        {"code": "HH", "label": "Human-human", "kind": "human"},
    ],
}


def test_experimenter_creates_a_study_with_conditions_in_order(
    client: TestClient, db: Session, experimenter_headers: dict[str, str]
) -> None:
    response = client.post("/api/studies", json=NEW_STUDY, headers=experimenter_headers)
    assert response.status_code == 201, response.text
    body = response.json()
    assert body["slug"] == "lab-2026"
    assert [c["code"] for c in body["conditions"]] == ["SNL", "HH"]
    assert body["conditions"][1]["kind"] == "human"
    study = db.exec(select(Study).where(Study.slug == "lab-2026")).one()
    assert len(db.exec(select(Condition).where(Condition.study_id == study.id)).all()) == 2
    event = db.exec(select(AuditEvent).where(AuditEvent.action == "study.create")).one()
    assert event.study_id == study.id and event.after["conditions"] == ["SNL", "HH"]
    assert event.actor.startswith("user:experimenter")


def test_admin_may_create_and_viewer_may_only_read(
    client: TestClient, admin_headers: dict[str, str], viewer_headers: dict[str, str]
) -> None:
    assert client.post("/api/studies", json=NEW_STUDY, headers=admin_headers).status_code == 201
    refused = client.post(
        "/api/studies", json={**NEW_STUDY, "slug": "other"}, headers=viewer_headers
    )
    assert refused.status_code == 403
    assert "experimenter role" in refused.json()["detail"]
    listed = client.get("/api/studies", headers=viewer_headers)
    assert listed.status_code == 200
    assert [s["slug"] for s in listed.json()] == ["lab-2026"]


def test_anonymous_requests_are_refused(client: TestClient) -> None:
    assert client.get("/api/studies").status_code == 401
    assert client.post("/api/studies", json=NEW_STUDY).status_code == 401


def test_duplicate_slug_is_a_409_with_a_reason(
    client: TestClient, experimenter_headers: dict[str, str]
) -> None:
    client.post("/api/studies", json=NEW_STUDY, headers=experimenter_headers)
    again = client.post("/api/studies", json=NEW_STUDY, headers=experimenter_headers)
    assert again.status_code == 409
    assert "already exists" in again.json()["detail"]


@pytest.mark.parametrize(
    ("change", "expected"),
    [
        ({"slug": "Bad Slug"}, "slug: use 2-64 lowercase letters"),
        ({"name": ""}, "name: String should have at least 1 character"),
        ({"target_participants": 0}, "target_participants"),
        ({"conditions": [{"code": "1X", "label": "x"}]}, "conditions.0.code: use 1-16 letters"),
        ({"conditions": [{"code": "A", "label": "a", "kind": "cat"}]}, "conditions.0.kind"),
    ],
)
def test_invalid_studies_get_a_readable_422(
    client: TestClient, experimenter_headers: dict[str, str], change: dict, expected: str
) -> None:
    response = client.post(
        "/api/studies", json={**NEW_STUDY, **change}, headers=experimenter_headers
    )
    assert response.status_code == 422
    body = response.json()
    assert expected in body["detail"]
    assert body["errors"] and all("loc" in e and "msg" in e for e in body["errors"])


def test_repeated_condition_codes_are_refused(
    client: TestClient, experimenter_headers: dict[str, str]
) -> None:
    conditions = [{"code": "SNL", "label": "a"}, {"code": "SNL", "label": "b"}]
    response = client.post(
        "/api/studies", json={**NEW_STUDY, "conditions": conditions}, headers=experimenter_headers
    )
    assert response.status_code == 422
    assert "condition codes must be unique; repeated: ['SNL']" in response.json()["detail"]


def test_malformed_json_body_is_a_422_in_the_same_shape(
    client: TestClient, experimenter_headers: dict[str, str]
) -> None:
    response = client.post(
        "/api/studies",
        content=b"{not json",
        headers={**experimenter_headers, "content-type": "application/json"},
    )
    assert response.status_code == 422
    assert response.json()["detail"].startswith("Invalid request:")
