"""Pairing a tablet to one visit, and recognising it afterwards by its device token."""

from __future__ import annotations

import io
import ipaddress
import secrets
from datetime import datetime, timedelta
from typing import Any
from urllib.parse import urlsplit

import segno
import sqlalchemy as sa
from sqlalchemy.orm import Session as OrmSession
from sqlalchemy.orm.attributes import set_committed_value
from sqlmodel import Session, col, select

from app.errors import Conflict, NotAuthenticated
from app.instruments import load_instrument
from app.models import (
    BlockStatus,
    Participant,
    QuestionnaireDraft,
    Response,
    SessionBlock,
    SessionStatus,
    Study,
    StudySession,
    User,
)
from app.models.questionnaire import (
    HeldAnswersPublic,
    HeldItem,
    HeldReport,
    PairingPublic,
    TabletDevice,
    TabletStatus,
)
from app.security import hash_api_token
from app.services.audit import record_event
from app.services.protocols import study_protocol
from app.services.studies import ensure_writable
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


LAB_SECTION = 'see "Running a session in the lab" in the README'


def pairing_address_warning(public_url: str) -> str | None:
    """Plain words for the experimenter when a tablet cannot open the pairing address.

    Only the text of the address is read: nothing is resolved or sent on the network.
    """
    host = (urlsplit(public_url).hostname or "").lower()
    try:
        address = ipaddress.ip_address(host)
    except ValueError:
        address = None
    loopback = host == "localhost" or host.endswith(".localhost")
    if loopback or (address is not None and address.is_loopback):
        return (
            f'A tablet cannot open {host}: that address means "this computer" on every '
            "device, so on the tablet it is the tablet itself. Start with "
            "hcbench serve --host 0.0.0.0 and set HCBENCH_PUBLIC_URL to this computer's "
            "address on the lab network (for example HCBENCH_PUBLIC_URL=http://192.168.1.20:8000); "
            f"{LAB_SECTION}."
        )
    if address is not None and address.is_unspecified:
        return (
            f"A tablet cannot open {host}: the server listens on every interface, but {host} "
            "is not an address to open. Set HCBENCH_PUBLIC_URL to this computer's address on "
            "the lab network (for example HCBENCH_PUBLIC_URL=http://192.168.1.20:8000) and "
            f"restart the server; {LAB_SECTION}."
        )
    if not host:
        return (
            f"The pairing address {public_url!r} names no host: set HCBENCH_PUBLIC_URL to the "
            f"address tablets open (for example http://192.168.1.20:8000); {LAB_SECTION}."
        )
    return None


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
    return PairingPublic(
        code=code,
        expires_at=device.code_expires_at,
        url=url,
        qr_svg=qr_svg(url),
        address_warning=pairing_address_warning(public_url),
    )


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
    visit = session.get_one(StudySession, device.session_id)
    # A code shown before the study was archived must not pair a tablet to read-only data.
    ensure_writable(session.get_one(Study, visit.study_id))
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
        # The study's audit log (filtered by study_id) must show who paired to its visits.
        study_id=visit.study_id,
        after={"device": device.id},
    )
    session.commit()
    return device, token


NOT_PAIRED_MESSAGE = "This tablet is not paired: enter the code from the console."


def _refuse_unpaired(device: TabletDevice | None) -> None:
    if device is None or device.unpaired_at is not None:
        raise NotAuthenticated(
            "This tablet was unpaired. Ask the experimenter for a new code to pair it again."
        )


_DEVICES_TABLE: sa.Table = TabletDevice.__table__  # type: ignore[assignment]
_MARK_SEEN = (
    sa.update(_DEVICES_TABLE)
    .where(_DEVICES_TABLE.c.id == sa.bindparam("device_id"))
    .values(last_seen_at=sa.bindparam("seen_at"))
)
_SEEN_PENDING = "tablet_seen_pending"  # session.info key: (device id, when), written at commit


