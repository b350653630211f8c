"""Storing summaries from the bus, and the experimenter attaching or discarding them."""

from __future__ import annotations

import json
import uuid

import pytest
from sqlmodel import Session, select

from app.errors import Conflict, NotFound
from app.models import AuditEvent, RobotDeadLetter, RobotSummary, SummaryStatus, TrialStatus
from app.models.robot import SummaryAttach
from app.services.robot_summaries import (
    IncomingSummary,
    RejectedMessage,
    attach_summary,
    compare_figures,
    discard_summary,
    effective_figures,
    list_summaries,
    store_incoming,
)
from hcbench_wire.clock import utcnow
from hcbench_wire.schemas import RobotSummaryMessage
from tests import factories


def incoming(**fields) -> IncomingSummary:  # type: ignore[no-untyped-def]
    document = factories.summary_document(**fields)
    text = json.dumps(document)
    return IncomingSummary(
        key=f"hcbench/robot/{document['robot_id']}/summary",
        text=text,
        message=RobotSummaryMessage.model_validate_json(text),
        received_at=utcnow(),
    )


def test_a_summary_without_trial_id_goes_to_the_trial_the_robot_runs_now(db: Session) -> None:
    study = factories.make_carton_study(db)
    trial = factories.make_trial(db, study, status=TrialStatus.running)

    (outcome,) = store_incoming(db, summaries=[incoming()])

    assert outcome.outcome == "stored" and outcome.status == "assigned"
    assert (outcome.trial_id, outcome.study) == (trial.id, study.slug)
    row = db.get(RobotSummary, outcome.summary_id)
    assert row is not None and row.trial_id == trial.id and row.study_id == study.id
    assert row.reported_trial_id is None
    assert json.loads(row.raw_payload)["duration_s"] == 80.0  # the raw text is kept as sent
    assert row.duration_s == 80.0 and row.people[0]["track_id"] == "p1"


@pytest.mark.parametrize(
    ("setup", "reason"),
    [
        ("nothing running", "was running no trial when the summary arrived"),
        ("unknown trial", "trial 999 does not exist"),
        ("other robot", "is run by 'robot-2', not by 'robot-1'"),
        ("planned", "has not been started"),
        ("human baseline", "is a human baseline; it has no robot"),
    ],
)
def test_a_summary_that_fits_no_trial_is_kept_unassigned_with_the_reason(
    db: Session, setup: str, reason: str
) -> None:
    study = factories.make_carton_study(db)
    fields: dict = {}
    if setup == "unknown trial":
        fields["trial_id"] = 999
    elif setup == "other robot":
        fields["trial_id"] = factories.make_trial(
            db, study, robot_id="robot-2", status=TrialStatus.running
        ).id
    elif setup == "planned":
        fields["trial_id"] = factories.make_trial(db, study).id
    elif setup == "human baseline":
        visit = factories.make_visit(db, study)
        fields["trial_id"] = factories.make_trial(
            db, study, kind="human_baseline", condition=None, visit=visit, robot_id=None
        ).id

    (outcome,) = store_incoming(db, summaries=[incoming(**fields)])

    assert outcome.outcome == "stored" and outcome.status == "unassigned"
    assert reason in outcome.reason
    row = db.get(RobotSummary, outcome.summary_id)
    assert row is not None and row.trial_id is None and reason in row.status_reason


def test_the_same_message_twice_is_stored_once_even_within_one_batch(db: Session) -> None:
    first = incoming()
    outcomes = store_incoming(db, summaries=[first, first])
    again = store_incoming(db, summaries=[first])

    assert [o.outcome for o in outcomes] == ["stored", "duplicate"]
    assert outcomes[1].summary_id == outcomes[0].summary_id
    assert again[0].outcome == "duplicate" and again[0].summary_id == outcomes[0].summary_id
    assert len(db.exec(select(RobotSummary)).all()) == 1


def test_a_message_id_reused_for_other_content_is_dead_lettered(db: Session) -> None:
    message_id = str(uuid.uuid4())
    store_incoming(db, summaries=[incoming(message_id=message_id)])
    (outcome,) = store_incoming(db, summaries=[incoming(message_id=message_id, duration_s=1.0)])

    assert outcome.outcome == "rejected"
    assert "already used by summary #1 with different content" in outcome.reason
    (letter,) = db.exec(select(RobotDeadLetter)).all()
    assert letter.channel == "summary" and letter.robot_id == "robot-1"


def test_a_second_summary_for_a_trial_waits_unassigned(db: Session) -> None:
    study = factories.make_carton_study(db)
    trial = factories.make_trial(db, study, status=TrialStatus.running)
    outcomes = store_incoming(db, summaries=[incoming(trial_id=trial.id), incoming()])
    assert [o.status for o in outcomes] == ["assigned", "unassigned"]
    assert f"trial {trial.id} already has summary #" in outcomes[1].reason


