"""Studies and their conditions (the navigation methods compared)."""

from __future__ import annotations

from datetime import datetime
from enum import StrEnum
from typing import Any, Literal

import sqlalchemy as sa
from pydantic import BaseModel, ConfigDict, Field as PydanticField
from sqlmodel import Field, SQLModel

from app.models.base import UTCDateTime
from app.models.types import Code, Name, Slug
from hcbench_wire.clock import utcnow


class ConditionKind(StrEnum):
    robot = "robot"
    human = "human"


class Study(SQLModel, table=True):
    __tablename__ = "studies"

    id: int | None = Field(default=None, primary_key=True)
    slug: str = Field(sa_type=sa.String(64), unique=True, index=True)
    name: str = Field(sa_type=sa.String(200))
    description: str = Field(default="", sa_type=sa.Text)
    target_participants: int = 20
    created_at: datetime = Field(default_factory=utcnow, sa_type=UTCDateTime)
    created_by_id: int | None = Field(default=None, foreign_key="users.id", ondelete="SET NULL")
    # The protocol document (see app/protocol.py): conditions, scenarios, parameters, design.
    protocol: dict[str, Any] = Field(default_factory=dict, sa_type=sa.JSON)
    # Set when the first participant's session starts; from then on the protocol is immutable.
    frozen_at: datetime | None = Field(default=None, sa_type=UTCDateTime)
    protocol_hash: str | None = Field(default=None, sa_type=sa.String(64))
    version: int = 1
    previous_version_id: int | None = Field(
        default=None, foreign_key="studies.id", ondelete="SET NULL"
    )
    # Set while the study is archived: read-only and hidden from the default list.
    archived_at: datetime | None = Field(default=None, sa_type=UTCDateTime)
    # "participants" (a study with visits) or "simulation" (robot runs only: condition trials
    # without a visit, fed like any robot trial; predicted from, never pooled as measured).
    kind: str = Field(
        default="participants",
        sa_type=sa.String(16),
        sa_column_kwargs={"server_default": "participants"},
    )


class Condition(SQLModel, table=True):
    __tablename__ = "conditions"
    __table_args__ = (sa.UniqueConstraint("study_id", "code"),)

    id: int | None = Field(default=None, primary_key=True)
    study_id: int = Field(foreign_key="studies.id", index=True, ondelete="CASCADE")
    code: str = Field(sa_type=sa.String(16))
    label: str = Field(sa_type=sa.String(200))
    description: str = Field(default="", sa_type=sa.Text)
    kind: str = Field(sa_type=sa.String(16))
    position: int = Field(default=0, description="order in which the study lists its conditions")


class ConditionIn(BaseModel):
    model_config = ConfigDict(extra="forbid")

    code: Code = PydanticField(examples=["SNL"])
    label: str = PydanticField(min_length=1, max_length=200, examples=["Social Navigation Layers"])
    description: str = PydanticField(default="", max_length=5000)
    kind: ConditionKind = ConditionKind.robot


class StudyCreate(BaseModel):
    """A new study: from a built-in template (default ``carton-task``) or a whole protocol.

    ``name``, ``description``, ``target_participants`` and ``conditions``, when given,
    override the template's (or the protocol's) values.
    """

    model_config = ConfigDict(extra="forbid")

    slug: Slug = PydanticField(examples=["carton-2026"])
    name: Name | None = None
    description: str | None = PydanticField(default=None, max_length=20000)
    target_participants: int | None = PydanticField(default=None, ge=1, le=100000)
    template: str | None = PydanticField(default=None, examples=["carton-task"])
    protocol: dict[str, Any] | None = PydanticField(
        default=None, description="a whole protocol document (see GET /api/protocol-templates)"
    )
    conditions: list[ConditionIn] | None = PydanticField(default=None, max_length=50)
    kind: Literal["participants", "simulation"] = PydanticField(
        default="participants",
        description="simulation: robot runs only, no participants (docs/benchmark.md)",
    )


class StudyVersionCreate(BaseModel):
    """A new version of a (frozen) study, optionally with a changed protocol."""

    model_config = ConfigDict(extra="forbid")

    slug: Slug | None = PydanticField(default=None, description="default: <slug>-v<version>")
    protocol: dict[str, Any] | None = None


class ConditionPublic(BaseModel):
    code: str
    label: str
    description: str
    kind: ConditionKind


class StudyPublic(BaseModel):
    id: int
    slug: str
    name: str
    description: str
    target_participants: int
    created_at: datetime
    version: int
    frozen: bool
    frozen_at: datetime | None
    protocol_hash: str | None
    previous_version: str | None
    conditions: list[ConditionPublic]
    scenarios: list[str]
    participants_enrolled: int
    sessions_completed: int
    archived_at: datetime | None = PydanticField(
        default=None, description="set while archived: read-only, hidden from the default list"
    )
    kind: Literal["participants", "simulation"] = PydanticField(
        default="participants",
        description="participants (visits) or simulation (robot runs only, no participants)",
    )
