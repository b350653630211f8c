"""A study's tidy frames (:mod:`analysis.frames`) from the database: the one loader of them.

The statistics, the exports, the bundle and the results page all read a study through
:func:`load_study_frames` (or, for the large answer table, :func:`iter_answer_batches`, which
the loader itself uses), so every reader sees the same numbers:

* answers carry the current value: the latest :class:`AnswerCorrection` replaces the tablet's
  value (``corrected`` says which); items map to factors through the instrument files;
* responses are scored by :func:`analysis.frames.responses_from_answers`, with the total time
  the tablet recorded where there is one;
* condition trials get T^h from the same visit's latest completed human-alone run of the
  scenario, the robot's figures from their assigned summary (recomputed from the trajectory
  when one was sent, :func:`app.services.robot_summaries.effective_figures`), and T^r, D^r from
  the completed robot-alone runs that have a summary, as ``app/services/robot_metrics.py``
  does; the metrics and the block's factor scores come from :mod:`analysis.frames`.

Nothing is filtered here: aborted visits, withdrawn participants and flagged responses are
all loaded; :mod:`app.services.statistics` applies the documented filters.
"""

from __future__ import annotations

import itertools
import os
from collections.abc import Iterable, Iterator, Sequence
from contextlib import closing
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.compute as pc
import sqlalchemy as sa
from sqlmodel import Session, col, select

from analysis import frames as tidy
from analysis.rcm import METRICS
from analysis.synthetic import SYNTHETIC_NOTE
from app.errors import Conflict
from app.instruments import Instrument, item_factor_map, load_instrument, reverse_keyed_items
from app.models import (
    Answer,
    AnswerCorrection,
    Condition,
    Participant,
    Response,
    RobotSummary,
    SessionBlock,
    Study,
    StudySession,
    SummaryStatus,
    Trial,
    TrialKind,
    TrialStatus,
)
from app.services.protocols import study_protocol
from app.services.robot_metrics import NO_SUMMARY_REASON
from app.services.robot_summaries import effective_figures
from app.services.studies import study_conditions

__all__ = [
    "ANSWER_ARROW_TYPES",
    "ANSWER_BATCH_ROWS",
    "SESSION_COLUMNS",
    "StudyFrames",
    "StudyInstruments",
    "answer_frame_columns",
    "iter_answer_batches",
    "iter_answer_tables",
    "load_study_frames",
    "protocol_sha256",
    "study_instrument_set",
]

#: Answer rows fetched per round trip (a server-side cursor on PostgreSQL).
ANSWER_BATCH_ROWS = 50_000

#: Columns of :attr:`StudyFrames.sessions` (not an export dataset; the filters use it).
SESSION_COLUMNS = ("session_id", "participant", "status")

_ROBOT_ONLY_METRICS = tuple(m for m in METRICS if m != "R_extra_h")


@dataclass(frozen=True)
class StudyInstruments:
    """The instruments a study's answers belong to, as the analysis functions want them."""

    instruments: dict[str, Instrument]

    @property
    def item_factors(self) -> dict[str, dict[str, str]]:
        """Instrument key -> item id -> factor id (``instrument_factors`` of the analysis)."""
        return {key: item_factor_map(i) for key, i in self.instruments.items()}

    @property
    def scales(self) -> dict[str, tuple[float, float]]:
        return {key: (i.scale.min, i.scale.max) for key, i in self.instruments.items()}

    @property
    def reverse_items(self) -> dict[str, list[str]]:
        return {key: reverse_keyed_items(i) for key, i in self.instruments.items()}

    @property
    def factors(self) -> list[str]:
        return tidy.factors_of(self.item_factors)


