"""A participant's visit: its frozen plan, trial states, markers, blocks and questionnaires.

Every state change writes an audit event (who, when, before/after) in the same transaction.
Timestamps come from the server. Conflicts (a trial already running, a block started before
its questionnaire, ...) raise :class:`Conflict` with the reason and what to do.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from typing import Any

import pandas as pd
import sqlalchemy as sa
from sqlalchemy.orm.attributes import set_committed_value
from sqlmodel import Session, col, select

from analysis import design, frames as tidy, rcm
from app.errors import Conflict, InvalidInput, NotFound
from app.models import (
    AuditEvent,
    BlockStatus,
    Condition,
    ConditionKind,
    Participant,
    ParticipantStatus,
    RobotSummary,
    SessionBlock,
    SessionStatus,
    Study,
    StudySession,
    SummaryStatus,
    Trial,
    TrialKind,
    TrialMarker,
    TrialStatus,
    User,
)
from app.models.base import Page
from app.models.questionnaire import TabletStatus
from app.models.session import (
    BlockPublic,
    BlockTaskTimes,
    ConditionRef,
    HumanTimeCorrection,
    MarkerCreate,
    MarkerPublic,
    NextAction,
    SessionState,
    TimeCorrectionPublic,
    TrialPublic,
    TrialTaskTime,
    TrialUpdate,
)
from app.services.audit import event_row, insert_events, record_event
from app.services.listing import select_page
from app.services.protocols import study_protocol
from app.services.robot_summaries import effective_figures
from app.services.studies import conditions_by_id, freeze_protocol
from app.services.tablets import tablet_statuses
from hcbench_wire.clock import utcnow

OPEN_SESSION_STATES = (SessionStatus.planned, SessionStatus.in_progress, SessionStatus.completed)


def _trial_audit(trial: Trial) -> dict[str, Any]:
    return {
        "status": trial.status,
        "started_at": trial.started_at.isoformat() if trial.started_at else None,
        "ended_at": trial.ended_at.isoformat() if trial.ended_at else None,
    }


# --- loading -------------------------------------------------------------------------------


def get_session(session: Session, study: Study, session_id: int) -> StudySession:
    visit = session.get(StudySession, session_id)
    if visit is None or visit.study_id != study.id:
        raise NotFound(f"No session {session_id} in study {study.slug!r}.")
    return visit


def get_trial(session: Session, study: Study, trial_id: int) -> Trial:
    trial = session.get(Trial, trial_id)
    if trial is None or trial.study_id != study.id:
        raise NotFound(f"No trial {trial_id} in study {study.slug!r}.")
    return trial


def get_block(session: Session, study: Study, block_id: int) -> SessionBlock:
    block = session.get(SessionBlock, block_id)
    visit = session.get(StudySession, block.session_id) if block else None
    if block is None or visit is None or visit.study_id != study.id:
        raise NotFound(f"No block {block_id} in study {study.slug!r}.")
    return block


def session_trials(session: Session, visit: StudySession) -> list[Trial]:
    query = (
        select(Trial)
        .where(Trial.session_id == visit.id)
        .order_by(col(Trial.position), col(Trial.id))
    )
    return list(session.exec(query))


def session_blocks(session: Session, visit: StudySession) -> list[SessionBlock]:
    query = (
        select(SessionBlock)
        .where(SessionBlock.session_id == visit.id)
        .order_by(col(SessionBlock.block_index))
    )
    return list(session.exec(query))


def list_sessions(session: Session, study: Study) -> list[StudySession]:
    query = (
        select(StudySession)
        .where(StudySession.study_id == study.id)
        .order_by(col(StudySession.created_at), col(StudySession.id))
    )
    return list(session.exec(query))


def participant_session(session: Session, participant: Participant) -> StudySession | None:
    """The participant's current (not aborted) visit, if any."""
    query = (
        select(StudySession)
        .where(
            StudySession.participant_id == participant.id,
            col(StudySession.status).in_(OPEN_SESSION_STATES),
        )
        .order_by(col(StudySession.id).desc())
    )
    return session.exec(query).first()


def open_visit_ids(session: Session, participant_ids: list[int]) -> dict[int, int]:
    """Each participant's current visit id (what :func:`participant_session` gives), in one
    query for a whole page of participants; participants without one are left out."""
    if not participant_ids:
        return {}
    query = (
        select(StudySession.participant_id, sa.func.max(StudySession.id))
        .where(
            col(StudySession.participant_id).in_(participant_ids),
            col(StudySession.status).in_(OPEN_SESSION_STATES),
        )
        .group_by(col(StudySession.participant_id))
    )
    return {participant_id: visit_id for participant_id, visit_id in session.exec(query)}


def sessions_page(
    session: Session, study: Study, *, limit: int, offset: int = 0
) -> Page[StudySession]:
    """One page of the study's visits in the order they were planned, and how many there are."""
    return select_page(
        session,
        StudySession,
        where=[StudySession.study_id == study.id],
        order_by=[col(StudySession.created_at), col(StudySession.id)],
        limit=limit,
        offset=offset,
    )


# --- the plan --------------------------------------------------------------------------------


