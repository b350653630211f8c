"""Frames -> database rows: the one writer behind `hcbench demo` and bundle imports (mode=data).

:func:`write_study_frames` takes the frames of :mod:`analysis.frames` (as
:func:`analysis.synthetic.synthetic_study` makes them, or as a bundle's datasets read back) and
stores them as the models a real visit produces, so
:func:`app.services.frame_loader.load_study_frames` gives the same frames back:

* each participant, then one visit per ``session_id`` (status from ``session_status`` when the
  trials carry it, else completed) with one block per ``block_index``;
* one completed human-alone trial per visit and scenario with the trial's T^h; the condition
  trials with their status and T^h_r (a ``running`` trial comes back ``planned``: it was not
  running here), and for every trial with robot figures an assigned robot summary holding them;
* one completed robot-alone trial per robot baseline run, with its validity and a summary;
* one response per ``response_id`` with its answers (skipped items have no row).

Everything is written in one transaction with one audit event, and the protocol is frozen as
the first visit would have frozen it. Synthetic data is marked on every participant
(``synthetic``), in the responses' ``source`` and in the robot summaries' ``robot_id``.
"""

from __future__ import annotations

import hashlib
import json
import math
import uuid
from collections.abc import Mapping
from datetime import UTC, datetime, timedelta
from typing import Any

import pandas as pd
from sqlmodel import Session, select

from analysis import frames as tidy
from app.errors import Conflict, InvalidInput
from app.models import (
    Answer,
    BlockStatus,
    Participant,
    Response,
    RobotSummary,
    SessionBlock,
    SessionStatus,
    Study,
    StudySession,
    SummaryStatus,
    Trial,
    TrialKind,
    TrialStatus,
    User,
)
from app.services import response_scores
from app.services.audit import record_event
from app.services.frame_loader import StudyInstruments, study_instrument_set
from app.services.protocols import study_protocol
from app.services.studies import freeze_protocol, study_conditions

__all__ = ["SYNTHETIC_ROBOT_ID", "write_simulation_runs", "write_study_frames"]

#: The robot id on synthetic robot summaries, so no one takes them for a real robot's.
SYNTHETIC_ROBOT_ID = "synthetic-robot"

_SUMMARY_SCHEMA = "hcbench.robot-summary/1"


def write_study_frames(
    session: Session,
    *,
    study: Study,
    answers: pd.DataFrame,
    trials: pd.DataFrame,
    participants: pd.DataFrame,
    robot_baselines: pd.DataFrame,
    responses: pd.DataFrame | None = None,
    synthetic: bool = False,
    source: str = "import",
    actor: User | None = None,
) -> dict[str, int]:
    """Store a study's frames as participants, visits, trials, responses and robot summaries.

    Parameters
    ----------
    answers, trials, participants, robot_baselines : pandas.DataFrame
        Frames with the columns of :mod:`analysis.frames` (trials: at least
        :data:`analysis.frames.TRIAL_INPUT_COLUMNS`; list cells as lists).
    responses : pandas.DataFrame, optional
        Gives each response its recorded ``total_time_s``; without it the total is unknown.
    synthetic : bool
        Mark every participant synthetic (also when ``participants.synthetic`` says so).
    source : str
        The responses' ``source`` (``"synthetic"`` for the demo, ``"import"`` for bundles).

    Returns
    -------
    dict
        Rows written per kind: participants, sessions, trials, responses, answers,
        robot_summaries.

    Raises
    ------
    InvalidInput
        If a frame fails its check or names a condition, scenario, instrument or item the
        study does not have, or a participant code is repeated.
    Conflict
        If the study already has participants (data is added to an empty study only).
    """
    _check_frames(answers, trials, participants, robot_baselines)
    if session.exec(select(Participant).where(Participant.study_id == study.id)).first():
        raise Conflict(
            f"Study {study.slug!r} already has participants; data can only be written into an "
            "empty study (import the bundle under a new slug)."
        )
    protocol = study_protocol(study)
    conditions = {c.code: c for c in study_conditions(session, study)}
    scenarios = [s.code for s in protocol.scenarios]
    instruments = study_instrument_set(session, study)
    _check_codes(answers, trials, robot_baselines, conditions, scenarios, instruments)
    robot_id = SYNTHETIC_ROBOT_ID if synthetic else protocol.robot_id

    participant_ids = _write_participants(session, study, participants, synthetic, protocol)
    visits = _write_visits(session, study, answers, trials, participants, participant_ids)
    blocks = _write_blocks(session, answers, trials, conditions, visits)
    trial_count, summary_count = _write_trials(
        session, study, trials, conditions, visits, blocks, robot_id
    )
    baseline_trials, baseline_summaries = _write_robot_baselines(
        session, study, robot_baselines, conditions, robot_id, protocol.parameters.v_max_mps
    )
    response_count, answer_count = _write_responses(
        session, study, answers, responses, visits, blocks, instruments, source
    )
    counts = {
        "participants": len(participant_ids),
        "sessions": len(visits),
        "trials": trial_count + baseline_trials,
        "responses": response_count,
        "answers": answer_count,
        "robot_summaries": summary_count + baseline_summaries,
    }
    if visits:
        freeze_protocol(session, study=study, actor=actor)
    record_event(
        session,
        actor=actor,
        action="study.data_write",
        entity_type="study",
        entity_id=study.id,
        study_id=study.id,
        after={"source": source, "synthetic": synthetic, **counts},
    )
    session.commit()
    return counts