@dataclass(frozen=True, eq=False)
class StudyFrames:
    """One study as the five frames of :mod:`analysis.frames`, plus what reading them needs.

    Attributes
    ----------
    answers, responses, trials, participants, robot_baselines : pandas.DataFrame
        The frames, passing the ``check_*`` functions of :mod:`analysis.frames`. Extra
        columns: ``answers.corrected`` (bool), ``trials.session_status``,
        ``participants.synthetic`` (bool).
    sessions : pandas.DataFrame
        One row per visit: :data:`SESSION_COLUMNS`.
    instruments : StudyInstruments
        The instruments of the protocol and of any stored response.
    conditions : list of str
        Condition codes in the protocol's order; ``condition_kinds`` maps them to
        ``robot``/``human``.
    scenarios : list of str
        Scenario codes in the protocol's order.
    protocol_sha256 : str
        The frozen protocol's hash (before freezing, the hash of the protocol as it stands).
    synthetic : bool
        True when any participant is synthetic (the frames then carry ``attrs["synthetic"]``).
    """

    answers: pd.DataFrame
    responses: pd.DataFrame
    trials: pd.DataFrame
    participants: pd.DataFrame
    robot_baselines: pd.DataFrame
    sessions: pd.DataFrame
    instruments: StudyInstruments
    conditions: list[str]
    condition_kinds: dict[str, str]
    scenarios: list[str]
    protocol_sha256: str
    synthetic: bool = False
    notes: list[str] = field(default_factory=list)

    @property
    def instrument_factors(self) -> dict[str, dict[str, str]]:
        return self.instruments.item_factors

    @property
    def factors(self) -> list[str]:
        return self.instruments.factors

    def frames(self) -> dict[str, pd.DataFrame]:
        """The five frames by name."""
        return {name: getattr(self, name) for name in tidy.COLUMNS}


def protocol_sha256(study: Study) -> str:
    """The hash reports and exports carry: frozen at the first visit, else the current one."""
    return study.protocol_hash or study_protocol(study).sha256()


def study_instrument_set(session: Session, study: Study) -> StudyInstruments:
    """The protocol's instruments, then any other instrument a stored response names."""
    instruments: dict[str, Instrument] = {}
    for use in study_protocol(study).instruments:
        instrument = load_instrument(use.id, use.version)
        instruments[instrument.key] = instrument
    stored = session.exec(
        select(Response.instrument).where(Response.study_id == study.id).distinct()
    )
    for key in sorted(set(stored) - set(instruments)):
        instrument_id, _, version = key.partition("/")
        instruments[key] = load_instrument(instrument_id, version or None)
    return StudyInstruments(instruments)


# --------------------------------------------------------------------------------------------
# Answers, in batches of whole responses
# --------------------------------------------------------------------------------------------


def answer_frame_columns() -> list[str]:
    """The answers frame's columns as the loader and the export give them."""
    return [*tidy.ANSWER_COLUMNS, "corrected"]


def _latest_corrections() -> sa.Subquery:
    """answer_id -> value of its latest correction (corrections only ever append)."""
    latest_ids = sa.select(sa.func.max(AnswerCorrection.id)).group_by(AnswerCorrection.answer_id)
    return (
        sa.select(AnswerCorrection.answer_id, AnswerCorrection.new_value)
        .where(col(AnswerCorrection.id).in_(latest_ids))
        .subquery("latest_correction")
    )


def _response_metadata_select(study: Study, first: int, last: int, *extra: Any) -> sa.Select:
    """Id, participant, visit, block, condition, instrument and submission time (then
    ``extra`` columns) of the study's responses with ids in [first, last]."""
    return (
        sa.select(
            Response.id,
            Participant.code,
            Response.session_id,
            SessionBlock.block_index,
            Condition.code,
            Response.instrument,
            Response.submitted_at,
            *extra,
        )
        .join(SessionBlock, col(SessionBlock.id) == Response.block_id)
        .join(Condition, col(Condition.id) == SessionBlock.condition_id)
        .join(StudySession, col(StudySession.id) == Response.session_id)
        .join(Participant, col(Participant.id) == StudySession.participant_id)
        .where(Response.study_id == study.id, col(Response.id).between(first, last))
    )