def create_session(
    session: Session, *, study: Study, participant: Participant, actor: User | None
) -> StudySession:
    """Generate and freeze the participant's plan.

    Human-alone baselines first (one trial per scenario, giving T^h), then one block per
    condition in the participant's counterbalanced order, each block one trial per scenario
    (in the counterbalanced scenario order) followed by the questionnaire.
    """
    if participant.status == ParticipantStatus.withdrawn:
        raise Conflict(f"{participant.code} has withdrawn; enrol a new participant instead.")
    existing = participant_session(session, participant)
    if existing is not None:
        raise Conflict(
            f"{participant.code} already has session {existing.id} ({existing.status}); a visit "
            "cannot be repeated. Abort it first if it must be replaced."
        )
    if not participant.sequence or participant.sequence_row is None:
        raise Conflict(f"{participant.code} has no condition sequence; re-enrol them.")
    protocol = study_protocol(study)
    conditions = {c.code: c for c in conditions_by_id(session, study).values()}
    missing = [code for code in participant.sequence if code not in conditions]
    if missing:
        raise Conflict(f"The sequence of {participant.code} names unknown conditions {missing}.")

    visit = StudySession(study_id=study.id, participant_id=participant.id)
    session.add(visit)
    session.flush()
    scenarios = [s.code for s in protocol.scenarios]
    position = 0
    for scenario in scenarios:
        session.add(
            Trial(
                study_id=study.id,
                session_id=visit.id,
                kind=TrialKind.human_baseline,
                scenario=scenario,
                position=position,
            )
        )
        position += 1
    mode = protocol.design.scenario_order
    for block_index, code in enumerate(participant.sequence):
        condition = conditions[code]
        block = SessionBlock(
            session_id=visit.id, condition_id=condition.id, block_index=block_index
        )
        session.add(block)
        session.flush()
        order = design.scenario_order(
            scenarios,
            mode=mode,
            row=participant.sequence_row,
            block=block_index,
            seed=protocol.design.scenario_seed if mode == "random" else None,
        )
        for scenario in order:
            session.add(
                Trial(
                    study_id=study.id,
                    session_id=visit.id,
                    condition_id=condition.id,
                    block_id=block.id,
                    block_index=block_index,
                    kind=TrialKind.condition,
                    scenario=scenario,
                    position=position,
                    robot_id=protocol.robot_id if condition.kind == ConditionKind.robot else None,
                )
            )
            position += 1
    record_event(
        session,
        actor=actor,
        action="session.create",
        entity_type="session",
        entity_id=visit.id,
        study_id=study.id,
        after={
            "participant": participant.code,
            "sequence": participant.sequence,
            "trials": position,
        },
    )
    session.commit()
    return visit


# --- state changes ---------------------------------------------------------------------------


def start_session(
    session: Session, *, study: Study, visit: StudySession, actor: User | None
) -> StudySession:
    """Begin the visit; the first visit of a study freezes its protocol."""
    if visit.status != SessionStatus.planned:
        raise Conflict(f"Session {visit.id} is {visit.status}; only a planned visit can start.")
    participant = session.get(Participant, visit.participant_id)
    assert participant is not None
    visit.status = SessionStatus.in_progress
    visit.started_at = utcnow()
    participant.status = ParticipantStatus.in_session
    session.add_all([visit, participant])
    freeze_protocol(session, study=study, actor=actor)
    record_event(
        session,
        actor=actor,
        action="session.start",
        entity_type="session",
        entity_id=visit.id,
        study_id=study.id,
        before={"status": SessionStatus.planned},
        after={"status": visit.status, "protocol_sha256": study.protocol_hash},
    )
    session.commit()
    return visit


def abort_session(
    session: Session, *, study: Study, visit: StudySession, reason: str, actor: User | None
) -> StudySession:
    """Abort a visit (e.g. the robot broke down); the participant may get a new one."""
    if visit.status in (SessionStatus.completed, SessionStatus.aborted):
        raise Conflict(f"Session {visit.id} is already {visit.status}.")
    now = utcnow()
    for trial in session_trials(session, visit):
        if trial.status == TrialStatus.running:
            trial.status = TrialStatus.aborted
            trial.ended_at = now
            trial.abort_reason = f"session aborted: {reason}"
            session.add(trial)
    before = {"status": visit.status}
    visit.status = SessionStatus.aborted
    visit.ended_at = now
    visit.notes = (visit.notes + "\n" if visit.notes else "") + f"Aborted: {reason}"
    participant = session.get(Participant, visit.participant_id)
    if participant is not None and participant.status == ParticipantStatus.in_session:
        participant.status = ParticipantStatus.enrolled
        session.add(participant)
    session.add(visit)
    record_event(
        session,
        actor=actor,
        action="session.abort",
        entity_type="session",
        entity_id=visit.id,
        study_id=study.id,
        before=before,
        after={"status": visit.status, "reason": reason},
    )
    session.commit()
    return visit


def set_session_notes(
    session: Session, *, study: Study, visit: StudySession, notes: str, actor: User | None
) -> StudySession:
    before = {"notes": visit.notes}
    visit.notes = notes
    session.add(visit)
    record_event(
        session,
        actor=actor,
        action="session.notes",
        entity_type="session",
        entity_id=visit.id,
        study_id=study.id,
        before=before,
        after={"notes": notes},
    )
    session.commit()
    return visit


