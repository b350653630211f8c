"""Plausibility flags (times the task allows, values the metrics can take) and the small-sample
caveats, on hand-made frames.

Every reference value is worked out by hand in the comment beside it, from the carton-task
template's waypoints (app/protocol_templates/carton-task.json, docs/protocol.md) or from the
numbers of the test itself.
"""

from __future__ import annotations

import math
import re

import numpy as np
import pandas as pd
import pytest

from analysis.html_report import html_tables, to_html
from analysis.latex import to_latex
from analysis.quality import (
    HUMAN_SPEED_MAX_MPS,
    implausible_baselines,
    implausible_robot_baselines,
    implausible_times,
    metrics_out_of_range,
    quality_flags,
    task_minimum_times,
)
from analysis.statistics import QUALITY_KINDS, alpha_note, data_quality, study_statistics
from analysis.synthetic import ROSAS_ITEM_FACTORS, synthetic_study

# The carton-task template (app/protocol_templates/carton-task.json).
CARTON_WAYPOINTS = {
    "coinciding": {
        "HS": (0.3, 0.3),
        "H1": (1.25, 0.8),
        "H2": (1.25, 3.2),
        "RS": (2.2, 3.7),
        "R1": (1.25, 3.2),
        "R2": (1.25, 0.8),
    },
    "perpendicular": {
        "HS": (0.3, 0.3),
        "H1": (1.25, 0.8),
        "H2": (1.25, 3.2),
        "RS": (2.2, 3.7),
        "R1": (0.45, 2.0),
        "R2": (2.05, 2.0),
    },
}


@pytest.fixture(scope="module")
def carton_minimum() -> pd.DataFrame:
    return task_minimum_times(CARTON_WAYPOINTS, cartons=3, robot_round_trips=4, v_max_mps=0.3)


# --- the shortest task times ------------------------------------------------------------------


def test_minimum_times_of_the_carton_task_template(carton_minimum):
    rows = carton_minimum.set_index("scenario")
    # Hand calculation: |H1 H2| = 3.2 - 0.8 = 2.4 m in both layouts; 3 cartons carried H2 -> H1
    # and 2 walks back H1 -> H2: 5 x 2.4 = 12.0 m; at 2.5 m/s: 12.0 / 2.5 = 4.8 s.
    for scenario in ("coinciding", "perpendicular"):
        assert rows.at[scenario, "human_route_m"] == pytest.approx(12.0)
        assert rows.at[scenario, "human_speed_max_mps"] == HUMAN_SPEED_MAX_MPS == 2.5
        assert rows.at[scenario, "human_min_s"] == pytest.approx(4.8)
    # coinciding: |R1 R2| = 2.4 m; 4 round trips = 8 legs: 19.2 m; at 0.3 m/s: 64.0 s.
    assert rows.at["coinciding", "robot_route_m"] == pytest.approx(19.2)
    assert rows.at["coinciding", "robot_min_s"] == pytest.approx(64.0)
    # perpendicular: |R1 R2| = 2.05 - 0.45 = 1.6 m; 8 legs: 12.8 m; 12.8 / 0.3 = 42.667 s.
    assert rows.at["perpendicular", "robot_route_m"] == pytest.approx(12.8)
    assert rows.at["perpendicular", "robot_min_s"] == pytest.approx(128 / 3)
    assert rows["robot_v_max_mps"].tolist() == [0.3, 0.3]


def test_minimum_times_use_euclidean_legs_and_the_counts_given():
    # Hand calculation: H1 (0, 0) -> H2 (3, 4) is a 3-4-5 triangle: 5 m; 2 cartons: 3 legs,
    # 15 m; at 2 m/s: 7.5 s. R1 (0, 0) -> R2 (0.6, 0.8): 1 m; 3 round trips: 6 m; at 0.5 m/s
    # 12 s. HS and RS are not part of the bound.
    points = {
        "HS": (9, 9),
        "H1": (0, 0),
        "H2": (3, 4),
        "RS": (9, 9),
        "R1": (0, 0),
        "R2": (0.6, 0.8),
    }
    row = task_minimum_times(
        {"s": points}, cartons=2, robot_round_trips=3, v_max_mps=0.5, human_speed_max_mps=2.0
    ).iloc[0]
    assert (row["human_route_m"], row["human_min_s"]) == pytest.approx((15.0, 7.5))
    assert (row["robot_route_m"], row["robot_min_s"]) == pytest.approx((6.0, 12.0))