def _response_metadata(session: Session, study: Study, first: int, last: int) -> pd.DataFrame:
    """Ids, block, condition and times of the study's responses with ids in [first, last]."""
    query = _response_metadata_select(study, first, last, Response.total_time_s)
    columns = [
        "response_id",
        "participant",
        "session_id",
        "block_index",
        "condition",
        "instrument",
        "submitted_at",
        "recorded_total_time_s",
    ]
    meta = pd.DataFrame.from_records(list(session.execute(query)), columns=columns)
    meta["submitted_at"] = pd.to_datetime(meta["submitted_at"], utc=True)
    meta["response_id"] = meta["response_id"].astype("int64")
    return meta


def _answer_rows_query(study: Study) -> sa.Select[Any]:
    """The study's answer rows ``(response_id, item, value, item_time_ms, corrected value)`` in
    order of response then answer id."""
    latest = _latest_corrections()
    return (
        sa.select(
            Answer.response_id, Answer.item, Answer.value, Answer.item_time_ms, latest.c.new_value
        )
        .join(Response, col(Response.id) == Answer.response_id)
        .outerjoin(latest, latest.c.answer_id == Answer.id)
        .where(Response.study_id == study.id)
        .order_by(col(Answer.response_id), col(Answer.id))
    )


def _whole_responses(parts: Iterable[Sequence[Any]]) -> Iterator[list[Any]]:
    """The rows of ``parts`` (in order of response) regrouped so that no list splits a
    response; no list is empty."""
    pending: list[Any] = []
    for part in parts:
        pending.extend(part)
        if not pending:
            continue
        # Keep the last response's rows back: the next part may hold more of them.
        cut = len(pending)
        last_id = pending[-1][0]
        while cut > 0 and pending[cut - 1][0] == last_id:
            cut -= 1
        if cut:
            yield pending[:cut]
            pending = pending[cut:]
    if pending:
        yield pending


def _answer_rows(session: Session, study: Study, batch_rows: int) -> Iterator[list[Any]]:
    """The rows of :func:`_answer_rows_query` in lists of about ``batch_rows``, never splitting a
    response (:func:`_whole_responses`). The result is closed however the caller stops (a
    server-side cursor on PostgreSQL must not outlive the batches)."""
    query = _answer_rows_query(study).execution_options(yield_per=batch_rows)
    # Core rows, not ORM ones: the ORM's per-row bookkeeping cost as much as the query itself.
    with session.connection().execute(query) as result:
        yield from _whole_responses(result.partitions())


_export_cursor_ids = itertools.count()


def _raw_answer_rows(engine: sa.Engine, study: Study, batch_rows: int) -> Iterator[list[Any]]:
    """:func:`_answer_rows` read through the DBAPI, as plain tuples (the export's path).

    SQLAlchemy compiles the same SELECT (bound parameters, never values in the text); it runs on
    a connection of its own from the engine's pool, with a plain cursor on SQLite and a named
    (server-side) cursor on PostgreSQL, fetched ``batch_rows`` at a time. The cursor is closed
    and the connection returned (rolled back) however the caller stops. It skips SQLAlchemy's
    Row objects and result processing (docs/benchmarks.md, Export); the selected columns are
    integers and strings, which the drivers return as SQLAlchemy would.
    """
    compiled = _answer_rows_query(study).compile(dialect=engine.dialect)
    named = compiled.construct_params()
    params: Any = (
        tuple(named[name] for name in compiled.positiontup or ()) if compiled.positional else named
    )
    raw = engine.raw_connection()
    try:
        if engine.dialect.name == "postgresql":
            cursor = raw.cursor(name=f"hcbench_export_{os.getpid()}_{next(_export_cursor_ids)}")
            cursor.itersize = batch_rows
        else:
            cursor = raw.cursor()
        try:
            cursor.execute(compiled.string, params)
            yield from _whole_responses(iter(lambda: cursor.fetchmany(batch_rows), []))
        finally:
            cursor.close()
    finally:
        raw.close()


def _factor_map(instruments: StudyInstruments) -> dict[tuple[str, str], str]:
    return {
        (key, item): factor
        for key, items in instruments.item_factors.items()
        for item, factor in items.items()
    }


