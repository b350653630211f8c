"""Participants: enrolment with counterbalanced allocation, demographics, withdrawal."""

from __future__ import annotations

import re
from typing import Any

import pandas as pd
import sqlalchemy as sa
from pydantic import ValidationError
from sqlmodel import Session, col, select

from analysis import design
from app.errors import Conflict, InvalidInput, NotFound
from app.models import Participant, ParticipantStatus, SessionStatus, Study, StudySession, User
from app.models.base import Page
from app.models.participant import (
    Demographics,
    ParticipantCreate,
    ParticipantPublic,
    ParticipantUpdate,
)
from app.models.protocol import Protocol
from app.services.audit import record_event, snapshot
from app.services.listing import select_page
from app.services.protocols import study_protocol
from app.services.sessions import open_visit_ids
from hcbench_wire.clock import utcnow

CODE_PATTERN = re.compile(r"^P(\d+)$")
ENROL_ATTEMPTS = 5


def sequence_plan(protocol: Protocol) -> list[tuple[str, ...]]:
    """The rows of the study's counterbalancing plan (condition codes in order)."""
    codes = [c.code for c in protocol.conditions]
    if protocol.design.kind == "random":
        count = protocol.design.count or protocol.target_participants
        return design.build_sequences("random", codes, seed=protocol.design.seed, count=count)
    return design.build_sequences(protocol.design.kind, codes)


def participant_code(number: int) -> str:
    return f"P{number:03d}"


def get_participant(session: Session, study: Study, code: str) -> Participant:
    participant = session.exec(
        select(Participant).where(Participant.study_id == study.id, Participant.code == code)
    ).first()
    if participant is None:
        raise NotFound(f"No participant {code!r} in study {study.slug!r}.")
    return participant


def list_participants(session: Session, study: Study) -> list[Participant]:
    query = (
        select(Participant)
        .where(Participant.study_id == study.id)
        .order_by(col(Participant.enrolled_at), col(Participant.id))
    )
    return list(session.exec(query))


def participants_page(
    session: Session, study: Study, *, limit: int, offset: int = 0
) -> Page[ParticipantPublic]:
    """One page of the study's participants in enrolment order, each with its current visit,
    in two queries and a count whatever the page's size."""
    participants, total = select_page(
        session,
        Participant,
        where=[Participant.study_id == study.id],
        order_by=[col(Participant.enrolled_at), col(Participant.id)],
        limit=limit,
        offset=offset,
    )
    visits = open_visit_ids(session, [p.id for p in participants if p.id is not None])
    items = [
        ParticipantPublic.model_validate({**p.model_dump(), "session_id": visits.get(p.id)})
        for p in participants
    ]
    return Page(items=items, total=int(total))


def _next_code(participants: list[Participant]) -> str:
    numbers = [int(m.group(1)) for p in participants if (m := CODE_PATTERN.match(p.code))]
    return participant_code(max(numbers, default=0) + 1)


def enrol_participant(
    session: Session, *, study: Study, participant_create: ParticipantCreate, actor: User | None
) -> Participant:
    """Enrol with the next pseudonymous code and the next unused row of the sequence plan.

    Policy (docs/design.md): the row with the fewest active participants, lowest index first,
    so rows fill in order and a withdrawn participant's row goes to the next enrolment.
    """
    if study.kind == "simulation":
        raise Conflict(
            f"Study {study.slug!r} is a simulation study: it has robot runs only, no "
            "participants. Enrol participants in a study of kind 'participants'."
        )
    if not participant_create.consent_given:
        raise InvalidInput(
            "Consent is required to enrol: record consent_given=true once the participant has "
            "signed the consent form."
        )
    protocol = study_protocol(study)
    plan = sequence_plan(protocol)
    for _attempt in range(ENROL_ATTEMPTS):
        participants = list_participants(session, study)
        active_rows = [
            p.sequence_row
            for p in participants
            if p.status != ParticipantStatus.withdrawn and p.sequence_row is not None
        ]
        row = design.allocate_next_sequence(active_rows, len(plan))
        now = utcnow()
        participant = Participant(
            study_id=study.id,
            code=_next_code(participants),
            sequence_row=row,
            sequence=list(plan[row]),
            consent_at=now,
            consent_version=participant_create.consent_version or protocol.consent_version,
            enrolled_at=now,
            **participant_create.model_dump(
                include={"age", "gender", "gender_self_description", "robot_experience", "notes"}
            ),
        )
        session.add(participant)
        try:
            session.flush()
        except sa.exc.IntegrityError:
            # Another enrolment took this code at the same moment: recount and retry.
            session.rollback()
            continue
        record_event(
            session,
            actor=actor,
            action="participant.enrol",
            entity_type="participant",
            entity_id=participant.code,
            study_id=study.id,
            after={"code": participant.code, "sequence_row": row, "sequence": list(plan[row])},
        )
        session.commit()
        return participant
    raise Conflict("Could not allocate a participant code (too many concurrent enrolments).")


