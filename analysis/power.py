"""Sample sizes for a target power in a one-way repeated-measures ANOVA (study planning).

:func:`required_sample_size` answers "how many participants for this effect?";
:func:`power_table` asks it for every row of :func:`analysis.stats.rm_anova_table`, with the
observed partial eta squared (or an assumed one) and, optionally, the observed sphericity
correction. The power itself is :func:`pingouin.power_rm_anova`; this module converts the
partial eta squared of an RM-ANOVA into pingouin's raw-scale effect size and says why a sample
size is missing. See ``docs/statistics.md``.
"""

from __future__ import annotations

import math
from typing import Any, Literal

import numpy as np
import pandas as pd
import pingouin as pg

from analysis._checks import require_columns

__all__ = ["power_table", "required_sample_size"]

# Upper bound pingouin uses when solving power_rm_anova for n.
_MAX_SAMPLE_SIZE = 1_000_000


def _pingouin_eta2(eta2_partial: float, n_conditions: int, corr: float) -> float:
    """Partial eta² of a repeated-measures ANOVA → the eta² that power_rm_anova expects.

    pingouin (like G*Power's default) defines :math:`f = \\sigma_m / \\sigma` on the raw scale
    and uses the noncentrality :math:`\\lambda = f^2 n m \\varepsilon / (1 - \\rho)`. A partial
    eta² from an RM-ANOVA has the subject variance already removed:
    :math:`f_p^2 = \\eta_p^2 / (1 - \\eta_p^2) = m f^2 / ((m - 1)(1 - \\rho))`. Hence
    :math:`f^2 = f_p^2 (m - 1)(1 - \\rho) / m` and :math:`\\eta^2 = f^2 / (1 + f^2)`.
    """
    f2_partial = eta2_partial / (1.0 - eta2_partial)
    f2 = f2_partial * (n_conditions - 1) * (1.0 - corr) / n_conditions
    return f2 / (1.0 + f2)


def _required_n(
    eta2_partial: float,
    n_conditions: int,
    power: float,
    alpha: float,
    corr: float,
    epsilon: float,
) -> tuple[int | None, str | None]:
    if n_conditions < 2:
        raise ValueError(f"n_conditions must be at least 2, got {n_conditions}")
    if not 0 < power < 1:
        raise ValueError(f"power must be in (0, 1), got {power}")
    if not 0 < alpha < 1:
        raise ValueError(f"alpha must be in (0, 1), got {alpha}")
    if not -1 < corr < 1:
        raise ValueError(f"corr must be in (-1, 1), got {corr}")
    if not 0 < epsilon <= 1:
        raise ValueError(f"epsilon must be in (0, 1], got {epsilon}")
    if eta2_partial is None or not math.isfinite(eta2_partial):
        return None, "effect size is missing"
    if eta2_partial <= 0:
        return None, "effect size is 0: no sample size reaches the target power"
    if eta2_partial >= 1:
        return None, "effect size is 1: no sampling error to overcome"
    eta2 = _pingouin_eta2(eta2_partial, n_conditions, corr)
    kwargs = {"eta_squared": eta2, "m": n_conditions, "alpha": alpha, "corr": corr}
    kwargs["epsilon"] = epsilon
    # power_rm_anova solves for n in [2, 1e6]; outside that bracket it returns NaN.
    if pg.power_rm_anova(n=2, **kwargs) >= power:
        return 2, None
    if pg.power_rm_anova(n=_MAX_SAMPLE_SIZE, **kwargs) < power:
        return None, f"more than {_MAX_SAMPLE_SIZE} subjects needed"
    n = pg.power_rm_anova(power=power, **kwargs)
    if not math.isfinite(n):
        return None, "power equation could not be solved"
    # Round before ceil so solver noise (15.9999999) does not add a subject.
    return math.ceil(round(n, 6)), None


