"""Participants: pseudonymous codes, never names."""

from __future__ import annotations

from datetime import datetime
from enum import StrEnum

import sqlalchemy as sa
from pydantic import BaseModel, ConfigDict, Field as PydanticField, model_validator
from sqlmodel import Field, SQLModel

from app.models.base import UTCDateTime
from hcbench_wire.clock import utcnow


class ParticipantStatus(StrEnum):
    enrolled = "enrolled"
    in_session = "in_session"
    completed = "completed"
    withdrawn = "withdrawn"


class Gender(StrEnum):
    woman = "woman"
    man = "man"
    non_binary = "non_binary"
    self_described = "self_described"
    prefer_not_to_say = "prefer_not_to_say"


class Participant(SQLModel, table=True):
    __tablename__ = "participants"
    __table_args__ = (sa.UniqueConstraint("study_id", "code"),)

    id: int | None = Field(default=None, primary_key=True)
    study_id: int = Field(foreign_key="studies.id", index=True, ondelete="CASCADE")
    code: str = Field(sa_type=sa.String(16))
    status: str = Field(default=ParticipantStatus.enrolled, sa_type=sa.String(16))
    enrolled_at: datetime = Field(default_factory=utcnow, sa_type=UTCDateTime)
    # Row of the study's sequence plan and the condition order it gives, frozen at enrolment.
    sequence_row: int | None = None
    sequence: list[str] = Field(default_factory=list, sa_type=sa.JSON)
    age: int | None = None
    gender: str | None = Field(default=None, sa_type=sa.String(32))
    gender_self_description: str | None = Field(default=None, sa_type=sa.String(100))
    robot_experience: int | None = Field(default=None, description="1 (none) to 5 (daily)")
    notes: str = Field(default="", sa_type=sa.Text)
    consent_at: datetime | None = Field(default=None, sa_type=UTCDateTime)
    consent_version: str | None = Field(default=None, sa_type=sa.String(64))
    withdrawn_at: datetime | None = Field(default=None, sa_type=UTCDateTime)
    withdrawal_reason: str | None = Field(default=None, sa_type=sa.Text)
    # Invented by analysis.synthetic (the demo study); never a measurement of anyone.
    synthetic: bool = Field(default=False, sa_column_kwargs={"server_default": sa.false()})


class Demographics(BaseModel):
    """What a participant tells about themselves; every field optional."""

    model_config = ConfigDict(extra="forbid")

    age: int | None = PydanticField(default=None, ge=16, le=120)
    gender: Gender | None = None
    gender_self_description: str | None = PydanticField(default=None, max_length=100)
    robot_experience: int | None = PydanticField(
        default=None,
        ge=1,
        le=5,
        description="1 = never ... 5 = daily",
    )
    notes: str = PydanticField(default="", max_length=5000)

    @model_validator(mode="after")
    def _self_description_only_when_self_described(self) -> Demographics:
        if (
            self.gender == Gender.self_described
            and not (self.gender_self_description or "").strip()
        ):
            raise ValueError("gender 'self_described' needs gender_self_description")
        if self.gender != Gender.self_described and self.gender_self_description:
            raise ValueError("gender_self_description is only kept with gender 'self_described'")
        return self


class ParticipantCreate(Demographics):
    consent_given: bool = PydanticField(
        description="the participant signed the consent form (required to enrol)",
        # The schema states the rule; the service refuses false with its own message.
        json_schema_extra={"const": True},
    )
    consent_version: str | None = PydanticField(
        default=None, max_length=64, description="default: the protocol's consent_version"
    )


class ParticipantUpdate(BaseModel):
    model_config = ConfigDict(extra="forbid")

    age: int | None = PydanticField(default=None, ge=16, le=120)
    gender: Gender | None = None
    gender_self_description: str | None = PydanticField(default=None, max_length=100)
    robot_experience: int | None = PydanticField(default=None, ge=1, le=5)
    notes: str | None = PydanticField(default=None, max_length=5000)


class Withdrawal(BaseModel):
    model_config = ConfigDict(extra="forbid")

    reason: str = PydanticField(min_length=1, max_length=2000)


class ParticipantPublic(BaseModel):
    code: str
    status: ParticipantStatus
    enrolled_at: datetime
    sequence_row: int | None
    sequence: list[str]
    age: int | None
    gender: str | None
    gender_self_description: str | None
    robot_experience: int | None
    notes: str
    consent_at: datetime | None
    consent_version: str | None
    withdrawn_at: datetime | None
    withdrawal_reason: str | None
    session_id: int | None = None
