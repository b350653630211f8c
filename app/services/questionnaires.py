"""Questionnaires of a visit: what is due, drafts saved at every tap, submissions, corrections.

Never lose an answer: a submission carries the tablet's client id, so a retried or
double-tapped submit finds the stored response instead of making a second one. A resend is a
retry only when its content is the same (a canonical SHA-256, as for robot summaries): the
same client id with other answers is a conflict that says what differs, never an
acknowledgement of answers that were not stored. The response
and all its answers are written in one transaction, or nothing is; a submitted response is
immutable and corrections are kept beside the original value.
"""

from __future__ import annotations

import hashlib
import json
import random
import secrets
import uuid
from collections import Counter
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from datetime import datetime
from typing import Any, NamedTuple, TypeVar

import pandas as pd
import sqlalchemy as sa
from sqlalchemy.orm import configure_mappers
from sqlmodel import Session, SQLModel, col, select

from analysis.scoring import factor_scores
from app.errors import Conflict, InvalidInput, NotFound, PermissionDenied
from app.instruments import Instrument, item_factor_map, load_instrument, reverse_keyed_items
from app.models import (
    Answer,
    AnswerCorrection,
    BlockStatus,
    Participant,
    QuestionnaireDraft,
    Response,
    SessionBlock,
    Study,
    StudySession,
    User,
)
from app.models.base import Page
from app.models.protocol import InstrumentUse
from app.models.questionnaire import (
    AnswerPublic,
    CorrectionCreate,
    CorrectionPublic,
    DraftSave,
    ResponsePublic,
    ResponseSubmit,
    TabletDevice,
)
from app.services import response_scores, tablets
from app.services.audit import event_row, insert_events, record_event
from app.services.listing import select_page
from app.services.protocols import study_protocol
from app.services.sessions import record_questionnaire_submitted
from app.services.studies import conditions_by_id
from hcbench_wire.clock import utcnow


@dataclass(frozen=True)
class StudyInstrument:
    use: InstrumentUse
    instrument: Instrument

    @property
    def key(self) -> str:
        return self.instrument.key


# A frozen study's protocol no longer changes: its instruments are parsed once per process
# (every tablet state and submission asks), keyed by what identifies the frozen document.
_FROZEN_INSTRUMENTS: dict[tuple[int | None, int, str], tuple[StudyInstrument, ...]] = {}
_FROZEN_INSTRUMENTS_MAX = 256


def study_instruments(study: Study) -> list[StudyInstrument]:
    """The instruments the study gives after each block, in the protocol's order."""
    key = None
    if study.frozen_at is not None and study.protocol_hash:
        key = (study.id, study.version, study.protocol_hash)
        if (cached := _FROZEN_INSTRUMENTS.get(key)) is not None:
            return list(cached)
    instruments = tuple(
        StudyInstrument(use, load_instrument(use.id, use.version))
        for use in study_protocol(study).instruments
    )
    if key is not None:
        if len(_FROZEN_INSTRUMENTS) >= _FROZEN_INSTRUMENTS_MAX:
            _FROZEN_INSTRUMENTS.clear()
        _FROZEN_INSTRUMENTS[key] = instruments
    return list(instruments)


def item_order(item_ids: list[str], seed: int) -> list[str]:
    """The order items are shown in for one response (reproducible from its seed)."""
    order = list(item_ids)
    random.Random(seed).shuffle(order)
    return order


# --- what is due -----------------------------------------------------------------------------


class BlockRef(NamedTuple):
    """What the tablet's state needs of a block: read as plain columns, no ORM object."""

    id: int
    block_index: int
    status: str


class DraftView(NamedTuple):
    """What the tablet's state shows of a draft: read as plain columns, no ORM object."""

    client_id: str
    item_order_seed: int
    item_order: list[str]
    answers: dict[str, int]
    item_times_ms: dict[str, int]


@dataclass(frozen=True)
class DueQuestionnaire:
    block: BlockRef
    instrument: StudyInstrument
    draft: DraftView


# Built once, with bound parameters: every tablet state runs them, and building a statement
# costs more than running it.
_VISIT_BLOCKS = (
    sa.select(col(SessionBlock.id), col(SessionBlock.block_index), col(SessionBlock.status))
    .where(col(SessionBlock.session_id) == sa.bindparam("session_id"))
    .order_by(col(SessionBlock.block_index))
)
_ANSWERED_INSTRUMENTS = sa.select(col(Response.instrument)).where(
    col(Response.block_id) == sa.bindparam("block_id")
)
_DRAFT_OF_BLOCK = select(QuestionnaireDraft).where(
    col(QuestionnaireDraft.block_id) == sa.bindparam("block_id"),
    col(QuestionnaireDraft.instrument) == sa.bindparam("instrument"),
)
_DRAFTS: sa.Table = QuestionnaireDraft.__table__  # type: ignore[assignment]
_DRAFT_VIEW = sa.select(*(_DRAFTS.c[name] for name in DraftView._fields)).where(
    _DRAFTS.c.block_id == sa.bindparam("block_id"),
    _DRAFTS.c.instrument == sa.bindparam("instrument"),
)
_INSERT_DRAFT = sa.insert(_DRAFTS)