def required_sample_size(
    eta2_partial: float,
    *,
    n_conditions: int,
    power: float = 0.8,
    alpha: float = 0.05,
    corr: float = 0.5,
    epsilon: float = 1.0,
) -> int | None:
    """Subjects needed for a one-way repeated-measures ANOVA to reach ``power``.

    Parameters
    ----------
    eta2_partial : float
        Expected partial eta-squared (e.g. ``np2`` of :func:`analysis.stats.rm_anova_table`
        from a pilot).
    n_conditions : int
        Number of repeated conditions :math:`m` (at least 2).
    power : float
        Target power :math:`1 - \\beta`.
    alpha : float
        Significance level.
    corr : float
        Average correlation :math:`\\rho` between repeated measures. Used to express the
        effect in pingouin's terms; it cancels out of the result (see Notes).
    epsilon : float
        Sphericity correction :math:`\\varepsilon` in (0, 1] (e.g. ``eps_gg`` of a pilot).

    Returns
    -------
    int or None
        The smallest integer :math:`n \\ge 2` whose power reaches ``power``, or None when no
        sample size does (effect size missing, 0 or 1, or more than 10⁶ subjects needed).

    Notes
    -----
    :func:`pingouin.power_rm_anova` takes G*Power's raw-scale effect size
    :math:`f^2 = \\eta^2 / (1 - \\eta^2)` and the noncentrality
    :math:`\\lambda = f^2 n m \\varepsilon / (1 - \\rho)`, with
    :math:`df_1 = (m - 1) \\varepsilon` and :math:`df_2 = (n - 1) df_1`. A partial eta-squared
    from a repeated-measures ANOVA has subject variance removed:
    :math:`f_p^2 = \\eta_p^2 / (1 - \\eta_p^2) = m f^2 / ((m - 1)(1 - \\rho))`. It is therefore
    converted with :math:`f^2 = f_p^2 (m - 1)(1 - \\rho) / m` and passed as
    :math:`\\eta^2 = f^2 / (1 + f^2)`, which gives :math:`\\lambda = f_p^2 n (m - 1)
    \\varepsilon` (G*Power's "as in SPSS" option): the result does not depend on ``corr``.

    Examples
    --------
    >>> from analysis.power import required_sample_size
    >>> required_sample_size(0.2, n_conditions=5)
    14
    >>> required_sample_size(0.0, n_conditions=5) is None
    True
    """
    return _required_n(eta2_partial, n_conditions, power, alpha, corr, epsilon)[0]


def power_table(
    rm_table: pd.DataFrame,
    n_conditions: int | None = None,
    *,
    power: float = 0.8,
    alpha: float = 0.05,
    corr: float = 0.5,
    epsilon: float | Literal["observed"] = 1.0,
) -> pd.DataFrame:
    """Observed effect size and the sample size it would need, per metric.

    Parameters
    ----------
    rm_table : pandas.DataFrame
        Output of :func:`analysis.stats.rm_anova_table` (columns ``metric``, ``np2``, ``df1``,
        ``eps_gg``, ``n_subjects``).
    n_conditions : int, optional
        Number of conditions :math:`m`. None uses each metric's own ``df1 + 1`` (robot metrics
        have no HH level, so they may have fewer conditions than the questionnaire factors).
    power, alpha, corr : float
        As in :func:`required_sample_size`.
    epsilon : float or "observed"
        Sphericity correction; ``"observed"`` uses each metric's ``eps_gg``.

    Returns
    -------
    pandas.DataFrame
        One row per metric:

        * ``metric``: metric name.
        * ``np2``: observed partial eta-squared.
        * ``n_subjects``: subjects the observed value is based on.
        * ``n_conditions``: :math:`m` used.
        * ``epsilon``: :math:`\\varepsilon` used.
        * ``n_required``: :func:`required_sample_size` (nullable integer).
        * ``note``: why ``n_required`` is missing; NA otherwise.

    Notes
    -----
    An observed effect size from a small pilot is biased upwards and noisy; treat
    ``n_required`` as a rough planning figure.

    Examples
    --------
    >>> import pandas as pd
    >>> from analysis.power import power_table
    >>> rm = pd.DataFrame(
    ...     {"metric": ["warmth", "R_extra_h"], "np2": [0.2, 0.0], "df1": [4, 3],
    ...      "eps_gg": [0.8, 0.9], "n_subjects": [20, 20]}
    ... )
    >>> table = power_table(rm)
    >>> table[["metric", "np2", "n_conditions", "n_required"]]
          metric  np2  n_conditions  n_required
    0     warmth  0.2             5          14
    1  R_extra_h  0.0             4        <NA>
    >>> table.at[1, "note"]
    'effect size is 0: no sample size reaches the target power'
    """
    require_columns(rm_table, ["metric", "np2"], name="rm_table")
    rows = []
    for rec in rm_table.to_dict("records"):
        m = n_conditions
        if m is None:
            df1 = rec.get("df1")
            m = int(df1) + 1 if df1 is not None and not pd.isna(df1) else None
        eps = rec.get("eps_gg", np.nan) if epsilon == "observed" else epsilon
        np2 = rec["np2"]
        np2 = float(np2) if not pd.isna(np2) else math.nan
        row: dict[str, Any] = {
            "metric": rec["metric"],
            "np2": np2,
            "n_subjects": rec.get("n_subjects", pd.NA),
            "n_conditions": m,
            "epsilon": eps,
            "n_required": None,
            "note": None,
        }
        if math.isnan(np2):
            upstream = rec.get("note")
            row["note"] = "effect size is missing" + (
                f" ({upstream})" if isinstance(upstream, str) else ""
            )
        elif m is None:
            row["note"] = "number of conditions unknown"
        elif pd.isna(eps):
            row["note"] = "epsilon is missing"
        else:
            row["n_required"], row["note"] = _required_n(np2, m, power, alpha, corr, float(eps))
        rows.append(row)
    out = pd.DataFrame(rows)
    return out.astype(
        {
            "n_required": "Int64",
            "n_conditions": "Int64",
            "epsilon": "float64",
            "np2": "float64",
            "note": "str",
        }
    )