def test_minimum_times_refuse_what_cannot_give_a_bound():
    with pytest.raises(ValueError, match=r"no waypoints \['R2'\]"):
        task_minimum_times(
            {"s": {"H1": (0, 0), "H2": (0, 1), "R1": (0, 0)}},
            cartons=1,
            robot_round_trips=1,
            v_max_mps=0.3,
        )
    with pytest.raises(ValueError, match="v_max_mps must be a positive number"):
        task_minimum_times(CARTON_WAYPOINTS, cartons=3, robot_round_trips=4, v_max_mps=0)
    with pytest.raises(ValueError, match="cartons must be at least 1"):
        task_minimum_times(CARTON_WAYPOINTS, cartons=0, robot_round_trips=4, v_max_mps=0.3)


# --- trial times ------------------------------------------------------------------------------


def test_trial_times_below_the_route_at_top_speed_are_flagged(carton_minimum):
    trials = pd.DataFrame(
        {
            "trial_id": [1, 2, 3, 4, 5, 6],
            "scenario": [
                "coinciding",
                "coinciding",
                "perpendicular",
                "perpendicular",
                "other",
                "coinciding",
            ],  # fmt: skip
            "human_time_s": [0.9, 4.8, 30.0, np.nan, 0.1, 31.0],
            "robot_duration_s": [70.0, 70.0, 42.0, 42.7, 1.0, np.nan],
        }
    )
    out = implausible_times(trials, carton_minimum).set_index("trial")
    # 0.9 s < 4.8 s (12.0 m at 2.5 m/s): the reason says what was recorded and what was expected.
    assert out.at[1, "flag"] == (
        "T^h_r 0.90 s is shorter than the task allows: 12.0 m at 2.5 m/s take at least 4.8 s"
    )
    assert pd.isna(out.at[2, "flag"])  # exactly the minimum is possible (strict <)
    # 42.0 s < 42.667 s (12.8 m at 0.3 m/s).
    assert out.at[3, "flag"] == (
        "robot time T^r_h 42.0 s is shorter than the task allows: 12.8 m of R1-R2 shuttles at "
        "v_max 0.3 m/s take at least 42.7 s"
    )
    assert pd.isna(out.at[4, "flag"])  # 42.7 s > 42.667 s; no human time: not checked
    assert pd.isna(out.at[5, "flag"])  # a scenario the protocol does not have: no bound
    assert pd.isna(out.at[6, "flag"])
    assert out.at[3, "robot_min_s"] == pytest.approx(128 / 3)
    assert math.isnan(out.at[5, "human_min_s"])


def test_both_times_of_one_trial_are_said_in_one_flag(carton_minimum):
    trials = pd.DataFrame(
        {"trial_id": [9], "scenario": ["coinciding"], "human_time_s": [2.0],
         "robot_duration_s": [10.0]}
    )  # fmt: skip
    reason = implausible_times(trials, carton_minimum).at[0, "flag"]
    assert reason.startswith("T^h_r 2.0 s is shorter")
    assert "; robot time T^r_h 10.0 s is shorter" in reason and "at least 64.0 s" in reason


# --- baselines --------------------------------------------------------------------------------


def test_a_human_baseline_is_flagged_once_per_visit_and_scenario(carton_minimum):
    # Every condition trial of a visit carries its scenario's T^h: five trials, two baselines.
    trials = pd.DataFrame(
        {
            "session_id": [7, 7, 7, 8, 8],
            "participant": ["P001", "P001", "P001", "P002", "P002"],
            "scenario": ["coinciding", "perpendicular", "coinciding", "coinciding", "coinciding"],
            "human_baseline_time_s": [0.9, 25.0, 0.9, 4.79, np.nan],
        }
    )
    out = implausible_baselines(trials, carton_minimum)
    assert out["baseline"].tolist() == ["7/coinciding", "7/perpendicular", "8/coinciding"]
    assert out["participant"].tolist() == ["P001", "P001", "P002"]
    # The 0.9 s baseline: 12.0 m at 2.5 m/s need 4.8 s.
    assert out.at[0, "flag"] == (
        "human-alone baseline T^h 0.90 s (coinciding) is shorter than the task allows: 12.0 m "
        "at 2.5 m/s take at least 4.8 s; R_extra_h of the visit's coinciding trials uses it"
    )
    assert pd.isna(out.at[1, "flag"])
    assert out.at[2, "flag"].startswith("human-alone baseline T^h 4.8 s")  # 4.79 < 4.8


