"""Questionnaire scoring: reverse keying, factor means and normalisation to [0, 1].

Answers come in long format, one row per answered item, as exported by the study server.
Nothing here knows about a particular instrument: pass the item -> factor map (for shipped
instruments, ``app.instruments.item_factor_map``) and the scale bounds.
"""

from __future__ import annotations

from collections.abc import Hashable, Iterable, Mapping
from typing import TypeVar

import numpy as np
import pandas as pd

from analysis._checks import require_columns

__all__ = [
    "factor_scores",
    "normalize_score",
    "one_response_scores",
    "pivot_factor_scores",
    "reverse_score",
]

ScoreLike = TypeVar("ScoreLike", float, np.ndarray, pd.Series)

# Columns that ``factor_scores`` writes; an input column with one of these names is never
# carried through, so it cannot shadow a computed value.
_SCORE_COLUMNS = ("factor", "score", "score_norm", "n_items")


def normalize_score(score: ScoreLike, scale_min: float, scale_max: float) -> ScoreLike:
    """Map a score from ``[scale_min, scale_max]`` onto ``[0, 1]``.

    Parameters
    ----------
    score : float, :py:class:`numpy.ndarray` or :py:class:`pandas.Series`
        Score(s) on the original scale. NaN stays NaN.
    scale_min, scale_max : float
        Bounds of the response scale, e.g. 1 and 9 for RoSAS.

    Returns
    -------
    normalized : same type as ``score``
        :math:`(x - \\min) / (\\max - \\min)`; a Series keeps its index.

    Examples
    --------
    >>> from analysis.scoring import normalize_score
    >>> normalize_score(5, 1, 9)
    0.5
    """
    _check_scale(scale_min, scale_max)
    return (score - scale_min) / (scale_max - scale_min)


def reverse_score(value: ScoreLike, scale_min: float, scale_max: float) -> ScoreLike:
    """Reverse-key a response: ``scale_min + scale_max - value``.

    Parameters
    ----------
    value : float, :py:class:`numpy.ndarray` or :py:class:`pandas.Series`
        Response(s) on the original scale. NaN stays NaN.
    scale_min, scale_max : float
        Bounds of the response scale.

    Returns
    -------
    reversed : same type as ``value``
        The response mirrored around the scale midpoint (on 1..9: 1 -> 9, 2 -> 8, 5 -> 5).

    Examples
    --------
    >>> from analysis.scoring import reverse_score
    >>> reverse_score(2, 1, 5)
    4
    """
    _check_scale(scale_min, scale_max)
    return scale_min + scale_max - value


def factor_scores(
    answers: pd.DataFrame,
    item_factors: Mapping[str, str],
    *,
    scale_min: int,
    scale_max: int,
    reverse_items: Iterable[str] = (),
    response: str = "response_id",
    item: str = "item",
    value: str = "value",
) -> pd.DataFrame:
    """Score each factor of each questionnaire response as the mean of its items.

    Parameters
    ----------
    answers : :py:class:`pandas.DataFrame`
        Long-format answers, one row per (response, item). ``value`` may be NaN for a
        skipped item. Other columns are carried through when they are constant within a
        response (participant, condition, trial...); columns that vary within a response
        (e.g. the time an item was answered) are dropped.
    item_factors : mapping of str to str
        Item id -> factor id, e.g. ``{"happy": "warmth", ...}``. Output factors follow the
        order of first appearance in this mapping.
    scale_min, scale_max : int
        Bounds of the response scale, e.g. 1 and 9 for RoSAS.
    reverse_items : iterable of str
        Items scored as ``scale_min + scale_max - value`` before averaging.
    response, item, value : str
        Names of the response-id, item-id and numeric answer columns in ``answers``.

    Returns
    -------
    scores : :py:class:`pandas.DataFrame`
        One row per (response, factor) for every factor of ``item_factors``, responses in
        order of first appearance:

        * ``<response>``: the response id.
        * carried columns, if any.
        * ``'factor'``: factor id.
        * ``'score'``: :math:`\\bar{x} = \\frac{1}{m}\\sum_{i=1}^{m} x_i` over the
          :math:`m` answered items of the factor, after reverse keying.
        * ``'score_norm'``: the score mapped onto [0, 1],
          :math:`(\\bar{x} - \\min) / (\\max - \\min)`.
        * ``'n_items'``: :math:`m`, the number of the factor's items answered (non-NaN).

    Raises
    ------
    ValueError
        If a column is missing, an item (or reverse item) is not in ``item_factors``, a
        response id is missing, a (response, item) pair occurs twice, or a value is not
        numeric or lies outside ``[scale_min, scale_max]``.

    Notes
    -----
    Missing answers are skipped, not imputed: a factor's score is the mean of the items
    that were answered, and ``n_items`` says how many that was, so a threshold (e.g. keep
    scores with at least 4 of 6 items) can be applied afterwards. A factor with no answered
    item has ``score`` NaN and ``n_items`` 0.

    Examples
    --------
    >>> import pandas as pd
    >>> from analysis.scoring import factor_scores
    >>> answers = pd.DataFrame({
    ...     "response_id": [1, 1, 1, 1],
    ...     "item": ["happy", "social", "scary", "strange"],
    ...     "value": [9, 7, 1, 2],
    ... })
    >>> item_factors = {"happy": "warmth", "social": "warmth",
    ...                 "scary": "discomfort", "strange": "discomfort"}
    >>> factor_scores(answers, item_factors, scale_min=1, scale_max=9)
       response_id      factor  score  score_norm  n_items
    0            1      warmth    8.0      0.8750        2
    1            1  discomfort    1.5      0.0625        2
    """
    _check_scale(scale_min, scale_max)
    data = _validated_answers(answers, item_factors, response=response, item=item, value=value)
    reverse = _validated_reverse_items(reverse_items, item_factors)
    values = data[value]
    outside = values.notna() & ((values < scale_min) | (values > scale_max))
    if outside.any():
        bad = data.loc[outside, [response, item, value]].head(3).to_dict("records")
        raise ValueError(
            f"{int(outside.sum())} value(s) outside the scale [{scale_min}, {scale_max}], "
            f"e.g. {bad}"
        )
    keyed = values.where(~data[item].isin(reverse), reverse_score(values, scale_min, scale_max))

    factor_order = list(dict.fromkeys(item_factors.values()))
    every_pair = pd.MultiIndex.from_product(
        [pd.unique(data[response]), factor_order], names=[response, "factor"]
    )
    scores = (
        pd.DataFrame({response: data[response], "factor": data[item].map(item_factors)})
        .assign(keyed=keyed)
        .groupby([response, "factor"], sort=False, observed=True)["keyed"]
        .agg(score="mean", n_items="count")
        # Factors a response never reached still get a row, so every response has the
        # same shape and a missing factor is visible as n_items == 0.
        .reindex(every_pair)
        .reset_index()
    )
    scores["n_items"] = scores["n_items"].fillna(0).astype(int)
    scores["score_norm"] = normalize_score(scores["score"], scale_min, scale_max)

    carried = _response_level_columns(data, response, exclude=[item, value, *_SCORE_COLUMNS])
    if carried:
        per_response = data.drop_duplicates(subset=response)[[response, *carried]]
        scores = scores.merge(per_response, on=response, how="left", validate="many_to_one")
    return scores[[response, *carried, "factor", "score", "score_norm", "n_items"]]