def _running_trial_of_robot(session: Session, robot_id: str) -> Trial | None:
    query = select(Trial).where(Trial.robot_id == robot_id, Trial.status == TrialStatus.running)
    return session.exec(query).first()


def _check_can_start(session: Session, study: Study, trial: Trial) -> None:
    if trial.status != TrialStatus.planned:
        raise Conflict(f"Trial {trial.id} is {trial.status}; only a planned trial can start.")
    if trial.robot_id:
        busy = _running_trial_of_robot(session, trial.robot_id)
        if busy is not None:
            raise Conflict(
                f"Robot {trial.robot_id!r} is running trial {busy.id}; stop or abort it first."
            )
    if trial.session_id is None:
        return
    visit = session.get(StudySession, trial.session_id)
    assert visit is not None
    if visit.status != SessionStatus.in_progress:
        hint = " Start the visit first." if visit.status == SessionStatus.planned else ""
        raise Conflict(f"Session {visit.id} is {visit.status}.{hint}")
    trials = session_trials(session, visit)
    running = next((t for t in trials if t.status == TrialStatus.running), None)
    if running is not None:
        raise Conflict(
            f"Trial {running.id} ({running.scenario}) is already running; stop or abort it first."
        )
    upcoming = next((t for t in trials if t.status == TrialStatus.planned), None)
    if upcoming is not None and upcoming.id != trial.id:
        raise Conflict(f"Trials run in plan order: the next one is trial {upcoming.id}.")
    if trial.block_index is None:
        return
    conditions = conditions_by_id(session, study)
    for block in session_blocks(session, visit):
        if block.block_index >= trial.block_index:
            break
        if block.status != BlockStatus.completed:
            code = conditions[block.condition_id].code
            raise Conflict(
                f"Block {block.block_index + 1} ({code}) still waits for its questionnaire; "
                "the next block starts once it is submitted, or override with a reason."
            )


def start_trial(session: Session, *, study: Study, trial: Trial, actor: User | None) -> Trial:
    _check_can_start(session, study, trial)
    before = _trial_audit(trial)
    now = utcnow()
    trial.status = TrialStatus.running
    trial.started_at = now
    session.add(trial)
    if trial.block_id is not None:
        block = session.get(SessionBlock, trial.block_id)
        assert block is not None
        if block.status == BlockStatus.planned:
            block.status = BlockStatus.running
            block.started_at = now
            session.add(block)
    record_event(
        session,
        actor=actor,
        action="trial.start",
        entity_type="trial",
        entity_id=trial.id,
        study_id=study.id,
        before=before,
        after=_trial_audit(trial),
    )
    try:
        session.commit()
    except sa.exc.IntegrityError:
        # The partial unique indexes caught a start racing with another one.
        session.rollback()
        raise Conflict("Another trial started at the same moment; reload and try again.") from None
    return trial


def _block_trials(session: Session, block: SessionBlock) -> list[Trial]:
    return list(session.exec(select(Trial).where(Trial.block_id == block.id)))


# Built once, with bound parameters: building a statement costs more than running it.
_OPEN_BLOCKS_OF_VISIT = (
    sa.select(sa.func.count())
    .select_from(SessionBlock)
    .where(
        col(SessionBlock.session_id) == sa.bindparam("session_id"),
        col(SessionBlock.status) != BlockStatus.completed,
    )
)


def _complete_visit_if_blocks_done(session: Session, study: Study, block: SessionBlock) -> None:
    """Complete the block's visit (and its participant) once every block of it is completed."""
    # Counted in the database, so the changed block must be written first (a no-op when the
    # caller wrote it with Core); counting, not loading, the visit's blocks.
    session.flush()
    open_blocks = (
        session.connection()
        .execute(_OPEN_BLOCKS_OF_VISIT, {"session_id": block.session_id})
        .scalar_one()
    )
    if open_blocks == 0:  # the block itself is one of them: the visit has blocks
        visit = session.get(StudySession, block.session_id)
        assert visit is not None
        visit.status = SessionStatus.completed
        visit.ended_at = utcnow()
        participant = session.get(Participant, visit.participant_id)
        if participant is not None:
            participant.status = ParticipantStatus.completed
            session.add(participant)
        session.add(visit)
        record_event(
            session,
            actor=None,
            action="session.complete",
            entity_type="session",
            entity_id=visit.id,
            study_id=study.id,
            before={"status": SessionStatus.in_progress},
            after={"status": SessionStatus.completed},
        )


def _study_gives_questionnaires(study: Study) -> bool:
    return bool(study_protocol(study).instruments)


