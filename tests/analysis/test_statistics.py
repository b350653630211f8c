"""Tests for analysis.statistics: what goes into each table of the statistics document, and
its JSON safety.

The statistics themselves are tested in test_stats.py; here a few are recomputed with another
tool (statsmodels, scipy, pingouin: named at each assertion) to show the right data went in.
"""

from __future__ import annotations

import doctest
import json
import math

import numpy as np
import pingouin as pg
import pytest
import scipy.stats
from statsmodels.stats.anova import AnovaRM

import analysis.statistics
from analysis.html_report import to_html
from analysis.latex import to_latex
from analysis.power import required_sample_size
from analysis.rcm import METRICS
from analysis.statistics import MISSING_DATA_POLICY, study_statistics
from analysis.synthetic import ROSAS_ITEM_FACTORS, synthetic_study
from tests.analysis.factories import CONDITIONS, rows_by, statistics_of

FACTORS = ["warmth", "competence", "discomfort"]
NORM = [f"{f}_norm" for f in FACTORS]


def test_docstring_examples_run():
    result = doctest.testmod(analysis.statistics, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.attempted >= 3
    assert result.failed == 0


# --- composition -------------------------------------------------------------------------------


def test_every_section_is_there_with_the_papers_order(result):
    assert result["schema"] == "hcbench.statistics/1"
    assert result["conditions"] == CONDITIONS
    assert result["robot_conditions"] == CONDITIONS[:4] and result["human_conditions"] == ["HH"]
    assert result["factors"] == FACTORS and result["metrics"] == list(METRICS)
    assert result["missing_data"] == list(MISSING_DATA_POLICY)
    assert [r["metric"] for r in result["table_1"]] == [*FACTORS, *METRICS]
    assert [r["metric"] for r in result["rm_anova"]] == [*NORM, *METRICS]
    assert [r["group"] for r in result["friedman"]] == ["factor"] * 3 + ["metric"] * 6
    assert len(result["table_2"]) == (3 + 6) * 5
    assert len(result["table_3"]) == 6 * 3
    # 10 pairs per factor (5 conditions), 6 per metric (4 robot conditions).
    assert (
        len(result["posthoc"]["paired_t"]) == len(result["posthoc"]["wilcoxon"]) == 3 * 10 + 6 * 6
    )


def test_counts_say_what_was_analysed(result):
    assert result["n"] == {
        "participants": 20,
        "answers": 20 * 5 * 18,
        "responses": 100,
        "trials": 201,
        "trials_completed": 200,
        "trials_robot_completed": 160,
        "trials_excluded": {"aborted": 1},
    }
    assert result["sample"]["gender"] == {"man": 14, "woman": 6}
    assert result["sample"]["status"] == {"completed": 20}
    assert result["synthetic"] is True


def test_table_1_is_the_one_way_anova_of_participant_condition_means(result, study):
    table = rows_by(result["table_1"])
    # reference: scipy.stats.f_oneway on the raw warmth scores, one per participant x condition
    groups = [g["warmth"].to_numpy() for _, g in study.responses.groupby("condition")]
    assert table["warmth"]["F"] == pytest.approx(scipy.stats.f_oneway(*groups).statistic)
    assert (table["warmth"]["df_between"], table["warmth"]["df_within"]) == (4, 95)
    # Robot metrics: the two scenario trials averaged, over the 4 robot conditions (80 rows).
    completed = study.trials[
        (study.trials["status"] == "completed") & (study.trials["condition_kind"] == "robot")
    ]
    means = completed.groupby(["participant", "condition"])["R_dec"].mean().reset_index()
    ref = scipy.stats.f_oneway(*[g["R_dec"] for _, g in means.groupby("condition")])
    assert table["R_dec"]["F"] == pytest.approx(ref.statistic)
    assert table["R_dec"]["n"] == 80


def test_rm_anova_uses_the_normalised_factors_and_robot_trials(result, study):
    table = rows_by(result["rm_anova"])
    # reference: statsmodels AnovaRM on the responses (one per participant and condition)
    ref = AnovaRM(study.responses, "competence_norm", "participant", within=["condition"]).fit()
    assert table["competence_norm"]["F"] == pytest.approx(ref.anova_table["F Value"].iloc[0])
    assert table["competence_norm"]["n_subjects"] == 20
    # reference: statsmodels AnovaRM, trials averaged per participant and robot condition
    robot = study.trials[
        (study.trials["status"] == "completed") & (study.trials["condition_kind"] == "robot")
    ]
    ref = AnovaRM(robot, "R_haza", "participant", within=["condition"], aggregate_func="mean")
    assert table["R_haza"]["F"] == pytest.approx(ref.fit().anova_table["F Value"].iloc[0])
    assert table["R_haza"]["df1"] == 3


def test_table_2_describes_participants_per_condition_with_hh_only_for_r_extra_h(result, study):
    cells = {(r["metric"], r["condition"]): r for r in result["table_2"]}
    assert cells[("R_dec", "HH")]["n"] == 0 and cells[("R_dec", "HH")]["mean"] is None
    assert cells[("R_extra_h", "HH")]["n"] == 20
    warmth = study.responses.loc[study.responses["condition"] == "TDP", "warmth_norm"]
    assert cells[("warmth_norm", "TDP")]["mean"] == pytest.approx(warmth.mean())
    assert cells[("warmth_norm", "TDP")]["se"] == pytest.approx(warmth.std() / math.sqrt(20))


def test_table_3_correlates_the_blocks_of_completed_robot_trials(result, study):
    table = {(r["x"], r["y"]): r for r in result["table_3"]}
    robot = study.trials[
        (study.trials["status"] == "completed") & (study.trials["condition_kind"] == "robot")
    ]
    blocks = robot.groupby(["participant", "condition"], observed=True)[
        ["R_haza", "warmth_norm"]
    ].mean()
    row = table[("R_haza", "warmth_norm")]
    assert result["table_3_unit"] == row["unit"] == "block"
    assert row["n"] == len(blocks) == 80  # 20 participants x 4 robot conditions
    # HH's R_extra_h is not mixed in: the correlations are over robot blocks only.
    assert table[("R_extra_h", "discomfort_norm")]["n"] == 80
    # reference: numpy.corrcoef and pingouin.rm_corr on the same 80 blocks
    assert row["pearson_r"] == pytest.approx(
        np.corrcoef(blocks["R_haza"], blocks["warmth_norm"])[0, 1]
    )
    rm = pg.rm_corr(data=blocks.reset_index(), x="R_haza", y="warmth_norm", subject="participant")
    assert row["rm_r"] == pytest.approx(rm["r"].iat[0]) and row["rm_dof"] == rm["dof"].iat[0]


def test_reliability_per_factor_and_condition(result, study):
    alpha = rows_by(result["reliability"]["alpha"], "factor")
    wide = study.answers[study.answers["factor"] == "warmth"].pivot(
        index="response_id", columns="item", values="value"
    )
    # reference: pingouin.cronbach_alpha on the response x item matrix
    assert alpha["warmth"]["alpha"] == pytest.approx(pg.cronbach_alpha(wide)[0])
    assert alpha["warmth"]["instrument"] == "rosas/1" and alpha["warmth"]["n_responses"] == 100
    by_condition = result["reliability"]["alpha_by_condition"]
    assert [(r["factor"], r["condition"]) for r in by_condition[:5]] == [
        ("warmth", c) for c in CONDITIONS
    ]
    assert len(result["reliability"]["item_total"]) == len(ROSAS_ITEM_FACTORS)


def test_quality_flags_find_the_planted_problems(result, study):
    counts = result["quality"]["counts"]
    assert counts == {
        "straightlining": 0,
        "fast_response": 1,
        "aborted_trial": 1,
        "missing_robot_metrics": 1,
        # Checks of values (and, with the protocol's minimum times, of times): none planted.
        "metric_out_of_range": 0,
        "implausible_time": 0,
        "implausible_baseline": 0,
        "implausible_robot_baseline": 0,
    }
    aborted = study.trials.loc[study.trials["status"] == "aborted", "trial_id"].iat[0]
    flagged = {(f["kind"], f["entity"]) for f in result["quality"]["flags"]}
    assert ("aborted_trial", str(aborted)) in flagged
    assert ("missing_robot_metrics", str(aborted)) in flagged


def test_planning_uses_observed_effects_or_the_assumed_ones(result, study):
    plan = result["planning"]
    rows = rows_by(plan["rows"])
    warmth = rows_by(result["rm_anova"])["warmth_norm"]
    # reference: required_sample_size (pingouin.power_rm_anova) with the same inputs
    assert rows["warmth_norm"]["n_required"] == required_sample_size(
        warmth["np2"], n_conditions=5, epsilon=warmth["eps_gg"]
    )
    factor_needs = [rows[f]["n_required"] for f in NORM]
    assert plan["n_required_max"] == max(factor_needs)

    assumed = statistics_of(study, assumed_np2={"warmth": 0.06})["planning"]
    row = rows_by(assumed["rows"])["warmth_norm"]
    assert row["np2_source"] == "assumed" and row["np2"] == 0.06
    assert row["n_required"] == required_sample_size(0.06, n_conditions=5, epsilon=warmth["eps_gg"])
    assert assumed["n_required_max"] == row["n_required"] > plan["n_required_max"]
    with pytest.raises(ValueError, match="unknown factors or metrics"):
        statistics_of(study, assumed_np2={"happiness": 0.1})


def test_missing_data_is_complete_cases_per_metric(study):
    # Participant SYN-003 skipped the TDP questionnaire: only the factors lose them.
    responses = study.responses[
        ~((study.responses["participant"] == "SYN-003") & (study.responses["condition"] == "TDP"))
    ]
    answers = study.answers[study.answers["response_id"].isin(responses["response_id"])]
    result = study_statistics(
        answers,
        responses,
        study.trials,
        study.participants,
        instrument_factors=study.instrument_factors,
    )
    rm = rows_by(result["rm_anova"])
    assert rm["warmth_norm"]["n_subjects"] == 19 and rm["R_dist"]["n_subjects"] == 20
    cells = {(r["metric"], r["condition"]): r["n"] for r in result["table_2"]}
    assert cells[("warmth_norm", "TDP")] == 19 and cells[("warmth_norm", "SNL")] == 20


# --- JSON safety -------------------------------------------------------------------------------


def assert_plain_json(value, path="$"):
    if isinstance(value, dict):
        for key, item in value.items():
            assert isinstance(key, str), path
            assert_plain_json(item, f"{path}.{key}")
    elif isinstance(value, list):
        for i, item in enumerate(value):
            assert_plain_json(item, f"{path}[{i}]")
    else:
        assert value is None or type(value) in (str, int, float, bool), (path, type(value))
        if isinstance(value, float):
            assert math.isfinite(value), path


def test_output_is_plain_json_without_nan(result):
    assert_plain_json(result)
    assert json.loads(json.dumps(result, allow_nan=False)) == result


def test_degenerate_studies_give_notes_not_errors():
    tiny = synthetic_study(2, seed=1, n_aborted_trials=0, n_fast_responses=0)
    result = statistics_of(tiny)
    assert_plain_json(result)
    table_3 = rows_by(result["table_3"], "x")
    assert table_3["R_haza"]["note"] == "rm_corr needs at least 3 subjects (2)"
    # Nothing completed yet: every trial is running.
    running = tiny.trials.assign(status="running")
    result = study_statistics(
        tiny.answers,
        tiny.responses,
        running,
        tiny.participants,
        instrument_factors=tiny.instrument_factors,
    )
    assert_plain_json(result)
    assert result["n"]["trials_completed"] == 0
    assert all(r["n"] == 0 for r in result["table_3"])
    metric_rows = [r for r in result["rm_anova"] if r["group"] == "metric"]
    assert all(r["F"] is None and r["note"] for r in metric_rows)
    # Running trials have not gone wrong (yet): no aborted-trial or missing-metrics flags.
    assert result["quality"]["counts"]["aborted_trial"] == 0
    assert result["quality"]["counts"]["missing_robot_metrics"] == 0
    to_latex(result), to_html(result, title="empty", protocol_sha256=None)  # render anyway


def test_synthetic_flag_comes_from_the_frames_unless_given(study):
    plain = {name: frame.copy() for name, frame in study.frames().items()}
    for frame in plain.values():
        frame.attrs.clear()
    args = (plain["answers"], plain["responses"], plain["trials"], plain["participants"])
    assert (
        study_statistics(*args, instrument_factors=study.instrument_factors)["synthetic"] is False
    )
    assert statistics_of(study, synthetic=False)["synthetic"] is False


def test_condition_order_sets_the_order_and_may_list_a_planned_condition(study):
    order = ["HH", "MB", "CADRL", "TDP", "SNL", "ORCA"]
    result = statistics_of(study, condition_order=order)
    assert result["conditions"] == order and result["robot_conditions"] == order[1:5]
    cells = {(r["metric"], r["condition"]): r["n"] for r in result["table_2"]}
    assert cells[("warmth_norm", "ORCA")] == 0  # planned, not run yet: kept, with n = 0
    assert [r["condition"] for r in result["table_2"][:6]] == order
    with pytest.raises(ValueError, match=r"leaves out conditions in the data: \['SNL'\]"):
        statistics_of(study, condition_order=["HH", "MB", "CADRL", "TDP"])


def test_frames_are_checked_first(study):
    with pytest.raises(ValueError, match="trials is missing column"):
        study_statistics(
            study.answers,
            study.responses,
            study.trials.drop(columns="R_haza"),
            study.participants,
            instrument_factors=study.instrument_factors,
        )