def test_robot_alone_runs_below_the_shuttles_at_v_max_are_flagged(carton_minimum):
    runs = pd.DataFrame(
        {
            "condition": ["SNL", "SNL", "SNL", "MB", "MB"],
            "scenario": ["coinciding"] * 3 + ["perpendicular"] * 2,
            "duration_s": [80.0, 12.5, 3.0, 45.0, 50.0],
            "valid": [True, True, False, True, True],
        }
    )
    out = implausible_robot_baselines(runs, carton_minimum).set_index("baseline")
    # 12.5 s < 64.0 s; the 3.0 s run is marked invalid and so already set aside.
    assert out.at["SNL/coinciding", "flag"] == (
        "1 of 2 valid robot-alone runs of SNL in coinciding is shorter than the task allows "
        "(12.5 s): 19.2 m of R1-R2 shuttles at v_max 0.3 m/s take at least 64.0 s; T^r is "
        "their mean, so mark a wrong run invalid"
    )
    assert (out.at["SNL/coinciding", "n_runs"], out.at["SNL/coinciding", "n_short"]) == (2, 1)
    assert pd.isna(out.at["MB/perpendicular", "flag"])  # 45 s and 50 s > 42.667 s


# --- values out of range ----------------------------------------------------------------------


def test_metrics_outside_what_they_can_take_are_flagged():
    trials = pd.DataFrame(
        {
            "trial_id": [1, 2, 3, 4, 5],
            "R_succ": [1.0, 1.5, -0.1, 0.0, np.nan],
            "R_haza": [0.3, 0.3, 0.3, 1.0, np.nan],
            "R_dec": [0.5, 0.5, 1.2, 0.0, np.nan],
            "R_extra_h": [0.9, 6.3, 1.0, 2.0, np.nan],
            "R_dist": [0.97, 0.97, 0.0, 0.5, np.nan],
        }
    )
    out = metrics_out_of_range(trials).set_index("trial")
    assert pd.isna(out.at[1, "flag"])
    # The R_extra_h 6.3 (from a 0.9 s baseline) and a success ratio of 1.5.
    assert out.at[2, "flag"] == (
        "R_succ 1.5 is outside [0, 1]; R_extra_h 6.30 is above 2: the trial took less than "
        "half its baseline, so one of the two is wrong"
    )
    assert out.at[3, "flag"] == (
        "R_succ -0.1 is outside [0, 1]; R_dec 1.2 is outside [0, 1]; R_dist 0 is not positive"
    )
    assert out["n_out_of_range"].tolist() == [0, 2, 3, 0, 0]
    # The bounds themselves are possible: R_haza 1.0, R_dec 0, R_extra_h exactly 2.
    assert pd.isna(out.at[4, "flag"]) and pd.isna(out.at[5, "flag"])


# --- all checks together ----------------------------------------------------------------------


def test_quality_flags_run_the_time_checks_on_completed_trials_only(carton_minimum):
    trials = pd.DataFrame(
        {
            "trial_id": [1, 2],
            "condition": ["SNL", "SNL"],
            "status": ["completed", "aborted"],
            "scenario": ["coinciding", "coinciding"],
            "human_time_s": [0.9, 0.5],
            "robot_duration_s": [70.0, 3.0],
            "R_dist": [0.95, None],
        }
    )
    baselines = pd.DataFrame(
        {"session_id": [3], "participant": ["P001"], "scenario": ["coinciding"],
         "human_baseline_time_s": [0.9]}
    )  # fmt: skip
    flags = quality_flags(
        trials=trials,
        metrics=["R_dist"],
        minimum_times=carton_minimum,
        human_baselines=baselines,
    )
    pairs = list(zip(flags["kind"], flags["entity"], strict=True))
    # The aborted trial is flagged as aborted; its short times are no surprise.
    assert pairs == [
        ("aborted_trial", "2"),
        ("missing_robot_metrics", "2"),
        ("implausible_time", "1"),
        ("implausible_baseline", "3/coinciding"),
    ]
    # Without the protocol's minimum times no time is judged.
    assert "implausible_time" not in set(quality_flags(trials=trials, metrics=["R_dist"])["kind"])


