"""Inferential and descriptive statistics for a within-subject navigation study.

Every function takes a long-format :class:`pandas.DataFrame` (one row per observation) plus the
names of the columns to use, and returns a tidy DataFrame (one row per metric, pair or level).
Defaults fit hcbench exports: participants are in ``"participant"`` and the navigation method is
in ``"condition"``. This module chooses the data that goes in (missing data, repeated rows,
unused levels) and names the output columns. The one-way tests are computed in closed form with
numpy and scipy, giving the numbers pingouin gives (the tests compare them with pingouin,
statsmodels and scipy) without its per-call overhead: the full statistics of a 20-participant
study take a fraction of a second, those of 20,000 participants seconds (``bench/statistics.py``).
P-value adjustment uses :func:`pingouin.multicomp`; the sample size for a target power is
:mod:`analysis.power`.

Shared conventions
------------------
* **Repeated rows.** A participant may contribute several rows to one condition (e.g. two
  scenarios in one block). The repeated-measures functions first average them, so each
  participant has one value per condition (see :func:`aggregate_repeats`).
* **Levels without data.** A condition in which a metric was never observed (e.g. HH, the
  human-human control, has no robot-centered metrics) is left out of that metric's analysis.
* **Complete cases.** Among the remaining conditions, a participant missing any of them for a
  metric is dropped *for that metric only* (as pingouin, JASP and SPSS do); ``n_subjects`` says
  how many were kept.
* **Degenerate input never raises** once the columns exist: a metric that cannot be analysed
  gets a row of NaN with the reason in ``note``.

The table functions map to the reference paper as follows: :func:`anova_table` is Table I,
:func:`descriptives` is Table II (and the data of Fig. 3), :func:`correlation_table` is
Table III. See ``docs/statistics.md``.
"""

from __future__ import annotations

import functools
import itertools
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import pandas as pd
import pingouin as pg
import scipy.stats

from analysis._checks import require_columns

__all__ = [
    "CORRELATION_UNITS",
    "aggregate_repeats",
    "anova_table",
    "correlation_table",
    "demographics",
    "descriptives",
    "friedman_table",
    "posthoc_table",
    "rm_anova_table",
]

# --------------------------------------------------------------------------------------------
# Input helpers
# --------------------------------------------------------------------------------------------


def _as_float(series: pd.Series) -> pd.Series:
    """``series`` as float64 (bools and nullable ints allowed), or TypeError."""
    try:
        return series.astype("float64")
    except (TypeError, ValueError) as exc:
        raise TypeError(f"column {series.name!r} must be numeric") from exc


def _dv_list(dvs: Sequence[str] | str) -> list[str]:
    # A bare string would otherwise be iterated character by character.
    return [dvs] if isinstance(dvs, str) else list(dvs)


def aggregate_repeats(
    data: pd.DataFrame,
    dvs: Sequence[str],
    *,
    within: str = "condition",
    subject: str = "participant",
) -> pd.DataFrame:
    """Average repeated rows so each subject has one row per level of ``within``.

    Parameters
    ----------
    data : pandas.DataFrame
        Long-format data, possibly with several rows per subject and level.
    dvs : sequence of str
        Numeric columns to average.
    within : str
        Column with the within-subject factor (the condition).
    subject : str
        Column with the subject identifier.

    Returns
    -------
    pandas.DataFrame
        Columns ``subject``, ``within`` and every column of ``dvs``: one row per subject and
        observed level. Each value is the mean of the non-missing values of that cell
        (:math:`\\bar{y}_{sj} = \\frac{1}{m_{sj}} \\sum_t y_{sjt}` over the :math:`m_{sj}`
        non-missing rows), or NaN if the cell has none. Rows with a missing subject or level are
        ignored. A categorical ``within`` keeps its categories (and their order).

    Examples
    --------
    >>> import pandas as pd
    >>> from analysis.stats import aggregate_repeats
    >>> trials = pd.DataFrame(
    ...     {
    ...         "participant": [1, 1, 1, 2, 2],
    ...         "condition": ["SNL", "SNL", "TDP", "SNL", "TDP"],
    ...         "R_dist": [0.9, 1.0, 0.8, None, 0.7],
    ...     }
    ... )
    >>> aggregate_repeats(trials, ["R_dist"])
       participant condition  R_dist
    0            1       SNL    0.95
    1            1       TDP    0.80
    2            2       SNL     NaN
    3            2       TDP    0.70
    """
    dvs = _dv_list(dvs)
    require_columns(data, [subject, within, *dvs], name="data")
    frame = data[[subject, within]].copy()
    for dv in dvs:
        frame[dv] = _as_float(data[dv])
    frame = frame.dropna(subset=[subject, within])
    return frame.groupby([subject, within], observed=True, sort=True)[dvs].mean().reset_index()


def _complete_wides(
    data: pd.DataFrame, dvs: Sequence[str] | str, within: str, subject: str
) -> list[tuple[str, pd.DataFrame]]:
    """Each dv, in the order given, with its subjects × levels table, once the columns are
    checked: repeated rows averaged (as :func:`aggregate_repeats`), levels without data left
    out, subjects with a missing level dropped (complete cases). Built with bincount, once per
    call for all dvs; the input of the repeated-measures tables."""
    dvs = _dv_list(dvs)
    require_columns(data, [subject, within, *dvs], name="data")
    frame = data.loc[data[subject].notna() & data[within].notna()]
    subject_codes, subjects = pd.factorize(frame[subject], sort=True)
    levels_of = frame[within]
    if isinstance(levels_of.dtype, pd.CategoricalDtype):
        level_codes, levels = levels_of.cat.codes.to_numpy(), levels_of.cat.categories
    else:
        level_codes, levels = pd.factorize(levels_of, sort=True)
    n_cells = len(subjects) * len(levels)
    cell = subject_codes * len(levels) + level_codes
    wides = {}
    for dv in dvs:
        values = _as_float(frame[dv]).to_numpy()
        present = ~np.isnan(values)
        sums = np.bincount(cell[present], weights=values[present], minlength=n_cells)
        counts = np.bincount(cell[present], minlength=n_cells)
        with np.errstate(invalid="ignore", divide="ignore"):
            means = (sums / counts).reshape(len(subjects), len(levels))
        observed = ~np.isnan(means).all(axis=0)  # levels where dv was never observed: out
        means = means[:, observed]
        complete = ~np.isnan(means).any(axis=1)  # complete cases
        wides[dv] = pd.DataFrame(
            means[complete],
            index=pd.Index(subjects[complete], name=subject),
            columns=pd.Index(list(levels[observed]), name=within),
        )
    return [(dv, wides[dv]) for dv in dvs]


def _rm_problem(wide: pd.DataFrame) -> str | None:
    """Reason a repeated-measures test cannot run on ``wide``, or None."""
    if wide.shape[1] < 2:
        return f"fewer than 2 conditions with data ({wide.shape[1]})"
    if wide.shape[0] < 2:
        return f"fewer than 2 subjects with complete data ({wide.shape[0]})"
    return None


