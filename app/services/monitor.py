"""The sessions monitor: every visit of a study on one row, as oTree's session monitor shows.

Per visit: the participant, the current block and trial, the robot's and the tablet's state,
the time spent in the current block and the newest event. Everything is read in a fixed
number of set-based queries whatever the number of visits (tests/app/services/test_monitor.py
counts them), so the page can re-fetch it after every live event of a busy study.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from datetime import datetime, timedelta
from typing import Any, Literal, NamedTuple

import sqlalchemy as sa
from pydantic import BaseModel, Field, TypeAdapter
from sqlmodel import Session, col, func, select

from app.instruments import load_instrument
from app.models import (
    AuditEvent,
    BlockStatus,
    Condition,
    Participant,
    QuestionnaireDraft,
    Response,
    Robot,
    SessionBlock,
    SessionStatus,
    Study,
    StudySession,
    Trial,
    TrialKind,
    TrialStatus,
)
from app.models.questionnaire import TabletDevice
from app.services.protocols import study_protocol
from app.services.robots import DISCONNECTED
from app.services.studies import conditions_by_id

__all__ = [
    "MonitorBlock",
    "MonitorEvent",
    "MonitorRobot",
    "MonitorRow",
    "MonitorTablet",
    "MonitorTrial",
    "monitor_rows",
    "study_monitor",
]

ENDED_VISIT_STATES = (SessionStatus.completed, SessionStatus.aborted)
OPEN_BLOCK_STATES = (BlockStatus.running, BlockStatus.awaiting_questionnaire)
# Audit entities that belong to one visit; their newest event is the visit's last event.
VISIT_ENTITIES = ("session", "block", "trial", "response")


class MonitorBlock(BaseModel):
    index: int = Field(description="0-based position in the participant's sequence")
    number: int = Field(description="index + 1, as the console and the tablet count")
    condition: str
    condition_label: str
    status: BlockStatus
    started_at: datetime | None
    blocks_total: int


class MonitorTrial(BaseModel):
    id: int
    position: int = Field(description="0-based position in the visit's plan")
    kind: TrialKind
    scenario: str
    condition: str | None
    status: TrialStatus
    started_at: datetime | None
    trials_done: int = Field(description="trials of the visit completed or aborted")
    trials_total: int


class MonitorRobot(BaseModel):
    robot_id: str
    state: Literal["running", "online", "offline"] = Field(
        description="running: a trial of this visit is running on it; else online or offline"
    )
    online: bool
    last_seen_at: datetime | None = Field(description="None: never heard from")


class MonitorTablet(BaseModel):
    paired: bool
    devices: int = Field(description="tablets paired to this visit now")
    screen: Literal["none", "waiting", "questionnaire", "done"]
    showing: str = Field(description="what the tablet shows, as far as the server knows")
    answered: int | None = Field(description="answers of the due questionnaire so far")
    total: int | None
    held: int = Field(description="answers a tablet keeps and has not delivered")
    last_seen_at: datetime | None


class MonitorEvent(BaseModel):
    action: str = Field(examples=["trial.start"])
    at: datetime
    actor: str | None
    source: Literal["audit", "tablet_draft"] = Field(
        description="audit: the audit log (visit, its blocks, trials and responses); "
        "tablet_draft: an answer saved on the tablet, which writes no audit event"
    )


class MonitorRow(BaseModel):
    session_id: int
    participant: str
    status: SessionStatus
    created_at: datetime
    started_at: datetime | None
    ended_at: datetime | None
    block: MonitorBlock | None = Field(description="None: baselines, not started, or done")
    trial: MonitorTrial | None = Field(description="running, else the next planned one")
    robot: MonitorRobot | None = Field(description="None: no trial of the visit uses a robot")
    tablet: MonitorTablet
    time_in_block_s: float | None = Field(
        description="seconds since the current block started; None when no block is under way"
    )
    last_event: MonitorEvent | None


DONE_TRIAL_STATES = (TrialStatus.completed, TrialStatus.aborted)
_ROWS: TypeAdapter[list[MonitorRow]] = TypeAdapter(list[MonitorRow])


@dataclass
class _Trials:
    """What the monitor shows of a visit's trials (:func:`_note_trials`)."""

    total: int = 0  # total and done: read for visits under way only (ended ones show no trial)
    done: int = 0
    running: sa.Row[Any] | None = None
    upcoming: sa.Row[Any] | None = None  # the next planned one; of visits under way only
    robot_id: str | None = None  # the first robot the plan names