def iter_answer_batches(
    session: Session,
    study: Study,
    instruments: StudyInstruments,
    *,
    batch_rows: int = ANSWER_BATCH_ROWS,
    with_recorded_totals: bool = False,
) -> Iterator[pd.DataFrame]:
    """The study's answers as frames of about ``batch_rows`` rows, never splitting a response.

    Rows are streamed (``yield_per``: a server-side cursor on PostgreSQL) in order of
    response then answer id, so memory stays flat however many answers a study has. Each
    frame has :func:`answer_frame_columns` (plus ``recorded_total_time_s``, the tablet's total
    time of the response, with ``with_recorded_totals``).
    """
    factor_of = _factor_map(instruments)
    yielded = False
    for rows in _answer_rows(session, study, batch_rows):
        yield _answer_frame(session, study, rows, factor_of, with_recorded_totals)
        yielded = True
    # An empty study still gets one (empty) frame, so callers always have the columns.
    if not yielded:
        yield _answer_frame(session, study, [], factor_of, with_recorded_totals)


#: Arrow types of :func:`answer_frame_columns` in the tables of :func:`iter_answer_tables`.
ANSWER_ARROW_TYPES: dict[str, pa.DataType] = {
    "response_id": pa.int64(),
    "participant": pa.string(),
    "session_id": pa.int64(),
    "block_index": pa.int64(),
    "condition": pa.string(),
    "instrument": pa.string(),
    "item": pa.string(),
    "factor": pa.string(),
    "value": pa.float64(),
    "item_time_ms": pa.float64(),
    "submitted_at": pa.timestamp("us", tz="UTC"),
    "corrected": pa.bool_(),
}


def _response_metadata_table(session: Session, study: Study, first: int, last: int) -> pa.Table:
    """:func:`_response_metadata` as an Arrow table in order of response id (no pandas)."""
    query = _response_metadata_select(study, first, last).order_by(col(Response.id))
    names = ["response_id", *_META_COLUMNS, "submitted_at"]
    rows = session.execute(query).all()
    columns = list(zip(*rows, strict=True)) if rows else [() for _ in names]
    return pa.table(
        {
            name: pa.array(values, ANSWER_ARROW_TYPES[name])
            for name, values in zip(names, columns, strict=True)
        }
    )


_META_COLUMNS = ("participant", "session_id", "block_index", "condition", "instrument")


def iter_answer_tables(
    session: Session,
    study: Study,
    instruments: StudyInstruments,
    *,
    batch_rows: int = ANSWER_BATCH_ROWS,
) -> Iterator[pa.Table]:
    """The rows of :func:`iter_answer_batches` as Arrow tables (:data:`ANSWER_ARROW_TYPES`).

    The export's path: the rows are read through the DBAPI (:func:`_raw_answer_rows`), the
    columns built from the fetched tuples and joined to the response metadata with Arrow
    ``take``, several times faster than the pandas frame and lighter. Close the generator (or
    drain it) to release its cursor and connection at once.
    """
    factor_of = _factor_map(instruments)
    yielded = False
    # The rows through the DBAPI on a connection of their own; the metadata through the session.
    batches = _raw_answer_rows(session.get_bind().engine, study, batch_rows)
    with closing(batches):
        for rows in batches:
            yield _answer_table(session, study, rows, factor_of)
            yielded = True
    if not yielded:
        yield _answer_table(session, study, [], factor_of)