# --------------------------------------------------------------------------------------------
# Checks
# --------------------------------------------------------------------------------------------


def _check_frames(
    answers: pd.DataFrame,
    trials: pd.DataFrame,
    participants: pd.DataFrame,
    robot_baselines: pd.DataFrame,
) -> None:
    try:
        tidy.check_answers(answers)
        tidy.check_trial_inputs(trials)
        tidy.check_participants(participants)
        tidy.check_robot_baselines(robot_baselines)
    except ValueError as exc:
        raise InvalidInput(f"The study data cannot be stored: {exc}.") from None


def _check_codes(
    answers: pd.DataFrame,
    trials: pd.DataFrame,
    robot_baselines: pd.DataFrame,
    conditions: Mapping[str, Any],
    scenarios: list[str],
    instruments: StudyInstruments,
) -> None:
    used = set(answers["condition"]) | set(trials["condition"]) | set(robot_baselines["condition"])
    unknown = sorted(str(c) for c in used - set(conditions))
    if unknown:
        raise InvalidInput(
            f"The data names conditions {unknown} that the study's protocol does not have "
            f"(it has {sorted(conditions)})."
        )
    unknown = sorted(
        str(s)
        for s in (set(trials["scenario"]) | set(robot_baselines["scenario"])) - set(scenarios)
    )
    if unknown:
        raise InvalidInput(
            f"The data names scenarios {unknown} that the protocol does not have ({scenarios})."
        )
    factors = instruments.item_factors
    for key in pd.unique(answers["instrument"]):
        if key not in factors:
            raise InvalidInput(
                f"The answers use instrument {key!r}, which the protocol does not give "
                f"({sorted(factors)})."
            )
        items = set(answers.loc[answers["instrument"] == key, "item"])
        strange = sorted(items - set(factors[key]))
        if strange:
            raise InvalidInput(f"Instrument {key!r} has no items {strange[:5]}.")
        scale = instruments.scales[key]
        values = answers.loc[answers["instrument"] == key, "value"].dropna()
        outside = values[(values < scale[0]) | (values > scale[1]) | (values % 1 != 0)]
        if not outside.empty:
            raise InvalidInput(
                f"Answers to {key!r} must be whole numbers from {scale[0]:g} to {scale[1]:g}; "
                f"found {outside.head(3).tolist()}."
            )


# --------------------------------------------------------------------------------------------
# Rows
# --------------------------------------------------------------------------------------------


def _present(value: Any) -> bool:
    if value is None or value is pd.NA or value is pd.NaT:
        return False
    return not (isinstance(value, float) and math.isnan(value))


def _int(value: Any) -> int | None:
    return int(value) if _present(value) else None


