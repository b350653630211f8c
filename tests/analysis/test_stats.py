"""Tests for analysis.stats.

Reference values come from other tools (scipy, statsmodels) run on the same frame, from
numbers printed in pingouin 0.7.0's own docstrings, or from hand computations written out in a
comment. Each assertion names its source.
"""

from __future__ import annotations

import doctest
import math

import numpy as np
import pandas as pd
import pingouin as pg
import pytest
import scipy.stats
from statsmodels.stats.anova import AnovaRM

import analysis.stats
from analysis.stats import (
    aggregate_repeats,
    anova_table,
    correlation_table,
    demographics,
    descriptives,
    friedman_table,
    posthoc_table,
    rm_anova_table,
)
from tests.analysis.factories import CONDITIONS, long_study_frame

ROBOT = ["SNL", "TDP", "CADRL", "MB"]


def test_docstring_examples_run():
    # The examples in the docstrings are part of the documentation: keep them runnable.
    result = doctest.testmod(analysis.stats, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 10
    assert result.failed == 0


# --- aggregate_repeats -------------------------------------------------------------------------


def test_aggregate_repeats_averages_cells_and_skips_missing_values():
    df = pd.DataFrame(
        {
            "participant": [1, 1, 1, 1],
            "condition": ["SNL", "SNL", "SNL", "TDP"],
            "x": [1.0, 3.0, np.nan, 5.0],
        }
    )
    out = aggregate_repeats(df, ["x"])
    # by hand: SNL mean of the non-missing 1 and 3 = 2.
    assert out["x"].tolist() == [2.0, 5.0]
    assert len(out) == 2


# --- Table I: one-way ANOVA -------------------------------------------------------------------


def test_anova_table_by_hand():
    df = pd.DataFrame({"condition": list("AAABBBCCC"), "y": [1, 2, 3, 4, 5, 6, 7, 8, 9]})
    row = anova_table(df, ["y"]).iloc[0]
    # By hand: grand mean 5, group means 2, 5, 8 (n = 3 each).
    # SS_between = 3 * ((2-5)^2 + (5-5)^2 + (8-5)^2) = 54
    # SS_within  = 3 groups * ((-1)^2 + 0^2 + 1^2) = 6
    # F = (54 / 2) / (6 / 6) = 27, eta2 = 54 / 60 = 0.9
    assert row["sum_sq"] == pytest.approx(54.0)
    assert row["df_between"] == 2
    assert row["df_within"] == 6
    assert row["F"] == pytest.approx(27.0)
    assert row["eta2"] == pytest.approx(0.9)
    assert row["p"] == pytest.approx(scipy.stats.f.sf(27.0, 2, 6))
    assert row["n"] == 9
    assert pd.isna(row["note"])


def test_anova_table_matches_scipy_f_oneway_with_missing_values():
    df = long_study_frame(n_participants=10)
    df.loc[[0, 7, 13], "warmth"] = np.nan
    table = anova_table(df, ["warmth", "R_haza"]).set_index("metric")

    for metric, groups in [("warmth", CONDITIONS), ("R_haza", ROBOT)]:
        samples = [df.loc[df["condition"] == c, metric].dropna() for c in groups]
        ref = scipy.stats.f_oneway(*samples)  # reference: scipy.stats.f_oneway
        n = sum(len(s) for s in samples)
        assert table.at[metric, "F"] == pytest.approx(ref.statistic, rel=1e-10)
        assert table.at[metric, "p"] == pytest.approx(ref.pvalue, rel=1e-8)
        assert table.at[metric, "n"] == n
        assert table.at[metric, "df_between"] == len(groups) - 1
        assert table.at[metric, "df_within"] == n - len(groups)
    # 50 rows, 3 warmth values removed; HH has no R_haza (10 rows).
    assert table.at["warmth", "n"] == 47
    assert table.at["R_haza", "n"] == 40


def test_anova_table_ignores_unused_categories():
    df = pd.DataFrame(
        {
            "condition": pd.Categorical(list("AABB"), categories=["A", "B", "HH"]),
            "y": [1.0, 2.0, 4.0, 6.0],
        }
    )
    row = anova_table(df, ["y"]).iloc[0]
    assert row["df_between"] == 1  # the unused HH level is not a group
    assert row["F"] == pytest.approx(scipy.stats.f_oneway([1.0, 2.0], [4.0, 6.0]).statistic)


def test_anova_table_degenerate_metrics_give_nan_rows():
    df = pd.DataFrame({"condition": list("AABB"), "one": [1.0, 1, np.nan, np.nan], "flat": 3.0})
    table = anova_table(df, ["one", "flat"]).set_index("metric")
    assert math.isnan(table.at["one", "F"])
    assert "fewer than 2 groups" in table.at["one", "note"]
    assert math.isnan(table.at["flat", "F"])
    assert table.at["flat", "note"] == "zero within-group variance"


# --- repeated-measures ANOVA ------------------------------------------------------------------


def test_rm_anova_matches_statsmodels_anovarm():
    df = long_study_frame(n_participants=8)
    table = rm_anova_table(df, ["warmth", "R_haza"]).set_index("metric")
    for metric in ["warmth", "R_haza"]:
        sub = df.dropna(subset=[metric]).copy()
        sub["condition"] = sub["condition"].astype(str)
        # reference: statsmodels AnovaRM on the same rows
        ref = AnovaRM(sub, metric, "participant", within=["condition"]).fit().anova_table
        assert table.at[metric, "F"] == pytest.approx(ref["F Value"].iloc[0], rel=1e-10)
        assert table.at[metric, "df1"] == ref["Num DF"].iloc[0]
        assert table.at[metric, "df2"] == ref["Den DF"].iloc[0]
        assert table.at[metric, "p"] == pytest.approx(ref["Pr > F"].iloc[0], rel=1e-8)
        assert table.at[metric, "n_subjects"] == 8
    # HH has no robot metrics: R_haza is analysed over the 4 robot conditions.
    assert table.at["warmth", "df1"] == 4
    assert table.at["R_haza", "df1"] == 3


def test_rm_anova_averages_repeated_rows_like_statsmodels_aggregate_mean():
    df = long_study_frame(n_participants=6, trials_per_block=2, seed=3)
    row = rm_anova_table(df, ["competence"]).iloc[0]
    ref = (
        AnovaRM(
            df.assign(condition=df["condition"].astype(str)),
            "competence",
            "participant",
            within=["condition"],
            aggregate_func="mean",
        )
        .fit()
        .anova_table
    )  # reference: statsmodels AnovaRM(aggregate_func="mean")
    assert row["F"] == pytest.approx(ref["F Value"].iloc[0], rel=1e-10)
    assert row["p"] == pytest.approx(ref["Pr > F"].iloc[0], rel=1e-8)
    assert row["n_subjects"] == 6


def test_rm_anova_pingouin_documented_long_example():
    # reference: pingouin 0.7.0 rm_anova docstring, example 2 (pg.read_dataset("rm_anova")):
    # Disgustingness SS 27.485, DF 1 / 92, F 12.044, p_unc 0.001, np2 0.116 and, with
    # detailed=False, F 12.043878, p_unc 0.000793. Each subject has two rows per level
    # (Frighteningness), which the example averages, as we do.
    df = pg.read_dataset("rm_anova")
    row = rm_anova_table(df, ["DesireToKill"], within="Disgustingness", subject="Subject").iloc[0]
    assert row["F"] == pytest.approx(12.043878, abs=1e-6)
    assert row["p"] == pytest.approx(0.000793, abs=1e-6)
    assert (row["df1"], row["df2"]) == (1, 92)
    assert row["np2"] == pytest.approx(0.116, abs=5e-4)
    assert row["n_subjects"] == 93  # df2 = n - 1 for two levels
    # Two levels: sphericity holds trivially, no correction.
    assert row["eps_gg"] == 1.0
    assert row["p_gg"] == row["p"]
    assert row["sphericity"]
    assert math.isnan(row["W_mauchly"])


def test_rm_anova_pingouin_documented_wide_example_complete_cases():
    # reference: pingouin 0.7.0 rm_anova docstring, example 1 (pg.read_dataset("rm_anova_wide")):
    # ddof1 3, ddof2 24, F 5.200652, p_unc 0.006557, eps 0.694329. The data has 12 subjects,
    # 3 of them with a missing time point: complete cases leave 9 (24 = 8 * 3).
    wide = pg.read_dataset("rm_anova_wide")
    long = wide.reset_index().melt(id_vars="index", var_name="time", value_name="score")
    row = rm_anova_table(long, ["score"], within="time", subject="index").iloc[0]
    assert row["F"] == pytest.approx(5.200652, abs=1e-6)
    assert row["p"] == pytest.approx(0.006557, abs=1e-6)
    assert (row["df1"], row["df2"]) == (3, 24)
    assert row["eps_gg"] == pytest.approx(0.694329, abs=1e-6)
    assert row["n_subjects"] == 9
    # Greenhouse-Geisser: the same F on eps-scaled degrees of freedom.
    eps = row["eps_gg"]
    assert row["p_gg"] == pytest.approx(scipy.stats.f.sf(row["F"], 3 * eps, 24 * eps))
    assert row["p_gg"] > row["p"]


def test_rm_anova_mauchly_matches_pingouin_sphericity_docstring():
    # reference: pingouin 0.7.0 sphericity docstring: W 0.21, p 0.096, sphericity True;
    # epsilon docstring: GG epsilon 0.56, for this 5-subject, 3-condition table.
    wide = pd.DataFrame(
        {
            "A": [2.2, 3.1, 4.3, 4.1, 7.2],
            "B": [1.1, 2.5, 4.1, 5.2, 6.4],
            "C": [8.2, 4.5, 3.4, 6.2, 7.2],
        }
    )
    long = wide.reset_index().melt(id_vars="index", var_name="condition", value_name="y")
    row = rm_anova_table(long, ["y"], subject="index").iloc[0]
    assert row["W_mauchly"] == pytest.approx(0.21, abs=5e-3)
    assert row["p_mauchly"] == pytest.approx(0.096, abs=5e-4)
    assert row["sphericity"]
    assert row["eps_gg"] == pytest.approx(0.56, abs=5e-3)


def test_rm_anova_complete_cases_are_per_metric():
    df = long_study_frame(n_participants=8)
    # P01 loses one warmth rating; their R_haza stays complete.
    df.loc[(df["participant"] == "P01") & (df["condition"] == "TDP"), "warmth"] = np.nan
    table = rm_anova_table(df, ["warmth", "R_haza"]).set_index("metric")
    assert table.at["warmth", "n_subjects"] == 7
    assert table.at["R_haza", "n_subjects"] == 8

    # reference: statsmodels AnovaRM on warmth without P01
    ref_df = df[df["participant"] != "P01"].assign(condition=lambda d: d["condition"].astype(str))
    ref = AnovaRM(ref_df, "warmth", "participant", within=["condition"]).fit().anova_table
    assert table.at["warmth", "F"] == pytest.approx(ref["F Value"].iloc[0], rel=1e-10)
    assert table.at["warmth", "df2"] == 4 * 6


def test_rm_anova_degenerate_input_gives_nan_row_with_note():
    df = long_study_frame(n_participants=1)
    row = rm_anova_table(df, ["warmth"]).iloc[0]
    assert math.isnan(row["F"])
    assert "fewer than 2 subjects" in row["note"]
    assert row["n_subjects"] == 1

    flat = long_study_frame(n_participants=4).assign(warmth=0.5)
    assert rm_anova_table(flat, ["warmth"]).at[0, "note"] == "zero residual variance"


# --- Friedman ---------------------------------------------------------------------------------


def test_friedman_matches_scipy_with_ties_and_missing_subject():
    df = long_study_frame(n_participants=9, seed=5)
    df["rating"] = np.round(df["warmth"] * 4)  # coarse ratings: many ties
    df.loc[3, "rating"] = np.nan  # drops that participant (complete cases)
    row = friedman_table(df, ["rating"]).iloc[0]

    wide = df.pivot_table(index="participant", columns="condition", values="rating", observed=True)
    wide = wide.dropna()
    # reference: scipy.stats.friedmanchisquare (tie-corrected) on the complete cases
    ref = scipy.stats.friedmanchisquare(*wide.to_numpy().T)
    assert row["Q"] == pytest.approx(ref.statistic, rel=1e-10)
    assert row["p"] == pytest.approx(ref.pvalue, rel=1e-8)
    assert row["df"] == 4
    assert row["n_subjects"] == 8


def test_kendalls_w_by_hand():
    # Ranks within subject (SNL, TDP, CADRL): s1 (2, 1, 3), s2 (2, 1, 3), s3 (1, 2, 3).
    # Rank sums R = (5, 4, 9); mean rank sum n(k+1)/2 = 6; S = 1 + 4 + 9 = 14.
    # W = 12 S / (n^2 (k^3 - k)) = 168 / (9 * 24) = 0.7778; Q = n (k - 1) W = 4.6667.
    df = pd.DataFrame(
        {
            "participant": [1, 1, 1, 2, 2, 2, 3, 3, 3],
            "condition": ["SNL", "TDP", "CADRL"] * 3,
            "d": [0.3, 0.2, 0.8, 0.4, 0.3, 0.6, 0.2, 0.4, 0.9],
        }
    )
    row = friedman_table(df, ["d"]).iloc[0]
    assert row["W"] == pytest.approx(168 / 216)
    assert row["Q"] == pytest.approx(3 * 2 * 168 / 216)
    assert row["p"] == pytest.approx(math.exp(-row["Q"] / 2))  # chi2 sf with 2 df


def test_friedman_all_ties_gives_nan_not_exception():
    df = long_study_frame(n_participants=4).assign(warmth=1.0)
    row = friedman_table(df, ["warmth"]).iloc[0]
    assert math.isnan(row["W"])
    assert "same value" in row["note"]


# --- post-hoc tests ---------------------------------------------------------------------------


def holm(pvalues: list[float]) -> list[float]:
    """Holm step-down adjustment written out independently of pingouin."""
    m = len(pvalues)
    order = np.argsort(pvalues)
    adjusted = np.empty(m)
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * pvalues[i]))
        adjusted[i] = running
    return adjusted.tolist()


