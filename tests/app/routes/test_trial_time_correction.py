"""The participant's task time entered or corrected by hand: stored, audited, used, flagged.

POST /api/studies/{slug}/trials/{id}/human-time replaces a completed trial's T^h_r (or a
baseline's T^h) with a typed value (a stopwatch), keeps who/when/before/after/why in the audit
log, and the metrics and the statistics read the new value.
"""

from __future__ import annotations

from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlmodel import Session

from app.models import Study, StudySession, Trial, TrialKind
from app.services.sessions import abort_trial, session_trials, start_trial, stop_trial
from tests import factories
from tests.support.bus import EventLog


def _run_next(db: Session, study: Study, visit: StudySession) -> Trial:
    """Start and stop the visit's next planned trial (a fraction of a second apart)."""
    trial = next(t for t in session_trials(db, visit) if t.status == "planned")
    start_trial(db, study=study, trial=trial, actor=None)
    return stop_trial(db, study=study, trial=trial, actor=None)


@pytest.fixture
def visit(db: Session) -> tuple[Study, StudySession]:
    study = factories.make_carton_study(db)
    return study, factories.started_visit(db, study)


def _audit(client: TestClient, study: Study, headers: dict[str, str]) -> list[dict[str, Any]]:
    events = client.get(f"/api/studies/{study.slug}/audit", headers=headers).json()
    return [e for e in events if e["action"] == "trial.human_time"]


def test_a_typed_task_time_is_stored_audited_and_used_by_metrics_and_statistics(
    client: TestClient,
    db: Session,
    visit: tuple[Study, StudySession],
    experimenter_headers: dict[str, str],
) -> None:
    study, started = visit
    baselines = [_run_next(db, study, started) for _ in range(2)]  # both scenarios
    trial = _run_next(db, study, started)  # the first condition trial
    baseline = next(b for b in baselines if b.scenario == trial.scenario)
    base = f"/api/studies/{study.slug}"

    # Start and Stop a moment apart: a baseline shorter than the task allows, flagged.
    flags = client.get(f"{base}/statistics", headers=experimenter_headers).json()["quality"]
    entity = f"{started.id}/{trial.scenario}"
    assert ("implausible_baseline", entity) in {(f["kind"], f["entity"]) for f in flags["flags"]}

    measured = baseline.human_time_s
    response = client.post(
        f"{base}/trials/{baseline.id}/human-time",
        json={"human_time_s": 30.0, "reason": "stopwatch: Start pressed late"},
        headers=experimenter_headers,
    )
    assert response.status_code == 200, response.text
    assert response.json()["human_time_s"] == 30.0
    assert response.json()["human_time_corrected"] is True
    response = client.post(
        f"{base}/trials/{trial.id}/human-time",
        json={"human_time_s": 33.0, "reason": "  stopwatch  "},
        headers=experimenter_headers,
    )
    assert response.status_code == 200, response.text

    # Stored: the visit's state and the trial say so.
    db.expire_all()
    assert db.get(Trial, trial.id).human_time_s == 33.0
    state = client.get(f"{base}/sessions/{started.id}", headers=experimenter_headers).json()
    shown = {
        t["id"]: t for t in state["baselines"] + [t for b in state["blocks"] for t in b["trials"]]
    }
    assert shown[baseline.id]["human_time_s"] == 30.0 and shown[baseline.id]["human_time_corrected"]
    assert not shown[baselines[1 - baselines.index(baseline)].id]["human_time_corrected"]
    single = client.get(f"{base}/trials/{trial.id}", headers=experimenter_headers).json()
    assert single["human_time_corrected"] is True

    # Audited: who, when, the value before, after, and why (the reason as typed, trimmed).
    events = _audit(client, study, experimenter_headers)
    assert [e["entity_id"] for e in events] == [str(baseline.id), str(trial.id)]
    first = events[0]
    assert first["actor"].startswith("user:") and first["at"]
    assert first["before"] == {"human_time_s": measured}
    assert first["after"] == {"human_time_s": 30.0, "reason": "stopwatch: Start pressed late"}
    assert events[1]["after"]["reason"] == "stopwatch"

    # Used: R_extra_h = T^h / T^h_r = 30 / 33 (docs/metrics.md).
    metrics = client.get(f"{base}/trials/{trial.id}/metrics", headers=experimenter_headers).json()
    assert metrics["metrics"]["R_extra_h"]["value"] == pytest.approx(30 / 33)
    flags = client.get(f"{base}/statistics", headers=experimenter_headers).json()["quality"]
    assert ("implausible_baseline", entity) not in {
        (f["kind"], f["entity"]) for f in flags["flags"]
    }