def _mark_seen(session: Session, device: TabletDevice) -> None:
    """Note when the device was last heard from (at most every LAST_SEEN_RESOLUTION_S).

    Written just before the session's next commit (:func:`_write_pending_seen`) by one Core
    UPDATE, not through the unit of work (a flush costs more than the row): it rides on the
    request's own commit and fsync, and is dropped with the request's rollback.
    """
    now = utcnow()
    if device.last_seen_at is not None and (now - device.last_seen_at).total_seconds() <= (
        LAST_SEEN_RESOLUTION_S
    ):
        return
    set_committed_value(device, "last_seen_at", now)
    session.info[_SEEN_PENDING] = (device.id, now)


@sa.event.listens_for(OrmSession, "before_commit")
def _write_pending_seen(session: OrmSession) -> None:
    pending = session.info.pop(_SEEN_PENDING, None)
    if pending is not None:
        device_id, seen_at = pending
        session.connection().execute(_MARK_SEEN, {"device_id": device_id, "seen_at": seen_at})


@sa.event.listens_for(OrmSession, "after_rollback")
def _drop_pending_seen(session: OrmSession) -> None:
    session.info.pop(_SEEN_PENDING, None)


# Built once: every tablet request runs it, and building it costs more than running it.
_TABLET_VISIT_BY_TOKEN = (
    select(TabletDevice, StudySession, Study)
    .join(StudySession, col(StudySession.id) == col(TabletDevice.session_id))
    .join(Study, col(Study.id) == col(StudySession.study_id))
    .where(TabletDevice.token_hash == sa.bindparam("token_hash"))
)


def tablet_visit_for_token(
    session: Session, token: str | None
) -> tuple[TabletDevice, StudySession, Study]:
    """The paired device holding this token, its visit and the visit's study, in one query.

    The device's "last seen" is left for the request's own commit (one fsync'd commit per
    submission, or per state that makes a draft, not two): a request that may write nothing
    else commits it with :func:`commit_seen`.
    """
    if not token:
        raise NotAuthenticated(NOT_PAIRED_MESSAGE)
    row = session.exec(_TABLET_VISIT_BY_TOKEN, params={"token_hash": hash_api_token(token)}).first()
    # A device row is deleted with its visit (ON DELETE CASCADE), so a device has both.
    device, visit, study = row if row is not None else (None, None, None)
    _refuse_unpaired(device)
    assert device is not None and visit is not None and study is not None
    _mark_seen(session, device)
    return device, visit, study


def commit_seen(session: Session) -> None:
    """Commit the device's "last seen" if it is still waiting for a commit (else nothing)."""
    if _SEEN_PENDING in session.info:
        session.commit()


UNPAIRED_MESSAGE = "This tablet was unpaired; ask the experimenter."


_UNPAIRED_AT_BY_TOKEN = sa.select(_DEVICES_TABLE.c.unpaired_at).where(
    _DEVICES_TABLE.c.token_hash == sa.bindparam("token_hash")
)


def token_is_paired(session: Session, token: str | None) -> bool:
    """Whether this cookie's token opens a visit now (read-only: the page asks before the API)."""
    if not token:
        return False
    # One column by a statement built once: the tablet's page asks at every load.
    params = {"token_hash": hash_api_token(token)}
    row = session.connection().execute(_UNPAIRED_AT_BY_TOKEN, params).first()
    return row is not None and row.unpaired_at is None


def device_is_paired(session: Session, device_id: int) -> bool:
    """Whether this device's token still opens its visit (read afresh by the caller's session)."""
    device = session.get(TabletDevice, device_id)
    return device is not None and device.token_hash is not None and device.unpaired_at is None


def unpaired_state(session_id: int) -> dict[str, Any]:
    """What an unpaired tablet is told on its event stream (its next request gets a 401)."""
    return {"session_id": session_id, "state": "unpaired", "message": UNPAIRED_MESSAGE}


def device_for_report(session: Session, token: str | None) -> TabletDevice:
    """The device holding this token, paired or unpaired: either may say what it keeps.

    A revoked token opens nothing else; an unknown one opens nothing at all.
    """
    device = None
    if token:
        device = session.exec(
            select(TabletDevice).where(TabletDevice.token_hash == hash_api_token(token))
        ).first()
    if device is None:
        raise NotAuthenticated(NOT_PAIRED_MESSAGE)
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


# --- what a tablet keeps undelivered ------------------------------------------------------


