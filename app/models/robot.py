"""Robots on the bus: the registry, the trial summaries they send, and rejected messages."""

from __future__ import annotations

import math
from datetime import datetime
from enum import StrEnum
from typing import Any

import sqlalchemy as sa
from pydantic import BaseModel, ConfigDict, Field as PydanticField
from sqlmodel import Field, SQLModel

from app.models.base import UTCDateTime
from app.models.types import MAX_ROW_ID
from hcbench_wire.clock import utcnow


class SummaryStatus(StrEnum):
    """Where a stored summary stands: on a trial, waiting for the experimenter, or set aside."""

    assigned = "assigned"
    unassigned = "unassigned"
    discarded = "discarded"


class Robot(SQLModel, table=True):
    """A robot the server has heard from (its id is the `{robot_id}` of the key expressions)."""

    __tablename__ = "robots"

    id: int | None = Field(default=None, primary_key=True)
    robot_id: str = Field(sa_type=sa.String(64), unique=True, index=True)
    first_seen_at: datetime = Field(default_factory=utcnow, sa_type=UTCDateTime)
    last_seen_at: datetime = Field(default_factory=utcnow, sa_type=UTCDateTime)
    # What the robot last sent: "summary", "telemetry" or "assignment" (a resynchronizing query);
    # "alive" while its liveliness token exists (the bus confirms it every few seconds), and
    # "disconnected" once the token went away (offline at once, see app/services/robots.py).
    last_channel: str = Field(default="", sa_type=sa.String(16))


class RobotSummary(SQLModel, table=True):
    """One `hcbench.robot-summary/1` message: the raw text, its fields, and where it belongs."""

    __tablename__ = "robot_summaries"

    id: int | None = Field(default=None, primary_key=True)
    # The robot's UUID for the message: the same id twice is stored once.
    message_id: str = Field(sa_type=sa.String(36), unique=True)
    robot_id: str = Field(sa_type=sa.String(64), index=True)
    received_at: datetime = Field(default_factory=utcnow, sa_type=UTCDateTime, index=True)
    status: str = Field(default=SummaryStatus.unassigned, sa_type=sa.String(16), index=True)
    # Why it is unassigned or discarded, in words the experimenter can act on.
    status_reason: str | None = Field(default=None, sa_type=sa.Text)
    trial_id: int | None = Field(
        default=None, foreign_key="trials.id", index=True, ondelete="SET NULL"
    )
    study_id: int | None = Field(
        default=None, foreign_key="studies.id", index=True, ondelete="SET NULL"
    )
    # The trial id the robot wrote in the message (None: "the trial I am running now").
    reported_trial_id: int | None = None
    started_at: datetime = Field(sa_type=UTCDateTime)
    ended_at: datetime = Field(sa_type=UTCDateTime)
    # The robot's own figures, as reported.
    duration_s: float
    path_length_m: float
    collisions: int
    v_max_mps: float
    people: list[dict[str, Any]] = Field(default_factory=list, sa_type=sa.JSON)
    near_speed_samples_mps: list[float] = Field(default_factory=list, sa_type=sa.JSON)
    # len(near_speed_samples_mps), kept by _count_speed_samples below: listings count the
    # samples without loading them.
    near_speed_sample_count: int = Field(default=0, sa_column_kwargs={"server_default": "0"})
    has_trajectory: bool = False
    # What this summary alone determines of its trial's metrics, kept by
    # _store_trial_figures below from the figures the metrics use (recomputed ones when there
    # was a trajectory): the statistics read these instead of decoding the people and the
    # speed samples of every summary again. metrics_stored is False for rows written before
    # migration 0010 or whose figures break a metric's rule: the loader then computes them
    # from the lists, as it always did (and reports the broken rule).
    metrics_stored: bool = Field(default=False, sa_column_kwargs={"server_default": sa.false()})
    effective_duration_s: float | None = None
    effective_path_length_m: float | None = None
    r_haza: float | None = None
    r_haza_missing: str | None = Field(default=None, sa_type=sa.Text)
    r_dec: float | None = None
    r_dec_missing: str | None = Field(default=None, sa_type=sa.Text)
    min_person_distance_m: float | None = None
    # Recomputed by the server from the trajectory with the study's D_safe and D_social, and
    # the reported figures that differ from it beyond the documented tolerances.
    computed: dict[str, Any] | None = Field(default=None, sa_type=sa.JSON)
    disagreements: list[dict[str, Any]] = Field(default_factory=list, sa_type=sa.JSON)
    payload_sha256: str = Field(sa_type=sa.String(64))
    raw_payload: str = Field(sa_type=sa.Text)