def _visit_blocks(session: Session, visit: StudySession) -> list[BlockRef]:
    rows = session.connection().execute(_VISIT_BLOCKS, {"session_id": visit.id})
    return [BlockRef(*row) for row in rows]


def _answered_instruments(session: Session, block: SessionBlock | BlockRef) -> set[str]:
    """The instruments answered in this block (read by Core: flush pending changes first)."""
    rows = session.connection().execute(_ANSWERED_INSTRUMENTS, {"block_id": block.id})
    return set(rows.scalars())


def _draft(session: Session, block: SessionBlock | BlockRef, key: str) -> QuestionnaireDraft | None:
    params = {"block_id": block.id, "instrument": key}
    return session.exec(_DRAFT_OF_BLOCK, params=params).first()


def _draft_view(session: Session, block: SessionBlock | BlockRef, key: str) -> DraftView | None:
    params = {"block_id": block.id, "instrument": key}
    row = session.connection().execute(_DRAFT_VIEW, params).first()
    return None if row is None else DraftView(*row)


def _get_or_create_draft(
    session: Session, block: SessionBlock | BlockRef, instrument: StudyInstrument
) -> DraftView:
    """The block's draft of this instrument, made (and committed) on first demand.

    Core statements, no ORM object: the tablet's state asks at every load.
    """
    existing = _draft_view(session, block, instrument.key)
    if existing is not None:
        return existing
    seed = secrets.randbelow(2**31)
    draft = DraftView(
        client_id=str(uuid.uuid4()),
        item_order_seed=seed,
        item_order=item_order([i.id for i in instrument.instrument.items], seed),
        answers={},
        item_times_ms={},
    )
    now = utcnow()
    row = {"block_id": block.id, "instrument": instrument.key, "created_at": now, "updated_at": now}
    try:
        session.connection().execute(_INSERT_DRAFT, {**row, **draft._asdict()})
        session.commit()
    except sa.exc.IntegrityError:  # another tablet asked at the same moment: use its draft
        session.rollback()
        found = _draft_view(session, block, instrument.key)
        assert found is not None
        return found
    return draft


def due_questionnaire(
    session: Session,
    *,
    study: Study,
    visit: StudySession,
    blocks: list[BlockRef] | None = None,
) -> DueQuestionnaire | None:
    """The questionnaire the participant should answer now, with its draft (made on demand).

    ``blocks`` are the visit's blocks when the caller has read them already.
    """
    instruments = study_instruments(study)
    for block in _visit_blocks(session, visit) if blocks is None else blocks:
        if block.status != BlockStatus.awaiting_questionnaire:
            continue
        answered = _answered_instruments(session, block)
        for instrument in instruments:
            if instrument.key not in answered:
                return DueQuestionnaire(
                    block, instrument, _get_or_create_draft(session, block, instrument)
                )
    return None


def _localized(text: dict[str, str], language: str, fallback: str) -> str:
    return text.get(language) or text[fallback]


def render_instrument(instrument: Instrument, language: str, order: list[str]) -> dict[str, Any]:
    """The instrument as the tablet shows it: texts in one language, items in this order."""
    fallback = instrument.default_language
    items = {item.id: item for item in instrument.items}
    factor_prompts = {
        f.id: _localized(f.prompt, language, fallback) for f in instrument.factors if f.prompt
    }
    rendered_items = []
    for item_id in order:
        item = items[item_id]
        entry: dict[str, Any] = {"id": item.id}
        if instrument.kind == "likert":
            entry["text"] = _localized(item.text, language, fallback)  # type: ignore[union-attr]
        else:
            entry["left"] = _localized(item.left, language, fallback)  # type: ignore[union-attr]
            entry["right"] = _localized(item.right, language, fallback)  # type: ignore[union-attr]
        if item.factor in factor_prompts:
            entry["prompt"] = factor_prompts[item.factor]
        rendered_items.append(entry)
    return {
        "id": instrument.id,
        "version": instrument.version,
        "kind": instrument.kind,
        "language": language,
        "prompt": _localized(instrument.prompt, language, fallback),
        "scale": {
            "min": instrument.scale.min,
            "max": instrument.scale.max,
            "anchors": [
                {"value": a.value, "label": _localized(a.label, language, fallback)}
                for a in instrument.scale.anchors
            ],
        },
        "items": rendered_items,
    }


def tablet_state(session: Session, *, study: Study, visit: StudySession) -> dict[str, Any]:
    """What the paired tablet shows: a calm waiting screen, or the questionnaire due now.

    The condition is never named: the participant rates "the one who shared the space".
    """
    base: dict[str, Any] = {"session_id": visit.id, "visit_status": visit.status}
    if visit.status in ("completed", "aborted"):
        return {**base, "state": "finished"}
    blocks = _visit_blocks(session, visit)
    due = due_questionnaire(session, study=study, visit=visit, blocks=blocks)
    if due is None:
        return {**base, "state": "waiting"}
    language = due.instrument.use.language
    return {
        **base,
        "state": "questionnaire",
        "questionnaire": {
            "block_id": due.block.id,
            "block_number": due.block.block_index + 1,
            "blocks_total": len(blocks),
            "instrument": render_instrument(
                due.instrument.instrument, language, due.draft.item_order
            ),
            "client_id": due.draft.client_id,
            "item_order_seed": due.draft.item_order_seed,
            "draft": {"answers": due.draft.answers, "item_times_ms": due.draft.item_times_ms},
        },
    }