def test_posthoc_holm_matches_manual_correction_of_scipy_ttest_rel():
    df = long_study_frame(n_participants=8, seed=2)
    res = posthoc_table(df, ["warmth"])
    wide = df.pivot_table(index="participant", columns="condition", values="warmth", observed=True)
    pairs = list(zip(res["A"], res["B"], strict=True))
    # Categorical order of the condition column, all 10 pairs.
    assert pairs[:4] == [("SNL", "TDP"), ("SNL", "CADRL"), ("SNL", "MB"), ("SNL", "HH")]
    assert len(pairs) == 10

    # reference: scipy.stats.ttest_rel, then Holm by hand
    refs = [scipy.stats.ttest_rel(wide[a], wide[b]) for a, b in pairs]
    assert res["statistic"].tolist() == pytest.approx([r.statistic for r in refs], rel=1e-10)
    assert res["p_unc"].tolist() == pytest.approx([r.pvalue for r in refs], rel=1e-8)
    assert res["p_adj"].tolist() == pytest.approx(holm([r.pvalue for r in refs]), rel=1e-8)
    assert (res["n"] == 8).all()
    assert (res["effect_size_type"] == "hedges").all()
    # reference: pingouin.compute_effsize (paired Hedges g) for one pair
    g = pg.compute_effsize(wide["SNL"], wide["CADRL"], paired=True, eftype="hedges")
    assert res.loc[1, "effect_size"] == pytest.approx(g)