def _float(value: Any) -> float | None:
    return float(value) if _present(value) else None


def _str(value: Any) -> str | None:
    return str(value) if _present(value) else None


def _time(value: Any) -> datetime | None:
    if not _present(value):
        return None
    stamp = pd.Timestamp(value)
    stamp = stamp.tz_localize("UTC") if stamp.tzinfo is None else stamp.tz_convert("UTC")
    return stamp.to_pydatetime()


def _write_participants(
    session: Session,
    study: Study,
    participants: pd.DataFrame,
    synthetic: bool,
    protocol: Any,
) -> dict[str, int]:
    rows = []
    for record in participants.to_dict("records"):
        enrolled = _time(record.get("enrolled_at")) or datetime.now(UTC)
        flag = record.get("synthetic", False)
        is_synthetic = synthetic or (_present(flag) and bool(flag))
        sequence = record.get("sequence")
        rows.append(
            Participant(
                study_id=study.id,
                code=str(record["participant"]),
                status=_str(record.get("status")) or "completed",
                enrolled_at=enrolled,
                sequence_row=_int(record.get("sequence_row")),
                sequence=[str(c) for c in sequence] if isinstance(sequence, list) else [],
                age=_int(record.get("age")),
                gender=_str(record.get("gender")),
                robot_experience=_int(record.get("robot_experience")),
                consent_at=enrolled,
                consent_version=protocol.consent_version,
                synthetic=is_synthetic,
                notes="Synthetic participant (hcbench demo data)." if is_synthetic else "",
            )
        )
    session.add_all(rows)
    session.flush()
    return {p.code: p.id for p in rows if p.id is not None}


def _write_visits(
    session: Session,
    study: Study,
    answers: pd.DataFrame,
    trials: pd.DataFrame,
    participants: pd.DataFrame,
    participant_ids: dict[str, int],
) -> dict[int, StudySession]:
    owners = pd.concat(
        [trials[["session_id", "participant"]], answers[["session_id", "participant"]]]
    ).dropna(subset=["session_id"])
    owners = owners.drop_duplicates("session_id")
    status_of: dict[int, str] = {}
    if "session_status" in trials:
        for sid, status in (
            trials[["session_id", "session_status"]].dropna().itertuples(index=False)
        ):
            status_of[int(sid)] = str(status)
    ended: dict[int, datetime] = {}
    for sid, stamp in answers.groupby("session_id")["submitted_at"].max().items():
        moment = _time(stamp)
        if moment is not None:
            ended[int(sid)] = moment
    enrolled = {
        str(code): _time(at)
        for code, at in zip(participants["participant"], participants["enrolled_at"], strict=True)
    }
    visits: dict[int, StudySession] = {}
    for sid, code in owners.itertuples(index=False):
        if str(code) not in participant_ids:
            raise InvalidInput(f"Session {sid} belongs to {code!r}, who is not a participant.")
        status = status_of.get(int(sid), SessionStatus.completed)
        visits[int(sid)] = StudySession(
            study_id=study.id,
            participant_id=participant_ids[str(code)],
            status=status,
            started_at=enrolled.get(str(code)),
            ended_at=ended.get(int(sid)) if status == SessionStatus.completed else None,
        )
    session.add_all(list(visits.values()))
    session.flush()
    return visits


def _write_blocks(
    session: Session,
    answers: pd.DataFrame,
    trials: pd.DataFrame,
    conditions: Mapping[str, Any],
    visits: dict[int, StudySession],
) -> dict[tuple[int, int], SessionBlock]:
    keys = pd.concat(
        [
            trials[["session_id", "block_index", "condition"]],
            answers[["session_id", "block_index", "condition"]],
        ]
    ).dropna(subset=["session_id", "block_index"])
    blocks: dict[tuple[int, int], SessionBlock] = {}
    for sid, index, code in keys.drop_duplicates(["session_id", "block_index"]).itertuples(
        index=False
    ):
        blocks[(int(sid), int(index))] = SessionBlock(
            session_id=visits[int(sid)].id,
            condition_id=conditions[str(code)].id,
            block_index=int(index),
            status=BlockStatus.completed,
        )
    session.add_all(list(blocks.values()))
    session.flush()
    return blocks


