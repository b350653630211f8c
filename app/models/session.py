"""A participant's visit (a study session) and the trials it is made of."""

from __future__ import annotations

from datetime import datetime
from enum import StrEnum
from typing import Literal

import sqlalchemy as sa
from pydantic import BaseModel, ConfigDict, Field as PydanticField, field_validator
from sqlmodel import Field, SQLModel

from app.models.base import UTCDateTime
from app.models.questionnaire import TabletStatus
from app.models.types import CODE_PATTERN
from hcbench_wire.clock import utcnow


class SessionStatus(StrEnum):
    planned = "planned"
    in_progress = "in_progress"
    completed = "completed"
    aborted = "aborted"


class TrialKind(StrEnum):
    human_baseline = "human_baseline"
    condition = "condition"
    robot_baseline = "robot_baseline"


class TrialStatus(StrEnum):
    planned = "planned"
    running = "running"
    completed = "completed"
    aborted = "aborted"


class BlockStatus(StrEnum):
    planned = "planned"
    running = "running"
    awaiting_questionnaire = "awaiting_questionnaire"
    completed = "completed"


class MarkerKind(StrEnum):
    collision = "collision"
    intervention = "intervention"
    note = "note"


class StudySession(SQLModel, table=True):
    __tablename__ = "study_sessions"

    id: int | None = Field(default=None, primary_key=True)
    study_id: int = Field(foreign_key="studies.id", index=True, ondelete="CASCADE")
    participant_id: int = Field(foreign_key="participants.id", index=True, ondelete="CASCADE")
    status: str = Field(default=SessionStatus.planned, sa_type=sa.String(16))
    created_at: datetime = Field(default_factory=utcnow, sa_type=UTCDateTime)
    started_at: datetime | None = Field(default=None, sa_type=UTCDateTime)
    ended_at: datetime | None = Field(default=None, sa_type=UTCDateTime)
    notes: str = Field(default="", sa_type=sa.Text)


class SessionBlock(SQLModel, table=True):
    """One condition block of a visit: its trials, then its questionnaire."""

    __tablename__ = "session_blocks"
    __table_args__ = (sa.UniqueConstraint("session_id", "block_index"),)

    id: int | None = Field(default=None, primary_key=True)
    session_id: int = Field(foreign_key="study_sessions.id", index=True, ondelete="CASCADE")
    condition_id: int = Field(foreign_key="conditions.id", index=True)
    block_index: int = Field(description="0-based position of the condition in the sequence")
    status: str = Field(default=BlockStatus.planned, sa_type=sa.String(32))
    started_at: datetime | None = Field(default=None, sa_type=UTCDateTime)
    trials_done_at: datetime | None = Field(default=None, sa_type=UTCDateTime)
    completed_at: datetime | None = Field(default=None, sa_type=UTCDateTime)
    # Why the experimenter let the next block start without this block's questionnaire.
    override_reason: str | None = Field(default=None, sa_type=sa.Text)


_IS_RUNNING = sa.text("status = 'running'")


class Trial(SQLModel, table=True):
    __tablename__ = "trials"
    # The database itself refuses a second running trial in a visit, or for one robot,
    # whatever two browser tabs do at the same moment.
    __table_args__ = (
        sa.Index(
            "uq_trials_one_running_per_session",
            "session_id",
            unique=True,
            sqlite_where=_IS_RUNNING,
            postgresql_where=_IS_RUNNING,
        ),
        sa.Index(
            "uq_trials_one_running_per_robot",
            "robot_id",
            unique=True,
            sqlite_where=_IS_RUNNING,
            postgresql_where=_IS_RUNNING,
        ),
    )

    id: int | None = Field(default=None, primary_key=True)
    study_id: int = Field(foreign_key="studies.id", index=True, ondelete="CASCADE")
    # Robot-alone baselines belong to the study, not to a participant's visit.
    session_id: int | None = Field(
        default=None, foreign_key="study_sessions.id", index=True, ondelete="CASCADE"
    )
    condition_id: int | None = Field(default=None, foreign_key="conditions.id", index=True)
    block_id: int | None = Field(
        default=None, foreign_key="session_blocks.id", index=True, ondelete="CASCADE"
    )
    kind: str = Field(sa_type=sa.String(16))
    scenario: str = Field(sa_type=sa.String(32))
    block_index: int | None = None
    position: int = 0
    # Which robot runs it (robot conditions and robot baselines); None for human-only trials.
    robot_id: str | None = Field(default=None, sa_type=sa.String(64), index=True)
    status: str = Field(default=TrialStatus.planned, sa_type=sa.String(16))
    started_at: datetime | None = Field(default=None, sa_type=UTCDateTime)
    ended_at: datetime | None = Field(default=None, sa_type=UTCDateTime)
    abort_reason: str | None = Field(default=None, sa_type=sa.Text)
    repeat_of_id: int | None = Field(default=None, foreign_key="trials.id")
    # The participant's task time T^h_r (or T^h for a human baseline), from Start/Stop.
    human_time_s: float | None = None
    # Robot baselines can be marked invalid (e.g. localisation lost); only valid ones count.
    valid: bool = True
    invalid_reason: str | None = Field(default=None, sa_type=sa.Text)
    notes: str = Field(default="", sa_type=sa.Text)