def test_posthoc_wilcoxon_matches_scipy_and_hand_rank_biserial():
    df = pd.DataFrame(
        {
            "participant": list(range(8)) * 2,
            "condition": ["SNL"] * 8 + ["TDP"] * 8,
            "y": [1, 2, 3.5, 4.2, 5, 6.1, 7, 8.3, 0.5, 2.5, 3, 3, 4, 5, 8, 6],
        }
    )
    row = posthoc_table(df, ["y"], parametric=False).iloc[0]
    ref = scipy.stats.wilcoxon(df["y"][:8], df["y"][8:])  # reference: scipy.stats.wilcoxon
    assert row["statistic"] == pytest.approx(ref.statistic)
    assert row["p_unc"] == pytest.approx(ref.pvalue)
    # One pair: Holm leaves the p-value unchanged.
    assert row["p_adj"] == row["p_unc"]
    # By hand: d = SNL - TDP = (0.5, -0.5, 0.5, 1.2, 1, 1.1, -1, 2.3); |d| ranks: the three
    # 0.5s share rank 2, then 1 and -1 share 4.5, 1.1 → 6, 1.2 → 7, 2.3 → 8.
    # R- = 2 + 4.5 = 6.5, R+ = 36 - 6.5 = 29.5, r = (29.5 - 6.5) / 36 = 0.6389.
    assert row["effect_size"] == pytest.approx(23 / 36)
    assert row["effect_size_type"] == "rank_biserial"
    assert row["statistic"] == 6.5