@dataclass
class _Visit:
    # Plain rows of the columns used (attribute access as on the models), not ORM objects:
    # building ~60,000 ORM objects and their identity map was most of the monitor's time at
    # 2,000 visits.
    visit: sa.Row[Any]
    # Of a visit under way, all its blocks; of an ended one, only those still open (the
    # only ones it shows): its row has the number of them (``blocks_total``).
    blocks: list[sa.Row[Any]] = field(default_factory=list)
    trials: _Trials = field(default_factory=_Trials)
    devices: list[sa.Row[Any]] = field(default_factory=list)
    drafts: list[sa.Row[Any]] = field(default_factory=list)
    # (block id, instrument key), of blocks awaiting their questionnaire (the only ones asked)
    answered: set[tuple[int, str]] = field(default_factory=set)
    held: set[tuple[str, str]] = field(default_factory=set)  # (kind, client id)
    last_event: dict[str, Any] | None = None  # a MonitorEvent's fields


def study_monitor(
    session: Session, study: Study, *, now: datetime, offline_after_s: float
) -> list[MonitorRow]:
    """One row per visit of the study, in the order the visits were planned."""
    rows = monitor_rows(session, study, now=now, offline_after_s=offline_after_s)
    return _ROWS.validate_python(rows)


def monitor_rows(
    session: Session, study: Study, *, now: datetime, offline_after_s: float
) -> list[dict[str, Any]]:
    """The rows of :func:`study_monitor` as plain dicts, not validated: the API's encoding.

    Each has :class:`MonitorRow`'s fields in its order (nested models as dicts too), with the
    values the model keeps, so ``pydantic_core.to_json`` of them is byte for byte the models'
    JSON (tests/app/services/test_monitor.py compares them): building and validating the
    ~10,000 models of 2,000 visits was a third of the monitor's time.
    """
    visits = _load_visits(session, study)
    if not visits:
        return []
    conditions = conditions_by_id(session, study)
    robots = _robots(session, visits.values())
    cutoff = now - timedelta(seconds=offline_after_s)
    online = {
        robot_id: robot.last_seen_at >= cutoff and robot.last_channel != DISCONNECTED
        for robot_id, robot in robots.items()
    }
    keys = [load_instrument(use.id, use.version).key for use in study_protocol(study).instruments]
    shown = {visit_id: _shown(entry) for visit_id, entry in visits.items()}
    # When a trial or block started is read for the one of each visit shown, not for all of
    # them: 34,000 timestamps at 2,000 visits, each converted to an aware datetime.
    trial_started = _started_at(session, Trial, [s.trial.id for s in shown.values() if s.trial])
    block_started = _started_at(
        session, SessionBlock, [s.block.id for s in shown.values() if s.block]
    )
    return [
        _row(
            entry,
            shown[visit_id],
            conditions,
            robots,
            online,
            keys,
            trial_started=trial_started,
            block_started=block_started,
            now=now,
        )
        for visit_id, entry in visits.items()
    ]


# --- loading, a few queries for all visits -------------------------------------------------