def test_a_time_that_cannot_be_right_is_refused_and_nothing_changes(
    client: TestClient,
    db: Session,
    visit: tuple[Study, StudySession],
    experimenter_headers: dict[str, str],
    viewer_headers: dict[str, str],
) -> None:
    study, started = visit
    done = _run_next(db, study, started)
    running = next(t for t in session_trials(db, started) if t.status == "planned")
    start_trial(db, study=study, trial=running, actor=None)
    planned = next(t for t in session_trials(db, started) if t.status == "planned")
    robot_run = factories.make_trial(
        db, study, kind=TrialKind.robot_baseline, status="completed", human_time_s=12.0
    )
    before = done.human_time_s
    url = f"/api/studies/{study.slug}/trials/{{}}/human-time"

    def post(trial: Trial, body: dict[str, Any], headers: dict[str, str] = experimenter_headers):
        return client.post(url.format(trial.id), json=body, headers=headers)

    ok = {"human_time_s": 41.3, "reason": "stopwatch"}
    for body in (
        {"human_time_s": 0, "reason": "stopwatch"},
        {"human_time_s": -3, "reason": "stopwatch"},
        {"human_time_s": 86401, "reason": "typed in milliseconds"},
        {"human_time_s": "forty", "reason": "stopwatch"},
        {"human_time_s": 41.3},
        {"human_time_s": 41.3, "reason": "   "},
        {**ok, "source": "stopwatch"},
    ):
        response = post(done, body)
        assert response.status_code == 422, (body, response.text)
        assert isinstance(response.json()["detail"], str) and response.json()["detail"]
    blank = post(done, {"human_time_s": 41.3, "reason": " "}).json()["detail"]
    assert "say why" in blank

    assert post(robot_run, ok).status_code == 422
    assert "robot-alone run" in post(robot_run, ok).json()["detail"]
    for trial, words in ((running, "stop it first"), (planned, "has not run yet")):
        response = post(trial, ok)
        assert response.status_code == 409 and words in response.json()["detail"], response.text
    abort_trial(db, study=study, trial=running, reason="robot lost localisation", actor=None)
    aborted = post(running, ok)
    assert aborted.status_code == 409 and "on its repeat" in aborted.json()["detail"]
    assert post(done, ok, viewer_headers).status_code == 403
    same = post(done, {"human_time_s": before, "reason": "again"})
    assert same.status_code == 409 and "nothing to correct" in same.json()["detail"]

    db.expire_all()
    assert db.get(Trial, done.id).human_time_s == before
    assert db.get(Trial, robot_run.id).human_time_s == 12.0
    assert _audit(client, study, experimenter_headers) == []


def test_a_correction_tells_the_live_pages(
    app,  # type: ignore[no-untyped-def]
    client: TestClient,
    db: Session,
    visit: tuple[Study, StudySession],
    experimenter_headers: dict[str, str],
) -> None:
    """The results page and the console redraw on trial.corrected (static/js/results.js)."""
    study, started = visit
    trial = _run_next(db, study, started)
    log = EventLog(app.state.events)
    response = client.post(
        f"/api/studies/{study.slug}/trials/{trial.id}/human-time",
        json={"human_time_s": 41.0, "reason": "stopwatch"},
        headers=experimenter_headers,
    )
    assert response.status_code == 200, response.text
    corrected = log.of_type("trial.corrected")
    assert [(e.study, e.session_id, e.data["trial_id"]) for e in corrected] == [
        (study.slug, started.id, trial.id)
    ]
    refused = client.post(
        f"/api/studies/{study.slug}/trials/{trial.id}/human-time",
        json={"human_time_s": 41.0, "reason": "same value again"},
        headers=experimenter_headers,
    )
    assert refused.status_code == 409
    assert len(log.of_type("trial.corrected")) == 1  # nothing changed, nothing said