def stop_trial(session: Session, *, study: Study, trial: Trial, actor: User | None) -> Trial:
    """Stop a running trial; the participant's task time T^h_r is the start-stop interval.

    A robot-alone baseline run its summary already ended (app/services/robot_summaries.py)
    comes back as it is: Stop pressed as the summary arrives is no mistake.
    """
    if trial.kind == TrialKind.robot_baseline and trial.status == TrialStatus.completed:
        return trial
    if trial.status != TrialStatus.running:
        raise Conflict(f"Trial {trial.id} is {trial.status}; only a running trial can stop.")
    before = _trial_audit(trial)
    now = utcnow()
    trial.status = TrialStatus.completed
    trial.ended_at = now
    assert trial.started_at is not None
    trial.human_time_s = (now - trial.started_at).total_seconds()
    session.add(trial)
    record_event(
        session,
        actor=actor,
        action="trial.stop",
        entity_type="trial",
        entity_id=trial.id,
        study_id=study.id,
        before=before,
        after={**_trial_audit(trial), "human_time_s": trial.human_time_s},
    )
    if trial.block_id is not None:
        block = session.get(SessionBlock, trial.block_id)
        assert block is not None
        pending = [
            t
            for t in _block_trials(session, block)
            if t.status in (TrialStatus.planned, TrialStatus.running)
        ]
        if not pending:
            block.trials_done_at = now
            if _study_gives_questionnaires(study):
                block.status = BlockStatus.awaiting_questionnaire
            else:
                block.status = BlockStatus.completed
                block.completed_at = now
            session.add(block)
            record_event(
                session,
                actor=actor,
                action="block.trials_done",
                entity_type="block",
                entity_id=block.id,
                study_id=study.id,
                after={"status": block.status},
            )
            _complete_visit_if_blocks_done(session, study, block)
    session.commit()
    return trial


def abort_trial(
    session: Session, *, study: Study, trial: Trial, reason: str, actor: User | None
) -> tuple[Trial, Trial | None]:
    """Abort a running trial. In a visit a repeat is planned right after it (returned too)."""
    if trial.status != TrialStatus.running:
        raise Conflict(f"Trial {trial.id} is {trial.status}; only a running trial can be aborted.")
    before = _trial_audit(trial)
    trial.status = TrialStatus.aborted
    trial.ended_at = utcnow()
    trial.abort_reason = reason
    session.add(trial)
    repeat = None
    if trial.session_id is not None:
        later = session.exec(
            select(Trial).where(
                Trial.session_id == trial.session_id, Trial.position > trial.position
            )
        )
        for other in later:
            other.position += 1
            session.add(other)
        repeat = Trial(
            study_id=trial.study_id,
            session_id=trial.session_id,
            condition_id=trial.condition_id,
            block_id=trial.block_id,
            block_index=trial.block_index,
            kind=trial.kind,
            scenario=trial.scenario,
            position=trial.position + 1,
            robot_id=trial.robot_id,
            repeat_of_id=trial.id,
        )
        session.add(repeat)
        session.flush()
    record_event(
        session,
        actor=actor,
        action="trial.abort",
        entity_type="trial",
        entity_id=trial.id,
        study_id=study.id,
        before=before,
        after={
            **_trial_audit(trial),
            "reason": reason,
            "repeat_trial": repeat.id if repeat else None,
        },
    )
    session.commit()
    return trial, repeat


def add_marker(
    session: Session, *, study: Study, trial: Trial, marker: MarkerCreate, actor: User | None
) -> TrialMarker:
    if trial.status == TrialStatus.planned:
        raise Conflict(f"Trial {trial.id} has not started; markers belong to a started trial.")
    row = TrialMarker(
        trial_id=trial.id,
        kind=marker.kind,
        note=marker.note,
        created_by_id=actor.id if actor else None,
    )
    session.add(row)
    session.flush()
    record_event(
        session,
        actor=actor,
        action="trial.marker",
        entity_type="trial",
        entity_id=trial.id,
        study_id=study.id,
        after={"marker": row.id, "kind": marker.kind, "note": marker.note},
    )
    session.commit()
    return row


def update_trial(
    session: Session, *, study: Study, trial: Trial, update: TrialUpdate, actor: User | None
) -> Trial:
    changes = update.model_dump(exclude_unset=True)
    for name in ("notes", "valid"):
        if name in changes and changes[name] is None:
            raise InvalidInput(
                f"{name} cannot be null: leave it out to keep it"
                + (', or send "" to clear the notes.' if name == "notes" else ".")
            )
    if "valid" in changes or "invalid_reason" in changes:
        if trial.kind != TrialKind.robot_baseline:
            raise InvalidInput("Only robot-alone baseline runs can be marked valid or invalid.")
        if changes.get("valid") is False and not (changes.get("invalid_reason") or "").strip():
            raise InvalidInput("Say why the baseline run is invalid (invalid_reason).")
        if changes.get("valid") is True:
            changes["invalid_reason"] = None
    before = {key: getattr(trial, key) for key in changes}
    for key, value in changes.items():
        setattr(trial, key, value)
    session.add(trial)
    record_event(
        session,
        actor=actor,
        action="trial.update",
        entity_type="trial",
        entity_id=trial.id,
        study_id=study.id,
        before=before,
        after=changes,
    )
    session.commit()
    return trial


#: The audit action of a task time entered or corrected by hand.
HUMAN_TIME_ACTION = "trial.human_time"


