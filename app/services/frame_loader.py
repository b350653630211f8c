"""A study's tidy frames (:mod:`analysis.frames`) from the database: the one loader of them.

The statistics, the exports, the bundle and the results page all read a study through
:func:`load_study_frames` (or, for the large answer table, :func:`iter_answer_batches`, which
the loader itself uses), so every reader sees the same numbers:

* answers carry the current value: the latest :class:`AnswerCorrection` replaces the tablet's
  value (``corrected`` says which); items map to factors through the instrument files;
* responses are scored by :func:`analysis.frames.responses_from_answers`, with the total time
  the tablet recorded where there is one;
* condition trials and their metrics come from the one gatherer of trial inputs,
  :mod:`app.services.trial_inputs` (the metrics API reads them there too); the block's factor
  scores from :mod:`analysis.frames`.

Nothing is filtered here: aborted visits, withdrawn participants and flagged responses are
all loaded; :mod:`app.services.statistics` applies the documented filters.
"""

from __future__ import annotations

import itertools
import json
import os
import subprocess
import sys
import tempfile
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
from analysis.synthetic import SYNTHETIC_NOTE
from app.instruments import Instrument, item_factor_map, load_instrument, reverse_keyed_items
from app.models import (
    Answer,
    AnswerCorrection,
    Condition,
    Participant,
    QualityFlagReview,
    Response,
    SessionBlock,
    Study,
    StudySession,
)
from app.services import response_scores
from app.services.protocols import study_protocol
from app.services.studies import study_conditions
from app.services.trial_inputs import (
    SESSION_COLUMNS,
    gather_trial_inputs,
    study_visits,
    trials_with_metrics,
)

__all__ = [
    "ANSWER_ARROW_TYPES",
    "ANSWER_BATCH_ROWS",
    "REVIEW_COLUMNS",
    "SESSION_COLUMNS",
    "STATUS_COLUMNS",
    "StudyFrames",
    "StudyInstruments",
    "TrialSide",
    "answer_frame_columns",
    "empty_reviews",
    "iter_answer_batches",
    "iter_answer_tables",
    "load_study_frames",
    "load_trial_side",
    "protocol_sha256",
    "study_frames_of_responses",
    "study_instrument_set",
]

#: Answer rows fetched per round trip (a server-side cursor on PostgreSQL).
ANSWER_BATCH_ROWS = 50_000

#: A SQLite study with at least this many responses has its answer rows read by the ADBC driver
#: in a child process (:mod:`app.services.sqlite_arrow_child`) rather than through the DBAPI in
#: the server's process. Starting the child costs about 0.1 s of CPU and 0.2-0.4 s of wall time:
#: at 500 RoSAS responses (9,000 answer rows) the in-process read is faster (0.06-0.08 CPU s
#: against 0.11-0.20), at 2,000 (36,000 rows) the child is (0.16-0.20 against 0.22-0.27), and at a
#: million rows it takes half the CPU time (docs/benchmarks.md, Export).
CHILD_READ_MIN_RESPONSES = 2_000

_CHILD_SCRIPT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "sqlite_arrow_child.py")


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


#: Columns of ``StudyFrames.reviews``: the flag (``kind``, ``entity`` as the quality checks name
#: them), the reviewer's reason and whether the flagged entity is excluded from the analyses.
REVIEW_COLUMNS = ("kind", "entity", "reason", "exclude")


def empty_reviews() -> pd.DataFrame:
    """A reviews frame without rows (a study nobody has reviewed)."""
    return pd.DataFrame(
        {c: pd.Series(dtype=bool if c == "exclude" else object) for c in REVIEW_COLUMNS}
    )


