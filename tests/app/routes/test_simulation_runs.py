"""A simulator feeds a simulation study (issue 18): plan runs, start, summary, stop, predicted.

The summaries go through :func:`app.services.robot_summaries.store_incoming`, the function
the bus's subscriber calls for every batch (``tests.factories.store_summary``).
"""

from __future__ import annotations

from fastapi.testclient import TestClient
from sqlmodel import Session, select

from analysis.synthetic import synthetic_study
from app.models import SummaryStatus, Trial
from app.services import dependence_models, robots
from app.services.frame_writer import write_synthetic_study
from app.services.studies import get_study
from tests import factories

CARTON = ["SNL", "TDP", "CADRL", "MB", "HH"]
SCENARIO = "coinciding"


def _simulation_study(client: TestClient, headers: dict[str, str], slug: str = "sim") -> None:
    body = {"slug": slug, "template": "carton-task", "kind": "simulation"}
    created = client.post("/api/studies", json=body, headers=headers)
    assert created.status_code == 201, created.text


def _robot_baseline(client: TestClient, db: Session, headers: dict[str, str]) -> None:
    """T^r and D^r of SNL: a robot-alone run its summary ends (R_extra_r, R_dist need them)."""
    body = {"condition": "SNL", "scenario": SCENARIO}
    planned = client.post("/api/studies/sim/robot-baselines", json=body, headers=headers)
    assert planned.status_code == 201, planned.text
    trial_id = planned.json()["id"]
    started = client.post(f"/api/studies/sim/trials/{trial_id}/start", headers=headers)
    assert started.status_code == 200, started.text
    factories.store_summary(db, trial_id=trial_id, duration_s=60.0, path_length_m=10.0, people=[])


def test_a_simulator_feeds_runs_that_are_predicted(
    client: TestClient, db: Session, experimenter_headers: dict[str, str]
) -> None:
    headers = experimenter_headers
    _simulation_study(client, headers)
    _robot_baseline(client, db, headers)

    url = "/api/studies/sim/simulation-runs"
    planned = client.post(
        url, json={"condition": "SNL", "scenario": SCENARIO, "count": 2}, headers=headers
    )
    assert planned.status_code == 201, planned.text
    assert planned.json()["robot_id"] == "robot-1"
    first, second = planned.json()["trial_ids"]
    db.expire_all()
    for trial_id in (first, second):
        trial = db.get(Trial, trial_id)
        assert trial is not None and trial.session_id is None
        assert (trial.status, trial.kind, trial.scenario) == ("planned", "condition", SCENARIO)

    study = get_study(db, "sim")
    # The first run names its trial; the second is found as the robot's running trial.
    for trial_id, reported in ((first, first), (second, None)):
        started = client.post(f"/api/studies/sim/trials/{trial_id}/start", headers=headers)
        assert started.status_code == 200, started.text
        db.expire_all()  # the bus reads with a session of its own; this one read the plan
        # The robot bus hands the running run to the robot that asks for its assignment.
        assignment = robots.assignment_for(db, "robot-1")
        assert assignment is not None
        assert (assignment["trial_id"], assignment["study"]) == (trial_id, "sim")
        assert (assignment["condition"], assignment["scenario"]) == ("SNL", SCENARIO)
        summary = factories.store_summary(
            db, trial_id=reported, duration_s=80.0, path_length_m=12.5, collisions=0
        )
        assert (summary.status, summary.trial_id) == (SummaryStatus.assigned, trial_id), (
            summary.status_reason
        )
        # Not completed before Stop, so not yet a run of the study.
        assert trial_id not in set(dependence_models.simulation_runs(db, study)["trial_id"])
        stopped = client.post(f"/api/studies/sim/trials/{trial_id}/stop", headers=headers)
        assert stopped.status_code == 200 and stopped.json()["status"] == "completed"
        assert robots.assignment_for(db, "robot-1") is None

    db.expire_all()
    runs = dependence_models.simulation_runs(db, study)
    assert sorted(runs["trial_id"]) == [first, second]
    assert set(runs["condition"]) == {"SNL"}
    # The paper's ratios (analysis.rcm.METRIC_DESCRIPTIONS): R_extra_r = T^r / T^r_h with the
    # baseline's 60 s over the runs' 80 s, R_dist = D^r / D^r_h with 10 m over 12.5 m.
    assert runs["R_extra_r"].tolist() == [60.0 / 80.0] * 2
    assert runs["R_dist"].tolist() == [10.0 / 12.5] * 2
    assert runs["R_extra_h"].isna().all()

    # A benchmark with measured labs and the simulation study: the runs are predicted.
    body = {"slug": "bench", "name": "Carton methods", "conditions": CARTON}
    assert client.post("/api/benchmarks", json=body, headers=headers).is_success
    for slug, seed in (("lab-a", 1), ("lab-b", 2)):
        lab = factories.make_carton_study(db, slug=slug)
        write_synthetic_study(db, study=lab, generated=synthetic_study(5, seed=seed))
    for slug in ("lab-a", "lab-b", "sim"):
        added = client.post("/api/benchmarks/bench/studies", json={"study": slug}, headers=headers)
        assert added.status_code == 201, added.text
    fit = {"measures": ["warmth_norm"], "cross_validation": ["leave_one_study_out"]}
    fitted = client.post("/api/benchmarks/bench/dependence-models", json=fit, headers=headers)
    assert fitted.status_code == 201, fitted.text
    predicted = client.get("/api/benchmarks/bench/predictions", headers=headers).json()
    rows = [r for r in predicted["rows"] if r["study"] == "sim"]
    assert [(r["condition"], r["measure"], r["runs"]) for r in rows] == [("SNL", "warmth_norm", 2)]
    assert rows[0]["pi_low"] <= rows[0]["predicted"] <= rows[0]["pi_high"]


def test_runs_are_refused_in_words(
    client: TestClient,
    db: Session,
    experimenter_headers: dict[str, str],
    viewer_headers: dict[str, str],
) -> None:
    headers = experimenter_headers
    _simulation_study(client, headers)
    factories.make_carton_study(db, slug="lab")
    run = {"condition": "SNL", "scenario": SCENARIO}

    refused = client.post("/api/studies/lab/simulation-runs", json=run, headers=headers)
    assert refused.status_code == 409
    assert "simulation study" in refused.json()["detail"]
    url = "/api/studies/sim/simulation-runs"
    unknown = client.post(url, json={**run, "condition": "XYZ"}, headers=headers)
    assert unknown.status_code == 422 and "Unknown condition 'XYZ'" in unknown.json()["detail"]
    human = client.post(url, json={**run, "condition": "HH"}, headers=headers)
    assert human.status_code == 422 and "human condition" in human.json()["detail"]
    scenario = client.post(url, json={**run, "scenario": "nowhere"}, headers=headers)
    assert scenario.status_code == 422 and "Unknown scenario" in scenario.json()["detail"]
    for count in (0, 1001):
        too_many = client.post(url, json={**run, "count": count}, headers=headers)
        assert too_many.status_code == 422
    assert client.post(url, json=run, headers=viewer_headers).status_code == 403
    # Nothing was planned by the refusals; one run by default.
    study = get_study(db, "sim")
    assert not db.exec(select(Trial).where(Trial.study_id == study.id)).all()
    planned = client.post(url, json=run, headers=headers)
    assert planned.status_code == 201 and len(planned.json()["trial_ids"]) == 1
