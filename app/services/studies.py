"""Studies: creation from a template or a protocol, protocol edits, freezing, versions."""

from __future__ import annotations

from typing import Any, Literal

from sqlmodel import Session, col, func, select

from app.errors import Conflict, InvalidInput, NotFound
from app.models import (
    Condition,
    Participant,
    ParticipantStatus,
    Response,
    RobotSummary,
    SessionStatus,
    Study,
    StudySession,
    Trial,
    TrialStatus,
    User,
)
from app.models.protocol import Protocol
from app.models.study import ConditionPublic, StudyCreate, StudyPublic, StudyVersionCreate
from app.services.audit import record_event
from app.services.protocols import load_template, study_protocol, validate_protocol
from hcbench_wire.clock import utcnow

DEFAULT_TEMPLATE = "carton-task"


def get_study(session: Session, slug: str) -> Study:
    study = session.exec(select(Study).where(Study.slug == slug)).first()
    if study is None:
        raise NotFound(f"No study with slug {slug!r}; GET /api/studies lists the studies.")
    return study


ArchivedFilter = Literal["exclude", "include", "only"]


def list_studies(session: Session, *, archived: ArchivedFilter = "exclude") -> list[Study]:
    """Studies oldest first; archived ones only when asked for (``include`` or ``only``)."""
    query = select(Study)
    if archived == "exclude":
        query = query.where(col(Study.archived_at).is_(None))
    elif archived == "only":
        query = query.where(col(Study.archived_at).is_not(None))
    return list(session.exec(query.order_by(col(Study.created_at), col(Study.id))))


def archived_count(session: Session) -> int:
    query = select(func.count()).select_from(Study).where(col(Study.archived_at).is_not(None))
    return session.exec(query).one()


def ensure_writable(study: Study) -> None:
    """Refuse a change to an archived study's data (the one wording, for API and tablet)."""
    if study.archived_at is not None:
        raise Conflict(
            f"Study {study.slug!r} was archived on {study.archived_at:%Y-%m-%d %H:%M} UTC and is "
            "read-only; restore it to change it (Restore on its study page, or "
            f"POST /api/studies/{study.slug}/restore)."
        )


def study_conditions(session: Session, study: Study) -> list[Condition]:
    query = (
        select(Condition)
        .where(Condition.study_id == study.id)
        .order_by(col(Condition.position), col(Condition.id))
    )
    return list(session.exec(query))


def conditions_by_id(session: Session, study: Study) -> dict[int, Condition]:
    return {c.id: c for c in study_conditions(session, study) if c.id is not None}


def protocol_for_create(study_create: StudyCreate) -> Protocol:
    """The protocol a creation request describes: a document, or a template with overrides."""
    if study_create.protocol is not None and study_create.template is not None:
        raise InvalidInput("Give either 'template' or 'protocol', not both.")
    if study_create.protocol is not None:
        base = validate_protocol(study_create.protocol)
    else:
        base = load_template(study_create.template or DEFAULT_TEMPLATE)
    overrides = {
        "name": study_create.name,
        "description": study_create.description,
        "target_participants": study_create.target_participants,
        "conditions": study_create.conditions,
    }
    changes = {key: value for key, value in overrides.items() if value is not None}
    if not changes:
        return base
    document = base.document()
    document.update(
        {
            k: [c.model_dump(mode="json") for c in v] if k == "conditions" else v
            for k, v in changes.items()
        }
    )
    return validate_protocol(document)


def _ensure_slug_free(session: Session, slug: str) -> None:
    if session.exec(select(Study).where(Study.slug == slug)).first() is not None:
        raise Conflict(f"A study with slug {slug!r} already exists; choose another.")


def _sync_conditions(session: Session, study: Study, protocol: Protocol) -> None:
    for existing in study_conditions(session, study):
        session.delete(existing)
    session.flush()
    for position, spec in enumerate(protocol.conditions):
        session.add(
            Condition(
                study_id=study.id,
                code=spec.code,
                label=spec.label,
                description=spec.description,
                kind=spec.kind,
                position=position,
            )
        )


def _apply_protocol(study: Study, protocol: Protocol) -> None:
    study.protocol = protocol.document()
    study.name = protocol.name
    study.description = protocol.description
    study.target_participants = protocol.target_participants