def test_posthoc_wilcoxon_matches_pingouin_pairwise_tests_on_five_conditions():
    # reference: pingouin 0.7.0 pairwise_tests(parametric=False, padjust="holm") for W and p,
    # pingouin.wilcoxon for the rank-biserial correlation, on the same wide data
    df = long_study_frame(n_participants=12, seed=5)
    res = posthoc_table(df, ["warmth"], parametric=False)
    ref = pg.pairwise_tests(
        data=df,
        dv="warmth",
        within="condition",
        subject="participant",
        parametric=False,
        padjust="holm",
    )
    assert list(zip(res["A"], res["B"], strict=True)) == list(zip(ref["A"], ref["B"], strict=True))
    assert res["statistic"].tolist() == pytest.approx(ref["W_val"].tolist())
    assert res["p_unc"].tolist() == pytest.approx(ref["p_unc"].tolist(), rel=1e-10)
    assert res["p_adj"].tolist() == pytest.approx(ref["p_corr"].tolist(), rel=1e-10)
    wide = df.pivot_table(index="participant", columns="condition", values="warmth", observed=True)
    rbc = [
        float(pg.wilcoxon(wide[a], wide[b])["RBC"].iat[0])
        for a, b in zip(ref["A"], ref["B"], strict=True)
    ]
    assert res["effect_size"].tolist() == pytest.approx(rbc)


