"""Tests for analysis.frames: the column contract, its checks and the derived frames.

Expected factor scores are computed by hand in comments; expected metrics come from the worked
example of analysis.rcm.trial_metrics' docstring (checked by hand in test_rcm.py).
"""

from __future__ import annotations

import doctest
import math

import numpy as np
import pandas as pd
import pytest

import analysis.frames
from analysis.frames import (
    ANSWER_COLUMNS,
    COLUMNS,
    LIST_DTYPES,
    METRIC_MISSING_COLUMNS,
    PARTICIPANT_COLUMNS,
    RESPONSE_COLUMNS,
    ROBOT_BASELINE_COLUMNS,
    TRIAL_COLUMNS,
    TRIAL_INPUT_COLUMNS,
    check_answers,
    check_participants,
    check_responses,
    check_robot_baselines,
    check_trial_inputs,
    check_trials,
    codebook,
    factor_columns,
    factors_of,
    responses_from_answers,
    trials_with_metrics,
    trials_with_scores,
)
from analysis.rcm import METRICS, NO_ROBOT_REASON

SUBMITTED = pd.Timestamp("2024-03-04 10:00", tz="UTC")
ITEMS = {
    "rosas/1": {"happy": "warmth", "social": "warmth", "scary": "discomfort"},
    "godspeed/1": {"fake": "anthropomorphism", "natural": "anthropomorphism"},
}


def answer_rows(response_id, instrument, values, *, block=0, condition="SNL", times=None):
    """Answer rows of one response, items in the instrument's order."""
    items = list(ITEMS[instrument])
    times = times if times is not None else [1000.0] * len(items)
    return [
        {
            "response_id": response_id,
            "participant": "P1",
            "session_id": 1,
            "block_index": block,
            "condition": condition,
            "instrument": instrument,
            "item": item,
            "factor": ITEMS[instrument][item],
            "value": value,
            "item_time_ms": time,
            "submitted_at": SUBMITTED,
        }
        for item, value, time in zip(items, values, times, strict=True)
    ]


def two_instrument_answers() -> pd.DataFrame:
    return pd.DataFrame(
        answer_rows(1, "rosas/1", [7.0, 8.0, 2.0])
        + answer_rows(2, "rosas/1", [3.0, np.nan, 9.0], block=1, condition="HH",
                      times=[800.0, np.nan, 900.0])
        + answer_rows(3, "godspeed/1", [2.0, 5.0])
    )  # fmt: skip


def trial_row(trial_id, **overrides):
    """A robot trial as trial_metrics' docstring example: metrics 0.75, 0.9, 0.96, 1, 0.25, 0.5."""
    row = {
        "trial_id": trial_id,
        "participant": "P1",
        "session_id": 1,
        "condition": "SNL",
        "condition_kind": "robot",
        "scenario": "passing",
        "block_index": 0,
        "position": trial_id + 1,
        "kind": "condition",
        "status": "completed",
        "human_time_s": 50.0,
        "human_baseline_time_s": 45.0,
        "robot_duration_s": 80.0,
        "robot_path_length_m": 12.5,
        "collisions": 0,
        "v_max_mps": 0.3,
        "people": [
            {"track_id": "p", "social_time_s": 4.0, "hazard_time_s": 1.0, "min_distance_m": 0.15}
        ],
        "near_speed_samples_mps": [0.15],
    }
    row.update(overrides)
    return row


BASELINES = pd.DataFrame(
    {
        "condition": ["SNL"],
        "scenario": ["passing"],
        "duration_s": [60.0],
        "path_length_m": [12.0],
        "valid": [True],
    }
)


