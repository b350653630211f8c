"""Robot summaries: storing what arrives on the bus, attaching and discarding, listing.

A batch from the bus is stored in one transaction: new summaries (raw text and parsed fields
together), and dead letters for the messages that failed validation. A summary is *assigned*
to its trial when the trial is known and can take it, and otherwise kept *unassigned* with the
reason, for the experimenter to attach or discard. A robot-alone baseline run ends when its
summary arrives: the robot has done its task, and nobody else's time is measured.
"""

from __future__ import annotations

import base64
import hashlib
import math
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from datetime import datetime, timedelta
from typing import Any, Literal, NamedTuple

import sqlalchemy as sa
from sqlalchemy.orm import load_only
from sqlmodel import Session, col, func, select

from analysis.rcm import TrajectorySummary, summarize_trajectory
from app.errors import Conflict, NotFound
from app.models import (
    Robot,
    RobotDeadLetter,
    RobotSummary,
    Study,
    SummaryStatus,
    Trial,
    TrialKind,
    TrialStatus,
    User,
)
from app.models.base import Page
from app.models.robot import (
    RobotDeadLetterDetail,
    RobotDeadLetterPublic,
    RobotSummaryPublic,
    SummaryAttach,
    derived_summary_columns,
)
from app.services.audit import record_event
from app.services.robot_context import study_parameters
from app.services.robots import expected_robots
from app.services.studies import ensure_writable, get_study
from hcbench_wire.schemas import RobotSummaryMessage

DEAD_LETTER_RAW_BYTES = 64 * 1024
"""How much of a rejected payload is kept."""

PREVIEW_CHARS = 300

Outcome = Literal["stored", "duplicate", "rejected"]


@dataclass(frozen=True)
class IncomingSummary:
    """A summary that passed validation, with the exact text it arrived as."""

    key: str
    text: str
    message: RobotSummaryMessage
    received_at: datetime

    @property
    def sha256(self) -> str:
        return hashlib.sha256(self.text.encode()).hexdigest()


@dataclass(frozen=True)
class RejectedMessage:
    """A message that failed validation; ``raw`` is already cut to the stored size."""

    key: str
    robot_id: str | None
    channel: str
    reason: str
    raw: bytes
    raw_size: int
    received_at: datetime
    message_id: str | None = None


@dataclass
class SummaryOutcome:
    """What became of one message: for the robot's ack and the live event."""

    robot_id: str | None
    message_id: str | None
    outcome: Outcome
    summary_id: int | None = None
    status: str | None = None
    trial_id: int | None = None
    study: str = ""
    session_id: int | None = None
    reason: str | None = None
    disagreements: int = 0
    channel: str = "summary"
    ended_trial: bool = False
    """The summary ended its running robot-alone baseline run."""


# --------------------------------------------------------------------------------------------
# Recomputing from the trajectory, and comparing with the robot's figures
# --------------------------------------------------------------------------------------------

# (absolute, relative) tolerance: the left-endpoint integration of docs/metrics.md may differ
# from a robot's own by about one sample interval at each entry into or exit from a zone.
TOLERANCES: dict[str, tuple[float, float]] = {
    "duration_s": (0.1, 0.01),
    "path_length_m": (0.05, 0.02),
    "social_time_s": (0.2, 0.05),
    "hazard_time_s": (0.2, 0.05),
    "min_distance_m": (0.05, 0.0),
    "near_speed_samples.count": (2, 0.1),
    "near_speed_samples.mean_mps": (0.02, 0.0),
}


def _differs(name: str, reported: float | None, computed: float | None) -> bool:
    if reported is None or computed is None:
        return (reported is None) != (computed is None)
    absolute, relative = TOLERANCES[name]
    return abs(reported - computed) > max(absolute, relative * abs(computed))


def _mean(values: Sequence[float]) -> float | None:
    return math.fsum(values) / len(values) if values else None