def one_response_scores(
    values: Mapping[str, float | None],
    item_factors: Mapping[str, str],
    scale_min: float,
    scale_max: float,
    *,
    reverse_items: Iterable[str] = (),
) -> dict[str, float | None]:
    """The factor scores of one response, in plain Python: :func:`factor_scores` of its answers.

    The study server stores these when a response arrives or is corrected (no pandas on the
    tablet's submit path); the statistics check them against :func:`factor_scores` of the
    answers (``tests/app/services/test_response_scores.py``). Answers are integers on the
    server, so the sums are exact and the means equal pandas' to the last bit.

    Parameters
    ----------
    values : mapping of str to float or None
        Item id -> answered value (None or NaN: skipped). Items not in ``item_factors``
        are not scored.
    item_factors : mapping of str to str
        Item id -> factor id.
    scale_min, scale_max : float
        Bounds of the response scale.
    reverse_items : iterable of str
        Items scored as ``scale_min + scale_max - value``.

    Returns
    -------
    dict
        ``<factor>`` (mean of the answered items) for every factor of ``item_factors`` in
        order of first appearance, then ``<factor>_norm`` (:func:`normalize_score`); None for
        a factor without an answered item.

    Examples
    --------
    >>> from analysis.scoring import one_response_scores
    >>> item_factors = {"happy": "warmth", "social": "warmth",
    ...                 "scary": "discomfort", "strange": "discomfort"}
    >>> one_response_scores({"happy": 9, "social": 7, "scary": 1, "strange": 2},
    ...                     item_factors, 1, 9)
    {'warmth': 8.0, 'discomfort': 1.5, 'warmth_norm': 0.875, 'discomfort_norm': 0.0625}
    """
    _check_scale(scale_min, scale_max)
    reverse = set(reverse_items)
    sums: dict[str, float] = {}
    counts: dict[str, int] = {}
    for factor in item_factors.values():
        sums.setdefault(factor, 0.0)
        counts.setdefault(factor, 0)
    for item, value in values.items():
        factor = item_factors.get(item)
        if factor is None or value is None or value != value:  # NaN: skipped
            continue
        keyed = scale_min + scale_max - value if item in reverse else value
        sums[factor] += keyed
        counts[factor] += 1
    means = {f: (sums[f] / counts[f] if counts[f] else None) for f in sums}
    normalised = {
        f"{f}_norm": None if m is None else normalize_score(m, scale_min, scale_max)
        for f, m in means.items()
    }
    return {**means, **normalised}