@sa.event.listens_for(RobotSummary, "before_insert")
@sa.event.listens_for(RobotSummary, "before_update")
def _count_speed_samples(_mapper: object, _connection: object, summary: RobotSummary) -> None:
    # Every ORM write of a summary (the bus, demo data, bundle imports) keeps the count; an
    # update recounts only when the list was replaced, so it never loads a deferred list.
    state = sa.inspect(summary)
    if state.pending or state.attrs.near_speed_samples_mps.history.added:
        summary.near_speed_sample_count = len(summary.near_speed_samples_mps)


#: The summary's fields its trial figures (:func:`summary_trial_figures`) are made of.
TRIAL_FIGURE_SOURCES = (
    "people",
    "near_speed_samples_mps",
    "computed",
    "v_max_mps",
    "duration_s",
    "path_length_m",
)


def summary_trial_figures(
    *,
    people: Any,
    near_speed_samples_mps: Any,
    computed: dict[str, Any] | None,
    v_max_mps: float | None,
    duration_s: float | None,
    path_length_m: float | None,
) -> dict[str, Any] | None:
    """The stored trial figures of a summary: effective duration and path, R_haza, R_dec and
    the smallest person distance; None when its figures break a metric's rule (the loader
    then takes the lists and names the trial in its error).

    The figures are those :func:`app.services.robot_summaries.effective_figures` gives the
    metrics (the recomputed ones when ``computed`` is set); the arithmetic is the per-trial
    functions of :mod:`analysis.rcm`, whose values the column-wise path reproduces.
    """
    from analysis import rcm  # pandas behind it: only when a summary is written

    if computed:
        people, near_speed_samples_mps = computed["people"], computed["near_speed_samples_mps"]
        duration_s, path_length_m = computed["duration_s"], computed["path_length_m"]
    try:
        hazard = rcm.hazard_ratio(people)
        deceleration = rcm.deceleration_ratio(near_speed_samples_mps, v_max_mps)
        smallest = rcm._smallest_person_distance(list(people) if people is not None else None)
    except (TypeError, ValueError, OverflowError):
        return None
    return {
        "effective_duration_s": duration_s,
        "effective_path_length_m": path_length_m,
        "r_haza": hazard.value,
        "r_haza_missing": hazard.reason,
        "r_dec": deceleration.value,
        "r_dec_missing": deceleration.reason,
        "min_person_distance_m": None if math.isnan(smallest) else float(smallest),
    }


@sa.event.listens_for(RobotSummary, "before_insert")
@sa.event.listens_for(RobotSummary, "before_update")
def _store_trial_figures(_mapper: object, _connection: object, summary: RobotSummary) -> None:
    # Every ORM write of a summary (the bus, attaching and replacing, demo data, bundle
    # imports) keeps its trial figures; an update recomputes them only when a source changed.
    state = sa.inspect(summary)
    if not state.pending and not any(
        getattr(state.attrs, name).history.added for name in TRIAL_FIGURE_SOURCES
    ):
        return
    figures = summary_trial_figures(
        **{name: getattr(summary, name) for name in TRIAL_FIGURE_SOURCES}
    )
    for name, value in _trial_figure_columns(figures).items():
        setattr(summary, name, value)


def _trial_figure_columns(figures: dict[str, Any] | None) -> dict[str, Any]:
    """``metrics_stored`` and the :data:`STORED_TRIAL_FIGURES` columns for these figures."""
    return {
        "metrics_stored": figures is not None,
        **{name: None if figures is None else figures[name] for name in STORED_TRIAL_FIGURES},
    }


def derived_summary_columns(values: dict[str, Any]) -> dict[str, Any]:
    """What the write hooks above derive, for a summary inserted without the ORM's unit of
    work (the bus's batch insert): the sample count and the trial figures, from ``values``,
    the row's other columns."""
    figures = summary_trial_figures(**{name: values[name] for name in TRIAL_FIGURE_SOURCES})
    return {
        "near_speed_sample_count": len(values["near_speed_samples_mps"]),
        **_trial_figure_columns(figures),
    }


