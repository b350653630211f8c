"""The sessions monitor's rows, field by field, for visits in several states."""

from __future__ import annotations

from collections.abc import Iterator
from datetime import datetime, timedelta
from typing import Any

import pytest
import sqlalchemy as sa
from pydantic import TypeAdapter
from pydantic_core import to_json
from sqlmodel import Session

from app.models import BlockStatus, Condition, Study, StudySession, Trial, TrialStatus
from app.models.questionnaire import DraftSave, HeldItem, HeldReport
from app.services import questionnaires, sessions as svc, tablets
from app.services.monitor import MonitorRow, monitor_rows as row_dicts, study_monitor
from app.services.robots import record_presence
from hcbench_wire.clock import utcnow
from tests import factories

OFFLINE_AFTER_S = 10.0


def next_trial(db: Session, visit: StudySession) -> Trial:
    return next(t for t in svc.session_trials(db, visit) if t.status == TrialStatus.planned)


def run_baselines(db: Session, study: Study, visit: StudySession) -> None:
    for _ in range(2):
        trial = next_trial(db, visit)
        svc.start_trial(db, study=study, trial=trial, actor=None)
        svc.stop_trial(db, study=study, trial=trial, actor=None)


def monitor_rows(db: Session, study: Study, now: datetime | None = None) -> dict[int, MonitorRow]:
    rows = study_monitor(db, study, now=now or utcnow(), offline_after_s=OFFLINE_AFTER_S)
    return {row.session_id: row for row in rows}


def first_condition(db: Session, study: Study, visit: StudySession) -> Condition:
    block = svc.session_blocks(db, visit)[0]
    condition = db.get(Condition, block.condition_id)
    assert condition is not None
    return condition


def test_no_visits_no_rows(db: Session) -> None:
    study = factories.make_study(db)
    assert study_monitor(db, study, now=utcnow(), offline_after_s=10) == []


def test_a_planned_visit_shows_its_first_trial_and_no_block(db: Session) -> None:
    study = factories.make_study(db)
    (participant,) = factories.enrol(db, study)
    visit = svc.create_session(db, study=study, participant=participant, actor=None)

    row = monitor_rows(db, study)[visit.id]

    assert row.participant == participant.code
    assert row.status == "planned"
    assert row.started_at is None and row.ended_at is None
    assert row.block is None
    assert row.trial is not None
    assert (row.trial.position, row.trial.kind, row.trial.scenario) == (
        0,
        "human_baseline",
        "coinciding",
    )
    assert (row.trial.status, row.trial.trials_done, row.trial.trials_total) == ("planned", 0, 12)
    assert row.trial.condition is None
    # The plan's robot, never heard from.
    assert row.robot is not None
    assert (row.robot.robot_id, row.robot.state, row.robot.online) == ("robot-1", "offline", False)
    assert row.robot.last_seen_at is None
    assert row.tablet.model_dump() == {
        "paired": False,
        "devices": 0,
        "screen": "none",
        "showing": "No tablet paired.",
        "answered": None,
        "total": None,
        "held": 0,
        "last_seen_at": None,
    }
    assert row.time_in_block_s is None
    assert row.last_event is not None
    assert (row.last_event.action, row.last_event.source) == ("session.create", "audit")


def test_a_running_robot_trial_shows_block_time_and_robot_running(db: Session) -> None:
    study = factories.make_study(db)
    # Enrol until the first block of the sequence is a robot condition (the Williams rows vary).
    while True:
        visit = factories.started_visit(db, study)
        if first_condition(db, study, visit).kind == "robot":
            break
        svc.abort_session(db, study=study, visit=visit, reason="not this row", actor=None)
    run_baselines(db, study, visit)
    trial = next_trial(db, visit)
    svc.start_trial(db, study=study, trial=trial, actor=None)
    block = svc.session_blocks(db, visit)[0]
    assert block.started_at is not None
    now = block.started_at + timedelta(seconds=42.5)
    record_presence(db, {"robot-1": (now - timedelta(seconds=2), "alive")})

    row = monitor_rows(db, study, now=now)[visit.id]

    condition = first_condition(db, study, visit)
    assert row.status == "in_progress"
    assert row.block is not None
    assert row.block.model_dump(exclude={"started_at"}) == {
        "index": 0,
        "number": 1,
        "condition": condition.code,
        "condition_label": condition.label,
        "status": BlockStatus.running,
        "blocks_total": 5,
    }
    assert row.block.started_at == block.started_at
    assert row.trial is not None
    assert (row.trial.id, row.trial.position, row.trial.status) == (trial.id, 2, "running")
    assert (row.trial.condition, row.trial.scenario) == (condition.code, trial.scenario)
    assert row.trial.trials_done == 2
    assert row.time_in_block_s == pytest.approx(42.5)
    assert row.robot is not None
    assert (row.robot.robot_id, row.robot.state, row.robot.online) == ("robot-1", "running", True)
    assert row.last_event is not None
    assert (row.last_event.action, row.last_event.source) == ("trial.start", "audit")


