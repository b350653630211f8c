"""A study's statistics as one JSON-ready document: the entry point of the report.

:func:`study_statistics` takes the frames of :mod:`analysis.frames` and runs everything the
paper reports, plus the within-subject tests it should have: reliability, Table I (one-way
ANOVA), repeated-measures ANOVA, Friedman, post-hoc tests, Table II (descriptives), Table III
(correlations), the sample, data-quality flags and the sample size for the target power. The
maths lives in :mod:`analysis.stats`, :mod:`analysis.reliability`, :mod:`analysis.power` and
:mod:`analysis.quality`; this module chooses the data for each table and states how
(``missing_data``), and says where a sample is too small to read a number (``caveats``, the
``note`` of each alpha; every table row carries its n).

The outputs read this document only: :func:`analysis.figures.study_figures` (the plotly
figures), :func:`analysis.latex.to_latex` (Tables I-III) and :mod:`analysis.html_report` (the
offline HTML report and the live page's tables).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
import pandas as pd

from analysis import figures, mixed, quality, reliability, stats
from analysis._format import json_records, json_safe
from analysis.frames import (
    TRIAL_STATUS_COMPLETED,
    check_answers,
    check_participants,
    check_responses,
    check_trials,
    factor_columns,
    factors_of,
)
from analysis.power import power_table
from analysis.rcm import METRICS

__all__ = [
    "MISSING_DATA_POLICY",
    "QUALITY_KINDS",
    "STATISTICS_SCHEMA",
    "alpha_note",
    "data_quality",
    "descriptive_statistics",
    "study_statistics",
]

#: Name and version of the document's layout, its ``schema`` key; bump it when keys change.
STATISTICS_SCHEMA = "hcbench.statistics/1"

#: Trial statuses of trials that have not happened yet; the quality checks skip them.
PENDING_TRIAL_STATUSES: tuple[str, ...] = quality.PENDING_TRIAL_STATUSES

#: Every kind of data-quality flag, in the order ``quality.counts`` lists them.
QUALITY_KINDS: tuple[str, ...] = (
    "straightlining",
    "fast_response",
    "aborted_trial",
    "missing_robot_metrics",
    "metric_out_of_range",
    "implausible_time",
    "implausible_baseline",
    "implausible_robot_baseline",
)

#: How every table treats missing data; repeated in the output so a reader of the JSON has it.
MISSING_DATA_POLICY: tuple[str, ...] = (
    "Only trials with status 'completed' are analysed; aborted or unfinished trials are "
    "listed under data quality.",
    "A factor score is the mean of the answered items of its factor; nothing is imputed.",
    "Repeated rows of a participant in one condition (one trial per scenario) are averaged "
    "before Table I, the repeated-measures tests and Table II, so n counts participants.",
    "Robot-centered metrics are compared over the robot conditions only (condition_kind "
    "'robot'); the human-human control's R_extra_h is reported in Table II. Questionnaire "
    "factors are compared over all conditions.",
    "Repeated-measures ANOVA, Friedman and post-hoc tests use complete cases per metric: a "
    "participant missing a condition is left out of that metric only (n_subjects).",
    "Table I treats participant x condition means as independent observations, as the "
    "reference paper does; factors enter on their raw scale so the sums of squares compare "
    "with the paper's.",
    "Table III correlates blocks (one row per participant x robot condition, the unit the "
    "questionnaire measures): each robot metric is averaged over the block's completed trials "
    "(missing values ignored; a block without the metric drops out of its pairs), n counts "
    "blocks per pair (table_3_unit; 'trial' only on request); rm_corr removes differences "
    "between participants.",
    "Linear mixed models use every observation (a participant missing a condition is kept): "
    "a row per questionnaire response for the factors, per completed robot trial for the "
    "metrics (the scenario as a fixed effect); nothing is averaged.",
    "Cronbach's alpha and item-total correlations use responses that answered every item of "
    "the factor (listwise); responses of one participant in several conditions are pooled, so "
    "the pooled alpha's CI is a participant bootstrap (ci_method), Feldt's kept beside it.",
)

_PLANNING_NOTE = (
    "Participants needed for the target power in a one-way repeated-measures ANOVA with the "
    "observed partial eta squared (or the value given in assumed_np2) and the observed "
    "Greenhouse-Geisser epsilon; effect sizes from a small pilot are biased upwards, so "
    "treat the numbers as a rough guide."
)


def study_statistics(
    answers: pd.DataFrame,
    responses: pd.DataFrame,
    trials: pd.DataFrame,
    participants: pd.DataFrame,
    *,
    instrument_factors: Mapping[str, Mapping[str, str]],
    condition_order: Sequence[str] | None = None,
    synthetic: bool | None = None,
    power: float = 0.8,
    alpha: float = 0.05,
    assumed_np2: Mapping[str, float] | None = None,
    min_seconds_per_item: float = 1.0,
    minimum_times: pd.DataFrame | None = None,
    robot_baselines: pd.DataFrame | None = None,
    table_3_unit: str = "block",
) -> dict[str, Any]:
    """Every statistic of the study, as plain JSON-ready values.

    Parameters
    ----------
    answers, responses, trials, participants : pandas.DataFrame
        The frames of :mod:`analysis.frames` (checked with its ``check_*`` functions);
        ``trials`` with the metrics and the ``<factor>_norm`` columns of its block.
    instrument_factors : mapping
        Instrument (``"id/version"``) -> item id -> factor id; the factors analysed are
        :func:`analysis.frames.factors_of` of it.
    condition_order : sequence of str, optional
        Conditions in reporting order, every condition of the data included (a planned
        condition without data yet may be listed); default the paper's order for known
        codes (:func:`analysis.figures.condition_order`), then the others.
    synthetic : bool, optional
        Whether the data are synthetic; default ``attrs["synthetic"]`` of any frame.
    power, alpha : float
        Target power and significance level for the planning table.
    assumed_np2 : mapping of str to float, optional
        Partial eta squared to plan with instead of the observed one, per factor (``warmth``)
        or metric (``R_haza``), e.g. from the literature before a pilot.
    min_seconds_per_item : float
        A questionnaire faster than this per item is flagged.
    minimum_times : pandas.DataFrame, optional
        :func:`analysis.quality.task_minimum_times` of the protocol: trials and baselines
        faster than the task allows are flagged. Without it the time checks are skipped.
    robot_baselines : pandas.DataFrame, optional
        The robot-alone runs (:mod:`analysis.frames`), checked against ``minimum_times``.
    table_3_unit : {"block", "trial"}
        Unit of Table III (``unit`` of :func:`analysis.stats.correlation_table`): ``"block"``
        (default), one row per participant x robot condition with the metrics averaged over
        its completed trials, the unit the questionnaire measures; ``"trial"`` repeats each
        block's factor scores on every trial (n too large, p too small), on request only.

    Returns
    -------
    dict
        JSON-safe (no NaN or infinity: missing numbers are None; numpy types converted).
        Tables are lists of row dicts; rows of factors and metrics carry ``group`` =
        ``"factor"`` or ``"metric"``, factors are named by their ``<factor>_norm`` column
        except in Table I (raw scale, ``<factor>``).

        * ``schema``: :data:`STATISTICS_SCHEMA`; ``synthetic``: bool.
        * ``conditions``, ``robot_conditions``, ``human_conditions``: codes in order.
        * ``factors``: factor ids; ``metrics``: the six metric columns; ``instruments``:
          instrument -> ``{"factors", "n_items"}``.
        * ``n``: ``participants``, ``answers``, ``responses``, ``trials``,
          ``trials_completed``, ``trials_robot_completed``, ``trials_excluded`` (not
          completed, by status).
        * ``missing_data``: :data:`MISSING_DATA_POLICY`.
        * ``sample``: :func:`analysis.stats.demographics` plus ``status`` counts.
        * ``reliability``: ``alpha`` (per instrument and factor: ``alpha, ci_low, ci_high,
          ci_method, feldt_ci_low, feldt_ci_high, n_responses, n_participants, n_items,
          note``, the note from :func:`alpha_note`, None when the value can be read;
          ``ci_low, ci_high`` are the interval ``ci_method`` names: the participant
          bootstrap, ``"participant bootstrap (B=2000, seed=42)"``, when participants gave
          several responses, else Feldt's), ``alpha_by_condition`` (the same per condition) and
          ``item_total`` (``r_item_rest, alpha_if_deleted, n`` per item).
        * ``caveats``: sentences saying which numbers rest on too small a sample (today:
          alphas from fewer responses than items, and negative alphas); empty when none.
        * ``table_1``: :func:`analysis.stats.anova_table` rows (``sum_sq, df_between,
          df_within, F, p, eta2, n, note``).
        * ``rm_anova``: :func:`analysis.stats.rm_anova_table` rows (``F, df1, df2, p, p_gg,
          eps_gg, sphericity, W_mauchly, p_mauchly, np2, n_subjects, note``).
        * ``friedman``: :func:`analysis.stats.friedman_table` rows (``Q, df, p, W,
          n_subjects, note``).
        * ``posthoc``: ``paired_t`` and ``wilcoxon``, :func:`analysis.stats.posthoc_table`
          rows (Holm within each metric).
        * ``mixed_models``: one row per measure (factors, then metrics) of
          :func:`analysis.mixed.mixed_model_table`: ``measure, group, unit, n_obs,
          n_participants, formula, lme4_formula, lme4_null_formula, lrt_chi2, lrt_df,
          lrt_p, loglik_ml_full, loglik_ml_null, var_participant, var_residual, converged,
          note``, with ``emmeans`` (``condition, estimate, se, ci_low, ci_high``) and
          ``contrasts`` (``a, b, estimate, se, z, p, p_holm``) as lists. Factors: a row per
          response, all conditions; metrics: a row per completed robot trial, robot
          conditions, the scenario as a fixed effect.
        * ``table_2``: :func:`analysis.stats.descriptives` rows (``metric, condition, mean,
          sd, se, n``), n counting participants.
        * ``table_3``: :func:`analysis.stats.correlation_table` rows (``x`` metric, ``y``
          factor, ``unit, n, pearson_r, pearson_p, spearman_rho, spearman_p, rm_r, rm_p,
          rm_dof, note``); ``unit`` is ``table_3_unit`` and ``n`` counts blocks (or trials).
        * ``table_3_unit``: ``"block"`` or ``"trial"``, the unit of Table III.
        * ``planning``: ``power``, ``alpha``, ``note``, ``rows``
          (:func:`analysis.power.power_table` plus ``np2_source`` = ``"observed"`` or
          ``"assumed"``) and ``n_required_max``, the largest ``n_required`` over the
          factors (None if none is defined).
        * ``quality``: :func:`data_quality`: ``counts`` per kind, ``flags`` (``kind, entity,
          participant, condition, block_index, reason``) and ``minimum_times``.

    Raises
    ------
    ValueError
        If a frame fails its check in :mod:`analysis.frames`, ``condition_order`` leaves out
        a condition of the data, or ``assumed_np2`` names an unknown measure.

    Examples
    --------
    >>> from analysis.synthetic import synthetic_study
    >>> study = synthetic_study(20, seed=3)
    >>> result = study_statistics(study.answers, study.responses, study.trials,
    ...                           study.participants,
    ...                           instrument_factors=study.instrument_factors)
    >>> [row["metric"] for row in result["table_1"]][:4]
    ['warmth', 'competence', 'discomfort', 'R_extra_r']
    >>> result["synthetic"], result["n"]["participants"]
    (True, 20)
    """
    factors = factors_of(instrument_factors)
    raw, norm = list(factors), factor_columns(factors, raw=False)
    check_answers(answers)
    check_responses(responses, factors)
    check_trials(trials, factors)
    check_participants(participants)
    parts = _Prepared.of(responses, trials, factors, condition_order)
    order, robot_conditions, human_conditions = parts.order, parts.robot, parts.human
    scores, completed, robot_trials = parts.scores, parts.completed, parts.robot_trials
    metrics = list(METRICS)

    def both(function: Callable[..., pd.DataFrame], **kwargs: Any) -> pd.DataFrame:
        """``function`` on the factors (responses) and the metrics (robot trials)."""
        return _stacked(function(scores, norm, **kwargs), function(robot_trials, metrics, **kwargs))

    rm_anova = both(stats.rm_anova_table)
    reliability_tables = _reliability(answers, instrument_factors, order)
    result: dict[str, Any] = {
        "schema": STATISTICS_SCHEMA,
        "synthetic": _is_synthetic(synthetic, answers, responses, trials, participants),
        "conditions": order,
        "robot_conditions": robot_conditions,
        "human_conditions": human_conditions,
        "factors": raw,
        "metrics": metrics,
        "instruments": {
            instrument: {
                "factors": list(dict.fromkeys(item_factors.values())),
                "n_items": len(item_factors),
            }
            for instrument, item_factors in instrument_factors.items()
        },
        "n": _counts(len(answers), responses, trials, participants, completed, robot_trials),
        "missing_data": list(MISSING_DATA_POLICY),
        "sample": _sample(participants),
        "reliability": reliability_tables,
        "caveats": _caveats(reliability_tables),
        "table_1": json_records(
            _stacked(
                stats.anova_table(stats.aggregate_repeats(scores, raw), raw),
                stats.anova_table(stats.aggregate_repeats(robot_trials, metrics), metrics),
            )
        ),
        "rm_anova": json_records(rm_anova),
        "friedman": json_records(both(stats.friedman_table)),
        "posthoc": {
            "paired_t": json_records(both(stats.posthoc_table)),
            "wilcoxon": json_records(both(stats.posthoc_table, parametric=False)),
        },
        "mixed_models": _mixed_models(scores, robot_trials, norm, metrics),
        "table_2": json_records(_table_2(parts, norm)),
        "table_3": json_records(
            stats.correlation_table(robot_trials, metrics, norm, unit=table_3_unit)
        ),
        "table_3_unit": table_3_unit,
        "planning": _planning(rm_anova, factors, power, alpha, assumed_np2),
        "quality": data_quality(
            answers,
            responses,
            trials,
            human_conditions,
            min_seconds_per_item,
            minimum_times=minimum_times,
            robot_baselines=robot_baselines,
        ),
    }
    return json_safe(result)


def descriptive_statistics(
    responses: pd.DataFrame,
    trials: pd.DataFrame,
    participants: pd.DataFrame,
    *,
    factors: Sequence[str],
    condition_order: Sequence[str] | None = None,
    synthetic: bool | None = None,
) -> dict[str, Any]:
    """The descriptive part of :func:`study_statistics`, from the scored responses alone.

    What needs no answer and no model fit: the keys ``schema``, ``synthetic``,
    ``conditions``, ``robot_conditions``, ``human_conditions``, ``factors``, ``metrics``,
    ``n``, ``sample`` and ``table_2``, each equal to that of :func:`study_statistics` on the
    same frames (``n["answers"]`` is the sum of the responses' ``n_items``, which is the
    number of answer rows). The live results page shows these at once after a change, while
    the rest is computed.

    Parameters
    ----------
    responses, trials, participants : pandas.DataFrame
        As for :func:`study_statistics`.
    factors : sequence of str
        The factors (:func:`analysis.frames.factors_of` of the instruments).
    condition_order, synthetic
        As for :func:`study_statistics`.

    Returns
    -------
    dict
        JSON-safe, as :func:`study_statistics`.
    """
    raw, norm = list(factors), factor_columns(factors, raw=False)
    check_responses(responses, raw)
    check_trials(trials, raw)
    check_participants(participants)
    parts = _Prepared.of(responses, trials, raw, condition_order)
    n_answers = int(responses["n_items"].sum())
    result = {
        "schema": STATISTICS_SCHEMA,
        "synthetic": _is_synthetic(synthetic, responses, trials, participants),
        "conditions": parts.order,
        "robot_conditions": parts.robot,
        "human_conditions": parts.human,
        "factors": raw,
        "metrics": list(METRICS),
        "n": _counts(
            n_answers, responses, trials, participants, parts.completed, parts.robot_trials
        ),
        "sample": _sample(participants),
        "table_2": json_records(_table_2(parts, norm)),
    }
    return json_safe(result)


# --------------------------------------------------------------------------------------------
# Parts of the statistics
# --------------------------------------------------------------------------------------------


class _Prepared:
    """The condition order and the frames every table is computed from."""

    def __init__(
        self,
        order: list[str],
        robot: list[str],
        human: list[str],
        scores: pd.DataFrame,
        completed: pd.DataFrame,
        robot_trials: pd.DataFrame,
    ) -> None:
        self.order, self.robot, self.human = order, robot, human
        self.scores, self.completed, self.robot_trials = scores, completed, robot_trials

    @classmethod
    def of(
        cls,
        responses: pd.DataFrame,
        trials: pd.DataFrame,
        factors: Sequence[str],
        condition_order: Sequence[str] | None,
    ) -> _Prepared:
        raw, norm = list(factors), factor_columns(factors, raw=False)
        order = _condition_order(responses, trials)
        if condition_order is not None:
            unlisted = sorted(set(order) - set(condition_order))
            if unlisted:
                raise ValueError(f"condition_order leaves out conditions in the data: {unlisted}")
            order = list(condition_order)
        kinds = trials.drop_duplicates("condition").set_index("condition")["condition_kind"]
        robot_conditions = [c for c in order if kinds.get(c) == "robot"]
        human_conditions = [c for c in order if kinds.get(c) == "human"]
        as_condition = pd.CategoricalDtype(order)

        scores = responses[["participant", "condition", *raw, *norm]].assign(
            condition=responses["condition"].astype(as_condition)
        )
        completed = trials.loc[
            trials["status"] == TRIAL_STATUS_COMPLETED,
            ["participant", "condition", "condition_kind", "scenario", *METRICS, *norm],
        ]
        completed = completed.assign(condition=completed["condition"].astype(as_condition))
        robot_trials = completed[completed["condition_kind"] == "robot"].assign(
            condition=lambda t: t["condition"].cat.set_categories(robot_conditions)
        )
        return cls(order, robot_conditions, human_conditions, scores, completed, robot_trials)


def _table_2(parts: _Prepared, norm: list[str]) -> pd.DataFrame:
    return _stacked(
        stats.descriptives(parts.scores, norm, subject="participant"),
        stats.descriptives(parts.completed, list(METRICS), subject="participant"),
    )


def _sample(participants: pd.DataFrame) -> dict[str, Any]:
    return {
        **stats.demographics(participants),
        "status": participants["status"].astype(str).value_counts().to_dict(),
    }


def _condition_order(responses: pd.DataFrame, trials: pd.DataFrame) -> list[str]:
    seen = pd.concat([responses["condition"], trials["condition"]], ignore_index=True)
    return [str(c) for c in figures.condition_order(list(pd.unique(seen.dropna())))]


def _is_synthetic(flag: bool | None, *frames: pd.DataFrame) -> bool:
    if flag is not None:
        return bool(flag)
    return any(bool(frame.attrs.get("synthetic", False)) for frame in frames)


def _stacked(factor_rows: pd.DataFrame, metric_rows: pd.DataFrame) -> pd.DataFrame:
    """Factor rows then metric rows, with a ``group`` column saying which is which."""
    parts = [
        frame.assign(group=group)
        for frame, group in ((factor_rows, "factor"), (metric_rows, "metric"))
        if not frame.empty
    ]
    if not parts:
        return factor_rows.assign(group=pd.Series(dtype=str))
    out = pd.concat(parts, ignore_index=True)
    return out[["group", *[c for c in out.columns if c != "group"]]]


def _mixed_models(
    scores: pd.DataFrame, robot_trials: pd.DataFrame, norm: list[str], metrics: list[str]
) -> list[dict[str, Any]]:
    """The mixed models of the factors (a row per response) and of the metrics (a row per
    robot trial, the scenario a fixed effect), each with its EMMs and contrasts as lists."""
    fitted = (
        ("factor", mixed.mixed_model_table(scores, norm, unit="response")),
        (
            "metric",
            mixed.mixed_model_table(robot_trials, metrics, covariates=["scenario"], unit="trial"),
        ),
    )
    rows = []
    for group, tables in fitted:
        emmeans, contrasts = json_records(tables.emmeans), json_records(tables.contrasts)
        for model in json_records(tables.models):
            measure = model.pop("measure")
            rows.append(
                {
                    "measure": measure,
                    "group": group,
                    **model,
                    "emmeans": [_without(r, "measure") for r in emmeans if r["measure"] == measure],
                    "contrasts": [
                        _without(r, "measure") for r in contrasts if r["measure"] == measure
                    ],
                }
            )
    return rows


def _without(row: Mapping[str, Any], key: str) -> dict[str, Any]:
    return {k: v for k, v in row.items() if k != key}


def _counts(
    n_answers: int,
    responses: pd.DataFrame,
    trials: pd.DataFrame,
    participants: pd.DataFrame,
    completed: pd.DataFrame,
    robot_trials: pd.DataFrame,
) -> dict[str, Any]:
    excluded = trials.loc[trials["status"] != TRIAL_STATUS_COMPLETED, "status"]
    return {
        "participants": len(participants),
        "answers": n_answers,
        "responses": len(responses),
        "trials": len(trials),
        "trials_completed": len(completed),
        "trials_robot_completed": len(robot_trials),
        "trials_excluded": excluded.fillna("missing").astype(str).value_counts().to_dict(),
    }


def _reliability(
    answers: pd.DataFrame, instrument_factors: Mapping[str, Mapping[str, str]], order: list[str]
) -> dict[str, list[dict[str, Any]]]:
    overall, by_condition, item_total = [], [], []
    for instrument, item_factors in instrument_factors.items():
        # Only the columns the functions read: they copy and check their input.
        rows = answers.loc[
            answers["instrument"] == instrument,
            ["response_id", "participant", "item", "value", "condition"],
        ]
        if rows.empty:
            continue
        # subject: a participant's responses in several conditions are resampled together.
        overall.append(
            _with_alpha_notes(
                reliability.cronbach_alpha_by_factor(rows, item_factors, subject="participant")
            ).assign(instrument=instrument)
        )
        per_condition = _with_alpha_notes(
            reliability.cronbach_alpha_by_factor(
                rows, item_factors, groups="condition", subject="participant"
            )
        )
        rank = {c: i for i, c in enumerate(order)}
        per_condition = per_condition.assign(
            instrument=instrument,
            _rank=per_condition["condition"].map(rank).fillna(len(rank)),
            _factor=per_condition["factor"].map(
                {f: i for i, f in enumerate(dict.fromkeys(item_factors.values()))}
            ),
        )
        by_condition.append(
            per_condition.sort_values(["_factor", "_rank"], kind="stable").drop(
                columns=["_rank", "_factor"]
            )
        )
        item_total.append(
            reliability.item_total_correlations(rows, item_factors).assign(instrument=instrument)
        )

    def first_instrument(parts: list[pd.DataFrame]) -> list[dict[str, Any]]:
        if not parts:
            return []
        frame = pd.concat(parts, ignore_index=True)
        return json_records(frame[["instrument", *[c for c in frame.columns if c != "instrument"]]])

    return {
        "alpha": first_instrument(overall),
        "alpha_by_condition": first_instrument(by_condition),
        "item_total": first_instrument(item_total),
    }


def alpha_note(alpha: float | None, n_responses: int, n_items: int) -> str | None:
    """Why a Cronbach's alpha cannot be read at face value, or None when it can.

    Parameters
    ----------
    alpha : float or None
        The coefficient (None or NaN when undefined).
    n_responses : int
        Complete responses it was computed from.
    n_items : int
        Items of the factor.

    Returns
    -------
    str or None
        Fewer than 2 responses: alpha is undefined. Fewer responses than items: alpha is
        unstable: its sampling spread is so wide that values far below 0 appear from
        consistent items (the issue's N = 4 pilot showed -5.8 and -22 for 6-item factors).
        A negative alpha from enough responses: the items covary negatively on average,
        which points to a scoring problem (a reverse-keyed item) rather than to the sample.

    Examples
    --------
    >>> print(alpha_note(-5.8, 4, 6))
    4 responses for 6 items: with fewer responses than items alpha is unstable (values far below 0 appear by chance); do not read it yet
    >>> alpha_note(0.82, 40, 6) is None
    True
    """  # noqa: E501
    if n_responses < 2:
        return f"{n_responses} complete response{'s' if n_responses != 1 else ''}: alpha needs 2"
    if n_responses < n_items:
        return (
            f"{n_responses} responses for {n_items} items: with fewer responses than items "
            "alpha is unstable (values far below 0 appear by chance); do not read it yet"
        )
    if alpha is not None and math.isfinite(alpha) and alpha < 0:
        return (
            "negative alpha: the items covary negatively on average; check the reverse-keyed "
            "items and the scoring"
        )
    return None


def _with_alpha_notes(table: pd.DataFrame) -> pd.DataFrame:
    """The alpha table with :func:`alpha_note` of each row in ``note``."""
    notes = [
        alpha_note(None if pd.isna(a) else float(a), int(n), int(k))
        for a, n, k in zip(table["alpha"], table["n_responses"], table["n_items"], strict=True)
    ]
    return table.assign(note=pd.Series(notes, index=table.index, dtype="object"))


def _caveats(reliability_tables: Mapping[str, list[dict[str, Any]]]) -> list[str]:
    """The small-sample caveats of the document, as sentences for its readers."""
    caveats = [
        f"Cronbach's alpha of {row['factor']} ({row['instrument']}): {row['note']}."
        for row in reliability_tables["alpha"]
        if row.get("note")
    ]
    by_condition = reliability_tables["alpha_by_condition"]
    small = [r for r in by_condition if r.get("note") and r["n_responses"] < r["n_items"]]
    if small:
        caveats.append(
            f"Cronbach's alpha per condition: {len(small)} of {len(by_condition)} values rest "
            "on fewer responses than items; do not read them yet."
        )
    return caveats


def _planning(
    rm_anova: pd.DataFrame,
    factors: Sequence[str],
    power: float,
    alpha: float,
    assumed_np2: Mapping[str, float] | None,
) -> dict[str, Any]:
    table = rm_anova.copy()
    table["key"] = (
        table["metric"].str.removesuffix("_norm").where(table["group"] == "factor", table["metric"])
    )
    assumed = dict(assumed_np2 or {})
    unknown = sorted(set(assumed) - set(table["key"]))
    if unknown:
        raise ValueError(f"assumed_np2 names unknown factors or metrics {unknown}")
    is_assumed = table["key"].isin(list(assumed))
    table["np2"] = table["key"].map(assumed).astype(float).where(is_assumed, table["np2"])
    planned = power_table(table, power=power, alpha=alpha, epsilon="observed")
    planned.insert(0, "group", table["group"].to_numpy())
    planned["np2_source"] = np.where(is_assumed, "assumed", "observed")
    factor_needs = planned.loc[
        (planned["group"] == "factor") & planned["n_required"].notna(), "n_required"
    ]
    return {
        "power": power,
        "alpha": alpha,
        "note": _PLANNING_NOTE,
        "rows": json_records(planned),
        "n_required_max": int(factor_needs.max()) if len(factor_needs) else None,
    }


def data_quality(
    answers: pd.DataFrame,
    responses: pd.DataFrame,
    trials: pd.DataFrame,
    human_conditions: Sequence[str],
    min_seconds_per_item: float = 1.0,
    *,
    minimum_times: pd.DataFrame | None = None,
    robot_baselines: pd.DataFrame | None = None,
) -> dict[str, Any]:
    """The data-quality flags of a study, as in ``study_statistics(...)["quality"]``.

    Trials still planned or running (:data:`PENDING_TRIAL_STATUSES`) are not checked: they
    are neither aborted nor missing their metrics yet. The human-alone baselines are checked
    on every trial row (a visit's baselines are done before its condition trials start).

    Parameters
    ----------
    answers, responses, trials : pandas.DataFrame
        The frames of :mod:`analysis.frames`.
    human_conditions : sequence of str
        Conditions without a robot (their trials need no robot metrics).
    min_seconds_per_item : float
        A questionnaire faster than this per item is flagged.
    minimum_times : pandas.DataFrame, optional
        :func:`analysis.quality.task_minimum_times` of the protocol; without it the time
        checks are skipped.
    robot_baselines : pandas.DataFrame, optional
        The robot-alone runs, checked against ``minimum_times``.

    Returns
    -------
    dict
        * ``counts``: kind -> number of flags, for every kind of :data:`QUALITY_KINDS`.
        * ``flags``: the rows of :func:`analysis.quality.flags_with_context`: ``kind``,
          ``entity`` (see :func:`analysis.quality.quality_flags`), ``participant``,
          ``condition``, ``block_index`` (0-based; what the entity belongs to, None where it
          has none, e.g. the condition of a human baseline) and ``reason``.
        * ``minimum_times``: the rows of ``minimum_times`` (the thresholds used), empty
          without it.
    """
    flags = quality.flags_with_context(
        answers,
        responses,
        trials,
        human_conditions,
        min_seconds_per_item,
        minimum_times=minimum_times,
        robot_baselines=robot_baselines,
    )
    counts = flags["kind"].value_counts()
    return {
        "counts": {kind: int(counts.get(kind, 0)) for kind in QUALITY_KINDS},
        "flags": json_records(flags),
        "minimum_times": [] if minimum_times is None else json_records(minimum_times),
    }


# --------------------------------------------------------------------------------------------
# JSON safety
# --------------------------------------------------------------------------------------------