def _answer_table(
    session: Session, study: Study, rows: Sequence[Any], factor_of: dict[tuple[str, str], str]
) -> pa.Table:
    n = len(rows)
    response_id, item, value, item_time_ms, new_value = (
        zip(*rows, strict=True) if rows else ((), (), (), (), ())
    )
    ids = np.fromiter(response_id, dtype=np.int64, count=n)
    meta_table = _response_metadata_table(
        session, study, int(ids[0]) if n else 0, int(ids[-1]) if n else -1
    )
    meta_ids = meta_table["response_id"].to_numpy()
    if len(meta_ids):
        pos = np.minimum(np.searchsorted(meta_ids, ids), len(meta_ids) - 1)
        at = pa.array(pos, mask=meta_ids[pos] != ids)  # null: no metadata (a left join)
    else:
        at = pa.nulls(n, pa.int64())
    meta_table = meta_table.take(at)

    items = pc.dictionary_encode(pa.array(item, pa.string()))
    instruments = pc.dictionary_encode(meta_table["instrument"].combine_chunks())
    known_items = items.dictionary.to_pylist()
    lookup = pa.array(
        [
            factor_of.get((key, it))
            for key in instruments.dictionary.to_pylist()
            for it in known_items
        ],
        pa.string(),
    )
    which = pc.add(
        pc.multiply(instruments.indices.cast(pa.int64()), len(known_items)),
        items.indices.cast(pa.int64()),
    )
    stored = pa.array(value, pa.float64())
    correction = pa.array(new_value, pa.float64())
    columns = {
        "response_id": pa.array(ids),
        **{name: meta_table[name] for name in _META_COLUMNS},
        "item": items.dictionary.take(items.indices),
        "factor": lookup.take(which),
        "value": pc.coalesce(correction, stored),
        "item_time_ms": pa.array(item_time_ms, pa.float64()),
        "submitted_at": meta_table["submitted_at"],
        "corrected": pc.is_valid(correction),
    }
    schema = pa.schema([pa.field(name, ANSWER_ARROW_TYPES[name]) for name in columns])
    return pa.Table.from_arrays([columns[name] for name in schema.names], schema=schema)


def _answer_frame(
    session: Session,
    study: Study,
    rows: Sequence[Any],
    factor_of: dict[tuple[str, str], str],
    with_recorded_totals: bool,
) -> pd.DataFrame:
    names = ["response_id", "item", "value", "item_time_ms", "new_value"]
    # Column by column (zip) is several times faster than from_records over Row objects.
    columns = list(zip(*rows, strict=True)) if rows else [[] for _ in names]
    raw = pd.DataFrame(dict(zip(names, columns, strict=True)))
    raw["response_id"] = raw["response_id"].astype("int64")
    if raw.empty:
        meta = _response_metadata(session, study, 0, -1)
    else:
        meta = _response_metadata(
            session, study, int(raw["response_id"].iloc[0]), int(raw["response_id"].iloc[-1])
        )
    frame = raw.merge(meta, on="response_id", how="left", sort=False)
    corrected = frame["new_value"].notna()
    frame["value"] = frame["new_value"].where(corrected, frame["value"]).astype(float)
    frame["corrected"] = corrected.to_numpy(dtype=bool)
    frame["item_time_ms"] = frame["item_time_ms"].astype(float)
    frame["block_index"] = frame["block_index"].astype("Int64")
    frame["session_id"] = frame["session_id"].astype("Int64")
    frame["response_id"] = frame["response_id"].astype("Int64")
    factor = pd.Series(None, index=frame.index, dtype=object)
    for key in pd.unique(frame["instrument"].dropna()):
        rows = frame["instrument"] == key
        items = {item: f for (instrument, item), f in factor_of.items() if instrument == key}
        factor[rows] = frame.loc[rows, "item"].map(items)
    frame["factor"] = factor
    columns = answer_frame_columns() + (["recorded_total_time_s"] if with_recorded_totals else [])
    return frame[columns]


# --------------------------------------------------------------------------------------------
# The whole study
# --------------------------------------------------------------------------------------------


def responses_of(answers: pd.DataFrame, instruments: StudyInstruments) -> pd.DataFrame:
    """Score answers (one batch of whole responses, or all) into the responses frame.

    ``total_time_s`` is the tablet's recorded total when the batch has
    ``recorded_total_time_s`` and it is known, else the sum of the item times.
    """
    responses = tidy.responses_from_answers(
        answers[list(tidy.ANSWER_COLUMNS)],
        instruments.item_factors,
        instruments.scales,
        reverse_items=instruments.reverse_items,
    )
    if "recorded_total_time_s" in answers and not responses.empty:
        recorded = answers.groupby("response_id", sort=False)["recorded_total_time_s"].first()
        stored = responses["response_id"].map(recorded).astype(float)
        responses["total_time_s"] = stored.where(stored.notna(), responses["total_time_s"])
    return responses


