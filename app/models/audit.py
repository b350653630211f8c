"""Audit events: who changed what, when, with the state before and after."""

from __future__ import annotations

from datetime import datetime
from typing import Any

import sqlalchemy as sa
from pydantic import BaseModel
from sqlmodel import Field, SQLModel

from app.models.base import UTCDateTime
from hcbench_wire.clock import utcnow


class AuditEvent(SQLModel, table=True):
    __tablename__ = "audit_events"

    id: int | None = Field(default=None, primary_key=True)
    at: datetime = Field(default_factory=utcnow, sa_type=UTCDateTime, index=True)
    actor_user_id: int | None = Field(default=None, foreign_key="users.id", ondelete="SET NULL")
    # A readable label that survives the account: "user:alice", "tablet:17", "system".
    actor: str = Field(sa_type=sa.String(100))
    action: str = Field(sa_type=sa.String(64), index=True)
    entity_type: str = Field(sa_type=sa.String(32))
    entity_id: str = Field(sa_type=sa.String(64))
    study_id: int | None = Field(
        default=None, foreign_key="studies.id", index=True, ondelete="SET NULL"
    )
    before: dict[str, Any] | None = Field(default=None, sa_type=sa.JSON)
    after: dict[str, Any] | None = Field(default=None, sa_type=sa.JSON)


class AuditEventPublic(BaseModel):
    id: int
    at: datetime
    actor: str
    action: str
    entity_type: str
    entity_id: str
    study_id: int | None
    before: dict[str, Any] | None
    after: dict[str, Any] | None