def correct_human_time(
    session: Session,
    *,
    study: Study,
    trial: Trial,
    correction: HumanTimeCorrection,
    actor: User | None,
) -> Trial:
    """Enter or correct the participant's task time (T^h_r, or T^h of a baseline) by hand.

    For a completed trial of a visit, e.g. from a stopwatch when Stop was pressed late. The
    new value replaces ``human_time_s`` (the metrics read it from there); the audit event
    keeps who, when, the value before, the value after and why.
    """
    if trial.kind == TrialKind.robot_baseline:
        raise InvalidInput(
            f"Trial {trial.id} is a robot-alone run: it has no participant, and its time T^r "
            "comes from the robot's summary."
        )
    if trial.status != TrialStatus.completed:
        hint = {
            TrialStatus.planned: "it has not run yet",
            TrialStatus.running: "stop it first, then enter the time",
            TrialStatus.aborted: "aborted trials are not analysed; enter the time on its repeat",
        }.get(TrialStatus(trial.status), "only a completed trial has a task time")
        raise Conflict(f"Trial {trial.id} is {trial.status}: {hint}.")
    if trial.human_time_s == correction.human_time_s:
        raise Conflict(
            f"Trial {trial.id}'s task time is already {correction.human_time_s:g} s; "
            "nothing to correct."
        )
    before = {"human_time_s": trial.human_time_s}
    trial.human_time_s = correction.human_time_s
    session.add(trial)
    record_event(
        session,
        actor=actor,
        action=HUMAN_TIME_ACTION,
        entity_type="trial",
        entity_id=trial.id,
        study_id=study.id,
        before=before,
        after={"human_time_s": trial.human_time_s, "reason": correction.reason},
    )
    session.commit()
    return trial


def corrected_time_trials(session: Session, trial_ids: list[int]) -> set[int]:
    """Which of these trials have a task time entered by hand (an audit event says so)."""
    if not trial_ids:
        return set()
    rows = session.exec(
        select(AuditEvent.entity_id).where(
            AuditEvent.action == HUMAN_TIME_ACTION,
            AuditEvent.entity_type == "trial",
            col(AuditEvent.entity_id).in_([str(i) for i in trial_ids]),
        )
    )
    return {int(entity_id) for entity_id in rows}


def _seconds(value: object) -> float | None:
    return float(value) if isinstance(value, int | float) else None


def time_corrections(session: Session, trial_ids: list[int]) -> list[TimeCorrectionPublic]:
    """The hand-entered task times of these trials, oldest first, from their audit events:
    the trials keep only the value now, the events who, when, before, after and why."""
    if not trial_ids:
        return []
    events = session.exec(
        select(AuditEvent)
        .where(
            AuditEvent.action == HUMAN_TIME_ACTION,
            AuditEvent.entity_type == "trial",
            col(AuditEvent.entity_id).in_([str(i) for i in trial_ids]),
        )
        .order_by(col(AuditEvent.at), col(AuditEvent.id))
    )
    return [
        TimeCorrectionPublic(
            trial_id=int(event.entity_id),
            corrected_at=event.at,
            corrected_by=event.actor.removeprefix("user:"),
            before_s=_seconds((event.before or {}).get("human_time_s")),
            after_s=_seconds((event.after or {}).get("human_time_s")),
            reason=str((event.after or {}).get("reason") or ""),
        )
        for event in events
    ]


def block_task_times(session: Session, *, study: Study, block: SessionBlock) -> BlockTaskTimes:
    """A block's trials with their task time now, the first recorded one, and the history."""
    trials = sorted(_block_trials(session, block), key=lambda t: (t.position, t.id or 0))
    ids = [t.id for t in trials if t.id is not None]
    history = time_corrections(session, ids)
    originals: dict[int, float | None] = {}
    for correction in history:  # oldest first: the first one's "before" is the original
        originals.setdefault(correction.trial_id, correction.before_s)
    conditions = conditions_by_id(session, study)
    markers = _markers_by_trial(session, trials)
    corrected = set(originals)
    return BlockTaskTimes(
        block_id=block.id or 0,
        block_index=block.block_index,
        trials=[
            TrialTaskTime(
                trial=trial_public(t, conditions, markers, corrected),
                original_time_s=originals.get(t.id or 0),
            )
            for t in trials
        ],
        corrections=history,
    )


def override_block(
    session: Session, *, study: Study, block: SessionBlock, reason: str, actor: User | None
) -> SessionBlock:
    """Let the visit go on without this block's questionnaire; the reason is kept."""
    if block.status != BlockStatus.awaiting_questionnaire:
        raise Conflict(
            f"Block {block.block_index + 1} is {block.status}; only a block waiting for its "
            "questionnaire can be overridden."
        )
    block.override_reason = reason
    _complete_awaiting_block(
        session,
        study=study,
        block=block,
        action="block.override",
        audit_after_extra={"reason": reason},
        actor=actor,
    )
    session.commit()
    return block


def record_questionnaire_submitted(
    session: Session,
    *,
    study: Study,
    block: SessionBlock,
    actor: User | str | None,
    events_before: Sequence[dict[str, Any]] = (),
) -> SessionBlock:
    """Mark the block's questionnaire as submitted, in the caller's transaction (no commit).

    Called by the questionnaire service when the block's last instrument is submitted.
    ``events_before`` are the caller's audit rows (:func:`~app.services.audit.event_row`),
    written just before the block's own, by the same insert.
    """
    if block.status != BlockStatus.awaiting_questionnaire:
        raise Conflict(
            f"Block {block.block_index + 1} is {block.status}: its questionnaire is not due."
        )
    _complete_awaiting_block(
        session,
        study=study,
        block=block,
        action="block.questionnaire_submitted",
        audit_after_extra={},
        actor=actor,
        events_before=events_before,
    )
    return block