def device_tablet_state(session: Session, *, device_id: int) -> dict[str, Any]:
    """The state for one device, re-checked: an unpaired device is told so, nothing else."""
    device = session.get(TabletDevice, device_id)
    if device is None:
        return tablets.unpaired_state(0)
    if not tablets.device_is_paired(session, device_id):
        return tablets.unpaired_state(device.session_id)
    visit = session.get(StudySession, device.session_id)
    study = session.get(Study, visit.study_id) if visit is not None else None
    assert visit is not None and study is not None  # a device is deleted with its visit
    return tablet_state(session, study=study, visit=visit)


# --- drafts and submissions ------------------------------------------------------------------


def _block_of_visit(session: Session, visit: StudySession, block_id: int) -> SessionBlock:
    block = session.get(SessionBlock, block_id)
    _check_block_of_visit(block, visit, block_id)
    assert block is not None
    return block


def _check_block_of_visit(block: SessionBlock | None, visit: StudySession, block_id: int) -> None:
    if block is None:
        raise NotFound(f"No block {block_id}.")
    if block.session_id != visit.id:
        raise PermissionDenied(
            f"Block {block_id} belongs to another visit; this device may only answer "
            f"session {visit.id}."
        )


def _instrument_for(
    study: Study,
    instrument_id: str,
    version: str | None,
    instruments: list[StudyInstrument] | None = None,
) -> StudyInstrument:
    """The study's instrument ``instrument_id`` (at ``version``), or InvalidInput saying why.

    ``instruments`` is :func:`study_instruments` when the caller has it already.
    """
    instruments = study_instruments(study) if instruments is None else instruments
    for candidate in instruments:
        if candidate.instrument.id == instrument_id:
            if version is not None and version != candidate.instrument.version:
                raise InvalidInput(
                    f"Wrong instrument version: this study uses {candidate.key}, "
                    f"not {instrument_id}/{version}. Reload the tablet."
                )
            return candidate
    used = [i.key for i in instruments]
    raise InvalidInput(f"This study does not use instrument {instrument_id!r}; it uses {used}.")


def _check_values(instrument: Instrument, values: dict[str, int], *, complete: bool) -> None:
    known = {item.id for item in instrument.items}
    low, high = instrument.scale.min, instrument.scale.max
    problems = []
    unknown = sorted(set(values) - known)
    if unknown:
        problems.append(f"unknown items {unknown}")
    outside = sorted(k for k, v in values.items() if k in known and not low <= v <= high)
    if outside:
        problems.append(f"values outside the scale {low}..{high} for {outside}")
    if complete:
        missing = sorted(known - set(values))
        if missing:
            problems.append(f"missing answers for {missing}")
    if problems:
        raise InvalidInput(f"Questionnaire {instrument.key} refused: " + "; ".join(problems) + ".")


def save_draft(
    session: Session,
    *,
    study: Study,
    visit: StudySession,
    block_id: int,
    instrument_id: str,
    draft_in: DraftSave,
) -> QuestionnaireDraft:
    block = _block_of_visit(session, visit, block_id)
    instrument = _instrument_for(study, instrument_id, None)
    if block.status != BlockStatus.awaiting_questionnaire:
        raise Conflict(f"The questionnaire of block {block.block_index + 1} is not open.")
    _check_values(instrument.instrument, draft_in.answers, complete=False)
    draft = _draft(session, block, instrument.key)
    if draft is None:  # a state normally made it; made here, then loaded to be changed
        _get_or_create_draft(session, block, instrument)
        draft = _draft(session, block, instrument.key)
        assert draft is not None
    draft.answers = dict(draft_in.answers)
    draft.item_times_ms = {k: v for k, v in draft_in.item_times_ms.items() if k in draft_in.answers}
    draft.updated_at = utcnow()
    session.add(draft)
    session.commit()
    return draft


@dataclass(frozen=True)
class SubmittedContent:
    """What a submission asks to store, in the form its hash is taken of.

    The content is what the participant answered and the response keeps: the instrument
    (with its version), the language it was shown in, each item's value and answer time, and
    the total time. The item order seed is left out: the server's draft decides the order.
    """

    instrument: str
    language: str
    answers: dict[str, tuple[int, int | None]]  # item -> (value, time_ms)
    total_time_s: float | None

    def sha256(self) -> str:
        return content_sha256(
            self.instrument,
            self.language,
            ((item, value, time_ms) for item, (value, time_ms) in self.answers.items()),
            self.total_time_s,
        )