def compare_figures(
    message: RobotSummaryMessage, computed: TrajectorySummary
) -> list[dict[str, Any]]:
    """The reported figures that differ from the recomputed ones beyond :data:`TOLERANCES`."""
    found: list[dict[str, Any]] = []

    def check(name: str, reported: Any, recomputed: Any, tolerance: str | None = None) -> None:
        if _differs(tolerance or name, reported, recomputed):
            found.append({"field": name, "reported": reported, "computed": recomputed})

    check("duration_s", message.duration_s, computed.duration_s)
    check("path_length_m", message.path_length_m, computed.path_length_m)
    reported_people = {p.track_id: p for p in message.people}
    computed_people = {p.track_id: p for p in computed.people}
    only_reported = sorted(set(reported_people) - set(computed_people))
    only_computed = sorted(set(computed_people) - set(reported_people))
    if only_reported or only_computed:
        found.append({"field": "people", "reported": only_reported, "computed": only_computed})
    for track_id in sorted(set(reported_people) & set(computed_people)):
        mine, theirs = computed_people[track_id], reported_people[track_id]
        for name in ("social_time_s", "hazard_time_s", "min_distance_m"):
            reported_value, computed_value = getattr(theirs, name), getattr(mine, name)
            check(f"people[{track_id}].{name}", reported_value, computed_value, name)
    speeds, recomputed_speeds = message.near_speed_samples_mps, computed.near_speed_samples_mps
    check("near_speed_samples.count", len(speeds), len(recomputed_speeds))
    check("near_speed_samples.mean_mps", _mean(speeds), _mean(recomputed_speeds))
    return found


def recompute(
    message: RobotSummaryMessage, study: Study
) -> tuple[dict[str, Any] | None, list[dict[str, Any]]]:
    """The figures recomputed from the message's trajectory with the study's thresholds."""
    if message.trajectory is None:
        return None, []
    parameters = study_parameters(study)
    try:
        summary = summarize_trajectory(
            message.trajectory.robot,
            message.trajectory.people,
            d_safe=parameters.d_safe_m,
            d_social=parameters.d_social_m,
        )
    except ValueError as exc:
        return None, [{"field": "trajectory", "reported": None, "computed": str(exc)}]
    computed = {
        **summary.to_dict(),
        "d_safe_m": parameters.d_safe_m,
        "d_social_m": parameters.d_social_m,
    }
    return computed, compare_figures(message, summary)


def effective_figures(summary: RobotSummary) -> dict[str, Any]:
    """The figures the metrics use: recomputed from the trajectory when there was one."""
    figures: dict[str, Any] = {
        "collisions": summary.collisions,
        "v_max_mps": summary.v_max_mps,
        "duration_s": summary.duration_s,
        "path_length_m": summary.path_length_m,
        "people": summary.people,
        "near_speed_samples_mps": summary.near_speed_samples_mps,
        "source": "reported",
    }
    if summary.computed:
        for name in ("duration_s", "path_length_m", "people", "near_speed_samples_mps"):
            figures[name] = summary.computed[name]
        figures["source"] = "trajectory"
    return figures


# --------------------------------------------------------------------------------------------
# Storing a batch from the bus
# --------------------------------------------------------------------------------------------


