"""Stored trial figures: the statistics from what each summary stored when it was written equal
a full recomputation from the raw rows, whatever happened to the study in between."""

from __future__ import annotations

import math
import random
import uuid
from typing import Any

import pandas as pd
import pytest
from sqlmodel import Session, col, select

from analysis import rcm
from app.models import (
    RobotSummary,
    SummaryStatus,
    Trial,
    TrialKind,
    TrialStatus,
)
from app.models.robot import SummaryAttach
from app.models.session import HumanTimeCorrection
from app.services.frame_loader import load_study_frames
from app.services.robot_summaries import attach_summary, discard_summary
from app.services.sessions import correct_human_time
from app.services.statistics import filtered_statistics
from app.services.trial_inputs import gather_trial_inputs, trials_with_metrics
from tests import factories
from tests.support import study_changes

#: Stored and recomputed values may differ only by floating-point rounding.
TOLERANCE = 1e-12
OPERATIONS_PER_SEQUENCE = 10
STORED_COLUMNS = ["R_haza", "R_dec", "min_distance_m"]


def random_people(rng: random.Random) -> list[dict[str, Any]]:
    """0-3 tracked people, some never within D_social (social time 0)."""
    people = []
    for index in range(rng.randint(0, 3)):
        social = rng.choice([0.0, rng.uniform(0.1, 9.0)])
        people.append(
            {
                "track_id": f"p{index}",
                "social_time_s": social,
                "hazard_time_s": rng.uniform(0.0, social),
                "min_distance_m": rng.uniform(0.05, 2.0),
            }
        )
    return people


def straight_run() -> dict[str, Any]:
    """A run with a trajectory (the server recomputes its figures): 0.3 m/s past a person."""
    times = [0.5 * i for i in range(9)]
    return {
        "duration_s": 4.0,
        "path_length_m": 0.6,
        "people": [
            {"track_id": "p1", "social_time_s": 2.5, "hazard_time_s": 1.0, "min_distance_m": 0.1}
        ],
        "near_speed_samples_mps": [0.15] * 5,
        "trajectory": {
            "robot": [[t, 0.15 * t, 0.0, 0.0] for t in times],
            "people": {"p1": [[0.0, 0.6, 0.1], [4.0, 0.6, 0.1]]},
        },
    }


def random_summary_fields(rng: random.Random) -> dict[str, Any]:
    if rng.random() < 0.2:
        return straight_run()
    return {
        "duration_s": rng.uniform(30.0, 120.0),
        "path_length_m": rng.uniform(5.0, 20.0),
        "collisions": rng.choice([0, 0, 1]),
        "v_max_mps": rng.choice([0.3, 0.5]),
        "people": random_people(rng),
        "near_speed_samples_mps": [rng.uniform(0.0, 0.6) for _ in range(rng.randint(0, 6))],
    }


class StudyUnderChange(study_changes.StudyUnderChange):
    """The changes an experimenter and the robots make."""

    slug_prefix = "inc"

    def add_someone(self) -> str:
        return self.insert_visit()

    def robot_trials(self) -> list[Trial]:
        return list(
            self.db.exec(
                select(Trial).where(
                    Trial.study_id == self.study.id,
                    Trial.kind == TrialKind.condition,
                    Trial.status == TrialStatus.completed,
                    col(Trial.robot_id).is_not(None),
                )
            )
        )

    def insert_visit(self) -> str:
        """A new participant: one robot block with its trial, the robot's summary, the answers."""
        visit = factories.make_visit(self.db, self.study)
        block = factories.make_block(self.db, visit, self.study, "SNL", 0)
        trial = factories.make_trial(
            self.db,
            self.study,
            visit=visit,
            condition="SNL",
            scenario=self.rng.choice(["coinciding", "perpendicular"]),
            status=TrialStatus.completed,
            human_time_s=self.rng.uniform(20.0, 60.0),
        )
        trial.block_id, trial.block_index = block.id, block.block_index
        self.db.add(trial)
        self.db.commit()
        factories.attach_summary(self.db, trial, **random_summary_fields(self.rng))
        values = {item: self.rng.randint(1, 9) for item in factories.ROSAS_ITEMS}
        factories.make_response(self.db, self.study, visit, block, values)
        return f"insert visit {visit.id}"

    def correct_a_time(self) -> str:
        trial = self.rng.choice(self.robot_trials())
        seconds = round(self.rng.uniform(15.0, 90.0), 3)
        correct_human_time(
            self.db,
            study=self.study,
            trial=trial,
            correction=HumanTimeCorrection(human_time_s=seconds, reason="stopwatch"),
            actor=self.actor,
        )
        return f"correct the time of trial {trial.id} to {seconds}"

    def replace_a_summary(self) -> str:
        """The experimenter attaches another summary to a trial (the old one is unassigned)."""
        trial = self.rng.choice(self.robot_trials())
        # A summary naming no trial of a robot that runs none waits unassigned.
        loose = factories.store_summary(
            self.db, robot_id=f"spare-{uuid.uuid4().hex[:6]}", **random_summary_fields(self.rng)
        )
        assert loose.status == SummaryStatus.unassigned, loose.status_reason
        trial.robot_id = loose.robot_id  # attach_summary refuses another robot's summary
        self.db.add(trial)
        self.db.commit()
        attach_summary(
            self.db,
            summary_id=loose.id,
            attach=SummaryAttach(trial_id=trial.id, replace=True),
            actor=self.actor,
        )
        return f"replace the summary of trial {trial.id} by #{loose.id}"

    def discard_a_summary(self) -> str:
        assigned = list(
            self.db.exec(
                select(RobotSummary).where(
                    RobotSummary.study_id == self.study.id,
                    RobotSummary.status == SummaryStatus.assigned,
                )
            )
        )
        summary = self.rng.choice(assigned)
        discard_summary(self.db, summary_id=summary.id, reason="test", actor=self.actor)
        return f"discard summary #{summary.id}"

    def random_change(self) -> str:
        change = self.rng.choice(
            [
                self.insert_visit,
                self.correct_an_answer,
                self.correct_a_time,
                self.withdraw,
                self.replace_a_summary,
                self.discard_a_summary,
            ]
        )
        return change()