def _reviews(session: Session, study: Study) -> pd.DataFrame:
    rows = session.connection().execute(
        sa.select(
            QualityFlagReview.kind,
            QualityFlagReview.entity,
            QualityFlagReview.reason,
            QualityFlagReview.exclude,
        )
        .where(QualityFlagReview.study_id == study.id)
        .order_by(col(QualityFlagReview.id))
    )
    reviews = pd.DataFrame.from_records(list(rows), columns=list(REVIEW_COLUMNS))
    return reviews.astype({"exclude": bool}) if len(reviews) else empty_reviews()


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
    reviews : pandas.DataFrame
        One row per reviewed data-quality flag: :data:`REVIEW_COLUMNS`.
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
    #: The study's reviews of data-quality flags (:data:`REVIEW_COLUMNS`); the filters leave out
    #: what a review excludes. Empty where a caller builds frames without the database.
    reviews: pd.DataFrame = field(default_factory=lambda: empty_reviews())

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


#: The visit's and the participant's status on every answer and response, so that the default
#: filters (no aborted visit, no withdrawn participant) can be applied to the exports alone.
STATUS_COLUMNS = ("session_status", "participant_status")


def answer_frame_columns() -> list[str]:
    """The answers frame's columns as the loader and the export give them."""
    return [*tidy.ANSWER_COLUMNS, "corrected", *STATUS_COLUMNS]


def _latest_corrections() -> sa.Subquery:
    """answer_id -> value of its latest correction (corrections only ever append)."""
    latest_ids = sa.select(sa.func.max(AnswerCorrection.id)).group_by(AnswerCorrection.answer_id)
    return (
        sa.select(AnswerCorrection.answer_id, AnswerCorrection.new_value)
        .where(col(AnswerCorrection.id).in_(latest_ids))
        .subquery("latest_correction")
    )


def _response_metadata_select(
    study: Study, first: int, last: int, *extra: Any, raw_times: bool = False
) -> sa.Select:
    """Id, participant, visit, block, condition, instrument, the visit's and the participant's
    status and submission time (then ``extra`` columns) of the study's responses with ids in
    [first, last]. With ``raw_times`` the time is as the driver gives it (SQLite: text, for
    :func:`pandas.to_datetime`; the column's type tags each row in Python, slowly)."""
    submitted_at = (
        sa.type_coerce(Response.submitted_at, sa.String) if raw_times else Response.submitted_at
    )
    return (
        sa.select(
            Response.id,
            Participant.code,
            Response.session_id,
            SessionBlock.block_index,
            Condition.code,
            Response.instrument,
            StudySession.status,
            Participant.status,
            submitted_at,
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
        *STATUS_COLUMNS,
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
        # responses.id, not answers.response_id (equal by the join): SQLite then returns the
        # rows in the order of its loops (responses by the study index, their answers by the
        # response index) instead of sorting every answer in a temporary B-tree first.
        .order_by(col(Response.id), col(Answer.id))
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
    "session_status": pa.string(),
    "participant_status": pa.string(),
}


def _response_metadata_table(session: Session, study: Study, first: int, last: int) -> pa.Table:
    """:func:`_response_metadata` as an Arrow table in order of response id (no pandas)."""
    query = _response_metadata_select(study, first, last).order_by(col(Response.id))
    names = ["response_id", *_META_COLUMNS, *STATUS_COLUMNS, "submitted_at"]
    # Core rows: the ORM's result handling of a column select cost a tenth of the export.
    rows = session.connection().execute(query).all()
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
    child_min_responses: int | None = None,
) -> Iterator[pa.Table]:
    """The rows of :func:`iter_answer_batches` as Arrow tables (:data:`ANSWER_ARROW_TYPES`).

    The export's path: the answer rows of a large SQLite study (``child_min_responses``
    responses or more, default :data:`CHILD_READ_MIN_RESPONSES`) are read by the ADBC driver
    in a child process and arrive as Arrow record batches (:func:`_child_answer_tables`);
    other studies, and PostgreSQL, read them through the DBAPI (:func:`_raw_answer_rows`) and
    the columns are built from the fetched tuples. Either way the batches are the same (whole
    responses, cut at the same rows), joined to the response metadata with Arrow ``take``, so
    the exported bytes are the same. Close the generator (or drain it) to release its cursor,
    connection or child at once.

    Never the ADBC driver in the server's process: it links a second copy of SQLite, and
    closing its connection drops the POSIX locks of the server's own connections on the same
    file (https://www.sqlite.org/howtocorrupt.html, 2.2.1); a test server lost a stored write
    that way.
    """
    factor_of = _factor_map(instruments)
    yielded = False
    engine = session.get_bind().engine
    minimum = CHILD_READ_MIN_RESPONSES if child_min_responses is None else child_min_responses
    if _sqlite_file(engine) and _response_count(session, study) >= minimum:
        raw_tables = _child_answer_tables(engine, study, batch_rows)
    else:
        raw_tables = _dbapi_answer_tables(engine, study, batch_rows)
    with closing(raw_tables):
        for raw in raw_tables:
            yield _answer_table_of(session, study, raw, factor_of)
            yielded = True
    if not yielded:
        yield _answer_table_of(session, study, _raw_table([]), factor_of)