_BLOCKS_TABLE: sa.Table = SessionBlock.__table__  # type: ignore[assignment]
_COMPLETE_AWAITING_BLOCK = (
    sa.update(_BLOCKS_TABLE)
    .where(
        _BLOCKS_TABLE.c.id == sa.bindparam("block_id"),
        _BLOCKS_TABLE.c.status == BlockStatus.awaiting_questionnaire,
    )
    .values(status=BlockStatus.completed, completed_at=sa.bindparam("completed_at"))
)


def _complete_awaiting_block(
    session: Session,
    *,
    study: Study,
    block: SessionBlock,
    action: str,
    audit_after_extra: dict[str, Any],
    actor: User | str | None,
    events_before: Sequence[dict[str, Any]] = (),
) -> None:
    """Complete a block that waited for its questionnaire, then its visit if all blocks are done.

    One targeted UPDATE (no unit-of-work flush), which also re-checks in the write
    transaction that the block still waits: a block completed meanwhile by another request
    is a Conflict, not completed twice. Its audit event goes in one insert with
    ``events_before`` (after them).
    """
    now = utcnow()
    updated = session.connection().execute(
        _COMPLETE_AWAITING_BLOCK, {"block_id": block.id, "completed_at": now}
    )
    if updated.rowcount != 1:
        raise Conflict(
            f"Block {block.block_index + 1} was completed meanwhile: its questionnaire is not due."
        )
    # The row is written: the loaded block says so too, with nothing left for a flush.
    set_committed_value(block, "status", BlockStatus.completed)
    set_committed_value(block, "completed_at", now)
    completed = event_row(
        actor=actor,
        action=action,
        entity_type="block",
        entity_id=block.id,
        study_id=study.id,
        before={"status": BlockStatus.awaiting_questionnaire},
        after={"status": block.status, **audit_after_extra},
    )
    insert_events(session, [*events_before, completed])
    _complete_visit_if_blocks_done(session, study, block)


# --- robot-alone baselines -------------------------------------------------------------------


def create_robot_baseline(
    session: Session, *, study: Study, condition_code: str, scenario: str, actor: User | None
) -> Trial:
    """Plan a robot-alone run (T^r, D^r) of a robot condition in a scenario."""
    protocol = study_protocol(study)
    conditions = {c.code: c for c in conditions_by_id(session, study).values()}
    condition = conditions.get(condition_code)
    if condition is None:
        raise InvalidInput(
            f"Unknown condition {condition_code!r}; the study has {sorted(conditions)}."
        )
    if condition.kind != ConditionKind.robot:
        raise InvalidInput(f"{condition_code} has no robot, so it has no robot-alone baseline.")
    scenarios = [s.code for s in protocol.scenarios]
    if scenario not in scenarios:
        raise InvalidInput(f"Unknown scenario {scenario!r}; the study has {scenarios}.")
    count = len(robot_baseline_trials(session, study))
    trial = Trial(
        study_id=study.id,
        condition_id=condition.id,
        kind=TrialKind.robot_baseline,
        scenario=scenario,
        position=count,
        robot_id=protocol.robot_id,
    )
    session.add(trial)
    session.flush()
    record_event(
        session,
        actor=actor,
        action="baseline.create",
        entity_type="trial",
        entity_id=trial.id,
        study_id=study.id,
        after={"condition": condition_code, "scenario": scenario},
    )
    session.commit()
    return trial


def robot_baseline_trials(session: Session, study: Study) -> list[Trial]:
    query = (
        select(Trial)
        .where(Trial.study_id == study.id, Trial.kind == TrialKind.robot_baseline)
        .order_by(col(Trial.position), col(Trial.id))
    )
    return list(session.exec(query))


def _robot_baseline_means(
    runs: list[Trial], figures: dict[int, dict[str, Any]], conditions: dict[int, Condition]
) -> dict[tuple[str, str], Any]:
    """(condition, scenario) -> T^r, D^r and runs behind them, exactly as the ratios use them.

    The completed runs with an assigned summary, as
    :func:`app.services.trial_inputs.gather_trial_inputs` picks them, from the runs and figures
    the overview has read already: gathering every trial of the study for these cost 0.9 s of
    CPU at 2,000 participants, on every view of the study page.
    """
    picked = [
        (run, figures[run.id])
        for run in runs
        if run.status == TrialStatus.completed
        and run.id in figures
        and run.condition_id in conditions
    ]
    if not picked:
        return {}
    return dict(
        _robot_baselines_of(
            tuple(
                (
                    conditions[run.condition_id].code,
                    run.scenario,
                    float(f["duration_s"]),
                    float(f["path_length_m"]),
                    bool(run.valid),
                )
                for run, f in picked
            )
        )
    )


# rcm.robot_baselines is pure and its pandas groupby costs ~25 ms however few the runs, while
# the study page asks it again for the same runs on every view: the answer is kept per input
# (a new run, figure or validity is another input; an input that raises is not kept).
@functools.lru_cache(maxsize=64)
def _robot_baselines_of(
    runs: tuple[tuple[str, str, float, float, bool], ...],
) -> tuple[tuple[tuple[str, str], Any], ...]:
    frame = pd.DataFrame(list(runs), columns=list(tidy.ROBOT_BASELINE_COLUMNS))
    table = rcm.robot_baselines(frame)
    return tuple(
        ((row.condition, row.scenario), row)
        for row in table.itertuples(index=False)
        if row.n_runs > 0
    )


