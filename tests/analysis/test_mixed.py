"""Tests for analysis.mixed: linear mixed models with a participant random intercept.

Reference values come from statsmodels 0.15.0 called directly in each test
(``smf.mixedlm(..., groups="participant").fit(reml=...)``, ``smf.ols``,
``statsmodels.stats.multitest.multipletests``), from scipy (chi-squared and normal tails) and
from hand calculations with statsmodels' ``fe_params`` and ``cov_params()``.
"""

from __future__ import annotations

import doctest
import json
import warnings

import numpy as np
import pandas as pd
import pytest
import scipy.stats
import statsmodels.formula.api as smf
from statsmodels.stats.multitest import multipletests

import analysis.mixed
from analysis.html_report import html_tables
from analysis.latex import to_latex
from analysis.mixed import holm, mixed_model_fit, mixed_model_table
from analysis.rcm import METRICS
from analysis.stats import rm_anova_table

CONDITIONS = ["SNL", "TDP", "CADRL"]
SCENARIOS = ["coinciding", "perpendicular"]


def trial_frame(n_participants: int = 12, seed: int = 1, drop: int = 3) -> pd.DataFrame:
    """Trials of a within-subject study: 3 conditions x 2 scenarios, a participant effect,
    a scenario effect, and ``drop`` participants who miss a whole condition."""
    rng = np.random.default_rng(seed)
    effect = {"SNL": 0.0, "TDP": 0.08, "CADRL": -0.1}
    rows = []
    for p in range(n_participants):
        person = rng.normal(0, 0.15)
        for c in CONDITIONS:
            if p < drop and c == "CADRL":
                continue
            for s, shift in zip(SCENARIOS, (0.0, 0.05), strict=True):
                rows.append(
                    {
                        "participant": f"P{p:02d}",
                        "condition": c,
                        "scenario": s,
                        "y": 0.5 + effect[c] + shift + person + rng.normal(0, 0.1),
                    }
                )
    frame = pd.DataFrame(rows)
    frame["condition"] = pd.Categorical(frame["condition"], categories=CONDITIONS)
    return frame