# --------------------------------------------------------------------------------------------
# Table I: one-way ANOVA
# --------------------------------------------------------------------------------------------


def anova_table(
    data: pd.DataFrame, dvs: Sequence[str], *, between: str = "condition"
) -> pd.DataFrame:
    """One-way between-groups ANOVA of each metric (the paper's Table I).

    Each row of ``data`` is treated as an independent observation, as in the reference paper.
    For a within-subject design prefer :func:`rm_anova_table`; this table exists to reproduce
    the published analysis.

    Parameters
    ----------
    data : pandas.DataFrame
        Long-format data, one row per observation (e.g. per participant and condition; average
        repeated rows first with :func:`aggregate_repeats` if they should not count twice).
    dvs : sequence of str
        Numeric columns to analyse, one ANOVA each.
    between : str
        Column with the grouping factor.

    Returns
    -------
    pandas.DataFrame
        One row per metric:

        * ``metric``: name of the column of ``dvs``.
        * ``sum_sq``: between-groups sum of squares,
          :math:`SS_b = \\sum_j n_j (\\bar{y}_j - \\bar{y})^2`.
        * ``df_between``: :math:`k - 1`, with :math:`k` the number of groups with data.
        * ``df_within``: :math:`N - k`.
        * ``F``: :math:`F = \\frac{SS_b / (k - 1)}{SS_w / (N - k)}` with
          :math:`SS_w = \\sum_j \\sum_i (y_{ij} - \\bar{y}_j)^2`.
        * ``p``: :math:`P(F_{k-1, N-k} > F)`.
        * ``eta2``: :math:`\\eta^2 = SS_b / (SS_b + SS_w)` (equal to partial and generalized
          eta-squared in a one-way design).
        * ``n``: :math:`N`, the observations used for this metric (rows with the metric and
          the group both present).
        * ``note``: why the row is NaN; missing (NA) when the row is fine.

    Notes
    -----
    Missing values are dropped per metric, so ``n`` can differ between rows. Groups without
    observations (including unused categories) are not counted in :math:`k`. The numbers
    of :func:`pingouin.anova` (``detailed=True``), computed directly.

    Examples
    --------
    >>> import pandas as pd
    >>> from analysis.stats import anova_table
    >>> df = pd.DataFrame(
    ...     {
    ...         "condition": ["SNL"] * 3 + ["TDP"] * 3 + ["CADRL"] * 3,
    ...         "warmth": [0.4, 0.5, 0.6, 0.5, 0.6, 0.7, 0.1, 0.2, 0.3],
    ...     }
    ... )
    >>> anova_table(df, ["warmth"]).round(3).drop(columns="note")
       metric  sum_sq  df_between  df_within     F      p   eta2  n
    0  warmth    0.26           2          6  13.0  0.007  0.812  9
    """
    dvs = _dv_list(dvs)
    require_columns(data, [between, *dvs], name="data")
    rows = []
    for dv in dvs:
        frame = pd.DataFrame({between: data[between], dv: _as_float(data[dv])}).dropna()
        n = len(frame)
        group_codes = pd.factorize(frame[between])[0]
        k = int(group_codes.max()) + 1 if n else 0
        row: dict[str, Any] = {
            "metric": dv,
            "sum_sq": np.nan,
            "df_between": np.nan,
            "df_within": np.nan,
            "F": np.nan,
            "p": np.nan,
            "eta2": np.nan,
            "n": n,
            "note": None,
        }
        if k < 2:
            row["note"] = f"fewer than 2 groups with data ({k})"
        elif n - k < 1:
            row["note"] = "no within-group degrees of freedom (one observation per group)"
        elif _groups_are_constant(frame[dv].to_numpy(), group_codes):
            row["note"] = "zero within-group variance"
        else:
            row.update(_oneway_anova(frame[dv].to_numpy(), group_codes))
        rows.append(row)
    out = pd.DataFrame(rows)
    return out.astype({"df_between": "Int64", "df_within": "Int64", "n": "int64", "note": "str"})


def _oneway_anova(values: np.ndarray, group_codes: np.ndarray) -> dict[str, Any]:
    """Between-groups sums of squares, F, p and eta² (what :func:`pingouin.anova` reports)."""
    counts = np.bincount(group_codes)
    means = np.bincount(group_codes, values) / counts
    ss_between = float(np.sum(counts * (means - values.mean()) ** 2))
    ss_within = float(np.sum((values - means[group_codes]) ** 2))
    df_between, df_within = len(counts) - 1, len(values) - len(counts)
    f_value = (ss_between / df_between) / (ss_within / df_within)
    return {
        "sum_sq": ss_between,
        "df_between": df_between,
        "df_within": df_within,
        "F": f_value,
        "p": float(scipy.stats.f.sf(f_value, df_between, df_within)),
        "eta2": ss_between / (ss_between + ss_within),
    }


def _groups_are_constant(values: np.ndarray, group_codes: np.ndarray) -> bool:
    """True when every group holds a single distinct value (no within-group variance)."""
    order = np.argsort(group_codes, kind="stable")
    starts = np.flatnonzero(np.r_[True, np.diff(group_codes[order]) != 0])
    ordered = values[order]
    return bool(
        np.all(np.maximum.reduceat(ordered, starts) == np.minimum.reduceat(ordered, starts))
    )


# --------------------------------------------------------------------------------------------
# Repeated-measures ANOVA and Friedman
# --------------------------------------------------------------------------------------------