@pytest.mark.parametrize(
    ("n", "kind"),
    [
        *((n, kind) for n in (6, 10, 14, 30, 50, 51, 120) for kind in ("continuous", "ties")),
        *((n, "ties_and_zeros") for n in (10, 13, 14, 51)),
    ],
)
def test_wilcoxon_signed_rank_matches_scipy_on_every_method_path(n, kind):
    # reference: scipy.stats.wilcoxon(correction=True), whose method="auto" is exact (n <= 50,
    # no ties or zeros), a permutation test (n <= 13 with ties or zeros) or the normal
    # approximation; the sample sizes and data kinds visit each path and its borders
    from analysis.stats import _wilcoxon_signed_rank

    rng = np.random.default_rng(n)
    for _ in range(1 if n >= 13 else 3):  # scipy's permutation test takes ~1 s at n = 13
        diff = rng.normal(0.3, 1, size=n)
        if kind != "continuous":
            diff = np.round(diff * 2) / 2
            if kind == "ties":
                diff[diff == 0] = 0.25
        statistic, p = _wilcoxon_signed_rank(diff)
        ref = scipy.stats.wilcoxon(diff, correction=True)
        assert statistic == pytest.approx(ref.statistic)
        assert p == pytest.approx(ref.pvalue, rel=1e-9, abs=1e-15)


def test_posthoc_uses_complete_cases_and_skips_uncomputable_metrics():
    df = long_study_frame(n_participants=6)
    df.loc[(df["participant"] == "P02") & (df["condition"] == "MB"), "R_dist"] = np.nan
    df["empty"] = np.nan
    res = posthoc_table(df, ["R_dist", "empty"])
    assert set(res["metric"]) == {"R_dist"}
    assert len(res) == 6  # 4 robot conditions → 6 pairs; HH has no R_dist
    assert (res["n"] == 5).all()


def test_posthoc_degenerate_pairs_give_nan_and_a_note_not_an_exception():
    df = pd.DataFrame(
        {
            "participant": [1, 1, 1, 2, 2, 2, 3, 3, 3],
            "condition": ["A", "B", "C"] * 3,
            "y": [1.0, 1, 2, 2, 2, 3, 3, 3, 5],  # A == B for everyone
        }
    )
    res = posthoc_table(df, ["y"]).set_index(["A", "B"])
    assert math.isnan(res.at[("A", "B"), "statistic"])
    assert res.at[("A", "B"), "note"] == "no difference: A equals B for every subject"
    # The other pairs are still tested; Holm runs over the two defined p-values.
    ref = scipy.stats.ttest_rel([1.0, 2, 3], [2.0, 3, 5])  # reference: scipy.stats.ttest_rel
    assert res.at[("A", "C"), "p_unc"] == pytest.approx(ref.pvalue)
    assert res.at[("A", "C"), "p_adj"] == pytest.approx(holm([ref.pvalue, ref.pvalue])[0])
    assert pd.isna(res.at[("A", "C"), "note"])


# --- Table II: descriptives -------------------------------------------------------------------


