"""The pooled model's exact gradient (analysis.pooled._Sums.criterion) vs finite differences."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from analysis.pooled import _negative_llf, _Sums


def _sums() -> _Sums:
    # Unbalanced on purpose: participants of 1 to 6 observations, studies of unequal size and
    # a continuous column, so that every (study, size) group of the sums is exercised.
    rng = np.random.default_rng(3)
    study = np.repeat(np.arange(5), [9, 14, 6, 11, 20])
    participant = np.concatenate(
        [np.sort(rng.integers(0, 4, size=n)) + 4 * s for s, n in enumerate([9, 14, 6, 11, 20])]
    )
    participant, _ = pd.factorize(participant, sort=True)
    n = len(study)
    exog = np.column_stack([np.ones(n), rng.normal(size=n), rng.integers(0, 2, size=n)])
    y = exog @ [1.0, 0.3, -0.5] + rng.normal(0, 0.7, 5)[study] + rng.normal(size=n)
    return _Sums.of(y, exog.astype(float), study, participant)


@pytest.mark.parametrize("reml", [True, False])
@pytest.mark.parametrize("theta", [(0.5, 0.4), (1.3, 0.05), (0.1, 2.0)])
def test_the_gradient_is_the_criterions_derivative(reml: bool, theta: tuple[float, float]) -> None:
    sums = _sums()
    point = np.array(theta)
    value, gradient = sums.criterion(point, reml)
    # The value is the one the grid of starts uses (solve + slogdet, computed apart).
    assert value == pytest.approx(_negative_llf(sums, point, reml), rel=1e-12)
    # Central differences: error O(h^2) plus rounding, far below 1e-5 here.
    h = 1e-6
    numeric = [
        (_negative_llf(sums, point + h * e, reml) - _negative_llf(sums, point - h * e, reml))
        / (2 * h)
        for e in np.eye(2)
    ]
    assert gradient == pytest.approx(numeric, rel=1e-5, abs=1e-6)