@dataclass
class _Placement:
    """Trials, studies and taken trials for one batch, loaded with a few queries."""

    trials: dict[int, Trial] = field(default_factory=dict)
    running: dict[str, Trial] = field(default_factory=dict)
    studies: dict[int, Study] = field(default_factory=dict)
    taken: dict[int, int] = field(default_factory=dict)

    @classmethod
    def load(cls, session: Session, items: Sequence[IncomingSummary]) -> _Placement:
        placement = cls()
        named = {i.message.trial_id for i in items if i.message.trial_id is not None}
        if named:
            query = select(Trial).where(col(Trial.id).in_(named))
            placement.trials = {t.id: t for t in session.exec(query) if t.id is not None}
        robots = {i.message.robot_id for i in items if i.message.trial_id is None}
        if robots:
            query = select(Trial).where(
                col(Trial.robot_id).in_(robots), Trial.status == TrialStatus.running
            )
            for trial in session.exec(query):
                assert trial.robot_id is not None and trial.id is not None
                placement.running[trial.robot_id] = trial
                placement.trials[trial.id] = trial
        if placement.trials:
            study_ids = {t.study_id for t in placement.trials.values()}
            query = select(Study).where(col(Study.id).in_(study_ids))
            placement.studies = {s.id: s for s in session.exec(query) if s.id is not None}
            placement.taken = _assigned_summaries(session, placement.trials)
        return placement

    def trial_for(self, message: RobotSummaryMessage) -> tuple[Trial | None, str | None]:
        """The trial to attach the summary to, or None and the reason it stays unassigned."""
        if message.trial_id is None:
            trial = self.running.get(message.robot_id)
            if trial is None:
                return None, (
                    f"trial_id was null and robot {message.robot_id!r} was running no trial "
                    "when the summary arrived; attach it to its trial"
                )
        else:
            trial = self.trials.get(message.trial_id)
            if trial is None:
                return None, f"trial {message.trial_id} does not exist"
        reason = refusal(trial, message.robot_id)
        study = self.studies.get(trial.study_id)
        if reason is None and study is not None and study.archived_at is not None:
            reason = (
                f"trial {trial.id} belongs to study {study.slug!r}, which is archived; restore "
                "the study, then attach this summary"
            )
        if reason is None and trial.id in self.taken:
            reason = (
                f"trial {trial.id} already has summary #{self.taken[trial.id]}; attach this one "
                "with replace=true to use it instead"
            )
        return (None, reason) if reason else (trial, None)


def _assigned_summaries(session: Session, trials: Iterable[int]) -> dict[int, int]:
    query = select(RobotSummary.trial_id, RobotSummary.id).where(
        col(RobotSummary.trial_id).in_(list(trials)),
        RobotSummary.status == SummaryStatus.assigned,
    )
    return {trial_id: summary_id for trial_id, summary_id in session.exec(query)}


def refusal(trial: Trial, robot_id: str) -> str | None:
    """Why a summary from ``robot_id`` cannot go on ``trial``, or None if it can."""
    if trial.kind == TrialKind.human_baseline:
        return f"trial {trial.id} is a human baseline; it has no robot"
    if trial.robot_id != robot_id:
        runner = repr(trial.robot_id) if trial.robot_id else "no robot"
        return f"trial {trial.id} is run by {runner}, not by {robot_id!r}"
    if trial.status == TrialStatus.planned:
        return f"trial {trial.id} has not been started"
    return None


def _summary_values(item: IncomingSummary) -> dict[str, Any]:
    """A new summary's columns (all but the id) as the bus's batch insert writes them."""
    message = item.message
    return {
        "message_id": str(message.message_id),
        "robot_id": message.robot_id,
        "received_at": item.received_at,
        "status": SummaryStatus.unassigned,
        "status_reason": None,
        "trial_id": None,
        "study_id": None,
        "reported_trial_id": message.trial_id,
        "started_at": message.started_at,
        "ended_at": message.ended_at,
        "duration_s": message.duration_s,
        "path_length_m": message.path_length_m,
        "collisions": message.collisions,
        "v_max_mps": message.v_max_mps,
        "people": [person.model_dump() for person in message.people],
        "near_speed_samples_mps": list(message.near_speed_samples_mps),
        "has_trajectory": message.trajectory is not None,
        "computed": None,
        "disagreements": [],
        "payload_sha256": item.sha256,
        "raw_payload": item.text,
    }


# Built once: the bus runs it for every batch. RETURNING in parameter order gives each row's
# id, as the flush did (on SQLite that is still one INSERT per row, run by SQLAlchemy's
# "insertmanyvalues" without any Python object per row).
_INSERT_SUMMARIES = sa.insert(RobotSummary).returning(
    col(RobotSummary.id), sort_by_parameter_order=True
)