def pivot_factor_scores(scores: pd.DataFrame, *, response: str = "response_id") -> pd.DataFrame:
    """Reshape :func:`factor_scores` output to one row per response.

    Parameters
    ----------
    scores : :py:class:`pandas.DataFrame`
        Long factor scores with columns ``<response>``, ``'factor'``, ``'score'`` and
        ``'score_norm'``; other columns (except ``'n_items'``) are carried through.
    response : str
        Name of the response-id column.

    Returns
    -------
    wide : :py:class:`pandas.DataFrame`
        One row per response, in order of first appearance:

        * ``<response>`` and the carried columns.
        * ``'<factor>'``: the factor's score, one column per factor, in order of first
          appearance in ``scores``.
        * ``'<factor>_norm'``: the factor's normalised score, same order.

        ``'n_items'`` is not kept; filter on it in the long frame first if needed.

    Examples
    --------
    >>> import pandas as pd
    >>> from analysis.scoring import pivot_factor_scores
    >>> long = pd.DataFrame({
    ...     "response_id": [1, 1], "factor": ["warmth", "discomfort"],
    ...     "score": [8.0, 1.5], "score_norm": [0.875, 0.0625], "n_items": [2, 2],
    ... })
    >>> pivot_factor_scores(long)
       response_id  warmth  discomfort  warmth_norm  discomfort_norm
    0            1     8.0         1.5        0.875           0.0625
    """
    require_columns(scores, [response, "factor", "score", "score_norm"], name="scores")
    if scores.duplicated(subset=[response, "factor"]).any():
        raise ValueError(f"scores has more than one row for some ({response}, factor) pair")
    responses = pd.unique(scores[response])
    factors = list(pd.unique(scores["factor"]))
    carried = [c for c in scores.columns if c not in (response, *_SCORE_COLUMNS)]
    clashing = sorted(set(carried) & {*factors, *(f"{f}_norm" for f in factors)})
    if clashing:
        raise ValueError(f"carried column(s) {clashing} would clash with factor score columns")

    def one_value_per_factor(column: str) -> pd.DataFrame:
        return scores.pivot(index=response, columns="factor", values=column).reindex(
            index=responses, columns=factors
        )

    wide = pd.concat(
        [one_value_per_factor("score"), one_value_per_factor("score_norm").add_suffix("_norm")],
        axis=1,
    )
    wide.columns.name = None
    wide = wide.rename_axis(response).reset_index()
    if carried:
        per_response = scores.drop_duplicates(subset=response)[[response, *carried]]
        wide = per_response.merge(wide, on=response, how="left", validate="one_to_one")
    return wide.reset_index(drop=True)


def _validated_answers(
    answers: pd.DataFrame,
    item_factors: Mapping[str, str],
    *,
    response: str,
    item: str,
    value: str,
    required: Iterable[str] = (),
) -> pd.DataFrame:
    """Check long answers against ``item_factors``; return a copy with float values.

    Shared by :mod:`analysis.scoring` and :mod:`analysis.reliability` so both reject the
    same malformed input with the same messages. Not part of the public API.
    """
    require_columns(answers, [response, item, value, *required], name="answers")
    if not item_factors:
        raise ValueError("item_factors is empty")
    unknown = sorted(map(str, set(answers[item].unique()) - set(item_factors)))
    if unknown:
        raise ValueError(f"item(s) not in item_factors: {unknown}")
    if answers[response].isna().any():
        raise ValueError(f"{int(answers[response].isna().sum())} row(s) have no {response!r}")
    repeated = answers.duplicated(subset=[response, item])
    if repeated.any():
        example = answers.loc[repeated, [response, item]].head(3).to_dict("records")
        raise ValueError(f"item answered more than once in a response, e.g. {example}")
    data = answers.copy()
    try:
        data[value] = pd.to_numeric(data[value], errors="raise").astype(float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"column {value!r} must be numeric: {exc}") from exc
    return data


def _validated_reverse_items(
    reverse_items: Iterable[str], item_factors: Mapping[str, str]
) -> set[str]:
    if isinstance(reverse_items, str):
        # A bare string would otherwise be taken as a set of one-letter items.
        raise TypeError("reverse_items must be an iterable of item ids, not a string")
    reverse = set(reverse_items)
    unknown = sorted(reverse - set(item_factors))
    if unknown:
        raise ValueError(f"reverse item(s) not in item_factors: {unknown}")
    return reverse


def _response_level_columns(
    data: pd.DataFrame, response: str, *, exclude: Iterable[str]
) -> list[Hashable]:
    """Columns that hold a single value (NaN counts as one) within every response."""
    candidates = [c for c in data.columns if c != response and c not in set(exclude)]
    if not candidates or data.empty:
        return candidates
    distinct = data.groupby(response, sort=False, observed=True)[candidates].nunique(dropna=False)
    return [c for c in candidates if (distinct[c] <= 1).all()]


def _check_scale(scale_min: float, scale_max: float) -> None:
    if not scale_min < scale_max:
        raise ValueError(f"scale_min ({scale_min}) must be less than scale_max ({scale_max})")