def test_descriptives_by_hand_with_nan_and_unused_category():
    df = pd.DataFrame(
        {
            "condition": pd.Categorical(
                ["SNL", "SNL", "SNL", "TDP", "TDP"], categories=["SNL", "TDP", "CADRL"]
            ),
            "warmth": [0.2, 0.4, np.nan, 0.5, 0.9],
        }
    )
    out = descriptives(df, ["warmth"]).set_index("condition")
    # By hand, SNL: values 0.2, 0.4 → mean 0.3, sd sqrt(((-.1)^2 + .1^2) / 1) = 0.141421,
    # se = sd / sqrt(2) = 0.1. TDP: mean 0.7, sd 0.282843, se 0.2.
    assert out.at["SNL", "mean"] == pytest.approx(0.3)
    assert out.at["SNL", "sd"] == pytest.approx(math.sqrt(0.02))
    assert out.at["SNL", "se"] == pytest.approx(0.1)
    assert out.at["SNL", "n"] == 2
    assert out.at["TDP", "se"] == pytest.approx(0.2)
    # Unused category kept, with n = 0 and NaN statistics, in category order.
    assert list(out.index) == ["SNL", "TDP", "CADRL"]
    assert out.at["CADRL", "n"] == 0
    assert out.loc["CADRL", ["mean", "sd", "se"]].isna().all()


def test_descriptives_subject_means_count_subjects_not_trials():
    df = long_study_frame(n_participants=5, trials_per_block=2)
    per_trial = descriptives(df, ["warmth"]).set_index("condition")
    per_subject = descriptives(df, ["warmth"], subject="participant").set_index("condition")
    assert per_trial.at["SNL", "n"] == 10
    assert per_subject.at["SNL", "n"] == 5
    # The mean of equal-sized subject means equals the trial mean; the SE does not.
    assert per_subject.at["SNL", "mean"] == pytest.approx(per_trial.at["SNL", "mean"])
    means = df[df["condition"] == "SNL"].groupby("participant")["warmth"].mean()
    assert per_subject.at["SNL", "se"] == pytest.approx(means.std(ddof=1) / math.sqrt(5))
    assert list(per_subject.index) == CONDITIONS


# --- Table III: correlations ------------------------------------------------------------------


def test_correlations_match_scipy_with_pairwise_deletion():
    df = long_study_frame(n_participants=8)
    df.loc[[1, 2], "warmth"] = np.nan
    table = correlation_table(df, ["R_haza", "R_dist"], ["warmth", "competence"])
    assert list(zip(table["x"], table["y"], strict=True)) == [
        ("R_haza", "warmth"),
        ("R_haza", "competence"),
        ("R_dist", "warmth"),
        ("R_dist", "competence"),
    ]
    row = table.iloc[0]
    both = df[["R_haza", "warmth"]].dropna()
    assert row["n"] == len(both) == 30  # 32 robot trials, 2 without warmth
    # reference: scipy.stats.pearsonr / spearmanr on the complete pairs
    ref_p = scipy.stats.pearsonr(both["R_haza"], both["warmth"])
    ref_s = scipy.stats.spearmanr(both["R_haza"], both["warmth"])
    assert row["pearson_r"] == pytest.approx(ref_p.statistic)
    assert row["pearson_p"] == pytest.approx(ref_p.pvalue)
    assert row["spearman_rho"] == pytest.approx(ref_s.statistic)
    assert row["spearman_p"] == pytest.approx(ref_s.pvalue)
    assert row["rm_dof"] == 30 - 8 - 1


def test_rm_corr_matches_pingouin_documented_example():
    # reference: pingouin 0.7.0 rm_corr docstring (pg.read_dataset("rm_corr")):
    # r -0.50677, dof 38, pval 0.000847
    df = pg.read_dataset("rm_corr")
    row = correlation_table(df, ["pH"], ["PacO2"], subject="Subject", unit="trial").iloc[0]
    assert row["rm_r"] == pytest.approx(-0.50677, abs=1e-5)
    assert row["rm_dof"] == 38
    assert row["rm_p"] == pytest.approx(0.000847, abs=1e-6)
    assert pd.isna(row["note"])


def test_rm_corr_closed_form_matches_pingouin_ancova_with_unbalanced_subjects():
    # reference: pingouin 0.7.0 rm_corr (statsmodels ANCOVA) on the same frame; subjects have
    # 1 to 5 observations, the single-observation subject still costs a degree of freedom
    rng = np.random.default_rng(11)
    sizes = [1, 2, 3, 4, 5, 5, 3]
    subject = np.repeat(np.arange(len(sizes)), sizes)
    x = rng.normal(size=subject.size) + subject * 0.5
    df = pd.DataFrame({"participant": subject, "x": x, "y": 0.4 * x + rng.normal(size=x.size)})
    row = correlation_table(df, ["x"], ["y"], unit="trial").iloc[0]
    ref = pg.rm_corr(data=df, x="x", y="y", subject="participant")
    assert row["rm_r"] == pytest.approx(ref["r"].iat[0], rel=1e-10)
    assert row["rm_p"] == pytest.approx(ref["pval"].iat[0], rel=1e-8)
    assert row["rm_dof"] == ref["dof"].iat[0] == sum(sizes) - len(sizes) - 1