def _insert_summaries(session: Session, rows: list[dict[str, Any]]) -> list[int]:
    """Insert new summaries in one executemany; their ids, in the order of ``rows``.

    Not through the unit of work: building a RobotSummary (SQLModel sets each of its 35
    fields through SQLAlchemy's and pydantic's attribute machinery) and flushing it cost
    more than the row's insert itself. The columns the model's write hooks derive (the
    sample count, the trial figures) come from the same function the hooks call.
    """
    if not rows:
        return []
    for row in rows:
        row.update(derived_summary_columns(row))
    return list(session.exec(_INSERT_SUMMARIES, params=rows).scalars())


def _storable(text: str) -> str:
    """Text PostgreSQL can store: a refused message may carry NUL characters anywhere."""
    return text.replace("\x00", "\ufffd")


def _dead_letter_row(item: RejectedMessage) -> RobotDeadLetter:
    return RobotDeadLetter(
        key=_storable(item.key[:500]),
        robot_id=_storable(item.robot_id) if item.robot_id else item.robot_id,
        channel=item.channel[:16],
        reason=_storable(item.reason),
        raw=item.raw[:DEAD_LETTER_RAW_BYTES],
        raw_size=item.raw_size,
        received_at=item.received_at,
    )


class _Known(NamedTuple):
    summary_id: int | None
    sha256: str
    status: str | None
    trial_id: int | None


def _split_duplicates(
    session: Session, items: Sequence[IncomingSummary]
) -> tuple[list[IncomingSummary], list[SummaryOutcome], list[RejectedMessage]]:
    """New summaries; outcomes for resent ones; dead letters for ids reused with new content."""
    ids = {str(i.message.message_id) for i in items}
    known: dict[str, _Known] = {}
    if ids:
        query = select(
            RobotSummary.message_id,
            RobotSummary.id,
            RobotSummary.payload_sha256,
            RobotSummary.status,
            RobotSummary.trial_id,
        ).where(col(RobotSummary.message_id).in_(ids))
        known = {row[0]: _Known(*row[1:]) for row in session.exec(query)}
    fresh: list[IncomingSummary] = []
    outcomes: list[SummaryOutcome] = []
    reused: list[RejectedMessage] = []
    for item in items:
        message_id = str(item.message.message_id)
        earlier = known.get(message_id)
        if earlier is None:
            # First time seen: later copies in this batch are duplicates of this one.
            known[message_id] = _Known(None, item.sha256, None, None)
            fresh.append(item)
        elif earlier.sha256 != item.sha256:
            reused.append(_reused_id(item, earlier.summary_id))
        else:
            outcomes.append(
                SummaryOutcome(
                    robot_id=item.message.robot_id,
                    message_id=message_id,
                    outcome="duplicate",
                    summary_id=earlier.summary_id,
                    status=earlier.status,
                    trial_id=earlier.trial_id,
                )
            )
    return fresh, outcomes, reused


def _reused_id(item: IncomingSummary, summary_id: int | None) -> RejectedMessage:
    earlier = f"summary #{summary_id}" if summary_id else "an earlier message"
    raw = item.text.encode()
    return RejectedMessage(
        key=item.key,
        robot_id=item.message.robot_id,
        channel="summary",
        reason=(
            f"message_id {item.message.message_id} was already used by {earlier} with "
            "different content; give every run a fresh UUID"
        ),
        raw=raw[:DEAD_LETTER_RAW_BYTES],
        raw_size=len(raw),
        received_at=item.received_at,
        message_id=str(item.message.message_id),
    )


def _rejected_outcome(item: RejectedMessage) -> SummaryOutcome:
    return SummaryOutcome(
        robot_id=item.robot_id,
        message_id=item.message_id,
        outcome="rejected",
        reason=item.reason,
        channel=item.channel,
    )