def create_study_with_protocol(
    session: Session,
    *,
    slug: str,
    protocol: Protocol,
    actor: User | None,
    previous: Study | None = None,
) -> Study:
    _ensure_slug_free(session, slug)
    study = Study(
        slug=slug,
        name=protocol.name,
        created_by_id=actor.id if actor else None,
        version=previous.version + 1 if previous else 1,
        previous_version_id=previous.id if previous else None,
    )
    _apply_protocol(study, protocol)
    session.add(study)
    session.flush()
    _sync_conditions(session, study, protocol)
    record_event(
        session,
        actor=actor,
        action="study.new_version" if previous else "study.create",
        entity_type="study",
        entity_id=study.id,
        study_id=study.id,
        before={"previous_version": previous.slug} if previous else None,
        after={
            "slug": slug,
            "version": study.version,
            "conditions": [c.code for c in protocol.conditions],
            "protocol_sha256": protocol.sha256(),
        },
    )
    session.commit()
    return study


def create_study(session: Session, *, study_create: StudyCreate, actor: User | None) -> Study:
    protocol = protocol_for_create(study_create)
    study = create_study_with_protocol(
        session, slug=study_create.slug, protocol=protocol, actor=actor
    )
    if study_create.kind != study.kind:
        study.kind = study_create.kind  # a simulation study: robot runs only (issue 18)
        session.add(study)
        session.commit()
    return study


def enrolled_count(session: Session, study: Study) -> int:
    query = select(func.count()).select_from(Participant).where(Participant.study_id == study.id)
    return session.exec(query).one()


def _design_fingerprint(protocol: Protocol) -> tuple[object, ...]:
    return (
        [c.code for c in protocol.conditions],
        [(s.code, s.waypoints) for s in protocol.scenarios],
        protocol.design.model_dump(),
    )


def replace_protocol(
    session: Session, *, study: Study, protocol: Protocol, actor: User | None
) -> Study:
    """Edit a study's protocol before it is frozen."""
    if study.frozen_at is not None:
        raise Conflict(
            f"The protocol of {study.slug!r} is frozen since its first session started "
            f"(sha256 {study.protocol_hash}); create a new version with "
            f"POST /api/studies/{study.slug}/versions."
        )
    current = study_protocol(study)
    if enrolled_count(session, study) and _design_fingerprint(current) != _design_fingerprint(
        protocol
    ):
        raise Conflict(
            "Participants are enrolled, and their condition orders and session plans depend on "
            "the conditions, scenarios and design: those cannot change now. Edit other fields, "
            "or create a new version of the study."
        )
    before = {"protocol_sha256": current.sha256()}
    _apply_protocol(study, protocol)
    session.add(study)
    if [c.model_dump() for c in current.conditions] != [
        c.model_dump() for c in protocol.conditions
    ]:
        _sync_conditions(session, study, protocol)
    record_event(
        session,
        actor=actor,
        action="study.protocol_replace",
        entity_type="study",
        entity_id=study.id,
        study_id=study.id,
        before=before,
        after={"protocol_sha256": protocol.sha256()},
    )
    session.commit()
    return study


def freeze_protocol(session: Session, *, study: Study, actor: User | None) -> bool:
    """Freeze the protocol (first session start); True when this call froze it.

    Adds to the caller's transaction; the caller commits.
    """
    if study.frozen_at is not None:
        return False
    protocol = study_protocol(study)
    study.frozen_at = utcnow()
    study.protocol_hash = protocol.sha256()
    session.add(study)
    record_event(
        session,
        actor=actor,
        action="study.protocol_freeze",
        entity_type="study",
        entity_id=study.id,
        study_id=study.id,
        after={"protocol_sha256": study.protocol_hash},
    )
    return True


def create_new_version(
    session: Session, *, study: Study, version_create: StudyVersionCreate, actor: User | None
) -> Study:
    protocol = (
        validate_protocol(version_create.protocol)
        if version_create.protocol is not None
        else study_protocol(study)
    )
    base_slug = study.slug.rsplit("-v", 1)[0] if study.version > 1 else study.slug
    slug = version_create.slug or f"{base_slug}-v{study.version + 1}"
    return create_study_with_protocol(
        session, slug=slug, protocol=protocol, actor=actor, previous=study
    )


def completed_sessions_count(session: Session, study: Study) -> int:
    query = (
        select(func.count())
        .select_from(StudySession)
        .where(StudySession.study_id == study.id, StudySession.status == SessionStatus.completed)
    )
    return session.exec(query).one()


def _count(session: Session, study_column: Any, study: Study) -> int:
    return session.exec(select(func.count()).where(study_column == study.id)).one()