def rm_anova_table(
    data: pd.DataFrame,
    dvs: Sequence[str],
    *,
    within: str = "condition",
    subject: str = "participant",
) -> pd.DataFrame:
    """One-way repeated-measures ANOVA of each metric, with sphericity checks.

    Parameters
    ----------
    data : pandas.DataFrame
        Long-format data. Several rows per subject and condition are averaged first.
    dvs : sequence of str
        Numeric columns to analyse, one ANOVA each.
    within : str
        Column with the within-subject factor (the condition).
    subject : str
        Column with the subject identifier.

    Returns
    -------
    pandas.DataFrame
        One row per metric:

        * ``metric``: name of the column of ``dvs``.
        * ``F``: :math:`F = \\frac{SS_c / (k - 1)}{SS_e / ((n - 1)(k - 1))}` where
          :math:`SS_c = n \\sum_j (\\bar{y}_{\\cdot j} - \\bar{y})^2` is the condition sum of
          squares and :math:`SS_e = SS_{total} - SS_c - k \\sum_s (\\bar{y}_{s \\cdot} -
          \\bar{y})^2` the residual once subject means are removed.
        * ``df1``, ``df2``: :math:`k - 1` and :math:`(n - 1)(k - 1)`.
        * ``p``: uncorrected p-value, :math:`P(F_{df1, df2} > F)`.
        * ``p_gg``: Greenhouse–Geisser corrected p-value,
          :math:`P(F_{\\varepsilon df1, \\varepsilon df2} > F)`.
        * ``eps_gg``: Greenhouse–Geisser :math:`\\hat\\varepsilon =
          \\operatorname{tr}(M)^2 / ((k - 1) \\operatorname{tr}(M^2))`, with :math:`M` the
          covariance matrix of orthonormal contrasts; 1 means perfect sphericity.
        * ``sphericity``: True if Mauchly's test is not significant at 0.05 (always True for
          two conditions).
        * ``W_mauchly``, ``p_mauchly``: Mauchly's W and its p-value (NaN for two conditions,
          where sphericity holds trivially).
        * ``np2``: partial eta-squared, :math:`\\eta_p^2 = SS_c / (SS_c + SS_e)`.
        * ``n_subjects``: :math:`n`, subjects with complete data for this metric.
        * ``note``: why the row is NaN; missing (NA) when the row is fine.

        :math:`k` is the number of conditions in which the metric was observed.

    Notes
    -----
    Missing data: complete cases per metric. Conditions where the metric is entirely missing
    (e.g. HH for robot metrics) are left out, then any subject missing one of the remaining
    conditions is dropped for this metric only. Repeated rows of one subject in one condition
    are averaged before the test. The numbers of :func:`pingouin.rm_anova`
    (``correction=True``, ``effsize="np2"``), computed directly: epsilon and Mauchly's test
    from the covariance of orthonormal (Helmert) contrasts, Mauchly's p with R's
    second-order term.

    Examples
    --------
    >>> import pandas as pd
    >>> from analysis.stats import rm_anova_table
    >>> df = pd.DataFrame(
    ...     {
    ...         "participant": [1, 1, 1, 2, 2, 2, 3, 3, 3, 4, 4, 4],
    ...         "condition": ["SNL", "TDP", "CADRL"] * 4,
    ...         "warmth": [0.4, 0.5, 0.2, 0.6, 0.6, 0.3, 0.5, 0.7, 0.3, 0.4, 0.6, 0.1],
    ...     }
    ... )
    >>> res = rm_anova_table(df, ["warmth"])
    >>> res[["metric", "F", "df1", "df2", "p", "np2", "n_subjects"]].round(4)
       metric        F  df1  df2       p     np2  n_subjects
    0  warmth  40.3846    2    6  0.0003  0.9309           4
    """
    rows = []
    for dv, wide in _complete_wides(data, dvs, within, subject):
        row: dict[str, Any] = {
            "metric": dv,
            "F": np.nan,
            "df1": np.nan,
            "df2": np.nan,
            "p": np.nan,
            "p_gg": np.nan,
            "eps_gg": np.nan,
            "sphericity": pd.NA,
            "W_mauchly": np.nan,
            "p_mauchly": np.nan,
            "np2": np.nan,
            "n_subjects": wide.shape[0],
            "note": _rm_problem(wide),
        }
        if row["note"] is None and _residual_is_zero(wide):
            row["note"] = "zero residual variance"
        if row["note"] is None:
            row.update(_rm_anova(wide.to_numpy(dtype=float)))
        rows.append(row)
    out = pd.DataFrame(rows)
    return out.astype(
        {
            "df1": "Int64",
            "df2": "Int64",
            "sphericity": "boolean",
            "n_subjects": "int64",
            "note": "str",
        }
    )


def _rm_anova(values: np.ndarray) -> dict[str, Any]:
    """One-way repeated-measures ANOVA of a complete subjects × conditions array.

    The quantities of :func:`pingouin.rm_anova` (``correction=True``, ``effsize="np2"``):
    sums of squares, F, Greenhouse-Geisser epsilon and corrected p from the covariance of
    orthonormal contrasts, and Mauchly's test with R's second-order p-value.
    """
    n, k = values.shape
    grand = values.mean()
    ss_conditions = n * float(np.sum((values.mean(axis=0) - grand) ** 2))
    ss_subjects = k * float(np.sum((values.mean(axis=1) - grand) ** 2))
    ss_error = float(np.sum((values - grand) ** 2)) - ss_conditions - ss_subjects
    df1, df2 = k - 1, (n - 1) * (k - 1)
    f_value = (ss_conditions / df1) / (ss_error / df2)
    p = float(scipy.stats.f.sf(f_value, df1, df2))
    out: dict[str, Any] = {
        "F": f_value,
        "df1": df1,
        "df2": df2,
        "p": p,
        "np2": ss_conditions / (ss_conditions + ss_error),
    }
    if k == 2:
        # Two conditions: one contrast, so sphericity holds and epsilon is 1.
        return {**out, "p_gg": p, "eps_gg": 1.0, "sphericity": True}
    contrasts = _orthonormal_contrasts(k)
    m = contrasts.T @ np.cov(values, rowvar=False) @ contrasts
    eps = min(float(np.trace(m) ** 2 / ((k - 1) * np.trace(m @ m))), 1.0)
    w, p_mauchly = _mauchly(m, n - 1, k)
    p_gg = scipy.stats.f.sf(f_value, max(df1 * eps, 1.0), max(df2 * eps, 1.0))
    return {
        **out,
        "p_gg": float(p_gg),
        "eps_gg": eps,
        "sphericity": bool(p_mauchly > 0.05),
        "W_mauchly": w,
        "p_mauchly": p_mauchly,
    }


def _orthonormal_contrasts(k: int) -> np.ndarray:
    """(k, k-1) Helmert contrasts scaled to unit length; orthogonal to the constant.

    Epsilon and Mauchly's W depend on the contrast space only, not on the basis chosen.
    """
    contrasts = np.zeros((k, k - 1))
    for j in range(1, k):
        contrasts[:j, j - 1] = 1.0
        contrasts[j, j - 1] = -float(j)
        contrasts[:, j - 1] /= math.sqrt(j * (j + 1))
    return contrasts


def _mauchly(m: np.ndarray, df_resid: int, k: int) -> tuple[float, float]:
    """Mauchly's W and p from the contrast covariance ``m`` (as R's ``mauchly.test``)."""
    d = m.shape[0]
    sign, logdet = np.linalg.slogdet(m)
    # With fewer subjects than contrasts m is singular (W = 0); rounding would otherwise leave
    # a tiny positive determinant and a meaningless p-value.
    singular = sign <= 0 or df_resid < d
    log_w = -math.inf if singular else logdet - d * math.log(np.trace(m) / d)
    w = math.exp(log_w)
    ddof = d * (d + 1) / 2 - 1
    f = 1 - (2 * d**2 + d + 2) / (6 * d * df_resid)
    # R (and pingouin) use the number of conditions k, not d, in this second-order term.
    w2 = (
        (d + 2)
        * (d - 1)
        * (d - 2)
        * (2 * d**3 + 6 * d**2 + 3 * k + 2)
        / (288 * (df_resid * d * f) ** 2)
    )
    chi_sq = -df_resid * f * log_w
    p1 = scipy.stats.chi2.sf(chi_sq, ddof)
    p2 = scipy.stats.chi2.sf(chi_sq, ddof + 4)
    return w, float(p1 + w2 * (p2 - p1))