def store_incoming(
    session: Session,
    *,
    summaries: Sequence[IncomingSummary] = (),
    rejected: Sequence[RejectedMessage] = (),
) -> list[SummaryOutcome]:
    """Store a batch from the bus in one transaction; one outcome per message, rejected first."""
    fresh, duplicates, reused = _split_duplicates(session, summaries)
    dead = [*rejected, *reused]
    outcomes = [_rejected_outcome(item) for item in dead]
    session.add_all([_dead_letter_row(item) for item in dead])
    placement = _Placement.load(session, fresh)
    stored: list[tuple[dict[str, Any], Trial | None]] = []
    for item in fresh:
        row = _summary_values(item)
        trial, reason = placement.trial_for(item.message)
        if trial is None:
            row["status_reason"] = reason
        else:
            assert trial.id is not None
            study = placement.studies[trial.study_id]
            row["status"], row["trial_id"], row["study_id"] = (
                SummaryStatus.assigned,
                trial.id,
                study.id,
            )
            row["computed"], row["disagreements"] = recompute(item.message, study)
            placement.taken[trial.id] = -1  # a second summary for it in this batch waits
        stored.append((row, trial))
    session.flush()  # the dead letters
    summary_ids = _insert_summaries(session, [row for row, _ in stored])
    for (row, trial), summary_id in zip(stored, summary_ids, strict=True):
        ended = False
        if trial is not None and trial.id is not None:
            placement.taken[trial.id] = summary_id
            ended = _end_baseline_run(
                session, trial, summary_id, robot_id=row["robot_id"], at=row["received_at"]
            )
        outcomes.append(
            SummaryOutcome(
                robot_id=row["robot_id"],
                message_id=row["message_id"],
                outcome="stored",
                summary_id=summary_id,
                status=row["status"],
                trial_id=row["trial_id"],
                study=placement.studies[trial.study_id].slug if trial else "",
                session_id=trial.session_id if trial else None,
                reason=row["status_reason"],
                disagreements=len(row["disagreements"]),
                ended_trial=ended,
            )
        )
    # A copy resent within this batch points at the row its first copy just became.
    by_message = {o.message_id: o for o in outcomes if o.outcome == "stored"}
    for duplicate in duplicates:
        first = by_message.get(duplicate.message_id)
        if duplicate.summary_id is None and first is not None:
            duplicate.summary_id, duplicate.status = first.summary_id, first.status
            duplicate.trial_id = first.trial_id
    outcomes.extend(duplicates)
    session.commit()
    return outcomes


def _end_baseline_run(
    session: Session, trial: Trial, summary_id: int, *, robot_id: str, at: datetime
) -> bool:
    """End a running robot-alone baseline run now that its summary is here; True if it ended.

    T^r and D^r come from the summary, so the run is over when it arrives; waiting for the
    experimenter's Stop would only hold the robot up. Visit trials keep running until Stop:
    the participant's time T^h_r is the start-stop interval.
    """
    if trial.kind != TrialKind.robot_baseline or trial.status != TrialStatus.running:
        return False
    before = {"status": trial.status, "ended_at": None}
    trial.status, trial.ended_at = TrialStatus.completed, at
    session.add(trial)
    record_event(
        session,
        actor=f"robot:{robot_id}",
        action="trial.stop",
        entity_type="trial",
        entity_id=trial.id,
        study_id=trial.study_id,
        before=before,
        after={
            "status": trial.status,
            "ended_at": trial.ended_at.isoformat(),
            "ended_by": f"robot summary #{summary_id}",
        },
    )
    return True


# --------------------------------------------------------------------------------------------
# The experimenter: attach, discard
# --------------------------------------------------------------------------------------------


def get_summary(session: Session, summary_id: int) -> RobotSummary:
    summary = session.get(RobotSummary, summary_id)
    if summary is None:
        raise NotFound(
            f"No robot summary #{summary_id}; GET /api/robot-summaries lists the summaries."
        )
    return summary


def _state(summary: RobotSummary) -> dict[str, Any]:
    return {
        "status": summary.status,
        "trial_id": summary.trial_id,
        "status_reason": summary.status_reason,
    }