def _study_with_planted_problems():
    study = synthetic_study(4, seed=5)
    trials = study.trials.copy()
    first = trials.index[(trials["condition"] == "SNL") & (trials["scenario"] == "coinciding")][0]
    session, participant = trials.at[first, "session_id"], trials.at[first, "participant"]
    visit = (trials["session_id"] == session) & (trials["scenario"] == "coinciding")
    trials.loc[visit, "human_baseline_time_s"] = 0.9  # the baseline
    trials.at[first, "robot_duration_s"] = 20.0  # < 64 s
    trials.at[first, "R_succ"] = 1.5
    return study, trials, first, session, participant


def test_the_statistics_document_lists_the_flags_with_their_participant_and_block():
    study, trials, first, session, participant = _study_with_planted_problems()
    minimum = task_minimum_times(CARTON_WAYPOINTS, cartons=3, robot_round_trips=4, v_max_mps=0.3)
    result = study_statistics(
        study.answers,
        study.responses,
        trials,
        study.participants,
        instrument_factors=study.instrument_factors,
        minimum_times=minimum,
        robot_baselines=study.robot_baselines,
    )
    quality = result["quality"]
    assert list(quality["counts"]) == list(QUALITY_KINDS)
    assert quality["counts"]["implausible_baseline"] == 1  # one visit and scenario
    assert quality["counts"]["implausible_time"] == 1
    assert quality["counts"]["metric_out_of_range"] == 1
    # The synthetic invalid robot-alone run (46 s, seed-independent) is set aside, not flagged.
    assert quality["counts"]["implausible_robot_baseline"] == 0
    by_kind = {f["kind"]: f for f in quality["flags"]}
    baseline = by_kind["implausible_baseline"]
    assert baseline["entity"] == f"{session}/coinciding"
    assert (baseline["participant"], baseline["condition"], baseline["block_index"]) == (
        participant,
        None,
        None,
    )
    assert (
        "T^h 0.90 s (coinciding)" in baseline["reason"] and "at least 4.8 s" in baseline["reason"]
    )
    timed = by_kind["implausible_time"]
    assert timed["entity"] == str(trials.at[first, "trial_id"])
    assert (timed["participant"], timed["condition"], timed["block_index"]) == (
        participant,
        "SNL",
        int(trials.at[first, "block_index"]),
    )
    assert "robot time T^r_h 20.0 s" in timed["reason"]
    assert [row["scenario"] for row in quality["minimum_times"]] == ["coinciding", "perpendicular"]
    # The same flags reach the report and the live page's table.
    table = html_tables(result)["quality"]
    assert "<th>Participant</th><th>Condition</th><th>Block</th><th>Id</th>" in table
    block = int(trials.at[first, "block_index"]) + 1  # the console counts blocks from 1
    assert f"<td>{participant}</td><td>SNL</td><td>{block}</td>" in table
    assert "coinciding: participant 12.0 m at 2.5 m/s = 4.8 s; robot 19.2 m" in table


def test_data_quality_without_the_protocol_still_checks_the_values():
    study, trials, *_ = _study_with_planted_problems()
    quality = data_quality(study.answers, study.responses, trials, ["HH"])
    assert quality["counts"]["metric_out_of_range"] == 1
    assert quality["counts"]["implausible_time"] == quality["counts"]["implausible_baseline"] == 0
    assert quality["minimum_times"] == []


# --- small samples ----------------------------------------------------------------------------


def test_alpha_notes_say_when_alpha_cannot_be_read():
    assert alpha_note(-5.8, 4, 6) == (
        "4 responses for 6 items: with fewer responses than items alpha is unstable (values far "
        "below 0 appear by chance); do not read it yet"
    )
    assert alpha_note(None, 1, 6) == "1 complete response: alpha needs 2"
    assert alpha_note(-8.0, 4, 2).startswith("negative alpha: the items covary negatively")
    assert alpha_note(0.0, 6, 6) is None and alpha_note(0.9, 6, 6) is None


def _answers(values: dict[int, list[float]], items: list[str]) -> pd.DataFrame:
    """Answers of the given responses (id -> one value per item) to RoSAS warmth items."""
    template = synthetic_study(4, seed=2).answers.iloc[0].to_dict()
    return pd.DataFrame(
        [
            {**template, "response_id": rid, "item": item, "factor": "warmth", "value": float(x)}
            for rid, row in values.items()
            for item, x in zip(items, row, strict=True)
        ]
    )