def _load_visits(session: Session, study: Study) -> dict[int, _Visit]:
    """The visits and what their rows show, read in a fixed number of set-based queries.

    Most visits of a large study have ended and show no trial and no block but a still open
    one: what only a visit under way shows (its trials' counts, its next trial, all its
    blocks, the answers of a due questionnaire) is read for those only. Each of the 24,000
    trials, 10,000 blocks and 10,000 responses of 2,000 ended visits read was a third of the
    monitor's time.
    """
    # Plain Core statements on the session's connection: through ``session.exec`` even a
    # select of columns goes through the ORM's loading, half of this function's time.
    session.flush()
    visit_id = col(StudySession.id)
    # Counted and looked up per visit by its index, not by sorting all its blocks or trials.
    blocks_total = (
        sa.select(sa.func.count()).where(col(SessionBlock.session_id) == visit_id)
    ).scalar_subquery()
    first_robot = (
        sa.select(col(Trial.robot_id))
        .where(
            col(Trial.session_id) == visit_id,
            col(Trial.robot_id).is_not(None),
            col(Trial.robot_id) != "",
        )
        .order_by(col(Trial.position), col(Trial.id))
        .limit(1)
    ).scalar_subquery()
    rows = _rows(
        session,
        sa.select(
            visit_id,
            col(StudySession.status),
            col(StudySession.created_at),
            col(StudySession.started_at),
            col(StudySession.ended_at),
            col(Participant.code),
            blocks_total.label("blocks_total"),
            first_robot.label("first_robot"),
        )
        .join(Participant, col(Participant.id) == col(StudySession.participant_id))
        .where(StudySession.study_id == study.id)
        .order_by(col(StudySession.created_at), visit_id),
    )
    visits = {visit.id: _Visit(visit) for visit in rows}
    if not visits:
        return visits
    for entry in visits.values():
        entry.trials.robot_id = entry.visit.first_robot
    of_study = select(StudySession.id).where(StudySession.study_id == study.id)
    under_way = of_study.where(col(StudySession.status).not_in(ENDED_VISIT_STATES))
    blocks = sa.select(
        col(SessionBlock.id),
        col(SessionBlock.session_id),
        col(SessionBlock.block_index),
        col(SessionBlock.condition_id),
        col(SessionBlock.status),
    ).where(
        col(SessionBlock.session_id).in_(of_study),
        sa.or_(
            col(SessionBlock.status).in_(OPEN_BLOCK_STATES),
            col(SessionBlock.session_id).in_(under_way),
        ),
    )
    for block in _rows(session, blocks.order_by(col(SessionBlock.block_index))):
        visits[block.session_id].blocks.append(block)
    _note_trials(session, visits, of_study, under_way)
    devices = sa.select(
        col(TabletDevice.session_id),
        col(TabletDevice.token_hash).is_not(None).label("has_token"),
        col(TabletDevice.unpaired_at),
        col(TabletDevice.last_seen_at),
    ).where(col(TabletDevice.session_id).in_(of_study))
    for device in _rows(session, devices):
        visits[device.session_id].devices.append(device)
    drafts = (
        sa.select(
            col(QuestionnaireDraft.block_id),
            col(QuestionnaireDraft.client_id),
            col(QuestionnaireDraft.instrument),
            col(QuestionnaireDraft.answers),
            col(QuestionnaireDraft.item_order),
            col(QuestionnaireDraft.updated_at),
            col(SessionBlock.session_id),
            col(SessionBlock.status).label("block_status"),
        )
        .join(SessionBlock, col(SessionBlock.id) == col(QuestionnaireDraft.block_id))
        .where(col(SessionBlock.session_id).in_(of_study))
    )
    drafts_by_client: dict[tuple[int, str], sa.Row[Any]] = {}
    for draft in _rows(session, drafts):
        visits[draft.session_id].drafts.append(draft)
        drafts_by_client[(draft.block_id, draft.client_id)] = draft
    # Only a block awaiting its questionnaire asks which of its instruments are answered.
    responses = (
        sa.select(col(Response.session_id), col(Response.block_id), col(Response.instrument))
        .join(SessionBlock, col(SessionBlock.id) == col(Response.block_id))
        .where(
            Response.study_id == study.id,
            col(SessionBlock.status) == BlockStatus.awaiting_questionnaire,
        )
    )
    for session_id, block_id, instrument in _rows(session, responses):
        if session_id in visits:
            visits[session_id].answered.add((block_id, instrument))
    _note_held(session, visits, drafts_by_client)
    _note_last_events(session, study, visits)
    return visits


