"""Robot-alone baselines: a run ends with its summary, and the overview shows the robot's own
T^r and D^r (never the experimenter's start-stop interval)."""

from __future__ import annotations

from typing import Any

import pytest
from sqlmodel import Session, select

from app.models import AuditEvent, Study, Trial, TrialStatus
from app.models.session import TrialUpdate
from app.services import sessions as svc
from tests import factories


@pytest.fixture
def study(db: Session) -> Study:
    return factories.make_carton_study(db)


def baseline_run(db: Session, study: Study) -> Trial:
    """A started SNL/coinciding robot-alone run."""
    run = svc.create_robot_baseline(
        db, study=study, condition_code="SNL", scenario="coinciding", actor=None
    )
    return svc.start_trial(db, study=study, trial=run, actor=None)


def overview_row(
    db: Session, study: Study, condition: str = "SNL", scenario: str = "coinciding"
) -> dict[str, Any]:
    rows = {(b["condition"], b["scenario"]): b for b in svc.baseline_overview(db, study)}
    return rows[(condition, scenario)]


def test_a_running_baseline_run_ends_when_its_summary_arrives(db: Session, study: Study) -> None:
    run = baseline_run(db, study)

    summary = factories.attach_summary(db, run, duration_s=42.5, path_length_m=11.25)

    db.refresh(run)
    assert run.status == TrialStatus.completed
    assert run.ended_at == summary.received_at and run.human_time_s is None
    audit = db.exec(
        select(AuditEvent).where(
            AuditEvent.entity_id == str(run.id), AuditEvent.action == "trial.stop"
        )
    ).one()
    assert audit.actor == "robot:robot-1"
    assert audit.after["ended_by"] == f"robot summary #{summary.id}"
    # Stop pressed as the summary arrived is no error, and changes nothing.
    assert svc.stop_trial(db, study=study, trial=run, actor=None) is run
    assert run.human_time_s is None


def test_a_visit_trial_keeps_running_when_its_summary_arrives(db: Session, study: Study) -> None:
    visit = factories.make_visit(db, study)
    trial = factories.make_trial(db, study, visit=visit, status=TrialStatus.running)
    factories.attach_summary(db, trial)
    db.refresh(trial)
    assert trial.status == TrialStatus.running  # the participant's time ends with Stop


def test_the_overview_shows_each_runs_own_figures_and_the_mean_the_ratios_use(
    db: Session, study: Study
) -> None:
    first = baseline_run(db, study)
    factories.attach_summary(db, first, duration_s=60.0, path_length_m=12.0)
    second = baseline_run(db, study)
    factories.attach_summary(db, second, duration_s=64.0, path_length_m=12.4)
    bad = baseline_run(db, study)
    factories.attach_summary(db, bad, duration_s=10.0, path_length_m=1.0)
    svc.update_trial(
        db,
        study=study,
        trial=bad,
        update=TrialUpdate(valid=False, invalid_reason="bumped the wall"),
        actor=None,
    )
    waiting = baseline_run(db, study)  # running, no summary yet

    row = overview_row(db, study)

    assert (row["runs"], row["valid_runs"], row["runs_with_summary"]) == (4, 2, 2)
    assert row["time_s"] == pytest.approx(62.0) and row["distance_m"] == pytest.approx(12.2)
    figures = {
        r["trial_id"]: (r["status"], r["time_s"], r["distance_m"]) for r in row["run_figures"]
    }
    assert figures == {
        first.id: (TrialStatus.completed, 60.0, 12.0),
        second.id: (TrialStatus.completed, 64.0, 12.4),
        bad.id: (TrialStatus.completed, 10.0, 1.0),  # shown, but not in the mean
        waiting.id: (TrialStatus.running, None, None),
    }
    empty = overview_row(db, study, "MB", "perpendicular")
    assert (empty["time_s"], empty["distance_m"], empty["run_figures"]) == (None, None, [])


def test_a_run_stopped_before_its_summary_takes_the_summary_that_follows(
    db: Session, study: Study
) -> None:
    run = baseline_run(db, study)
    svc.stop_trial(db, study=study, trial=run, actor=None)
    assert overview_row(db, study)["time_s"] is None  # the start-stop interval is not T^r
    factories.attach_summary(db, run, duration_s=70.0, path_length_m=13.0)
    row = overview_row(db, study)
    assert (row["time_s"], row["distance_m"]) == (70.0, 13.0)
