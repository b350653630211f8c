"""The database loader: which rows become which frame cell, corrections, reasons, the checks."""

from __future__ import annotations

import math

import pytest
from sqlmodel import Session

from analysis import frames as tidy
from app.models import AnswerCorrection
from app.services.frame_loader import (
    STATUS_COLUMNS,
    iter_answer_batches,
    load_study_frames,
    study_instrument_set,
)
from app.services.trial_inputs import NO_SUMMARY_REASON
from tests import factories

ITEMS = factories.ROSAS_ITEMS


def test_frames_pass_the_checks_and_carry_the_study(db: Session) -> None:
    data = factories.make_small_study(db)
    frames = load_study_frames(db, data.study)

    # load_study_frames checks them; check again so a regression shows up here by name.
    tidy.check_answers(frames.answers)
    tidy.check_responses(frames.responses, frames.factors)
    tidy.check_trials(frames.trials, frames.factors)
    tidy.check_participants(frames.participants)
    tidy.check_robot_baselines(frames.robot_baselines)
    assert frames.factors == ["warmth", "competence", "discomfort"]
    assert frames.conditions == ["SNL", "TDP", "CADRL", "MB", "HH"]
    assert frames.scenarios == ["coinciding", "perpendicular"]
    assert len(frames.protocol_sha256) == 64
    assert frames.synthetic is False
    assert frames.participants["participant"].tolist() == ["P001"]
    assert frames.sessions.to_dict("records") == [
        {"session_id": data.visit.id, "participant": "P001", "status": "planned"}
    ]


def test_answers_apply_the_latest_correction_and_map_items_to_factors(db: Session) -> None:
    data = factories.make_small_study(db)
    answers = load_study_frames(db, data.study).answers
    happy = answers.loc[answers["item"] == "happy"]
    assert happy["value"].tolist() == [5.0] and not happy["corrected"].any()

    happy_id = _answer_id(db, data.response_id, "happy")
    for old, new in ((5, 7), (7, 9)):
        db.add(AnswerCorrection(answer_id=happy_id, old_value=old, new_value=new, reason="typo"))
        db.commit()
    answers = load_study_frames(db, data.study).answers
    row = answers.loc[answers["item"] == "happy"].iloc[0]
    assert (row["value"], row["corrected"], row["factor"]) == (9.0, True, "warmth")
    assert row["instrument"] == "rosas/1" and row["condition"] == "SNL"
    assert row["block_index"] == 0 and row["participant"] == "P001"
    assert answers["corrected"].sum() == 1 and len(answers) == 18


def test_responses_score_the_corrected_answers(db: Session) -> None:
    data = factories.make_small_study(db)
    db.add(
        AnswerCorrection(
            answer_id=_answer_id(db, data.response_id, "happy"),
            old_value=5,
            new_value=9,
            reason="typo",
        )
    )
    db.commit()
    frames = load_study_frames(db, data.study)
    (response,) = frames.responses.to_dict("records")
    # warmth: mean of 9, 5, 5, 5, 5, 5 = 34/6 on 1..9; normalised (34/6 - 1) / 8.
    assert response["warmth"] == pytest.approx(34 / 6)
    assert response["warmth_norm"] == pytest.approx((34 / 6 - 1) / 8)
    assert response["competence_norm"] == pytest.approx(0.5)
    # No recorded total: the sum of 18 item times of 2 s.
    assert response["total_time_s"] == pytest.approx(36.0)
    assert response["n_items"] == 18


def test_trials_get_their_inputs_metrics_reasons_and_block_scores(db: Session) -> None:
    data = factories.make_small_study(db)
    trials = load_study_frames(db, data.study).trials.set_index("trial_id")

    robot = trials.loc[data.snl_with_summary.id]
    assert robot["human_baseline_time_s"] == 30.0 and robot["robot_duration_s"] == 80.0
    assert robot["R_extra_r"] == pytest.approx(60.0 / 80.0)  # T^r / T^r_h, invalid run ignored
    assert robot["R_extra_h"] == pytest.approx(30.0 / 40.0)  # T^h / T^h_r
    assert robot["R_dist"] == pytest.approx(12.0 / 15.0)  # D^r / D^r_h
    assert robot["R_succ"] == 1.0  # no collision
    assert robot["R_haza"] == pytest.approx(1.0 / 4.0)  # hazard / social time
    assert robot["R_dec"] == pytest.approx(((0.15 + 0.09) / 2) / 0.3)  # mean near speed / V_max
    assert robot["warmth_norm"] == pytest.approx(0.5)

    bare = trials.loc[data.snl_without_summary.id]
    assert math.isnan(bare["R_dist"]) and bare["R_dist_missing"] == NO_SUMMARY_REASON
    # No human-alone run of the perpendicular scenario in this visit.
    assert math.isnan(bare["R_extra_h"]) and bare["R_extra_h_missing"]

    hh = trials.loc[data.hh.id]
    assert hh["condition_kind"] == "human" and hh["R_extra_h"] == pytest.approx(0.75)
    assert hh["R_dist_missing"] == "no robot in this condition"
    assert math.isnan(hh["warmth_norm"])  # no questionnaire after the HH block yet
    assert set(trials["kind"]) == {"condition"}  # baselines are not trials of the frame


def test_robot_baselines_keep_invalid_runs_flagged(db: Session) -> None:
    data = factories.make_small_study(db)
    baselines = load_study_frames(db, data.study).robot_baselines
    assert baselines.sort_values("duration_s").to_dict("records") == [
        {
            "condition": "SNL",
            "scenario": "coinciding",
            "duration_s": 10.0,
            "path_length_m": 12.0,
            "valid": False,
        },
        {
            "condition": "SNL",
            "scenario": "coinciding",
            "duration_s": 60.0,
            "path_length_m": 12.0,
            "valid": True,
        },
    ]


def test_an_empty_study_gives_empty_frames_with_every_column(db: Session) -> None:
    study = factories.make_carton_study(db)
    frames = load_study_frames(db, study)
    assert frames.answers.empty and frames.trials.empty and frames.participants.empty
    assert list(frames.responses.columns) == [
        *tidy.RESPONSE_COLUMNS,
        *tidy.factor_columns(["warmth", "competence", "discomfort"]),
        *STATUS_COLUMNS,  # the visit's and the participant's status (issue 14)
    ]


def test_answer_batches_never_split_a_response(db: Session) -> None:
    data = factories.make_small_study(db)
    second = factories.make_block(db, data.visit, data.study, "TDP", 2)
    factories.make_response(db, data.study, data.visit, second, dict.fromkeys(ITEMS, 3))
    instruments = study_instrument_set(db, data.study)
    batches = list(iter_answer_batches(db, data.study, instruments, batch_rows=7))
    assert sum(len(b) for b in batches) == 36
    ids = [set(b["response_id"]) for b in batches]
    assert all(len(i) == 1 for i in ids) and len(batches) == 2


def _answer_id(db: Session, response_id: int, item: str) -> int:
    from sqlmodel import select

    from app.models import Answer

    answer = db.exec(
        select(Answer).where(Answer.response_id == response_id, Answer.item == item)
    ).one()
    assert answer.id is not None
    return answer.id