def _note_trials(
    session: Session, visits: dict[int, _Visit], of_study: Any, under_way: Any
) -> None:
    """Per visit: the running trial; per visit under way, also how many trials and how many
    done and the next planned one, reduced by the database (a visit has a dozen trials: the
    24,000 rows of 2,000 visits were the monitor's largest read)."""
    counts = (
        sa.select(
            col(Trial.session_id),
            sa.func.count().label("total"),
            sa.func.sum(sa.case((col(Trial.status).in_(DONE_TRIAL_STATES), 1), else_=0)).label(
                "done"
            ),
        )
        .where(col(Trial.session_id).in_(under_way))
        .group_by(col(Trial.session_id))
    )
    for row in _rows(session, counts):
        visits[row.session_id].trials.total = row.total
        visits[row.session_id].trials.done = int(row.done or 0)

    def first(status: TrialStatus, of: Any) -> sa.Select[Any]:
        return sa.select(
            col(Trial.id),
            col(Trial.session_id),
            col(Trial.block_id),
            col(Trial.position),
            col(Trial.kind),
            col(Trial.scenario),
            col(Trial.condition_id),
            col(Trial.status),
            col(Trial.robot_id),
            sa.func.row_number()
            .over(partition_by=col(Trial.session_id), order_by=(col(Trial.position), col(Trial.id)))
            .label("rank"),
        ).where(col(Trial.session_id).in_(of), col(Trial.status) == status)

    # A running trial is shown (its robot "running") even on an ended visit, as before.
    firsts = sa.union_all(
        first(TrialStatus.running, of_study), first(TrialStatus.planned, under_way)
    ).subquery()
    for trial in _rows(session, sa.select(firsts).where(firsts.c.rank == 1)):
        summary = visits[trial.session_id].trials
        if trial.status == TrialStatus.running:
            summary.running = trial
        else:
            summary.upcoming = trial


def _rows(session: Session, statement: sa.Select[Any]) -> Sequence[sa.Row[Any]]:
    # Every row at once: iterating the result fetches them one by one, at twice the cost.
    return session.connection().execute(statement).all()


def _note_held(
    session: Session,
    visits: dict[int, _Visit],
    drafts_by_client: dict[tuple[int, str], sa.Row[Any]],
) -> None:
    """Count what tablets keep undelivered, as :func:`app.services.tablets.held_answers` does.

    Any tablet may hold a visit's answers (one paired to another visit since, or unpaired),
    so every report is read; an item counts while its draft is still open on the server.
    """
    reports = select(TabletDevice.held, TabletDevice.held_reported_at).where(
        col(TabletDevice.held_reported_at).is_not(None)
    )
    for held, reported_at in session.exec(reports):
        for item in held or []:
            draft = drafts_by_client.get((item.get("block_id"), item.get("client_id")))
            if draft is None or draft.session_id != item.get("session_id"):
                continue
            session_id = draft.session_id
            if not draft.instrument.startswith(f"{item.get('instrument')}/"):
                continue
            if item.get("kind") == "draft" and (
                draft.block_status != BlockStatus.awaiting_questionnaire
                or draft.updated_at > reported_at
            ):
                continue
            visits[session_id].held.add((str(item.get("kind")), str(item.get("client_id"))))


def _note_last_events(session: Session, study: Study, visits: dict[int, _Visit]) -> None:
    """The newest audit event of each visit: of the visit itself, its blocks, trials, responses.

    Found by the database, one row per visit: matched in Python, the newest event of each of
    the ~45,000 entities of 2,000 visits and their owners were a third of the monitor's time.
    The newest of an entity is its last id; of a visit, the latest ``at`` (then id) of those.
    """
    newest = (
        sa.select(
            col(AuditEvent.entity_type),
            col(AuditEvent.entity_id),
            func.max(AuditEvent.id).label("event_id"),
        )
        .where(AuditEvent.study_id == study.id, col(AuditEvent.entity_type).in_(VISIT_ENTITIES))
        .group_by(col(AuditEvent.entity_type), col(AuditEvent.entity_id))
        .subquery()
    )

    def owned(kind: str, entity_id: Any, visit_id: Any, where: Any) -> sa.Select[Any]:
        return (
            sa.select(newest.c.event_id, visit_id.label("visit_id"))
            .select_from(newest)
            .join(
                entity_id.table,
                sa.and_(
                    newest.c.entity_type == kind,
                    newest.c.entity_id == sa.cast(entity_id, sa.String),
                ),
            )
            .where(where)
        )

    of_study = sa.select(col(StudySession.id)).where(StudySession.study_id == study.id)
    visit, block, trial, response = StudySession, SessionBlock, Trial, Response
    owners = sa.union_all(
        owned("session", col(visit.id), col(visit.id), col(visit.study_id) == study.id),
        owned("block", col(block.id), col(block.session_id), col(block.session_id).in_(of_study)),
        owned("trial", col(trial.id), col(trial.session_id), col(trial.session_id).in_(of_study)),
        owned(
            "response", col(response.id), col(response.session_id), response.study_id == study.id
        ),
    ).subquery()
    ranked = (
        sa.select(
            owners.c.visit_id,
            col(AuditEvent.action),
            col(AuditEvent.at),
            col(AuditEvent.actor),
            sa.func.row_number()
            .over(
                partition_by=owners.c.visit_id,
                order_by=(col(AuditEvent.at).desc(), col(AuditEvent.id).desc()),
            )
            .label("rank"),
        )
        .join(AuditEvent, col(AuditEvent.id) == owners.c.event_id)
        .subquery()
    )
    latest = sa.select(ranked.c.visit_id, ranked.c.action, ranked.c.at, ranked.c.actor).where(
        ranked.c.rank == 1
    )
    for event in _rows(session, latest):
        entry = visits.get(event.visit_id)
        if entry is not None:
            entry.last_event = {
                "action": event.action,
                "at": event.at,
                "actor": event.actor,
                "source": "audit",
            }


