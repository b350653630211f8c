"""A response's factor scores, stored when its answers are written or corrected.

The results page's first view after a change used to score every answer of the study again
(18,000 responses at 2,000 participants). What a response's answers alone determine (its
factor means, raw and normalised, how many answer rows it has and the sum of their item
times) is stored in ``response_scores`` by every writer of answers, and the loader reads it
(:func:`stored_responses`):

* the tablet's and the paper form's submit (:func:`store`: computed from the submitted
  values, one INSERT in the submit's transaction, no SELECT);
* an answer correction (:func:`rescore`: that response again, from its current values);
* bundle imports, demo and synthetic data (:func:`rescore` of what they wrote);
* migration 0011 for the rows written before (:func:`score_rows`).

Withdrawals, aborted visits and a reviewer's exclusion change no score: they are filters,
applied on every read (:mod:`app.services.study_filters`). Each row records the newest
correction it includes (``corrections_through``): a row that is missing or older than its
answers' corrections is never read; that response is scored from its answers instead, with
the same arithmetic (:func:`analysis.scoring.one_response_scores`, which the tests check
against :func:`analysis.frames.responses_from_answers`).
"""

from __future__ import annotations

import functools
import json
from collections.abc import Iterable, Iterator, Sequence
from typing import Any, Protocol

import pandas as pd
import sqlalchemy as sa
from sqlmodel import Session, col

from analysis import frames as tidy
from analysis.scoring import one_response_scores
from app.instruments import (
    Instrument,
    InstrumentError,
    UnknownInstrumentError,
    item_factor_map,
    load_instrument,
    reverse_keyed_items,
)
from app.models import Answer, AnswerCorrection, Response, ResponseScore

__all__ = [
    "rescore",
    "score_missing",
    "score_rows",
    "scores_frame",
    "store",
    "stored_scores",
]

_TABLE = ResponseScore.__table__  # type: ignore[attr-defined]
#: Responses scored per round trip by :func:`rescore` and :func:`score_rows`.
_BATCH_RESPONSES = 1_000


class SubmittedAnswer(Protocol):
    item: str
    value: int
    time_ms: int | None


@functools.cache
def _scoring_of(key: str) -> tuple[dict[str, str], float, float, tuple[str, ...]]:
    """Item -> factor, scale bounds and reverse items of a shipped instrument, once per key."""
    instrument_id, _, version = key.partition("/")
    return _scoring(load_instrument(instrument_id, version or None))


def _scoring(instrument: Instrument) -> tuple[dict[str, str], float, float, tuple[str, ...]]:
    scale = instrument.scale
    return item_factor_map(instrument), scale.min, scale.max, tuple(reverse_keyed_items(instrument))


def _row(
    response_id: int,
    scoring: tuple[dict[str, str], float, float, tuple[str, ...]],
    values: dict[str, Any],
    item_times_ms: Sequence[int | None],
    corrections_through: int,
) -> dict[str, Any]:
    item_factors, low, high, reverse = scoring
    known_times = [t for t in item_times_ms if t is not None]
    return {
        "response_id": response_id,
        "n_items": len(item_times_ms),
        # As analysis.frames: the sum of the item times, unknown if any item's is.
        "item_time_s": sum(known_times) / 1000.0
        if item_times_ms and len(known_times) == len(item_times_ms)
        else None,
        "scores": one_response_scores(values, item_factors, low, high, reverse_items=reverse),
        "corrections_through": corrections_through,
    }


def store(
    session: Session,
    response: Response,
    instrument: Instrument,
    answers: Sequence[SubmittedAnswer],
) -> None:
    """Store the scores of a response just submitted with ``answers`` (no correction yet).

    One INSERT in the caller's transaction, nothing read: the tablet's submit calls it right
    before its commit.
    """
    assert response.id is not None, "store the response first"
    row = _row(
        response.id,
        _scoring_of(instrument.key),
        {a.item: a.value for a in answers},
        [a.time_ms for a in answers],
        0,
    )
    session.connection().execute(_TABLE.insert(), row)


def rescore(session: Session, response_ids: Iterable[int]) -> int:
    """Score these responses again from their stored answers and current corrections, and
    replace their rows (after a correction, a bulk import); returns how many were stored."""
    ids = sorted(set(response_ids))
    connection = session.connection()
    stored = 0
    for start in range(0, len(ids), _BATCH_RESPONSES):
        batch = ids[start : start + _BATCH_RESPONSES]
        rows = list(score_rows(connection, col(Response.id).in_(batch)))
        connection.execute(_TABLE.delete().where(_TABLE.c.response_id.in_(batch)))
        if rows:
            connection.execute(_TABLE.insert(), rows)
        stored += len(rows)
    return stored