def test_rejected_messages_are_stored_in_the_same_transaction(db: Session) -> None:
    letter = RejectedMessage(
        key="hcbench/robot/robot-1/summary",
        robot_id="robot-1",
        channel="summary",
        reason="payload is not JSON: ...",
        raw=b"x" * 10,
        raw_size=10_000_000,
        received_at=utcnow(),
    )
    outcomes = store_incoming(db, summaries=[incoming()], rejected=[letter])
    assert [o.outcome for o in outcomes] == ["rejected", "stored"]
    (stored,) = db.exec(select(RobotDeadLetter)).all()
    assert stored.raw_size == 10_000_000 and stored.raw == b"x" * 10


def straight_run(**fields):  # type: ignore[no-untyped-def]
    # 0.3 m/s along x for 4 s sampled every 0.5 s; a person standing at (0.6, 0.1).
    # Distances at t = 0, 0.5, ... 4: |0.15 t - 0.6| in x, 0.1 in y; within 0.4 m while
    # 0.15t in (0.6-0.387, 0.6+0.387) = t in (1.42, 6.58) at samples 1.5..4.0 -> intervals
    # starting at 1.5, 2.0, 2.5, 3.0, 3.5: T_social = 5 * 0.5 = 2.5 s; within 0.2 m while
    # |0.15t - 0.6| < 0.173, t in (2.85, 5.15): samples 3.0, 3.5 -> T_hazard = 1.0 s.
    times = [0.5 * i for i in range(9)]
    robot = [[t, 0.15 * t, 0.0, 0.0] for t in times]
    person = {"p1": [[0.0, 0.6, 0.1], [4.0, 0.6, 0.1]]}
    document = {
        "duration_s": 4.0,
        "path_length_m": 0.6,
        "people": [
            {"track_id": "p1", "social_time_s": 2.5, "hazard_time_s": 1.0, "min_distance_m": 0.1}
        ],
        "near_speed_samples_mps": [0.15] * 5,
        "trajectory": {"robot": robot, "people": person},
    }
    document.update(fields)
    return document


def test_a_trajectory_is_recomputed_with_the_study_thresholds(db: Session) -> None:
    study = factories.make_carton_study(db)  # D_safe 0.2 m, D_social 0.4 m
    trial = factories.make_trial(db, study, status=TrialStatus.running)
    (outcome,) = store_incoming(db, summaries=[incoming(trial_id=trial.id, **straight_run())])

    row = db.get(RobotSummary, outcome.summary_id)
    assert row is not None and row.has_trajectory
    assert row.computed is not None
    assert row.computed["duration_s"] == pytest.approx(4.0)
    assert row.computed["path_length_m"] == pytest.approx(0.6)
    assert row.computed["people"][0]["social_time_s"] == pytest.approx(2.5)
    assert row.computed["people"][0]["hazard_time_s"] == pytest.approx(1.0)
    assert row.computed["d_social_m"] == 0.4
    assert row.disagreements == []
    assert effective_figures(row)["source"] == "trajectory"


def test_reported_figures_that_differ_from_the_trajectory_are_recorded(db: Session) -> None:
    study = factories.make_carton_study(db)
    trial = factories.make_trial(db, study, status=TrialStatus.running)
    wrong = straight_run(
        duration_s=5.0,  # 1 s off: beyond max(0.1 s, 1 %)
        path_length_m=0.62,  # 2 cm off: within max(5 cm, 2 %)
        people=[
            {"track_id": "p1", "social_time_s": 2.5, "hazard_time_s": 2.0, "min_distance_m": 0.1},
            {"track_id": "ghost", "social_time_s": 0.0, "hazard_time_s": 0.0},
        ],
    )
    (outcome,) = store_incoming(db, summaries=[incoming(trial_id=trial.id, **wrong)])

    row = db.get(RobotSummary, outcome.summary_id)
    assert row is not None
    fields = {d["field"]: d for d in row.disagreements}
    assert set(fields) == {"duration_s", "people", "people[p1].hazard_time_s"}
    assert fields["duration_s"] == {"field": "duration_s", "reported": 5.0, "computed": 4.0}
    assert fields["people"] == {"field": "people", "reported": ["ghost"], "computed": []}
    assert outcome.disagreements == 3
    # The metrics use the recomputed figures, never the disputed ones.
    assert effective_figures(row)["duration_s"] == pytest.approx(4.0)