def _dbapi_answer_tables(engine: sa.Engine, study: Study, batch_rows: int) -> Iterator[pa.Table]:
    """:func:`_raw_answer_rows` as tables of :data:`_RAW_ANSWER_SCHEMA`."""
    # The rows through the DBAPI on a connection of their own; the metadata through the session.
    batches = _raw_answer_rows(engine, study, batch_rows)
    with closing(batches):
        for rows in batches:
            yield _raw_table(rows)


def _sqlite_file(engine: sa.Engine) -> str | None:
    """The path of the engine's SQLite file; None for PostgreSQL and in-memory SQLite."""
    if engine.dialect.name != "sqlite":
        return None
    database = engine.url.database
    return database if database and database != ":memory:" else None


def _response_count(session: Session, study: Study) -> int:
    query = sa.select(sa.func.count()).select_from(Response).where(Response.study_id == study.id)
    return int(session.connection().execute(query).scalar_one())


def _child_answer_tables(engine: sa.Engine, study: Study, batch_rows: int) -> Iterator[pa.Table]:
    """:func:`_answer_rows_query` of a SQLite file read by :mod:`app.services.sqlite_arrow_child`
    in a process of its own, as tables of :data:`_RAW_ANSWER_SCHEMA` cut as
    :func:`_raw_answer_rows` cuts its lists (:func:`_whole_response_tables`).

    The child gets the SELECT that SQLAlchemy compiles, its parameters rendered by SQLAlchemy as
    literals: the ADBC driver holds the whole result in memory when parameters are bound (55 MB
    more for a million rows). They are integers only (the study's id), checked here, so no text
    from a request ever reaches the SQL. The child runs read-only, is killed if the caller stops
    early, and a failure raises with the child's message.
    """
    query = _answer_rows_query(study)
    params = query.compile(dialect=engine.dialect).params
    if not all(type(value) is int for value in params.values()):
        raise TypeError(f"the child read takes integer parameters only, not {params!r}")
    sql = str(query.compile(dialect=engine.dialect, compile_kwargs={"literal_binds": True}))
    database = os.path.abspath(_sqlite_file(engine) or "")
    request = {"database": database, "sql": sql, "batch_rows": batch_rows}
    with tempfile.TemporaryFile() as errors:
        # -I: the child imports nothing of the app (nor the current directory, nor PYTHONPATH).
        child = subprocess.Popen(
            [sys.executable, "-I", _CHILD_SCRIPT],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=errors,
        )
        try:
            assert child.stdin is not None and child.stdout is not None
            child.stdin.write(json.dumps(request).encode())
            child.stdin.close()
            failure: pa.ArrowInvalid | None = None
            try:
                reader = pa.ipc.open_stream(child.stdout)
                parts = (
                    pa.Table.from_batches([batch]).cast(_RAW_ANSWER_SCHEMA) for batch in reader
                )
                yield from _whole_response_tables(parts)
            except pa.ArrowInvalid as error:
                failure = error  # a stream cut short: the child's message says why, if it failed
            if child.wait() != 0:
                errors.seek(0)
                message = errors.read().decode(errors="replace").strip()
                raise RuntimeError(
                    f"reading the answer rows failed: {message or child.returncode}"
                ) from failure
            if failure is not None:
                raise failure  # never a partial export passed off as a whole one
        finally:
            if child.poll() is None:
                child.kill()
            child.wait()
            if child.stdout is not None:
                child.stdout.close()


