"""Benchmarks: studies (this server's and imported ones) that compare the same methods (issue 18).

A benchmark names the conditions it compares (its labels, e.g. ``SNL``); each member study says
how its own condition codes map onto them (``condition_map``), and may declare itself a
replication of another member. The checks that keep a benchmark analysable live in
:mod:`app.services.benchmarks`.
"""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

import sqlalchemy as sa
from pydantic import AfterValidator, BaseModel, ConfigDict, Field as PydanticField
from sqlmodel import Field, SQLModel

from app.models.base import UTCDateTime
from app.models.types import Code, Name, Slug, refuse_nul
from hcbench_wire.clock import utcnow


class Benchmark(SQLModel, table=True):
    __tablename__ = "benchmarks"

    id: int | None = Field(default=None, primary_key=True)
    slug: str = Field(sa_type=sa.String(64), unique=True, index=True)
    name: str = Field(sa_type=sa.String(200))
    description: str = Field(default="", sa_type=sa.Text)
    # The benchmark's condition labels, in the order its tables list them.
    conditions: list[str] = Field(default_factory=list, sa_type=sa.JSON)
    created_at: datetime = Field(default_factory=utcnow, sa_type=UTCDateTime)
    created_by_id: int | None = Field(default=None, foreign_key="users.id", ondelete="SET NULL")


class BenchmarkStudy(SQLModel, table=True):
    """One member: a study, how its conditions map onto the benchmark's, what it replicates."""

    __tablename__ = "benchmark_studies"
    __table_args__ = (sa.UniqueConstraint("benchmark_id", "study_id"),)

    id: int | None = Field(default=None, primary_key=True)
    benchmark_id: int = Field(foreign_key="benchmarks.id", index=True, ondelete="CASCADE")
    study_id: int = Field(foreign_key="studies.id", index=True, ondelete="CASCADE")
    # The study's condition code -> the benchmark's label (None: left out of the benchmark).
    # Codes not named here are taken as they are.
    condition_map: dict[str, str | None] = Field(default_factory=dict, sa_type=sa.JSON)
    replication_of_study_id: int | None = Field(
        default=None, foreign_key="studies.id", ondelete="SET NULL"
    )
    added_at: datetime = Field(default_factory=utcnow, sa_type=UTCDateTime)


class BenchmarkCreate(BaseModel):
    """A new benchmark and the conditions (methods) it compares."""

    model_config = ConfigDict(extra="forbid")

    slug: Slug = PydanticField(examples=["carton-methods"])
    name: Name = PydanticField(examples=["Carton task: social navigation methods"])
    description: Annotated[str, AfterValidator(refuse_nul)] = PydanticField(
        default="", max_length=20000
    )
    conditions: list[Code] = PydanticField(
        min_length=2,
        max_length=50,
        examples=[["SNL", "TDP", "CADRL", "MB", "HH"]],
        description="the benchmark's condition labels; member studies map their codes onto them",
    )


class BenchmarkStudyAdd(BaseModel):
    """A study to add to a benchmark."""

    model_config = ConfigDict(extra="forbid")

    study: Slug = PydanticField(examples=["carton-2026"])
    condition_map: dict[Code, Code | None] = PydanticField(
        default_factory=dict,
        max_length=50,
        examples=[{"SOCIAL": "SNL", "PILOT": None}],
        description="the study's condition code -> the benchmark's label (null: leave that "
        "condition out); codes equal to a benchmark label need no entry",
    )
    replication_of: Slug | None = PydanticField(
        default=None, description="slug of the member study this one replicates"
    )


class BenchmarkMemberPublic(BaseModel):
    study: str
    name: str
    protocol_sha256: str
    instruments: list[str] = PydanticField(description="the protocol's questionnaires, id/version")
    conditions: list[str] = PydanticField(description="the study's own condition codes")
    condition_map: dict[str, str | None] = PydanticField(
        description="every condition code of the study -> its benchmark label (null: left out)"
    )
    replication_of: str | None
    added_at: datetime


class BenchmarkPublic(BaseModel):
    slug: str
    name: str
    description: str
    conditions: list[str]
    instruments: list[str] = PydanticField(
        description="the questionnaires every member uses (empty while there is no member)"
    )
    created_at: datetime
    created_by: str | None
    members: list[BenchmarkMemberPublic]


class DependenceModelRow(SQLModel, table=True):
    """A fitted dependence function of a benchmark (robot metrics -> one measure), versioned.

    ``version`` counts up per benchmark, measure and name; ``artefact`` is
    :meth:`analysis.dependence.DependenceModel.to_json`, kept as text so the download is the
    exact bytes whose ``training_sha256`` was recorded.
    """

    __tablename__ = "dependence_models"
    __table_args__ = (sa.UniqueConstraint("benchmark_id", "measure", "name", "version"),)

    id: int | None = Field(default=None, primary_key=True)
    benchmark_id: int = Field(foreign_key="benchmarks.id", index=True, ondelete="CASCADE")
    name: str = Field(sa_type=sa.String(200))
    version: int
    measure: str = Field(sa_type=sa.String(64))
    created_at: datetime = Field(default_factory=utcnow, sa_type=UTCDateTime)
    created_by_id: int | None = Field(default=None, foreign_key="users.id", ondelete="SET NULL")
    artefact: str = Field(sa_type=sa.Text)
    training_sha256: str = Field(sa_type=sa.String(64))
    # Out-of-sample R^2 and RMSE per model and scheme (the artefact has the calibration too).
    skill: dict[str, Any] = Field(default_factory=dict, sa_type=sa.JSON)


class DependenceModelFit(BaseModel):
    """Fit one dependence model per measure from the benchmark's measured member studies."""

    model_config = ConfigDict(extra="forbid")

    name: Name = PydanticField(default="rosas-from-metrics", examples=["rosas-from-metrics"])
    measures: list[Code] | None = PydanticField(
        default=None,
        max_length=20,
        examples=[["warmth_norm"]],
        description="factors on the 0..1 scale (default: every RoSAS factor of the members)",
    )
    metrics: list[Code] | None = PydanticField(
        default=None,
        max_length=6,
        examples=[["R_extra_r", "R_dist"]],
        description="robot metrics (default: those a simulation run has, every metric but "
        "R_extra_h)",
    )
    cross_validation: list[Literal["leave_one_participant_out", "leave_one_study_out"]] = (
        PydanticField(
            default_factory=lambda: ["leave_one_participant_out", "leave_one_study_out"],
            min_length=1,
            max_length=2,
            description="the skill's schemes (leave-one-participant-out refits once per "
            "participant: the slow part)",
        )
    )


class DependenceModelPublic(BaseModel):
    id: int
    benchmark: str
    name: str
    version: int
    measure: str
    created_at: datetime
    created_by: str | None
    training_sha256: str
    skill: dict[str, Any]
    label: str = PydanticField(description="how its predictions are labelled")
