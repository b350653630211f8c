"""Table III at the unit the questionnaire measures: one row per block (participant x
condition), each robot metric averaged over the block's trials; trial level only on request.

Every reference is computed on a block frame built here by hand (plain loops, not the library's
aggregation) with scipy.stats (pearsonr, spearmanr) and pingouin 0.7 (corr, rm_corr).
"""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pingouin as pg
import pytest
import scipy.stats

from analysis.html_report import html_tables
from analysis.latex import to_latex
from analysis.stats import correlation_table
from analysis.synthetic import synthetic_study
from tests.analysis.factories import statistics_of

CONDITIONS = ["SNL", "TDP", "CADRL"]


def trial_frame(n_participants: int = 7, trials_per_block: int = 3, seed: int = 5) -> pd.DataFrame:
    """Trials of a within-subject study: the block's factor score repeated on each trial."""
    rng = np.random.default_rng(seed)
    rows = []
    for p in range(n_participants):
        person = rng.normal(0, 0.1)
        for c in CONDITIONS:
            warmth = 0.5 + person + rng.normal(0, 0.1)  # one questionnaire per block
            for t in range(trials_per_block):
                rows.append(
                    {
                        "participant": f"P{p}",
                        "condition": c,
                        "trial": t,
                        "warmth_norm": warmth,
                        "R_haza": 0.6 - 0.5 * warmth + rng.normal(0, 0.05),
                        "R_dist": 0.9 + 0.2 * warmth + person + rng.normal(0, 0.05),
                    }
                )
    df = pd.DataFrame(rows)
    df.loc[[1, 4], "R_haza"] = np.nan  # some trials without a metric: ignored in the mean
    # P2's TDP block has no R_dist at all: it drops out of R_dist's pairs only.
    df.loc[(df["participant"] == "P2") & (df["condition"] == "TDP"), "R_dist"] = np.nan
    return df


def hand_blocks(trials: pd.DataFrame, columns: list[str]) -> pd.DataFrame:
    """One row per participant x condition, each column the mean of its non-missing values."""
    rows = []
    for (participant, condition), block in trials.groupby(["participant", "condition"]):
        row = {"participant": participant, "condition": condition}
        for column in columns:
            values = [v for v in block[column] if not math.isnan(v)]
            row[column] = sum(values) / len(values) if values else math.nan
        rows.append(row)
    return pd.DataFrame(rows)


def test_block_unit_matches_scipy_and_pingouin_on_the_block_frame():
    trials = trial_frame()
    blocks = hand_blocks(trials, ["R_haza", "R_dist", "warmth_norm"])
    table = correlation_table(trials, ["R_haza", "R_dist"], ["warmth_norm"])
    assert list(table["unit"]) == ["block", "block"]
    for metric, n_blocks in (("R_haza", 21), ("R_dist", 20)):
        row = table.set_index("x").loc[metric]
        ref = blocks[["participant", metric, "warmth_norm"]].dropna()
        assert row["n"] == len(ref) == n_blocks  # 7 participants x 3 conditions (- 1 for R_dist)
        # reference: scipy.stats.pearsonr / spearmanr and pingouin.corr on the block frame
        pearson = scipy.stats.pearsonr(ref[metric], ref["warmth_norm"])
        spearman = scipy.stats.spearmanr(ref[metric], ref["warmth_norm"])
        pg_corr = pg.corr(ref[metric], ref["warmth_norm"])
        assert row["pearson_r"] == pytest.approx(pearson.statistic, rel=1e-12)
        assert row["pearson_r"] == pytest.approx(pg_corr["r"].iat[0], rel=1e-12)
        assert row["pearson_p"] == pytest.approx(pearson.pvalue, rel=1e-9)
        assert row["spearman_rho"] == pytest.approx(spearman.statistic, rel=1e-12)
        assert row["spearman_p"] == pytest.approx(spearman.pvalue, rel=1e-9)
        # reference: pingouin.rm_corr on the block frame (subject = participant)
        rm = pg.rm_corr(data=ref, x=metric, y="warmth_norm", subject="participant")
        assert row["rm_r"] == pytest.approx(rm["r"].iat[0], rel=1e-10)
        assert row["rm_p"] == pytest.approx(rm["pval"].iat[0], rel=1e-8)
        assert row["rm_dof"] == rm["dof"].iat[0] == n_blocks - 7 - 1


