"""Tests for analysis.power: sample sizes for a target power in a repeated-measures ANOVA.

Reference values come from pingouin 0.7.0 (power_rm_anova called directly, and the example in
its docstring) and from scipy's noncentral F; each assertion names its source.
"""

from __future__ import annotations

import doctest
import math

import pandas as pd
import pingouin as pg
import pytest
import scipy.stats

import analysis.power
from analysis.power import power_table, required_sample_size
from analysis.stats import rm_anova_table
from tests.analysis.factories import long_study_frame


def test_docstring_examples_run():
    result = doctest.testmod(analysis.power, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.attempted >= 5
    assert result.failed == 0


def test_required_sample_size_matches_pingouin_power_rm_anova():
    np2, m, corr, eps = 0.14, 5, 0.5, 0.8
    # Convert partial eta² to pingouin's raw-scale eta² (see required_sample_size Notes).
    f2 = np2 / (1 - np2) * (m - 1) * (1 - corr) / m
    # reference: pingouin.power_rm_anova called directly
    n_pg = pg.power_rm_anova(
        eta_squared=f2 / (1 + f2), m=m, power=0.8, alpha=0.05, corr=corr, epsilon=eps
    )
    assert required_sample_size(np2, n_conditions=m, corr=corr, epsilon=eps) == math.ceil(n_pg)


def test_required_sample_size_pingouin_documented_example():
    # reference: pingouin 0.7.0 power_rm_anova docstring: eta_squared 0.1, m 3, power 0.8,
    # corr 0.5 → n 15.9979. That raw-scale eta² is a partial eta² of
    # f_p² = f² m / ((m - 1)(1 - corr)) = (0.1 / 0.9) * 3 / (2 * 0.5) = 1/3 → np2 = 0.25.
    assert required_sample_size(0.25, n_conditions=3) == 16


def test_required_sample_size_is_the_smallest_n_with_enough_power():
    # Independent check with scipy's noncentral F: lambda = f_p² n (m - 1) eps.
    np2, m = 0.2, 5
    f2p = np2 / (1 - np2)

    def power(n: int) -> float:
        df1, df2 = m - 1, (n - 1) * (m - 1)
        crit = scipy.stats.f.ppf(0.95, df1, df2)
        return scipy.stats.ncf.sf(crit, df1, df2, f2p * n * (m - 1))

    n = required_sample_size(np2, n_conditions=m)
    assert power(n) >= 0.8 > power(n - 1)
    # The assumed correlation cancels out when starting from a partial eta².
    assert required_sample_size(np2, n_conditions=m, corr=0.1) == n
    assert required_sample_size(np2, n_conditions=m, corr=0.9) == n


def test_required_sample_size_edge_cases():
    assert required_sample_size(0.0, n_conditions=4) is None
    assert required_sample_size(float("nan"), n_conditions=4) is None
    assert required_sample_size(0.95, n_conditions=4) == 2  # enough power at the minimum n
    with pytest.raises(ValueError):
        required_sample_size(0.1, n_conditions=1)


def test_power_table_from_rm_anova_table():
    df = long_study_frame(n_participants=8)
    df["zero"] = 1.0
    rm = rm_anova_table(df, ["warmth", "R_haza", "zero"])
    table = power_table(rm).set_index("metric")
    assert table.at["warmth", "n_conditions"] == 5
    assert table.at["R_haza", "n_conditions"] == 4  # no HH for robot metrics
    assert table.at["warmth", "n_required"] == required_sample_size(rm.at[0, "np2"], n_conditions=5)
    assert table.at["warmth", "np2"] == rm.at[0, "np2"]
    assert pd.isna(table.at["zero", "n_required"])
    assert table.at["zero", "note"] == "effect size is missing (zero residual variance)"

    observed = power_table(rm, 5, epsilon="observed").set_index("metric")
    assert observed.at["warmth", "epsilon"] == rm.at[0, "eps_gg"]
    assert observed.at["R_haza", "n_conditions"] == 5