def _summary_figures(session: Session, runs: list[Trial]) -> dict[int, dict[str, Any]]:
    """Trial id -> the figures of the summary assigned to it (its own T^r and D^r)."""
    ids = [run.id for run in runs]
    if not ids:
        return {}
    query = select(RobotSummary).where(
        col(RobotSummary.trial_id).in_(ids), RobotSummary.status == SummaryStatus.assigned
    )
    return {
        summary.trial_id: {"summary_id": summary.id, **effective_figures(summary)}
        for summary in session.exec(query)
        if summary.trial_id is not None
    }


def baseline_overview(session: Session, study: Study) -> list[dict[str, Any]]:
    """For every robot condition x scenario: runs planned, done and valid, and T^r and D^r.

    ``time_s`` and ``distance_m`` are what the robot ratios use: the mean of the robot's own
    figures (from its summaries) over the valid completed runs, None while no such run has a
    summary. ``run_figures`` lists every run with its own T^r and D^r (None until its summary
    arrives), never the experimenter's start-stop interval.
    """
    protocol = study_protocol(study)
    conditions = conditions_by_id(session, study)
    runs = robot_baseline_trials(session, study)
    figures = _summary_figures(session, runs)
    means = _robot_baseline_means(runs, figures, conditions)
    overview = []
    for condition in conditions.values():
        if condition.kind != ConditionKind.robot:
            continue
        for scenario in protocol.scenarios:
            mine = [
                r for r in runs if r.condition_id == condition.id and r.scenario == scenario.code
            ]
            valid = [r for r in mine if r.status == TrialStatus.completed and r.valid]
            mean = means.get((condition.code, scenario.code))
            overview.append(
                {
                    "condition": condition.code,
                    "scenario": scenario.code,
                    "runs": len(mine),
                    "valid_runs": len(valid),
                    "done": bool(valid),
                    "time_s": float(mean.baseline_time_s) if mean is not None else None,
                    "distance_m": float(mean.baseline_distance_m) if mean is not None else None,
                    "runs_with_summary": int(mean.n_runs) if mean is not None else 0,
                    "run_figures": [
                        {
                            "trial_id": r.id,
                            "status": r.status,
                            "summary_id": figures.get(r.id or 0, {}).get("summary_id"),
                            "time_s": figures.get(r.id or 0, {}).get("duration_s"),
                            "distance_m": figures.get(r.id or 0, {}).get("path_length_m"),
                        }
                        for r in mine
                    ],
                    "policy": "robot ratios use the mean of the valid completed runs",
                }
            )
    return overview


# --- views -----------------------------------------------------------------------------------


def _condition_ref(condition: Condition | None) -> ConditionRef | None:
    if condition is None:
        return None
    return ConditionRef(code=condition.code, label=condition.label, kind=condition.kind)


def _markers_by_trial(session: Session, trials: list[Trial]) -> dict[int, list[MarkerPublic]]:
    ids = [t.id for t in trials]
    if not ids:
        return {}
    rows = session.exec(
        select(TrialMarker).where(col(TrialMarker.trial_id).in_(ids)).order_by(col(TrialMarker.at))
    )
    markers: dict[int, list[MarkerPublic]] = {}
    for row in rows:
        assert row.id is not None
        markers.setdefault(row.trial_id, []).append(
            MarkerPublic(id=row.id, kind=row.kind, at=row.at, note=row.note)
        )
    return markers


def trial_public(
    trial: Trial,
    conditions: dict[int, Condition],
    markers: dict[int, list[MarkerPublic]] | None = None,
    corrected: set[int] | None = None,
) -> TrialPublic:
    """The trial as the API shows it; ``corrected``: :func:`corrected_time_trials`."""
    assert trial.id is not None
    return TrialPublic(
        id=trial.id,
        position=trial.position,
        kind=trial.kind,
        scenario=trial.scenario,
        condition=_condition_ref(conditions.get(trial.condition_id or -1)),
        block_index=trial.block_index,
        status=trial.status,
        robot_id=trial.robot_id,
        started_at=trial.started_at,
        ended_at=trial.ended_at,
        human_time_s=trial.human_time_s,
        human_time_corrected=trial.id in (corrected or set()),
        abort_reason=trial.abort_reason,
        repeat_of_id=trial.repeat_of_id,
        valid=trial.valid,
        invalid_reason=trial.invalid_reason,
        notes=trial.notes,
        markers=(markers or {}).get(trial.id, []),
    )


def _questionnaire_state(block: SessionBlock, gives_questionnaires: bool) -> str:
    if not gives_questionnaires:
        return "none"
    if block.status == BlockStatus.awaiting_questionnaire:
        return "due"
    if block.status == BlockStatus.completed:
        return "overridden" if block.override_reason else "submitted"
    return "not_due"


def _trial_label(trial: Trial, conditions: dict[int, Condition]) -> str:
    if trial.kind == TrialKind.human_baseline:
        what = "human-alone baseline"
    else:
        condition = conditions.get(trial.condition_id or -1)
        what = condition.code if condition else "trial"
    repeat = " (repeat)" if trial.repeat_of_id else ""
    return f"{what}, {trial.scenario}{repeat}"