def content_sha256(
    instrument: str,
    language: str,
    answers: Iterable[tuple[str, int, int | None]],
    total_time_s: float | None,
) -> str:
    """SHA-256 of a response's content in canonical JSON (sorted items, no whitespace).

    Stored in ``responses.content_sha256``: changing this form needs a migration that
    recomputes the column (migration 0007 holds a frozen copy of it).
    """
    canonical = json.dumps(
        {
            "instrument": instrument,
            "language": language,
            "answers": sorted([item, value, time_ms] for item, value, time_ms in answers),
            "total_time_s": None if total_time_s is None else float(total_time_s),
        },
        sort_keys=True,
        separators=(",", ":"),
    )
    return hashlib.sha256(canonical.encode()).hexdigest()


def _submitted_content(submission: ResponseSubmit, instrument: StudyInstrument) -> SubmittedContent:
    return SubmittedContent(
        instrument=instrument.key,
        language=submission.language or instrument.use.language,
        # A repeated item is refused later; here the last copy stands, as it would be compared.
        answers={a.item: (a.value, a.time_ms) for a in submission.answers},
        total_time_s=submission.total_time_s,
    )


def _stored_content(session: Session, response: Response) -> SubmittedContent:
    answers = session.exec(select(Answer).where(Answer.response_id == response.id))
    return SubmittedContent(
        instrument=response.instrument,
        language=response.language,
        answers={a.item: (a.value, a.item_time_ms) for a in answers},  # original values
        total_time_s=response.total_time_s,
    )


def _items(names: Iterable[str]) -> str:
    return ", ".join(sorted(names))


def _seconds(value: float | None) -> str:
    return "none" if value is None else f"{value:g} s"


def _differences(stored: SubmittedContent, sent: SubmittedContent) -> list[str]:
    """What differs between a stored response and a resend of it, in words."""
    parts = []
    if sent.instrument != stored.instrument:
        parts.append(f"the instrument ({sent.instrument}, stored: {stored.instrument})")
    if sent.language != stored.language:
        parts.append(f"the language ({sent.language}, stored: {stored.language})")
    missing = set(stored.answers) - set(sent.answers)
    if missing:
        parts.append(f"items {_items(missing)} are missing from this submission")
    extra = set(sent.answers) - set(stored.answers)
    if extra:
        parts.append(f"items {_items(extra)} are not in the stored response")
    common = set(stored.answers) & set(sent.answers)
    values = {i for i in common if sent.answers[i][0] != stored.answers[i][0]}
    if values and values == set(stored.answers):
        parts.append(f"the answers to all {len(values)} items differ")
    elif values:
        parts.append(f"the answers to items {_items(values)} differ")
    times = {i for i in common - values if sent.answers[i][1] != stored.answers[i][1]}
    if times:
        parts.append(f"the answer times of items {_items(times)} differ")
    if sent.total_time_s != stored.total_time_s:
        parts.append(
            f"the total time differs ({_seconds(sent.total_time_s)}, "
            f"stored: {_seconds(stored.total_time_s)})"
        )
    return parts or ["the content differs"]


def _retry_of(session: Session, stored: Response, sent: SubmittedContent) -> Response:
    """``stored`` when ``sent`` is the same content (a retry); otherwise a Conflict that says
    what differs. Nothing is written either way."""
    stored_hash = stored.content_sha256
    content = None
    if stored_hash is None:  # written in bulk (demo, import): hash what it stores
        content = _stored_content(session, stored)
        stored_hash = content.sha256()
    if stored_hash == sent.sha256():
        return stored
    content = content or _stored_content(session, stored)
    when = stored.submitted_at.strftime("%Y-%m-%d %H:%M:%S UTC")
    raise Conflict(
        f"Not stored: this questionnaire (client id {stored.client_id}) was already submitted "
        f"with other content; compared with the stored response of {when} (response "
        f"{stored.id}), " + "; ".join(_differences(content, sent)) + ". The stored answers "
        "stand and nothing was changed: ask the participant which answers are right; the "
        "experimenter can correct the stored response (the original is kept)."
    )


def _existing_by_client_id(session: Session, client_id: str) -> Response | None:
    return session.exec(select(Response).where(Response.client_id == client_id)).first()


def _stored_meanwhile(
    session: Session, client_id: str, submission: ResponseSubmit
) -> Response | None:
    """The response a concurrent copy of this submission (a double tap) stored after this
    request began; read in a fresh transaction, since the current one may predate it."""
    session.commit()
    stored = _existing_by_client_id(session, client_id)
    if stored is not None and stored.block_id == submission.block_id:
        return stored
    return None


class SubmittedDraft(NamedTuple):
    """What a submission takes from its draft: the item order it showed, and its id."""

    id: int
    item_order_seed: int
    item_order: list[str]


_MODEL = TypeVar("_MODEL", bound=SQLModel)


def _built_as_loaded(model: type[_MODEL], columns: Mapping[str, Any]) -> _MODEL:
    """A row read or written by Core, as an object built the way the ORM builds a row it
    loads: its values set directly, nothing tracked (it is in no session, has nothing to
    flush). Only for what the submission reads and does not change through the ORM.

    SQLModel's constructor would pass each field through SQLAlchemy's and pydantic's
    setattr (0.15 ms a response), and an ORM query costs about twice the same Core one.
    """
    mapper = sa.inspect(model)
    if not mapper.configured:  # as a constructor or a query would
        configure_mappers()
    built: _MODEL = mapper.class_manager.new_instance()
    built.__dict__.update(columns)
    return built