def test_docstring_examples_run():
    result = doctest.testmod(analysis.frames, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.attempted >= 8
    assert result.failed == 0


# --- the contract ------------------------------------------------------------------------------


def test_codebook_describes_every_column_of_every_frame_once():
    book = codebook()
    assert list(dict.fromkeys(book["frame"])) == list(COLUMNS)
    for frame, columns in [
        ("answers", ANSWER_COLUMNS),
        ("responses", RESPONSE_COLUMNS),
        ("trials", TRIAL_COLUMNS),
        ("participants", PARTICIPANT_COLUMNS),
        ("robot_baselines", ROBOT_BASELINE_COLUMNS),
    ]:
        assert book.loc[book["frame"] == frame, "column"].tolist() == list(columns)
    assert not book.duplicated(["frame", "column"]).any()
    assert (book["description"].str.len() > 10).all()
    assert set(book["dtype"]) <= {"int", "float", "str", "bool", "datetime", *LIST_DTYPES}


def test_trial_columns_are_the_inputs_then_metrics_with_reasons():
    assert TRIAL_COLUMNS[: len(TRIAL_INPUT_COLUMNS)] == TRIAL_INPUT_COLUMNS
    for metric, reason in zip(METRICS, METRIC_MISSING_COLUMNS, strict=True):
        assert metric in TRIAL_COLUMNS and reason == f"{metric}_missing" in TRIAL_COLUMNS


def test_factor_columns_and_factors_of_instruments():
    assert factor_columns(["warmth", "discomfort"]) == [
        "warmth",
        "discomfort",
        "warmth_norm",
        "discomfort_norm",
    ]
    assert factors_of(ITEMS) == ["warmth", "discomfort", "anthropomorphism"]
    with pytest.raises(ValueError, match="'warmth' belongs to both 'rosas/1' and 'other/1'"):
        factors_of({**ITEMS, "other/1": {"kind": "warmth"}})
    with pytest.raises(TypeError, match="not a string"):
        factor_columns("warmth")


# --- checks ------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("check", "frame", "dropped"),
    [
        (check_answers, "answers", ["item_time_ms", "factor"]),
        (check_responses, "responses", ["total_time_s"]),
        (check_trial_inputs, "trials", ["people", "v_max_mps"]),
        (check_participants, "participants", ["sequence_row"]),
        (check_robot_baselines, "robot_baselines", ["valid"]),
    ],
)
def test_checks_name_every_missing_column(check, frame, dropped):
    columns = [spec.name for spec in COLUMNS[frame]]
    empty = pd.DataFrame(columns=[c for c in columns if c not in dropped])
    with pytest.raises(ValueError, match=f"{frame} is missing column") as error:
        check(empty)
    for column in dropped:
        assert repr(column) in str(error.value)


def test_check_answers_accepts_a_valid_frame_and_refuses_repeats_and_text_values():
    answers = two_instrument_answers()
    check_answers(answers)  # no exception
    with pytest.raises(ValueError, match="more than once"):
        check_answers(pd.concat([answers, answers.iloc[[0]]], ignore_index=True))
    with pytest.raises(ValueError, match="must be numeric"):
        check_answers(answers.assign(value=answers["value"].astype(str)))
    with pytest.raises(ValueError, match="answers.item is empty in row"):
        check_answers(answers.assign(item=[None, *answers["item"][1:]]))


def test_check_responses_and_trials_require_the_factor_columns_asked_for():
    responses = responses_from_answers(two_instrument_answers(), ITEMS, (1, 9))
    check_responses(responses, ["warmth", "anthropomorphism"])
    with pytest.raises(ValueError, match="'warmth_norm'"):
        check_responses(responses.drop(columns="warmth_norm"), ["warmth"])
    with pytest.raises(ValueError, match="response_id must be unique"):
        check_responses(pd.concat([responses, responses.iloc[[0]]]))

    trials = trials_with_metrics(pd.DataFrame([trial_row(1)]), BASELINES)
    check_trials(trials)  # no factor asked for: no factor column needed
    with pytest.raises(ValueError, match="'warmth_norm'"):
        check_trials(trials, ["warmth"])
    with pytest.raises(ValueError, match="'R_dec_missing'"):
        check_trials(trials.drop(columns="R_dec_missing"))