def load_study_frames(session: Session, study: Study, *, with_answers: bool = True) -> StudyFrames:
    """Every frame of one study, checked against :mod:`analysis.frames`.

    With ``with_answers=False`` the answers frame is left empty (its columns kept): the
    responses are still scored from every answer, one batch at a time.

    Raises
    ------
    Conflict
        If stored values cannot be analysed (e.g. a robot summary whose figures break a
        metric's rule); the message names the trial.
    """
    protocol = study_protocol(study)
    conditions = study_conditions(session, study)
    by_id = {c.id: c for c in conditions}
    instruments = study_instrument_set(session, study)

    # Scored batch by batch, so without the answers the memory is that of the responses only.
    answer_parts, response_parts = [], []
    for batch in iter_answer_batches(session, study, instruments, with_recorded_totals=True):
        response_parts.append(responses_of(batch, instruments))
        if with_answers or not answer_parts:
            answer_parts.append(batch[answer_frame_columns()] if with_answers else batch.iloc[0:0])
    responses = pd.concat(response_parts, ignore_index=True)
    answers = pd.concat(answer_parts, ignore_index=True)[answer_frame_columns()]

    participants, sessions = _participants_and_sessions(session, study)
    trial_inputs, robot_baselines = _trial_inputs(session, study, by_id, sessions)
    try:
        trials = tidy.trials_with_metrics(trial_inputs, robot_baselines)
    except ValueError as exc:
        raise Conflict(
            f"The stored robot figures of study {study.slug!r} cannot be analysed: {exc}. "
            "Discard or replace that trial's robot summary."
        ) from None
    trials = _reasons_that_say_what_to_do(trials)
    trials = tidy.trials_with_scores(trials, responses, factors=instruments.factors)

    synthetic = bool(participants["synthetic"].any()) if len(participants) else False
    loaded = StudyFrames(
        answers=answers,
        responses=responses,
        trials=trials,
        participants=participants,
        robot_baselines=robot_baselines,
        sessions=sessions,
        instruments=instruments,
        conditions=[c.code for c in conditions],
        condition_kinds={c.code: c.kind for c in conditions},
        scenarios=[s.code for s in protocol.scenarios],
        protocol_sha256=protocol_sha256(study),
        synthetic=synthetic,
    )
    for frame in loaded.frames().values():
        frame.attrs["synthetic"] = synthetic
        if synthetic:
            frame.attrs["note"] = SYNTHETIC_NOTE
    _check(loaded)
    return loaded


def _check(loaded: StudyFrames) -> None:
    tidy.check_answers(loaded.answers)
    tidy.check_responses(loaded.responses, loaded.factors)
    tidy.check_trials(loaded.trials, loaded.factors)
    tidy.check_participants(loaded.participants)
    tidy.check_robot_baselines(loaded.robot_baselines)


def _participants_and_sessions(session: Session, study: Study) -> tuple[pd.DataFrame, pd.DataFrame]:
    connection = session.connection()  # Core rows: the ORM's entities cost more than the query
    people = connection.execute(
        sa.select(
            Participant.id,
            Participant.code,
            Participant.status,
            Participant.sequence_row,
            Participant.sequence,
            Participant.age,
            Participant.gender,
            Participant.robot_experience,
            Participant.enrolled_at,
            Participant.synthetic,
        )
        .where(Participant.study_id == study.id)
        .order_by(col(Participant.enrolled_at), col(Participant.id))
    ).all()
    participants = pd.DataFrame(
        [
            {
                "participant": p.code,
                "status": p.status,
                "sequence_row": p.sequence_row,
                "sequence": list(p.sequence or []),
                "age": p.age,
                "gender": p.gender,
                "robot_experience": p.robot_experience,
                "enrolled_at": p.enrolled_at,
                "synthetic": bool(p.synthetic),
            }
            for p in people
        ],
        columns=[*tidy.PARTICIPANT_COLUMNS, "synthetic"],
    )
    for column in ("sequence_row", "age", "robot_experience"):
        participants[column] = participants[column].astype("Int64")
    participants["enrolled_at"] = pd.to_datetime(participants["enrolled_at"], utc=True)
    participants["synthetic"] = participants["synthetic"].astype(bool)
    code_of = {p.id: p.code for p in people}
    visits = connection.execute(
        sa.select(StudySession.id, StudySession.participant_id, StudySession.status)
        .where(StudySession.study_id == study.id)
        .order_by(col(StudySession.id))
    )
    sessions = pd.DataFrame(
        [(v.id, code_of.get(v.participant_id), v.status) for v in visits],
        columns=list(SESSION_COLUMNS),
    )
    return participants, sessions