def _residual_is_zero(wide: pd.DataFrame) -> bool:
    """True if subject + condition effects explain ``wide`` exactly (no error term)."""
    values = wide.to_numpy()
    resid = values - values.mean(axis=1, keepdims=True) - values.mean(axis=0) + values.mean()
    return bool(np.allclose(resid, 0.0, atol=1e-12 * max(1.0, np.abs(values).max())))


def friedman_table(
    data: pd.DataFrame,
    dvs: Sequence[str],
    *,
    within: str = "condition",
    subject: str = "participant",
) -> pd.DataFrame:
    """Friedman test of each metric, with Kendall's coefficient of concordance.

    The rank-based counterpart of :func:`rm_anova_table`, for ordinal or non-normal metrics.

    Parameters
    ----------
    data : pandas.DataFrame
        Long-format data. Several rows per subject and condition are averaged first.
    dvs : sequence of str
        Numeric columns to analyse.
    within : str
        Column with the within-subject factor (the condition).
    subject : str
        Column with the subject identifier.

    Returns
    -------
    pandas.DataFrame
        One row per metric:

        * ``metric``: name of the column of ``dvs``.
        * ``Q``: Friedman chi-square statistic corrected for ties,
          :math:`Q = n (k - 1) W`.
        * ``df``: :math:`k - 1`.
        * ``p``: :math:`P(\\chi^2_{k-1} > Q)`.
        * ``W``: Kendall's W corrected for ties,
          :math:`W = \\frac{12 \\sum_j R_j^2 - 3 n^2 k (k + 1)^2}{n^2 k (k^2 - 1) - n T}`,
          with :math:`R_j` the rank sum of condition :math:`j` (ranks within subject) and
          :math:`T = \\sum_s \\sum_g (t_g^3 - t_g)` over groups of tied values. 0 = no
          agreement between subjects on the ordering of conditions, 1 = full agreement.
        * ``n_subjects``: :math:`n`, subjects with complete data for this metric.
        * ``note``: why the row is NaN; missing (NA) when the row is fine.

    Notes
    -----
    Same missing-data policy as :func:`rm_anova_table` (complete cases per metric, conditions
    without data left out, repeated rows averaged). The numbers of :func:`pingouin.friedman`
    (``method="chisq"``), computed directly.

    Examples
    --------
    >>> import pandas as pd
    >>> from analysis.stats import friedman_table
    >>> df = pd.DataFrame(
    ...     {
    ...         "participant": [1, 1, 1, 2, 2, 2, 3, 3, 3],
    ...         "condition": ["SNL", "TDP", "CADRL"] * 3,
    ...         "discomfort": [0.3, 0.2, 0.8, 0.4, 0.3, 0.6, 0.2, 0.4, 0.9],
    ...     }
    ... )
    >>> friedman_table(df, ["discomfort"]).round(3).drop(columns="note")
           metric      Q  df      p      W  n_subjects
    0  discomfort  4.667   2  0.097  0.778           3
    """
    rows = []
    for dv, wide in _complete_wides(data, dvs, within, subject):
        row: dict[str, Any] = {
            "metric": dv,
            "Q": np.nan,
            "df": np.nan,
            "p": np.nan,
            "W": np.nan,
            "n_subjects": wide.shape[0],
            "note": _rm_problem(wide),
        }
        values = wide.to_numpy(dtype=float)
        if row["note"] is None and np.all(values == values[:, :1]):
            row["note"] = "every subject gave all conditions the same value"
        if row["note"] is None:
            row.update(_friedman(values))
        rows.append(row)
    return pd.DataFrame(rows).astype({"df": "Int64", "n_subjects": "int64", "note": "str"})


def _friedman(values: np.ndarray) -> dict[str, Any]:
    """Friedman's Q and Kendall's W corrected for ties (as :func:`pingouin.friedman`)."""
    n, k = values.shape
    ranks = scipy.stats.rankdata(values, axis=1)
    rank_sums_sq = float(np.sum(ranks.sum(axis=0) ** 2))
    # Each value's tie-group size t, per row; sum over values of t^2 - 1 = sum_g t^3 - t.
    group_size = (values[:, :, None] == values[:, None, :]).sum(axis=2)
    ties = float(np.sum(group_size**2 - 1))
    w = (12 * rank_sums_sq - 3 * n**2 * k * (k + 1) ** 2) / (
        n**2 * k * (k - 1) * (k + 1) - n * ties
    )
    q = n * (k - 1) * w
    return {"Q": q, "df": k - 1, "p": float(scipy.stats.chi2.sf(q, k - 1)), "W": w}


# --------------------------------------------------------------------------------------------
# Post-hoc tests
# --------------------------------------------------------------------------------------------


