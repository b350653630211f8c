"""Data-quality checks to run before the statistics.

Each check takes a long-format :class:`pandas.DataFrame` plus column names and returns one row
per entity (questionnaire response or trial) with a ``flag`` column: the reason the entity is
suspicious, or missing (NA) when it passed. ``frame[frame["flag"].notna()]`` keeps the flagged
rows. :func:`quality_flags` runs the checks that apply to the frames it is given and stacks the
flagged entities into one ``kind`` / ``entity`` / ``reason`` table for review.

The checks flag; they never drop data. Excluding a participant is the analyst's decision and
belongs in the study report.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd

from analysis._checks import require_columns

__all__ = [
    "ROBOT_METRICS",
    "aborted_trials",
    "fast_responses",
    "quality_flags",
    "straightlining",
    "trials_without_robot_metrics",
]

#: The six robot-centered metrics a robot trial is expected to report.
ROBOT_METRICS: tuple[str, ...] = ("R_extra_r", "R_extra_h", "R_dist", "R_succ", "R_haza", "R_dec")


def _flag_column(reasons: Sequence[str | None]) -> pd.Series:
    return pd.Series(list(reasons), dtype="str")


def straightlining(
    answers: pd.DataFrame,
    *,
    response: str = "response_id",
    value: str = "value",
    min_items: int = 3,
) -> pd.DataFrame:
    """Flag questionnaire responses that give the same answer to every item.

    Parameters
    ----------
    answers : pandas.DataFrame
        One row per answered item, with the response it belongs to.
    response : str
        Column identifying the questionnaire response (one participant filling one form).
    value : str
        Column with the answer (any comparable value; missing answers are ignored).
    min_items : int
        Responses with fewer answered items are never flagged: two equal answers say little.

    Returns
    -------
    pandas.DataFrame
        One row per response, in order of first appearance:

        * ``response``: the response id.
        * ``n_items``: answered items (non-missing values).
        * ``n_distinct``: distinct answers among them.
        * ``flag``: ``"straight-lining: all N answers are V"`` when ``n_distinct == 1`` and
          ``n_items >= min_items``; NA otherwise.

    Notes
    -----
    RoSAS mixes positive (warmth, competence) and negative (discomfort) items, so the same
    answer to all 18 cannot be a considered rating of a robot. Answers are compared as given,
    before any normalisation.

    Examples
    --------
    >>> import pandas as pd
    >>> from analysis.quality import straightlining
    >>> answers = pd.DataFrame(
    ...     {"response_id": ["a"] * 4 + ["b"] * 4, "value": [5, 5, 5, 5, 2, 7, 3, 5]}
    ... )
    >>> straightlining(answers)
      response  n_items  n_distinct                                  flag
    0        a        4           1  straight-lining: all 4 answers are 5
    1        b        4           4                                   NaN
    """
    require_columns(answers, [response, value], name="answers")
    grouped = answers.groupby(response, sort=False, observed=True, dropna=True)[value]
    out = pd.DataFrame(
        {
            "response": grouped.count().index,
            "n_items": grouped.count().to_numpy(),
            "n_distinct": grouped.nunique().to_numpy(),
        }
    )
    first = grouped.first().to_numpy()
    reasons = [
        f"straight-lining: all {n} answers are {v}" if d == 1 and n >= min_items else None
        for n, d, v in zip(out["n_items"], out["n_distinct"], first, strict=True)
    ]
    out["flag"] = _flag_column(reasons)
    return out


def fast_responses(
    responses: pd.DataFrame,
    *,
    duration: str = "total_time_s",
    n_items: str = "n_items",
    min_seconds_per_item: float = 1.0,
    response: str = "response_id",
) -> pd.DataFrame:
    """Flag questionnaire responses completed too quickly to have been read.

    Parameters
    ----------
    responses : pandas.DataFrame
        One row per questionnaire response.
    duration : str
        Column with the time from the first item shown to submission, in seconds.
    n_items : str
        Column with the number of items in the form.
    min_seconds_per_item : float
        Threshold in seconds per item. The default, 1 s, is deliberately lenient: reading a
        RoSAS adjective and tapping a 9-point scale takes longer, so a faster response was
        almost certainly tapped through. Careless-responding studies often use 2 s per item
        for longer statements.
    response : str
        Column identifying the response.

    Returns
    -------
    pandas.DataFrame
        One row per response, in input order:

        * ``response``: the response id.
        * ``duration``: seconds taken.
        * ``n_items``: items in the form.
        * ``seconds_per_item``: ``duration / n_items`` (NaN if either is missing or
          ``n_items`` is not positive).
        * ``flag``: ``"fast: X s per item (< T s)"`` when
          ``seconds_per_item < min_seconds_per_item``; NA otherwise (including when the
          duration is unknown).

    Examples
    --------
    >>> import pandas as pd
    >>> from analysis.quality import fast_responses
    >>> responses = pd.DataFrame(
    ...     {"response_id": ["a", "b"], "total_time_s": [9.0, 95.0], "n_items": [18, 18]}
    ... )
    >>> fast_responses(responses)[["response", "seconds_per_item", "flag"]].round(2)
      response  seconds_per_item                           flag
    0        a              0.50  fast: 0.50 s per item (< 1 s)
    1        b              5.28                            NaN
    """
    require_columns(responses, [response, duration, n_items], name="responses")
    if min_seconds_per_item <= 0:
        raise ValueError("min_seconds_per_item must be positive")
    secs = pd.to_numeric(responses[duration], errors="coerce").astype("float64")
    items = pd.to_numeric(responses[n_items], errors="coerce").astype("float64")
    per_item = (secs / items.where(items > 0)).to_numpy()
    reasons = [
        f"fast: {s:.2f} s per item (< {min_seconds_per_item:g} s)"
        if np.isfinite(s) and s < min_seconds_per_item
        else None
        for s in per_item
    ]
    return pd.DataFrame(
        {
            "response": responses[response].to_numpy(),
            "duration": secs.to_numpy(),
            "n_items": items.to_numpy(),
            "seconds_per_item": per_item,
            "flag": _flag_column(reasons),
        }
    )


def trials_without_robot_metrics(
    trials: pd.DataFrame,
    *,
    trial: str = "trial_id",
    metrics: Sequence[str] = ROBOT_METRICS,
    condition: str | None = "condition",
    no_robot_conditions: Sequence[str] = ("HH",),
) -> pd.DataFrame:
    """Flag robot trials for which some or all robot-centered metrics never arrived.

    Parameters
    ----------
    trials : pandas.DataFrame
        One row per trial, with one column per metric (missing = not received).
    trial : str
        Column identifying the trial.
    metrics : sequence of str
        Metric columns a robot trial must have. Columns absent from ``trials`` count as
        missing for every trial.
    condition : str or None
        Column with the condition. Trials in ``no_robot_conditions`` are exempt. None checks
        every trial.
    no_robot_conditions : sequence of str
        Conditions without a robot (the human-human control), compared case-insensitively.

    Returns
    -------
    pandas.DataFrame
        One row per trial, in input order:

        * ``trial``: the trial id.
        * ``n_missing``: how many of ``metrics`` are missing (0 for exempt trials).
        * ``missing``: their names, comma-separated (empty if none).
        * ``flag``: ``"no robot metrics"`` if all are missing, ``"missing robot metrics:
          ..."`` if some are; NA otherwise.

    Examples
    --------
    >>> import pandas as pd
    >>> from analysis.quality import trials_without_robot_metrics
    >>> trials = pd.DataFrame(
    ...     {
    ...         "trial_id": [1, 2, 3],
    ...         "condition": ["SNL", "HH", "TDP"],
    ...         "R_dist": [0.97, None, None],
    ...         "R_dec": [0.55, None, 0.61],
    ...     }
    ... )
    >>> trials_without_robot_metrics(trials, metrics=["R_dist", "R_dec"])
       trial  n_missing missing                           flag
    0      1          0                                    NaN
    1      2          0                                    NaN
    2      3          1  R_dist  missing robot metrics: R_dist
    """
    metrics = [metrics] if isinstance(metrics, str) else list(metrics)
    require_columns(trials, [trial, *([condition] if condition is not None else [])], name="trials")
    present = trials.reindex(columns=metrics)  # absent columns become all-NaN
    missing_mask = present.isna().to_numpy().copy()  # to_numpy may be a read-only view
    if condition is not None:
        exempt_codes = {str(c).casefold() for c in no_robot_conditions}
        codes, conditions = pd.factorize(trials[condition], use_na_sentinel=False)
        exempt_condition = np.array(
            [str(c).casefold() in exempt_codes for c in conditions], dtype=bool
        )
        missing_mask[exempt_condition[codes]] = False
    counts = missing_mask.sum(axis=1)
    # A study has a handful of distinct patterns of missing metrics: describe each once.
    if len(missing_mask):
        patterns, pattern_of_row = np.unique(missing_mask, axis=0, return_inverse=True)
    else:
        patterns, pattern_of_row = np.zeros((0, len(metrics)), bool), np.zeros(0, int)
    pattern_names = [
        ", ".join(m for m, miss in zip(metrics, row, strict=True) if miss) for row in patterns
    ]
    pattern_reasons = [
        None
        if row.sum() == 0
        else "no robot metrics"
        if row.sum() == len(metrics)
        else f"missing robot metrics: {label}"
        for row, label in zip(patterns, pattern_names, strict=True)
    ]
    pattern_of_row = np.asarray(pattern_of_row).reshape(-1)
    return pd.DataFrame(
        {
            "trial": trials[trial].to_numpy(),
            "n_missing": counts.astype("int64"),
            "missing": pd.Series([pattern_names[i] for i in pattern_of_row], dtype="str"),
            "flag": _flag_column([pattern_reasons[i] for i in pattern_of_row]),
        }
    )


def aborted_trials(
    trials: pd.DataFrame,
    status: str = "status",
    *,
    trial: str = "trial_id",
    completed: Sequence[str] = ("completed",),
) -> pd.DataFrame:
    """Flag trials that did not finish normally.

    Parameters
    ----------
    trials : pandas.DataFrame
        One row per trial.
    status : str
        Column with the trial status.
    trial : str
        Column identifying the trial.
    completed : sequence of str
        Statuses that count as a normal end (case-insensitive). Any other status, including a
        missing one, is flagged: an aborted, failed or still running trial should not enter
        the analysis unnoticed.

    Returns
    -------
    pandas.DataFrame
        One row per trial, in input order:

        * ``trial``: the trial id.
        * ``status``: the status as given.
        * ``flag``: ``"status 'X' (not completed)"`` or ``"status missing"``; NA for completed
          trials.

    Examples
    --------
    >>> import pandas as pd
    >>> from analysis.quality import aborted_trials
    >>> trials = pd.DataFrame({"trial_id": [1, 2], "status": ["completed", "aborted"]})
    >>> aborted_trials(trials)
       trial     status                              flag
    0      1  completed                               NaN
    1      2    aborted  status 'aborted' (not completed)
    """
    require_columns(trials, [trial, status], name="trials")
    ok = {s.casefold() for s in completed}

    def reason(value: object) -> str | None:
        if pd.isna(value) or (isinstance(value, str) and not value.strip()):
            return "status missing"
        if str(value).strip().casefold() in ok:
            return None
        return f"status {str(value)!r} (not completed)"

    # Decide once per distinct status (a study has a handful), then spread to the trials.
    codes, statuses = pd.factorize(trials[status], use_na_sentinel=True)
    by_status = [reason(value) for value in statuses]
    reasons = [by_status[c] if c >= 0 else "status missing" for c in codes]
    return pd.DataFrame(
        {
            "trial": trials[trial].to_numpy(),
            "status": trials[status].to_numpy(),
            "flag": _flag_column(reasons),
        }
    )


def quality_flags(
    *,
    answers: pd.DataFrame | None = None,
    responses: pd.DataFrame | None = None,
    trials: pd.DataFrame | None = None,
    response: str = "response_id",
    value: str = "value",
    duration: str = "total_time_s",
    n_items: str = "n_items",
    min_seconds_per_item: float = 1.0,
    trial: str = "trial_id",
    status: str | None = "status",
    metrics: Sequence[str] = ROBOT_METRICS,
    condition: str | None = "condition",
    no_robot_conditions: Sequence[str] = ("HH",),
) -> pd.DataFrame:
    """Run the applicable checks and list every flagged entity in one table.

    Parameters
    ----------
    answers : pandas.DataFrame, optional
        Item answers, for :func:`straightlining`.
    responses : pandas.DataFrame, optional
        Questionnaire responses, for :func:`fast_responses`.
    trials : pandas.DataFrame, optional
        Trials, for :func:`trials_without_robot_metrics` and (if ``status`` is not None)
        :func:`aborted_trials`.
    response, value, duration, n_items, min_seconds_per_item, trial, status, metrics, \