def statsmodels_fit(formula: str, data: pd.DataFrame, *, reml: bool):
    """MixedLM as an analyst calls it, with Powell's method: its default optimisers stop
    short by up to 1e-8 in the log-likelihood here, or fail (LinAlgError at the boundary)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model = smf.mixedlm(formula, data, groups="participant")
        return model.fit(reml=reml, method=["powell"])


def test_docstring_examples_run():
    result = doctest.testmod(analysis.mixed, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.attempted >= 4
    assert result.failed == 0


def fixed_effects_covariance(ref) -> np.ndarray:
    """sigma^2 (X' V^-1 X)^-1 by hand from statsmodels' variance estimates: lme4's vcov(),
    which emmeans uses. (MixedLM's own cov_params() inverts the full Hessian, fixed effects
    and variances together, which differs slightly when cells are missing.)"""
    exog = np.asarray(ref.model.exog)
    tau2, sigma2 = float(ref.cov_re.iloc[0, 0]), ref.scale
    information = np.zeros((exog.shape[1], exog.shape[1]))
    for rows in ref.model.group_labels:
        x = exog[np.asarray(ref.model.data.frame["participant"] == rows)]
        v = sigma2 * np.eye(len(x)) + tau2 * np.ones((len(x), len(x)))
        information += x.T @ np.linalg.solve(v, x)
    return np.linalg.inv(information)


@pytest.mark.parametrize("reml", [True, False])
@pytest.mark.parametrize("drop", [0, 3])
def test_fit_matches_statsmodels_mixedlm(reml, drop):
    data = trial_frame(drop=drop)
    # reference: statsmodels MixedLM called directly on the same frame and formula
    ref = statsmodels_fit("y ~ C(condition) + C(scenario)", data, reml=reml)
    exog = np.asarray(ref.model.exog)
    groups = pd.factorize(data["participant"])[0]
    fit = mixed_model_fit(data["y"].to_numpy(), exog, groups, reml=reml)
    p = exog.shape[1]
    assert fit.var_participant > 0.005  # an interior maximum, not the boundary
    np.testing.assert_allclose(fit.params, ref.fe_params.to_numpy(), atol=1e-7)
    assert fit.llf == pytest.approx(ref.llf, abs=1e-8)
    assert fit.var_participant == pytest.approx(float(ref.cov_re.iloc[0, 0]), rel=1e-5)
    assert fit.var_residual == pytest.approx(ref.scale, rel=1e-6)
    np.testing.assert_allclose(fit.cov_params, fixed_effects_covariance(ref), rtol=1e-5, atol=1e-15)
    if drop == 0:  # complete cells: MixedLM's cov_params() is the same matrix
        np.testing.assert_allclose(
            fit.cov_params, ref.cov_params().to_numpy()[:p, :p], rtol=1e-5, atol=1e-15
        )


def test_likelihood_ratio_test_matches_two_statsmodels_ml_fits():
    data = trial_frame()
    row = mixed_model_table(data, ["y"], covariates=["scenario"], unit="trial").models.iloc[0]
    # reference: statsmodels MixedLM, both models by ML; scipy's chi-squared tail
    full = statsmodels_fit("y ~ C(condition) + C(scenario)", data, reml=False)
    null = statsmodels_fit("y ~ C(scenario)", data, reml=False)
    chi2 = 2 * (full.llf - null.llf)
    assert row["lrt_chi2"] == pytest.approx(chi2, abs=1e-6)
    assert row["lrt_df"] == 2
    assert row["lrt_p"] == pytest.approx(scipy.stats.chi2.sf(chi2, 2), rel=1e-5)
    assert row["loglik_ml_full"] == pytest.approx(full.llf, abs=1e-7)
    assert row["loglik_ml_null"] == pytest.approx(null.llf, abs=1e-7)
    assert row["formula"] == "y ~ C(condition) + C(scenario)"
    assert row["lme4_formula"] == "y ~ condition + scenario + (1 | participant)"
    assert row["lme4_null_formula"] == "y ~ scenario + (1 | participant)"
    assert bool(row["converged"]) and row["note"] is None


def test_emmeans_and_contrasts_by_hand_from_the_reml_fit():
    data = trial_frame()
    result = mixed_model_table(data, ["y"], covariates=["scenario"], unit="trial")
    # reference: statsmodels REML fit; EMM = intercept + condition + mean over the 2 scenarios
    # (equal weights, emmeans' default), SE from the fixed-effects covariance by hand, 95% CI
    # with the normal quantile
    ref = statsmodels_fit("y ~ C(condition) + C(scenario)", data, reml=True)
    names = list(ref.fe_params.index)
    cov = fixed_effects_covariance(ref)
    weights = np.zeros((3, len(names)))
    weights[:, names.index("Intercept")] = 1
    weights[1, names.index("C(condition)[T.TDP]")] = 1
    weights[2, names.index("C(condition)[T.CADRL]")] = 1
    weights[:, names.index("C(scenario)[T.perpendicular]")] = 0.5
    estimate = weights @ ref.fe_params.to_numpy()
    se = np.sqrt(np.diag(weights @ cov @ weights.T))
    emm = result.emmeans
    assert list(emm["condition"]) == CONDITIONS
    np.testing.assert_allclose(emm["estimate"], estimate, atol=1e-7)
    np.testing.assert_allclose(emm["se"], se, rtol=1e-5)
    np.testing.assert_allclose(emm["ci_low"], estimate - 1.959963984540054 * se, atol=1e-6)
    np.testing.assert_allclose(emm["ci_high"], estimate + 1.959963984540054 * se, atol=1e-6)

    pairs = result.contrasts
    assert list(zip(pairs["a"], pairs["b"], strict=True)) == [
        ("SNL", "TDP"),
        ("SNL", "CADRL"),
        ("TDP", "CADRL"),
    ]
    difference = np.array(
        [weights[0] - weights[1], weights[0] - weights[2], weights[1] - weights[2]]
    )
    diff_se = np.sqrt(np.diag(difference @ cov @ difference.T))
    z = (difference @ ref.fe_params.to_numpy()) / diff_se
    np.testing.assert_allclose(pairs["estimate"], difference @ ref.fe_params.to_numpy(), atol=1e-7)
    np.testing.assert_allclose(pairs["se"], diff_se, rtol=1e-5)
    np.testing.assert_allclose(pairs["z"], z, rtol=1e-4)
    p = 2 * scipy.stats.norm.sf(np.abs(pairs["z"]))
    np.testing.assert_allclose(pairs["p"], p, rtol=1e-10)
    # reference: statsmodels multipletests(method="holm")
    np.testing.assert_allclose(pairs["p_holm"], multipletests(p, method="holm")[1], rtol=1e-12)


def test_holm_matches_statsmodels_multipletests():
    p = np.array([0.01, 0.04, 0.03, 0.2, 0.0001, 0.04])
    # reference: statsmodels multipletests(method="holm")
    np.testing.assert_allclose(holm(p), multipletests(p, method="holm")[1], rtol=1e-12)
    with_nan = holm(np.array([0.02, np.nan, 0.01]))
    np.testing.assert_allclose(with_nan, [0.02, np.nan, 0.02])


def test_a_missing_cell_keeps_the_participant_unlike_rm_anova():
    data = trial_frame(n_participants=12, drop=3)
    row = mixed_model_table(data, ["y"], covariates=["scenario"], unit="trial").models.iloc[0]
    rm = rm_anova_table(data, ["y"]).iloc[0]
    assert rm["n_subjects"] == 9  # complete cases only
    assert row["n_participants"] == 12 and row["n_obs"] == len(data) == 12 * 6 - 3 * 2
    assert row["unit"] == "trial"


def test_a_single_scenario_drops_the_covariate_and_says_so_in_the_formulas():
    data = trial_frame()
    one = data[data["scenario"] == "coinciding"]
    row = mixed_model_table(one, ["y"], covariates=["scenario"]).models.iloc[0]
    assert row["formula"] == "y ~ C(condition)"
    assert row["lme4_null_formula"] == "y ~ 1 + (1 | participant)"
    # reference: statsmodels MixedLM ML fits of the same two models
    full = statsmodels_fit("y ~ C(condition)", one, reml=False)
    null = statsmodels_fit("y ~ 1", one, reml=False)
    assert row["lrt_chi2"] == pytest.approx(2 * (full.llf - null.llf), abs=1e-6)


def test_a_singular_fit_is_the_linear_regression_and_carries_a_note():
    rng = np.random.default_rng(3)
    data = pd.DataFrame(
        {
            "participant": np.repeat([f"P{i}" for i in range(10)], 3),
            "condition": CONDITIONS * 10,
            "y": rng.normal(0, 1, 30) + np.tile([0.0, 0.5, 1.0], 10),
        }
    )
    # Participant means made identical: no participant variance at all.
    data["y"] -= data.groupby("participant")["y"].transform("mean") - data["y"].mean()
    result = mixed_model_table(data, ["y"])
    row = result.models.iloc[0]
    assert row["var_participant"] == 0.0
    assert "singular fit" in row["note"]
    # reference: at zero participant variance the ML likelihood is OLS's (statsmodels OLS)
    ols = smf.ols("y ~ C(condition)", data).fit()
    assert row["loglik_ml_full"] == pytest.approx(ols.llf, abs=1e-9)
    assert result.emmeans["estimate"].tolist() == pytest.approx(
        data.groupby("condition")["y"].mean().loc[["CADRL", "SNL", "TDP"]].tolist()
    )


def test_degenerate_measures_give_a_nan_row_with_a_note():
    data = trial_frame()
    data["one_condition"] = np.where(data["condition"] == "SNL", data["y"], np.nan)
    data["constant"] = 1.0
    data["empty"] = np.nan
    one_person = data[data["participant"] == "P05"]
    result = mixed_model_table(data, ["one_condition", "constant", "empty", "y"])
    rows = result.models.set_index("measure")
    assert rows.at["one_condition", "note"] == "fewer than 2 conditions with data (1)"
    assert rows.at["constant", "note"] == "zero residual variance"
    assert rows.at["empty", "note"] == "fewer than 2 conditions with data (0)"
    for measure in ("one_condition", "constant", "empty"):
        assert np.isnan(rows.at[measure, "lrt_chi2"]) and not rows.at[measure, "converged"]
    assert set(result.emmeans["measure"]) == {"y"} == set(result.contrasts["measure"])
    alone = mixed_model_table(one_person, ["y"]).models.iloc[0]
    assert alone["note"] == "fewer than 2 participants with data (1)"
    with pytest.raises(TypeError, match="numeric"):
        mixed_model_table(data.assign(y="text"), ["y"])


def test_one_observation_per_participant_is_said():
    data = trial_frame().drop_duplicates(["participant"])
    data = pd.concat([data, trial_frame(seed=2).drop_duplicates(["participant", "condition"])])
    data["participant"] = [f"Q{i}" for i in range(len(data))]
    row = mixed_model_table(data, ["y"]).models.iloc[0]
    assert "one observation" in row["note"]
    # reference: the likelihood is then OLS's whatever the variance split (statsmodels OLS)
    assert row["loglik_ml_full"] == pytest.approx(smf.ols("y ~ C(condition)", data).fit().llf)


# --- in the statistics document and its renderings ---------------------------------------------


CONTRACT_KEYS = {
    "measure", "group", "unit", "n_obs", "n_participants", "formula", "lme4_formula",
    "lme4_null_formula", "lrt_chi2", "lrt_df", "lrt_p", "loglik_ml_full", "loglik_ml_null",
    "converged", "note", "emmeans", "contrasts", "var_participant", "var_residual",
}  # fmt: skip


def test_statistics_document_has_the_mixed_models_of_the_contract(result, study):
    rows = result["mixed_models"]
    json.dumps(rows, allow_nan=False)
    assert [r["measure"] for r in rows] == [
        "warmth_norm", "competence_norm", "discomfort_norm", *METRICS
    ]  # fmt: skip
    for row in rows:
        assert set(row) == CONTRACT_KEYS
        assert set(row["emmeans"][0]) == {"condition", "estimate", "se", "ci_low", "ci_high"}
        assert set(row["contrasts"][0]) == {"a", "b", "estimate", "se", "z", "p", "p_holm"}
    warmth, haza = rows[0], rows[3 + list(METRICS).index("R_haza")]
    assert (warmth["group"], warmth["unit"]) == ("factor", "response")
    assert [e["condition"] for e in warmth["emmeans"]] == result["conditions"]
    assert warmth["lme4_formula"] == "warmth_norm ~ condition + (1 | participant)"
    assert warmth["n_obs"] == study.responses["warmth_norm"].notna().sum()
    assert (haza["group"], haza["unit"]) == ("metric", "trial")
    assert [e["condition"] for e in haza["emmeans"]] == result["robot_conditions"]
    assert haza["lme4_formula"] == "R_haza ~ condition + scenario + (1 | participant)"
    robot = study.trials[
        (study.trials["status"] == "completed") & (study.trials["condition_kind"] == "robot")
    ]
    assert haza["n_obs"] == robot["R_haza"].notna().sum()
    assert haza["lrt_df"] == len(result["robot_conditions"]) - 1
    # reference: statsmodels MixedLM ML fits on the same robot trials
    frame = robot[["participant", "condition", "scenario", "R_haza"]].dropna()
    full = statsmodels_fit("R_haza ~ C(condition) + C(scenario)", frame, reml=False)
    null = statsmodels_fit("R_haza ~ C(scenario)", frame, reml=False)
    assert haza["lrt_chi2"] == pytest.approx(2 * (full.llf - null.llf), abs=1e-5)


def test_html_and_latex_show_the_mixed_models(result):
    fragment = html_tables(result)["mixed-models"]
    warmth = result["mixed_models"][0]
    assert "Warmth" in fragment and "R_haza" in fragment
    assert f"{warmth['lrt_chi2']:.2f} ({warmth['lrt_df']})" in fragment
    latex = to_latex(result)
    assert r"\label{tab:mixed-models}" in latex
    assert f"{warmth['lrt_chi2']:.2f} ({warmth['lrt_df']})" in latex
    emm = warmth["emmeans"][0]
    assert f"{emm['estimate']:.2f} [{emm['ci_low']:.2f}, {emm['ci_high']:.2f}]" in latex