def test_check_trial_inputs_refuses_repeated_ids_and_unknown_condition_kinds():
    trials = pd.DataFrame([trial_row(1), trial_row(2)])
    check_trial_inputs(trials)
    with pytest.raises(ValueError, match=r"trial_id must be unique; repeated: \[1\]"):
        check_trial_inputs(pd.DataFrame([trial_row(1), trial_row(1)]))
    with pytest.raises(ValueError, match="'robot' or 'human', found \\['android'\\]"):
        check_trial_inputs(pd.DataFrame([trial_row(1, condition_kind="android")]))


def test_check_participants_and_baselines_refuse_repeats_and_missing_flags():
    participants = pd.DataFrame([dict.fromkeys(PARTICIPANT_COLUMNS, 1) | {"participant": "P1"}] * 2)
    with pytest.raises(ValueError, match="participant must be unique"):
        check_participants(participants)
    runs = BASELINES.assign(valid=[None])
    with pytest.raises(ValueError, match="valid must be True or False"):
        check_robot_baselines(runs)


# --- responses_from_answers ----------------------------------------------------------------------


def test_responses_from_answers_scores_each_instrument_on_its_own_scale():
    responses = responses_from_answers(
        two_instrument_answers(), ITEMS, {"rosas/1": (1, 9), "godspeed/1": (1, 5)}
    )
    assert list(responses.columns) == [
        *RESPONSE_COLUMNS,
        "warmth",
        "discomfort",
        "anthropomorphism",
        "warmth_norm",
        "discomfort_norm",
        "anthropomorphism_norm",
    ]
    first, second, third = (responses.iloc[i] for i in range(3))
    # Response 1: warmth = (7 + 8) / 2 = 7.5 -> (7.5 - 1) / 8 = 0.8125; discomfort 2 -> 0.125.
    assert first["warmth"] == 7.5 and first["warmth_norm"] == pytest.approx(0.8125)
    assert first["discomfort_norm"] == pytest.approx(0.125)
    assert first["n_items"] == 3 and first["total_time_s"] == pytest.approx(3.0)
    assert math.isnan(first["anthropomorphism"])
    # Response 2: "social" skipped, so warmth is the one answered item, 3 -> 0.25; its time is
    # unknown, so the total is unknown too.
    assert second["warmth"] == 3.0 and second["warmth_norm"] == pytest.approx(0.25)
    assert second["condition"] == "HH" and second["block_index"] == 1
    assert second["n_items"] == 3 and math.isnan(second["total_time_s"])
    # Response 3 (Godspeed, 1..5): (2 + 5) / 2 = 3.5 -> (3.5 - 1) / 4 = 0.625.
    assert third["anthropomorphism_norm"] == pytest.approx(0.625)
    assert math.isnan(third["warmth"])
    assert third["submitted_at"] == SUBMITTED


def test_responses_from_answers_applies_reverse_keyed_items():
    answers = pd.DataFrame(answer_rows(3, "godspeed/1", [2.0, 5.0]))
    responses = responses_from_answers(
        answers, {"godspeed/1": ITEMS["godspeed/1"]}, (1, 5), reverse_items={"godspeed/1": ["fake"]}
    )
    # "fake" reversed: 1 + 5 - 2 = 4; mean (4 + 5) / 2 = 4.5.
    assert responses.at[0, "anthropomorphism"] == 4.5


def test_responses_from_answers_refuses_inconsistent_input():
    answers = two_instrument_answers()
    with pytest.raises(
        ValueError, match=r"no item factors given for instrument\(s\) \['godspeed/1'\]"
    ):
        responses_from_answers(answers, {"rosas/1": ITEMS["rosas/1"]}, (1, 9))
    with pytest.raises(ValueError, match="no scale given for instrument 'godspeed/1'"):
        responses_from_answers(answers, ITEMS, {"rosas/1": (1, 9)})
    wrong_factor = answers.assign(factor=answers["factor"].replace("discomfort", "warmth"))
    with pytest.raises(ValueError, match="answers.factor disagrees"):
        responses_from_answers(wrong_factor, ITEMS, (1, 9))
    moved = answers.copy()
    moved.loc[0, "condition"] = "TDP"  # one answer of response 1 in another condition
    with pytest.raises(ValueError, match="carry different ids"):
        responses_from_answers(moved, ITEMS, (1, 9))
    with pytest.raises(ValueError, match="outside the scale"):
        responses_from_answers(answers, ITEMS, (1, 5))