def posthoc_table(
    data: pd.DataFrame,
    dvs: Sequence[str],
    *,
    within: str = "condition",
    subject: str = "participant",
    parametric: bool = True,
    padjust: str = "holm",
) -> pd.DataFrame:
    """Pairwise comparisons of conditions for each metric (paired t-tests or Wilcoxon).

    Parameters
    ----------
    data : pandas.DataFrame
        Long-format data. Several rows per subject and condition are averaged first.
    dvs : sequence of str
        Numeric columns to analyse.
    within : str
        Column with the within-subject factor (the condition).
    subject : str
        Column with the subject identifier.
    parametric : bool
        True for paired t-tests, False for Wilcoxon signed-rank tests (with continuity
        correction, as in pingouin).
    padjust : str
        P-value adjustment within each metric's family of pairs: ``"holm"`` (default),
        ``"bonf"``, ``"sidak"``, ``"fdr_bh"``, ``"fdr_by"`` or ``"none"``.

    Returns
    -------
    pandas.DataFrame
        One row per metric and pair of conditions :math:`(A, B)`:

        * ``metric``: name of the column of ``dvs``.
        * ``A``, ``B``: the two conditions (in the order of the categories of ``within`` if it
          is categorical, else sorted). Differences are :math:`d_s = y_{sA} - y_{sB}`.
        * ``test``: ``"paired t"`` or ``"wilcoxon"``.
        * ``statistic``: :math:`t = \\bar{d} / (s_d / \\sqrt{n})` (sign follows A − B), or
          the Wilcoxon :math:`W`, the smaller of the positive and negative rank sums of
          :math:`d`.
        * ``p_unc``: two-sided uncorrected p-value.
        * ``p_adj``: p-value adjusted with ``padjust`` over the pairs of this metric; Holm:
          sort the :math:`m` p-values, :math:`p_{(i)}^{adj} = \\max_{j \\le i} \\min(1, (m - j
          + 1) p_{(j)})`.
        * ``effect_size``: for t-tests Hedges' :math:`g`, Cohen's :math:`d_{av} = \\bar{d} /
          \\sqrt{(s_A^2 + s_B^2) / 2}` times the small-sample correction
          :math:`1 - 3 / (4 (n_A + n_B) - 9)` (pingouin's paired ``"hedges"``); for Wilcoxon
          the matched-pairs rank-biserial correlation :math:`r = (R^+ - R^-) / (R^+ + R^-)`
          over non-zero differences (positive when A tends to exceed B).
        * ``effect_size_type``: ``"hedges"`` or ``"rank_biserial"``.
        * ``n``: subjects with complete data for this metric (number of pairs).
        * ``note``: set when the test is degenerate: A equals B for every subject (t-test
          statistic and p NaN), or A − B is the same non-zero value for every subject (t
          infinite, p 0); NA otherwise.

    Notes
    -----
    Same missing-data policy as :func:`rm_anova_table` (complete cases per metric over all
    conditions with data, so every pair of a metric uses the same subjects). A metric with
    fewer than two conditions or two subjects yields no rows. The numbers of
    :func:`pingouin.pairwise_tests`: paired t computed directly (NaN for identical columns, as
    pingouin), Wilcoxon from :func:`scipy.stats.wilcoxon` with the arguments pingouin passes
    (two-sided, continuity correction), adjusted with :func:`pingouin.multicomp`.

    Examples
    --------
    >>> import pandas as pd
    >>> from analysis.stats import posthoc_table
    >>> df = pd.DataFrame(
    ...     {
    ...         "participant": [1, 1, 1, 2, 2, 2, 3, 3, 3, 4, 4, 4],
    ...         "condition": pd.Categorical(
    ...             ["SNL", "TDP", "CADRL"] * 4, categories=["SNL", "TDP", "CADRL"]
    ...         ),
    ...         "warmth": [0.4, 0.5, 0.2, 0.6, 0.6, 0.3, 0.5, 0.7, 0.3, 0.4, 0.6, 0.1],
    ...     }
    ... )
    >>> posthoc_table(df, ["warmth"])[["A", "B", "statistic", "p_adj", "n"]].round(3)
         A      B  statistic  p_adj  n
    0  SNL    TDP     -2.611   0.08  4
    1  SNL  CADRL      8.660   0.01  4
    2  TDP  CADRL      7.833   0.01  4
    """
    columns = [
        "metric",
        "A",
        "B",
        "test",
        "statistic",
        "p_unc",
        "p_adj",
        "effect_size",
        "effect_size_type",
        "n",
        "note",
    ]
    frames = []
    for dv, wide in _complete_wides(data, dvs, within, subject):
        if _rm_problem(wide) is not None:
            continue
        out = _paired_t_pairs(wide, padjust) if parametric else _wilcoxon_pairs(wide, padjust)
        out.insert(0, "metric", dv)
        out["test"] = "paired t" if parametric else "wilcoxon"
        out["effect_size_type"] = "hedges" if parametric else "rank_biserial"
        values = wide.to_numpy(dtype=float)
        out["note"] = pd.Series(
            [_pair_note(values[:, i] - values[:, j], parametric) for i, j in _pairs(wide)],
            dtype="str",
        )
        out["n"] = wide.shape[0]
        frames.append(out[columns])
    if not frames:
        return pd.DataFrame({c: pd.Series(dtype="float64") for c in columns})
    return pd.concat(frames, ignore_index=True)


def _paired_t_pairs(wide: pd.DataFrame, padjust: str) -> pd.DataFrame:
    """Paired t-tests of every pair of columns of ``wide``, in column order, all at once.

    The numbers of :func:`pingouin.pairwise_tests` (``effsize="hedges"``): scipy's paired t,
    NaN when the two columns are identical, and Hedges' g from Cohen's :math:`d_{av}`.
    """
    pairs = _pairs(wide)
    first, second = (np.array([pair[i] for pair in pairs], dtype=int) for i in (0, 1))
    values = wide.to_numpy(dtype=float)
    a, b = values[:, first], values[:, second]
    n = values.shape[0]
    diff = a - b
    with np.errstate(divide="ignore", invalid="ignore"):
        t = diff.mean(axis=0) / (diff.std(axis=0, ddof=1) / math.sqrt(n))
        t = np.where(np.all(a == b, axis=0), np.nan, t)  # pingouin: identical columns, no test
        p = 2 * scipy.stats.t.sf(np.abs(t), n - 1)
        d_av = (a.mean(axis=0) - b.mean(axis=0)) / np.sqrt(
            (a.var(axis=0, ddof=1) + b.var(axis=0, ddof=1)) / 2
        )
    return pd.DataFrame(
        {
            "A": [wide.columns[i] for i in first],
            "B": [wide.columns[j] for j in second],
            "statistic": t,
            "p_unc": p,
            "p_adj": _adjusted(list(p), padjust),
            "effect_size": d_av * (1 - 3 / (4 * (2 * n) - 9)),
        }
    )


def _adjusted(p_values: list[float], padjust: str) -> np.ndarray:
    """P-values adjusted over one metric's pairs (:func:`pingouin.multicomp`; NaN ignored)."""
    values = np.asarray(p_values, dtype=float)
    if len(values) < 2 or padjust == "none":
        return values
    return pg.multicomp(values, method=padjust)[1]


def _wilcoxon_pairs(wide: pd.DataFrame, padjust: str) -> pd.DataFrame:
    """Wilcoxon signed-rank tests of every pair of columns of ``wide``, in column order.

    The numbers of :func:`pingouin.pairwise_tests` (two-sided :func:`scipy.stats.wilcoxon`
    with continuity correction) and Kerby's matched-pairs rank-biserial correlation, without
    pingouin's common-language effect size, whose :math:`n \\times n` difference matrix takes
    minutes at 20,000 subjects.
    """
    pairs = _pairs(wide)
    values = wide.to_numpy(dtype=float)
    statistics, p_values, rank_biserial = [], [], []
    for i, j in pairs:
        diff = values[:, i] - values[:, j]
        statistic, p = _wilcoxon_signed_rank(diff)
        statistics.append(statistic)
        p_values.append(p)
        rank_biserial.append(_rank_biserial(diff))
    return pd.DataFrame(
        {
            "A": [wide.columns[i] for i, _ in pairs],
            "B": [wide.columns[j] for _, j in pairs],
            "statistic": statistics,
            "p_unc": p_values,
            "p_adj": _adjusted(p_values, padjust),
            "effect_size": rank_biserial,
        }
    )


