"""The rows a submission stores, and the response it returns, are what SQLModel would make.

The submission builds the response's row by hand for its Core insert, reads its responses and
its block by Core, and returns objects built as the ORM builds the rows it loads (SQLModel's
constructor and ORM queries cost more than the rows). These tests hold the stored row to the
one the constructor makes of the same values (its defaults included), and the returned
objects to the rows as the ORM loads them, on the edge cases: with and without a draft, from
a tablet or from paper, without a total time or item times, and on a retry.
"""

from __future__ import annotations

import uuid
from typing import Any

import sqlalchemy as sa
from sqlmodel import Session, col, select

from app.models import (
    AuditEvent,
    QuestionnaireDraft,
    Response,
    SessionBlock,
    Study,
    TabletDevice,
    User,
)
from app.models.questionnaire import ResponseSubmit
from app.services import tablets
from app.services.questionnaires import (
    _block_and_draft,
    content_sha256,
    item_order,
    submit_response,
    tablet_state,
)
from hcbench_wire.clock import utcnow
from tests import factories

_RESPONSES: sa.Table = Response.__table__  # type: ignore[assignment]


def _row_made_by_the_constructor(**fields: Any) -> dict[str, Any]:
    """The row as the submission wrote it before: SQLModel's constructor filling the
    defaults, every column but the id read back from the object."""
    response = Response(**fields)
    return {c.key: getattr(response, c.key) for c in _RESPONSES.columns if c.key != "id"}


def _stored_row(db: Session, response_id: int) -> dict[str, Any]:
    row = db.connection().execute(sa.select(_RESPONSES).where(_RESPONSES.c.id == response_id))
    return dict(row.one()._asdict())


def _loaded(db: Session, model: type[Any], row_id: int) -> dict[str, Any]:
    """The row as the ORM loads it, afresh (not from this session's identity map)."""
    with Session(db.get_bind()) as fresh:
        return fresh.get_one(model, row_id).model_dump()


def _paired_device(db: Session, visit: Any) -> TabletDevice:
    pairing = tablets.create_pairing(db, visit=visit, public_url="http://x", actor=None)
    tablets.pair_device(db, code=pairing.code)
    return db.exec(select(TabletDevice).where(TabletDevice.session_id == visit.id)).one()


def _submission(block_id: int, client_id: str, **changes: Any) -> ResponseSubmit:
    fields: dict[str, Any] = {
        "client_id": client_id,
        "block_id": block_id,
        "instrument": "rosas",
        "version": "1",
        "answers": factories.rosas_answers(4),
        **changes,
    }
    return ResponseSubmit(**fields)


def _expected_row(
    submission: ResponseSubmit,
    *,
    study: Study,
    visit: Any,
    seed: int,
    order: list[str],
    language: str,
    submitted_at: Any,
    device: TabletDevice | None = None,
    entered_by: User | None = None,
) -> dict[str, Any]:
    answers = [(a.item, a.value, a.time_ms) for a in submission.answers]
    return _row_made_by_the_constructor(
        client_id=submission.normalized_client_id(),
        study_id=study.id,
        session_id=visit.id,
        block_id=submission.block_id,
        instrument="rosas/1",
        language=language,
        item_order_seed=seed,
        item_order=order,
        total_time_s=submission.total_time_s,
        source="paper" if entered_by is not None else "tablet",
        device_id=device.id if device is not None else None,
        entered_by_id=entered_by.id if entered_by is not None else None,
        content_sha256=content_sha256("rosas/1", language, answers, submission.total_time_s),
        submitted_at=submitted_at,
    )


def test_a_tablet_submission_with_its_draft_stores_the_row_the_constructor_makes(
    db: Session,
) -> None:
    study = factories.make_study(db)
    visit = factories.visit_awaiting_questionnaire(db, study)
    device = _paired_device(db, visit)
    due = tablet_state(db, study=study, visit=visit)["questionnaire"]  # makes the draft
    draft = db.exec(
        select(QuestionnaireDraft).where(QuestionnaireDraft.client_id == due["client_id"])
    ).one()
    submission = _submission(due["block_id"], due["client_id"], total_time_s=61.5)
    before = utcnow()

    response, created = submit_response(
        db, study=study, visit=visit, submission=submission, device=device
    )

    assert created and response.id is not None
    stored = _stored_row(db, response.id)
    response_id = stored.pop("id")
    assert before <= stored["submitted_at"] <= utcnow()
    assert stored == _expected_row(
        submission,
        study=study,
        visit=visit,
        seed=draft.item_order_seed,
        order=draft.item_order,
        language=due["instrument"]["language"],
        submitted_at=response.submitted_at,
        device=device,
    )
    # The object returned is the row as the ORM would load it, id included.
    assert response_id == response.id
    assert response.model_dump() == _loaded(db, Response, response.id)
    assert _gone(db, draft.id)  # the draft went with the submission