def _block_and_draft(
    session: Session, block_id: int, instrument_key: str
) -> tuple[SessionBlock | None, SubmittedDraft | None]:
    """The block and its draft of this instrument (if any), in one statement (Core)."""
    params = {"block_id": block_id, "instrument": instrument_key}
    row = session.connection().execute(_BLOCK_AND_DRAFT, params).first()
    if row is None:
        return None, None
    columns = row._asdict()
    draft_id, seed, order = (columns.pop(name) for name in _DRAFT_COLUMNS)
    draft = None if draft_id is None else SubmittedDraft(draft_id, seed, order)
    return _built_as_loaded(SessionBlock, columns), draft


# The submission's reads and writes, built once (building a statement costs more than running
# it).
_BLOCKS_TABLE: sa.Table = SessionBlock.__table__  # type: ignore[assignment]
_DRAFT_COLUMNS = ("draft_id", "draft_item_order_seed", "draft_item_order")
_BLOCK_AND_DRAFT = (
    sa.select(
        _BLOCKS_TABLE,
        *(_DRAFTS.c[name[len("draft_") :]].label(name) for name in _DRAFT_COLUMNS),
    )
    .outerjoin(
        _DRAFTS,
        sa.and_(
            _DRAFTS.c.block_id == _BLOCKS_TABLE.c.id,
            _DRAFTS.c.instrument == sa.bindparam("instrument"),
        ),
    )
    .where(_BLOCKS_TABLE.c.id == sa.bindparam("block_id"))
)
_ANSWERS_TABLE: sa.Table = Answer.__table__  # type: ignore[assignment]
# RETURNING makes SQLAlchemy send a list of rows as one INSERT ... VALUES (...), (...)
# ("insertmanyvalues"); without it psycopg sends one INSERT per row (18 per questionnaire,
# each with its own parameter handling), about 0.7 ms of a PostgreSQL submission's CPU.
_INSERT_ANSWERS = sa.insert(_ANSWERS_TABLE).returning(_ANSWERS_TABLE.c.id)
_RESPONSES_TABLE: sa.Table = Response.__table__  # type: ignore[assignment]
_INSERT_RESPONSE = sa.insert(_RESPONSES_TABLE).returning(_RESPONSES_TABLE.c.id)
_DELETE_DRAFT = sa.delete(_DRAFTS).where(_DRAFTS.c.id == sa.bindparam("draft_id"))


_RESPONSES_OF_CLIENT_OR_BLOCK = sa.select(_RESPONSES_TABLE).where(
    sa.or_(
        _RESPONSES_TABLE.c.client_id == sa.bindparam("client_id"),
        _RESPONSES_TABLE.c.block_id == sa.bindparam("block_id"),
    )
)


def _responses_of_client_or_block(
    session: Session, client_id: str, block_id: int
) -> list[Response]:
    """The responses stored under this client id or for this block, read by Core."""
    params = {"client_id": client_id, "block_id": block_id}
    rows = session.connection().execute(_RESPONSES_OF_CLIENT_OR_BLOCK, params)
    return [_built_as_loaded(Response, row._asdict()) for row in rows]