condition, no_robot_conditions
        Passed to the individual checks.

    Returns
    -------
    pandas.DataFrame
        One row per flag (an entity failing two checks appears twice):

        * ``kind``: ``"straightlining"``, ``"fast_response"``, ``"aborted_trial"`` or
          ``"missing_robot_metrics"``.
        * ``entity``: the response or trial id, as a string.
        * ``reason``: the check's ``flag`` text.

    Examples
    --------
    >>> import pandas as pd
    >>> from analysis.quality import quality_flags
    >>> trials = pd.DataFrame(
    ...     {"trial_id": [7, 8], "condition": ["MB", "MB"], "status": ["aborted", "completed"],
    ...      "R_dist": [None, 0.9]}
    ... )
    >>> quality_flags(trials=trials, metrics=["R_dist"])
                        kind entity                            reason
    0          aborted_trial      7  status 'aborted' (not completed)
    1  missing_robot_metrics      7                  no robot metrics
    """
    parts: list[tuple[str, pd.DataFrame, str]] = []
    if answers is not None:
        parts.append(
            ("straightlining", straightlining(answers, response=response, value=value), "response")
        )
    if responses is not None:
        fast = fast_responses(
            responses,
            duration=duration,
            n_items=n_items,
            min_seconds_per_item=min_seconds_per_item,
            response=response,
        )
        parts.append(("fast_response", fast, "response"))
    if trials is not None:
        if status is not None:
            parts.append(("aborted_trial", aborted_trials(trials, status, trial=trial), "trial"))
        missing = trials_without_robot_metrics(
            trials,
            trial=trial,
            metrics=metrics,
            condition=condition,
            no_robot_conditions=no_robot_conditions,
        )
        parts.append(("missing_robot_metrics", missing, "trial"))
    frames = [
        pd.DataFrame(
            {
                "kind": kind,
                "entity": frame.loc[frame["flag"].notna(), id_col].astype(str).to_numpy(),
                "reason": frame.loc[frame["flag"].notna(), "flag"].to_numpy(),
            }
        )
        for kind, frame, id_col in parts
    ]
    columns = ["kind", "entity", "reason"]
    if not frames:
        return pd.DataFrame({c: pd.Series(dtype="str") for c in columns})
    out = pd.concat(frames, ignore_index=True)
    return out.astype({c: "str" for c in columns})