def _whole_response_tables(parts: Iterable[pa.Table]) -> Iterator[pa.Table]:
    """:func:`_whole_responses` of Arrow tables (rows in order of response id): the same cuts,
    so the same batches as the DBAPI path for parts of the same sizes."""
    pending: pa.Table | None = None
    for part in parts:
        pending = part if pending is None else pa.concat_tables([pending, part])
        if not pending.num_rows:
            continue
        ids = pending["response_id"].to_numpy()
        # Keep the last response's rows back: the next part may hold more of them.
        cut = int(np.searchsorted(ids, ids[-1], side="left"))
        if cut:
            yield pending.slice(0, cut)
            pending = pending.slice(cut)
    if pending is not None and pending.num_rows:
        yield pending


def _raw_table(rows: Sequence[Any]) -> pa.Table:
    """The fetched tuples ``(response_id, item, value, item_time_ms, corrected value)``
    transposed into a table of :data:`_RAW_ANSWER_SCHEMA`."""
    n = len(rows)
    response_id, item, value, item_time_ms, new_value = (
        zip(*rows, strict=True) if rows else ((), (), (), (), ())
    )
    return pa.table(
        {
            "response_id": pa.array(np.fromiter(response_id, dtype=np.int64, count=n)),
            "item": pa.array(item, pa.string()),
            "value": pa.array(value, pa.float64()),
            "item_time_ms": pa.array(item_time_ms, pa.float64()),
            "new_value": pa.array(new_value, pa.float64()),
        },
        schema=_RAW_ANSWER_SCHEMA,
    )


#: The columns of :func:`_answer_rows_query` as the Arrow paths hold them.
_RAW_ANSWER_SCHEMA = pa.schema(
    [
        ("response_id", pa.int64()),
        ("item", pa.string()),
        ("value", pa.float64()),
        ("item_time_ms", pa.float64()),
        ("new_value", pa.float64()),
    ]
)