def _gone(db: Session, draft_id: int) -> bool:
    with Session(db.get_bind()) as fresh:
        return fresh.get(QuestionnaireDraft, draft_id) is None


def test_a_paper_entry_without_draft_or_times_stores_the_row_the_constructor_makes(
    db: Session,
) -> None:
    study = factories.make_study(db)
    visit = factories.visit_awaiting_questionnaire(db, study)
    experimenter = factories.make_user(db)
    block = factories.first_block(db, visit)
    answers = [{**a, "time_ms": None} for a in factories.rosas_answers(3)]
    submission = _submission(
        block.id,  # type: ignore[arg-type]
        str(uuid.uuid4()),
        answers=answers,
        item_order_seed=7,
        language="de",
    )

    response, created = submit_response(
        db, study=study, visit=visit, submission=submission, entered_by=experimenter
    )

    assert created and response.id is not None
    stored = _stored_row(db, response.id)
    stored.pop("id")
    items = [a["item"] for a in factories.rosas_answers()]
    assert stored == _expected_row(
        submission,
        study=study,
        visit=visit,
        seed=7,
        order=item_order(items, 7),
        language="de",
        submitted_at=response.submitted_at,
        entered_by=experimenter,
    )
    assert stored["total_time_s"] is None and stored["device_id"] is None
    assert response.model_dump() == _loaded(db, Response, response.id)


def test_a_retry_returns_the_stored_response_as_the_orm_loads_it(db: Session) -> None:
    study = factories.make_study(db)
    visit = factories.visit_awaiting_questionnaire(db, study)
    due = tablet_state(db, study=study, visit=visit)["questionnaire"]
    submission = _submission(due["block_id"], due["client_id"], total_time_s=12.0)
    first, created = submit_response(db, study=study, visit=visit, submission=submission)
    assert created and first.id is not None

    again, created_again = submit_response(db, study=study, visit=visit, submission=submission)

    assert not created_again
    assert again.model_dump() == first.model_dump() == _loaded(db, Response, first.id)


def test_the_block_read_by_core_is_the_block_the_orm_loads(db: Session) -> None:
    study = factories.make_study(db)
    visit = factories.visit_awaiting_questionnaire(db, study)
    due = tablet_state(db, study=study, visit=visit)["questionnaire"]
    draft = db.exec(
        select(QuestionnaireDraft).where(QuestionnaireDraft.client_id == due["client_id"])
    ).one()

    block, found = _block_and_draft(db, due["block_id"], "rosas/1")
    _, none = _block_and_draft(db, due["block_id"], "rosas/2")

    assert block is not None and block.model_dump() == _loaded(db, SessionBlock, due["block_id"])
    assert found is not None
    assert (found.id, found.item_order_seed, found.item_order) == (
        draft.id,
        draft.item_order_seed,
        draft.item_order,
    )
    assert none is None
    assert _block_and_draft(db, 10**9, "rosas/1") == (None, None)


def test_the_submission_and_the_block_audit_events_are_written_in_this_order(
    db: Session,
) -> None:
    study = factories.make_study(db)
    visit = factories.visit_awaiting_questionnaire(db, study)
    device = _paired_device(db, visit)
    due = tablet_state(db, study=study, visit=visit)["questionnaire"]
    submission = _submission(due["block_id"], due["client_id"])
    before = utcnow()

    response, _ = submit_response(
        db, study=study, visit=visit, submission=submission, device=device
    )

    events = db.exec(
        select(AuditEvent).where(AuditEvent.at >= before).order_by(col(AuditEvent.id))
    ).all()
    rows = [
        (e.actor, e.action, e.entity_type, e.entity_id, e.study_id, e.before, e.after)
        for e in events
    ]
    assert rows == [
        (
            f"tablet:{device.id}",
            "response.submit",
            "response",
            str(response.id),
            study.id,
            None,
            {
                "block": due["block_id"],
                "instrument": "rosas/1",
                "client_id": submission.normalized_client_id(),
                "source": "tablet",
            },
        ),
        (
            "tablet",
            "block.questionnaire_submitted",
            "block",
            str(due["block_id"]),
            study.id,
            {"status": "awaiting_questionnaire"},
            {"status": "completed"},
        ),
    ]
    assert events[0].at <= events[1].at <= utcnow()