def _audit(
    session: Session,
    summary: RobotSummary,
    *,
    action: str,
    actor: User,
    before: dict[str, Any],
    study_id: int | None,
) -> None:
    record_event(
        session,
        actor=actor,
        action=f"robot_summary.{action}",
        entity_type="robot_summary",
        entity_id=summary.id,
        study_id=study_id,
        before=before,
        after=_state(summary),
    )


def _refuse_if_archived(session: Session, study_id: int) -> None:
    # Summaries are reached by their id, not through a study's path, so the study load
    # dependency's read-only rule is repeated here.
    study = session.get(Study, study_id)
    if study is not None:
        ensure_writable(study)


def attach_summary(
    session: Session, *, summary_id: int, attach: SummaryAttach, actor: User
) -> RobotSummary:
    """Put a summary on a trial (recomputing its figures with that study's thresholds)."""
    summary = get_summary(session, summary_id)
    trial = session.get(Trial, attach.trial_id)
    if trial is None:
        raise NotFound(f"No trial {attach.trial_id}; check the trial id on the session page.")
    if summary.status == SummaryStatus.assigned and summary.trial_id == trial.id:
        return summary
    reason = refusal(trial, summary.robot_id)
    if reason is not None:
        raise Conflict(f"Cannot attach summary #{summary.id}: {reason}.")
    for study_id in {trial.study_id, summary.study_id} - {None}:
        _refuse_if_archived(session, study_id)
    current = _assigned_summaries(session, [attach.trial_id]).get(attach.trial_id)
    if current is not None:
        if not attach.replace:
            raise Conflict(
                f"Trial {trial.id} already has summary #{current}; send replace=true to "
                f"attach #{summary.id} instead (#{current} goes back to unassigned)."
            )
        _unassign(session, get_summary(session, current), summary, actor)
    study = session.get(Study, trial.study_id)
    assert study is not None
    before = _state(summary)
    summary.status, summary.status_reason = SummaryStatus.assigned, None
    summary.trial_id, summary.study_id = trial.id, study.id
    message = RobotSummaryMessage.model_validate_json(summary.raw_payload)
    summary.computed, summary.disagreements = recompute(message, study)
    session.add(summary)
    _audit(session, summary, action="attach", actor=actor, before=before, study_id=study.id)
    session.commit()
    return summary


def _unassign(session: Session, replaced: RobotSummary, by: RobotSummary, actor: User) -> None:
    before = _state(replaced)
    study_id = replaced.study_id
    replaced.status = SummaryStatus.unassigned
    replaced.status_reason = f"replaced on trial {replaced.trial_id} by summary #{by.id}"
    replaced.trial_id = replaced.study_id = None
    replaced.computed, replaced.disagreements = None, []
    session.add(replaced)
    session.flush()
    _audit(session, replaced, action="unassign", actor=actor, before=before, study_id=study_id)


def discard_summary(session: Session, *, summary_id: int, reason: str, actor: User) -> RobotSummary:
    """Set a summary aside (kept, never used in metrics); its trial loses it."""
    summary = get_summary(session, summary_id)
    if summary.status == SummaryStatus.discarded:
        raise Conflict(
            f"Summary #{summary.id} is already discarded ({summary.status_reason}); attach it "
            "to a trial to use it again."
        )
    if summary.study_id is not None:
        _refuse_if_archived(session, summary.study_id)
    before = _state(summary)
    summary.status, summary.status_reason = SummaryStatus.discarded, reason
    session.add(summary)
    _audit(
        session, summary, action="discard", actor=actor, before=before, study_id=summary.study_id
    )
    session.commit()
    return summary


# --------------------------------------------------------------------------------------------
# Listing
# --------------------------------------------------------------------------------------------


_COPIED_FIELDS = RobotSummaryPublic.model_fields.keys() - {"study", "near_speed_samples"}


# What a listing loads: the public fields and the sample count, never the samples or raw text.
_LISTED_COLUMNS = [getattr(RobotSummary, name) for name in sorted(_COPIED_FIELDS)] + [
    RobotSummary.near_speed_sample_count
]