def _statistics_with(answers: pd.DataFrame) -> dict:
    study = synthetic_study(4, seed=2)
    return study_statistics(
        answers,
        study.responses,
        study.trials,
        study.participants,
        instrument_factors=study.instrument_factors,
    )


WARMTH = [item for item, factor in ROSAS_ITEM_FACTORS.items() if factor == "warmth"]


def test_an_alpha_from_fewer_responses_than_items_carries_the_caveat_everywhere():
    # Hand calculation, 3 responses x 4 items: item variances (ddof 1) 1, 1, 1, 3 (sum 6);
    # totals 5, 9, 13, variance 16; alpha = 4/3 * (1 - 6/16) = 0.8333. n = 3 < k = 4.
    answers = _answers({1: [1, 1, 1, 2], 2: [2, 3, 2, 2], 3: [3, 2, 3, 5]}, WARMTH[:4])
    result = _statistics_with(answers)
    warmth = next(r for r in result["reliability"]["alpha"] if r["factor"] == "warmth")
    assert warmth["alpha"] == pytest.approx(0.8333, abs=1e-4)
    assert (warmth["n_responses"], warmth["n_items"]) == (3, 4)
    assert warmth["note"].startswith("3 responses for 4 items")
    assert (
        "Cronbach's alpha of warmth (rosas/1): 3 responses for 4 items: with fewer responses "
        "than items alpha is unstable" in result["caveats"][0]
    )
    tables = html_tables(result)
    # The live page's short table marks it and says why beneath.
    assert "<td>Warmth</td><td>0.833 †</td>" in tables["alpha"]
    assert "† Warmth: 3 responses for 4 items" in tables["alpha"]
    assert "3 responses for 4 items" in tables["reliability"]  # the Note column
    report = to_html(result, title="pilot", protocol_sha256=None)
    header = report.split("</header>")[0]
    assert "Small samples." in header and "3 responses for 4 items" in header
    latex = to_latex(result)
    reliability = latex.split(r"\label{tab:reliability}")[0].rsplit(r"\begin{table}", 1)[1]
    assert r"3 responses for 4 items: with fewer responses than items alpha" in reliability
    # The 3 responses come from one participant: no participant bootstrap, so no CI ("--").
    assert warmth["ci_method"] == "none: participant bootstrap needs 3 participants (1)"
    assert re.search(r"Warmth & 0\.833\$\^\{\\dagger\}\$ & -- & 3 & 4", latex)


def test_a_negative_alpha_from_enough_responses_is_explained():
    # Hand calculation, 4 responses x 2 items: x1 = 1, 2, 3, 4 and x2 = 4, 3, 1, 2 both have
    # variance 5/3; totals 5, 5, 4, 6 have variance 2/3; alpha = 2 * (1 - (10/3) / (2/3)) = -8.
    result = _statistics_with(_answers({1: [1, 4], 2: [2, 3], 3: [3, 1], 4: [4, 2]}, WARMTH[:2]))
    warmth = next(r for r in result["reliability"]["alpha"] if r["factor"] == "warmth")
    assert warmth["alpha"] == pytest.approx(-8.0)
    assert warmth["note"].startswith("negative alpha")


def test_every_cell_of_tables_2_and_3_says_its_n_in_latex():
    result = _statistics_with(synthetic_study(4, seed=2).answers)
    latex = to_latex(result)
    descriptives = latex.split(r"\label{tab:descriptives}")[1].split(r"\end{table}")[0]
    warmth_snl = next(
        r for r in result["table_2"] if (r["metric"], r["condition"]) == ("warmth_norm", "SNL")
    )
    assert warmth_snl["n"] == 4
    assert f"Warmth & {warmth_snl['mean']:.2f} ({warmth_snl['sd']:.2f})$_{{n=4}}$" in descriptives
    correlations = latex.split(r"\label{tab:correlations}")[1].split(r"\end{table}")[0]
    pair = next(r for r in result["table_3"] if (r["x"], r["y"]) == ("R_dist", "warmth_norm"))
    cell = re.search(r"Warmth & [^\\]*", correlations).group(0).split(" & ")[3]
    assert cell.startswith(f"{pair['pearson_r']:.3f}") and cell.endswith(f"_{{n={pair['n']}}}$")
    table_1 = latex.split(r"\label{tab:anova}")[1].split(r"\end{table}")[0]
    assert r"$\eta^2$ & $n$ \\" in table_1