def study_data_counts(session: Session, study: Study) -> dict[str, int]:
    """How many rows of each kind of collected data the study holds (all zero: empty)."""
    return {
        "participants": _count(session, col(Participant.study_id), study),
        "visits": _count(session, col(StudySession.study_id), study),
        "responses": _count(session, col(Response.study_id), study),
        "trials": _count(session, col(Trial.study_id), study),
        "robot summaries": _count(session, col(RobotSummary.study_id), study),
    }


def _in_progress(session: Session, study: Study) -> str | None:
    """What keeps the study busy (a visit in progress, a running trial), in words, or None."""
    visit = session.exec(
        select(StudySession, Participant.code)
        .join(Participant, col(Participant.id) == col(StudySession.participant_id))
        .where(StudySession.study_id == study.id, StudySession.status == SessionStatus.in_progress)
        .order_by(col(StudySession.id))
    ).first()
    if visit is not None:
        row, code = visit
        return f"visit {row.id} of participant {code} is in progress; finish or abort it first"
    trial = session.exec(
        select(Trial)
        .where(Trial.study_id == study.id, Trial.status == TrialStatus.running)
        .order_by(col(Trial.id))
    ).first()
    if trial is not None:
        return f"trial {trial.id} ({trial.kind}) is running; stop or abort it first"
    return None


def archive_study(session: Session, *, study: Study, actor: User | None) -> Study:
    """Make the study read-only and hide it from the default list (restorable)."""
    ensure_writable(study)
    busy = _in_progress(session, study)
    if busy is not None:
        raise Conflict(f"Study {study.slug!r} cannot be archived now: {busy}.")
    study.archived_at = utcnow()
    session.add(study)
    record_event(
        session,
        actor=actor,
        action="study.archive",
        entity_type="study",
        entity_id=study.id,
        study_id=study.id,
        before={"archived_at": None},
        after={"archived_at": study.archived_at.isoformat()},
    )
    session.commit()
    return study


def restore_study(session: Session, *, study: Study, actor: User | None) -> Study:
    """Make an archived study writable and listed again."""
    if study.archived_at is None:
        raise Conflict(f"Study {study.slug!r} is not archived; there is nothing to restore.")
    before = {"archived_at": study.archived_at.isoformat()}
    study.archived_at = None
    session.add(study)
    record_event(
        session,
        actor=actor,
        action="study.restore",
        entity_type="study",
        entity_id=study.id,
        study_id=study.id,
        before=before,
        after={"archived_at": None},
    )
    session.commit()
    return study


def delete_study(session: Session, *, study: Study, actor: User | None) -> None:
    """Delete a study that holds no data, with its conditions; one with data is archived."""
    ensure_writable(study)
    held = {kind: n for kind, n in study_data_counts(session, study).items() if n}
    if held:
        listed = ", ".join(f"{n} {kind}" for kind, n in held.items())
        raise Conflict(
            f"Study {study.slug!r} holds data ({listed}) and cannot be deleted; archive it "
            f"instead (Archive on its study page, or POST /api/studies/{study.slug}/archive)."
        )
    conditions = study_conditions(session, study)
    # The study's own events keep their rows (study_id becomes NULL); this one names the slug.
    record_event(
        session,
        actor=actor,
        action="study.delete",
        entity_type="study",
        entity_id=study.id,
        before={
            "slug": study.slug,
            "name": study.name,
            "version": study.version,
            "conditions": [c.code for c in conditions],
        },
    )
    for condition in conditions:
        session.delete(condition)
    session.flush()
    session.delete(study)
    session.commit()


def study_public(session: Session, study: Study) -> StudyPublic:
    conditions = [
        ConditionPublic(code=c.code, label=c.label, description=c.description, kind=c.kind)
        for c in study_conditions(session, study)
    ]
    previous = session.get(Study, study.previous_version_id) if study.previous_version_id else None
    active = select(func.count()).where(
        Participant.study_id == study.id, Participant.status != ParticipantStatus.withdrawn
    )
    assert study.id is not None
    return StudyPublic(
        id=study.id,
        slug=study.slug,
        name=study.name,
        description=study.description,
        target_participants=study.target_participants,
        created_at=study.created_at,
        version=study.version,
        frozen=study.frozen_at is not None,
        frozen_at=study.frozen_at,
        protocol_hash=study.protocol_hash,
        previous_version=previous.slug if previous else None,
        conditions=conditions,
        scenarios=[s["code"] for s in study.protocol.get("scenarios", [])],
        participants_enrolled=session.exec(active).one(),
        sessions_completed=completed_sessions_count(session, study),
        archived_at=study.archived_at,
        kind="simulation" if study.kind == "simulation" else "participants",
    )