def _summary(
    *,
    study: Study,
    trial: Trial,
    robot_id: str,
    duration_s: float,
    path_length_m: float,
    collisions: int,
    v_max_mps: float,
    people: list[dict[str, Any]],
    speeds: list[float],
) -> RobotSummary:
    """An assigned summary holding the figures, with the document a robot would have sent."""
    started = datetime(2000, 1, 1, tzinfo=UTC)
    document = {
        "schema": _SUMMARY_SCHEMA,
        "message_id": str(uuid.uuid4()),
        "robot_id": robot_id,
        "trial_id": trial.id,
        "started_at": started.isoformat(),
        "ended_at": (started + timedelta(seconds=duration_s)).isoformat(),
        "duration_s": duration_s,
        "path_length_m": path_length_m,
        "collisions": collisions,
        "v_max_mps": v_max_mps,
        "people": people,
        "near_speed_samples_mps": speeds,
    }
    text = json.dumps(document, separators=(",", ":"))
    return RobotSummary(
        message_id=document["message_id"],
        robot_id=robot_id,
        status=SummaryStatus.assigned,
        status_reason="written from study data (demo or bundle import), not received on the bus",
        trial_id=trial.id,
        study_id=study.id,
        reported_trial_id=trial.id,
        started_at=started,
        ended_at=started + timedelta(seconds=duration_s),
        duration_s=duration_s,
        path_length_m=path_length_m,
        collisions=collisions,
        v_max_mps=v_max_mps,
        people=people,
        near_speed_samples_mps=speeds,
        payload_sha256=hashlib.sha256(text.encode()).hexdigest(),
        raw_payload=text,
    )


def _write_trials(
    session: Session,
    study: Study,
    trials: pd.DataFrame,
    conditions: Mapping[str, Any],
    visits: dict[int, StudySession],
    blocks: dict[tuple[int, int], SessionBlock],
    robot_id: str,
) -> tuple[int, int]:
    rows: list[tuple[Trial, dict[str, Any]]] = []
    # Human-alone runs first in each plan, as create_session plans them.
    baselines = (
        trials.dropna(subset=["human_baseline_time_s"])
        .drop_duplicates(["session_id", "scenario"])
        .sort_values(["session_id"], kind="stable")
    )
    positions: dict[int, int] = {}
    for record in baselines.to_dict("records"):
        sid = int(record["session_id"])
        position = positions.get(sid, 0)
        positions[sid] = position + 1
        rows.append(
            (
                Trial(
                    study_id=study.id,
                    session_id=visits[sid].id,
                    kind=TrialKind.human_baseline,
                    scenario=str(record["scenario"]),
                    position=position,
                    status=TrialStatus.completed,
                    human_time_s=float(record["human_baseline_time_s"]),
                ),
                {},
            )
        )
    for record in trials.to_dict("records"):
        sid = int(record["session_id"])
        condition = conditions[str(record["condition"])]
        block = blocks.get((sid, int(record["block_index"])))
        status = str(record["status"])
        if status == TrialStatus.running:
            status = TrialStatus.planned
        is_robot = condition.kind == "robot"
        rows.append(
            (
                Trial(
                    study_id=study.id,
                    session_id=visits[sid].id,
                    condition_id=condition.id,
                    block_id=block.id if block else None,
                    block_index=int(record["block_index"]),
                    kind=TrialKind.condition,
                    scenario=str(record["scenario"]),
                    position=_int(record.get("position")) or 0,
                    robot_id=robot_id if is_robot else None,
                    status=status,
                    human_time_s=_float(record.get("human_time_s")),
                ),
                record if is_robot else {},
            )
        )
    session.add_all([trial for trial, _ in rows])
    session.flush()
    summaries = []
    for trial, record in rows:
        if not record or not _present(record.get("robot_duration_s")):
            continue
        collisions = _int(record.get("collisions"))
        if collisions is None:
            raise InvalidInput(
                f"Trial {record['trial_id']} has robot figures but no collision count; a robot "
                "summary always reports one."
            )
        summaries.append(
            _summary(
                study=study,
                trial=trial,
                robot_id=robot_id,
                duration_s=float(record["robot_duration_s"]),
                path_length_m=float(record["robot_path_length_m"]),
                collisions=collisions,
                v_max_mps=float(record["v_max_mps"]),
                people=_list(record.get("people")),
                speeds=[float(v) for v in _list(record.get("near_speed_samples_mps"))],
            )
        )
    session.add_all(summaries)
    session.flush()
    return len(rows), len(summaries)