# --- trials_with_metrics / trials_with_scores ---------------------------------------------------


def test_trials_with_metrics_keeps_inputs_and_order_and_adds_rcm_metrics_with_reasons():
    hh = trial_row(
        7,
        condition="HH",
        condition_kind="human",
        robot_duration_s=None,
        robot_path_length_m=None,
        collisions=None,
        v_max_mps=None,
        people=None,
        near_speed_samples_mps=None,
    )
    inputs = pd.DataFrame([hh, trial_row(3)], index=[10, 20]).assign(R_dec=-1.0)
    trials = trials_with_metrics(inputs, BASELINES)
    assert trials["trial_id"].tolist() == [7, 3]
    assert list(trials.columns[: len(TRIAL_INPUT_COLUMNS)]) == list(TRIAL_INPUT_COLUMNS)
    # Robot trial: the worked example of rcm.trial_metrics (60/80, 45/50, 12/12.5, 1, 1/4, 0.5).
    assert trials.loc[1, list(METRICS)].tolist() == pytest.approx([0.75, 0.9, 0.96, 1.0, 0.25, 0.5])
    assert trials.loc[1, "R_dec_missing"] is None  # the stale R_dec column was replaced
    # HH trial: only R_extra_h (45 / 50), the robot metrics missing with their reason.
    assert trials.at[0, "R_extra_h"] == pytest.approx(0.9)
    assert math.isnan(trials.at[0, "R_dist"]) and trials.at[0, "R_dist_missing"] == NO_ROBOT_REASON
    assert trials.at[0, "R_extra_h_missing"] is None
    assert trials.at[1, "min_distance_m"] == 0.15


def test_trials_with_scores_joins_the_response_of_the_trials_block():
    trials = pd.DataFrame(
        [trial_row(1), trial_row(2), trial_row(3, block_index=1, condition="HH")], index=[5, 6, 7]
    ).assign(warmth_norm=0.0)
    responses = responses_from_answers(two_instrument_answers(), ITEMS, (1, 9))
    joined = trials_with_scores(trials, responses, factors=["warmth", "discomfort"])
    assert list(joined.index) == [5, 6, 7]
    assert joined["warmth_norm"].tolist() == pytest.approx([0.8125, 0.8125, 0.25])
    assert joined["discomfort_norm"].tolist() == pytest.approx([0.125, 0.125, 1.0])

    # Default factors: every score column of the responses; a block without a response: NaN.
    lonely = trials_with_scores(pd.DataFrame([trial_row(4, block_index=4)]), responses)
    assert {"warmth_norm", "anthropomorphism_norm"} <= set(lonely.columns)
    assert np.isnan(lonely.at[0, "warmth_norm"])


def test_trials_with_scores_refuses_ambiguous_or_contradicting_blocks():
    responses = responses_from_answers(two_instrument_answers(), ITEMS, (1, 9))
    twice = pd.concat([responses, responses.iloc[[0]].assign(response_id=99)])
    with pytest.raises(ValueError, match="more than one response scoring the same factor"):
        trials_with_scores(pd.DataFrame([trial_row(1)]), twice)
    with pytest.raises(ValueError, match="is in condition 'TDP' but the response"):
        trials_with_scores(pd.DataFrame([trial_row(1, condition="TDP")]), responses)
    # A response outside any block joins nothing, and does not collide with anything.
    unplaced = responses.assign(block_index=[np.nan, 1.0, np.nan])
    joined = trials_with_scores(pd.DataFrame([trial_row(1)]), unplaced, factors=["warmth"])
    assert np.isnan(joined.at[0, "warmth_norm"])
