"""Internal consistency of questionnaire factors: Cronbach's alpha and item-rest statistics.

The reference study checked that RoSAS keeps its three factors in a navigation setting by
computing Cronbach's alpha per factor on its own data; these functions do that from the
long answers export, per factor and optionally per group (condition, robot...).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Mapping
from typing import Literal

import numpy as np
import pandas as pd
import pingouin as pg
import scipy.stats

from analysis.scoring import _validated_answers, _validated_reverse_items

__all__ = ["cronbach_alpha_by_factor", "item_total_correlations"]

NanPolicy = Literal["listwise", "pairwise"]


def cronbach_alpha_by_factor(
    answers: pd.DataFrame,
    item_factors: Mapping[str, str],
    *,
    response: str = "response_id",
    item: str = "item",
    value: str = "value",
    groups: str | list[str] | None = None,
    ci: float = 0.95,
    reverse_items: Iterable[str] = (),
    nan_policy: NanPolicy = "listwise",
) -> pd.DataFrame:
    """Cronbach's alpha of each factor, with Feldt's confidence interval.

    Parameters
    ----------
    answers : :py:class:`pandas.DataFrame`
        Long-format answers, one row per (response, item); ``value`` may be NaN.
    item_factors : mapping of str to str
        Item id -> factor id. Output factors follow its order of first appearance.
    response, item, value : str
        Names of the response-id, item-id and numeric answer columns.
    groups : str or list of str, optional
        Column(s) to compute alpha separately for, e.g. ``"condition"``. Only groups that
        occur in ``answers`` get rows (unused categories of a categorical column do not);
        a missing group value forms its own group.
    ci : float
        Confidence level of the interval, e.g. 0.95.
    reverse_items : iterable of str
        Reverse-keyed items. They are negated before alpha is computed, which gives the
        same alpha as ``min + max - x`` because covariances ignore the added constant.
    nan_policy : {'listwise', 'pairwise'}
        Passed to :py:func:`pingouin.cronbach_alpha`. ``'listwise'`` (default) keeps only
        responses that answered every item of the factor (R: ``psych::alpha(x,
        use="complete.obs")``); ``'pairwise'`` keeps every response and estimates each
        covariance from the responses that answered both items (R: ``use="pairwise"``).

    Returns
    -------
    stats : :py:class:`pandas.DataFrame`
        One row per (group, factor):

        * group columns, if any.
        * ``'factor'``: factor id.
        * ``'alpha'``: :math:`\\alpha = \\frac{k}{k-1}\\left(1 - \\frac{\\sum_i
          \\sigma^2_i}{\\sigma^2_t}\\right)`, with :math:`\\sigma^2_i` the item variances
          and :math:`\\sigma^2_t` the variance of the summed score (sum of the covariance
          matrix). NaN when fewer than 2 items or 2 responses remain, or when the total
          variance is zero.
        * ``'ci_low'``, ``'ci_high'``: Feldt's interval,
          :math:`1 - (1 - \\alpha) F_{1-\\gamma/2}` and :math:`1 - (1 - \\alpha)
          F_{\\gamma/2}` with :math:`F` on :math:`(n - 1, (n - 1)(k - 1))` degrees of
          freedom and :math:`\\gamma = 1 - ci`; rounded to 3 decimals by pingouin.
        * ``'n_responses'``: :math:`n`, responses used (after listwise deletion, or with
          at least one answered item under ``'pairwise'``).
        * ``'n_items'``: :math:`k`, items of the factor answered at least once.

    Notes
    -----
    Incomplete responses are removed here, not inside pingouin, because pingouin 0.7
    counts :math:`n` for the interval before its own listwise deletion; removing them
    first makes the interval use the responses that actually entered alpha.

    Examples
    --------
    >>> import pandas as pd
    >>> from analysis.reliability import cronbach_alpha_by_factor
    >>> answers = pd.DataFrame({
    ...     "response_id": [1, 1, 1, 2, 2, 2, 3, 3, 3, 4, 4, 4],
    ...     "item": ["a", "b", "c"] * 4,
    ...     "value": [1, 2, 1, 2, 2, 3, 3, 4, 3, 4, 4, 5],
    ... })
    >>> stats = cronbach_alpha_by_factor(answers, {"a": "f", "b": "f", "c": "f"})
    >>> stats[["factor", "alpha", "n_responses", "n_items"]]
      factor     alpha  n_responses  n_items
    0      f  0.933333            4        3
    """
    if not 0 < ci < 1:
        raise ValueError(f"ci must be between 0 and 1, got {ci}")
    group_columns = _as_column_list(groups)
    matrices = _factor_matrices_by_group(
        answers, item_factors, group_columns, reverse_items, response, item, value
    )
    rows = []
    for group, factor, matrix in matrices:
        if nan_policy == "listwise":
            matrix = matrix.dropna(how="any")
        alpha, ci_low, ci_high = _cronbach_alpha(matrix, nan_policy=nan_policy, ci=ci)
        rows.append(
            {
                **group,
                "factor": factor,
                "alpha": alpha,
                "ci_low": ci_low,
                "ci_high": ci_high,
                "n_responses": matrix.shape[0],
                "n_items": matrix.shape[1],
            }
        )
    columns = [*group_columns, "factor", "alpha", "ci_low", "ci_high", "n_responses", "n_items"]
    return pd.DataFrame(rows, columns=columns)


def item_total_correlations(
    answers: pd.DataFrame,
    item_factors: Mapping[str, str],
    *,
    response: str = "response_id",
    item: str = "item",
    value: str = "value",
    groups: str | list[str] | None = None,
    reverse_items: Iterable[str] = (),
) -> pd.DataFrame:
    """Corrected item-total correlation and alpha-if-deleted of every item.

    Parameters
    ----------
    answers : :py:class:`pandas.DataFrame`
        Long-format answers, one row per (response, item); ``value`` may be NaN.
    item_factors : mapping of str to str
        Item id -> factor id.
    response, item, value : str
        Names of the response-id, item-id and numeric answer columns.
    groups : str or list of str, optional
        Column(s) to compute the statistics separately for.
    reverse_items : iterable of str
        Reverse-keyed items, negated first, so a reverse item that works as intended shows
        a positive ``r_item_rest``.

    Returns
    -------
    stats : :py:class:`pandas.DataFrame`
        One row per (group, factor, item), items in the order of ``item_factors``, for
        items answered at least once:

        * group columns, if any.
        * ``'factor'``: factor id.
        * ``'<item>'``: item id (the column keeps the name of the ``item`` argument).
        * ``'r_item_rest'``: Pearson correlation between the item and the sum of the
          *other* items of its factor (the item is left out of the total so that it is
          not correlated with itself; R ``psych::alpha``'s ``r.drop``). NaN when either
          side has zero variance or the factor has fewer than 2 items.
        * ``'alpha_if_deleted'``: Cronbach's alpha of the factor without this item
          (``raw_alpha`` under "Reliability if an item is dropped" in ``psych::alpha``).
          NaN when fewer than 2 items would remain.
        * ``'n'``: responses used.

    Notes
    -----
    Responses missing any item of the factor are removed (listwise) before the factor's
    statistics are computed, so every number of a factor comes from the same responses.

    Examples
    --------
    >>> import pandas as pd
    >>> from analysis.reliability import item_total_correlations
    >>> answers = pd.DataFrame({
    ...     "response_id": [1, 1, 1, 2, 2, 2, 3, 3, 3, 4, 4, 4],
    ...     "item": ["a", "b", "c"] * 4,
    ...     "value": [1, 2, 1, 2, 2, 3, 3, 4, 3, 4, 4, 5],
    ... })
    >>> item_total_correlations(answers, {"a": "f", "b": "f", "c": "f"}).round(3)
      factor item  r_item_rest  alpha_if_deleted  n
    0      f    a        1.000             0.800  4
    1      f    b        0.800             0.960  4
    2      f    c        0.857             0.941  4
    """
    group_columns = _as_column_list(groups)
    matrices = _factor_matrices_by_group(
        answers, item_factors, group_columns, reverse_items, response, item, value
    )
    rows = []
    for group, factor, matrix in matrices:
        complete = matrix.dropna(how="any")
        for item_id in complete.columns:
            others = complete.drop(columns=item_id)
            rows.append(
                {
                    **group,
                    "factor": factor,
                    item: item_id,
                    "r_item_rest": _pearson(complete[item_id], others),
                    "alpha_if_deleted": _cronbach_alpha(others, nan_policy="listwise")[0],
                    "n": complete.shape[0],
                }
            )
    columns = [*group_columns, "factor", item, "r_item_rest", "alpha_if_deleted", "n"]
    return pd.DataFrame(rows, columns=columns)


def _keyed_answers(
    answers: pd.DataFrame,
    item_factors: Mapping[str, str],
    *,
    response: str,
    item: str,
    value: str,
    group_columns: list[str],
    reverse_items: Iterable[str],
) -> pd.DataFrame:
    """Validated answers with reverse-keyed items negated (enough for alpha and correlations)."""
    data = _validated_answers(
        answers, item_factors, response=response, item=item, value=value, required=group_columns
    )
    reverse = _validated_reverse_items(reverse_items, item_factors)
    is_reverse = data[item].isin(reverse)
    data.loc[is_reverse, value] = -data.loc[is_reverse, value]
    return data


def _factor_matrices_by_group(
    answers: pd.DataFrame,
    item_factors: Mapping[str, str],
    group_columns: list[str],
    reverse_items: Iterable[str],
    response: str,
    item: str,
    value: str,
) -> Iterator[tuple[dict[str, object], str, pd.DataFrame]]:
    """Per group and factor: the group's key columns, the factor, its response x item matrix.

    The answers are validated and reverse-keyed (:func:`_keyed_answers`) before the first
    matrix is yielded, so a malformed input raises as soon as the iteration starts.
    """
    data = _keyed_answers(
        answers,
        item_factors,
        response=response,
        item=item,
        value=value,
        group_columns=group_columns,
        reverse_items=reverse_items,
    )
    for group_key, group_data in _split_by_groups(data, group_columns):
        group = dict(zip(group_columns, group_key, strict=True))
        for factor, matrix in _factor_matrices(group_data, item_factors, response, item, value):
            yield group, factor, matrix


def _split_by_groups(
    data: pd.DataFrame, group_columns: list[str]
) -> Iterator[tuple[tuple[object, ...], pd.DataFrame]]:
    if not group_columns:
        yield (), data
        return
    yield from data.groupby(group_columns, sort=False, observed=True, dropna=False)


def _factor_matrices(
    data: pd.DataFrame,
    item_factors: Mapping[str, str],
    response: str,
    item: str,
    value: str,
) -> Iterator[tuple[str, pd.DataFrame]]:
    """Per factor, the response x item matrix of answered items (rows/columns all-NaN dropped)."""
    items_of: dict[str, list[str]] = {}
    for item_id, factor in item_factors.items():
        items_of.setdefault(factor, []).append(item_id)
    wide = _response_by_item(data, response, item, value)
    for factor, factor_items in items_of.items():
        matrix = wide.reindex(columns=[i for i in factor_items if i in wide.columns])
        yield factor, matrix.dropna(axis=1, how="all").dropna(axis=0, how="all")


def _response_by_item(data: pd.DataFrame, response: str, item: str, value: str) -> pd.DataFrame:
    """``data.pivot(index=response, columns=item, values=value)`` for unique pairs, in numpy.

    pandas' pivot takes about half a second per call on the 1.8 million answers of 20,000
    participants; the (response, item) pairs are unique (checked by ``_validated_answers``).
    """
    response_codes, responses = pd.factorize(data[response], sort=True)
    item_codes, items = pd.factorize(data[item])
    matrix = np.full((len(responses), len(items)), np.nan)
    matrix[response_codes, item_codes] = data[value].to_numpy(dtype=float)
    return pd.DataFrame(
        matrix, index=pd.Index(responses, name=response), columns=pd.Index(items, name=item)
    )


def _cronbach_alpha(
    matrix: pd.DataFrame, *, nan_policy: NanPolicy, ci: float = 0.95
) -> tuple[float, float, float]:
    """Alpha and CI bounds from pingouin, NaN where alpha is undefined instead of an error."""
    n, k = matrix.shape
    if n < 2 or k < 2:
        return np.nan, np.nan, np.nan
    values = matrix.to_numpy(dtype=float)
    # Zero total variance (everybody gave the same answers) makes alpha 0/0.
    with np.errstate(divide="ignore", invalid="ignore"):
        if np.isnan(values).any():
            alpha, (low, high) = pg.cronbach_alpha(data=matrix, nan_policy=nan_policy, ci=ci)
        else:
            alpha, low, high = _complete_cronbach_alpha(values, ci)
    if not np.isfinite(alpha):
        return np.nan, np.nan, np.nan
    return float(alpha), float(low), float(high)


def _complete_cronbach_alpha(values: np.ndarray, ci: float) -> tuple[float, float, float]:
    """:func:`pingouin.cronbach_alpha` of a complete responses × items array, without pandas.

    Same formulas and the same rounding of the Feldt interval to 3 decimals.
    """
    n, k = values.shape
    covariance = np.cov(values, rowvar=False)
    alpha = (k / (k - 1)) * (1 - np.trace(covariance) / covariance.sum())
    tail = 1 - ci
    df1, df2 = n - 1, (n - 1) * (k - 1)
    low = 1 - (1 - alpha) * scipy.stats.f.isf(tail / 2, df1, df2)
    high = 1 - (1 - alpha) * scipy.stats.f.isf(1 - tail / 2, df1, df2)
    return float(alpha), float(np.round(low, 3)), float(np.round(high, 3))


def _pearson(item_values: pd.Series, other_items: pd.DataFrame) -> float:
    if other_items.shape[1] == 0 or item_values.shape[0] < 2:
        return np.nan
    rest = other_items.sum(axis=1)
    if item_values.std() == 0 or rest.std() == 0:
        return np.nan
    return float(np.corrcoef(item_values, rest)[0, 1])


def _as_column_list(groups: str | list[str] | None) -> list[str]:
    if groups is None:
        return []
    if isinstance(groups, str):
        return [groups]
    return list(groups)
