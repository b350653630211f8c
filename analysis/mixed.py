"""Linear mixed models of each measure: condition as a fixed effect, a participant intercept.

:func:`mixed_model_table` fits, for every factor and robot metric, the linear mixed model with
the condition as a fixed effect and a random intercept per participant, and reports the
likelihood-ratio test of the condition, the estimated marginal means (EMMs) of the conditions
with their 95% CIs and every pairwise contrast (Holm within a measure). Beside the
repeated-measures ANOVA of :mod:`analysis.stats`, which drops every participant missing a
condition, a mixed model keeps every observation.

The numbers are those of :class:`statsmodels.regression.mixed_linear_model.MixedLM`
(``groups="participant"``) and of ``lme4::lmer`` with ``(1 | participant)``, computed directly:
a model with one random intercept has a profiled likelihood in one parameter,
:math:`\\theta = \\sigma_u / \\sigma`, which is evaluated from per-participant sums and
maximised exactly (a grid, then the zero of its analytic slope). The tests compare it with
MixedLM called directly; it takes milliseconds where MixedLM's general optimiser loops over
participants in Python, takes seconds to minutes at 2,000 participants and can fail at the
boundary of the participant variance (``bench/mixed_models.py``).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd
import scipy.optimize
import scipy.stats

from analysis._checks import require_columns

__all__ = [
    "MixedModels",
    "RandomInterceptFit",
    "holm",
    "mixed_model_fit",
    "mixed_model_table",
]

#: Normal quantile of the 95% CIs (asymptotic, as emmeans with ``lmer.df = "asymptotic"``).
_Z95 = float(scipy.stats.norm.ppf(0.975))
#: The theta = sd(participant) / sd(residual) first evaluated: 0, then 1e-4 to 1e3 in steps of
#: a factor 10**0.2; the zero of the slope is then found between the neighbours of the best. A
#: maximum at 1e3 (participants 1,000 times more variable than trials) is reported as not
#: converged.
_THETA_GRID = np.concatenate([[0.0], np.logspace(-4, 3, 36)])
#: Relative tolerance on gamma = theta**2 of the root of the likelihood's slope.
_GAMMA_RTOL = 1e-13


@dataclass(frozen=True)
class RandomInterceptFit:
    """A fitted random-intercept model :math:`y = X\\beta + Z u + e`.

    Attributes
    ----------
    params : numpy.ndarray
        Fixed effects :math:`\\hat\\beta` (columns of the design).
    cov_params : numpy.ndarray
        Their covariance :math:`\\hat\\sigma^2 (X' \\tilde V^{-1} X)^{-1}`, as ``vcov`` of lme4
        and the fixed-effects block of MixedLM's ``cov_params()``.
    llf : float
        Log-likelihood (REML or ML, with every constant, as MixedLM's and lme4's).
    var_participant, var_residual : float
        :math:`\\hat\\sigma_u^2` and :math:`\\hat\\sigma^2`.
    theta : float
        :math:`\\hat\\sigma_u / \\hat\\sigma`; 0 is a singular fit.
    reml : bool
        Whether the REML criterion was maximised.
    converged : bool
        Whether the maximum was found inside the searched range of theta.
    """

    params: np.ndarray
    cov_params: np.ndarray
    llf: float
    var_participant: float
    var_residual: float
    theta: float
    reml: bool
    converged: bool


def mixed_model_fit(
    y: np.ndarray, exog: np.ndarray, groups: np.ndarray, *, reml: bool = True
) -> RandomInterceptFit:
    """Fit :math:`y = X\\beta + u_{g} + e` with :math:`u_g \\sim N(0, \\sigma_u^2)` per group.

    Parameters
    ----------
    y : numpy.ndarray
        Response, shape ``(n,)``, no NaN.
    exog : numpy.ndarray
        Fixed-effects design :math:`X`, shape ``(n, p)``, full column rank.
    groups : numpy.ndarray
        Integer group codes ``0..G-1`` (the participants), shape ``(n,)``.
    reml : bool
        Maximise the REML criterion (default) or the likelihood.

    Returns
    -------
    RandomInterceptFit

    Notes
    -----
    With :math:`\\gamma = \\theta^2` and :math:`w_g = \\gamma / (1 + n_g \\gamma)`,
    :math:`\\tilde V_g^{-1} = I - w_g 1 1'`, so :math:`A = X'\\tilde V^{-1}X = X'X - \\sum_g
    w_g s_g s_g'` and :math:`b = X'\\tilde V^{-1}y` need only the per-group sums
    :math:`s_g = X_g' 1` and :math:`t_g = 1' y_g`, and since :math:`w_g` depends on the
    group's size only, only their sums over groups of each size. With :math:`\\hat\\beta =
    A^{-1} b`, :math:`r = y'\\tilde V^{-1} y - b'\\hat\\beta`, :math:`\\nu = n` (ML) or
    :math:`n - p` (REML) and :math:`\\hat\\sigma^2 = r / \\nu`, the profiled log-likelihood is

    .. math:: \\ell(\\theta) = -\\tfrac12 \\left[\\nu (1 + \\log 2\\pi\\hat\\sigma^2) +
       \\sum_g \\log(1 + n_g\\gamma) + [\\text{REML}] \\log|A| \\right],

    maximised over :math:`\\theta \\in [0, 10^3]`: on a grid (:data:`_THETA_GRID`), then
    the zero of :math:`d\\ell / d\\gamma` (analytic) between the neighbours of the best grid
    point, by Brent's root finder; when the best is :math:`\\theta = 0` and the slope there
    points outward the fit is singular (:math:`\\hat\\sigma_u = 0`, as lme4's boundary). Each
    evaluation costs :math:`O(p^2)` per distinct group size, whatever the number of groups.

    Examples
    --------
    >>> import numpy as np
    >>> y = np.array([1.0, 1.2, 2.0, 2.4, 0.9, 1.5])
    >>> x = np.column_stack([np.ones(6), [0, 1, 0, 1, 0, 1]])
    >>> fit = mixed_model_fit(y, x, np.array([0, 0, 1, 1, 2, 2]))
    >>> fit.params.round(4).tolist(), round(fit.llf, 4), round(fit.var_participant, 4)
    ([1.3, 0.4], -2.5612, 0.36)
    """
    return _fit(_Moments.of(y, exog, groups), reml=reml)


@dataclass(frozen=True)
class _Moments:
    """The sums a random-intercept likelihood needs, pooled over groups of equal size."""

    n: int
    sizes: np.ndarray  # distinct group sizes m
    counts: np.ndarray  # groups of each size
    xtx: np.ndarray
    xty: np.ndarray
    yty: float
    sxx: np.ndarray  # per size: sum of s_g s_g'
    sxy: np.ndarray  # per size: sum of s_g t_g
    syy: np.ndarray  # per size: sum of t_g^2

    @classmethod
    def of(cls, y: np.ndarray, exog: np.ndarray, groups: np.ndarray) -> _Moments:
        y = np.asarray(y, dtype=float)
        exog = np.asarray(exog, dtype=float)
        groups = np.asarray(groups)
        n_groups = int(groups.max()) + 1
        group_sizes = np.bincount(groups, minlength=n_groups)
        sums_x = np.zeros((n_groups, exog.shape[1]))
        np.add.at(sums_x, groups, exog)
        sums_y = np.bincount(groups, weights=y, minlength=n_groups)
        sizes, size_code = np.unique(group_sizes, return_inverse=True)
        by_size = np.zeros((len(sizes), n_groups))
        by_size[size_code, np.arange(n_groups)] = 1.0
        return cls(
            n=len(y),
            sizes=sizes.astype(float),
            counts=by_size.sum(axis=1),
            xtx=exog.T @ exog,
            xty=exog.T @ y,
            yty=float(y @ y),
            sxx=np.einsum("sg,gi,gj->sij", by_size, sums_x, sums_x),
            sxy=by_size @ (sums_x * sums_y[:, None]),
            syy=by_size @ (sums_y * sums_y),
        )

    def columns(self, keep: Sequence[int]) -> _Moments:
        """The moments of the design restricted to the columns ``keep``."""
        keep = list(keep)
        return _Moments(
            n=self.n,
            sizes=self.sizes,
            counts=self.counts,
            xtx=self.xtx[np.ix_(keep, keep)],
            xty=self.xty[keep],
            yty=self.yty,
            sxx=self.sxx[:, keep][:, :, keep],
            sxy=self.sxy[:, keep],
            syy=self.syy,
        )


def _fit(m: _Moments, *, reml: bool) -> RandomInterceptFit:
    """Maximise the profiled (RE)ML of ``m``: a grid over theta, then the zero of its slope."""
    p = len(m.xty)
    dof = m.n - p if reml else m.n
    sxx = m.sxx.reshape(len(m.sizes), p * p)

    def solve(
        thetas: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        gamma = thetas * thetas
        weights = gamma[:, None] / (1.0 + m.sizes[None, :] * gamma[:, None])
        a = m.xtx[None] - (weights @ sxx).reshape(-1, p, p)
        b = m.xty[None] - weights @ m.sxy
        beta = np.linalg.solve(a, b[:, :, None])[:, :, 0]
        resid = m.yty - weights @ m.syy - np.sum(b * beta, axis=1)
        return a, beta, resid, gamma

    def negative_llf(thetas: np.ndarray) -> np.ndarray:
        a, _, resid, gamma = solve(thetas)
        value = dof * (1.0 + np.log(2.0 * np.pi * np.maximum(resid, 1e-300) / dof))
        value = np.where(resid > 0, value, np.inf) + np.log1p(gamma[:, None] * m.sizes) @ m.counts
        if reml:
            value = value + np.linalg.slogdet(a)[1]
        return 0.5 * value

    def slope(gamma: float) -> float:
        # d/dgamma of the negative log-likelihood: 0.5 [nu r'/r + sum m/(1 + m gamma)
        # + tr(A^-1 A')], with w' = 1/(1 + m gamma)^2, A' = -sum w' S_xx, b' = -sum w' S_xy
        # and r' = -w' S_yy - 2 b' beta + beta' A' beta.
        weights = gamma / (1.0 + m.sizes * gamma)
        dweights = 1.0 / (1.0 + m.sizes * gamma) ** 2
        a = m.xtx - (weights @ sxx).reshape(p, p)
        da = -(dweights @ sxx).reshape(p, p)
        b = m.xty - weights @ m.sxy
        db = -(dweights @ m.sxy)
        inverse = np.linalg.inv(a)
        beta = inverse @ b
        resid = m.yty - float(weights @ m.syy) - float(b @ beta)
        dresid = -float(dweights @ m.syy) - 2.0 * float(db @ beta) + float(beta @ da @ beta)
        value = dof * dresid / resid + float(m.counts @ (m.sizes / (1.0 + m.sizes * gamma)))
        if reml:
            value += float(np.sum(inverse * da))
        return 0.5 * value

    values = negative_llf(_THETA_GRID)
    best = int(np.argmin(values))
    theta = float(_THETA_GRID[best])
    converged = best < len(_THETA_GRID) - 1
    low = float(_THETA_GRID[best - 1]) ** 2 if best > 0 else 0.0
    if converged and not (best == 0 and slope(0.0) >= 0):  # else: a singular fit, theta 0
        # The zero of the slope between the best grid point's neighbours.
        high = float(_THETA_GRID[best + 1]) ** 2
        if slope(low) < 0 < slope(high):
            gamma = scipy.optimize.brentq(slope, low, high, xtol=1e-300, rtol=_GAMMA_RTOL)
            theta = math.sqrt(gamma)
        else:  # not unimodal around the grid's best: minimise the likelihood itself
            found = scipy.optimize.minimize_scalar(
                lambda t: float(negative_llf(np.array([t]))[0]),
                bounds=(math.sqrt(low), math.sqrt(high)),
                method="bounded",
                options={"xatol": 1e-12},
            )
            converged = bool(found.success)
            theta = float(found.x) if found.fun < values[best] else theta
    a, beta, resid, gamma = solve(np.array([theta]))
    sigma2 = float(resid[0]) / dof
    return RandomInterceptFit(
        params=beta[0],
        cov_params=sigma2 * np.linalg.inv(a[0]),
        llf=-float(negative_llf(np.array([theta]))[0]),
        var_participant=float(gamma[0]) * sigma2,
        var_residual=sigma2,
        theta=theta,
        reml=reml,
        converged=converged,
    )


@dataclass(frozen=True)
class MixedModels:
    """The three tidy frames of :func:`mixed_model_table`.

    Attributes
    ----------
    models : pandas.DataFrame
        One row per measure: the model, its fit and the likelihood-ratio test.
    emmeans : pandas.DataFrame
        One row per measure and condition: the estimated marginal mean and its CI.
    contrasts : pandas.DataFrame
        One row per measure and pair of conditions.
    """

    models: pd.DataFrame
    emmeans: pd.DataFrame
    contrasts: pd.DataFrame


_MODEL_COLUMNS = {
    "measure": "str",
    "unit": "str",
    "n_obs": "int64",
    "n_participants": "int64",
    "formula": "str",
    "lme4_formula": "str",
    "lme4_null_formula": "str",
    "lrt_chi2": "float64",
    "lrt_df": "Int64",
    "lrt_p": "float64",
    "loglik_ml_full": "float64",
    "loglik_ml_null": "float64",
    "var_participant": "float64",
    "var_residual": "float64",
    "converged": "bool",
    "note": "object",
}
_EMM_COLUMNS = ["measure", "condition", "estimate", "se", "ci_low", "ci_high"]
_CONTRAST_COLUMNS = ["measure", "a", "b", "estimate", "se", "z", "p", "p_holm"]


def mixed_model_table(
    data: pd.DataFrame,
    dvs: Sequence[str] | str,
    *,
    within: str = "condition",
    subject: str = "participant",
    covariates: Sequence[str] = (),
    unit: str = "row",
) -> MixedModels:
    """Linear mixed model of each measure: condition fixed, a random intercept per subject.

    Parameters
    ----------
    data : pandas.DataFrame
        Long-format data, one row per observation (a response, a trial); rows are not
        averaged. A row missing the measure, the subject, the condition or a covariate is
        left out of that measure's model.
    dvs : sequence of str
        Numeric columns, one model each.
    within : str
        Column with the condition (the fixed effect tested). A categorical column keeps its
        category order; otherwise levels are sorted. Levels without data for a measure are
        left out of its model.
    subject : str
        Column with the participant (the random intercept).
    covariates : sequence of str
        Categorical columns entered as further fixed effects in both models (hcbench: the
        scenario of a trial); one with a single level in a measure's rows is left out of
        that model (its formulas say so).
    unit : str
        What a row is (``"response"``, ``"trial"``), copied to the ``unit`` column.

    Returns
    -------
    MixedModels
        ``models``, one row per measure:

        * ``measure``, ``unit``; ``n_obs`` (rows fitted) and ``n_participants``.
        * ``formula``: the statsmodels formula (``smf.mixedlm(formula, data,
          groups=subject)``); ``lme4_formula`` and ``lme4_null_formula``: the same model
          and the model without the condition in ``lme4::lmer`` syntax.
        * ``lrt_chi2``, ``lrt_df``, ``lrt_p``: likelihood-ratio test of the condition,
          :math:`\\chi^2 = 2(\\ell_1 - \\ell_0)` of the two models fitted by maximum
          likelihood (REML likelihoods of models with different fixed effects do not
          compare), :math:`df = k - 1` for :math:`k` conditions, :math:`p = P(\\chi^2_{df}
          > \\chi^2)`.
        * ``loglik_ml_full``, ``loglik_ml_null``: :math:`\\ell_1, \\ell_0`, lme4's
          ``logLik(..., REML = FALSE)``.
        * ``var_participant``, ``var_residual``: REML estimates of :math:`\\sigma_u^2` and
          :math:`\\sigma^2`.
        * ``converged``: the maxima were found; ``note``: why a row is NaN, or what to know
          about its numbers (a singular fit, one observation per participant); None when
          there is nothing to say.

        ``emmeans``, one row per measure and condition (from the REML fit): ``estimate``,
        the fixed-effect prediction of the condition, averaged with equal weights over the
        levels of each covariate (emmeans' default); ``se`` :math:`= \\sqrt{L \\hat\\Sigma
        L'}` from the fixed-effects covariance; ``ci_low``, ``ci_high`` :math:`=
        \\text{estimate} \\mp z_{0.975}\\, se` (normal quantile, emmeans' ``lmer.df =
        "asymptotic"``).

        ``contrasts``, one row per measure and pair :math:`(a, b)`, ``a`` before ``b`` in
        level order (from the REML fit): ``estimate`` = EMM(a) - EMM(b), ``se``, ``z`` =
        estimate / se, ``p`` two-sided normal, ``p_holm`` Holm-adjusted over the pairs of
        the measure (emmeans ``pairs(..., adjust = "holm")``).

    Notes
    -----
    Unlike :func:`analysis.stats.rm_anova_table`, a participant missing a condition is
    kept: the model uses every observation, and ``n_participants`` counts everyone with at
    least one. The fits are exact profiled (RE)ML (:func:`mixed_model_fit`), the numbers
    of statsmodels' ``MixedLM`` and lme4's ``lmer``. A measure that cannot be fitted gets a
    row of NaN with the reason in ``note``; it never raises once the columns exist.

    Examples
    --------
    >>> import pandas as pd
    >>> df = pd.DataFrame(
    ...     {
    ...         "participant": [1, 1, 1, 2, 2, 2, 3, 3, 3, 4, 4, 4, 5, 5],
    ...         "condition": ["SNL", "TDP", "CADRL"] * 4 + ["SNL", "TDP"],
    ...         "warmth": [0.4, 0.5, 0.2, 0.6, 0.6, 0.3, 0.5, 0.7, 0.3, 0.4, 0.6, 0.1,
    ...                    0.5, 0.6],
    ...     }
    ... )
    >>> res = mixed_model_table(df, ["warmth"], unit="response")
    >>> res.models[["measure", "n_obs", "n_participants", "lrt_df"]]
      measure  n_obs  n_participants  lrt_df
    0  warmth     14               5       2
    >>> float(res.models.at[0, "lrt_chi2"].round(3)), float(res.models.at[0, "lrt_p"].round(7))
    (27.18, 1.3e-06)
    >>> res.emmeans[["condition", "estimate", "se"]].round(3)
      condition  estimate     se
    0     CADRL     0.227  0.039
    1       SNL     0.480  0.036
    2       TDP     0.600  0.036
    """
    dvs = [dvs] if isinstance(dvs, str) else list(dvs)
    covariates = list(covariates)
    require_columns(data, [subject, within, *covariates, *dvs], name="data")
    subjects = pd.factorize(data[subject])[0]
    factors = [_Codes.of(data[column]) for column in (within, *covariates)]
    models, emmeans, contrasts = [], [], []
    for dv in dvs:
        try:
            y = data[dv].to_numpy(dtype="float64", na_value=np.nan)
        except (TypeError, ValueError) as exc:
            raise TypeError(f"column {dv!r} must be numeric") from exc
        row, emm, pairs = _one_measure(dv, y, subjects, factors, covariates, within, subject)
        models.append({**row, "unit": unit})
        emmeans.append(emm)
        contrasts.append(pairs)
    return MixedModels(
        models=pd.DataFrame(models, columns=list(_MODEL_COLUMNS)).astype(_MODEL_COLUMNS),
        emmeans=_concat(emmeans, _EMM_COLUMNS),
        contrasts=_concat(contrasts, _CONTRAST_COLUMNS),
    )


@dataclass(frozen=True)
class _Codes:
    """A categorical column as integer codes (-1: missing) and its levels in order."""

    codes: np.ndarray
    levels: list[Any]

    @classmethod
    def of(cls, column: pd.Series) -> _Codes:
        # A categorical column keeps its category order; other columns are sorted.
        if isinstance(column.dtype, pd.CategoricalDtype):
            return cls(column.cat.codes.to_numpy(), list(column.cat.categories))
        codes, levels = pd.factorize(column, sort=True)
        return cls(codes, list(levels))

    def observed(self, rows: np.ndarray) -> tuple[np.ndarray, list[Any]]:
        """Codes of ``rows`` renumbered over the levels they use, and those levels."""
        present, codes = np.unique(self.codes[rows], return_inverse=True)
        return codes, [self.levels[i] for i in present]


def _concat(parts: list[dict[str, Any]], columns: list[str]) -> pd.DataFrame:
    """One frame of the measures' columns (an empty one with the columns if none)."""
    parts = [part for part in parts if part]
    if not parts:
        return pd.DataFrame({c: pd.Series(dtype="float64") for c in columns})
    return pd.DataFrame({c: np.concatenate([part[c] for part in parts]) for c in columns})


def _dummies(codes: np.ndarray, n_levels: int) -> np.ndarray:
    """Treatment coding: a column for every level but the first (as patsy's ``C()``)."""
    return np.eye(n_levels)[codes][:, 1:]


def _one_measure(
    dv: str,
    y: np.ndarray,
    subjects: np.ndarray,
    factors: list[_Codes],
    covariates: list[str],
    within: str,
    subject: str,
) -> tuple[dict[str, Any], dict[str, Any], dict[str, Any]]:
    """The model row, EMM columns and contrast columns of one measure."""
    rows = np.isfinite(y) & (subjects >= 0)
    for factor in factors:
        rows &= factor.codes >= 0
    y = y[rows]
    groups = np.unique(subjects[rows], return_inverse=True)[1]
    condition_codes, conditions = factors[0].observed(rows)
    observed = [factor.observed(rows) for factor in factors[1:]]
    used = [i for i, (_, levels) in enumerate(observed) if len(levels) > 1]
    names = [covariates[i] for i in used]
    fixed = "".join(f" + {c}" for c in names)
    row: dict[str, Any] = {
        "measure": dv,
        "n_obs": len(y),
        "n_participants": int(groups.max()) + 1 if len(y) else 0,
        "formula": f"{dv} ~ C({within})" + "".join(f" + C({c})" for c in names),
        "lme4_formula": f"{dv} ~ {within}{fixed} + (1 | {subject})",
        "lme4_null_formula": f"{dv} ~ {fixed[3:] if names else '1'} + (1 | {subject})",
        "lrt_chi2": np.nan,
        "lrt_df": pd.NA,
        "lrt_p": np.nan,
        "loglik_ml_full": np.nan,
        "loglik_ml_null": np.nan,
        "var_participant": np.nan,
        "var_residual": np.nan,
        "converged": False,
        "note": None,
    }
    empty: tuple[dict[str, Any], dict[str, Any]] = ({}, {})
    k = len(conditions)
    if k < 2:
        row["note"] = f"fewer than 2 conditions with data ({k})"
        return row, *empty
    if row["n_participants"] < 2:
        row["note"] = f"fewer than 2 participants with data ({row['n_participants']})"
        return row, *empty
    covariate_columns = [_dummies(*observed[i][:1], len(observed[i][1])) for i in used]
    exog = np.column_stack([np.ones(len(y)), _dummies(condition_codes, k), *covariate_columns])
    moments = _Moments.of(y, exog, groups)
    row["note"] = _problem(moments)
    if row["note"] is not None:
        return row, *empty
    reml = _fit(moments, reml=True)
    full = _fit(moments, reml=False)
    null = _fit(moments.columns([0, *range(k, exog.shape[1])]), reml=False)
    chi2 = max(2.0 * (full.llf - null.llf), 0.0)
    row.update(
        lrt_chi2=chi2,
        lrt_df=k - 1,
        lrt_p=float(scipy.stats.chi2.sf(chi2, k - 1)),
        loglik_ml_full=full.llf,
        loglik_ml_null=null.llf,
        var_participant=reml.var_participant,
        var_residual=reml.var_residual,
        converged=reml.converged and full.converged and null.converged,
        note=_fit_note(reml, full, null, moments),
    )
    # EMMs: the intercept, the condition's dummy, each covariate averaged over its levels.
    weights = np.zeros((k, exog.shape[1]))
    weights[:, 0] = 1.0
    weights[1:, 1:k] = np.eye(k - 1)
    column = k
    for i in used:
        n_levels = len(observed[i][1])
        weights[:, column : column + n_levels - 1] = 1.0 / n_levels
        column += n_levels - 1
    estimate, se = _linear(weights, reml)
    emm = {
        "measure": [dv] * k,
        "condition": conditions,
        "estimate": estimate,
        "se": se,
        "ci_low": estimate - _Z95 * se,
        "ci_high": estimate + _Z95 * se,
    }
    pairs = list(itertools.combinations(range(k), 2))
    difference, difference_se = _linear(np.array([weights[i] - weights[j] for i, j in pairs]), reml)
    with np.errstate(divide="ignore", invalid="ignore"):
        z = difference / difference_se
    p = 2.0 * scipy.stats.norm.sf(np.abs(z))
    contrasts = {
        "measure": [dv] * len(pairs),
        "a": [conditions[i] for i, _ in pairs],
        "b": [conditions[j] for _, j in pairs],
        "estimate": difference,
        "se": difference_se,
        "z": z,
        "p": p,
        "p_holm": holm(p),
    }
    return row, emm, contrasts


def _linear(weights: np.ndarray, fit: RandomInterceptFit) -> tuple[np.ndarray, np.ndarray]:
    """Linear combinations :math:`L\\hat\\beta` of the fixed effects and their SEs."""
    variance = np.einsum("ij,jk,ik->i", weights, fit.cov_params, weights)
    return weights @ fit.params, np.sqrt(variance)


def _problem(m: _Moments) -> str | None:
    """Why a measure's model cannot be fitted, or None."""
    p = len(m.xty)
    if m.n <= p:
        return f"{m.n} observations for {p} fixed effects: too few to fit"
    eigenvalues = np.linalg.eigvalsh(m.xtx)
    if eigenvalues[0] <= 1e-10 * eigenvalues[-1]:
        return "the fixed effects are confounded (the conditions and the covariates overlap)"
    ols_resid = m.yty - float(m.xty @ np.linalg.solve(m.xtx, m.xty))
    if ols_resid <= 1e-12 * max(m.yty, 1e-300):
        return "zero residual variance"
    return None


def _fit_note(
    reml: RandomInterceptFit,
    full: RandomInterceptFit,
    null: RandomInterceptFit,
    moments: _Moments,
) -> str | None:
    notes = []
    if not (reml.converged and full.converged and null.converged):
        notes.append(
            "the likelihood maximum was not found inside the search range of the participant "
            "variance; do not read the numbers"
        )
    if moments.sizes.max() == 1:
        notes.append(
            "every participant has one observation: the participant variance is not "
            "separated from the residual"
        )
    elif reml.theta == 0.0:
        notes.append(
            "singular fit: the participant variance is estimated at 0 (lme4's isSingular); "
            "the estimates are those of a linear regression"
        )
    return "; ".join(notes) or None


def holm(p_values: np.ndarray) -> np.ndarray:
    """Holm-adjusted p-values (step-down, monotone, at most 1; NaN stays NaN).

    Examples
    --------
    >>> holm(np.array([0.01, 0.04, 0.03]))
    array([0.03, 0.06, 0.06])
    """
    p = np.asarray(p_values, dtype=float)
    out = np.full_like(p, np.nan)
    finite = np.flatnonzero(np.isfinite(p))
    m = len(finite)
    if m == 0:
        return out
    order = finite[np.argsort(p[finite], kind="stable")]
    scaled = (m - np.arange(m)) * p[order]
    out[order] = np.minimum(np.maximum.accumulate(scaled), 1.0)
    return out