#: The columns :func:`summary_trial_figures` fills.
STORED_TRIAL_FIGURES = (
    "effective_duration_s",
    "effective_path_length_m",
    "r_haza",
    "r_haza_missing",
    "r_dec",
    "r_dec_missing",
    "min_person_distance_m",
)


class RobotDeadLetter(SQLModel, table=True):
    """A message that failed validation, kept (size-capped) with the reason it was refused."""

    __tablename__ = "robot_dead_letters"

    id: int | None = Field(default=None, primary_key=True)
    key: str = Field(sa_type=sa.String(500))
    robot_id: str | None = Field(default=None, sa_type=sa.String(64), index=True)
    channel: str = Field(default="", sa_type=sa.String(16))
    reason: str = Field(sa_type=sa.Text)
    raw: bytes = Field(default=b"", sa_type=sa.LargeBinary)
    raw_size: int = Field(description="bytes received; raw keeps only the first ones")
    received_at: datetime = Field(default_factory=utcnow, sa_type=UTCDateTime, index=True)


# --------------------------------------------------------------------------------------------
# API models
# --------------------------------------------------------------------------------------------


class RobotPublic(BaseModel):
    robot_id: str
    online: bool
    last_seen_at: datetime | None = PydanticField(description="None: never heard from")
    last_channel: str | None
    current_trial: dict[str, Any] | None = PydanticField(
        description="the trial this robot is running now: trial_id, study, condition, scenario"
    )
    expected_by: list[str] = PydanticField(
        default_factory=list, description="slugs of the studies whose protocol names this robot"
    )


class RobotSummaryPublic(BaseModel):
    id: int
    message_id: str
    robot_id: str
    received_at: datetime
    status: SummaryStatus
    status_reason: str | None
    trial_id: int | None
    study: str | None
    reported_trial_id: int | None
    started_at: datetime
    ended_at: datetime
    duration_s: float
    path_length_m: float
    collisions: int
    v_max_mps: float
    people: list[dict[str, Any]]
    near_speed_samples: int = PydanticField(description="how many near-person speed samples")
    has_trajectory: bool
    computed: dict[str, Any] | None
    disagreements: list[dict[str, Any]]


class RobotDeadLetterPublic(BaseModel):
    id: int
    key: str
    robot_id: str | None
    channel: str
    reason: str
    raw_size: int
    stored_bytes: int
    preview: str = PydanticField(description="the first stored bytes as text (UTF-8, replaced)")
    received_at: datetime


class RobotDeadLetterDetail(RobotDeadLetterPublic):
    raw_base64: str = PydanticField(description="the stored bytes (size-capped), base64")


class SummaryAttach(BaseModel):
    model_config = ConfigDict(extra="forbid")

    trial_id: int = PydanticField(ge=1, le=MAX_ROW_ID)
    replace: bool = PydanticField(
        default=False, description="move the trial's current summary back to unassigned"
    )


class SummaryDiscard(BaseModel):
    model_config = ConfigDict(extra="forbid")

    reason: str = PydanticField(min_length=1, max_length=2000)


class MetricPublic(BaseModel):
    value: float | None
    reason: str | None = PydanticField(description="why there is no value; None when there is")


class MetricSummaryPublic(MetricPublic):
    """One metric of one condition as Table II gives it (trials first averaged per participant)."""

    sd: float | None = PydanticField(
        default=None, description="standard deviation between participants (n - 1)"
    )
    se: float | None = PydanticField(default=None, description="standard error, sd / sqrt(n)")
    n: int = PydanticField(description="participants with a value (Table II's n)")
    n_trials: int = PydanticField(default=0, description="trials that contributed a value")


class TrialMetricsPublic(BaseModel):
    trial_id: int
    study: str
    kind: str
    status: str
    condition: str | None
    condition_kind: str | None
    scenario: str
    summary_id: int | None
    figures_from: str | None = PydanticField(
        description="'trajectory' (recomputed by the server) or 'reported' (robot's figures)"
    )
    metrics: dict[str, MetricPublic]
    inputs: dict[str, float | int | None] = PydanticField(
        description="T_r_h, T_r, T_h, T_h_r (s), D_r_h, D_r (m), baseline_runs"
    )
    extras: dict[str, MetricPublic]


class ConditionMetricsPublic(BaseModel):
    condition: str
    condition_kind: str
    scenario: str | None = PydanticField(description="set when grouped by scenario too")
    n: int = PydanticField(description="completed condition trials in the group, after the filters")
    metrics: dict[str, MetricSummaryPublic]