def assert_same(stored: Any, recomputed: Any, where: str) -> None:
    """Equal documents, numbers within :data:`TOLERANCE` (NaN equals NaN)."""
    if isinstance(recomputed, dict):
        assert isinstance(stored, dict) and stored.keys() == recomputed.keys(), where
        for key in recomputed:
            assert_same(stored[key], recomputed[key], f"{where}.{key}")
    elif isinstance(recomputed, list | tuple):
        assert isinstance(stored, list | tuple) and len(stored) == len(recomputed), where
        for index, (a, b) in enumerate(zip(stored, recomputed, strict=True)):
            assert_same(a, b, f"{where}[{index}]")
    elif isinstance(recomputed, float) and not isinstance(stored, bool):
        assert isinstance(stored, int | float), where
        if math.isnan(recomputed):
            assert math.isnan(stored), where
        else:
            assert stored == pytest.approx(recomputed, rel=TOLERANCE, abs=TOLERANCE), where
    else:
        assert stored == recomputed, where


def assert_same_trial_metrics(stored: pd.DataFrame, recomputed: pd.DataFrame, where: str) -> None:
    assert stored["trial_id"].tolist() == recomputed["trial_id"].tolist(), where
    reasons = [f"{m}_missing" for m in rcm.METRICS]
    assert stored[reasons].equals(recomputed[reasons]), where
    numbers = [*rcm.METRICS, "min_distance_m"]
    pd.testing.assert_frame_equal(
        stored[numbers], recomputed[numbers], rtol=TOLERANCE, atol=TOLERANCE, obj=where
    )


def assert_stored_frames_equal_recomputed(
    db: Session, changing: StudyUnderChange, where: str
) -> None:
    """The gatherer's trials from stored figures == from the raw rows (every trial, unfiltered;
    the loader adds the questionnaires to these)."""
    stored = gather_trial_inputs(db, changing.study, robot_lists=False)
    full = gather_trial_inputs(db, changing.study, robot_lists=True)
    assert len(stored.stored_metrics) > 0 and full.stored_metrics.empty
    pd.testing.assert_frame_equal(stored.robot_baselines, full.robot_baselines)
    assert_same_trial_metrics(
        trials_with_metrics(changing.study, stored),
        trials_with_metrics(changing.study, full),
        where,
    )