def submit_response(
    session: Session,
    *,
    study: Study,
    visit: StudySession,
    submission: ResponseSubmit,
    device: TabletDevice | None = None,
    entered_by: User | None = None,
) -> tuple[Response, bool]:
    """Store a questionnaire; returns (response, created).

    A retry (same client id, same content) returns the stored one; the same client id with
    other content is a Conflict naming what differs, and nothing is written.

    Two reads load what every check needs (the responses stored under this client id or for
    this block; the block with its draft), and the response, its answers (one multi-row
    insert), the draft's removal, the audit event and the block's new state are written in
    one transaction with one commit.
    """
    try:
        client_id = submission.normalized_client_id()
    except ValueError as exc:
        raise InvalidInput(str(exc)) from None
    instruments = study_instruments(study)
    stored = _responses_of_client_or_block(session, client_id, submission.block_id)
    existing = next((r for r in stored if r.client_id == client_id), None)
    if existing is not None:
        if existing.block_id != submission.block_id or not existing.instrument.startswith(
            submission.instrument + "/"
        ):
            raise Conflict("This client_id was already used for another questionnaire.")
        instrument = _instrument_for(study, submission.instrument, submission.version, instruments)
        return _retry_of(session, existing, _submitted_content(submission, instrument)), False

    # The draft is looked up under the key the submission names; a wrong version is refused
    # just below, before the draft is used.
    claimed_key = f"{submission.instrument}/{submission.version}"
    block, draft = _block_and_draft(session, submission.block_id, claimed_key)
    _check_block_of_visit(block, visit, submission.block_id)
    assert block is not None
    instrument = _instrument_for(study, submission.instrument, submission.version, instruments)
    content = _submitted_content(submission, instrument)
    overridden = block.status == BlockStatus.completed and block.override_reason
    if block.status != BlockStatus.awaiting_questionnaire and not overridden:
        if (stored_now := _stored_meanwhile(session, client_id, submission)) is not None:
            return _retry_of(session, stored_now, content), False
        raise Conflict(
            f"The questionnaire of block {block.block_index + 1} is not due "
            f"(block is {block.status})."
        )
    already = next((r for r in stored if r.instrument == instrument.key), None)
    if already is not None:
        if (stored_now := _stored_meanwhile(session, client_id, submission)) is not None:
            return _retry_of(session, stored_now, content), False
        raise Conflict(
            f"Block {block.block_index + 1} already has its {instrument.key} answers "
            f"(response {already.id}); they cannot be submitted twice."
        )
    given = Counter(a.item for a in submission.answers)
    repeated = sorted(item for item, count in given.items() if count > 1)
    if repeated:
        raise InvalidInput(f"Each item may be answered once; repeated: {repeated}.")
    values = {a.item: a.value for a in submission.answers}
    _check_values(instrument.instrument, values, complete=True)

    if draft is not None:
        seed, order = draft.item_order_seed, draft.item_order
    else:
        seed = submission.item_order_seed if submission.item_order_seed is not None else 0
        order = item_order([i.id for i in instrument.instrument.items], seed)
    # Every column but the id (the database's to give): a Core insert, no unit-of-work flush.
    row = {
        "client_id": client_id,
        "study_id": study.id,
        "session_id": visit.id,
        "block_id": block.id,
        "instrument": instrument.key,
        "language": content.language,
        "item_order_seed": seed,
        "item_order": order,
        "total_time_s": submission.total_time_s,
        "source": "paper" if entered_by is not None else "tablet",
        "device_id": device.id if device else None,
        "entered_by_id": entered_by.id if entered_by else None,
        "submitted_at": utcnow(),
        "content_sha256": content.sha256(),
    }
    try:
        response_id = session.connection().execute(_INSERT_RESPONSE, row).scalar_one()
    except sa.exc.IntegrityError:
        # A double tap (or a second tablet of the visit, which shares the draft's client id)
        # raced this one to the insert: the first one won; this is a retry only if the same.
        session.rollback()
        winner = _existing_by_client_id(session, client_id)
        if winner is not None:
            return _retry_of(session, winner, content), False
        raise Conflict(
            "This questionnaire was submitted at the same moment from elsewhere."
        ) from None
    response = _built_as_loaded(Response, {**row, "id": response_id})
    # The answers are plain rows (validated above): one multi-row insert, no ORM objects.
    session.connection().execute(
        _INSERT_ANSWERS,
        [
            {
                "response_id": response.id,
                "item": answer.item,
                "value": answer.value,
                "item_time_ms": answer.time_ms,
            }
            for answer in submission.answers
        ],
    )
    if draft is not None:
        # Core, as the inserts: a unit-of-work flush would cost more than the rows written.
        session.connection().execute(_DELETE_DRAFT, {"draft_id": draft.id})
    submitted = event_row(
        actor=entered_by or (f"tablet:{device.id}" if device else None),
        action="response.submit",
        entity_type="response",
        entity_id=response.id,
        study_id=study.id,
        after={
            "block": block.id,
            "instrument": instrument.key,
            "client_id": client_id,
            "source": response.source,
        },
    )
    completes_block = False
    if block.status == BlockStatus.awaiting_questionnaire:
        if len(instruments) == 1:
            answered = {instrument.key}  # this response is the block's only questionnaire
        else:
            # Read back inside this write transaction: another instrument of the block may
            # have been stored since the reads above.
            session.flush()
            answered = _answered_instruments(session, block)
        completes_block = all(i.key in answered for i in instruments)
    if completes_block:
        # The submission's audit event goes in one insert with the block's (before it).
        record_questionnaire_submitted(
            session, study=study, block=block, actor=response.source, events_before=[submitted]
        )
    else:
        insert_events(session, [submitted])
    response_scores.store(session, response, instrument.instrument, submission.answers)
    session.commit()
    return response, True


# --- corrections and views -------------------------------------------------------------------


def get_response(session: Session, study: Study, response_id: int) -> Response:
    response = session.get(Response, response_id)
    if response is None or response.study_id != study.id:
        raise NotFound(f"No response {response_id} in study {study.slug!r}.")
    return response


def correct_answer(
    session: Session, *, study: Study, response: Response, correction: CorrectionCreate, actor: User
) -> AnswerCorrection:
    """Correct one value of a submitted response; the original stays and the change is audited."""
    instrument_id, version = response.instrument.split("/", 1)
    instrument = load_instrument(instrument_id, version)
    answer = session.exec(
        select(Answer).where(Answer.response_id == response.id, Answer.item == correction.item)
    ).first()
    if answer is None:
        raise InvalidInput(f"Response {response.id} has no item {correction.item!r}.")
    _check_values(instrument, {correction.item: correction.value}, complete=False)
    current = _current_values(session, [answer]).get(answer.id, answer.value)
    if current == correction.value:
        raise Conflict(f"{correction.item} is already {correction.value}; nothing to correct.")
    row = AnswerCorrection(
        answer_id=answer.id,
        old_value=current,
        new_value=correction.value,
        reason=correction.reason,
        corrected_by_id=actor.id,
    )
    session.add(row)
    record_event(
        session,
        actor=actor,
        action="answer.correct",
        entity_type="response",
        entity_id=response.id,
        study_id=study.id,
        before={"item": correction.item, "value": current},
        after={"item": correction.item, "value": correction.value, "reason": correction.reason},
    )
    session.flush()  # the correction's id: the response's stored scores include it
    response_scores.rescore(session, [response.id])
    session.commit()
    return row