def _trial_inputs(
    session: Session, study: Study, by_id: dict[int | None, Condition], sessions: pd.DataFrame
) -> tuple[pd.DataFrame, pd.DataFrame]:
    # Core rows of the needed columns on the session's connection, not ORM entities: building
    # 20,000 trial and summary objects cost more than the queries and the metrics together.
    connection = session.connection()
    trial_rows = connection.execute(
        sa.select(*(getattr(Trial, name) for name in _TRIAL_FIELDS))
        .where(Trial.study_id == study.id)
        .order_by(col(Trial.session_id), col(Trial.position), col(Trial.id))
    ).all()
    columns = list(zip(*trial_rows, strict=True)) if trial_rows else [() for _ in _TRIAL_FIELDS]
    trials = pd.DataFrame(
        {
            name: pd.Series(values, dtype=object)
            for name, values in zip(_TRIAL_FIELDS, columns, strict=True)
        }
    )
    summaries = connection.execute(
        sa.select(
            RobotSummary.trial_id,
            RobotSummary.collisions,
            RobotSummary.v_max_mps,
            RobotSummary.duration_s,
            RobotSummary.path_length_m,
            RobotSummary.people,
            RobotSummary.near_speed_samples_mps,
            RobotSummary.computed,
        )
        .where(RobotSummary.study_id == study.id, RobotSummary.status == SummaryStatus.assigned)
        .order_by(col(RobotSummary.id))
    )
    # effective_figures reads attributes, which Core rows have under the column names.
    figures = {s.trial_id: effective_figures(s) for s in summaries if s.trial_id}
    found = [figures.get(trial_id) for trial_id in trials["id"]]
    conditions = [by_id.get(condition_id) for condition_id in trials["condition_id"]]
    has_condition = np.array([c is not None for c in conditions], dtype=bool)
    has_session = trials["session_id"].notna().to_numpy(dtype=bool)
    kind, status = trials["kind"], trials["status"]
    completed = (status == TrialStatus.completed).to_numpy(dtype=bool)

    # T^h: per visit and scenario, the latest completed human-alone run with a time (ranked
    # by whether it has an end, then the end, then the id).
    runs = trials[
        (kind == TrialKind.human_baseline).to_numpy(dtype=bool)
        & completed
        & has_session
        & trials["human_time_s"].notna().to_numpy(dtype=bool)
    ]
    latest = (
        runs.assign(
            _ended=runs["ended_at"].notna(), ended_at=pd.to_datetime(runs["ended_at"], utc=True)
        )
        .sort_values(["_ended", "ended_at", "id"], kind="stable")
        .drop_duplicates(["session_id", "scenario"], keep="last")
    )
    keys = zip(latest["session_id"], latest["scenario"], strict=True)
    human_baseline = dict(zip(keys, latest["human_time_s"], strict=True))

    robot_runs = (
        (kind == TrialKind.robot_baseline).to_numpy(dtype=bool)
        & completed
        & np.array([f is not None for f in found], dtype=bool)
        & has_condition
    )
    picked = np.flatnonzero(robot_runs)
    baselines = _frame_of_lists(
        {
            "condition": [conditions[i].code for i in picked],  # type: ignore[union-attr]
            "scenario": trials["scenario"].iloc[picked].tolist(),
            "duration_s": [found[i]["duration_s"] for i in picked],  # type: ignore[index]
            "path_length_m": [found[i]["path_length_m"] for i in picked],  # type: ignore[index]
            "valid": [bool(v) for v in trials["valid"].iloc[picked]],
        },
        list(tidy.ROBOT_BASELINE_COLUMNS),
    )

    picked = np.flatnonzero(
        (kind == TrialKind.condition).to_numpy(dtype=bool) & has_condition & has_session
    )
    rows = trials.iloc[picked]
    session_ids = rows["session_id"].tolist()
    participant_of = dict(zip(sessions["session_id"], sessions["participant"], strict=True))
    status_of = dict(zip(sessions["session_id"], sessions["status"], strict=True))
    figures_of = [found[i] or {} for i in picked]

    def figure(name: str) -> list[Any]:
        return [f.get(name) for f in figures_of]

    frame = _frame_of_lists(
        {
            "trial_id": rows["id"].tolist(),
            "participant": [participant_of.get(s) for s in session_ids],
            "session_id": session_ids,
            "condition": [conditions[i].code for i in picked],  # type: ignore[union-attr]
            "condition_kind": [conditions[i].kind for i in picked],  # type: ignore[union-attr]
            "scenario": rows["scenario"].tolist(),
            "block_index": rows["block_index"].tolist(),
            "position": rows["position"].tolist(),
            "kind": rows["kind"].tolist(),
            "status": rows["status"].tolist(),
            "human_time_s": rows["human_time_s"].tolist(),
            "human_baseline_time_s": [
                human_baseline.get(key) for key in zip(session_ids, rows["scenario"], strict=True)
            ],
            "robot_duration_s": figure("duration_s"),
            "robot_path_length_m": figure("path_length_m"),
            "collisions": figure("collisions"),
            "v_max_mps": figure("v_max_mps"),
            "people": figure("people"),
            "near_speed_samples_mps": figure("near_speed_samples_mps"),
            "session_status": [status_of.get(s) for s in session_ids],
            "_has_summary": [bool(f) for f in figures_of],
        },
        [*tidy.TRIAL_INPUT_COLUMNS, "session_status", "_has_summary"],
    )
    for column in ("trial_id", "session_id", "block_index", "position", "collisions"):
        frame[column] = frame[column].astype("Int64")
    for column in ("human_time_s", "human_baseline_time_s", "robot_duration_s"):
        frame[column] = frame[column].astype(float)
    for column in ("robot_path_length_m", "v_max_mps"):
        frame[column] = frame[column].astype(float)
    frame["_has_summary"] = frame["_has_summary"].astype(bool)
    baselines["valid"] = baselines["valid"].astype(bool)
    for column in ("duration_s", "path_length_m"):
        baselines[column] = baselines[column].astype(float)
    return frame, baselines


def _frame_of_lists(columns: dict[str, list[Any]], names: list[str]) -> pd.DataFrame:
    """A frame of Python lists, dtypes inferred per column as for a list of row dicts."""
    if not any(columns[name] for name in names):
        return pd.DataFrame([], columns=names)
    return pd.DataFrame(columns, columns=names)


#: The trial columns :func:`_trial_inputs` reads.
_TRIAL_FIELDS = (
    "id",
    "kind",
    "status",
    "session_id",
    "condition_id",
    "scenario",
    "block_index",
    "position",
    "human_time_s",
    "ended_at",
    "valid",
)


def _reasons_that_say_what_to_do(trials: pd.DataFrame) -> pd.DataFrame:
    """A robot trial without a summary says so, as the metrics API does (robot_metrics.py)."""
    no_summary = (trials["condition_kind"] == "robot") & ~trials["_has_summary"].astype(bool)
    for metric in _ROBOT_ONLY_METRICS:
        missing = no_summary & trials[metric].isna()
        trials.loc[missing, f"{metric}_missing"] = NO_SUMMARY_REASON
    return trials.drop(columns="_has_summary")