def _wilcoxon_signed_rank(diff: np.ndarray) -> tuple[float, float]:
    """Two-sided Wilcoxon signed-rank W and p, as ``scipy.stats.wilcoxon(correction=True)``.

    scipy's ``method="auto"``, path by path: the exact null distribution for at most 50 pairs
    without ties or zero differences; for at most 13 pairs with ties or zeros, scipy's exact
    permutation test (every sign flip), which is the same distribution over the mid-ranks;
    otherwise the normal approximation with tie and continuity corrections. Zero differences
    are dropped ("wilcox"). Computed here because scipy's per-call overhead dominates the
    post-hoc tables, and its permutation test takes a second per pair at 13 participants.
    """
    n = diff.size
    nonzero = diff[diff != 0]
    magnitude = np.abs(nonzero)
    ranks = scipy.stats.rankdata(magnitude)
    r_plus = float(ranks[nonzero > 0].sum())
    statistic = min(r_plus, float(ranks[nonzero < 0].sum()))
    tie_sizes = np.unique(magnitude, return_counts=True)[1]
    ties_or_zeros = bool((tie_sizes > 1).any()) or nonzero.size < n
    if n <= 13 or (n <= 50 and not ties_or_zeros):
        if nonzero.size == 0:
            return statistic, 1.0  # every sign flip gives R+ = 0
        # Mid-ranks are multiples of 1/2: count sign patterns over doubled ranks.
        pmf = _signed_rank_pmf(tuple(int(r) for r in np.round(2 * ranks)))
        k = int(round(2 * r_plus))
        p = 2 * min(float(pmf[k:].sum()), float(pmf[: k + 1].sum()))
        return statistic, min(max(p, 0.0), 1.0)
    count = nonzero.size
    mean = count * (count + 1) / 4
    tie_correction = float(np.sum(tie_sizes.astype(float) ** 3 - tie_sizes))
    variance = (count * (count + 1) * (2 * count + 1) - tie_correction / 2) / 24
    if variance <= 0:
        return statistic, np.nan
    se = math.sqrt(variance)
    z = (r_plus - mean) / se
    z -= np.sign(z) * 0.5 / se
    return statistic, float(min(1.0, 2 * scipy.stats.norm.sf(abs(z))))


@functools.lru_cache(maxsize=256)
def _signed_rank_pmf(doubled_ranks: tuple[int, ...]) -> np.ndarray:
    """P(2 R+ = k) when each rank's sign is + or - with probability 1/2 (0/1 knapsack)."""
    counts = np.zeros(sum(doubled_ranks) + 1)
    counts[0] = 1.0
    for rank in doubled_ranks:
        counts[rank:] = counts[rank:] + counts[:-rank]
    return counts / 2.0 ** len(doubled_ranks)


def _rank_biserial(diff: np.ndarray) -> float:
    """Matched-pairs rank-biserial correlation (R+ - R-) / (R+ + R-) over non-zero differences."""
    nonzero = diff[diff != 0]
    if nonzero.size == 0:
        return np.nan
    ranks = scipy.stats.rankdata(np.abs(nonzero))
    return float((ranks[nonzero > 0].sum() - ranks[nonzero < 0].sum()) / ranks.sum())


def _pairs(wide: pd.DataFrame) -> list[tuple[int, int]]:
    """Column positions of every pair, in column order (pingouin's order of pairs)."""
    return list(itertools.combinations(range(wide.shape[1]), 2))


def _pair_note(diff: np.ndarray, parametric: bool) -> str | None:
    if (diff == 0).all():
        return "no difference: A equals B for every subject"
    if parametric and np.ptp(diff) == 0:
        return "A - B is the same for every subject: t is infinite"
    return None


# --------------------------------------------------------------------------------------------
# Table II: descriptives
# --------------------------------------------------------------------------------------------


def descriptives(
    data: pd.DataFrame,
    dvs: Sequence[str],
    *,
    by: str = "condition",
    subject: str | None = None,
) -> pd.DataFrame:
    """Mean, standard deviation and standard error of each metric per group (Table II).

    Parameters
    ----------
    data : pandas.DataFrame
        Long-format data.
    dvs : sequence of str
        Numeric columns to describe.
    by : str
        Grouping column (the condition).
    subject : str, optional
        If given, rows are first averaged per subject and group (:func:`aggregate_repeats`),
        so ``n`` counts subjects and the standard error is between subjects. Use it when a
        participant has several trials per condition.

    Returns
    -------
    pandas.DataFrame
        One row per metric and level of ``by``:

        * ``metric``: name of the column of ``dvs``.
        * ``<by>``: the level (column named like ``by``).
        * ``mean``: :math:`\\bar{y} = \\frac{1}{n} \\sum_i y_i`.
        * ``sd``: :math:`s = \\sqrt{\\frac{1}{n - 1} \\sum_i (y_i - \\bar{y})^2` (NaN if
          :math:`n < 2`).
        * ``se``: :math:`s / \\sqrt{n}`.
        * ``n``: non-missing values in the group.

    Notes
    -----
    Missing values are skipped per metric. Levels are listed in category order if ``by`` is
    categorical, else sorted; unused categories are kept with ``n = 0`` and NaN statistics, so
    a condition that was planned but not run stays visible. Rows with a missing ``by`` are
    ignored.

    Examples
    --------
    >>> import pandas as pd
    >>> from analysis.stats import descriptives
    >>> df = pd.DataFrame(
    ...     {
    ...         "condition": pd.Categorical(["SNL", "SNL", "TDP"], categories=["SNL", "TDP", "HH"]),
    ...         "warmth": [0.4, 0.6, 0.5],
    ...     }
    ... )
    >>> descriptives(df, ["warmth"]).round(3)
       metric condition  mean     sd   se  n
    0  warmth       SNL   0.5  0.141  0.1  2
    1  warmth       TDP   0.5    NaN  NaN  1
    2  warmth        HH   NaN    NaN  NaN  0
    """
    dvs = _dv_list(dvs)
    if subject is not None:
        require_columns(data, [by, subject, *dvs], name="data")
        frame = aggregate_repeats(data, dvs, within=by, subject=subject)
        if isinstance(data[by].dtype, pd.CategoricalDtype):
            frame[by] = frame[by].astype(data[by].dtype)
    else:
        require_columns(data, [by, *dvs], name="data")
        frame = pd.DataFrame({by: data[by]})
        for dv in dvs:
            frame[dv] = _as_float(data[dv])
    grouped = frame.groupby(by, observed=False, sort=True)[dvs]
    means, sds, counts = grouped.mean(), grouped.std(ddof=1), grouped.count()
    levels = means.index
    frames = []
    for dv in dvs:
        n = counts[dv].to_numpy()
        sd = sds[dv].to_numpy(dtype=float)
        with np.errstate(invalid="ignore", divide="ignore"):
            se = sd / np.sqrt(np.where(n > 0, n, np.nan))
        frames.append(
            pd.DataFrame(
                {
                    "metric": dv,
                    by: levels,
                    "mean": means[dv].to_numpy(dtype=float),
                    "sd": sd,
                    "se": se,
                    "n": n,
                }
            )
        )
    out = pd.concat(frames, ignore_index=True)
    if isinstance(frame[by].dtype, pd.CategoricalDtype):
        out[by] = out[by].astype(frame[by].dtype)
    return out.astype({"n": "int64"})