def _started_at(
    session: Session, model: type[Trial] | type[SessionBlock], ids: list[int]
) -> dict[int, datetime | None]:
    if not ids:
        return {}
    table = model.__table__  # type: ignore[attr-defined]
    query = sa.select(table.c.id, table.c.started_at).where(table.c.id.in_(ids))
    return {row.id: row.started_at for row in _rows(session, query)}


def _robots(session: Session, visits: Iterable[_Visit]) -> dict[str, Robot]:
    ids = {
        robot_id
        for entry in visits
        for robot_id in (
            entry.trials.robot_id,
            entry.trials.running.robot_id if entry.trials.running else None,
            entry.trials.upcoming.robot_id if entry.trials.upcoming else None,
        )
        if robot_id
    }
    if not ids:
        return {}
    return {r.robot_id: r for r in session.exec(select(Robot).where(col(Robot.robot_id).in_(ids)))}


# --- one row ---------------------------------------------------------------------------------
# Plain dicts with the fields of the models, in their order (see :func:`monitor_rows`).


class _Shown(NamedTuple):
    running: sa.Row[Any] | None
    trial: sa.Row[Any] | None  # running, else the next planned one; None once the visit ended
    block: sa.Row[Any] | None


def _shown(entry: _Visit) -> _Shown:
    ended = entry.visit.status in ENDED_VISIT_STATES
    running, upcoming = entry.trials.running, entry.trials.upcoming
    trial = None if ended else (running or upcoming)
    block = next((b for b in entry.blocks if b.status in OPEN_BLOCK_STATES), None)
    if block is None and trial is not None and trial.block_id is not None:
        block = next((b for b in entry.blocks if b.id == trial.block_id), None)
    return _Shown(running, trial, block)


def _row(
    entry: _Visit,
    shown: _Shown,
    conditions: dict[int, Condition],
    robots: dict[str, Robot],
    online: dict[str, bool],
    instrument_keys: list[str],
    *,
    trial_started: dict[int, datetime | None],
    block_started: dict[int, datetime | None],
    now: datetime,
) -> dict[str, Any]:
    visit = entry.visit
    running, trial, block = shown
    # A block awaiting its questionnaire is still under way: the questionnaire is part of it.
    under_way = (
        block is not None
        and visit.status == SessionStatus.in_progress
        and block.status in OPEN_BLOCK_STATES
    )
    started = block_started.get(block.id) if under_way and block is not None else None
    time_in_block = (now - started).total_seconds() if started else None
    last_event = entry.last_event
    if entry.drafts:
        newest_draft = max(entry.drafts, key=lambda d: d.updated_at)
        if last_event is None or newest_draft.updated_at > last_event["at"]:
            last_event = {
                "action": "tablet.answer",
                "at": newest_draft.updated_at,
                "actor": None,
                "source": "tablet_draft",
            }
    return {
        "session_id": visit.id,
        "participant": visit.code,
        "status": visit.status,
        "created_at": visit.created_at,
        "started_at": visit.started_at,
        "ended_at": visit.ended_at,
        "block": (
            _block_view(block, block_started.get(block.id), conditions, visit.blocks_total)
            if block
            else None
        ),
        "trial": (
            _trial_view(trial, trial_started.get(trial.id), entry.trials, conditions)
            if trial
            else None
        ),
        "robot": _robot_view(entry, trial, running, robots, online),
        "tablet": _tablet_view(entry, instrument_keys),
        "time_in_block_s": time_in_block,
        "last_event": last_event,
    }