def summary_public(summary: RobotSummary, study_slug: str | None) -> RobotSummaryPublic:
    """The API view of a stored summary (without its raw text)."""
    return RobotSummaryPublic(
        **{name: getattr(summary, name) for name in _COPIED_FIELDS},
        study=study_slug,
        near_speed_samples=summary.near_speed_sample_count,
    )


def summary_with_study(session: Session, summary: RobotSummary) -> RobotSummaryPublic:
    study = session.get(Study, summary.study_id) if summary.study_id else None
    return summary_public(summary, study.slug if study else None)


def list_summaries(
    session: Session,
    *,
    robot: str | None = None,
    study: str | None = None,
    status: SummaryStatus | None = None,
    limit: int = 100,
    offset: int = 0,
) -> Page[RobotSummaryPublic]:
    """Stored summaries, newest first, assigned or not: one page and the number matching.

    Two statements whatever the page size; the speed samples and raw text are never read
    (the count is a column).
    """
    filters: list[Any] = []
    if robot is not None:
        filters.append(RobotSummary.robot_id == robot)
    if study is not None:
        filters.append(RobotSummary.study_id == get_study(session, study).id)
    if status is not None:
        filters.append(RobotSummary.status == status)
    total = session.exec(select(func.count()).select_from(RobotSummary).where(*filters)).one()
    query = (
        select(RobotSummary, Study.slug)
        .outerjoin(Study, col(Study.id) == col(RobotSummary.study_id))
        .where(*filters)
        .options(load_only(*_LISTED_COLUMNS, raiseload=True))
        .order_by(col(RobotSummary.received_at).desc(), col(RobotSummary.id).desc())
    )
    rows = session.exec(query.offset(offset).limit(limit))
    return Page([summary_public(summary, slug) for summary, slug in rows], int(total))


def _dead_letter_fields(letter: RobotDeadLetter) -> dict[str, Any]:
    assert letter.id is not None
    return {
        "id": letter.id,
        "key": letter.key,
        "robot_id": letter.robot_id,
        "channel": letter.channel,
        "reason": letter.reason,
        "raw_size": letter.raw_size,
        "stored_bytes": len(letter.raw),
        "preview": letter.raw[: PREVIEW_CHARS * 4].decode("utf-8", "replace")[:PREVIEW_CHARS],
        "received_at": letter.received_at,
    }


def list_dead_letters(
    session: Session,
    *,
    robot: str | None = None,
    channel: str | None = None,
    limit: int = 100,
    offset: int = 0,
) -> list[RobotDeadLetterPublic]:
    """Rejected messages, newest first, with their reasons."""
    query = select(RobotDeadLetter)
    if robot is not None:
        query = query.where(RobotDeadLetter.robot_id == robot)
    if channel is not None:
        query = query.where(RobotDeadLetter.channel == channel)
    query = query.order_by(col(RobotDeadLetter.received_at).desc(), col(RobotDeadLetter.id).desc())
    rows = session.exec(query.offset(offset).limit(limit))
    return [RobotDeadLetterPublic(**_dead_letter_fields(letter)) for letter in rows]


def get_dead_letter(session: Session, letter_id: int) -> RobotDeadLetterDetail:
    letter = session.get(RobotDeadLetter, letter_id)
    if letter is None:
        raise NotFound(
            f"No dead letter #{letter_id}; GET /api/robot-dead-letters lists the rejected ones."
        )
    return RobotDeadLetterDetail(
        **_dead_letter_fields(letter), raw_base64=base64.b64encode(letter.raw).decode()
    )


def count_dead_letters(session: Session) -> int:
    return int(session.exec(select(func.count()).select_from(RobotDeadLetter)).one())


# --------------------------------------------------------------------------------------------
# Bounded dead letters: caps, retention, and an allowance no sender can multiply
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class DeadLetterLimits:
    """How much the dead-letter table keeps: rows, stored raw bytes, and for how long."""

    max_rows: int
    max_bytes: int
    retention: timedelta