def _list(value: Any) -> list[Any]:
    if isinstance(value, list):
        return value
    if value is None or not hasattr(value, "__iter__") or isinstance(value, str | dict):
        return []
    return list(value)


def _write_robot_baselines(
    session: Session,
    study: Study,
    robot_baselines: pd.DataFrame,
    conditions: Mapping[str, Any],
    robot_id: str,
    v_max_mps: float,
) -> tuple[int, int]:
    runs = []
    for position, record in enumerate(robot_baselines.to_dict("records")):
        trial = Trial(
            study_id=study.id,
            condition_id=conditions[str(record["condition"])].id,
            kind=TrialKind.robot_baseline,
            scenario=str(record["scenario"]),
            position=position,
            robot_id=robot_id,
            status=TrialStatus.completed,
            valid=bool(record["valid"]),
            invalid_reason=None if record["valid"] else "marked invalid in the source data",
        )
        runs.append((trial, record))
    session.add_all([trial for trial, _ in runs])
    session.flush()
    summaries = [
        _summary(
            study=study,
            trial=trial,
            robot_id=robot_id,
            duration_s=float(record["duration_s"]),
            path_length_m=float(record["path_length_m"]),
            collisions=0,
            v_max_mps=v_max_mps,
            people=[],
            speeds=[],
        )
        for trial, record in runs
        if _present(record["duration_s"]) and _present(record["path_length_m"])
    ]
    session.add_all(summaries)
    session.flush()
    return len(runs), len(summaries)


def _write_responses(
    session: Session,
    study: Study,
    answers: pd.DataFrame,
    responses: pd.DataFrame | None,
    visits: dict[int, StudySession],
    blocks: dict[tuple[int, int], SessionBlock],
    instruments: StudyInstruments,
    source: str,
) -> tuple[int, int]:
    totals: dict[int, float] = {}
    if responses is not None and "total_time_s" in responses:
        for rid, total in responses[["response_id", "total_time_s"]].itertuples(index=False):
            if _present(total):
                totals[int(rid)] = float(total)
    written: list[tuple[Response, pd.DataFrame]] = []
    for rid, rows in answers.groupby("response_id", sort=False):
        first = rows.iloc[0]
        sid, index = int(first["session_id"]), int(first["block_index"])
        instrument = instruments.instruments[str(first["instrument"])]
        response = Response(
            client_id=str(uuid.uuid4()),
            study_id=study.id,
            session_id=visits[sid].id,
            block_id=blocks[(sid, index)].id,
            instrument=instrument.key,
            language=instrument.default_language,
            item_order_seed=0,
            item_order=[str(i) for i in rows["item"]],
            total_time_s=totals.get(int(rid)),
            source=source,
            submitted_at=_time(first["submitted_at"]) or datetime.now(UTC),
        )
        written.append((response, rows))
    session.add_all([response for response, _ in written])
    session.flush()
    answer_rows = [
        Answer(
            response_id=response.id,
            item=str(item),
            value=int(value),
            item_time_ms=_int(time_ms),
        )
        for response, rows in written
        for item, value, time_ms in rows[["item", "value", "item_time_ms"]].itertuples(index=False)
        if _present(value)
    ]
    session.add_all(answer_rows)
    session.flush()
    # What the answers determine, stored as every writer of answers stores it.
    response_scores.rescore(session, [response.id for response, _ in written if response.id])
    return len(written), len(answer_rows)