def _current_values(session: Session, answers: list[Answer]) -> dict[int, int]:
    """answer id -> latest corrected value, for answers that were corrected."""
    ids = [a.id for a in answers]
    if not ids:
        return {}
    rows = session.exec(
        select(AnswerCorrection)
        .where(col(AnswerCorrection.answer_id).in_(ids))
        .order_by(col(AnswerCorrection.corrected_at), col(AnswerCorrection.id))
    )
    return {row.answer_id: row.new_value for row in rows}


def list_responses(
    session: Session,
    *,
    study: Study,
    session_id: int | None = None,
    limit: int = 100,
    offset: int = 0,
) -> Page[ResponsePublic]:
    """Submitted responses with factor scores, oldest first: one page and the number matching.

    Set-based: six statements whatever the page size (count, page, blocks and participants,
    answers, corrections, conditions), and one scoring per instrument for the whole page.
    """
    filters: list[Any] = [Response.study_id == study.id]
    if session_id is not None:
        filters.append(Response.session_id == session_id)
    responses, total = select_page(
        session,
        Response,
        where=filters,
        order_by=[col(Response.submitted_at), col(Response.id)],
        limit=limit,
        offset=offset,
    )
    return Page(_responses_public(session, study=study, responses=responses), total)


def response_public(session: Session, *, study: Study, response: Response) -> ResponsePublic:
    (public,) = _responses_public(session, study=study, responses=[response])
    return public


def response_instrument(response: Response) -> dict[str, Any]:
    """The instrument of a stored response as the tablet showed it (its language), items in
    the instrument's own order: the texts and scale a page shows beside the stored values."""
    instrument = load_instrument(*response.instrument.split("/", 1))
    return render_instrument(instrument, response.language, [i.id for i in instrument.items])


# --- paper entry -----------------------------------------------------------------------------


@dataclass(frozen=True)
class PaperEntry:
    """What can be entered from paper for one block: its open questionnaires, or why none."""

    block: SessionBlock
    condition: str
    instruments: list[dict[str, Any]]
    answered: dict[str, int]
    refusal: str | None


def paper_entry(
    session: Session, *, study: Study, visit: StudySession, block_id: int
) -> PaperEntry:
    """The block's questionnaires not answered yet, rendered as the tablet renders them (items in
    the instrument's order, as on the paper form), under the rules :func:`submit_response`
    applies: the block awaits its questionnaire, or its wait was overridden (answered on paper).
    """
    block = session.get(SessionBlock, block_id)
    if block is None or block.session_id != visit.id:
        raise NotFound(
            f"Visit {visit.id} has no block {block_id}: open paper entry from the visit's console."
        )
    number = block.block_index + 1
    answered = dict(
        session.exec(
            select(Response.instrument, Response.id).where(Response.block_id == block.id)
        ).all()
    )
    pending = [i for i in study_instruments(study) if i.key not in answered]
    overridden = block.status == BlockStatus.completed and block.override_reason
    refusal = None
    if not pending:
        refusal = (
            f"Block {number} already has all its questionnaires; they cannot be entered twice. "
            "To change an answer, correct the stored response (the original is kept)."
        )
    elif block.status != BlockStatus.awaiting_questionnaire and not overridden:
        refusal = (
            f"The questionnaire of block {number} is not due (block is {block.status}): paper "
            "answers are entered once the block's trials are done, while the console waits "
            "for its questionnaire or after it was overridden."
        )
    instruments = (
        []
        if refusal
        else [
            {
                **render_instrument(
                    i.instrument, i.use.language, [item.id for item in i.instrument.items]
                ),
                "key": i.key,
            }
            for i in pending
        ]
    )
    condition = conditions_by_id(session, study)[block.condition_id].code
    return PaperEntry(block, condition, instruments, answered, refusal)


@dataclass(frozen=True)
class _ResponsePlace:
    block_index: int
    condition_id: int
    participant: str


def _response_places(session: Session, ids: list[int]) -> dict[int, _ResponsePlace]:
    """Response id -> its block's index and condition, and its participant's code."""
    query = (
        select(Response.id, SessionBlock.block_index, SessionBlock.condition_id, Participant.code)
        .join(SessionBlock, col(SessionBlock.id) == col(Response.block_id))
        .join(StudySession, col(StudySession.id) == col(Response.session_id))
        .outerjoin(Participant, col(Participant.id) == col(StudySession.participant_id))
        .where(col(Response.id).in_(ids))
    )
    return {
        response_id: _ResponsePlace(block_index, condition_id, code or "?")
        for response_id, block_index, condition_id, code in session.exec(query)
    }


class _StoredAnswer(NamedTuple):
    id: int
    item: str
    value: int
    item_time_ms: int | None


