"""GET /api/studies/{slug}/monitor: every visit of a study on one row, for viewers and up."""

from __future__ import annotations

from datetime import datetime

from fastapi.testclient import TestClient

from app.routes.monitor import StudyMonitor


def test_the_monitor_follows_a_visit_through_the_api(
    client: TestClient, experimenter_headers: dict[str, str], viewer_headers: dict[str, str]
) -> None:
    h = experimenter_headers
    assert client.post("/api/studies", json={"slug": "watch"}, headers=h).status_code == 201
    empty = client.get("/api/studies/watch/monitor", headers=viewer_headers)
    assert empty.status_code == 200
    assert empty.json()["study"] == "watch" and empty.json()["rows"] == []

    for _ in range(2):
        client.post("/api/studies/watch/participants", json={"consent_given": True}, headers=h)
    first = client.post("/api/studies/watch/participants/P001/sessions", headers=h).json()
    second = client.post("/api/studies/watch/participants/P002/sessions", headers=h).json()
    client.post(f"/api/studies/watch/sessions/{first['id']}/start", headers=h)
    trial_id = first["baselines"][0]["id"]
    assert client.post(f"/api/studies/watch/trials/{trial_id}/start", headers=h).is_success

    answer = client.get("/api/studies/watch/monitor", headers=viewer_headers)
    assert answer.status_code == 200
    body = answer.json()
    datetime.fromisoformat(body["server_time"])
    # Encoded without building the models, the body is still exactly the response model's JSON.
    assert StudyMonitor.model_validate_json(answer.content).model_dump_json() == answer.text
    rows = {row["participant"]: row for row in body["rows"]}
    assert [row["session_id"] for row in body["rows"]] == [first["id"], second["id"]]

    running = rows["P001"]
    assert running["status"] == "in_progress"
    assert running["trial"]["id"] == trial_id and running["trial"]["status"] == "running"
    assert running["trial"]["kind"] == "human_baseline"
    assert running["block"] is None  # baselines come before the first block
    assert running["time_in_block_s"] is None
    assert running["robot"] == {
        "robot_id": "robot-1",
        "state": "offline",
        "online": False,
        "last_seen_at": None,
    }
    assert running["tablet"]["screen"] == "none"
    assert running["last_event"]["action"] == "trial.start"
    assert running["last_event"]["source"] == "audit"
    assert running["last_event"]["actor"].startswith("user:")

    planned = rows["P002"]
    assert planned["status"] == "planned"
    assert planned["trial"]["status"] == "planned" and planned["trial"]["position"] == 0
    assert planned["last_event"]["action"] == "session.create"


def test_who_may_read_the_monitor(
    client: TestClient, viewer_headers: dict[str, str], experimenter_headers: dict[str, str]
) -> None:
    client.post("/api/studies", json={"slug": "seen"}, headers=experimenter_headers)
    assert client.get("/api/studies/seen/monitor").status_code == 401
    missing = client.get("/api/studies/nope/monitor", headers=viewer_headers)
    assert missing.status_code == 404
    assert "nope" in missing.json()["detail"]


def test_the_page_is_for_signed_in_users(
    client: TestClient, viewer_headers: dict[str, str], experimenter_headers: dict[str, str]
) -> None:
    client.post("/api/studies", json={"slug": "paged"}, headers=experimenter_headers)
    anonymous = client.get("/studies/paged/monitor", follow_redirects=False)
    assert anonymous.status_code in (302, 303) and "/login" in anonymous.headers["location"]
    page = client.get("/studies/paged/monitor", headers=viewer_headers)
    assert page.status_code == 200
    assert 'data-slug="paged"' in page.text and "Sessions monitor" in page.text
    assert client.get("/studies/nope/monitor", headers=viewer_headers).status_code == 404