def score_rows(connection: sa.Connection, where: Any) -> Iterator[dict[str, Any]]:
    """The ``response_scores`` rows of the responses ``where`` selects, from their answers
    with the latest correction of each (the loader's rule: the highest correction id wins).

    Core only (migration 0011 calls it too). A response without answers, or of an instrument
    this server does not ship, gets no row (the loader then reads its answers, as before).
    """
    latest_ids = sa.select(sa.func.max(AnswerCorrection.id)).group_by(AnswerCorrection.answer_id)
    latest = (
        sa.select(AnswerCorrection.id, AnswerCorrection.answer_id, AnswerCorrection.new_value)
        .where(col(AnswerCorrection.id).in_(latest_ids))
        .subquery("latest_correction")
    )
    query = (
        sa.select(
            Response.id,
            Response.instrument,
            Answer.item,
            Answer.value,
            Answer.item_time_ms,
            latest.c.new_value,
            latest.c.id,
        )
        .join(Answer, col(Answer.response_id) == Response.id)
        .outerjoin(latest, latest.c.answer_id == Answer.id)
        .where(where)
        .order_by(col(Response.id), col(Answer.id))
    )
    current: int | None = None
    key = ""
    values: dict[str, Any] = {}
    times: list[int | None] = []
    through = 0

    def finished() -> dict[str, Any] | None:
        try:
            scoring = _scoring_of(key)
        except (InstrumentError, UnknownInstrumentError):
            return None
        assert current is not None
        return _row(current, scoring, values, times, through)

    for rid, instrument, item, value, time_ms, new_value, correction_id in connection.execute(
        query
    ):
        if rid != current:
            if current is not None and (row := finished()) is not None:
                yield row
            current, key, values, times, through = rid, instrument, {}, [], 0
        values[item] = value if new_value is None else new_value
        times.append(time_ms)
        if correction_id is not None:
            through = max(through, correction_id)
    if current is not None and (row := finished()) is not None:
        yield row


def stored_scores(
    session: Session, study_id: int, factors: Sequence[str]
) -> tuple[pd.DataFrame, list[int]]:
    """The study's stored rows that are current, and the ids of responses without one.

    Returns
    -------
    scores : pandas.DataFrame
        ``response_id``, ``n_items``, ``item_time_s`` and :func:`analysis.frames.factor_columns`
        of ``factors``, in order of response id.
    unscored : list of int
        Responses with no row, or a row older than a correction of their answers: score them
        from their answers (:func:`score_rows`).
    """
    connection = session.connection()
    corrected = dict(
        connection.execute(
            sa.select(Answer.response_id, sa.func.max(AnswerCorrection.id))
            .join(Answer, col(Answer.id) == AnswerCorrection.answer_id)
            .join(Response, col(Response.id) == Answer.response_id)
            .where(Response.study_id == study_id)
            .group_by(Answer.response_id)
        ).all()
    )
    rows = connection.execute(
        sa.select(
            Response.id,
            _TABLE.c.n_items,
            _TABLE.c.item_time_s,
            # As text, decoded below in one call: json.loads per row cost half of this.
            sa.cast(_TABLE.c.scores, sa.Text),
            _TABLE.c.corrections_through,
        )
        .outerjoin(_TABLE, _TABLE.c.response_id == Response.id)
        .where(Response.study_id == study_id)
        .order_by(col(Response.id))
    ).all()
    columns = tidy.factor_columns(factors)
    current: list[tuple[Any, ...]] = []
    unscored: list[int] = []
    for row in rows:
        rid, n_items, _, _, through = row
        if n_items is None or corrected.get(rid, 0) != through:
            unscored.append(rid)
        else:
            current.append(row)
    decoded = json.loads("[" + ",".join(row[3] for row in current) + "]")
    kept = [
        (rid, n_items, item_time_s, *(scores.get(c) for c in columns))
        for (rid, n_items, item_time_s, _, _), scores in zip(current, decoded, strict=True)
    ]
    return scores_frame(kept, columns), unscored


def scores_frame(rows: Sequence[Sequence[Any]], columns: Sequence[str]) -> pd.DataFrame:
    """Rows ``(response_id, n_items, item_time_s, *columns)`` as the frame of
    :func:`stored_scores` (floats, NaN for None)."""
    names = ["response_id", "n_items", "item_time_s", *columns]
    data = list(zip(*rows, strict=True)) if rows else [() for _ in names]
    frame = pd.DataFrame(
        {
            name: pd.array(values, dtype="int64")
            if name in ("response_id", "n_items")
            else pd.to_numeric(pd.Series(values, dtype=object), errors="coerce").astype(float)
            for name, values in zip(names, data, strict=True)
        }
    )
    return frame


def score_missing(
    session: Session, response_ids: Sequence[int], factors: Sequence[str]
) -> pd.DataFrame:
    """:func:`stored_scores`' frame for ``response_ids``, scored now from their answers."""
    columns = tidy.factor_columns(factors)
    rows: list[tuple[Any, ...]] = []
    connection = session.connection()
    for start in range(0, len(response_ids), _BATCH_RESPONSES):
        batch = list(response_ids[start : start + _BATCH_RESPONSES])
        for row in score_rows(connection, col(Response.id).in_(batch)):
            scores = row["scores"]
            rows.append(
                (
                    row["response_id"],
                    row["n_items"],
                    row["item_time_s"],
                    *(scores.get(c) for c in columns),
                )
            )
    return scores_frame(rows, columns)