class TrialMarker(SQLModel, table=True):
    """Something the experimenter noted during a trial: a collision, an intervention, a note."""

    __tablename__ = "trial_markers"

    id: int | None = Field(default=None, primary_key=True)
    trial_id: int = Field(foreign_key="trials.id", index=True, ondelete="CASCADE")
    kind: str = Field(sa_type=sa.String(16))
    at: datetime = Field(default_factory=utcnow, sa_type=UTCDateTime)
    note: str = Field(default="", sa_type=sa.Text)
    created_by_id: int | None = Field(default=None, foreign_key="users.id", ondelete="SET NULL")


class Reason(BaseModel):
    model_config = ConfigDict(extra="forbid")

    reason: str = PydanticField(min_length=1, max_length=2000)


class MarkerCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")

    kind: MarkerKind
    note: str = PydanticField(default="", max_length=2000)


class TrialUpdate(BaseModel):
    model_config = ConfigDict(extra="forbid")

    notes: str | None = PydanticField(default=None, max_length=5000)
    valid: bool | None = PydanticField(default=None, description="robot baselines only")
    invalid_reason: str | None = PydanticField(default=None, max_length=2000)


class HumanTimeCorrection(BaseModel):
    """The participant's task time of a finished trial, entered by hand (e.g. a stopwatch)."""

    model_config = ConfigDict(extra="forbid")

    # At most a day: a value in milliseconds typed into a seconds field should not pass.
    human_time_s: float = PydanticField(
        gt=0, le=86400, allow_inf_nan=False, description="seconds", examples=[41.3]
    )
    reason: str = PydanticField(
        min_length=1, max_length=2000, examples=["stopwatch: Stop pressed late"]
    )

    @field_validator("reason")
    @classmethod
    def _reason_says_something(cls, reason: str) -> str:
        if not reason.strip():
            raise ValueError("say why the time is entered or corrected (it is kept in the audit)")
        return reason.strip()


class SessionNotes(BaseModel):
    model_config = ConfigDict(extra="forbid")

    notes: str = PydanticField(max_length=20000)


class RobotBaselineCreate(BaseModel):
    model_config = ConfigDict(extra="forbid")

    condition: str = PydanticField(
        examples=["SNL"],
        description="a condition code of the study's protocol",
        json_schema_extra={"pattern": CODE_PATTERN},
    )
    scenario: str = PydanticField(
        examples=["coinciding"],
        description="a scenario code of the study's protocol (GET /api/studies/{slug}: scenarios)",
        json_schema_extra={"pattern": CODE_PATTERN},
    )


class SimulationRunsCreate(RobotBaselineCreate):
    """Runs of a simulation study (issue 18) for a simulator to start, run and stop."""

    count: int = PydanticField(default=1, ge=1, le=1000, description="how many runs to plan")


class SimulationRunsPlanned(BaseModel):
    trial_ids: list[int] = PydanticField(description="the planned runs, in run order")
    robot_id: str | None = PydanticField(description="the robot that runs them (the protocol's)")


class MarkerPublic(BaseModel):
    id: int
    kind: MarkerKind
    at: datetime
    note: str


class ConditionRef(BaseModel):
    code: str
    label: str
    kind: str


class TrialPublic(BaseModel):
    id: int
    position: int
    kind: TrialKind
    scenario: str
    condition: ConditionRef | None
    block_index: int | None
    status: TrialStatus
    robot_id: str | None
    started_at: datetime | None
    ended_at: datetime | None
    human_time_s: float | None
    human_time_corrected: bool = PydanticField(
        default=False, description="human_time_s was entered by hand (audited), not Start-Stop"
    )
    abort_reason: str | None
    repeat_of_id: int | None
    valid: bool
    invalid_reason: str | None
    notes: str
    markers: list[MarkerPublic]


class TimeCorrectionPublic(BaseModel):
    """One hand-entered change of a trial's task time, as its audit event keeps it."""

    trial_id: int
    corrected_at: datetime
    corrected_by: str = PydanticField(description='username, or "system"')
    before_s: float | None = PydanticField(description="the task time before (seconds)")
    after_s: float | None = PydanticField(description="the task time after (seconds)")
    reason: str


class TrialTaskTime(BaseModel):
    """A trial's task time now, and the value first recorded if it was corrected since."""

    trial: TrialPublic
    original_time_s: float | None = PydanticField(
        description="the first recorded value (the first correction's before); null if never "
        "corrected or nothing was recorded before the first correction"
    )


class BlockTaskTimes(BaseModel):
    """The task times T^h_r of one block's trials with their correction history."""

    block_id: int
    block_index: int
    trials: list[TrialTaskTime]
    corrections: list[TimeCorrectionPublic] = PydanticField(description="oldest first")


class BlockPublic(BaseModel):
    id: int
    block_index: int
    condition: ConditionRef
    status: BlockStatus
    started_at: datetime | None
    trials_done_at: datetime | None
    completed_at: datetime | None
    override_reason: str | None
    questionnaire: str = PydanticField(
        description="not_due | due | submitted | overridden | none (the study gives none)"
    )
    trials: list[TrialPublic]


class NextAction(BaseModel):
    kind: Literal[
        "start_session", "start_trial", "stop_trial", "await_questionnaire", "done", "aborted"
    ]
    label: str
    trial_id: int | None = None
    block_id: int | None = None


class SessionState(BaseModel):
    id: int
    study: str
    status: SessionStatus
    participant: str
    sequence: list[str]
    sequence_row: int | None
    created_at: datetime
    started_at: datetime | None
    ended_at: datetime | None
    notes: str
    protocol_sha256: str | None
    baselines: list[TrialPublic]
    blocks: list[BlockPublic]
    next_action: NextAction
    server_time: datetime = PydanticField(description="the server's clock, for trial timers")
    tablet: TabletStatus | None = None
