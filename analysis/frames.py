"""The tidy frames every layer of hcbench exchanges: their columns, checks and derivations.

Five frames describe a study. The database loaders produce them, the synthetic generator
(:mod:`analysis.synthetic`) produces them, the statistics (:mod:`analysis.statistics`) and
the exports read them:

============== ====================== ============================================================
frame          one row per            built by
============== ====================== ============================================================
answers        item answer            the loader (long format, straight from the tablet)
responses      questionnaire response :func:`responses_from_answers` (factor scores)
trials         condition trial        :func:`trials_with_metrics` then :func:`trials_with_scores`
participants   participant            the loader
robot_baselines robot-alone run       the loader
============== ====================== ============================================================

Every column is listed with its type, unit and meaning in :data:`COLUMNS` (and
:func:`codebook`), so the export codebook and these checks cannot drift apart. The
``check_*`` functions raise :class:`ValueError` naming what is wrong (its subclass
:class:`analysis._checks.FrameError` for a missing column, an empty id or a repeated one);
extra columns are allowed everywhere. Column names are fixed here; the analysis functions
take them as defaults.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import pandas as pd

from analysis._checks import require_columns, require_unique, require_values
from analysis.rcm import METRICS, trial_metrics
from analysis.scoring import factor_scores, pivot_factor_scores

__all__ = [
    "ANSWER_COLUMNS",
    "COLUMNS",
    "LIST_DTYPES",
    "METRIC_MISSING_COLUMNS",
    "PARTICIPANT_COLUMNS",
    "RESPONSE_COLUMNS",
    "ROBOT_BASELINE_COLUMNS",
    "TRIAL_COLUMNS",
    "TRIAL_INPUT_COLUMNS",
    "TRIAL_STATUS_COMPLETED",
    "ColumnSpec",
    "check_answers",
    "check_participants",
    "check_responses",
    "check_robot_baselines",
    "check_trial_inputs",
    "check_trials",
    "codebook",
    "factor_columns",
    "factors_of",
    "responses_from_answers",
    "trials_with_metrics",
    "trials_with_scores",
]

#: The trial status that lets a trial into the statistics (see docs/statistics.md).
TRIAL_STATUS_COMPLETED = "completed"


@dataclass(frozen=True)
class ColumnSpec:
    """One column of a frame, as the codebook describes it.

    Attributes
    ----------
    name : str
        Column name.
    dtype : str
        Logical type: ``"int"`` (a nullable integer), ``"float"``, ``"str"``, ``"bool"``,
        ``"datetime"`` (UTC), ``"list"`` (a list of values, described by the one spec in
        ``fields``), ``"records"`` (a list of objects, one spec per key in ``fields``) or
        ``"json"`` (a JSON object without fixed keys).
    unit : str
        Unit, or ``""`` for identifiers, codes and counts.
    description : str
        What the value means, including when it is missing.
    fields : tuple of ColumnSpec
        For ``"list"`` and ``"records"``: the elements, as columns of the list's long table
        (one row per element).
    """

    name: str
    dtype: str
    unit: str
    description: str
    fields: tuple[ColumnSpec, ...] = ()


#: The logical types whose value is a list (see :class:`ColumnSpec`).
LIST_DTYPES = ("list", "records")

_PERSON_FIELDS = (
    ColumnSpec("track_id", "str", "", "The person's tracker id."),
    ColumnSpec("social_time_s", "float", "s", "T_social: time closer than D_social."),
    ColumnSpec("hazard_time_s", "float", "s", "T_hazard: time closer than D_safe."),
    ColumnSpec(
        "min_distance_m", "float", "m", "Smallest robot-person distance; NaN if never observed."
    ),
)
_SPEED_FIELDS = (
    ColumnSpec("speed_mps", "float", "m/s", "A robot speed sampled within D_social of a person."),
)


_ID_COLUMNS = (
    ColumnSpec("participant", "str", "", "Participant code (pseudonymous)."),
    ColumnSpec("session_id", "int", "", "The participant's visit."),
)

_ANSWER_SPECS = (
    ColumnSpec("response_id", "int", "", "The questionnaire response the answer belongs to."),
    *_ID_COLUMNS,
    ColumnSpec("block_index", "int", "", "0-based position of the condition block in the visit."),
    ColumnSpec("condition", "str", "", "Condition code of the block, e.g. SNL or HH."),
    ColumnSpec("instrument", "str", "", 'Instrument as "id/version", e.g. "rosas/1".'),
    ColumnSpec("item", "str", "", "Item id within the instrument, e.g. happy."),
    ColumnSpec("factor", "str", "", "Factor the item belongs to, e.g. warmth."),
    ColumnSpec(
        "value", "float", "scale point", "Answer on the instrument's scale; NaN if skipped."
    ),
    ColumnSpec(
        "item_time_ms", "float", "ms", "Time from showing the item to its answer; NaN if unknown."
    ),
    ColumnSpec("submitted_at", "datetime", "UTC", "When the response was submitted."),
)

_RESPONSE_SPECS = (
    *_ANSWER_SPECS[:6],
    ColumnSpec("n_items", "int", "", "Items presented (answer rows) in the response."),
    ColumnSpec(
        "total_time_s",
        "float",
        "s",
        "Time to fill in the form: the tablet's recorded total where it recorded one, else the "
        "sum of the item times (NaN if one is unknown).",
    ),
    ColumnSpec("submitted_at", "datetime", "UTC", "When the response was submitted."),
)

_TRIAL_INPUT_SPECS = (
    ColumnSpec("trial_id", "int", "", "The trial, unique in the study."),
    *_ID_COLUMNS,
    ColumnSpec("condition", "str", "", "Condition code, e.g. SNL or HH."),
    ColumnSpec("condition_kind", "str", "", '"robot", or "human" for the human-human control.'),
    ColumnSpec("scenario", "str", "", "Scenario code, e.g. coinciding or perpendicular."),
    ColumnSpec("block_index", "int", "", "0-based position of the condition block in the visit."),
    ColumnSpec("position", "int", "", "0-based position of the trial in the visit's plan."),
    ColumnSpec("kind", "str", "", 'Trial kind; "condition" for every row of this frame.'),
    ColumnSpec(
        "status",
        "str",
        "",
        'planned, running, completed or aborted; only "completed" trials enter the statistics.',
    ),
    ColumnSpec("human_time_s", "float", "s", "T^h_r, the participant's task time in the trial."),
    ColumnSpec(
        "human_baseline_time_s",
        "float",
        "s",
        "T^h, the same participant's task time alone in this scenario.",
    ),
    ColumnSpec("robot_duration_s", "float", "s", "T^r_h, the robot's task time in the trial."),
    ColumnSpec("robot_path_length_m", "float", "m", "D^r_h, the robot's path length."),
    ColumnSpec("collisions", "int", "", "Robot-person collisions; missing if not recorded."),
    ColumnSpec("v_max_mps", "float", "m/s", "V_max, the robot's configured maximum speed."),
    ColumnSpec(
        "people",
        "records",
        "",
        "Per tracked person {track_id, social_time_s, hazard_time_s, min_distance_m}; None "
        "if not recorded.",
        _PERSON_FIELDS,
    ),
    ColumnSpec(
        "near_speed_samples_mps",
        "list",
        "m/s",
        "Robot speeds sampled while within D_social of a person; None if not recorded.",
        _SPEED_FIELDS,
    ),
)

_METRIC_SPECS = tuple(
    spec
    for metric in METRICS
    for spec in (
        ColumnSpec(
            metric, "float", "ratio", f"{metric} of the trial (docs/metrics.md); NaN if missing."
        ),
        ColumnSpec(
            f"{metric}_missing", "str", "", f"Why {metric} is missing; None when it has a value."
        ),
    )
)

_TRIAL_SPECS = (
    *_TRIAL_INPUT_SPECS,
    *_METRIC_SPECS,
    ColumnSpec(
        "min_distance_m", "float", "m", "Smallest robot-person distance; NaN without people."
    ),
)

_PARTICIPANT_SPECS = (
    ColumnSpec("participant", "str", "", "Participant code (pseudonymous)."),
    ColumnSpec("status", "str", "", "enrolled, in_session, completed or withdrawn."),
    ColumnSpec("sequence_row", "int", "", "Row of the counterbalancing plan (0-based)."),
    ColumnSpec(
        "sequence",
        "list",
        "",
        "The participant's condition order.",
        (ColumnSpec("condition", "str", "", "Condition code at this place of the order."),),
    ),
    ColumnSpec("age", "int", "years", "Age; NaN if not given."),
    ColumnSpec("gender", "str", "", "man, woman, non_binary, self_described, prefer_not_to_say."),
    ColumnSpec(
        "robot_experience", "int", "", "Prior experience with robots, 1 (none) to 5 (daily)."
    ),
    ColumnSpec("enrolled_at", "datetime", "UTC", "When the participant was enrolled."),
)

_ROBOT_BASELINE_SPECS = (
    ColumnSpec("condition", "str", "", "Robot condition of the robot-alone run."),
    ColumnSpec("scenario", "str", "", "Scenario of the run."),
    ColumnSpec("duration_s", "float", "s", "T^r: the robot's task time alone."),
    ColumnSpec("path_length_m", "float", "m", "D^r: the robot's path length alone."),
    ColumnSpec("valid", "bool", "", "False for runs marked invalid (they are ignored)."),
)

#: Every documented column of every frame. Questionnaire factors add two columns each to
#: responses (``<factor>``, ``<factor>_norm``) and one to trials (``<factor>_norm``).
COLUMNS: Mapping[str, tuple[ColumnSpec, ...]] = {
    "answers": _ANSWER_SPECS,
    "responses": _RESPONSE_SPECS,
    "trials": _TRIAL_SPECS,
    "participants": _PARTICIPANT_SPECS,
    "robot_baselines": _ROBOT_BASELINE_SPECS,
}

ANSWER_COLUMNS: tuple[str, ...] = tuple(spec.name for spec in _ANSWER_SPECS)
RESPONSE_COLUMNS: tuple[str, ...] = tuple(spec.name for spec in _RESPONSE_SPECS)
TRIAL_INPUT_COLUMNS: tuple[str, ...] = tuple(spec.name for spec in _TRIAL_INPUT_SPECS)
TRIAL_COLUMNS: tuple[str, ...] = tuple(spec.name for spec in _TRIAL_SPECS)
PARTICIPANT_COLUMNS: tuple[str, ...] = tuple(spec.name for spec in _PARTICIPANT_SPECS)
ROBOT_BASELINE_COLUMNS: tuple[str, ...] = tuple(spec.name for spec in _ROBOT_BASELINE_SPECS)
METRIC_MISSING_COLUMNS: tuple[str, ...] = tuple(f"{m}_missing" for m in METRICS)

# Columns a response takes from its answers; they must not vary within one response.
_RESPONSE_KEY_COLUMNS = ("response_id", "participant", "session_id", "block_index", "condition")
_BLOCK_KEY_COLUMNS = ("participant", "session_id", "block_index")
_CONDITION_KINDS = ("robot", "human")


def codebook() -> pd.DataFrame:
    """Every documented column of every frame.

    Returns
    -------
    pandas.DataFrame
        One row per (frame, column) in the order of :data:`COLUMNS`: ``frame``, ``column``,
        ``dtype``, ``unit``, ``description``, ``fields`` (the element names of a list column,
        comma-separated; empty otherwise). Factor columns are not listed: they depend on the
        instruments (see :func:`factor_columns`).

    Examples
    --------
    >>> book = codebook()
    >>> book.loc[book["column"] == "item_time_ms", ["frame", "unit"]].values.tolist()
    [['answers', 'ms']]
    """
    return pd.DataFrame(
        [
            {
                "frame": frame,
                "column": spec.name,
                "dtype": spec.dtype,
                "unit": spec.unit,
                "description": spec.description,
                "fields": ", ".join(f.name for f in spec.fields),
            }
            for frame, specs in COLUMNS.items()
            for spec in specs
        ]
    )


def factor_columns(factors: Iterable[str], *, raw: bool = True) -> list[str]:
    """The factor score columns: ``<factor>`` (if ``raw``) then ``<factor>_norm``.

    Examples
    --------
    >>> factor_columns(["warmth", "competence"])
    ['warmth', 'competence', 'warmth_norm', 'competence_norm']
    >>> factor_columns(["warmth"], raw=False)
    ['warmth_norm']
    """
    factors = _as_list(factors, "factors")
    return [*(factors if raw else []), *(f"{f}_norm" for f in factors)]


def factors_of(instrument_factors: Mapping[str, Mapping[str, str]]) -> list[str]:
    """Factor ids of several instruments, in order of first appearance.

    Parameters
    ----------
    instrument_factors : mapping
        Instrument (``"id/version"``) -> item id -> factor id.

    Raises
    ------
    ValueError
        If two instruments share a factor id (their score columns would collide).

    Examples
    --------
    >>> factors_of({"rosas/1": {"happy": "warmth", "scary": "discomfort"}})
    ['warmth', 'discomfort']
    """
    owner: dict[str, str] = {}
    for instrument, item_factors in instrument_factors.items():
        for factor in dict.fromkeys(item_factors.values()):
            if owner.setdefault(factor, instrument) != instrument:
                raise ValueError(
                    f"factor {factor!r} belongs to both {owner[factor]!r} and {instrument!r}; "
                    "their score columns would collide"
                )
    return list(owner)


# --------------------------------------------------------------------------------------------
# Checks
# --------------------------------------------------------------------------------------------


def check_answers(answers: pd.DataFrame) -> None:
    """Check the answers frame: columns, ids present, one answer per item and response.

    Raises
    ------
    ValueError
        Naming the missing columns, the empty id column, or a repeated (response, item).
    """
    require_columns(answers, ANSWER_COLUMNS, name="answers")
    require_values(
        answers, ("response_id", "participant", "condition", "instrument", "item"), name="answers"
    )
    repeated = answers.duplicated(subset=["response_id", "item"])
    if repeated.any():
        example = answers.loc[repeated, ["response_id", "item"]].head(3).to_dict("records")
        raise ValueError(f"answers: item answered more than once in a response, e.g. {example}")
    if not pd.api.types.is_numeric_dtype(answers["value"]):
        raise ValueError("answers.value must be numeric (NaN for a skipped item)")


def check_responses(responses: pd.DataFrame, factors: Iterable[str] = ()) -> None:
    """Check the responses frame: columns (with ``<f>`` and ``<f>_norm`` per factor), unique ids.

    Raises
    ------
    ValueError
        Naming the missing columns or a repeated ``response_id``.
    """
    require_columns(responses, (*RESPONSE_COLUMNS, *factor_columns(factors)), name="responses")
    require_values(responses, ("response_id", "participant", "condition"), name="responses")
    require_unique(responses, "response_id", name="responses")


def check_trial_inputs(trials: pd.DataFrame) -> None:
    """Check the trial columns that come before the metrics (what a loader provides).

    Raises
    ------
    ValueError
        Naming the missing columns, a repeated ``trial_id``, or an unknown ``condition_kind``.
    """
    require_columns(trials, TRIAL_INPUT_COLUMNS, name="trials")
    require_values(
        trials, ("trial_id", "participant", "condition", "condition_kind"), name="trials"
    )
    require_unique(trials, "trial_id", name="trials")
    kinds = set(pd.unique(trials["condition_kind"])) - set(_CONDITION_KINDS)
    if kinds:
        raise ValueError(f"trials.condition_kind must be 'robot' or 'human', found {sorted(kinds)}")


def check_trials(trials: pd.DataFrame, factors: Iterable[str] = ()) -> None:
    """Check the full trials frame: inputs, the six metrics with reasons, ``<f>_norm`` per factor.

    Raises
    ------
    ValueError
        As :func:`check_trial_inputs`, or naming missing metric or factor columns.
    """
    check_trial_inputs(trials)
    require_columns(trials, (*TRIAL_COLUMNS, *factor_columns(factors, raw=False)), name="trials")


def check_participants(participants: pd.DataFrame) -> None:
    """Check the participants frame: columns and unique participant codes.

    Raises
    ------
    ValueError
        Naming the missing columns or a repeated participant.
    """
    require_columns(participants, PARTICIPANT_COLUMNS, name="participants")
    require_values(participants, ("participant",), name="participants")
    require_unique(participants, "participant", name="participants")


def check_robot_baselines(robot_baselines: pd.DataFrame) -> None:
    """Check the robot-alone runs: columns and a True/False ``valid`` flag on every run.

    Raises
    ------
    ValueError
        Naming the missing columns or the rows without a proper flag.
    """
    require_columns(robot_baselines, ROBOT_BASELINE_COLUMNS, name="robot_baselines")
    flags = robot_baselines["valid"]
    bad = ~flags.isin([True, False])
    if bad.any():
        raise ValueError(
            f"robot_baselines.valid must be True or False; rows {flags.index[bad].tolist()[:5]}"
        )


# --------------------------------------------------------------------------------------------
# Derivations
# --------------------------------------------------------------------------------------------


def responses_from_answers(
    answers: pd.DataFrame,
    instrument_factors: Mapping[str, Mapping[str, str]],
    scale: tuple[float, float] | Mapping[str, tuple[float, float]],
    *,
    reverse_items: Mapping[str, Iterable[str]] | None = None,
) -> pd.DataFrame:
    """One row per questionnaire response with its factor scores, raw and normalised.

    Parameters
    ----------
    answers : pandas.DataFrame
        The answers frame (:data:`ANSWER_COLUMNS`).
    instrument_factors : mapping
        Instrument (``"id/version"`` as in ``answers.instrument``) -> item id -> factor id,
        e.g. ``{"rosas/1": app.instruments.item_factor_map(rosas)}``.
    scale : (min, max) or mapping of instrument to (min, max)
        Bounds of the response scale, one pair for all instruments or one per instrument
        (RoSAS: ``(1, 9)``).
    reverse_items : mapping of instrument to item ids, optional
        Reverse-keyed items per instrument (RoSAS has none).

    Returns
    -------
    pandas.DataFrame
        One row per response, in order of first appearance in ``answers``:

        * :data:`RESPONSE_COLUMNS`: ``response_id, participant, session_id, block_index,
          condition, instrument`` (as in the answers), ``n_items`` (answer rows),
          ``total_time_s`` (sum of ``item_time_ms`` / 1000; NaN if any item time is
          missing; a loader that stores the recorded total overwrites it) and
          ``submitted_at``.
        * for every factor ``f`` of every instrument (:func:`factors_of` order): ``f``, the
          mean of the answered items (:func:`analysis.scoring.factor_scores`), then for every
          factor ``f_norm``, the mean mapped onto [0, 1]. A factor of another instrument is
          NaN.

    Raises
    ------
    ValueError
        If the answers fail :func:`check_answers`, name an instrument without factors or
        scale, disagree with ``instrument_factors`` about an item's factor, or carry
        different ids within one response.

    Examples
    --------
    >>> answers = pd.DataFrame({
    ...     "response_id": [1, 1], "participant": "P1", "session_id": 1, "block_index": 0,
    ...     "condition": "SNL", "instrument": "rosas/1", "item": ["happy", "scary"],
    ...     "factor": ["warmth", "discomfort"], "value": [7.0, 3.0],
    ...     "item_time_ms": [2000.0, 1500.0],
    ...     "submitted_at": pd.Timestamp("2024-03-04 10:00", tz="UTC"),
    ... })
    >>> items = {"rosas/1": {"happy": "warmth", "scary": "discomfort"}}
    >>> out = responses_from_answers(answers, items, (1, 9))
    >>> out[["n_items", "total_time_s", "warmth", "warmth_norm", "discomfort_norm"]]
       n_items  total_time_s  warmth  warmth_norm  discomfort_norm
    0        2           3.5     7.0         0.75             0.25
    """
    check_answers(answers)
    factors = factors_of(instrument_factors)
    instruments = list(pd.unique(answers["instrument"]))
    unknown = [i for i in instruments if i not in instrument_factors]
    if unknown:
        raise ValueError(f"no item factors given for instrument(s) {unknown}")
    meta = _response_metadata(answers)
    scored = [meta]
    for instrument in instruments:
        scale_min, scale_max = _scale_of(scale, instrument)
        rows = answers.loc[
            answers["instrument"] == instrument, ["response_id", "item", "factor", "value"]
        ]
        expected = rows["item"].map(instrument_factors[instrument])
        disagree = expected.notna() & (expected != rows["factor"])
        if disagree.any():
            bad = rows.loc[disagree, ["item", "factor"]].head(3).to_dict("records")
            raise ValueError(
                f"answers.factor disagrees with the factors of {instrument!r}, e.g. {bad}"
            )
        wide = pivot_factor_scores(
            factor_scores(
                rows[["response_id", "item", "value"]],
                instrument_factors[instrument],
                scale_min=scale_min,
                scale_max=scale_max,
                reverse_items=(reverse_items or {}).get(instrument, ()),
            )
        )
        scored.append(wide.set_index("response_id"))
    scores = pd.concat(scored[1:]) if len(scored) > 1 else pd.DataFrame(index=meta.index)
    out = meta.join(scores.reindex(columns=factor_columns(factors)), how="left")
    return out.reset_index()[[*RESPONSE_COLUMNS, *factor_columns(factors)]]


def trials_with_metrics(trials: pd.DataFrame, robot_baselines: pd.DataFrame) -> pd.DataFrame:
    """Add the six robot-centered metrics and their reasons to the trial inputs.

    Parameters
    ----------
    trials : pandas.DataFrame
        Trial inputs (:data:`TRIAL_INPUT_COLUMNS`); other columns are kept, except metric
        columns, which are recomputed.
    robot_baselines : pandas.DataFrame
        Robot-alone runs (:data:`ROBOT_BASELINE_COLUMNS`).

    Returns
    -------
    pandas.DataFrame
        ``trials`` in the same order plus, from :func:`analysis.rcm.trial_metrics`: the six
        metrics ``R_extra_r, R_extra_h, R_dist, R_succ, R_haza, R_dec`` (float, NaN when
        missing), ``<metric>_missing`` (the reason, or None) and ``min_distance_m``. Every
        trial is computed whatever its status; the statistics keep completed ones.

    Raises
    ------
    ValueError
        If a frame fails its check, or a trial's values are invalid (see ``docs/metrics.md``).
    """
    check_trial_inputs(trials)
    check_robot_baselines(robot_baselines)
    metrics = trial_metrics(trials, robot_baselines)
    computed = [*METRICS, *METRIC_MISSING_COLUMNS, "min_distance_m"]
    out = trials.drop(columns=[c for c in computed if c in trials.columns]).reset_index(drop=True)
    for column in computed:
        # object dtype keeps a reason's None as None (a str column would turn it into NaN).
        dtype = object if column.endswith("_missing") else float
        out[column] = pd.Series(metrics[column].to_numpy(), index=out.index, dtype=dtype)
    return out


def trials_with_scores(
    trials: pd.DataFrame, responses: pd.DataFrame, *, factors: Sequence[str] | None = None
) -> pd.DataFrame:
    """Add the normalised factor scores of each trial's block (its questionnaire).

    Parameters
    ----------
    trials : pandas.DataFrame
        Trials with ``participant``, ``session_id``, ``block_index`` and ``condition``.
    responses : pandas.DataFrame
        Output of :func:`responses_from_answers`.
    factors : sequence of str, optional
        Factors to add; default every ``<f>`` of ``responses`` that has a ``<f>_norm``.

    Returns
    -------
    pandas.DataFrame
        ``trials`` in the same order with one ``<f>_norm`` column per factor (replacing any
        already there): the score of the response given after the trial's block (same
        participant, session and block). NaN when the block has no response for the factor.

    Raises
    ------
    ValueError
        If a block has two responses scoring the same factor, or a response's condition
        differs from its block's trials.

    Examples
    --------
    >>> trials = pd.DataFrame({"trial_id": [1, 2], "participant": "P1", "session_id": 1,
    ...                        "block_index": [0, 0], "condition": "SNL"})
    >>> responses = pd.DataFrame({"participant": ["P1"], "session_id": [1], "block_index": [0],
    ...                           "condition": ["SNL"], "warmth": [7.0], "warmth_norm": [0.75]})
    >>> trials_with_scores(trials, responses)["warmth_norm"].tolist()
    [0.75, 0.75]
    """
    keys = list(_BLOCK_KEY_COLUMNS)
    require_columns(trials, [*keys, "condition"], name="trials")
    if factors is None:
        factors = [
            c for c in responses.columns if f"{c}_norm" in responses.columns and c not in keys
        ]
    norm = factor_columns(factors, raw=False)
    require_columns(responses, [*keys, "condition", *norm], name="responses")

    # A response outside any block (no block_index) has no trials to join.
    blocks = responses[[*keys, "condition", *norm]].dropna(subset=keys)
    per_block = blocks.groupby(keys, sort=False, dropna=False)
    twice = per_block[norm].count().gt(1).any(axis=1)
    if twice.any():
        raise ValueError(
            "a block has more than one response scoring the same factor, e.g. "
            f"{dict(zip(keys, twice[twice].index[0], strict=True))}"
        )
    scores = per_block.agg({"condition": "first", **dict.fromkeys(norm, "first")})
    scores = scores.rename(columns={"condition": "_response_condition"}).reset_index()

    out = trials.drop(columns=[c for c in norm if c in trials.columns])
    merged = out.merge(scores, on=keys, how="left", validate="many_to_one")
    clash = merged["_response_condition"].notna() & (
        merged["_response_condition"] != merged["condition"]
    )
    if clash.any():
        first = merged.loc[clash].iloc[0]
        raise ValueError(
            f"trial {first.get('trial_id')!r} is in condition {first['condition']!r} but the "
            f"response of its block is for {first['_response_condition']!r}"
        )
    merged.index = trials.index
    return merged.drop(columns="_response_condition")


# --------------------------------------------------------------------------------------------
# Helpers
# --------------------------------------------------------------------------------------------


def _response_metadata(answers: pd.DataFrame) -> pd.DataFrame:
    """Per response: its ids, n_items, total_time_s, submitted_at (indexed by response_id)."""
    key_columns = [*_RESPONSE_KEY_COLUMNS, "instrument"]
    distinct = answers[key_columns].drop_duplicates()
    varying = distinct["response_id"].duplicated(keep=False)
    if varying.any():
        example = distinct.loc[varying].head(2).to_dict("records")
        raise ValueError(f"answers of one response carry different ids, e.g. {example}")
    grouped = answers.groupby("response_id", sort=False)
    item_times = grouped["item_time_ms"]
    meta = distinct.set_index("response_id")
    meta["n_items"] = grouped.size()
    total_ms = item_times.sum(min_count=1).where(item_times.count() == meta["n_items"])
    meta["total_time_s"] = total_ms / 1000.0
    meta["submitted_at"] = grouped["submitted_at"].max()
    return meta


def _scale_of(
    scale: tuple[float, float] | Mapping[str, tuple[float, float]], instrument: str
) -> tuple[float, float]:
    if isinstance(scale, Mapping):
        if instrument not in scale:
            raise ValueError(f"no scale given for instrument {instrument!r}")
        bounds = scale[instrument]
    else:
        bounds = scale
    low, high = bounds
    return low, high


def _as_list(values: Iterable[str], name: str) -> list[str]:
    if isinstance(values, str):
        raise TypeError(f"{name} must be an iterable of names, not a string")
    return list(values)