def test_trial_unit_is_an_explicit_option_and_labelled():
    trials = trial_frame()
    table = correlation_table(trials, ["R_haza"], ["warmth_norm"], unit="trial").iloc[0]
    ref = trials[["participant", "R_haza", "warmth_norm"]].dropna()
    assert table["unit"] == "trial"
    assert table["n"] == len(ref) == 7 * 3 * 3 - 2
    # reference: scipy.stats.pearsonr and pingouin.rm_corr on the trial rows as given
    assert table["pearson_r"] == pytest.approx(
        scipy.stats.pearsonr(ref["R_haza"], ref["warmth_norm"]).statistic, rel=1e-12
    )
    rm = pg.rm_corr(data=ref, x="R_haza", y="warmth_norm", subject="participant")
    assert table["rm_dof"] == rm["dof"].iat[0] == len(ref) - 7 - 1


def test_a_frame_already_at_block_level_is_unchanged_by_the_block_unit():
    blocks = hand_blocks(trial_frame(), ["R_haza", "R_dist", "warmth_norm"])
    by_block = correlation_table(blocks, ["R_haza", "R_dist"], ["warmth_norm"])
    as_given = correlation_table(blocks, ["R_haza", "R_dist"], ["warmth_norm"], unit="trial")
    columns = ["n", "pearson_r", "spearman_rho", "rm_r", "rm_dof"]
    pd.testing.assert_frame_equal(by_block[columns], as_given[columns])


def test_unknown_unit_and_block_unit_without_subject_are_refused():
    trials = trial_frame()
    with pytest.raises(ValueError, match="unit must be one of"):
        correlation_table(trials, ["R_haza"], ["warmth_norm"], unit="visit")
    with pytest.raises(ValueError, match='unit="block" needs the subject column'):
        correlation_table(trials, ["R_haza"], ["warmth_norm"], subject=None)
    # Trial level without a subject still works (rm_corr skipped), as before.
    row = correlation_table(trials, ["R_haza"], ["warmth_norm"], subject=None, unit="trial")
    assert row.iloc[0]["note"] == "rm_corr skipped: no subject column"


@pytest.fixture(scope="module")
def demo():
    # The demo study: 20 participants, 4 robot conditions x 2 scenarios (app/services/demo.py).
    return synthetic_study(20, seed=7)


def test_demo_table_3_counts_blocks_not_trials(demo):
    by_block = statistics_of(demo)
    by_trial = statistics_of(demo, table_3_unit="trial")
    assert by_block["table_3_unit"] == "block" and by_trial["table_3_unit"] == "trial"
    assert {r["unit"] for r in by_block["table_3"]} == {"block"}
    assert {r["unit"] for r in by_trial["table_3"]} == {"trial"}
    block = next(r for r in by_block["table_3"] if (r["x"], r["y"]) == ("R_haza", "warmth_norm"))
    trial = next(r for r in by_trial["table_3"] if (r["x"], r["y"]) == ("R_haza", "warmth_norm"))
    assert (trial["n"], trial["rm_dof"]) == (160, 139)  # 80 factor scores, each twice
    assert (block["n"], block["rm_dof"]) == (80, 59)  # 20 participants x 4 robot conditions

    robot = demo.trials[
        (demo.trials["status"] == "completed") & (demo.trials["condition_kind"] == "robot")
    ]
    blocks = hand_blocks(robot, ["R_haza", "warmth_norm"])
    # reference: scipy.stats.pearsonr and pingouin.rm_corr on the hand-built 80 blocks
    ref = scipy.stats.pearsonr(blocks["R_haza"], blocks["warmth_norm"])
    assert block["pearson_r"] == pytest.approx(ref.statistic, rel=1e-12)
    assert block["pearson_p"] == pytest.approx(ref.pvalue, rel=1e-9)
    rm = pg.rm_corr(data=blocks, x="R_haza", y="warmth_norm", subject="participant")
    assert block["rm_r"] == pytest.approx(rm["r"].iat[0], rel=1e-10)
    assert block["rm_p"] == pytest.approx(rm["pval"].iat[0], rel=1e-8)
    # reference: the same on the 160 trial rows as given
    ref = scipy.stats.pearsonr(robot["R_haza"], robot["warmth_norm"])
    assert trial["pearson_p"] == pytest.approx(ref.pvalue, rel=1e-9)


def test_html_and_latex_say_the_unit_and_n(demo):
    for unit, word in (("block", "blocks"), ("trial", "trials")):
        result = statistics_of(demo, table_3_unit=unit)
        fragment = html_tables(result)["table-3"]
        assert f'data-unit="{unit}"' in fragment
        assert "<th>Unit</th>" in fragment and f"<td>{unit}</td>" in fragment
        latex = to_latex(result)
        correlations = latex.split(r"\label{tab:correlations}")[0].rsplit(r"\caption{", 1)[1]
        assert f"$n$, the {word} with both values" in correlations
    assert "participant" in html_tables(statistics_of(demo))["table-3"]
