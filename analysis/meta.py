"""Random-effects meta-analysis of per-study effects (issue 18: methods compared across studies).

:func:`random_effects` pools one effect per study (say the mean within-participant difference
between two navigation methods on a RoSAS factor, with its squared standard error) under the
random-effects model :math:`y_i = \\mu + u_i + e_i`, :math:`u_i \\sim N(0, \\tau^2)`,
:math:`e_i \\sim N(0, v_i)` with :math:`v_i` known. :func:`paired_contrast_effects` computes
those per-study effects from a tidy frame of participant-level cells, and :func:`meta_table`
runs the meta-analysis for every measure and pair of conditions.

The definitions are metafor's (``rma.uni``, Viechtbauer 2010, *J. Stat. Softw.* 36(3)), so that an
analyst who re-runs the pooled numbers in R gets the same ones:

* :math:`\\tau^2` by REML (the root of the restricted likelihood's score, solved to machine
  precision instead of metafor's Fisher scoring to ``threshold = 1e-5``) or by DerSimonian-Laird,
  :math:`\\hat\\tau^2_{DL} = \\max(0, (Q - (k-1)) / (\\sum w_i - \\sum w_i^2 / \\sum w_i))`;
* :math:`\\hat\\mu = \\sum w_i^* y_i / \\sum w_i^*` with :math:`w_i^* = 1/(v_i + \\hat\\tau^2)`,
  its standard error :math:`(\\sum w_i^*)^{-1/2}` and a normal (Wald) CI and p-value;
* Cochran's :math:`Q = \\sum w_i (y_i - \\hat\\mu_{FE})^2` with :math:`w_i = 1/v_i` and its
  :math:`\\chi^2_{k-1}` test;
* :math:`I^2 = 100\\,\\hat\\tau^2 / (\\hat\\tau^2 + s^2)` and :math:`H^2 = (\\hat\\tau^2 + s^2)/s^2`
  with the "typical" within-study variance
  :math:`s^2 = (k-1) \\sum w_i / ((\\sum w_i)^2 - \\sum w_i^2)` (Higgins & Thompson 2002); for DL
  this is :math:`(Q - (k-1))/Q`;
* the 95% prediction interval of a new study's true effect,
  :math:`\\hat\\mu \\pm z_{0.975} \\sqrt{SE(\\hat\\mu)^2 + \\hat\\tau^2}` (``predict.rma`` with
  ``test = "z"``).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Literal

import numpy as np
import pandas as pd
import scipy.optimize
import scipy.stats

from analysis._checks import require_columns

__all__ = [
    "MetaAnalysis",
    "meta_table",
    "paired_contrast_effects",
    "paired_contrasts",
    "random_effects",
]

Method = Literal["REML", "DL"]

#: Normal quantile of the 95% CIs and prediction intervals (metafor's default, ``test = "z"``).
_Z95 = float(scipy.stats.norm.ppf(0.975))


@dataclass(frozen=True)
class MetaAnalysis:
    """A pooled random-effects estimate with its heterogeneity.

    Attributes
    ----------
    k : int
        Number of studies.
    method : str
        ``"REML"`` or ``"DL"``: how :math:`\\tau^2` was estimated.
    estimate, se, ci_low, ci_high, z, p : float
        The pooled effect :math:`\\hat\\mu`, its standard error, 95% CI and Wald test of 0.
    tau2, tau : float
        Between-study variance and its square root.
    i2 : float
        :math:`I^2` in percent (0 to 100).
    h2 : float
        :math:`H^2` (1 when there is no heterogeneity).
    q, q_df, q_p : float
        Cochran's Q, its degrees of freedom (k - 1) and p-value.
    pi_low, pi_high : float
        95% prediction interval of the true effect in a new study.
    weights : tuple of float
        Each study's weight in the pooled estimate, in percent (summing to 100).
    """

    k: int
    method: str
    estimate: float
    se: float
    ci_low: float
    ci_high: float
    z: float
    p: float
    tau2: float
    tau: float
    i2: float
    h2: float
    q: float
    q_df: int
    q_p: float
    pi_low: float
    pi_high: float
    weights: tuple[float, ...]


def _reml_tau2(y: np.ndarray, v: np.ndarray) -> float:
    """The REML estimate of tau^2 for an intercept-only model (0 at the boundary).

    The restricted log-likelihood's derivative in tau^2 is, with w = 1/(v + tau^2) and the
    weighted mean m, ``0.5 * (sum(w**2 (y - m)**2) - (sum(w) - sum(w**2) / sum(w)))``: the
    estimate is its root, or 0 where it is negative already at 0.
    """

    def score(tau2: float) -> float:
        w = 1.0 / (v + tau2)
        m = float(np.sum(w * y) / np.sum(w))
        return float(np.sum(w**2 * (y - m) ** 2) - (np.sum(w) - np.sum(w**2) / np.sum(w)))

    if score(0.0) <= 0.0:
        return 0.0
    upper = max(float(np.var(y)) * 10.0, float(np.max(v)), 1e-12)
    while score(upper) > 0.0:
        upper *= 10.0
    return float(scipy.optimize.brentq(score, 0.0, upper, xtol=1e-15, rtol=4 * np.finfo(float).eps))


def random_effects(
    effects: Sequence[float] | np.ndarray,
    variances: Sequence[float] | np.ndarray,
    *,
    method: Method = "REML",
) -> MetaAnalysis:
    """Pool per-study effects under the random-effects model (metafor's ``rma.uni``).

    Parameters
    ----------
    effects : sequence of float
        One effect per study, :math:`y_i`.
    variances : sequence of float
        Their sampling variances :math:`v_i` (squared standard errors), all > 0.
    method : {"REML", "DL"}
        Estimator of the between-study variance.

    Returns
    -------
    MetaAnalysis

    Examples
    --------
    Three studies, the second one twice as precise:

    >>> fit = random_effects([0.5, 0.3, 0.9], [0.04, 0.02, 0.04], method="DL")
    >>> round(fit.estimate, 4), round(fit.tau2, 4), round(fit.i2, 1)
    (0.5471, 0.064, 66.7)
    """
    y = np.asarray(effects, dtype=float)
    v = np.asarray(variances, dtype=float)
    if y.ndim != 1 or y.shape != v.shape:
        raise ValueError("effects and variances must be two sequences of the same length")
    if len(y) < 2:
        raise ValueError(f"a meta-analysis needs at least 2 studies, got {len(y)}")
    if not (np.all(np.isfinite(y)) and np.all(np.isfinite(v))):
        raise ValueError("effects and variances must be finite numbers")
    if np.any(v <= 0):
        raise ValueError("every sampling variance must be > 0 (a study without spread?)")
    if method not in ("REML", "DL"):
        raise ValueError(f"method must be 'REML' or 'DL', got {method!r}")
    k = len(y)
    w = 1.0 / v
    fixed_mean = float(np.sum(w * y) / np.sum(w))
    q = float(np.sum(w * (y - fixed_mean) ** 2))
    df = k - 1
    c = float(np.sum(w) - np.sum(w**2) / np.sum(w))
    tau2 = max(0.0, (q - df) / c) if method == "DL" else _reml_tau2(y, v)
    w_star = 1.0 / (v + tau2)
    estimate = float(np.sum(w_star * y) / np.sum(w_star))
    se = float(1.0 / math.sqrt(np.sum(w_star)))
    z = estimate / se
    typical_v = df * float(np.sum(w)) / (float(np.sum(w)) ** 2 - float(np.sum(w**2)))
    half_pi = _Z95 * math.sqrt(se**2 + tau2)
    return MetaAnalysis(
        k=k,
        method=method,
        estimate=estimate,
        se=se,
        ci_low=estimate - _Z95 * se,
        ci_high=estimate + _Z95 * se,
        z=z,
        p=float(2.0 * scipy.stats.norm.sf(abs(z))),
        tau2=tau2,
        tau=math.sqrt(tau2),
        i2=100.0 * tau2 / (tau2 + typical_v),
        h2=(tau2 + typical_v) / typical_v,
        q=q,
        q_df=df,
        q_p=float(scipy.stats.chi2.sf(q, df)),
        pi_low=estimate - half_pi,
        pi_high=estimate + half_pi,
        weights=tuple(float(x) for x in 100.0 * w_star / np.sum(w_star)),
    )


@dataclass(frozen=True)
class _Keyed:
    """One measure's cells with a value, keyed once for the contrasts of any pair of conditions.

    ``pair`` codes (study, participant) per row, ``study_of`` the study code of each pair
    (codes of ``studies``, sorted as ``groupby(sort=True)`` would), ``condition`` the row's
    code in ``levels``.
    """

    studies: np.ndarray
    study_of: np.ndarray
    pair: np.ndarray
    n_pairs: int
    levels: pd.Index
    condition: np.ndarray
    value: np.ndarray

    @classmethod
    def of(
        cls, cells: pd.DataFrame, *, value: str, condition: str, participant: str, study: str
    ) -> _Keyed:
        # The rows pivot_table would aggregate: keys present (groupby drops NaN keys) and a
        # value (its mean skips NaN).
        rows = cells[[study, participant, condition, value]].dropna()
        study_codes, studies = pd.factorize(rows[study], sort=True)
        participant_codes, participants = pd.factorize(rows[participant])
        pair, first = np.unique(
            study_codes.astype(np.int64) * max(1, len(participants)) + participant_codes,
            return_inverse=True,
        )
        condition_codes, levels = pd.factorize(rows[condition])
        return cls(
            studies=np.asarray(studies, dtype=object),
            study_of=pair // max(1, len(participants)),
            pair=first,
            n_pairs=len(pair),
            levels=pd.Index(levels),
            condition=condition_codes,
            value=rows[value].to_numpy(dtype=float),
        )

    def contrast(self, a: str, b: str) -> pd.DataFrame:
        """Per study, the mean paired difference ``a - b`` (see :func:`paired_contrast_effects`)."""
        columns = ["study", "n", "effect", "variance", "se", "ci_low", "ci_high"]
        codes = [self.levels.get_loc(c) if c in self.levels else -2 for c in (a, b)]
        means = []
        for code in codes:
            hit = (self.condition == code).astype(float)
            count = np.bincount(self.pair, weights=hit, minlength=self.n_pairs)
            total = np.bincount(self.pair, weights=hit * self.value, minlength=self.n_pairs)
            with np.errstate(invalid="ignore", divide="ignore"):
                means.append(total / count)  # NaN where the participant lacks the condition
        diff = means[0] - means[1]
        both = ~np.isnan(diff)
        diff, study_of = diff[both], self.study_of[both]
        n_studies = len(self.studies)
        n = np.bincount(study_of, minlength=n_studies)
        kept = np.flatnonzero(n >= 2)
        if len(kept) == 0:
            return pd.DataFrame([], columns=columns)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = np.bincount(study_of, weights=diff, minlength=n_studies) / n
            # Two passes (deviations from the study's mean), as pandas' var.
            squares = np.bincount(
                study_of, weights=(diff - mean[study_of]) ** 2, minlength=n_studies
            )
        n, mean = n[kept], mean[kept]
        variance = squares[kept] / (n - 1) / n
        se = np.sqrt(variance)
        half = scipy.stats.t.ppf(0.975, n - 1) * se
        return pd.DataFrame(
            {
                "study": self.studies[kept],
                "n": n.astype(np.int64),
                "effect": mean,
                "variance": variance,
                "se": se,
                "ci_low": mean - half,
                "ci_high": mean + half,
            },
            columns=columns,
        )


def paired_contrast_effects(
    cells: pd.DataFrame,
    *,
    value: str,
    condition: str = "condition",
    participant: str = "participant",
    study: str = "study",
    a: str,
    b: str,
) -> pd.DataFrame:
    """Per study, the mean within-participant difference ``a - b`` and its sampling variance.

    Each participant who has both conditions contributes one difference (cells hold one value
    per participant x condition, as the ``cells`` export); the study's effect is their mean and
    its variance ``sd**2 / n`` (the squared standard error of a paired mean difference).

    Returns
    -------
    pandas.DataFrame
        One row per study with at least 2 complete pairs: ``study``, ``n`` (participants with
        both conditions), ``effect``, ``variance``, ``se``, ``ci_low``, ``ci_high`` (the study's
        own 95% t interval, for the forest plot).
    """
    require_columns(cells, [study, participant, condition, value], name="cells")
    # NumPy sums per (study, participant) and per study rather than a pivot and a groupby:
    # the same numbers in a fraction of the time (benchmarks call this for every contrast).
    rows = cells[cells[condition].isin([a, b])]
    keyed = _Keyed.of(rows, value=value, condition=condition, participant=participant, study=study)
    return keyed.contrast(a, b)


def paired_contrasts(
    cells: pd.DataFrame,
    *,
    value: str,
    pairs: Sequence[tuple[str, str]],
    condition: str = "condition",
    participant: str = "participant",
    study: str = "study",
) -> dict[tuple[str, str], pd.DataFrame]:
    """:func:`paired_contrast_effects` of each pair ``(a, b)`` of one measure, keyed once.

    Returns
    -------
    dict
        ``(a, b)`` -> the per-study frame :func:`paired_contrast_effects` returns for it.
    """
    require_columns(cells, [study, participant, condition, value], name="cells")
    keyed = _Keyed.of(cells, value=value, condition=condition, participant=participant, study=study)
    return {(a, b): keyed.contrast(a, b) for a, b in pairs}


def meta_table(
    cells: pd.DataFrame,
    *,
    measures: Sequence[str],
    condition: str = "condition",
    participant: str = "participant",
    study: str = "study",
    conditions: Sequence[str] | None = None,
    method: Method = "REML",
) -> pd.DataFrame:
    """Random-effects meta-analysis of every pairwise contrast of every measure.

    Parameters
    ----------
    cells : pandas.DataFrame
        Long frame, one row per study x participant x condition, one column per measure.
    measures : sequence of str
        The measure columns (factor scores, robot metrics).
    conditions : sequence of str, optional
        Conditions in the order the contrasts are formed (``a - b`` for each pair ``a`` before
        ``b``); by default sorted.
    method : {"REML", "DL"}

    Returns
    -------
    pandas.DataFrame
        One row per measure x contrast pooled over at least 2 studies: ``measure``, ``a``,
        ``b``, ``studies``, ``participants`` and every field of :class:`MetaAnalysis` but the
        weights. Contrasts with fewer than 2 studies are left out (nothing to pool).
    """
    require_columns(cells, [study, participant, condition, *measures], name="cells")
    levels = list(conditions) if conditions is not None else sorted(cells[condition].unique())
    rows = []
    for measure in measures:
        # Keyed once per measure, then every contrast is a few sums over its rows.
        by_pair = paired_contrasts(
            cells,
            value=measure,
            pairs=list(itertools.combinations(levels, 2)),
            condition=condition,
            participant=participant,
            study=study,
        )
        for (a, b), per_study in by_pair.items():
            if len(per_study) < 2:
                continue
            fit = asdict(random_effects(per_study["effect"], per_study["variance"], method=method))
            fit.pop("weights")
            rows.append(
                {
                    "measure": measure,
                    "a": a,
                    "b": b,
                    "studies": len(per_study),
                    "participants": int(per_study["n"].sum()),
                    **fit,
                }
            )
    return pd.DataFrame(rows)