def _draft_by_client_id(
    session: Session, item: HeldItem | dict[str, Any]
) -> QuestionnaireDraft | None:
    """The server's draft the item names: the client id proves the tablet was given it."""
    data = item if isinstance(item, dict) else item.model_dump()
    draft = session.exec(
        select(QuestionnaireDraft).where(
            QuestionnaireDraft.block_id == data["block_id"],
            QuestionnaireDraft.client_id == data["client_id"],
        )
    ).first()
    if draft is None or not draft.instrument.startswith(f"{data['instrument']}/"):
        return None
    block = session.get(SessionBlock, draft.block_id)
    return draft if block is not None and block.session_id == data["session_id"] else None


def report_held(session: Session, *, device: TabletDevice, report: HeldReport) -> set[int]:
    """Keep what the tablet says it holds undelivered; returns the visits whose view changed.

    Only questionnaires still open on the server are kept: the item's client id must be the
    one of a draft of that visit (a response deletes its draft, so delivered answers drop
    out), which also means a tablet can only name questionnaires it was actually shown.
    """
    before = {int(item["session_id"]) for item in device.held or []}
    kept = [
        item.model_dump(mode="json")
        for item in report.items
        if _draft_by_client_id(session, item) is not None
    ]
    device.held = kept or None
    device.held_reported_at = utcnow() if kept else None
    session.add(device)
    session.commit()
    return before | {int(item["session_id"]) for item in kept}


def _holders(session: Session) -> list[TabletDevice]:
    """Every tablet that reports answers kept undelivered, newest report first."""
    return list(
        session.exec(
            select(TabletDevice)
            .where(col(TabletDevice.held_reported_at).is_not(None))
            .order_by(col(TabletDevice.held_reported_at).desc())
        )
    )


def held_answers(
    session: Session, *, visit: StudySession, holders: list[TabletDevice] | None = None
) -> list[HeldAnswersPublic]:
    """Answers of this visit that a tablet keeps and has not delivered, newest report first.

    A report stops counting once its answers have arrived: the response deleted the draft,
    or (answers in progress) a tablet saved the draft again after the report. ``holders``:
    :func:`_holders`, read once for many visits.
    """
    if holders is None:
        holders = _holders(session)
    found: dict[tuple[str, str], HeldAnswersPublic] = {}
    for device in holders:
        assert device.held_reported_at is not None
        for item in device.held or []:
            if item.get("session_id") != visit.id or (item["kind"], item["client_id"]) in found:
                continue
            draft = _draft_by_client_id(session, item)
            if draft is None:
                continue
            block = session.get(SessionBlock, draft.block_id)
            assert block is not None
            if item["kind"] == "draft" and (
                block.status != BlockStatus.awaiting_questionnaire
                or draft.updated_at > device.held_reported_at
            ):
                continue
            found[(item["kind"], item["client_id"])] = _held_public(
                session, visit, device, item, draft, block, device.held_reported_at
            )
    return list(found.values())


def _held_public(
    session: Session,
    visit: StudySession,
    device: TabletDevice,
    item: dict[str, Any],
    draft: QuestionnaireDraft,
    block: SessionBlock,
    reported_at: datetime,
) -> HeldAnswersPublic:
    unpaired = device.unpaired_at is not None or device.token_hash is None
    if device.session_id != visit.id:
        other = session.get(StudySession, device.session_id)
        participant = session.get(Participant, other.participant_id) if other else None
        code = participant.code if participant else "?"
        if unpaired:
            holder, who = "unpaired", f"an unpaired tablet (last paired to another visit, {code})"
        else:
            holder, who = "other_visit", f"a tablet now paired to another visit ({code})"
    elif unpaired:
        holder, who = "unpaired", "an unpaired tablet"
    else:
        holder, who = "this_visit", "this visit's tablet, which is sending them"
    name = draft.instrument  # the key, as the API and the exports name it: rosas/1
    what = (
        f"a submitted {name} questionnaire ({item['answered']} answers)"
        if item["kind"] == "submission"
        else f"{item['answered']} of {item['total']} {name} answers in progress"
    )
    advice = "" if holder == "this_visit" else "; pair it to this visit again to deliver them"
    return HeldAnswersPublic(
        kind=item["kind"],
        block_id=block.id,  # type: ignore[arg-type]
        block_number=block.block_index + 1,
        instrument=draft.instrument,
        answered=item["answered"],
        total=item["total"],
        holder=holder,  # type: ignore[arg-type]
        holder_session_id=device.session_id,
        reported_at=reported_at,
        text=f"Block {block.block_index + 1}: {what}, kept on {who}, not delivered{advice}.",
    )