def test_compare_figures_tolerates_one_sample_of_integration_difference() -> None:
    from analysis.rcm import summarize_trajectory

    document = straight_run()
    computed = summarize_trajectory(
        document["trajectory"]["robot"], document["trajectory"]["people"], d_safe=0.2, d_social=0.4
    )
    # A robot integrating at its own rate may be one interval (0.1 s at 10 Hz) off per zone.
    close = straight_run(
        people=[
            {"track_id": "p1", "social_time_s": 2.6, "hazard_time_s": 0.9, "min_distance_m": 0.12}
        ],
        near_speed_samples_mps=[0.15] * 6,
    )
    message = RobotSummaryMessage.model_validate(factories.summary_document(**close))
    assert compare_figures(message, computed) == []


def test_attach_recomputes_audits_and_refuses_what_does_not_fit(db: Session) -> None:
    study = factories.make_carton_study(db)
    experimenter = factories.make_user(db)
    trial = factories.make_trial(db, study, status=TrialStatus.completed)
    (outcome,) = store_incoming(db, summaries=[incoming(**straight_run())])
    assert outcome.status == "unassigned"

    summary = attach_summary(
        db,
        summary_id=outcome.summary_id,
        attach=SummaryAttach(trial_id=trial.id),
        actor=experimenter,
    )
    assert summary.status == SummaryStatus.assigned and summary.trial_id == trial.id
    assert summary.computed is not None and summary.status_reason is None
    event = db.exec(select(AuditEvent).where(AuditEvent.action == "robot_summary.attach")).one()
    assert event.actor == f"user:{experimenter.username}" and event.study_id == study.id
    assert event.before["status"] == "unassigned" and event.after["trial_id"] == trial.id

    (other,) = store_incoming(db, summaries=[incoming()])
    with pytest.raises(Conflict, match=f"Trial {trial.id} already has summary #{summary.id}"):
        attach_summary(
            db,
            summary_id=other.summary_id,
            attach=SummaryAttach(trial_id=trial.id),
            actor=experimenter,
        )
    replaced = attach_summary(
        db,
        summary_id=other.summary_id,
        attach=SummaryAttach(trial_id=trial.id, replace=True),
        actor=experimenter,
    )
    assert replaced.trial_id == trial.id
    db.refresh(summary)
    assert summary.status == SummaryStatus.unassigned and summary.trial_id is None
    assert f"replaced on trial {trial.id} by summary #{replaced.id}" in summary.status_reason

    foreign = factories.make_trial(db, study, robot_id="robot-2", status=TrialStatus.completed)
    with pytest.raises(Conflict, match="is run by 'robot-2', not by 'robot-1'"):
        attach_summary(
            db, summary_id=summary.id, attach=SummaryAttach(trial_id=foreign.id), actor=experimenter
        )
    with pytest.raises(NotFound, match="No trial 12345"):
        attach_summary(
            db, summary_id=summary.id, attach=SummaryAttach(trial_id=12345), actor=experimenter
        )
    with pytest.raises(NotFound, match="No robot summary #999"):
        attach_summary(
            db, summary_id=999, attach=SummaryAttach(trial_id=trial.id), actor=experimenter
        )


def test_discard_keeps_the_summary_out_of_use_and_can_be_undone_by_attaching(
    db: Session,
) -> None:
    study = factories.make_carton_study(db)
    experimenter = factories.make_user(db)
    trial = factories.make_trial(db, study, status=TrialStatus.running)
    (outcome,) = store_incoming(db, summaries=[incoming()])

    discarded = discard_summary(
        db, summary_id=outcome.summary_id, reason="localisation lost", actor=experimenter
    )
    assert discarded.status == SummaryStatus.discarded
    assert discarded.status_reason == "localisation lost"
    with pytest.raises(Conflict, match="already discarded"):
        discard_summary(db, summary_id=outcome.summary_id, reason="again", actor=experimenter)
    assert db.exec(select(AuditEvent).where(AuditEvent.action == "robot_summary.discard")).one()

    attached = attach_summary(
        db,
        summary_id=outcome.summary_id,
        attach=SummaryAttach(trial_id=trial.id),
        actor=experimenter,
    )
    assert attached.status == SummaryStatus.assigned


def test_listing_filters_by_robot_study_and_status(db: Session) -> None:
    study = factories.make_carton_study(db)
    trial = factories.make_trial(db, study, status=TrialStatus.running)
    store_incoming(db, summaries=[incoming(trial_id=trial.id), incoming(robot_id="robot-2")])

    assert len(list_summaries(db).items) == 2 and list_summaries(db).total == 2
    (mine,) = list_summaries(db, study=study.slug).items
    assert mine.study == study.slug and mine.status == SummaryStatus.assigned
    (other,) = list_summaries(db, robot="robot-2").items
    assert other.status == SummaryStatus.unassigned and other.study is None
    unassigned = list_summaries(db, status=SummaryStatus.unassigned).items
    assert [s.robot_id for s in unassigned] == ["robot-2"]
    with pytest.raises(NotFound, match="No study with slug 'nope'"):
        list_summaries(db, study="nope")
