"""The pooled analyses recover a known truth at the rate their 95% CIs state (issue 18).

Data come from :func:`analysis.synthetic_multilab.synthetic_multilab`, whose truth is known by
construction. Over many seeds a 95% CI must cover the true value in about 95% of them: the
reference for "about" is the binomial distribution, the count of covering seeds has to lie
inside ``scipy.stats.binom.interval(0.999, n, 0.95)`` (a false alarm once in 1,000 runs when
the CIs are exact; seeds are fixed, so a run is reproducible). Coverage by the design of the
generator: each seed's draws are independent, so the covering seeds are Bernoulli trials.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import pandas as pd
import pytest
import scipy.stats

import analysis.dependence
from analysis.dependence import fit_dependence
from analysis.meta import paired_contrast_effects, random_effects
from analysis.pooled import nested_mixed_model_fit, pooled_mixed_model_table
from analysis.synthetic import PAPER_TABLE_II
from analysis.synthetic_multilab import synthetic_multilab

_Z95 = float(scipy.stats.norm.ppf(0.975))
LEVELS = ("A", "B", "C")
MEANS = {"y": {"A": 0.0, "B": 0.3, "C": -0.2}}


def _nominal(n: int) -> tuple[float, float]:
    """The 99.9% binomial interval of the covering count when the CIs are exact."""
    low, high = scipy.stats.binom.interval(0.999, n, 0.95)
    return float(low), float(high)


# --- the generator -------------------------------------------------------------------------


def test_the_generator_is_seeded_nested_and_follows_its_truth() -> None:
    one = synthetic_multilab(4, 5, seed=3, blocks=2)
    again = synthetic_multilab(4, 5, seed=3, blocks=2)
    other = synthetic_multilab(4, 5, seed=4, blocks=2)
    pd.testing.assert_frame_equal(one.cells, again.cells)
    assert not one.cells["warmth_norm"].equals(other.cells["warmth_norm"])
    assert len(one.cells) == 4 * 5 * 4 * 2  # studies x participants x Table II's 4 methods x blocks
    assert one.cells.groupby("study")["participant"].nunique().eq(5).all()
    assert one.cells["participant"].nunique() == 5  # labels repeat across labs: nested
    assert one.truth.contrast("warmth_norm", "CADRL", "SNL") == pytest.approx(
        PAPER_TABLE_II["CADRL"]["warmth_norm"] - PAPER_TABLE_II["SNL"]["warmth_norm"]
    )
    assert one.cells.attrs["synthetic"] is True


def test_the_components_have_the_stated_spreads() -> None:
    # Moments of one large draw against the truth (method of moments, not a fitted model).
    # Tolerances about 3 standard errors: an sd from 400 labs within 3.5% (1 / sqrt(2 * 399)),
    # a variance within 7%; the residual's sd from 24,000 differences within 0.5%.
    lab = synthetic_multilab(
        400, 30, seed=11, blocks=2, means=MEANS, tau=0.2, study_sd=0.3, participant_sd=0.4
    )
    y = lab.cells["y"].to_numpy().reshape(400, 30, 3, 2)
    assert y.mean(axis=(0, 1, 3)) == pytest.approx([0.0, 0.3, -0.2], abs=0.05)
    residual = y[..., 0] - y[..., 1]  # two blocks of one cell differ by residuals only
    assert residual.std() == pytest.approx(math.sqrt(2) * 0.1, rel=0.02)
    per_study = y.mean(axis=(1, 3))  # studies x conditions
    contrast = per_study[:, 1] - per_study[:, 0]  # tau^2 + 2 * residual^2 / (30 * 2)
    assert contrast.var(ddof=1) == pytest.approx(0.2**2 + 2 * 0.01 / 60, rel=0.2)
    assert per_study.mean(axis=1).std(ddof=1) == pytest.approx(
        math.sqrt(0.3**2 + 0.2**2 / 2 / 3 + 0.4**2 / 30 + 0.01 / 180), rel=0.1
    )


def test_a_dependent_factor_records_its_marginal_truth() -> None:
    lab = synthetic_multilab(
        3,
        4,
        means={"x": {"A": 1.0, "B": 2.0}},
        slopes={"f": {"x": 0.5}},
        intercepts={"f": 1.0},
        tau=0.2,
        seed=2,
    )
    assert lab.truth.means["f"] == {"A": 1.5, "B": 2.0}
    assert lab.truth.tau2("f") == pytest.approx(0.2**2 + 0.25 * 0.2**2)
    with pytest.raises(ValueError, match="takes its means from its metrics"):
        synthetic_multilab(means={"x": {"A": 1, "B": 2}, "f": {"A": 0, "B": 0}}, slopes={"f": {}})


# --- the pooled mixed model ----------------------------------------------------------------

POOLED_SEEDS = 100


@functools.cache
def _pooled_coverage() -> dict[tuple[str, str], int]:
    """Seeds whose Wald 95% CI of each contrast covers the truth (tau = 0: the model holds)."""
    covered = dict.fromkeys([("B", "A"), ("C", "A"), ("C", "B")], 0)
    for seed in range(POOLED_SEEDS):
        lab = synthetic_multilab(10, 8, seed=seed, blocks=2, means=MEANS, tau=0.0)
        cells = lab.cells
        study = pd.factorize(cells["study"], sort=True)[0]
        participant = pd.factorize(cells["study"] + "/" + cells["participant"], sort=True)[0]
        condition = cells["condition"].to_numpy()
        exog = np.column_stack([np.ones(len(cells)), condition == "B", condition == "C"])
        fit = nested_mixed_model_fit(cells["y"].to_numpy(), exog.astype(float), study, participant)
        for a, b in covered:
            weights = np.array([0.0, a == "B", a == "C"]) - np.array([0.0, b == "B", b == "C"])
            estimate = float(weights @ fit.params)
            se = math.sqrt(float(weights @ fit.cov_params @ weights))
            covered[a, b] += abs(estimate - lab.truth.contrast("y", a, b)) <= _Z95 * se
    return covered


def test_the_pooled_contrasts_are_those_of_the_nested_fit() -> None:
    # The coverage below runs the engine (REML fit) directly; the table reports its contrasts.
    lab = synthetic_multilab(10, 8, seed=0, blocks=2, means=MEANS, tau=0.0)
    table = pooled_mixed_model_table(lab.cells, ["y"], conditions=LEVELS).contrasts
    cells = lab.cells
    fit = nested_mixed_model_fit(
        cells["y"].to_numpy(),
        np.column_stack(
            [np.ones(len(cells)), cells["condition"] == "B", cells["condition"] == "C"]
        ).astype(float),
        pd.factorize(cells["study"], sort=True)[0],
        pd.factorize(cells["study"] + "/" + cells["participant"], sort=True)[0],
    )
    b_minus_a = table.set_index(["a", "b"]).loc[("A", "B")]
    assert -b_minus_a["estimate"] == pytest.approx(fit.params[1], abs=1e-12)
    assert b_minus_a["se"] == pytest.approx(math.sqrt(fit.cov_params[1, 1]), rel=1e-12)


@pytest.mark.parametrize("pair", [("B", "A"), ("C", "A"), ("C", "B")])
def test_the_pooled_model_covers_each_true_contrast_at_95_percent(pair: tuple[str, str]) -> None:
    low, high = _nominal(POOLED_SEEDS)
    assert low <= _pooled_coverage()[pair] <= high


# --- the random-effects meta-analysis ------------------------------------------------------

META_SEEDS = 400
TAU = 0.1  # tau^2 = 0.01, ten times a study's sampling variance (2 * 0.1^2 / 20)


def _study_effects(cells: pd.DataFrame, studies: int, participants: int) -> tuple[np.ndarray, ...]:
    """Per study, the mean paired difference B - A and its variance (cells are in order)."""
    y = cells["y"].to_numpy().reshape(studies, participants, 2)
    diff = y[:, :, 1] - y[:, :, 0]
    return diff.mean(axis=1), diff.var(axis=1, ddof=1) / participants


def test_the_fast_study_effects_are_paired_contrast_effects() -> None:
    lab = synthetic_multilab(5, 20, seed=1, means={"y": {"A": 0.0, "B": 0.3}}, tau=TAU)
    effect, variance = _study_effects(lab.cells, 5, 20)
    reference = paired_contrast_effects(lab.cells, value="y", a="B", b="A")
    assert effect == pytest.approx(reference["effect"].to_numpy(), abs=1e-12)
    assert variance == pytest.approx(reference["variance"].to_numpy(), rel=1e-10)


@functools.cache
def _meta(studies: int, method: str) -> tuple[int, np.ndarray]:
    covered, tau2 = 0, []
    for seed in range(META_SEEDS):
        lab = synthetic_multilab(studies, 20, seed=seed, means={"y": {"A": 0.0, "B": 0.3}}, tau=TAU)
        fit = random_effects(*_study_effects(lab.cells, studies, 20), method=method)
        covered += fit.ci_low <= lab.truth.contrast("y", "B", "A") <= fit.ci_high
        tau2.append(fit.tau2)
    return covered, np.array(tau2)


@pytest.mark.parametrize("method", ["REML", "DL"])
def test_the_pooled_effect_of_20_studies_is_covered_at_95_percent(method: str) -> None:
    low, high = _nominal(META_SEEDS)
    covered, _ = _meta(20, method)
    assert low <= covered <= high


@pytest.mark.parametrize("method", ["REML", "DL"])
def test_with_5_studies_the_wald_ci_under_covers(method: str) -> None:
    # A known limitation, not a bug: with few studies the normal (Wald) CI ignores the
    # uncertainty of tau^2 (IntHout, Ioannidis & Borm 2014, BMC Med Res Methodol 14:25; the
    # Knapp-Hartung CI is the usual remedy). Measured here about 0.86-0.87, below the
    # binomial interval of an exact 95% CI.
    low, _ = _nominal(META_SEEDS)
    covered, _ = _meta(5, method)
    assert covered < low
    assert covered / META_SEEDS > 0.8  # under-covers, but is not broken


@pytest.mark.parametrize("method", ["REML", "DL"])
def test_the_mean_tau2_estimate_is_the_true_tau2(method: str) -> None:
    # Tolerance: 3.29 standard errors of the mean over the seeds (their own sampling sd /
    # sqrt(n), a 99.9% normal band). With tau^2 ten times the sampling variance an estimate
    # is almost never truncated at 0, so REML's and DL's bias is small beside that band.
    _, tau2 = _meta(20, method)
    sem = tau2.std(ddof=1) / math.sqrt(len(tau2))
    assert abs(tau2.mean() - TAU**2) <= 3.29 * sem
    assert sem < 0.05 * TAU**2  # the band is narrow enough to mean something


# --- the dependence function -------------------------------------------------------------

DEPENDENCE_SEEDS = 60
SLOPES = {"R_haza": -0.8, "R_dist": 0.5}


@functools.cache
def _dependence_coverage() -> dict[str, int]:
    """Seeds whose 95% CI of each metric's slope (per unit) covers the generator's slope."""
    covered = dict.fromkeys(SLOPES, 0)
    means = {m: {c: row[m] for c, row in PAPER_TABLE_II.items()} for m in SLOPES}
    with pytest.MonkeyPatch.context() as patch:
        # The out-of-sample skill (dozens of refits per model) does not enter the
        # coefficients under test; skipping it keeps the test within its time budget.
        patch.setattr(analysis.dependence, "_cross_validate", lambda *args: {})
        for seed in range(DEPENDENCE_SEEDS):
            lab = synthetic_multilab(
                8, 6, seed=seed, means=means, slopes={"warmth_norm": SLOPES}, tau=0.0
            )
            model = fit_dependence(lab.cells, "warmth_norm", list(SLOPES))
            for row in model.coefficients.itertuples():
                sd = model.metric_sds[row.metric]
                truth = lab.truth.slopes["warmth_norm"][row.metric]
                covered[row.metric] += row.ci_low / sd <= truth <= row.ci_high / sd
    return covered


@pytest.mark.parametrize("metric", list(SLOPES))
def test_the_dependence_model_covers_the_known_slopes(metric: str) -> None:
    low, high = _nominal(DEPENDENCE_SEEDS)
    assert low <= _dependence_coverage()[metric] <= high