def assert_stored_statistics_equal_recomputed(
    db: Session, changing: StudyUnderChange, where: str, **filters: Any
) -> None:
    """The whole statistics document under ``filters``."""
    stored, stored_frames = filtered_statistics(db, changing.study, **filters)
    full, full_frames = filtered_statistics(db, changing.study, from_raw_rows=True, **filters)
    assert_same(stored, full, f"statistics {filters} after {where}")
    assert_same_trial_metrics(stored_frames.trials, full_frames.trials, where)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_statistics_from_stored_figures_equal_a_full_recomputation(db: Session, seed: int) -> None:
    rng = random.Random(seed)
    changing = StudyUnderChange(db, rng)
    history: list[str] = []
    assert_stored_frames_equal_recomputed(db, changing, "writing the study")
    for _ in range(OPERATIONS_PER_SEQUENCE):
        history.append(changing.random_change())
        # After every change the frames; the statistics (a function of them) at the end.
        assert_stored_frames_equal_recomputed(db, changing, "; ".join(history))
    # The default filters, or (odd seeds) everything kept: withdrawn and aborted included.
    filters = {"include_aborted": True} if seed % 2 else {}
    assert_stored_statistics_equal_recomputed(db, changing, "; ".join(history), **filters)
    stored = db.exec(select(RobotSummary).where(RobotSummary.metrics_stored)).all()
    assert len(stored) > 0  # the stored path was taken, not the fallback for every row


def test_a_summary_stores_its_figures_and_a_replaced_trajectory_recomputes_them(
    db: Session,
) -> None:
    study = factories.make_carton_study(db)
    trial = factories.make_trial(db, study, status=TrialStatus.completed)
    summary = factories.attach_summary(
        db,
        trial,
        people=[
            {"track_id": "a", "social_time_s": 4.0, "hazard_time_s": 1.0, "min_distance_m": 0.3},
            {"track_id": "b", "social_time_s": 2.0, "hazard_time_s": 1.0, "min_distance_m": 0.15},
            {"track_id": "c", "social_time_s": 0.0, "hazard_time_s": 0.0, "min_distance_m": 1.0},
        ],
        near_speed_samples_mps=[0.1, 0.2],
        v_max_mps=0.3,
    )
    # By hand: R_haza = (1/4 + 1/2) / 2 = 0.375 (c never within D_social); R_dec = mean(0.1,
    # 0.2) / 0.3 = 0.5 (rcm.hazard_ratio and deceleration_ratio docstrings give the same).
    assert summary.metrics_stored
    assert summary.r_haza == pytest.approx(0.375) and summary.r_haza_missing is None
    assert summary.r_dec == pytest.approx(0.5) and summary.r_dec_missing is None
    assert summary.min_person_distance_m == pytest.approx(0.15)
    assert (summary.effective_duration_s, summary.effective_path_length_m) == (80.0, 12.5)

    # A trajectory's recomputed figures win: straight_run's person is within D_social 2.5 s,
    # within D_safe 1.0 s (tests/app/services/test_robot_summaries.py works it out).
    other = factories.make_trial(db, study, status=TrialStatus.completed)
    moving = factories.attach_summary(db, other, **straight_run())
    assert moving.computed is not None and moving.metrics_stored
    assert moving.r_haza == pytest.approx(moving.computed["people"][0]["hazard_time_s"] / 2.5)
    assert moving.effective_duration_s == pytest.approx(moving.computed["duration_s"])

    empty = factories.attach_summary(
        db, factories.make_trial(db, study, status=TrialStatus.completed), people=[],
        near_speed_samples_mps=[],
    )  # fmt: skip
    assert empty.r_haza is None and empty.r_haza_missing == rcm.NO_PEOPLE_TRACKED_REASON
    assert empty.r_dec is None and empty.r_dec_missing == rcm.NO_NEAR_SPEED_SAMPLES_REASON


def test_a_summary_without_stored_figures_is_read_from_its_lists(db: Session) -> None:
    """A row from before migration 0010 (or with figures breaking a rule) still counts."""
    data = factories.make_small_study(db)
    summary = db.exec(
        select(RobotSummary).where(RobotSummary.trial_id == data.snl_with_summary.id)
    ).one()
    expected = load_study_frames(db, data.study).trials.set_index("trial_id")
    # As migration 0010 leaves a row it could not fill (no ORM write: the hook stays out).
    db.connection().execute(
        RobotSummary.__table__.update()  # type: ignore[attr-defined]
        .where(RobotSummary.__table__.c.id == summary.id)  # type: ignore[attr-defined]
        .values(metrics_stored=False, r_haza=None, r_dec=None, min_person_distance_m=None)
    )
    db.commit()
    trials = load_study_frames(db, data.study, robot_lists=False).trials.set_index("trial_id")
    row = trials.loc[data.snl_with_summary.id]
    # The small study's SNL trial: R_haza 1/4, R_dec mean(0.15, 0.09) / 0.3 = 0.4.
    assert row["R_haza"] == pytest.approx(0.25) and row["R_dec"] == pytest.approx(0.4)
    assert row["people"] is not None  # read whole
    pd.testing.assert_series_equal(
        trials[STORED_COLUMNS].loc[data.snl_with_summary.id],
        expected[STORED_COLUMNS].loc[data.snl_with_summary.id],
    )