def test_a_robot_heard_from_recently_is_online_and_later_offline(db: Session) -> None:
    study = factories.make_study(db)
    visit = factories.started_visit(db, study)
    heard = utcnow()
    record_presence(db, {"robot-1": (heard, "telemetry")})

    soon = monitor_rows(db, study, now=heard + timedelta(seconds=5))[visit.id]
    later = monitor_rows(db, study, now=heard + timedelta(seconds=OFFLINE_AFTER_S + 1))[visit.id]

    assert soon.robot is not None and later.robot is not None
    assert (soon.robot.state, soon.robot.online, soon.robot.last_seen_at) == ("online", True, heard)
    assert (later.robot.state, later.robot.online) == ("offline", False)


def test_a_questionnaire_due_on_a_paired_tablet_says_what_it_shows(db: Session) -> None:
    study = factories.make_study(db)
    visit = factories.visit_awaiting_questionnaire(db, study)
    pairing = tablets.create_pairing(
        db, visit=visit, public_url="http://192.168.1.20:8000", actor=None
    )
    tablets.pair_device(db, code=pairing.code)

    row = monitor_rows(db, study)[visit.id]
    assert row.tablet.paired and row.tablet.devices == 1
    assert row.tablet.screen == "questionnaire"
    assert row.tablet.showing == "Questionnaire of block 1 shown, no answer yet"
    assert row.tablet.showing == tablets.tablet_status(db, visit=visit).summary
    assert row.tablet.last_seen_at is not None
    assert row.block is not None
    assert (row.block.number, row.block.status) == (1, "awaiting_questionnaire")
    # The block goes on until its questionnaire is in: its time still counts.
    assert row.time_in_block_s is not None and row.time_in_block_s >= 0
    # The trial shown is the next one to start, block 2's first.
    assert row.trial is not None
    assert (row.trial.status, row.trial.position, row.trial.trials_done) == ("planned", 4, 4)

    # The tablet shows the questionnaire (its draft is made) and three answers are tapped.
    _tap_three_answers(db, study, visit, value=4)
    row = monitor_rows(db, study)[visit.id]
    assert (row.tablet.answered, row.tablet.total) == (3, 18)
    assert row.tablet.showing == "Answering 3/18"
    assert row.tablet.showing == tablets.tablet_status(db, visit=visit).summary
    assert row.tablet.held == len(tablets.tablet_status(db, visit=visit).held) == 0
    # An answer saved on the tablet writes no audit event: the draft is the newest change.
    assert row.last_event is not None
    assert (row.last_event.action, row.last_event.source) == ("tablet.answer", "tablet_draft")


def test_aborted_and_completed_visits(db: Session) -> None:
    study = factories.make_study(db)
    aborted = factories.started_visit(db, study)
    run_baselines(db, study, aborted)
    svc.start_trial(db, study=study, trial=next_trial(db, aborted), actor=None)
    svc.abort_session(db, study=study, visit=aborted, reason="fire alarm", actor=None)

    completed = _completed_visit(db, study)

    rows = monitor_rows(db, study)
    stopped, done = rows[aborted.id], rows[completed.id]

    assert stopped.status == "aborted" and stopped.ended_at is not None
    assert stopped.trial is None
    assert stopped.block is not None and stopped.block.number == 1  # where it stopped
    assert stopped.time_in_block_s is None
    assert stopped.robot is not None and (stopped.robot.state, stopped.robot.robot_id) == (
        "offline",
        "robot-1",
    )
    assert (stopped.tablet.screen, stopped.tablet.showing) == ("none", "No tablet paired.")
    assert stopped.last_event is not None and stopped.last_event.action == "session.abort"

    assert done.status == "completed"
    assert done.block is None and done.trial is None and done.time_in_block_s is None
    assert done.last_event is not None
    assert (done.last_event.action, done.last_event.source) == ("session.complete", "audit")
    assert list(rows) == [aborted.id, completed.id]  # the order the visits were planned


@pytest.fixture
def statements(engine: sa.Engine) -> Iterator[list[str]]:
    seen: list[str] = []

    def note(_conn, _cursor, statement, *_args) -> None:  # type: ignore[no-untyped-def]
        seen.append(statement)

    sa.event.listen(engine, "before_cursor_execute", note)
    yield seen
    sa.event.remove(engine, "before_cursor_execute", note)


