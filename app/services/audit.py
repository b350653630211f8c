"""Writing audit events, inside the caller's transaction; reading them back, filtered."""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Iterator
from dataclasses import dataclass
from datetime import UTC, date, datetime, time, timedelta
from typing import Any

import sqlalchemy as sa
from sqlalchemy.orm import Session as OrmSession
from sqlmodel import Session, SQLModel, col, select

from app.errors import InvalidInput
from app.models import AuditEvent, Study, User
from app.models.base import Page
from app.services.listing import select_page
from hcbench_wire.clock import utcnow

SYSTEM_ACTOR = "system"


def actor_label(user: User | None) -> str:
    return f"user:{user.username}" if user is not None else SYSTEM_ACTOR


def snapshot(row: SQLModel | None, *, exclude: set[str] | None = None) -> dict[str, Any] | None:
    """A JSON-safe copy of a row's fields for the before/after of an audit event."""
    if row is None:
        return None
    return row.model_dump(mode="json", exclude=(exclude or set()) | {"password_hash"})


def _event_fields(
    actor: User | str | None,
    action: str,
    entity_type: str,
    entity_id: object,
    study_id: int | None,
    before: dict[str, Any] | None,
    after: dict[str, Any] | None,
) -> dict[str, Any]:
    if isinstance(actor, User):
        actor_user_id, label = actor.id, actor_label(actor)
    else:
        actor_user_id, label = None, actor or SYSTEM_ACTOR
    return {
        "actor_user_id": actor_user_id,
        "actor": label,
        "action": action,
        "entity_type": entity_type,
        "entity_id": str(entity_id),
        "study_id": study_id,
        "before": before,
        "after": after,
    }


def record_event(
    session: Session,
    *,
    actor: User | str | None,
    action: str,
    entity_type: str,
    entity_id: object,
    study_id: int | None = None,
    before: dict[str, Any] | None = None,
    after: dict[str, Any] | None = None,
) -> AuditEvent:
    """Add an audit event to the session; it commits with the change it describes."""
    fields = _event_fields(actor, action, entity_type, entity_id, study_id, before, after)
    event = AuditEvent(**fields)
    session.add(event)
    return event


_AUDIT_TABLE: sa.Table = AuditEvent.__table__  # type: ignore[assignment]
_INSERT_EVENT = sa.insert(_AUDIT_TABLE)