def test_degenerate_correlations_yield_nan_and_a_note():
    df = pd.DataFrame(
        {
            "participant": [1, 1, 2, 2, 3, 3],
            "flat": [1.0] * 6,
            "x": [0.1, 0.5, 0.2, 0.6, 0.3, 0.4],
            "y": [0.7, 0.4, 0.6, 0.2, 0.5, 0.5],
            "sparse": [0.1, np.nan, np.nan, np.nan, np.nan, 0.3],
        }
    )
    table = correlation_table(df, ["flat", "sparse", "x"], ["y"], unit="trial").set_index("x")
    assert table.loc["flat", ["pearson_r", "spearman_rho", "rm_r"]].isna().all()
    assert table.at["flat", "note"] == "constant: flat"
    assert table.at["sparse", "n"] == 2
    assert "fewer than 3 complete pairs" in table.at["sparse", "note"]
    assert not math.isnan(table.at["x", "rm_r"])

    # Two subjects: Pearson is computed, the repeated-measures correlation is not.
    two = correlation_table(df[df["participant"] < 3], ["x"], ["y"], unit="trial").iloc[0]
    assert not math.isnan(two["pearson_r"])
    assert math.isnan(two["rm_r"])
    assert "at least 3 subjects" in two["note"]

    # One observation per subject: no within-subject information.
    once = df.drop_duplicates("participant")
    row = correlation_table(once, ["x"], ["y"], unit="trial").iloc[0]
    assert math.isnan(row["rm_r"])
    assert "dof < 1" in row["note"]


# --- closed forms against pingouin ------------------------------------------------------------


def _non_spherical_study(n_participants: int, seed: int) -> pd.DataFrame:
    """Five conditions with unequal variances and correlations, answers rounded so ties occur."""
    rng = np.random.default_rng(seed)
    person = rng.normal(0, 1, size=(n_participants, 1))
    spread = np.array([0.3, 0.6, 1.2, 0.5, 2.0])
    values = 3 + np.array([0.0, 0.2, -0.5, 0.1, 0.9]) + person * spread
    values = np.round(values + rng.normal(0, 1, size=values.shape) * spread, 1)
    return pd.DataFrame(
        {
            "participant": np.repeat(np.arange(n_participants), 5),
            "condition": pd.Categorical(np.tile(CONDITIONS, n_participants), categories=CONDITIONS),
            "y": values.ravel(),
        }
    )


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_rm_anova_closed_form_matches_pingouin_rm_anova(seed):
    # reference: pingouin 0.7.0 rm_anova(correction=True, detailed=True, effsize="np2")
    df = _non_spherical_study(9, seed)
    row = rm_anova_table(df, ["y"]).iloc[0]
    ref = pg.rm_anova(
        data=df,
        dv="y",
        within="condition",
        subject="participant",
        correction=True,
        detailed=True,
        effsize="np2",
    )
    assert row["F"] == pytest.approx(ref.at[0, "F"], rel=1e-10)
    assert row["p"] == pytest.approx(ref.at[0, "p_unc"], rel=1e-9)
    assert row["np2"] == pytest.approx(ref.at[0, "np2"], rel=1e-10)
    assert row["eps_gg"] == pytest.approx(ref.at[0, "eps"], rel=1e-10)
    assert row["p_gg"] == pytest.approx(ref.at[0, "p_GG_corr"], rel=1e-9)
    assert row["W_mauchly"] == pytest.approx(ref.at[0, "W_spher"], rel=1e-9)
    assert row["p_mauchly"] == pytest.approx(ref.at[0, "p_spher"], rel=1e-9)
    assert bool(row["sphericity"]) == bool(ref.at[0, "sphericity"])


def test_rm_anova_fewer_subjects_than_conditions_matches_pingouin_singular_mauchly():
    # reference: pingouin 0.7.0 rm_anova; the contrast covariance is singular, W = 0, p = 0
    df = _non_spherical_study(3, seed=4)
    row = rm_anova_table(df, ["y"]).iloc[0]
    ref = pg.rm_anova(data=df, dv="y", within="condition", subject="participant", correction=True)
    assert row["F"] == pytest.approx(ref.at[0, "F"], rel=1e-10)
    assert row["W_mauchly"] == pytest.approx(ref.at[0, "W_spher"], abs=1e-12)
    assert row["p_mauchly"] == pytest.approx(ref.at[0, "p_spher"], abs=1e-12)
    assert row["eps_gg"] == pytest.approx(ref.at[0, "eps"], rel=1e-10)