@dataclass(frozen=True)
class DeadLetterPrune:
    """What one prune deleted and what the table holds after it."""

    expired: int
    over_cap: int
    rows: int
    stored_bytes: int


def prune_dead_letters(
    session: Session, *, limits: DeadLetterLimits, now: datetime
) -> DeadLetterPrune:
    """Delete dead letters older than the retention, then the oldest beyond either cap; commits.

    The newest letters are kept: the first row (newest first) past ``max_rows``, or at which
    the stored bytes (``raw``) summed from the newest pass ``max_bytes``, goes with every
    older one. Three statements whatever the table holds (a window query, two deletes).
    """
    received_at, letter_id = col(RobotDeadLetter.received_at), col(RobotDeadLetter.id)
    expired = session.exec(sa.delete(RobotDeadLetter).where(received_at < now - limits.retention))
    newest_first = (received_at.desc(), letter_id.desc())
    ranked = select(
        letter_id.label("id"),
        received_at.label("received_at"),
        func.row_number().over(order_by=newest_first).label("n"),
        func.sum(func.length(col(RobotDeadLetter.raw))).over(order_by=newest_first).label("kept"),
    ).subquery()
    first_over = session.exec(
        select(ranked.c.id, ranked.c.received_at)
        .where(sa.or_(ranked.c.n > limits.max_rows, ranked.c.kept > limits.max_bytes))
        .order_by(ranked.c.n)
        .limit(1)
    ).first()
    over_cap = 0
    if first_over is not None:
        oldest_kept_id, at = first_over
        older = sa.or_(received_at < at, sa.and_(received_at == at, letter_id <= oldest_kept_id))
        over_cap = session.exec(sa.delete(RobotDeadLetter).where(older)).rowcount
    rows, stored = session.exec(
        select(func.count(), func.coalesce(func.sum(func.length(col(RobotDeadLetter.raw))), 0))
    ).one()
    session.commit()
    return DeadLetterPrune(
        expired=expired.rowcount, over_cap=over_cap, rows=int(rows), stored_bytes=int(stored)
    )


def registered_robot_ids(session: Session) -> set[str]:
    """Robots in the registry or named by a study protocol: the ones with an allowance of
    their own in :class:`DeadLetterAllowance`."""
    return set(session.exec(select(Robot.robot_id))) | set(expected_robots(session))


class DeadLetterAllowance:
    """How many refused messages per minute become dead letters: ``per_minute`` for each
    registered robot, and ``per_minute`` shared by every robot id that is not registered.

    Anyone on the bus can write any robot id into a key, so a limit per claimed id gives
    2,000 made-up ids 2,000 allowances; ids nobody registered (see
    :func:`registered_robot_ids`) therefore share one. A token bucket per key: a full
    minute's worth may come at once, then ``per_minute / 60`` a second. Thread-safe.
    """

    def __init__(self, per_minute: float, *, clock: Callable[[], float] = time.monotonic) -> None:
        self.per_minute = per_minute
        self.refused = 0
        """Dead letters not written because their sender was over its allowance."""
        self._clock = clock
        self._registered: frozenset[str] = frozenset()
        self._buckets: dict[str | None, tuple[float, float]] = {}  # key -> (tokens, when)
        self._lock = threading.Lock()

    def register(self, robot_ids: Iterable[str]) -> None:
        """Replace the set of registered robots (the others share the common allowance)."""
        registered = frozenset(robot_ids)
        with self._lock:
            self._registered = registered
            self._buckets = {k: v for k, v in self._buckets.items() if k is None or k in registered}

    def allow(self, robot_id: str | None) -> bool:
        """True when a dead letter from this robot id may be written (and counts it)."""
        now = self._clock()
        with self._lock:
            key = robot_id if robot_id in self._registered else None
            tokens, at = self._buckets.get(key, (self.per_minute, now))
            tokens = min(self.per_minute, tokens + (now - at) * self.per_minute / 60)
            if tokens < 1:
                self._buckets[key] = (tokens, now)
                self.refused += 1
                return False
            self._buckets[key] = (tokens - 1, now)
            return True