# --------------------------------------------------------------------------------------------
# Table III: correlations
# --------------------------------------------------------------------------------------------


#: Units :func:`correlation_table` correlates at.
CORRELATION_UNITS: tuple[str, ...] = ("block", "trial")


def _nan_corr_row(x: str, y: str, n: int, note: str, unit: str = "block") -> dict[str, Any]:
    return {
        "x": x,
        "y": y,
        "unit": unit,
        "n": n,
        "pearson_r": np.nan,
        "pearson_p": np.nan,
        "spearman_rho": np.nan,
        "spearman_p": np.nan,
        "rm_r": np.nan,
        "rm_p": np.nan,
        "rm_dof": np.nan,
        "note": note,
    }


def _rm_corr(
    values: Mapping[str, np.ndarray], x: str, y: str, subject_codes: np.ndarray
) -> tuple[dict[str, Any], str | None]:
    """Repeated-measures correlation of ``values[x]`` and ``values[y]``, or NaN and the reason.

    Closed form of the ANCOVA ``y ~ C(subject) + x`` that :func:`pingouin.rm_corr` fits: with
    :math:`\\tilde{x}, \\tilde{y}` centred on each subject's mean,
    :math:`r = \\sum \\tilde{x}\\tilde{y} / \\sqrt{\\sum \\tilde{x}^2 \\sum \\tilde{y}^2}`,
    :math:`dof = n - S - 1` and :math:`t = r \\sqrt{dof / (1 - r^2)}` (:math:`t^2` is the
    ANCOVA's F for x). The same numbers without the dense :math:`n \\times S` design matrix,
    which would need 25 GB for 20,000 participants.
    """
    nan = {"rm_r": np.nan, "rm_p": np.nan, "rm_dof": np.nan}
    counts = np.bincount(subject_codes)  # codes are 0..S-1; unused codes count 0
    n_subjects = int(np.count_nonzero(counts))
    if n_subjects < 3:
        return nan, f"rm_corr needs at least 3 subjects ({n_subjects})"
    dof = len(subject_codes) - n_subjects - 1
    if dof < 1:
        return nan, "rm_corr needs repeated observations per subject (dof < 1)"
    centred = {}
    for col in (x, y):
        with np.errstate(invalid="ignore", divide="ignore"):
            subject_mean = np.bincount(subject_codes, values[col]) / counts
        centred[col] = values[col] - subject_mean[subject_codes]
        if np.allclose(centred[col], 0.0):
            return nan, f"rm_corr: {col} does not vary within subjects"
    sxy = float(np.dot(centred[x], centred[y]))
    sxx = float(np.dot(centred[x], centred[x]))
    syy = float(np.dot(centred[y], centred[y]))
    r = float(np.clip(sxy / math.sqrt(sxx * syy), -1.0, 1.0))
    if abs(r) == 1.0:
        p = 0.0
    else:
        t = r * math.sqrt(dof / (1.0 - r * r))
        p = float(2.0 * scipy.stats.t.sf(abs(t), dof))
    return {"rm_r": r, "rm_p": p, "rm_dof": dof}, None