def test_the_same_few_queries_for_1_or_30_visits(db: Session, statements: list[str]) -> None:
    study = factories.make_study(db)

    def queries() -> int:
        db.expire_all()
        statements.clear()
        study_monitor(db, study, now=utcnow(), offline_after_s=10)
        return len(statements)

    factories.visit_awaiting_questionnaire(db, study)
    one = queries()
    for _ in range(29):
        factories.started_visit(db, study)
    assert len(study_monitor(db, study, now=utcnow(), offline_after_s=10)) == 30
    assert queries() == one
    assert one <= 16


def test_the_api_encoding_of_the_rows_is_the_models_json(db: Session) -> None:
    """The API encodes the plain dicts of :func:`app.services.monitor.monitor_rows`, building
    no models: the same bytes as the validated models', for visits in every state shown."""
    study = factories.make_study(db)
    (participant,) = factories.enrol(db, study)
    svc.create_session(db, study=study, participant=participant, actor=None)  # planned
    factories.started_visit(db, study)  # in its baselines
    aborted = factories.started_visit(db, study)
    run_baselines(db, study, aborted)
    svc.start_trial(db, study=study, trial=next_trial(db, aborted), actor=None)
    svc.abort_session(db, study=study, visit=aborted, reason="fire alarm", actor=None)
    due = factories.visit_awaiting_questionnaire(db, study)
    device, _token = tablets.pair_device(
        db,
        code=tablets.create_pairing(db, visit=due, public_url="http://10.0.0.2", actor=None).code,
    )
    shown = _tap_three_answers(db, study, due, value=2)
    tablets.report_held(
        db,
        device=device,
        report=HeldReport(
            items=[
                HeldItem(
                    kind="submission",
                    session_id=due.id,
                    block_id=shown["block_id"],
                    instrument="rosas",
                    client_id=shown["client_id"],
                    answered=18,
                    total=18,
                )
            ]
        ),
    )
    unpaired = factories.visit_awaiting_questionnaire(db, study)
    tablets.pair_device(
        db,
        code=tablets.create_pairing(
            db, visit=unpaired, public_url="http://10.0.0.2", actor=None
        ).code,
    )
    tablets.unpair_session(db, visit=unpaired, actor=None)
    _completed_visit(db, study)
    running = factories.started_visit(db, study)
    run_baselines(db, study, running)
    svc.start_trial(db, study=study, trial=next_trial(db, running), actor=None)
    now = utcnow() + timedelta(seconds=7.25)
    record_presence(db, {"robot-1": (now - timedelta(seconds=3), "alive")})

    rows = row_dicts(db, study, now=now, offline_after_s=OFFLINE_AFTER_S)
    models = study_monitor(db, study, now=now, offline_after_s=OFFLINE_AFTER_S)

    assert len(rows) == len(models) == 7
    assert to_json(rows) == TypeAdapter(list[MonitorRow]).dump_json(models)
    # Every field of every model, none more, in the models' order.
    assert [list(row) for row in rows] == [list(MonitorRow.model_fields)] * 7
    by_visit = {model.session_id: model for model in models}
    assert by_visit[due.id].tablet.held == 1 and by_visit[due.id].tablet.answered == 3
    assert by_visit[running.id].trial is not None
    assert by_visit[running.id].trial.status == "running"
    assert by_visit[running.id].time_in_block_s is not None
    assert by_visit[unpaired.id].tablet.paired is False
    assert {model.status for model in models} == {"planned", "in_progress", "aborted", "completed"}


def _tap_three_answers(
    db: Session, study: Study, visit: StudySession, *, value: int
) -> dict[str, Any]:
    """The tablet shows the due questionnaire (its draft is made) and three answers are
    tapped; what the tablet was shown."""
    shown = questionnaires.tablet_state(db, study=study, visit=visit)["questionnaire"]
    items = shown["instrument"]["items"][:3]
    questionnaires.save_draft(
        db,
        study=study,
        visit=visit,
        block_id=shown["block_id"],
        instrument_id="rosas",
        draft_in=DraftSave(
            client_id=shown["client_id"], answers={item["id"]: value for item in items}
        ),
    )
    return shown


def _completed_visit(db: Session, study: Study) -> StudySession:
    """A visit run to its end: baselines, every block's two trials, each block's questionnaire
    overridden (answered on paper)."""
    completed = factories.started_visit(db, study)
    run_baselines(db, study, completed)
    for block in svc.session_blocks(db, completed):
        for _ in range(2):
            trial = next_trial(db, completed)
            svc.start_trial(db, study=study, trial=trial, actor=None)
            svc.stop_trial(db, study=study, trial=trial, actor=None)
        db.refresh(block)
        svc.override_block(db, study=study, block=block, reason="paper", actor=None)
    return completed