def _answers_by_response(session: Session, ids: list[int]) -> dict[int, list[_StoredAnswer]]:
    """Response id -> its answers, read as plain rows (a page may hold 18,000 of them)."""
    by_response: dict[int, list[_StoredAnswer]] = {i: [] for i in ids}
    query = (
        select(Answer.response_id, Answer.id, Answer.item, Answer.value, Answer.item_time_ms)
        .where(col(Answer.response_id).in_(ids))
        .order_by(col(Answer.response_id), col(Answer.id))
    )
    for response_id, *answer in session.exec(query):
        by_response[response_id].append(_StoredAnswer(*answer))
    return by_response


class _StoredCorrection(NamedTuple):
    response_id: int
    answer_id: int
    item: str
    old_value: int
    new_value: int
    reason: str
    corrected_by: str | None
    corrected_at: datetime


def _corrections_by_response(
    session: Session, ids: list[int]
) -> dict[int, list[_StoredCorrection]]:
    """Response id -> the corrections of its answers, oldest first (the history)."""
    query = (
        select(
            Answer.response_id,
            AnswerCorrection.answer_id,
            Answer.item,
            AnswerCorrection.old_value,
            AnswerCorrection.new_value,
            AnswerCorrection.reason,
            User.username,
            AnswerCorrection.corrected_at,
        )
        .join(Answer, col(Answer.id) == col(AnswerCorrection.answer_id))
        .outerjoin(User, col(User.id) == col(AnswerCorrection.corrected_by_id))
        .where(col(Answer.response_id).in_(ids))
        .order_by(col(AnswerCorrection.corrected_at), col(AnswerCorrection.id))
    )
    by_response: dict[int, list[_StoredCorrection]] = {}
    for row in session.exec(query):
        by_response.setdefault(row[0], []).append(_StoredCorrection(*row))
    return by_response


def _page_scores(
    responses: list[Response], values: dict[int, dict[str, int]]
) -> dict[int, dict[str, dict[str, float | None]]]:
    """Response id -> factor -> score and score_norm: one scoring per instrument of the page."""
    scores: dict[int, dict[str, dict[str, float | None]]] = {}
    by_instrument: dict[str, list[int]] = {}
    for response in responses:
        assert response.id is not None
        by_instrument.setdefault(response.instrument, []).append(response.id)
    for key, ids in by_instrument.items():
        instrument = load_instrument(*key.split("/", 1))
        frame = pd.DataFrame(
            [
                {"response_id": rid, "item": item, "value": value}
                for rid in ids
                for item, value in values[rid].items()
            ],
            columns=["response_id", "item", "value"],
        )
        scored = factor_scores(
            frame,
            item_factor_map(instrument),
            scale_min=instrument.scale.min,
            scale_max=instrument.scale.max,
            reverse_items=reverse_keyed_items(instrument),
        )
        for row in scored.itertuples():
            scores.setdefault(int(row.response_id), {})[str(row.factor)] = {
                "score": float(row.score),
                "score_norm": float(row.score_norm),
            }
    return scores


def _responses_public(
    session: Session, *, study: Study, responses: list[Response]
) -> list[ResponsePublic]:
    """The API views of ``responses``, with a fixed number of statements for any number."""
    if not responses:
        return []
    ids = [r.id for r in responses if r.id is not None]
    places = _response_places(session, ids)
    answers = _answers_by_response(session, ids)
    history = _corrections_by_response(session, ids)
    # The latest correction of an answer is its value (the history is oldest first).
    corrected = {c.answer_id: c.new_value for rows in history.values() for c in rows}
    conditions = conditions_by_id(session, study)
    values = {
        rid: {a.item: corrected.get(a.id, a.value) for a in rows} for rid, rows in answers.items()
    }
    scores = _page_scores(responses, values)
    publics: list[ResponsePublic] = []
    for response in responses:
        assert response.id is not None
        instrument = load_instrument(*response.instrument.split("/", 1))
        factors = item_factor_map(instrument)
        order = {item.id: i for i, item in enumerate(instrument.items)}
        place = places[response.id]
        publics.append(
            ResponsePublic(
                id=response.id,
                client_id=response.client_id,
                session_id=response.session_id,
                block_id=response.block_id,
                block_index=place.block_index,
                participant=place.participant,
                condition=conditions[place.condition_id].code,
                instrument=response.instrument,
                language=response.language,
                source=response.source,
                item_order_seed=response.item_order_seed,
                item_order=response.item_order,
                total_time_s=response.total_time_s,
                submitted_at=response.submitted_at,
                scores=scores.get(response.id, {}),
                answers=[
                    AnswerPublic(
                        item=a.item,
                        factor=factors[a.item],
                        value=corrected.get(a.id, a.value),
                        original_value=a.value,
                        corrected=a.id in corrected,
                        item_time_ms=a.item_time_ms,
                    )
                    for a in sorted(answers[response.id], key=lambda a: order.get(a.item, 0))
                ],
                corrections=[
                    CorrectionPublic(
                        item=c.item,
                        before=c.old_value,
                        after=c.new_value,
                        reason=c.reason,
                        corrected_by=c.corrected_by,
                        corrected_at=c.corrected_at,
                    )
                    for c in history.get(response.id, [])
                ],
            )
        )
    return publics