def event_row(
    *,
    actor: User | str | None,
    action: str,
    entity_type: str,
    entity_id: object,
    study_id: int | None = None,
    before: dict[str, Any] | None = None,
    after: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """An audit event's row, timed now, for :func:`insert_events` to write later."""
    fields = _event_fields(actor, action, entity_type, entity_id, study_id, before, after)
    return {"at": utcnow(), **fields}


def insert_events(session: Session, rows: list[dict[str, Any]]) -> None:
    """Write these :func:`event_row` rows at once, in this order, in the caller's transaction
    (they commit with the change).

    The same rows as :func:`record_event`'s, written by one Core insert: no ORM object, no
    unit-of-work flush, and a hot path's events (a tablet submission's) in one statement.
    The rows are written where this is called, so call it once the rows they refer to are.
    """
    session.connection().execute(_INSERT_EVENT, rows)


def list_events(
    session: Session, *, study_id: int | None, after_id: int = 0, limit: int = 1000
) -> list[AuditEvent]:
    """Audit events oldest first, paged by id (``after_id``)."""
    query = select(AuditEvent).where(col(AuditEvent.id) > after_id)
    if study_id is not None:
        query = query.where(AuditEvent.study_id == study_id)
    return list(session.exec(query.order_by(col(AuditEvent.id)).limit(limit)))


@dataclass(frozen=True)
class AuditFilter:
    """Which audit events to read; every field left None matches all events."""

    study_id: int | None = None
    #: A part of the actor label ("alice" matches "user:alice"), any case; or the whole label.
    actor: str | None = None
    actor_exact: bool = False
    #: An action ("study.archive"), or a prefix ending in "." or "*" ("study." or "study.*").
    action: str | None = None
    #: From this instant (inclusive) to that one (exclusive), UTC.
    since: datetime | None = None
    until: datetime | None = None

    def clauses(self) -> list[sa.ColumnElement[bool]]:
        where: list[sa.ColumnElement[bool]] = []
        if self.study_id is not None:
            where.append(col(AuditEvent.study_id) == self.study_id)
        if self.actor:
            if self.actor_exact:
                where.append(col(AuditEvent.actor) == self.actor)
            else:
                where.append(col(AuditEvent.actor).icontains(self.actor, autoescape=True))
        if self.action:
            if self.action.endswith(("*", ".")):
                prefix = self.action.rstrip("*")
                where.append(col(AuditEvent.action).startswith(prefix, autoescape=True))
            else:
                where.append(col(AuditEvent.action) == self.action)
        if self.since is not None:
            where.append(col(AuditEvent.at) >= self.since)
        if self.until is not None:
            where.append(col(AuditEvent.at) < self.until)
        return where


def parse_time_bound(text: str | None, *, name: str, end: bool) -> datetime | None:
    """A filter's date ("2026-12-17") or UTC date and time ("2026-12-17T09:30") as an instant.

    A date alone covers its whole day: as ``from`` its start, as ``to`` the next day's start
    (the bound is exclusive), so from=to=one day reads that day.
    """
    if text is None or not text.strip():
        return None
    value = text.strip()
    try:
        if len(value) == 10:
            day = date.fromisoformat(value)
            start = datetime.combine(day, time(), tzinfo=UTC)
            return start + timedelta(days=1) if end else start
        moment = datetime.fromisoformat(value)
    except ValueError:
        raise InvalidInput(
            f"{name!r} must be a date such as 2026-12-17, or a UTC date and time such as "
            f"2026-12-17T09:30; got {value[:40]!r}."
        ) from None
    return moment.replace(tzinfo=UTC) if moment.tzinfo is None else moment.astimezone(UTC)


def page_events(
    session: Session, filters: AuditFilter, *, limit: int = 50, offset: int = 0
) -> Page[AuditEvent]:
    """One page of the matching events, newest first, and how many match in all."""
    return select_page(
        session,
        AuditEvent,
        where=filters.clauses(),
        order_by=[col(AuditEvent.id).desc()],
        limit=limit,
        offset=offset,
    )


def distinct_actions(session: Session) -> list[str]:
    """Every action the log holds, alphabetically (for a filter's choices)."""
    query = select(AuditEvent.action).distinct().order_by(col(AuditEvent.action))
    return list(session.exec(query))


def study_slugs(session: Session, study_ids: set[int]) -> dict[int, str]:
    if not study_ids:
        return {}
    query = select(Study.id, Study.slug).where(col(Study.id).in_(study_ids))
    return {study_id: slug for study_id, slug in session.exec(query) if study_id is not None}


CSV_COLUMNS = (
    "id",
    "at",
    "actor",
    "action",
    "entity_type",
    "entity_id",
    "study",
    "before",
    "after",
)
CSV_CHUNK_ROWS = 500


def _json_cell(value: dict[str, Any] | None) -> str:
    return "" if value is None else json.dumps(value, ensure_ascii=False, sort_keys=True)


def iter_events_csv(
    engine: sa.Engine, filters: AuditFilter, *, chunk_rows: int = CSV_CHUNK_ROWS
) -> Iterator[str]:
    """The matching events as CSV text in id order, read ``chunk_rows`` at a time.

    Each chunk is its own short read (keyset by id), so neither the rows nor a transaction
    are held while the client downloads.
    """
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\r\n")
    writer.writerow(CSV_COLUMNS)
    yield buffer.getvalue()
    last_id = 0
    where = filters.clauses()
    while True:
        query = (
            select(AuditEvent, Study.slug)
            .outerjoin(Study, col(Study.id) == col(AuditEvent.study_id))
            .where(col(AuditEvent.id) > last_id, *where)
            .order_by(col(AuditEvent.id))
            .limit(chunk_rows)
        )
        with Session(engine) as session:
            rows = list(session.exec(query))
        if not rows:
            return
        buffer.seek(0)
        buffer.truncate()
        for event, slug in rows:
            writer.writerow(
                (
                    event.id,
                    event.at.astimezone(UTC).isoformat(),
                    event.actor,
                    event.action,
                    event.entity_type,
                    event.entity_id,
                    slug or "",
                    _json_cell(event.before),
                    _json_cell(event.after),
                )
            )
        yield buffer.getvalue()
        last_id = rows[-1][0].id or last_id
        if len(rows) < chunk_rows:
            return


class AuditLogIsAppendOnly(RuntimeError):
    """Raised when code tries to change or delete an audit event."""


@sa.event.listens_for(OrmSession, "before_flush")
def _refuse_changes_to_audit_events(
    session: OrmSession, _context: object, _instances: object
) -> None:
    # The audit trail is evidence: the application may add to it, never rewrite it.
    touched = [obj for obj in (*session.dirty, *session.deleted) if isinstance(obj, AuditEvent)]
    if touched and any(session.is_modified(obj) or obj in session.deleted for obj in touched):
        raise AuditLogIsAppendOnly(
            "audit events are append-only; they cannot be changed or deleted"
        )
