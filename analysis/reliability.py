"""Internal consistency of questionnaire factors: Cronbach's alpha and item-rest statistics.

The reference study checked that RoSAS keeps its three factors in a navigation setting by
computing Cronbach's alpha per factor on its own data; these functions do that from the
long answers export, per factor and optionally per group (condition, robot...).

A participant who answers the questionnaire once per condition gives several responses to the
pooled alpha, and those responses are not independent, which Feldt's interval assumes. Given
the participant column (``subject``), :func:`cronbach_alpha_by_factor` reports a
participant-clustered bootstrap interval instead and says which interval it shows
(``ci_method``).
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Mapping
from typing import Literal

import numpy as np
import pandas as pd
import pingouin as pg
import scipy.stats

from analysis._checks import require_columns
from analysis.scoring import _validated_answers, _validated_reverse_items

__all__ = ["bootstrap_alphas", "cronbach_alpha_by_factor", "item_total_correlations"]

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
    subject: str | None = None,
    n_boot: int = 2000,
    seed: int = 42,
) -> pd.DataFrame:
    """Cronbach's alpha of each factor, with a participant bootstrap or Feldt's interval.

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
    subject : str, optional
        Column with the participant of each response (one per response). When a participant
        gives several responses to one alpha (e.g. one per condition), the interval shown is
        the participant bootstrap; without it every response counts as independent (Feldt).
    n_boot : int
        Bootstrap replicates, :math:`B` (default 2000).
    seed : int
        Seed of :func:`numpy.random.default_rng` for the replicates (default 42), reported in
        ``ci_method``; the same seed gives the same interval.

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
        * ``'ci_low'``, ``'ci_high'``: the interval shown, the one ``ci_method`` names:
          the participant bootstrap when some participant gave several responses, otherwise
          Feldt's interval.
        * ``'ci_method'``: ``"participant bootstrap (B=2000, seed=42)"``, ``"Feldt (one
          response per participant)"``, ``"Feldt (responses treated as independent: no
          subject column)"``, ``"none: participant bootstrap needs 3 participants (2)"``, or
          missing (NA) when alpha is undefined.
        * ``'feldt_ci_low'``, ``'feldt_ci_high'``: Feldt's interval, :math:`1 - (1 -
          \\alpha) F_{1-\\gamma/2}` and :math:`1 - (1 - \\alpha) F_{\\gamma/2}` with
          :math:`F` on :math:`(n - 1, (n - 1)(k - 1))` degrees of freedom and :math:`\\gamma
          = 1 - ci`, rounded to 3 decimals by pingouin; valid for independent responses.
        * ``'n_responses'``: :math:`n`, responses used (after listwise deletion, or with
          at least one answered item under ``'pairwise'``).
        * ``'n_participants'``: participants among them (NA without ``subject``).
        * ``'n_items'``: :math:`k`, items of the factor answered at least once.

    Notes
    -----
    Incomplete responses are removed here, not inside pingouin, because pingouin 0.7
    counts :math:`n` for the interval before its own listwise deletion; removing them
    first makes the interval use the responses that actually entered alpha.

    The participant bootstrap resamples the :math:`S` participants of the factor's responses
    with replacement, each drawn participant bringing all their responses: participants are
    sorted by id, replicate :math:`b` draws ``rng.integers(0, S, size=S)`` from
    ``rng = numpy.random.default_rng(seed)``, and alpha is recomputed on the responses drawn
    (with the same ``nan_policy``). The interval is the percentile interval of the
    :math:`B` alphas (:func:`numpy.quantile` at :math:`\\gamma/2` and :math:`1 -
    \\gamma/2`, linear interpolation; replicates with an undefined alpha left out); not
    rounded. The alphas of all replicates come from per-participant sums of the items and
    their products, weighted by how often each participant was drawn (one matrix product per
    chunk of replicates), so 2000 replicates take about 0.02 s per factor for 20 participants
    and 0.2 s for 2000. At least 3 participants are needed.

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
    >>> stats.at[0, "ci_method"]
    'Feldt (responses treated as independent: no subject column)'
    """
    if not 0 < ci < 1:
        raise ValueError(f"ci must be between 0 and 1, got {ci}")
    if n_boot < 1:
        raise ValueError(f"n_boot must be at least 1, got {n_boot}")
    group_columns = _as_column_list(groups)
    subject_of = None if subject is None else _subject_of(answers, response, subject)
    matrices = _factor_matrices_by_group(
        answers, item_factors, group_columns, reverse_items, response, item, value
    )
    rows = []
    for group, factor, matrix in matrices:
        if nan_policy == "listwise":
            matrix = matrix.dropna(how="any")
        alpha, feldt_low, feldt_high = _cronbach_alpha(matrix, nan_policy=nan_policy, ci=ci)
        n_participants: int | None = None
        low, high, method = feldt_low, feldt_high, _FELDT_INDEPENDENT
        if subject_of is not None:
            codes = pd.factorize(subject_of.reindex(matrix.index), sort=True)[0]
            n_participants = int(codes.max()) + 1 if len(codes) else 0
            if n_participants == len(codes):
                method = _FELDT_ONE_EACH
            elif n_participants < _MIN_BOOTSTRAP_PARTICIPANTS:
                low, high = np.nan, np.nan
                method = (
                    f"none: participant bootstrap needs {_MIN_BOOTSTRAP_PARTICIPANTS} "
                    f"participants ({n_participants})"
                )
            elif np.isfinite(alpha):
                replicates = bootstrap_alphas(matrix.to_numpy(float), codes, n_boot, seed)
                low, high = _percentile_interval(replicates, ci)
                method = f"participant bootstrap (B={n_boot}, seed={seed})"
        rows.append(
            {
                **group,
                "factor": factor,
                "alpha": alpha,
                "ci_low": low,
                "ci_high": high,
                "ci_method": method if np.isfinite(alpha) else None,
                "feldt_ci_low": feldt_low,
                "feldt_ci_high": feldt_high,
                "n_responses": matrix.shape[0],
                "n_participants": n_participants,
                "n_items": matrix.shape[1],
            }
        )
    columns = [*group_columns, "factor", *_ALPHA_COLUMNS]
    out = pd.DataFrame(rows, columns=columns)
    return out.astype({"n_participants": "Int64", "ci_method": "object"})


_ALPHA_COLUMNS = (
    "alpha",
    "ci_low",
    "ci_high",
    "ci_method",
    "feldt_ci_low",
    "feldt_ci_high",
    "n_responses",
    "n_participants",
    "n_items",
)
_FELDT_INDEPENDENT = "Feldt (responses treated as independent: no subject column)"
_FELDT_ONE_EACH = "Feldt (one response per participant)"
_MIN_BOOTSTRAP_PARTICIPANTS = 3
#: Replicates x participants per chunk of the bootstrap (bounds its memory to ~16 MB).
_BOOTSTRAP_CHUNK_CELLS = 2_000_000


def bootstrap_alphas(
    values: np.ndarray, subject_codes: np.ndarray, n_boot: int = 2000, seed: int = 42
) -> np.ndarray:
    """Cronbach's alpha of ``n_boot`` participant-bootstrap samples of a responses x items array.

    Parameters
    ----------
    values : numpy.ndarray
        Responses x items; NaN for an unanswered item (covariances are then pairwise, as
        :func:`pingouin.cronbach_alpha` with ``nan_policy="pairwise"``).
    subject_codes : numpy.ndarray
        Participant of each response as codes ``0 .. S - 1`` (every code used).
    n_boot : int
        Replicates, :math:`B`.
    seed : int
        Seed of :func:`numpy.random.default_rng`.

    Returns
    -------
    numpy.ndarray
        :math:`B` alphas (NaN where a replicate's alpha is undefined). Replicate :math:`b`
        holds the responses of the participants ``rng.integers(0, S, size=S)`` (the
        :math:`b`-th such draw), each with all of their responses, so a loop calling
        :func:`pingouin.cronbach_alpha` on those rows gives the same numbers.

    Notes
    -----
    For items :math:`j, l`, the covariance over the responses answering both is
    :math:`(P_{jl} - X_{jl} X_{lj} / N_{jl}) / (N_{jl} - 1)` with :math:`N_{jl}` the count,
    :math:`X_{jl}` the sum of item :math:`j` and :math:`P_{jl}` the sum of products over
    those responses. Each is a sum over participants, so a replicate's is the per-participant
    sums weighted by the times each participant was drawn: one matrix product for all
    replicates of a chunk. Items are centred first (alpha does not change) to keep the
    differences of sums accurate.
    """
    n, k = values.shape
    n_subjects = int(subject_codes.max()) + 1
    present = ~np.isnan(values)
    centred = np.where(present, values - np.nanmean(values, axis=0), 0.0)
    answered = present.astype(float)
    per_response = np.concatenate(
        [
            (answered[:, :, None] * answered[:, None, :]).reshape(n, k * k),
            (centred[:, :, None] * answered[:, None, :]).reshape(n, k * k),
            (centred[:, :, None] * centred[:, None, :]).reshape(n, k * k),
        ],
        axis=1,
    )
    per_subject = np.zeros((n_subjects, per_response.shape[1]))
    np.add.at(per_subject, subject_codes, per_response)
    rng = np.random.default_rng(seed)
    chunk = max(1, _BOOTSTRAP_CHUNK_CELLS // n_subjects)
    alphas = np.empty(n_boot)
    for start in range(0, n_boot, chunk):
        size = min(chunk, n_boot - start)
        draws = rng.integers(0, n_subjects, size=(size, n_subjects))
        cells = draws + (np.arange(size) * n_subjects)[:, None]
        weights = np.bincount(cells.ravel(), minlength=size * n_subjects).reshape(size, n_subjects)
        sums = (weights @ per_subject).reshape(size, 3, k, k)
        count, total, products = sums[:, 0], sums[:, 1], sums[:, 2]
        with np.errstate(invalid="ignore", divide="ignore"):
            covariance = (products - total * np.swapaxes(total, 1, 2) / count) / (count - 1)
            alphas[start : start + size] = (k / (k - 1)) * (
                1 - np.trace(covariance, axis1=1, axis2=2) / covariance.sum(axis=(1, 2))
            )
    alphas[~np.isfinite(alphas)] = np.nan
    return alphas


def _percentile_interval(replicates: np.ndarray, ci: float) -> tuple[float, float]:
    finite = replicates[np.isfinite(replicates)]
    if finite.size == 0:
        return np.nan, np.nan
    tail = 1 - ci
    low, high = np.quantile(finite, [tail / 2, 1 - tail / 2])
    return float(low), float(high)


def _subject_of(answers: pd.DataFrame, response: str, subject: str) -> pd.Series:
    """The participant of each response id, or ValueError when one is missing or ambiguous."""
    require_columns(answers, [response, subject], name="answers")
    pairs = answers[[response, subject]].drop_duplicates()
    if pairs[subject].isna().any():
        raise ValueError(f"{int(pairs[subject].isna().sum())} response(s) have no {subject!r}")
    shared = pairs[response].duplicated(keep=False)
    if shared.any():
        example = sorted(map(str, pairs.loc[shared, response].unique()[:3]))
        raise ValueError(f"response(s) with more than one {subject!r}, e.g. {example}")
    return pairs.set_index(response)[subject]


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