def _answer_table_of(
    session: Session,
    study: Study,
    raw: pa.Table,
    factor_of: dict[tuple[str, str], str],
) -> pa.Table:
    """The answers table (:data:`ANSWER_ARROW_TYPES`) of ``raw`` (:data:`_RAW_ANSWER_SCHEMA`,
    whole responses in order of response id): factors, corrections and response metadata
    (:func:`_response_metadata_table` of its responses)."""
    n = raw.num_rows
    ids = raw["response_id"].to_numpy()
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

    item_texts = raw["item"].combine_chunks()
    items = pc.dictionary_encode(item_texts)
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
    correction = raw["new_value"].combine_chunks()
    columns = {
        "response_id": pa.array(ids),
        **{name: meta_table[name] for name in _META_COLUMNS},
        "item": item_texts,
        "factor": lookup.take(which),
        "value": pc.coalesce(correction, raw["value"].combine_chunks()),
        "item_time_ms": raw["item_time_ms"].combine_chunks(),
        "submitted_at": meta_table["submitted_at"],
        "corrected": pc.is_valid(correction),
        **{name: meta_table[name] for name in STATUS_COLUMNS},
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
    ``recorded_total_time_s`` and it is known, else the sum of the item times. The
    :data:`STATUS_COLUMNS` of the answers come along when the batch has them.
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
    for column in STATUS_COLUMNS:
        if column in answers:
            first = answers.drop_duplicates("response_id").set_index("response_id")[column]
            responses[column] = responses["response_id"].map(first)
    return responses


def load_study_frames(
    session: Session,
    study: Study,
    *,
    with_answers: bool = True,
    robot_lists: bool = True,
    stored_scores: bool = False,
    trial_side: TrialSide | None = None,
) -> StudyFrames:
    """Every frame of one study, checked against :mod:`analysis.frames`.

    With ``with_answers=False`` the answers frame is left empty (its columns kept): the
    responses are still scored from every answer, one batch at a time. With
    ``robot_lists=False`` (the statistics, which never read them) the trials' ``people`` and
    ``near_speed_samples_mps`` are None wherever the summary stored its trial figures, and the
    metrics those lists determine are the stored ones
    (:func:`app.services.trial_inputs.gather_trial_inputs`); every other column is the same.
    With ``stored_scores`` the responses are the factor scores each stored when its answers
    were written or corrected (:mod:`app.services.response_scores`) rather than scored from
    every answer now; with ``with_answers=False`` too, no answer is read at all. A
    ``trial_side`` (:func:`load_trial_side`, read earlier with the same ``robot_lists``) is
    used instead of reading it again.

    Raises
    ------
    Conflict
        If stored values cannot be analysed (e.g. a robot summary whose figures break a
        metric's rule); the message names the trial.
    """
    instruments = study_instrument_set(session, study)
    if stored_scores:
        responses = _stored_responses(session, study, instruments)
        if with_answers:
            parts = list(iter_answer_batches(session, study, instruments))
            answers = pd.concat(parts, ignore_index=True)[answer_frame_columns()]
        else:
            answers = _answer_frame(session, study, [], _factor_map(instruments), False)
        return _study_frames(
            session,
            study,
            instruments,
            answers,
            responses,
            robot_lists=robot_lists,
            trial_side=trial_side,
        )

    # Scored batch by batch, so without the answers the memory is that of the responses only.
    answer_parts, response_parts = [], []
    for batch in iter_answer_batches(session, study, instruments, with_recorded_totals=True):
        response_parts.append(responses_of(batch, instruments))
        if with_answers or not answer_parts:
            answer_parts.append(batch[answer_frame_columns()] if with_answers else batch.iloc[0:0])
    responses = pd.concat(response_parts, ignore_index=True)
    answers = pd.concat(answer_parts, ignore_index=True)[answer_frame_columns()]
    return _study_frames(
        session,
        study,
        instruments,
        answers,
        responses,
        robot_lists=robot_lists,
        trial_side=trial_side,
    )


#: The largest row id (PostgreSQL's INTEGER): every response's id is at most this.
_MAX_ID = 2**31 - 1


def _stored_responses(
    session: Session, study: Study, instruments: StudyInstruments
) -> pd.DataFrame:
    """What :func:`responses_of` makes of every answer, from the stored factor scores
    (:func:`app.services.response_scores.stored_scores`; a response without a current row is
    scored from its answers now)."""
    factors = instruments.factors
    assert study.id is not None
    scores, unscored = response_scores.stored_scores(session, study.id, factors)
    if unscored:
        scores = pd.concat(
            [scores, response_scores.score_missing(session, unscored, factors)],
            ignore_index=True,
        ).sort_values("response_id", kind="stable", ignore_index=True)
    query = _response_metadata_select(study, 0, _MAX_ID, Response.total_time_s, raw_times=True)
    names = [
        "response_id",
        "participant",
        "session_id",
        "block_index",
        "condition",
        "instrument",
        *STATUS_COLUMNS,
        "submitted_at",
        "recorded_total_time_s",
    ]
    # Core rows, column by column: the ORM's rows and from_records cost half of this read.
    rows = session.connection().execute(query.order_by(col(Response.id))).all()
    columns = list(zip(*rows, strict=True)) if rows else [() for _ in names]
    meta = pd.DataFrame(dict(zip(names, columns, strict=True)))
    meta["response_id"] = meta["response_id"].astype("int64")
    meta["recorded_total_time_s"] = meta["recorded_total_time_s"].astype(float)
    # Responses without answers have no scores, as they have no rows in the answers frame.
    frame = scores.merge(meta, on="response_id", how="inner", sort=False)
    if frame.empty:  # the scored path's own empty frame, with its column types
        empty = _answer_frame(session, study, [], _factor_map(instruments), True)
        return responses_of(empty, instruments)
    # Naive UTC text on SQLite (UTCDateTime stores it so), aware datetimes on PostgreSQL.
    frame["submitted_at"] = pd.to_datetime(
        frame["submitted_at"], utc=True, format="ISO8601"
    ).dt.as_unit("us")
    recorded = frame["recorded_total_time_s"].astype(float)
    frame["total_time_s"] = recorded.where(recorded.notna(), frame["item_time_s"])
    for column in ("response_id", "session_id", "block_index"):
        frame[column] = frame[column].astype("Int64")
    columns = [*tidy.RESPONSE_COLUMNS, *tidy.factor_columns(instruments.factors), *STATUS_COLUMNS]
    return frame[columns]


def study_frames_of_responses(
    session: Session, study: Study, instruments: StudyInstruments, responses: pd.DataFrame
) -> StudyFrames:
    """:func:`load_study_frames` with ``with_answers=False``, for ``responses`` scored elsewhere.

    ``responses`` must be what :func:`responses_of` makes of every answer of the study (the
    exports score them in their one pass over :func:`iter_answer_tables`); the answers are
    not read, and the answers frame is empty (with its columns).
    """
    answers = _answer_frame(session, study, [], _factor_map(instruments), False)
    return _study_frames(session, study, instruments, answers, responses)


@dataclass(frozen=True, eq=False)
class TrialSide:
    """What :func:`load_study_frames` reads besides the questionnaires: the visits, the
    participants, the trials with their metrics (not yet their block's factor scores), the
    robot-alone runs and the protocol's facts. An answer or its correction changes none of
    it, so the results page keeps it while only questionnaires change
    (:func:`app.services.results.trial_side_version`). Treat the frames as read-only."""

    trials: pd.DataFrame
    participants: pd.DataFrame
    robot_baselines: pd.DataFrame
    sessions: pd.DataFrame
    conditions: list[str]
    condition_kinds: dict[str, str]
    scenarios: list[str]
    protocol_sha256: str
    robot_lists: bool


def load_trial_side(session: Session, study: Study, *, robot_lists: bool = True) -> TrialSide:
    """The :class:`TrialSide` of ``study`` (``robot_lists`` as for :func:`load_study_frames`)."""
    protocol = study_protocol(study)
    conditions = study_conditions(session, study)
    participants = _participants(session, study)
    sessions = study_visits(session, study)
    inputs = gather_trial_inputs(
        session, study, conditions=conditions, sessions=sessions, robot_lists=robot_lists
    )
    return TrialSide(
        trials=trials_with_metrics(study, inputs),
        participants=participants,
        robot_baselines=inputs.robot_baselines,
        sessions=sessions,
        conditions=[c.code for c in conditions],
        condition_kinds={c.code: c.kind for c in conditions},
        scenarios=[s.code for s in protocol.scenarios],
        protocol_sha256=protocol_sha256(study),
        robot_lists=robot_lists,
    )


def _study_frames(
    session: Session,
    study: Study,
    instruments: StudyInstruments,
    answers: pd.DataFrame,
    responses: pd.DataFrame,
    *,
    robot_lists: bool = True,
    trial_side: TrialSide | None = None,
) -> StudyFrames:
    """The frames of :func:`load_study_frames` around its answers and scored responses."""
    if trial_side is None:
        trial_side = load_trial_side(session, study, robot_lists=robot_lists)
    trials = tidy.trials_with_scores(trial_side.trials, responses, factors=instruments.factors)
    participants = trial_side.participants

    synthetic = bool(participants["synthetic"].any()) if len(participants) else False
    loaded = StudyFrames(
        answers=answers,
        responses=responses,
        trials=trials,
        participants=participants,
        robot_baselines=trial_side.robot_baselines,
        sessions=trial_side.sessions,
        instruments=instruments,
        conditions=list(trial_side.conditions),
        condition_kinds=dict(trial_side.condition_kinds),
        scenarios=list(trial_side.scenarios),
        protocol_sha256=trial_side.protocol_sha256,
        synthetic=synthetic,
        reviews=_reviews(session, study),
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


def _participants(session: Session, study: Study) -> pd.DataFrame:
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
    return participants
