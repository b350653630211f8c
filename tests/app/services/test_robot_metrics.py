"""Robot-centered metrics from the database: which rows feed which symbol, and the reasons."""

from __future__ import annotations

import pytest
from sqlmodel import Session

from app.models import Study, StudySession, Trial, TrialStatus
from app.services.robot_metrics import study_metrics, trial_metrics
from app.services.trial_inputs import NO_SUMMARY_REASON
from tests import factories


def run_baseline(db: Session, study: Study, duration: float, distance: float, **kw) -> Trial:  # type: ignore[no-untyped-def]
    trial = factories.make_trial(db, study, kind="robot_baseline", status=TrialStatus.running, **kw)
    factories.store_summary(db, duration_s=duration, path_length_m=distance)
    trial.status = TrialStatus.completed
    db.add(trial)
    db.commit()
    return trial


def human_baseline(db: Session, study: Study, visit: StudySession, seconds: float) -> Trial:
    return factories.make_trial(
        db,
        study,
        kind="human_baseline",
        condition=None,
        visit=visit,
        robot_id=None,
        status=TrialStatus.completed,
        human_time_s=seconds,
    )


def condition_trial(db: Session, study: Study, visit: StudySession, **summary) -> Trial:  # type: ignore[no-untyped-def]
    trial = factories.make_trial(db, study, visit=visit, status=TrialStatus.running)
    if summary:
        factories.store_summary(db, **summary)
    trial.status, trial.human_time_s = TrialStatus.completed, 50.0
    db.add(trial)
    db.commit()
    return trial


@pytest.fixture
def study(db: Session) -> Study:
    return factories.make_carton_study(db)


def test_the_six_metrics_of_a_trial_from_its_rows(db: Session, study: Study) -> None:
    visit = factories.make_visit(db, study)
    human_baseline(db, study, visit, 45.0)
    run_baseline(db, study, 60.0, 12.0)
    run_baseline(db, study, 64.0, 12.4)
    run_baseline(db, study, 10.0, 1.0, valid=False)  # marked invalid: left out
    trial = condition_trial(
        db,
        study,
        visit,
        duration_s=80.0,
        path_length_m=12.5,
        collisions=0,
        people=[
            {"track_id": "a", "social_time_s": 4.0, "hazard_time_s": 1.0, "min_distance_m": 0.15},
            {"track_id": "b", "social_time_s": 0.0, "hazard_time_s": 0.0, "min_distance_m": 0.9},
        ],
        near_speed_samples_mps=[0.1, 0.2],
        v_max_mps=0.3,
    )

    result = trial_metrics(db, study, trial)

    values = {name: metric.value for name, metric in result.metrics.items()}
    assert values["R_extra_r"] == pytest.approx(62.0 / 80.0)  # T^r = (60 + 64) / 2
    assert values["R_extra_h"] == pytest.approx(45.0 / 50.0)  # T^h / T^h_r
    assert values["R_dist"] == pytest.approx(12.2 / 12.5)  # D^r = (12.0 + 12.4) / 2
    assert values["R_succ"] == 1.0  # no collision
    assert values["R_haza"] == pytest.approx(0.25)  # only "a" was near: 1 / 4
    assert values["R_dec"] == pytest.approx(0.5)  # mean(0.1, 0.2) / 0.3
    assert all(metric.reason is None for metric in result.metrics.values())
    assert result.inputs == {
        "T_r_h": 80.0,
        "T_r": 62.0,
        "T_h": 45.0,
        "T_h_r": 50.0,
        "D_r_h": 12.5,
        "D_r": pytest.approx(12.2),
        "baseline_runs": 2,
    }
    assert result.figures_from == "reported"
    assert result.extras["min_distance_m"].value == 0.15
    assert "no trajectory" in result.extras["path_irregularity_rad_per_m"].reason


def test_missing_inputs_are_reported_with_what_to_do(db: Session, study: Study) -> None:
    visit = factories.make_visit(db, study)
    trial = condition_trial(db, study, visit)  # no summary, no baselines, no T^h

    result = trial_metrics(db, study, trial)

    for name in ("R_extra_r", "R_dist", "R_succ", "R_haza", "R_dec"):
        assert result.metrics[name].value is None
        assert result.metrics[name].reason == NO_SUMMARY_REASON
    assert "no completed human-alone baseline for scenario 'coinciding'" in (
        result.metrics["R_extra_h"].reason
    )
    assert result.extras["min_distance_m"].reason == NO_SUMMARY_REASON


def test_a_summary_without_baselines_or_near_people(db: Session, study: Study) -> None:
    visit = factories.make_visit(db, study)
    human_baseline(db, study, visit, 45.0)
    trial = condition_trial(
        db,
        study,
        visit,
        collisions=2,
        people=[{"track_id": "a", "social_time_s": 0.0, "hazard_time_s": 0.0}],
        near_speed_samples_mps=[],
    )
    metrics = trial_metrics(db, study, trial).metrics
    assert metrics["R_extra_r"].reason == (
        "no valid robot-alone baseline run for this condition and scenario"
    )
    assert metrics["R_succ"].value == 0.0
    assert metrics["R_haza"].reason == "robot never came within D_social of a person"
    assert metrics["R_dec"].reason == "no speed samples within D_social"
    assert metrics["R_extra_h"].value == pytest.approx(0.9)


def test_the_human_human_condition_has_only_the_human_ratio(db: Session, study: Study) -> None:
    visit = factories.make_visit(db, study)
    human_baseline(db, study, visit, 40.0)
    trial = factories.make_trial(
        db,
        study,
        condition="HH",
        visit=visit,
        robot_id=None,
        status=TrialStatus.completed,
        human_time_s=50.0,
    )
    result = trial_metrics(db, study, trial)
    assert result.metrics["R_extra_h"].value == pytest.approx(0.8)
    for name in ("R_extra_r", "R_dist", "R_succ", "R_haza", "R_dec"):
        assert result.metrics[name].reason == "no robot in this condition"
    assert result.condition_kind == "human"


def test_baseline_trials_have_no_metrics_of_their_own(db: Session, study: Study) -> None:
    baseline = run_baseline(db, study, 60.0, 12.0)
    result = trial_metrics(db, study, baseline)
    assert all(m.value is None and "baseline" in m.reason for m in result.metrics.values())
    assert result.summary_id is not None


def test_per_condition_metrics_average_completed_trials(db: Session, study: Study) -> None:
    run_baseline(db, study, 60.0, 12.0)
    for collisions, duration in ((0, 80.0), (1, 60.0)):
        visit = factories.make_visit(db, study)
        human_baseline(db, study, visit, 45.0)
        condition_trial(db, study, visit, collisions=collisions, duration_s=duration)
    visit = factories.make_visit(db, study)
    factories.make_trial(db, study, visit=visit, status=TrialStatus.aborted)  # not counted

    rows = {row.condition: row for row in study_metrics(db, study)}

    assert list(rows) == ["SNL", "TDP", "CADRL", "MB", "HH"]  # the study's order, even empty
    snl = rows["SNL"]
    assert snl.n == 2
    assert snl.metrics["R_succ"].value == 0.5 and snl.metrics["R_succ"].n == 2  # 1 of 2
    assert snl.metrics["R_extra_r"].value == pytest.approx((60 / 80 + 60 / 60) / 2)
    assert rows["MB"].n == 0 and rows["MB"].metrics["R_dec"].reason.startswith("no completed")
    assert rows["HH"].condition_kind == "human"

    by_scenario = study_metrics(db, study, by_scenario=True)
    assert {(r.condition, r.scenario) for r in by_scenario if r.n} == {("SNL", "coinciding")}