def write_synthetic_study(session: Session, *, study: Study, generated: Any) -> dict[str, int]:
    """Store an :class:`analysis.synthetic.SyntheticStudy` in ``study``, marked synthetic.

    The demo study and the benchmarks fill their studies this way.
    """
    return write_study_frames(
        session,
        study=study,
        answers=generated.answers,
        trials=generated.trials,
        participants=generated.participants,
        robot_baselines=generated.robot_baselines,
        responses=generated.responses,
        synthetic=True,
        source="synthetic",
    )


def write_simulation_runs(
    session: Session,
    *,
    study: Study,
    runs: pd.DataFrame,
    robot_baselines: pd.DataFrame,
    synthetic: bool = False,
    actor: User | None = None,
) -> dict[str, int]:
    """Store a simulation study's robot runs: condition trials without a visit, with summaries.

    ``runs`` has one row per run among (simulated) people: ``condition``, ``scenario``,
    ``robot_duration_s``, ``robot_path_length_m``, ``collisions``, ``v_max_mps``, ``people``
    and ``near_speed_samples_mps`` (as :data:`analysis.frames.TRIAL_INPUT_COLUMNS`);
    ``robot_baselines`` the robot-alone runs (T^r, D^r) as for :func:`write_study_frames`.
    A run is what a simulator sends as a robot summary for a planned run trial.

    Raises
    ------
    InvalidInput
        The study is not a simulation study, or the data name conditions or scenarios the
        protocol lacks, or a human condition (a simulation has no human partner).
    """
    if study.kind != "simulation":
        raise InvalidInput(
            f"Study {study.slug!r} is a {study.kind} study; robot runs without participants "
            "go into a simulation study (StudyCreate.kind = 'simulation')."
        )
    tidy.check_robot_baselines(robot_baselines)
    protocol = study_protocol(study)
    conditions = {c.code: c for c in study_conditions(session, study)}
    scenarios = [s.code for s in protocol.scenarios]
    used = set(runs["condition"]) | set(robot_baselines["condition"])
    unknown = sorted(str(c) for c in used if c not in conditions)
    human = sorted(str(c) for c in used if c in conditions and conditions[c].kind != "robot")
    if unknown or human:
        raise InvalidInput(
            f"Simulation runs name conditions {unknown} the protocol lacks and human "
            f"conditions {human}; runs are of the robot conditions {sorted(conditions)}."
        )
    bad = sorted(set(runs["scenario"]) - set(scenarios))
    if bad:
        raise InvalidInput(f"Simulation runs name scenarios {bad} the protocol lacks.")
    robot_id = SYNTHETIC_ROBOT_ID if synthetic else protocol.robot_id
    trials = [
        (
            Trial(
                study_id=study.id,
                condition_id=conditions[str(record["condition"])].id,
                kind=TrialKind.condition,
                scenario=str(record["scenario"]),
                position=position,
                robot_id=robot_id,
                status=TrialStatus.completed,
            ),
            record,
        )
        for position, record in enumerate(runs.to_dict("records"))
    ]
    session.add_all([trial for trial, _ in trials])
    session.flush()
    session.add_all(
        [
            _summary(
                study=study,
                trial=trial,
                robot_id=robot_id,
                duration_s=float(record["robot_duration_s"]),
                path_length_m=float(record["robot_path_length_m"]),
                collisions=int(record["collisions"]),
                v_max_mps=float(record["v_max_mps"]),
                people=_list(record.get("people")),
                speeds=[float(v) for v in _list(record.get("near_speed_samples_mps"))],
            )
            for trial, record in trials
        ]
    )
    baseline_trials, baseline_summaries = _write_robot_baselines(
        session, study, robot_baselines, conditions, robot_id, protocol.parameters.v_max_mps
    )
    counts = {
        "runs": len(trials),
        "trials": len(trials) + baseline_trials,
        "robot_summaries": len(trials) + baseline_summaries,
    }
    record_event(
        session,
        actor=actor,
        action="study.simulation_write",
        entity_type="study",
        entity_id=study.id,
        study_id=study.id,
        after={"synthetic": synthetic, **counts},
    )
    session.commit()
    return counts
