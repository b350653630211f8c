"""The one gatherer of a study's trial inputs, and the reasons that say what is missing.

The statistics (through :func:`app.services.frame_loader.load_study_frames`) and the metrics
API (:mod:`app.services.robot_metrics`) both read a study's trials through
:func:`gather_trial_inputs` and :func:`trials_with_metrics`, so both see the same inputs, the
same metrics and the same reasons. For a condition trial:

* T^h_r is the trial's ``human_time_s``; T^h is the ``human_time_s`` of the same visit's
  latest completed human-alone run of the scenario (ranked by whether it has ended, its end,
  then its id);
* the robot's figures come from the trial's assigned summary, recomputed from its trajectory
  when it sent one (:func:`app.services.robot_summaries.effective_figures`);
* T^r and D^r are the means over the completed, valid robot-alone runs of the same condition
  and scenario that have an assigned summary (:func:`analysis.rcm.robot_baselines`).

The arithmetic is :mod:`analysis.rcm`'s; this module only reads the database and, where rcm
can only say which input is missing, says what to do about it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd
import sqlalchemy as sa
from sqlmodel import Session, col

from analysis import frames as tidy
from analysis.rcm import METRICS
from app.errors import Conflict
from app.models import (
    Condition,
    Participant,
    RobotSummary,
    Study,
    StudySession,
    SummaryStatus,
    Trial,
    TrialKind,
    TrialStatus,
)
from app.services.robot_summaries import effective_figures
from app.services.studies import study_conditions

__all__ = [
    "NO_HUMAN_BASELINE_REASON",
    "NO_HUMAN_TIME_REASON",
    "NO_SUMMARY_REASON",
    "SESSION_COLUMNS",
    "TrialInputs",
    "gather_trial_inputs",
    "study_visits",
    "trials_with_metrics",
]

NO_SUMMARY_REASON = "no robot summary is assigned to this trial"
NO_HUMAN_TIME_REASON = "no human task time (T^h_r) is recorded for this trial yet"
#: Formatted with the trial's scenario.
NO_HUMAN_BASELINE_REASON = (
    "no completed human-alone baseline for scenario {scenario!r} in this participant's "
    "session (T^h)"
)

#: Columns of :func:`study_visits` (and of :attr:`StudyFrames.sessions`).
SESSION_COLUMNS = ("session_id", "participant", "status")

_ROBOT_ONLY_METRICS = tuple(m for m in METRICS if m != "R_extra_h")


@dataclass(frozen=True, eq=False)
class TrialInputs:
    """A study's condition-trial inputs and robot-alone runs, as :mod:`analysis.frames` wants.

    Attributes
    ----------
    trials : pandas.DataFrame
        :data:`analysis.frames.TRIAL_INPUT_COLUMNS` plus ``session_status`` (the visit's
        status) and ``has_summary`` (bool: a robot summary is assigned to the trial), one
        row per condition trial, in order of visit, position and id.
    robot_baselines : pandas.DataFrame
        :data:`analysis.frames.ROBOT_BASELINE_COLUMNS`, one row per completed robot-alone run
        that has an assigned summary.
    """

    trials: pd.DataFrame
    robot_baselines: pd.DataFrame


def study_visits(session: Session, study: Study) -> pd.DataFrame:
    """One row per visit of the study (:data:`SESSION_COLUMNS`), in order of id."""
    visits = session.connection().execute(
        sa.select(StudySession.id, Participant.code, StudySession.status)
        .join(Participant, col(Participant.id) == StudySession.participant_id)
        .where(StudySession.study_id == study.id)
        .order_by(col(StudySession.id))
    )
    return pd.DataFrame([tuple(v) for v in visits], columns=list(SESSION_COLUMNS))


def gather_trial_inputs(
    session: Session,
    study: Study,
    *,
    conditions: Sequence[Condition] | None = None,
    sessions: pd.DataFrame | None = None,
) -> TrialInputs:
    """The inputs of every condition trial of the study and its robot-alone baseline runs.

    ``conditions`` (the study's, :func:`app.services.studies.study_conditions`) and
    ``sessions`` (:func:`study_visits`) are read when not given; the loader passes what it
    already has. Nothing is filtered: every condition trial of a visit is gathered whatever
    its status or its visit's, so callers filter with the same rules
    (:func:`app.services.statistics.filter_frames`).
    """
    if conditions is None:
        conditions = study_conditions(session, study)
    if sessions is None:
        sessions = study_visits(session, study)
    by_id = {c.id: c for c in conditions}
    # Core rows of the needed columns on the session's connection, not ORM entities: building
    # 20,000 trial and summary objects cost more than the queries and the metrics together.
    connection = session.connection()
    trial_rows = connection.execute(
        sa.select(*(getattr(Trial, name) for name in _TRIAL_FIELDS))
        .where(Trial.study_id == study.id)
        .order_by(col(Trial.session_id), col(Trial.position), col(Trial.id))
    ).all()
    columns = list(zip(*trial_rows, strict=True)) if trial_rows else [() for _ in _TRIAL_FIELDS]
    trials = pd.DataFrame(
        {
            name: pd.Series(values, dtype=object)
            for name, values in zip(_TRIAL_FIELDS, columns, strict=True)
        }
    )
    summaries = connection.execute(
        sa.select(
            RobotSummary.trial_id,
            RobotSummary.collisions,
            RobotSummary.v_max_mps,
            RobotSummary.duration_s,
            RobotSummary.path_length_m,
            RobotSummary.people,
            RobotSummary.near_speed_samples_mps,
            RobotSummary.computed,
        )
        .where(RobotSummary.study_id == study.id, RobotSummary.status == SummaryStatus.assigned)
        .order_by(col(RobotSummary.id))
    )
    # effective_figures reads attributes, which Core rows have under the column names.
    figures = {s.trial_id: effective_figures(s) for s in summaries if s.trial_id}
    found = [figures.get(trial_id) for trial_id in trials["id"]]
    conditions = [by_id.get(condition_id) for condition_id in trials["condition_id"]]
    has_condition = np.array([c is not None for c in conditions], dtype=bool)
    has_session = trials["session_id"].notna().to_numpy(dtype=bool)
    kind, status = trials["kind"], trials["status"]
    completed = (status == TrialStatus.completed).to_numpy(dtype=bool)

    # T^h: per visit and scenario, the latest completed human-alone run with a time (ranked
    # by whether it has an end, then the end, then the id).
    runs = trials[
        (kind == TrialKind.human_baseline).to_numpy(dtype=bool)
        & completed
        & has_session
        & trials["human_time_s"].notna().to_numpy(dtype=bool)
    ]
    latest = (
        runs.assign(
            _ended=runs["ended_at"].notna(), ended_at=pd.to_datetime(runs["ended_at"], utc=True)
        )
        .sort_values(["_ended", "ended_at", "id"], kind="stable")
        .drop_duplicates(["session_id", "scenario"], keep="last")
    )
    keys = zip(latest["session_id"], latest["scenario"], strict=True)
    human_baseline = dict(zip(keys, latest["human_time_s"], strict=True))

    robot_runs = (
        (kind == TrialKind.robot_baseline).to_numpy(dtype=bool)
        & completed
        & np.array([f is not None for f in found], dtype=bool)
        & has_condition
    )
    picked = np.flatnonzero(robot_runs)
    baselines = _frame_of_lists(
        {
            "condition": [conditions[i].code for i in picked],  # type: ignore[union-attr]
            "scenario": trials["scenario"].iloc[picked].tolist(),
            "duration_s": [found[i]["duration_s"] for i in picked],  # type: ignore[index]
            "path_length_m": [found[i]["path_length_m"] for i in picked],  # type: ignore[index]
            "valid": [bool(v) for v in trials["valid"].iloc[picked]],
        },
        list(tidy.ROBOT_BASELINE_COLUMNS),
    )

    picked = np.flatnonzero(
        (kind == TrialKind.condition).to_numpy(dtype=bool) & has_condition & has_session
    )
    rows = trials.iloc[picked]
    session_ids = rows["session_id"].tolist()
    participant_of = dict(zip(sessions["session_id"], sessions["participant"], strict=True))
    status_of = dict(zip(sessions["session_id"], sessions["status"], strict=True))
    figures_of = [found[i] or {} for i in picked]

    def figure(name: str) -> list[Any]:
        return [f.get(name) for f in figures_of]

    frame = _frame_of_lists(
        {
            "trial_id": rows["id"].tolist(),
            "participant": [participant_of.get(s) for s in session_ids],
            "session_id": session_ids,
            "condition": [conditions[i].code for i in picked],  # type: ignore[union-attr]
            "condition_kind": [conditions[i].kind for i in picked],  # type: ignore[union-attr]
            "scenario": rows["scenario"].tolist(),
            "block_index": rows["block_index"].tolist(),
            "position": rows["position"].tolist(),
            "kind": rows["kind"].tolist(),
            "status": rows["status"].tolist(),
            "human_time_s": rows["human_time_s"].tolist(),
            "human_baseline_time_s": [
                human_baseline.get(key) for key in zip(session_ids, rows["scenario"], strict=True)
            ],
            "robot_duration_s": figure("duration_s"),
            "robot_path_length_m": figure("path_length_m"),
            "collisions": figure("collisions"),
            "v_max_mps": figure("v_max_mps"),
            "people": figure("people"),
            "near_speed_samples_mps": figure("near_speed_samples_mps"),
            "session_status": [status_of.get(s) for s in session_ids],
            "has_summary": [bool(f) for f in figures_of],
        },
        [*tidy.TRIAL_INPUT_COLUMNS, "session_status", "has_summary"],
    )
    for column in ("trial_id", "session_id", "block_index", "position", "collisions"):
        frame[column] = frame[column].astype("Int64")
    for column in ("human_time_s", "human_baseline_time_s", "robot_duration_s"):
        frame[column] = frame[column].astype(float)
    for column in ("robot_path_length_m", "v_max_mps"):
        frame[column] = frame[column].astype(float)
    frame["has_summary"] = frame["has_summary"].astype(bool)
    baselines["valid"] = baselines["valid"].astype(bool)
    for column in ("duration_s", "path_length_m"):
        baselines[column] = baselines[column].astype(float)
    return TrialInputs(trials=frame, robot_baselines=baselines)


def _frame_of_lists(columns: dict[str, list[Any]], names: list[str]) -> pd.DataFrame:
    """A frame of Python lists, dtypes inferred per column as for a list of row dicts."""
    if not any(columns[name] for name in names):
        return pd.DataFrame([], columns=names)
    return pd.DataFrame(columns, columns=names)


#: The trial columns :func:`gather_trial_inputs` reads.
_TRIAL_FIELDS = (
    "id",
    "kind",
    "status",
    "session_id",
    "condition_id",
    "scenario",
    "block_index",
    "position",
    "human_time_s",
    "ended_at",
    "valid",
)


def trials_with_metrics(
    study: Study, inputs: TrialInputs, *, trial_ids: Sequence[int] | None = None
) -> pd.DataFrame:
    """The condition trials with their six metrics, each missing one with a reason to act on.

    Parameters
    ----------
    study : Study
        The study the inputs are of (named in errors).
    inputs : TrialInputs
        Output of :func:`gather_trial_inputs`.
    trial_ids : sequence of int, optional
        Only these trials (the robot-alone runs still give every trial its T^r and D^r).

    Returns
    -------
    pandas.DataFrame
        :func:`analysis.frames.trials_with_metrics` of the inputs (``session_status`` kept,
        ``has_summary`` dropped), where each ``<metric>_missing`` says what is missing in the
        database when rcm can only name the input: no summary assigned to a robot trial, no
        T^h_r recorded, no human-alone baseline of the scenario in the visit.

    Raises
    ------
    Conflict
        If stored values cannot be analysed (e.g. a robot summary whose figures break a
        metric's rule); the message names the trial.
    """
    trials = inputs.trials
    if trial_ids is not None:
        trials = trials[trials["trial_id"].isin(list(trial_ids))]
    try:
        with_metrics = tidy.trials_with_metrics(trials, inputs.robot_baselines)
    except ValueError as exc:
        raise Conflict(
            f"The stored robot figures of study {study.slug!r} cannot be analysed: {exc}. "
            "Discard or replace that trial's robot summary."
        ) from None
    return _reasons_that_say_what_to_do(with_metrics)


def _reasons_that_say_what_to_do(trials: pd.DataFrame) -> pd.DataFrame:
    """Replace rcm's "input X is missing" by what is missing in the database, where known."""
    no_summary = (trials["condition_kind"] == "robot") & ~trials["has_summary"].astype(bool)
    for metric in _ROBOT_ONLY_METRICS:
        missing = no_summary & trials[metric].isna()
        trials.loc[missing, f"{metric}_missing"] = NO_SUMMARY_REASON
    no_extra_h = trials["R_extra_h"].isna()
    no_time = no_extra_h & trials["human_time_s"].isna()
    trials.loc[no_time, "R_extra_h_missing"] = NO_HUMAN_TIME_REASON
    no_baseline = no_extra_h & ~no_time & trials["human_baseline_time_s"].isna()
    trials.loc[no_baseline, "R_extra_h_missing"] = [
        NO_HUMAN_BASELINE_REASON.format(scenario=scenario)
        for scenario in trials.loc[no_baseline, "scenario"]
    ]
    return trials.drop(columns="has_summary")
