"""A tablet submission's cost in statements: one commit (one fsync), the answers in one insert.

A regression guard on what the request does, not on how long it takes (bench/tablet.py
measures that): every check still runs (device token, CSRF, block state, instrument, values,
audit, the block's new state), from a fixed handful of reads.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import timedelta
from typing import Any

import pytest
import sqlalchemy as sa
from fastapi.testclient import TestClient
from sqlmodel import Session, select

from app.errors import Conflict
from app.models import (
    Answer,
    AuditEvent,
    BlockStatus,
    QuestionnaireDraft,
    Response,
    SessionBlock,
    TabletDevice,
)
from app.services import sessions
from hcbench_wire.clock import utcnow
from tests import factories
from tests.support.tablet import TabletClient

# Reads a submission needs: the device with its visit and study; the responses stored under
# this client id or for this block; the block with its draft; the visit's blocks (is the
# visit complete?).
SUBMISSION_READS = 4


@pytest.fixture
def study(db: Session):  # type: ignore[no-untyped-def]
    return factories.make_study(db, slug="statements")


@pytest.fixture
def visit(db: Session, study):  # type: ignore[no-untyped-def]
    return factories.visit_awaiting_questionnaire(db, study)


@pytest.fixture
def tablet(client: TestClient, app, visit, experimenter_headers):  # type: ignore[no-untyped-def]
    pairing = client.post(
        f"/api/studies/statements/sessions/{visit.id}/tablet/pairing",
        headers=experimenter_headers,
    )
    assert pairing.status_code == 201, pairing.text
    device = TabletClient(app)
    assert device.pair(pairing.json()["code"]).status_code == 200
    return device


@contextmanager
def counted_statements(engine: sa.Engine) -> Iterator[dict[str, Any]]:
    """The statements (by first word, and the tables answers go to) and commits meanwhile."""
    seen: dict[str, Any] = {
        "kinds": Counter(),
        "answer_inserts": 0,
        "answer_values_per_statement": [],
        "commits": 0,
    }

    def on_statement(_conn: Any, _cursor: Any, statement: str, params: Any, *_args: Any) -> None:
        seen["kinds"][statement.split(None, 1)[0].upper()] += 1
        if statement.lstrip().upper().startswith("INSERT INTO ANSWERS"):
            seen["answer_inserts"] += 1
            # An executemany is one event too, with a list of parameter sets, and psycopg
            # sends it as one INSERT per row; one INSERT ... VALUES (...), (...) has one set.
            one_set = isinstance(params, tuple | dict)
            seen["answer_values_per_statement"].append(len(params) if one_set else 0)

    def on_commit(_conn: Any) -> None:
        seen["commits"] += 1

    sa.event.listen(engine, "before_cursor_execute", on_statement)
    sa.event.listen(engine, "commit", on_commit)
    try:
        yield seen
    finally:
        sa.event.remove(engine, "before_cursor_execute", on_statement)
        sa.event.remove(engine, "commit", on_commit)


def _submission(state: dict[str, Any]) -> dict[str, Any]:
    q = state["questionnaire"]
    return {
        "client_id": q["client_id"],
        "block_id": q["block_id"],
        "instrument": q["instrument"]["id"],
        "version": q["instrument"]["version"],
        "item_order_seed": q["item_order_seed"],
        "answers": factories.rosas_answers(4),
        "total_time_s": 30.0,
    }


def test_a_submission_commits_once_and_inserts_its_answers_in_one_statement(
    app, tablet, db: Session
) -> None:  # type: ignore[no-untyped-def]
    body = _submission(tablet.state().json())

    with counted_statements(app.state.engine) as seen:
        submitted = tablet.submit(body)

    assert submitted.status_code == 201, submitted.text
    assert seen["commits"] == 1
    assert seen["answer_inserts"] == 1
    # Every answer's four columns in that one statement.
    assert seen["answer_values_per_statement"] == [4 * len(body["answers"])]
    assert seen["kinds"]["SELECT"] <= SUBMISSION_READS
    # Everything was stored in that one transaction: 18 answers, the audit, the block's state.
    response = db.exec(select(Response).where(Response.client_id == body["client_id"])).one()
    answers = db.exec(select(Answer).where(Answer.response_id == response.id)).all()
    assert sorted(a.item for a in answers) == sorted(a["item"] for a in body["answers"])
    block = db.get(SessionBlock, body["block_id"])
    assert block is not None and block.status == BlockStatus.completed
    actions = set(db.exec(select(AuditEvent.action)).all())
    assert {"response.submit", "block.questionnaire_submitted"} <= actions


def test_a_device_not_seen_lately_is_marked_seen_in_the_submissions_own_commit(
    app, tablet, db: Session, visit
) -> None:  # type: ignore[no-untyped-def]
    body = _submission(tablet.state().json())
    device = db.exec(select(TabletDevice).where(TabletDevice.session_id == visit.id)).one()
    long_ago = utcnow() - timedelta(minutes=5)
    device.last_seen_at = long_ago
    db.add(device)
    db.commit()

    with counted_statements(app.state.engine) as seen:
        submitted = tablet.submit(body)

    assert submitted.status_code == 201, submitted.text
    assert seen["commits"] == 1
    db.expire_all()
    seen_at = db.get(TabletDevice, device.id).last_seen_at  # type: ignore[union-attr]
    assert seen_at is not None and seen_at > long_ago


def test_a_refused_submission_commits_nothing(app, tablet, db: Session) -> None:  # type: ignore[no-untyped-def]
    body = _submission(tablet.state().json())
    body["answers"] = body["answers"][:-1]  # one item missing: refused whole

    with counted_statements(app.state.engine) as seen:
        refused = tablet.submit(body)

    assert refused.status_code == 422, refused.text
    assert "missing answers" in refused.json()["detail"]
    assert seen["commits"] == 0 and seen["answer_inserts"] == 0
    assert db.exec(select(Response).where(Response.client_id == body["client_id"])).first() is None


def _see_device_long_ago(db: Session, visit) -> tuple[TabletDevice, object]:  # type: ignore[no-untyped-def]
    device = db.exec(select(TabletDevice).where(TabletDevice.session_id == visit.id)).one()
    long_ago = utcnow() - timedelta(minutes=5)
    device.last_seen_at = long_ago
    db.add(device)
    db.commit()
    return device, long_ago


def test_the_state_that_makes_the_draft_commits_once_with_the_device_seen(
    app, tablet, db: Session, visit
) -> None:  # type: ignore[no-untyped-def]
    device, long_ago = _see_device_long_ago(db, visit)

    with counted_statements(app.state.engine) as seen:
        state = tablet.state()

    assert state.status_code == 200, state.text
    assert state.json()["state"] == "questionnaire"
    # The new draft and the device's "last seen" in one commit (one fsync), not two.
    assert seen["commits"] == 1
    db.expire_all()
    draft = db.exec(
        select(QuestionnaireDraft).where(
            QuestionnaireDraft.block_id == state.json()["questionnaire"]["block_id"]
        )
    ).one()
    assert draft.client_id == state.json()["questionnaire"]["client_id"]
    seen_at = db.get(TabletDevice, device.id).last_seen_at  # type: ignore[union-attr]
    assert seen_at is not None and seen_at > long_ago


def test_a_state_that_writes_nothing_else_still_commits_the_device_seen(
    app, tablet, db: Session, visit
) -> None:  # type: ignore[no-untyped-def]
    first = tablet.state().json()  # makes the draft
    device, long_ago = _see_device_long_ago(db, visit)

    with counted_statements(app.state.engine) as seen:
        again = tablet.state()

    assert again.json()["questionnaire"]["client_id"] == first["questionnaire"]["client_id"]
    assert seen["commits"] == 1 and seen["kinds"]["INSERT"] == 0
    db.expire_all()
    seen_at = db.get(TabletDevice, device.id).last_seen_at  # type: ignore[union-attr]
    assert seen_at is not None and seen_at > long_ago


def test_a_device_seen_lately_makes_a_state_commit_nothing(app, tablet) -> None:  # type: ignore[no-untyped-def]
    tablet.state()  # makes the draft; the device was seen just now (pairing)

    with counted_statements(app.state.engine) as seen:
        again = tablet.state()

    assert again.status_code == 200, again.text
    assert seen["commits"] == 0 and seen["kinds"]["UPDATE"] == 0


def test_a_block_completed_meanwhile_refuses_its_completion(db: Session, study, visit) -> None:  # type: ignore[no-untyped-def]
    # The block as this request read it still waits; another request completed it since.
    block = factories.first_block(db, visit)
    assert block.status == BlockStatus.awaiting_questionnaire
    db.connection().execute(
        sa.update(SessionBlock).where(SessionBlock.id == block.id).values(status="completed")
    )

    with pytest.raises(Conflict, match="completed meanwhile"):
        sessions.record_questionnaire_submitted(db, study=study, block=block, actor="tablet")
    db.rollback()
    events = db.exec(
        select(AuditEvent).where(AuditEvent.action == "block.questionnaire_submitted")
    ).all()
    assert events == []


def test_the_last_blocks_questionnaire_completes_the_visit(db: Session, study, visit) -> None:  # type: ignore[no-untyped-def]
    blocks = db.exec(select(SessionBlock).where(SessionBlock.session_id == visit.id)).all()
    first = factories.first_block(db, visit)
    for other in blocks:
        if other.id != first.id:
            other.status = BlockStatus.completed
            db.add(other)
    db.commit()

    sessions.record_questionnaire_submitted(db, study=study, block=first, actor="tablet")
    db.commit()

    db.expire_all()
    assert db.get(SessionBlock, first.id).status == BlockStatus.completed  # type: ignore[union-attr]
    assert db.get(type(visit), visit.id).status == "completed"  # type: ignore[union-attr]
    actions = [
        e.action
        for e in db.exec(select(AuditEvent).order_by(AuditEvent.id)).all()  # type: ignore[arg-type]
        if e.action in ("block.questionnaire_submitted", "session.complete")
    ]
    assert actions == ["block.questionnaire_submitted", "session.complete"]