def _block_view(
    block: sa.Row[Any],
    started_at: datetime | None,
    conditions: dict[int, Condition],
    total: int,
) -> dict[str, Any]:
    condition = conditions[block.condition_id]
    return {
        "index": block.block_index,
        "number": block.block_index + 1,
        "condition": condition.code,
        "condition_label": condition.label,
        "status": block.status,
        "started_at": started_at,
        "blocks_total": total,
    }


def _trial_view(
    trial: sa.Row[Any],
    started_at: datetime | None,
    trials: _Trials,
    conditions: dict[int, Condition],
) -> dict[str, Any]:
    assert trial.id is not None
    condition = conditions.get(trial.condition_id) if trial.condition_id else None
    return {
        "id": trial.id,
        "position": trial.position,
        "kind": trial.kind,
        "scenario": trial.scenario,
        "condition": condition.code if condition else None,
        "status": trial.status,
        "started_at": started_at,
        "trials_done": trials.done,
        "trials_total": trials.total,
    }


def _robot_view(
    entry: _Visit,
    trial: sa.Row[Any] | None,
    running: sa.Row[Any] | None,
    robots: dict[str, Robot],
    online: dict[str, bool],
) -> dict[str, Any] | None:
    """The robot of the current trial, else the visit's robot (the first one its plan names)."""
    robot_id = (trial.robot_id if trial else None) or entry.trials.robot_id
    if robot_id is None:
        return None
    known = robots.get(robot_id)
    is_online = online.get(robot_id, False)  # known, heard from lately and not disconnected
    runs_here = running is not None and running.robot_id == robot_id
    return {
        "robot_id": robot_id,
        "state": "running" if runs_here else ("online" if is_online else "offline"),
        "online": is_online,
        "last_seen_at": known.last_seen_at if known else None,
    }


def _tablet_view(entry: _Visit, instrument_keys: list[str]) -> dict[str, Any]:
    """What the visit's tablet shows, in the words of the console (tablets.tablet_status)."""
    visit = entry.visit
    paired = [d for d in entry.devices if d.has_token and d.unpaired_at is None]
    if not paired:
        return _tablet(entry, paired, "none", "No tablet paired.")
    if visit.status in ENDED_VISIT_STATES:
        completed = visit.status == SessionStatus.completed
        why = "the visit is complete" if completed else "the visit was aborted"
        return _tablet(entry, paired, "done", f"“All done” screen: {why}.")
    due = next((b for b in entry.blocks if b.status == BlockStatus.awaiting_questionnaire), None)
    if due is None:
        return _tablet(entry, paired, "waiting", "Waiting screen")
    key = next((k for k in instrument_keys if (due.id, k) not in entry.answered), None)
    # Every instrument answered but the block not yet completed: shown as no answer yet, as
    # the console says it.
    draft = next((d for d in entry.drafts if d.block_id == due.id and d.instrument == key), None)
    answered = len(draft.answers) if draft else 0
    total = len(draft.item_order) if draft else 0
    number = due.block_index + 1
    if answered == 0:
        showing = f"Questionnaire of block {number} shown, no answer yet"
    elif answered < total:
        showing = f"Answering {answered}/{total}"
    else:
        showing = (
            f"All {total} answered; submission not received yet "
            "(a tablet offline sends it when its connection is back)"
        )
    return _tablet(entry, paired, "questionnaire", showing, answered, total or None)


def _tablet(
    entry: _Visit,
    paired: list[sa.Row[Any]],
    screen: str,
    showing: str,
    answered: int | None = None,
    total: int | None = None,
) -> dict[str, Any]:
    seen = [d.last_seen_at for d in paired if d.last_seen_at]
    return {
        "paired": bool(paired),
        "devices": len(paired),
        "screen": screen,
        "showing": showing,
        "answered": answered,
        "total": total,
        "held": len(entry.held),
        "last_seen_at": max(seen) if seen else None,
    }