def correlation_table(
    data: pd.DataFrame,
    xs: Sequence[str],
    ys: Sequence[str],
    *,
    subject: str | None = "participant",
    unit: str = "block",
    block: str = "condition",
) -> pd.DataFrame:
    """Correlation of every x metric with every y factor across blocks or trials (Table III).

    Parameters
    ----------
    data : pandas.DataFrame
        One row per trial (or already one per block) with the robot-centered metrics and the
        questionnaire factors of its block as columns.
    xs : sequence of str
        Numeric columns for x (the robot-centered metrics).
    ys : sequence of str
        Numeric columns for y (the RoSAS factors).
    subject : str or None
        Column with the subject identifier, used by the repeated-measures correlation and,
        with ``block``, to find the blocks. None skips rm_corr (``rm_*`` columns NaN) and is
        only allowed with ``unit="trial"``.
    unit : {"block", "trial"}
        What a row of the correlation is. ``"block"`` (default): one row per subject x
        ``block``, the unit the questionnaire measures (one questionnaire per block): each
        column is the mean of the block's non-missing values (:func:`aggregate_repeats`), so
        a metric averages the block's trials and a factor keeps its block's score; a block
        without any value of a column drops out of that column's pairs only. ``"trial"``:
        the rows as given, which repeats a block's factor score on each of its trials and
        overstates n (p-values too small); only as an explicit, labelled choice.
    block : str
        Column that, with ``subject``, identifies a block (default ``"condition"``: one block
        per participant and condition). Used with ``unit="block"`` only.

    Returns
    -------
    pandas.DataFrame
        One row per pair, x varying slowest:

        * ``x``, ``y``: the two columns.
        * ``unit``: ``"block"`` or ``"trial"``, what ``n`` counts.
        * ``n``: blocks (or trials) with both values present (pairwise deletion).
        * ``pearson_r``, ``pearson_p``: :math:`r = \\frac{\\sum (x_i - \\bar{x})(y_i -
          \\bar{y})}{\\sqrt{\\sum (x_i - \\bar{x})^2 \\sum (y_i - \\bar{y})^2}}` and its
          two-sided p-value from :math:`t = r \\sqrt{(n - 2) / (1 - r^2)}` on :math:`n - 2`
          df.
        * ``spearman_rho``, ``spearman_p``: Pearson's r of the (average-tie) ranks, and its
          two-sided p-value.
        * ``rm_r``, ``rm_p``, ``rm_dof``: repeated-measures correlation (Bakdash & Marusich,
          2017): :math:`r_{rm} = \\operatorname{sign}(\\beta) \\sqrt{SS_x / (SS_x +
          SS_e)}` from the ANCOVA :math:`y \\sim subject + x`, i.e. the common within-subject
          slope; :math:`dof = n - S - 1` for :math:`S` subjects. Pearson and Spearman treat
          observations as independent, which they are not when a participant gives several;
          ``rm_r`` removes between-subject differences.
        * ``note``: why some values are NaN; missing (NA) when all were computed.

    Notes
    -----
    With ``unit="block"`` the repeated-measures correlation has :math:`S` subjects and
    :math:`n` blocks: :math:`dof = n - S - 1`.

    Degenerate pairs never raise: fewer than 3 complete pairs or a constant variable gives NaN
    everywhere; fewer than 3 subjects, a single observation per subject or no within-subject
    variation gives NaN ``rm_*`` only. Pearson and Spearman come from :mod:`scipy.stats`,
    the repeated-measures correlation is :func:`pingouin.rm_corr`'s ANCOVA in closed form
    (identical values, memory linear in the number of rows). For the paper's layout,
    ``table.pivot(index="y", columns="x", values="pearson_r")``.

    Examples
    --------
    >>> import pandas as pd
    >>> from analysis.stats import correlation_table
    >>> df = pd.DataFrame(
    ...     {
    ...         "participant": [1, 1, 1, 1, 2, 2, 2, 2, 3, 3, 3, 3],
    ...         "condition": ["A", "A", "B", "B"] * 3,
    ...         "R_haza": [0.1, 0.3, 0.5, 0.5, 0.2, 0.2, 0.6, 0.6, 0.3, 0.3, 0.4, 0.4],
    ...         "warmth": [0.7, 0.7, 0.4, 0.4, 0.6, 0.6, 0.2, 0.2, 0.5, 0.5, 0.5, 0.5],
    ...     }
    ... )
    >>> res = correlation_table(df, ["R_haza"], ["warmth"])
    >>> res[["x", "y", "unit", "n", "pearson_r", "rm_r", "rm_dof"]].round(3)
            x       y   unit  n  pearson_r   rm_r  rm_dof
    0  R_haza  warmth  block  6     -0.948 -0.981       2
    >>> correlation_table(df, ["R_haza"], ["warmth"], unit="trial")[["unit", "n", "rm_dof"]]
        unit   n  rm_dof
    0  trial  12       8
    """
    xs, ys = _dv_list(xs), _dv_list(ys)
    if unit not in CORRELATION_UNITS:
        raise ValueError(f"unit must be one of {list(CORRELATION_UNITS)}, got {unit!r}")
    if unit == "block":
        if subject is None:
            raise ValueError(
                'unit="block" needs the subject column to find the blocks; pass subject= or '
                'unit="trial"'
            )
        data = aggregate_repeats(
            data, list(dict.fromkeys([*xs, *ys])), within=block, subject=subject
        )
    require_columns(data, [*xs, *ys, *([subject] if subject is not None else [])], name="data")
    columns = {c: _as_float(data[c]).to_numpy() for c in dict.fromkeys([*xs, *ys])}
    if subject is not None:
        subject_codes = pd.factorize(data[subject])[0]  # -1 where the subject is missing
    else:
        subject_codes = np.zeros(len(data), dtype=np.intp)
    # Ranks for Spearman, per column, for the rows where every column is present (the usual
    # case); pairs with other missing rows rank their own subset.
    all_present = (subject_codes >= 0) & np.all([~np.isnan(v) for v in columns.values()], axis=0)
    full_ranks: dict[str, np.ndarray] = {}
    rows = []
    for x in xs:
        for y in ys:
            keep = ~np.isnan(columns[x]) & ~np.isnan(columns[y]) & (subject_codes >= 0)
            xv, yv, codes = columns[x][keep], columns[y][keep], subject_codes[keep]
            same_rows = bool(np.array_equal(keep, all_present))
            n = int(keep.sum())
            if n < 3:
                rows.append(_nan_corr_row(x, y, n, f"fewer than 3 complete pairs ({n})", unit))
                continue
            constant = [c for c, v in ((x, xv), (y, yv)) if np.ptp(v) == 0]
            if constant:
                rows.append(_nan_corr_row(x, y, n, f"constant: {', '.join(constant)}", unit))
                continue
            pearson = scipy.stats.pearsonr(xv, yv)
            if same_rows:
                for c, v in ((x, xv), (y, yv)):
                    if c not in full_ranks:
                        full_ranks[c] = scipy.stats.rankdata(v)
                # Spearman's rho is Pearson's r of the average ranks, with the same t-based p.
                spearman = scipy.stats.pearsonr(full_ranks[x], full_ranks[y])
            else:
                spearman = scipy.stats.spearmanr(xv, yv)
            row = _nan_corr_row(x, y, n, "", unit)
            row.update(
                pearson_r=float(pearson.statistic),
                pearson_p=float(pearson.pvalue),
                spearman_rho=float(spearman.statistic),
                spearman_p=float(spearman.pvalue),
                note=None,
            )
            if subject is None:
                row["note"] = "rm_corr skipped: no subject column"
            elif x == y:
                row.update(rm_r=1.0, rm_p=0.0, rm_dof=n - len(np.unique(codes)) - 1)
            else:
                values, problem = _rm_corr({x: xv, y: yv}, x, y, codes)
                row.update(values)
                row["note"] = problem
            rows.append(row)
    out = pd.DataFrame(rows, columns=list(_nan_corr_row("", "", 0, "")))
    return out.astype({"n": "int64", "rm_dof": "Int64", "note": "str"})


# --------------------------------------------------------------------------------------------
# Participants
# --------------------------------------------------------------------------------------------


def demographics(
    participants: pd.DataFrame, *, age: str = "age", gender: str = "gender"
) -> dict[str, Any]:
    """Sample description: N, gender counts and age summary.

    Parameters
    ----------
    participants : pandas.DataFrame
        One row per participant.
    age : str
        Column with the age in years. Values that are not numbers count as missing.
    gender : str
        Column with the gender, free text or codes. Values are reported as they appear
        (e.g. ``"prefer not to say"`` or a self-described gender is its own category); empty
        strings count as missing.

    Returns
    -------
    dict
        Plain Python values, ready for JSON:

        * ``n``: number of rows (participants).
        * ``gender``: ``{value: count}``, most frequent first (ties alphabetically).
        * ``gender_n_missing``: participants without a gender.
        * ``age``: ``{"n", "mean", "sd", "min", "max", "n_missing"}`` where ``n`` counts valid
          ages, ``sd`` uses :math:`n - 1` (None if fewer than 2 ages) and the statistics are
          None without any age.

    Examples
    --------
    >>> import pandas as pd
    >>> from analysis.stats import demographics
    >>> people = pd.DataFrame(
    ...     {"age": [24, 31, None, 27], "gender": ["man", "woman", "prefer not to say", "man"]}
    ... )
    >>> d = demographics(people)
    >>> d["n"], d["gender"], d["age"]["mean"], d["age"]["n_missing"]
    (4, {'man': 2, 'prefer not to say': 1, 'woman': 1}, 27.333333333333332, 1)
    """
    require_columns(participants, [age, gender], name="participants")
    genders = participants[gender].astype("object")
    blank = genders.map(lambda v: isinstance(v, str) and not v.strip())
    genders = genders.mask(blank).dropna()
    counts = genders.astype(str).value_counts()
    ordered = sorted(counts.items(), key=lambda kv: (-kv[1], kv[0]))

    ages = pd.to_numeric(participants[age], errors="coerce").astype("float64")
    valid = ages.dropna()
    n_age = len(valid)
    return {
        "n": len(participants),
        "gender": {str(k): int(v) for k, v in ordered},
        "gender_n_missing": len(participants) - len(genders),
        "age": {
            "n": n_age,
            "mean": float(valid.mean()) if n_age else None,
            "sd": float(valid.std(ddof=1)) if n_age > 1 else None,
            "min": float(valid.min()) if n_age else None,
            "max": float(valid.max()) if n_age else None,
            "n_missing": len(participants) - n_age,
        },
    }
