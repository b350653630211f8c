"""Pairing a tablet to one visit, and recognising it afterwards by its device token."""

from __future__ import annotations

import io
import secrets
from datetime import timedelta

import segno
from sqlmodel import Session, col, select

from app.errors import Conflict, NotAuthenticated
from app.models import QuestionnaireDraft, SessionBlock, SessionStatus, StudySession, User
from app.models.questionnaire import PairingPublic, TabletDevice, TabletStatus
from app.security import hash_api_token
from app.services.audit import record_event
from hcbench_wire.clock import utcnow

# No 0/O, 1/I/L: a code is read off a laptop screen and typed on a tablet.
CODE_ALPHABET = "ABCDEFGHJKMNPQRSTUVWXYZ23456789"
CODE_LENGTH = 6
CODE_LIFETIME = timedelta(minutes=15)
LAST_SEEN_RESOLUTION_S = 10


def _new_code() -> str:
    return "".join(secrets.choice(CODE_ALPHABET) for _ in range(CODE_LENGTH))


def normalize_code(code: str) -> str:
    return "".join(ch for ch in code.upper() if ch.isalnum())


def tablet_url(public_url: str, code: str) -> str:
    return f"{public_url.rstrip('/')}/tablet?code={code}"


def qr_svg(url: str) -> str:
    buffer = io.BytesIO()
    segno.make(url, error="m").save(buffer, kind="svg", scale=5, border=2, xmldecl=False)
    return buffer.getvalue().decode()


def _devices(session: Session, visit: StudySession) -> list[TabletDevice]:
    query = select(TabletDevice).where(TabletDevice.session_id == visit.id)
    return list(session.exec(query.order_by(col(TabletDevice.id))))


def create_pairing(
    session: Session, *, visit: StudySession, public_url: str, actor: User | None
) -> PairingPublic:
    """A fresh short code (valid 15 minutes, usable once) for a tablet to join this visit."""
    if visit.status in (SessionStatus.completed, SessionStatus.aborted):
        raise Conflict(f"Session {visit.id} is {visit.status}; no tablet is needed any more.")
    now = utcnow()
    for device in _devices(session, visit):
        if device.token_hash is None and device.unpaired_at is None:
            device.unpaired_at = now  # an older, unused code stops working
            session.add(device)
    active_codes = set(
        session.exec(
            select(TabletDevice.pairing_code).where(
                col(TabletDevice.token_hash).is_(None), TabletDevice.code_expires_at > now
            )
        )
    )
    code = _new_code()
    while code in active_codes:
        code = _new_code()
    device = TabletDevice(
        session_id=visit.id,
        pairing_code=code,
        code_expires_at=now + CODE_LIFETIME,
        created_by_id=actor.id if actor else None,
    )
    session.add(device)
    record_event(
        session,
        actor=actor,
        action="tablet.pairing_code",
        entity_type="session",
        entity_id=visit.id,
        study_id=visit.study_id,
        after={"expires_at": device.code_expires_at.isoformat()},
    )
    session.commit()
    url = tablet_url(public_url, code)
    return PairingPublic(code=code, expires_at=device.code_expires_at, url=url, qr_svg=qr_svg(url))


def pair_device(session: Session, *, code: str) -> tuple[TabletDevice, str]:
    """Exchange a pairing code for a device token (returned once, stored hashed)."""
    normalized = normalize_code(code)
    device = session.exec(
        select(TabletDevice).where(
            TabletDevice.pairing_code == normalized,
            col(TabletDevice.token_hash).is_(None),
            col(TabletDevice.unpaired_at).is_(None),
        )
    ).first()
    now = utcnow()
    if device is None or device.code_expires_at <= now:
        raise NotAuthenticated(
            "This code is unknown or has expired. Ask the experimenter to show a new code."
        )
    token = "hct_" + secrets.token_urlsafe(32)
    device.token_hash = hash_api_token(token)
    device.paired_at = now
    device.last_seen_at = now
    session.add(device)
    record_event(
        session,
        actor=f"tablet:{device.id}",
        action="tablet.pair",
        entity_type="session",
        entity_id=device.session_id,
        after={"device": device.id},
    )
    session.commit()
    return device, token


def device_for_token(session: Session, token: str | None) -> TabletDevice:
    """The paired device holding this token, or NotAuthenticated telling the tablet what to do."""
    if not token:
        raise NotAuthenticated("This tablet is not paired: enter the code from the console.")
    device = session.exec(
        select(TabletDevice).where(TabletDevice.token_hash == hash_api_token(token))
    ).first()
    if device is None or device.unpaired_at is not None:
        raise NotAuthenticated(
            "This tablet was unpaired. Ask the experimenter for a new code to pair it again."
        )
    now = utcnow()
    if device.last_seen_at is None or (now - device.last_seen_at).total_seconds() > (
        LAST_SEEN_RESOLUTION_S
    ):
        device.last_seen_at = now
        session.add(device)
        session.commit()
    return device


def unpair_session(session: Session, *, visit: StudySession, actor: User | None) -> int:
    """Unpair every tablet of the visit (their tokens fail at once); returns how many."""
    now = utcnow()
    count = 0
    for device in _devices(session, visit):
        if device.unpaired_at is None:
            device.unpaired_at = now
            session.add(device)
            count += device.token_hash is not None
    record_event(
        session,
        actor=actor,
        action="tablet.unpair",
        entity_type="session",
        entity_id=visit.id,
        study_id=visit.study_id,
        after={"devices": count},
    )
    session.commit()
    return count


def tablet_status(session: Session, *, visit: StudySession) -> TabletStatus:
    devices = _devices(session, visit)
    now = utcnow()
    paired = [d for d in devices if d.token_hash and d.unpaired_at is None]
    pending = next(
        (
            d
            for d in reversed(devices)
            if d.token_hash is None and d.unpaired_at is None and d.code_expires_at > now
        ),
        None,
    )
    progress = None
    draft = session.exec(
        select(QuestionnaireDraft)
        .join(SessionBlock, col(SessionBlock.id) == col(QuestionnaireDraft.block_id))
        .where(SessionBlock.session_id == visit.id)
        .order_by(col(QuestionnaireDraft.updated_at).desc())
    ).first()
    if draft is not None:
        progress = {
            "block_id": draft.block_id,
            "instrument": draft.instrument,
            "answered": len(draft.answers),
            "total": len(draft.item_order),
            "updated_at": draft.updated_at.isoformat(),
        }
    seen = [d.last_seen_at for d in paired if d.last_seen_at]
    return TabletStatus(
        paired=bool(paired),
        devices=len(paired),
        last_seen_at=max(seen) if seen else None,
        pending_code=pending.pairing_code if pending else None,
        pending_code_expires_at=pending.code_expires_at if pending else None,
        progress=progress,
    )