# --- the console's view of the tablet -------------------------------------------------------


def _due(
    session: Session, visit: StudySession
) -> tuple[SessionBlock, QuestionnaireDraft | None] | None:
    """The block whose questionnaire is due and its draft, read only (nothing is created)."""
    study = session.get(Study, visit.study_id)
    block = session.exec(
        select(SessionBlock)
        .where(
            SessionBlock.session_id == visit.id,
            SessionBlock.status == BlockStatus.awaiting_questionnaire,
        )
        .order_by(col(SessionBlock.block_index))
    ).first()
    if block is None or study is None:
        return None
    answered = set(session.exec(select(Response.instrument).where(Response.block_id == block.id)))
    for use in study_protocol(study).instruments:
        key = load_instrument(use.id, use.version).key
        if key not in answered:
            draft = session.exec(
                select(QuestionnaireDraft).where(
                    QuestionnaireDraft.block_id == block.id, QuestionnaireDraft.instrument == key
                )
            ).first()
            return block, draft
    return block, None


def _summary(session: Session, visit: StudySession, paired: bool) -> str:
    """What the tablet shows now, as far as the server knows, without claiming more."""
    if visit.status == SessionStatus.completed:
        return "“All done” screen: the visit is complete." if paired else "No tablet paired."
    if visit.status == SessionStatus.aborted:
        return "“All done” screen: the visit was aborted." if paired else "No tablet paired."
    if not paired:
        return "No tablet paired."
    due = _due(session, visit)
    if due is None:
        return "Waiting screen"
    block, draft = due
    answered = len(draft.answers) if draft else 0
    total = len(draft.item_order) if draft else 0
    if answered == 0:
        return f"Questionnaire of block {block.block_index + 1} shown, no answer yet"
    if answered < total:
        return f"Answering {answered}/{total}"
    # The server cannot tell "not tapped yet" from "tapped while offline": say only what it knows.
    return (
        f"All {total} answered; submission not received yet "
        "(a tablet offline sends it when its connection is back)"
    )


def tablet_status(session: Session, *, visit: StudySession) -> TabletStatus:
    (status,) = tablet_statuses(session, visits=[visit])
    return status


def tablet_statuses(session: Session, *, visits: list[StudySession]) -> list[TabletStatus]:
    """:func:`tablet_status` of each visit, in their order: the devices, the newest drafts and
    the held reports in three statements for all of them (a page of the sessions listing);
    only a visit with a paired tablet and an open questionnaire reads more."""
    ids = [v.id for v in visits]
    devices_of: dict[int | None, list[TabletDevice]] = {i: [] for i in ids}
    for device in session.exec(
        select(TabletDevice)
        .where(col(TabletDevice.session_id).in_(ids))
        .order_by(col(TabletDevice.id))
    ):
        devices_of[device.session_id].append(device)
    newest_draft: dict[int, QuestionnaireDraft] = {}
    for draft, session_id in session.exec(
        select(QuestionnaireDraft, SessionBlock.session_id)
        .join(SessionBlock, col(SessionBlock.id) == col(QuestionnaireDraft.block_id))
        .where(col(SessionBlock.session_id).in_(ids))
        .order_by(col(QuestionnaireDraft.updated_at).desc())
    ):
        newest_draft.setdefault(session_id, draft)
    holders = _holders(session)
    now = utcnow()
    return [
        _tablet_status(
            session,
            visit=visit,
            devices=devices_of[visit.id],
            draft=newest_draft.get(visit.id or 0),
            holders=holders,
            now=now,
        )
        for visit in visits
    ]


def _tablet_status(
    session: Session,
    *,
    visit: StudySession,
    devices: list[TabletDevice],
    draft: QuestionnaireDraft | None,
    holders: list[TabletDevice],
    now: datetime,
) -> TabletStatus:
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
        summary=_summary(session, visit, bool(paired)),
        held=held_answers(session, visit=visit, holders=holders),
    )