def update_participant(
    session: Session,
    *,
    study: Study,
    participant: Participant,
    update: ParticipantUpdate,
    actor: User | None,
) -> Participant:
    changes = update.model_dump(exclude_unset=True)
    merged = {
        key: getattr(participant, key)
        for key in ("age", "gender", "gender_self_description", "robot_experience", "notes")
    }
    merged.update(changes)
    if changes.get("gender") and changes["gender"] != "self_described":
        merged.setdefault("gender_self_description", None)
        if "gender_self_description" not in changes:
            merged["gender_self_description"] = None
    try:
        Demographics(**merged)
    except ValidationError as exc:
        message = "; ".join(str(e["msg"]).removeprefix("Value error, ") for e in exc.errors())
        raise InvalidInput(f"Invalid demographics: {message}") from None
    before = snapshot(participant)
    for key, value in merged.items():
        setattr(participant, key, value)
    session.add(participant)
    record_event(
        session,
        actor=actor,
        action="participant.update",
        entity_type="participant",
        entity_id=participant.code,
        study_id=study.id,
        before={k: (before or {}).get(k) for k in changes},
        after={k: merged[k] for k in changes},
    )
    session.commit()
    return participant


def withdraw_participant(
    session: Session, *, study: Study, participant: Participant, reason: str, actor: User | None
) -> Participant:
    """Withdraw: the row is freed for the next enrolment; an unfinished visit is aborted."""
    if participant.status == ParticipantStatus.withdrawn:
        raise Conflict(f"{participant.code} is already withdrawn: {participant.withdrawal_reason}")
    before = {"status": participant.status}
    participant.status = ParticipantStatus.withdrawn
    participant.withdrawn_at = utcnow()
    participant.withdrawal_reason = reason
    session.add(participant)
    open_sessions = session.exec(
        select(StudySession).where(
            StudySession.participant_id == participant.id,
            col(StudySession.status).in_([SessionStatus.planned, SessionStatus.in_progress]),
        )
    )
    for visit in open_sessions:
        visit.status = SessionStatus.aborted
        visit.ended_at = utcnow()
        session.add(visit)
    record_event(
        session,
        actor=actor,
        action="participant.withdraw",
        entity_type="participant",
        entity_id=participant.code,
        study_id=study.id,
        before=before,
        after={"status": "withdrawn", "reason": reason, "freed_row": participant.sequence_row},
    )
    session.commit()
    return participant


def allocation(session: Session, study: Study) -> dict[str, Any]:
    """The allocation table and its balance report (active participants only)."""
    protocol = study_protocol(study)
    plan = sequence_plan(protocol)
    codes = [c.code for c in protocol.conditions]
    # Four columns, not ORM objects: the study page reads this for every view, 2,000 rows deep.
    participants = session.exec(
        select(Participant.code, Participant.status, Participant.sequence_row, Participant.sequence)
        .where(Participant.study_id == study.id)
        .order_by(col(Participant.enrolled_at), col(Participant.id))
    ).all()
    active = [p for p in participants if p.status != ParticipantStatus.withdrawn]
    report = design.balance_report([p.sequence for p in active], codes, plan=plan)
    return {
        "design": protocol.design.kind,
        "design_description": design.DESIGNS[protocol.design.kind],
        "policy": (
            "Each new participant gets the plan row with the fewest active participants "
            "(lowest row first); a withdrawn participant's row goes to the next enrolment."
        ),
        "conditions": codes,
        "plan": [list(row) for row in plan],
        "allocation": [
            {
                "participant": p.code,
                "status": p.status,
                "row": p.sequence_row,
                "sequence": p.sequence,
            }
            for p in participants
        ],
        "balance": report,
    }


def demographics_summary(session: Session, study: Study) -> dict[str, Any]:
    """N, gender counts and age statistics of the participants who did not withdraw."""
    rows = [
        {"age": p.age, "gender": p.gender}
        for p in list_participants(session, study)
        if p.status != ParticipantStatus.withdrawn
    ]
    from analysis.stats import demographics  # pingouin is slow to import; only needed here

    return demographics(pd.DataFrame(rows, columns=["age", "gender"]))
