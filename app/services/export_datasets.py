"""The derived export datasets: cells, wide, quality-flags and trajectories.

``cells``, ``wide`` and ``quality-flags`` are what the statistics read, after the default
filters of ``GET /statistics`` (:func:`app.services.statistics.filter_frames`: aborted visits
and withdrawn participants left out, every scenario, flagged questionnaires kept):

* ``cells``: one row per participant x condition, the unit of Table I, the repeated-measures
  tests, Table II and Table III: the factor scores of the block's questionnaire (the mean over
  its responses if there are several) and each robot metric averaged over the block's completed
  trials (NaN values ignored per metric, as :func:`analysis.stats.aggregate_repeats` does);
* ``wide``: the cells pivoted to one row per participant, one column ``<measure>__<condition>``
  per measure and condition (JASP's repeated-measures dialog, R's ``afex::aov_car``);
* ``quality-flags``: the flags of ``statistics["quality"]``, with which of them
  ``exclude_flagged`` drops.

``trajectories`` is every stored trajectory sample (the robot's poses and each tracked
person's positions) of every robot summary of the study, so the metrics can be recomputed with
other thresholds.
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Sequence
from contextlib import closing
from typing import Any

import numpy as np
import pandas as pd
import sqlalchemy as sa
from sqlmodel import Session, col

from analysis.frames import TRIAL_STATUS_COMPLETED, ColumnSpec, factor_columns
from analysis.quality import straightlining
from analysis.rcm import METRICS
from app.models import RobotSummary, Study
from app.services.frame_loader import StudyFrames, iter_answer_tables, load_study_frames

# The statistics modules (SciPy, statsmodels, plotly) are imported where they are used: the
# exports module imports this one, and the answers export must not carry them (benchmarks.md).

__all__ = [
    "CELL_SPECS",
    "ENTITY_TYPES",
    "QUALITY_FLAG_SPECS",
    "RESPONSE_FLAG_KINDS",
    "TRAJECTORY_SPECS",
    "WIDE_SEPARATOR",
    "allowed_values",
    "analysed_frames",
    "cells_frame",
    "iter_trajectory_frames",
    "quality_flags_frame",
    "wide_frame",
    "wide_measures",
    "wide_specs",
]

#: Between the measure and the condition in the columns of ``wide`` (``warmth_norm__SNL``):
#: R's ``read.csv`` keeps it as it is, and no measure name holds it.
WIDE_SEPARATOR = "__"
#: The flag kinds ``exclude_flagged`` drops (with the flagged response's answers).
RESPONSE_FLAG_KINDS = ("straightlining", "fast_response")
#: The only metric of a condition without a robot (the human-human control).
HUMAN_CONDITION_METRICS = ("R_extra_h",)

_METRIC_TEXT = "the mean over the block's completed trials with a value; empty if none"

CELL_SPECS = (
    ColumnSpec("participant", "str", "", "Participant code (pseudonymous)."),
    ColumnSpec("condition", "str", "", "Condition code of the block, e.g. SNL or HH."),
    ColumnSpec("condition_kind", "str", "", '"robot", or "human" for the human-human control.'),
    ColumnSpec(
        "n_responses", "int", "", "Questionnaire responses of the cell (their scores averaged)."
    ),
    ColumnSpec("n_trials", "int", "", "Completed condition trials of the cell (analysed)."),
    *(ColumnSpec(metric, "float", "ratio", f"{metric}: {_METRIC_TEXT}.") for metric in METRICS),
)

QUALITY_FLAG_SPECS = (
    ColumnSpec(
        "kind",
        "str",
        "",
        "straightlining, fast_response, aborted_trial, missing_robot_metrics, "
        "metric_out_of_range, implausible_time, implausible_baseline or "
        "implausible_robot_baseline.",
    ),
    ColumnSpec(
        "entity_type",
        "str",
        "",
        "What is flagged: response, trial, human_baseline or robot_baseline.",
    ),
    ColumnSpec(
        "entity",
        "str",
        "",
        'The response or trial id, a human baseline\'s "<session_id>/<scenario>" or a robot '
        'baseline\'s "<condition>/<scenario>".',
    ),
    ColumnSpec("participant", "str", "", "Whose it is; empty for a robot baseline."),
    ColumnSpec("condition", "str", "", "Its condition; empty for a human baseline."),
    ColumnSpec("block_index", "int", "", "Its block (0-based); empty for baselines."),
    ColumnSpec("reason", "str", "", "Why it is flagged, in words."),
    ColumnSpec(
        "dropped_by_exclude_flagged",
        "bool",
        "",
        "True for the flags exclude_flagged=true acts on (straightlining, fast_response): the "
        "response and its answers are left out, its block's cells lose their factor scores.",
    ),
)

TRAJECTORY_SPECS = (
    ColumnSpec("summary_id", "int", "", "The robot summary (robot-summaries.summary_id)."),
    ColumnSpec("trial_id", "int", "", "Its trial; empty if the summary is not assigned."),
    ColumnSpec("track_kind", "str", "", "robot (the robot's pose) or person (a tracked person)."),
    ColumnSpec("track", "str", "", "The person's track id; \"robot\" for the robot's rows."),
    ColumnSpec("t", "float", "s", "Time on the robot's clock (strictly increasing per track)."),
    ColumnSpec("x", "float", "m", "Position in the map frame."),
    ColumnSpec("y", "float", "m", "Position in the map frame."),
    ColumnSpec("theta", "float", "rad", "The robot's heading; empty for a person."),
)

#: What each flag kind is about (the ``entity_type`` of quality-flags).
ENTITY_TYPES = {
    "straightlining": "response",
    "fast_response": "response",
    "aborted_trial": "trial",
    "missing_robot_metrics": "trial",
    "metric_out_of_range": "trial",
    "implausible_time": "trial",
    "implausible_baseline": "human_baseline",
    "implausible_robot_baseline": "robot_baseline",
}


def allowed_values(dataset: str, column: str) -> str | None:
    """The values a coded column of these datasets takes, as the codebook lists them."""
    if dataset == "quality-flags" and column == "kind":
        return ", ".join(ENTITY_TYPES)
    if dataset == "quality-flags" and column == "entity_type":
        return ", ".join(dict.fromkeys(ENTITY_TYPES.values()))
    if dataset == "trajectories" and column == "track_kind":
        return "robot, person"
    return None


def analysed_frames(session: Session, study: Study) -> StudyFrames:
    """The frames the default statistics read (without the answers: see the quality flags)."""
    from app.services.statistics import filter_frames

    frames, _ = filter_frames(load_study_frames(session, study, with_answers=False))
    return frames


# --------------------------------------------------------------------------------------------
# cells and wide
# --------------------------------------------------------------------------------------------


def cells_frame(frames: StudyFrames) -> pd.DataFrame:
    """One row per participant x condition with data: :data:`CELL_SPECS` then the factors.

    Rows in the order of the participants (enrolment), then of the protocol's conditions.
    """
    from analysis import stats

    raw_and_norm = factor_columns(frames.factors)
    order = _conditions(frames)
    as_condition = pd.CategoricalDtype(order)
    scores = frames.responses[["participant", "condition", *raw_and_norm]].assign(
        condition=lambda r: r["condition"].astype(as_condition)
    )
    score_cells = stats.aggregate_repeats(scores, raw_and_norm)
    counted = scores.groupby(["participant", "condition"], observed=True).size()
    score_cells["n_responses"] = _counts_of(score_cells, counted)
    completed = frames.trials.loc[
        frames.trials["status"] == TRIAL_STATUS_COMPLETED, ["participant", "condition", *METRICS]
    ].assign(condition=lambda t: t["condition"].astype(as_condition))
    metric_cells = stats.aggregate_repeats(completed, list(METRICS))
    counted = completed.groupby(["participant", "condition"], observed=True).size()
    metric_cells["n_trials"] = _counts_of(metric_cells, counted)
    cells = metric_cells.merge(score_cells, on=["participant", "condition"], how="outer")
    for column in ("n_trials", "n_responses"):
        cells[column] = cells[column].fillna(0).astype("int64")
    rank = {code: i for i, code in enumerate(frames.participants["participant"])}
    cells = cells.assign(
        _participant=cells["participant"].map(rank).fillna(len(rank)),
        _condition=cells["condition"].cat.codes,
    ).sort_values(["_participant", "participant", "_condition"], kind="stable")
    cells["condition"] = cells["condition"].astype(str)
    cells["condition_kind"] = cells["condition"].map(frames.condition_kinds)
    columns = [spec.name for spec in CELL_SPECS] + raw_and_norm
    return cells[columns].reset_index(drop=True)


def _counts_of(cells: pd.DataFrame, counted: pd.Series) -> np.ndarray:
    keys = pd.MultiIndex.from_arrays([cells["participant"], cells["condition"].astype(str)])
    counted.index = counted.index.set_levels(counted.index.levels[1].astype(str), level=1)
    return counted.reindex(keys).fillna(0).to_numpy(dtype="int64")


def _conditions(frames: StudyFrames) -> list[str]:
    seen = pd.concat([frames.responses["condition"], frames.trials["condition"]]).dropna()
    return list(dict.fromkeys([*frames.conditions, *(str(c) for c in pd.unique(seen))]))


def wide_measures(
    factors: Sequence[str], conditions: Sequence[str], condition_kinds: dict[str, str]
) -> list[tuple[str, str]]:
    """(measure, condition) of every ``wide`` column: the factor scores (raw, then 0..1) in
    every condition, the robot metrics in the robot conditions and R_extra_h in the others."""
    pairs = [(m, c) for m in factor_columns(factors) for c in conditions]
    for metric in METRICS:
        pairs += [
            (metric, c)
            for c in conditions
            if condition_kinds.get(c) == "robot" or metric in HUMAN_CONDITION_METRICS
        ]
    return pairs


def wide_specs(
    factors: Sequence[str], conditions: Sequence[str], condition_kinds: dict[str, str]
) -> list[ColumnSpec]:
    """The columns of ``wide``: the participant, their demographics, then the cells."""
    specs = [
        ColumnSpec("participant", "str", "", "Participant code (pseudonymous)."),
        ColumnSpec("age", "int", "years", "Age at enrolment; empty if not given."),
        ColumnSpec("gender", "str", "", "Gender as the participant gave it; empty if not given."),
        ColumnSpec(
            "robot_experience", "int", "", "Prior experience with robots, 1 (none) to 5 (daily)."
        ),
    ]
    for measure, condition in wide_measures(factors, conditions, condition_kinds):
        if measure in METRICS:
            text, dtype_unit = f"{measure} in {condition}: {_METRIC_TEXT}.", "ratio"
        elif measure.endswith("_norm"):
            text, dtype_unit = f"{measure} of the {condition} block (cells).", "0..1"
        else:
            text, dtype_unit = f"{measure} of the {condition} block (cells).", "scale point"
        specs.append(ColumnSpec(f"{measure}{WIDE_SEPARATOR}{condition}", "float", dtype_unit, text))
    return specs


def wide_frame(
    cells: pd.DataFrame,
    participants: pd.DataFrame,
    factors: Sequence[str],
    conditions: Sequence[str],
    condition_kinds: dict[str, str],
) -> pd.DataFrame:
    """``cells`` pivoted: one row per participant with a cell, columns :func:`wide_specs`."""
    specs = wide_specs(factors, conditions, condition_kinds)
    who = list(dict.fromkeys(cells["participant"]))
    out: dict[str, Any] = {"participant": who}
    people = participants.set_index("participant")
    for column in ("age", "gender", "robot_experience"):
        out[column] = people[column].reindex(who).to_numpy()
    for measure, condition in wide_measures(factors, conditions, condition_kinds):
        rows = cells[cells["condition"] == condition].set_index("participant")[measure]
        out[f"{measure}{WIDE_SEPARATOR}{condition}"] = rows.reindex(who).to_numpy(dtype=float)
    return pd.DataFrame(out, columns=[spec.name for spec in specs])


# --------------------------------------------------------------------------------------------
# quality-flags
# --------------------------------------------------------------------------------------------


def quality_flags_frame(session: Session, study: Study, frames: StudyFrames) -> pd.DataFrame:
    """``statistics["quality"]["flags"]`` of the default statistics, as :data:`QUALITY_FLAG_SPECS`.

    ``frames`` are :func:`analysed_frames`. The answers are read batch by batch and only those
    of straight-lined responses kept: the statistics read the answers for that check only, so
    the flags are theirs, with the memory of one batch.
    """
    from app.services.statistics import study_data_quality

    kept = frames.responses["response_id"].astype("int64").unique()
    straight = [frames.answers.iloc[0:0]]
    # The export's fast path (Arrow tables, a cursor of its own), two columns of each batch.
    tables = iter_answer_tables(session, study, frames.instruments)
    with closing(tables):
        for table in tables:
            batch = table.select(["response_id", "value"]).to_pandas()
            batch = batch[batch["response_id"].isin(kept)]
            found = quality_straightlined(batch)
            if found:
                straight.append(batch[batch["response_id"].isin(found)])
    answers = pd.concat(straight, ignore_index=True)
    quality = study_data_quality(study, frames, answers)
    flags = pd.DataFrame(
        quality["flags"],
        columns=["kind", "entity", "participant", "condition", "block_index", "reason"],
    )
    flags["entity_type"] = flags["kind"].map(ENTITY_TYPES)
    flags["dropped_by_exclude_flagged"] = flags["kind"].isin(RESPONSE_FLAG_KINDS)
    return flags[[spec.name for spec in QUALITY_FLAG_SPECS]]


def quality_straightlined(answers: pd.DataFrame) -> list[int]:
    """The response ids :func:`analysis.quality.straightlining` flags in ``answers``."""
    found = straightlining(answers[["response_id", "value"]])
    return [int(r) for r in found.loc[found["flag"].notna(), "response"]]


# --------------------------------------------------------------------------------------------
# trajectories
# --------------------------------------------------------------------------------------------

#: Summaries parsed per round trip (their payloads hold the trajectories).
TRAJECTORY_SUMMARIES_PER_FETCH = 200


def iter_trajectory_frames(
    session: Session, study: Study, *, batch_rows: int = 50_000
) -> Iterator[pd.DataFrame]:
    """Every trajectory sample of the study's robot summaries, :data:`TRAJECTORY_SPECS`.

    In order of summary, then the robot's rows, then each person's (in the order the robot
    sent them), in time order; frames of at least ``batch_rows`` rows (the last one fewer).
    """
    query = (
        sa.select(RobotSummary.id, RobotSummary.trial_id, RobotSummary.raw_payload)
        .where(RobotSummary.study_id == study.id, RobotSummary.has_trajectory == sa.true())
        .order_by(col(RobotSummary.id))
        .execution_options(yield_per=TRAJECTORY_SUMMARIES_PER_FETCH)
    )
    parts: list[pd.DataFrame] = []
    pending, yielded = 0, False
    with session.connection().execute(query) as result:
        for summary_id, trial_id, payload in result:
            trajectory = json.loads(payload).get("trajectory") or {}
            for frame in _samples(summary_id, trial_id, trajectory):
                parts.append(frame)
                pending += len(frame)
            if pending >= batch_rows:
                yield pd.concat(parts, ignore_index=True)
                parts, pending, yielded = [], 0, True
    if parts:
        yield pd.concat(parts, ignore_index=True)
    elif not yielded:  # an empty study still gets its columns
        yield pd.DataFrame(columns=[spec.name for spec in TRAJECTORY_SPECS])


def _samples(
    summary_id: int, trial_id: int | None, trajectory: dict[str, Any]
) -> Iterator[pd.DataFrame]:
    robot = np.asarray(trajectory.get("robot") or [], dtype=float).reshape(-1, 4)
    yield _track_frame(summary_id, trial_id, "robot", "robot", robot)
    for track, rows in (trajectory.get("people") or {}).items():
        person = np.asarray(rows, dtype=float).reshape(-1, 3)
        yield _track_frame(summary_id, trial_id, "person", track, person)


def _track_frame(
    summary_id: int, trial_id: int | None, kind: str, track: str, rows: np.ndarray
) -> pd.DataFrame:
    n = len(rows)
    return pd.DataFrame(
        {
            "summary_id": np.full(n, summary_id, dtype="int64"),
            "trial_id": pd.array([trial_id] * n, dtype="Int64"),
            "track_kind": [kind] * n,
            "track": [track] * n,
            "t": rows[:, 0],
            "x": rows[:, 1],
            "y": rows[:, 2],
            "theta": rows[:, 3] if rows.shape[1] == 4 else np.full(n, np.nan),
        }
    )