def next_action(
    visit: StudySession,
    trials: list[Trial],
    blocks: list[SessionBlock],
    conditions: dict[int, Condition],
) -> NextAction:
    """The one obvious next step for the experimenter."""
    if visit.status == SessionStatus.planned:
        return NextAction(kind="start_session", label="Start the visit")
    if visit.status == SessionStatus.aborted:
        return NextAction(kind="aborted", label="This visit was aborted")
    if visit.status == SessionStatus.completed:
        return NextAction(kind="done", label="Visit complete")
    running = next((t for t in trials if t.status == TrialStatus.running), None)
    if running is not None:
        label = f"Stop trial: {_trial_label(running, conditions)}"
        return NextAction(kind="stop_trial", label=label, trial_id=running.id)
    waiting = next((b for b in blocks if b.status == BlockStatus.awaiting_questionnaire), None)
    upcoming = next((t for t in trials if t.status == TrialStatus.planned), None)
    if waiting is not None and (
        upcoming is None or (upcoming.block_index or 0) > waiting.block_index
    ):
        code = conditions[waiting.condition_id].code
        return NextAction(
            kind="await_questionnaire",
            label=f"Questionnaire for block {waiting.block_index + 1} ({code}) on the tablet",
            block_id=waiting.id,
        )
    if upcoming is not None:
        label = f"Start trial: {_trial_label(upcoming, conditions)}"
        return NextAction(kind="start_trial", label=label, trial_id=upcoming.id)
    return NextAction(kind="done", label="All trials done")


def session_state(session: Session, *, study: Study, visit: StudySession) -> SessionState:
    (state,) = session_states(session, study=study, visits=[visit])
    return state


def session_states(
    session: Session, *, study: Study, visits: list[StudySession]
) -> list[SessionState]:
    """The whole states of visits of ``study``, in their order, in the same nine statements
    for one visit or a page of the sessions listing (it was nine per visit); only a visit
    with a paired tablet and an open questionnaire, or held answers, reads more."""
    if not visits:
        return []
    ids = [v.id for v in visits]
    participants = {
        p.id: p
        for p in session.exec(
            select(Participant).where(col(Participant.id).in_({v.participant_id for v in visits}))
        )
    }
    trials_of: dict[int | None, list[Trial]] = {i: [] for i in ids}
    for trial in session.exec(
        select(Trial)
        .where(col(Trial.session_id).in_(ids))
        .order_by(col(Trial.position), col(Trial.id))
    ):
        trials_of[trial.session_id].append(trial)
    blocks_of: dict[int | None, list[SessionBlock]] = {i: [] for i in ids}
    for block in session.exec(
        select(SessionBlock)
        .where(col(SessionBlock.session_id).in_(ids))
        .order_by(col(SessionBlock.block_index))
    ):
        blocks_of[block.session_id].append(block)
    every_trial = [t for trials in trials_of.values() for t in trials]
    markers = _markers_by_trial(session, every_trial)
    corrected = corrected_time_trials(session, [t.id for t in every_trial if t.id is not None])
    conditions = conditions_by_id(session, study)
    tablets = tablet_statuses(session, visits=visits)
    return [
        _session_state(
            study=study,
            visit=visit,
            tablet=tablet,
            participant=participants[visit.participant_id],
            trials=trials_of[visit.id],
            blocks=blocks_of[visit.id],
            markers=markers,
            corrected=corrected,
            conditions=conditions,
        )
        for visit, tablet in zip(visits, tablets, strict=True)
    ]


def _session_state(
    *,
    study: Study,
    visit: StudySession,
    tablet: TabletStatus,
    participant: Participant,
    trials: list[Trial],
    blocks: list[SessionBlock],
    markers: dict[int, list[MarkerPublic]],
    corrected: set[int],
    conditions: dict[int, Condition],
) -> SessionState:
    assert visit.id is not None
    gives = _study_gives_questionnaires(study)
    block_views = []
    for block in blocks:
        assert block.id is not None
        condition = _condition_ref(conditions[block.condition_id])
        assert condition is not None
        block_views.append(
            BlockPublic(
                id=block.id,
                block_index=block.block_index,
                condition=condition,
                status=block.status,
                started_at=block.started_at,
                trials_done_at=block.trials_done_at,
                completed_at=block.completed_at,
                override_reason=block.override_reason,
                questionnaire=_questionnaire_state(block, gives),
                trials=[
                    trial_public(t, conditions, markers, corrected)
                    for t in trials
                    if t.block_id == block.id
                ],
            )
        )
    return SessionState(
        id=visit.id,
        study=study.slug,
        status=visit.status,
        participant=participant.code,
        sequence=participant.sequence,
        sequence_row=participant.sequence_row,
        created_at=visit.created_at,
        started_at=visit.started_at,
        ended_at=visit.ended_at,
        notes=visit.notes,
        protocol_sha256=study.protocol_hash,
        baselines=[
            trial_public(t, conditions, markers, corrected)
            for t in trials
            if t.kind == TrialKind.human_baseline
        ],
        blocks=block_views,
        next_action=next_action(visit, trials, blocks, conditions),
        server_time=utcnow(),
        tablet=tablet,
    )