@pytest.mark.parametrize("seed", [0, 3])
def test_friedman_closed_form_matches_pingouin_friedman_with_ties(seed):
    # reference: pingouin 0.7.0 friedman(method="chisq"); answers rounded to 0.1 so rows tie
    df = _non_spherical_study(12, seed)
    df["y"] = df["y"].round(0)
    row = friedman_table(df, ["y"]).iloc[0]
    ref = pg.friedman(data=df, dv="y", within="condition", subject="participant")
    assert row["Q"] == pytest.approx(ref["Q"].iat[0], rel=1e-10)
    assert row["W"] == pytest.approx(ref["W"].iat[0], rel=1e-10)
    assert row["p"] == pytest.approx(ref["p_unc"].iat[0], rel=1e-9)


def test_posthoc_paired_t_closed_form_matches_pingouin_pairwise_tests():
    # reference: pingouin 0.7.0 pairwise_tests(padjust="holm", effsize="hedges")
    df = _non_spherical_study(10, seed=6)
    res = posthoc_table(df, ["y"])
    ref = pg.pairwise_tests(
        data=df,
        dv="y",
        within="condition",
        subject="participant",
        padjust="holm",
        effsize="hedges",
    )
    assert list(zip(res["A"], res["B"], strict=True)) == list(zip(ref["A"], ref["B"], strict=True))
    assert res["statistic"].tolist() == pytest.approx(ref["T"].tolist(), rel=1e-10)
    assert res["p_unc"].tolist() == pytest.approx(ref["p_unc"].tolist(), rel=1e-9)
    assert res["p_adj"].tolist() == pytest.approx(ref["p_corr"].tolist(), rel=1e-9)
    assert res["effect_size"].tolist() == pytest.approx(ref["hedges"].tolist(), rel=1e-10)


def test_anova_closed_form_matches_pingouin_anova_with_unequal_groups():
    # reference: pingouin 0.7.0 anova(detailed=True) on groups of 3, 5 and 8
    rng = np.random.default_rng(8)
    df = pd.DataFrame(
        {"condition": ["A"] * 3 + ["B"] * 5 + ["C"] * 8, "y": rng.normal(size=16).round(2)}
    )
    row = anova_table(df, ["y"]).iloc[0]
    ref = pg.anova(data=df, dv="y", between="condition", detailed=True)
    assert row["sum_sq"] == pytest.approx(ref.at[0, "SS"], rel=1e-10)
    assert (row["df_between"], row["df_within"]) == (2, 13)
    assert row["F"] == pytest.approx(ref.at[0, "F"], rel=1e-10)
    assert row["p"] == pytest.approx(ref.at[0, "p_unc"], rel=1e-9)
    assert row["eta2"] == pytest.approx(ref.at[0, "np2"], rel=1e-10)


# --- demographics -----------------------------------------------------------------------------


def test_demographics_counts_genders_as_given_and_summarises_age():
    people = pd.DataFrame(
        {
            "age": [18, 39, 27, "n/a", None, 25],
            "gender": ["man", "woman", "prefer not to say", "man", "  ", "non-binary"],
        }
    )
    d = demographics(people)
    assert d["n"] == 6
    assert d["gender"] == {"man": 2, "non-binary": 1, "prefer not to say": 1, "woman": 1}
    assert list(d["gender"]) == ["man", "non-binary", "prefer not to say", "woman"]
    assert d["gender_n_missing"] == 1  # the blank answer
    ages = np.array([18, 39, 27, 25])
    assert d["age"]["n"] == 4
    assert d["age"]["n_missing"] == 2  # "n/a" and None
    assert d["age"]["mean"] == pytest.approx(ages.mean())
    assert d["age"]["sd"] == pytest.approx(ages.std(ddof=1))
    assert (d["age"]["min"], d["age"]["max"]) == (18.0, 39.0)


def test_demographics_without_ages():
    d = demographics(pd.DataFrame({"age": [None], "gender": ["woman"]}))
    assert d["age"] == {"n": 0, "mean": None, "sd": None, "min": None, "max": None, "n_missing": 1}
