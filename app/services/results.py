"""What the live results page draws: the statistics as HTML tables and plotly figures.

The page and the downloadable report are built from the same pieces
(:func:`analysis.html_report.html_tables`, :func:`analysis.figures.study_figures`), so what the
experimenter watches during the study is what the analyst later exports.
"""

from __future__ import annotations

import base64
import hashlib
import json
import logging
import math
from collections.abc import Hashable
from dataclasses import asdict, dataclass
from typing import Any

import sqlalchemy as sa
from sqlmodel import Session, col, select

from app.models import (
    AnswerCorrection,
    AuditEvent,
    Participant,
    Response,
    RobotSummary,
    Study,
    StudySession,
    Trial,
)
from app.services.caches import ResultsCache, database_of, study_data_version
from app.services.frame_loader import TrialSide, load_study_frames, load_trial_side
from app.services.statistics import (
    descriptive_statistics_of_frames,
    filter_frames,
    filtered_statistics,
    study_data_quality,
)
from hcbench_wire.clock import utcnow

logger = logging.getLogger(__name__)

#: How long the live page waits for new numbers before it gets the previous ones (stale),
#: when the descriptive part cannot be given fresh at once (``exclude_flagged``).
STALE_AFTER_S = 1.0

#: Audit actions that change questionnaires only, never a trial, visit or participant: after
#: them the study's :class:`TrialSide` is still current (:func:`trial_side_version`).
QUESTIONNAIRE_ONLY_ACTIONS = (
    "response.submit",
    "answer.correct",
    "block.questionnaire_submitted",
    "tablet.answer",
    "quality_flag.review",
    "quality_flag.withdraw",
)


@dataclass(frozen=True)
class ResultFilters:
    """The results page's filters; the same as those of ``/statistics``."""

    scenario: str | None = None
    include_aborted: bool = False
    exclude_flagged: bool = False


def results_view(
    session: Session, study: Study, filters: ResultFilters, *, allow_stale: bool = False
) -> dict[str, Any]:
    """:func:`compute_results_view`, from :data:`RESULTS_CACHE` while the data are unchanged.

    The statistics of a large study take seconds (2,000 participants: about five); every
    viewer of the page, and every reload, would pay that again for the same numbers.

    With ``allow_stale`` (the live page), a change of the data does not make the caller wait
    for the whole view: the descriptive part of the new data (:func:`descriptive_view`, from
    stored numbers) comes back at once over the newest view of an older version
    (:func:`updating_view`: ``"stale": true``, ``updating`` naming what is still old) while the
    fresh view is computed in the background, and the page asks again until it is no longer
    stale. Where the descriptive part needs the answers (``exclude_flagged``) the older view
    comes back whole, after up to :data:`STALE_AFTER_S`. Without a stored view of any version,
    the view is computed now either way. Every answer has ``updating`` (empty when fresh).
    """
    key = cache_key(session, study, filters)
    if allow_stale and not RESULTS_CACHE.has(key):
        stale = RESULTS_CACHE.newest(key[:-1])
        if stale is not None:
            # The descriptive part first, before the background computation competes with it
            # for the interpreter: a few tenths of a second from the stored scores.
            fresh = (
                RESULTS_CACHE.get(
                    (*key, "descriptive"), lambda: descriptive_view(session, study, filters)
                )
                if descriptive_available(filters)
                else None
            )
            engine, study_id = session.get_bind(), study.id

            def compute_in_own_session() -> dict[str, Any]:
                with Session(engine) as own:
                    current = own.get(Study, study_id)
                    assert current is not None, "the study was deleted meanwhile"
                    return compute_results_view(own, current, filters)

            done = RESULTS_CACHE.refresh_in_background(key, compute_in_own_session)
            if fresh is not None:
                return updating_view(stale, fresh)
            # A small study is done quickly: better the new numbers a little later than the
            # old ones now and the new ones after another round trip.
            if not done.wait(STALE_AFTER_S):
                return {**stale, "stale": True, "updating": _parts_of(stale)}
    view = RESULTS_CACHE.get(key, lambda: compute_results_view(session, study, filters))
    return {**view, "stale": False, "updating": []}


def _parts_of(view: dict[str, Any]) -> list[str]:
    """The parts of a view the page draws: ``tables.<section>``, ``figures.<name>``, the
    quality counts and the caveats (what ``updating`` lists)."""
    return [
        *(f"tables.{name}" for name in view["tables"]),
        *(f"figures.{name}" for name in view["figures"]),
        "quality_counts",
        "caveats",
    ]


def descriptive_available(filters: ResultFilters) -> bool:
    """Whether :func:`descriptive_view` can give these filters' numbers: leaving out
    flagged questionnaires needs their answers (straight-lining), so not with
    ``exclude_flagged``."""
    return not filters.exclude_flagged


def descriptive_view(session: Session, study: Study, filters: ResultFilters) -> dict[str, Any]:
    """The descriptive part of :func:`compute_results_view`, from stored numbers only.

    The factor scores each response stored (:mod:`app.services.response_scores`), the
    trials with the figures each summary stored, kept while only questionnaires change
    (:func:`cached_trial_side`): no answer is read and nothing is fitted. Returns ``n``,
    ``synthetic``, ``generated_at``, ``tables`` (:data:`analysis.html_report.DESCRIPTIVE_SECTIONS`:
    the sample and Table II) and ``figures`` (``factor_means``, Fig. 3, and
    ``metric_means``), each equal to those of the full view of the same data.
    """
    from analysis.html_report import html_descriptive_tables

    loaded = load_study_frames(
        session,
        study,
        with_answers=False,
        robot_lists=False,
        stored_scores=True,
        trial_side=cached_trial_side(session, study),
    )
    frames, _ = filter_frames(
        loaded, scenario=filters.scenario, include_aborted=filters.include_aborted
    )
    descriptive = descriptive_statistics_of_frames(frames)
    return {
        "generated_at": utcnow().isoformat(),
        "synthetic": descriptive["synthetic"],
        "n": descriptive["n"],
        "tables": html_descriptive_tables(descriptive),
        "figures": descriptive_figures(descriptive),
    }


def descriptive_figures(descriptive: dict[str, Any]) -> dict[str, Any]:
    """Fig. 3 and the metric means of :func:`descriptive_view` as plain JSON, each kept per
    the Table II rows it is drawn from (:data:`FIGURE_CACHE`).

    A figure is a function of those rows and the study's conditions, factors and metrics
    only; after a new answer the robot metrics' rows are the same, and drawing that figure
    again would be work for nothing.
    """
    from analysis.figures import study_figures

    figures: dict[str, Any] = {}
    for group, name in (("factor", "factor_means"), ("metric", "metric_means")):
        rows = [row for row in descriptive["table_2"] if row.get("group") == group]
        inputs = {
            "figure": name,
            "rows": rows,
            **{k: list(descriptive[k]) for k in ("conditions", "factors", "metrics")},
        }
        key = hashlib.sha256(json.dumps(inputs, sort_keys=True, default=str).encode()).hexdigest()

        def draw(rows: list[dict[str, Any]] = rows, name: str = name) -> Any:
            drawn = study_figures({**descriptive, "table_2": rows, "table_3": []}, as_dicts=True)
            return plain_json(drawn[name]) if name in drawn else None

        figure = FIGURE_CACHE.get(key, draw)
        if figure is not None:
            figures[name] = figure
    return figures


def updating_view(stale: dict[str, Any], fresh: dict[str, Any]) -> dict[str, Any]:
    """The live page's first view after a change: the descriptive part of the current data
    (``fresh``, :func:`descriptive_view`) over the previous full view (``stale``).

    ``stale`` is true and ``updating`` names the table sections and figures still from the
    previous data (the inference: tests, models, reliability, correlations, data quality),
    until the full view is computed; ``inference_generated_at`` says when those were.
    """
    figures = {
        name: figure for name, figure in stale["figures"].items() if name not in _FRESH_FIGURES
    }
    figures.update(fresh["figures"])
    tables = {**stale["tables"], **fresh["tables"]}
    current = {f"tables.{name}" for name in fresh["tables"]}
    current |= {f"figures.{name}" for name in fresh["figures"]}
    updating = [
        part for part in _parts_of({"tables": tables, "figures": figures}) if part not in current
    ]
    return {
        **stale,
        "generated_at": fresh["generated_at"],
        "inference_generated_at": stale["generated_at"],
        "synthetic": fresh["synthetic"],
        "n": fresh["n"],
        "tables": tables,
        "figures": figures,
        "stale": True,
        "updating": updating,
    }


#: The figures :func:`descriptive_view` draws (a figure of these absent there has no data).
_FRESH_FIGURES = ("factor_means", "metric_means")


def cached_trial_side(session: Session, study: Study) -> TrialSide:
    """:func:`app.services.frame_loader.load_trial_side` (``robot_lists=False``), read again
    only when something but a questionnaire changed (:func:`trial_side_version`)."""
    database = database_of(session)
    key = (database, study.id, trial_side_version(session))
    return TRIAL_SIDE_CACHE.get(key, lambda: load_trial_side(session, study, robot_lists=False))


def trial_side_version(session: Session) -> tuple[Any, ...]:
    """:func:`data_version` without what only questionnaires change: the newest audit event
    of any other action, and the newest ids of the tables the trial side reads."""
    newest_other = (
        sa.select(AuditEvent.id)
        .where(sa.not_(col(AuditEvent.action).in_(QUESTIONNAIRE_ONLY_ACTIONS)))
        .order_by(sa.desc(AuditEvent.id))
        .limit(1)
        .scalar_subquery()
    )
    tables = (Participant, StudySession, Trial, RobotSummary)
    newest = [sa.select(sa.func.max(table.id)).scalar_subquery() for table in tables]
    return tuple(session.exec(select(newest_other, *newest)).one())


def cache_key(session: Session, study: Study, *parts: Hashable) -> tuple[Hashable, ...]:
    """Which database, which study, what was asked, and the version of that study's data
    (:func:`study_data_version`: a sign-in, or an answer in another study, changes nothing
    this study's view shows, and computes nothing again)."""
    database = database_of(session)
    return (database, study.id, *parts, study_data_version(session, study.id))


def data_version(session: Session) -> tuple[Any, ...]:
    """A fingerprint that changes whenever anything the statistics read changes.

    Every change a service makes writes an audit event in the same transaction, so the
    newest audit id moves with each of them; the newest ids of the tables the statistics
    read are added for writes that add rows in bulk (demo data, bundle imports). Each is an
    index-only ``max(id)``, so asking costs about a millisecond.
    """
    tables = (
        AuditEvent,
        Participant,
        StudySession,
        Trial,
        Response,
        AnswerCorrection,
        RobotSummary,
    )
    newest = [sa.select(sa.func.max(table.id)).scalar_subquery() for table in tables]
    return tuple(session.exec(select(*newest)).one())


def warm_results_views(engine: sa.Engine, *, studies: int) -> list[str]:
    """Compute the results view (no filters) of the ``studies`` studies changed last, so
    that the first experimenter to open one after the server started does not wait for it.

    Archived studies and studies without participants are left alone. Returns the slugs
    warmed, in the order they were; a study that fails is logged and skipped.
    """
    if studies <= 0:
        return []
    newest_event = (
        sa.select(sa.func.max(AuditEvent.id))
        .where(AuditEvent.study_id == Study.id)
        .scalar_subquery()
    )
    with Session(engine) as session:
        ids = session.exec(
            select(Study.id)
            .where(col(Study.archived_at).is_(None))
            .where(sa.exists().where(Participant.study_id == Study.id))
            .order_by(sa.desc(sa.func.coalesce(newest_event, 0)), sa.desc(Study.id))
            .limit(studies)
        ).all()
    warmed = []
    for study_id in ids:
        with Session(engine) as session:
            study = session.get(Study, study_id)
            if study is None:
                continue  # deleted meanwhile
            try:
                results_view(session, study, ResultFilters())
            except Exception:
                logger.exception("could not compute the results of study %r", study.slug)
                continue
            warmed.append(study.slug)
    return warmed


RESULTS_CACHE = ResultsCache(size=32)
#: The study's :class:`TrialSide` per version of it (:func:`cached_trial_side`); two studies'
#: worth, each the size of its trials frame.
TRIAL_SIDE_CACHE = ResultsCache(size=2)
#: :func:`descriptive_figures`' figures as JSON per SHA-256 of what they are drawn from (a
#: string key: ``newest`` keeps no entry for it); each a few kilobytes.
FIGURE_CACHE = ResultsCache(size=64)


def compute_results_view(session: Session, study: Study, filters: ResultFilters) -> dict[str, Any]:
    """The statistics of ``study`` under ``filters``, ready for the results page.

    Returns
    -------
    dict
        ``study``, ``filters``, ``generated_at`` (ISO 8601, UTC), ``synthetic``, ``n``,
        ``quality_counts``, ``caveats`` (the small-sample caveats), ``tables`` (section key
        -> HTML fragment) and ``figures`` (figure name -> plotly JSON with ``data`` and
        ``layout``; a figure without data yet is absent).
    """
    # The statistics stack (scipy, pingouin, plotly) is imported on first use, not with the
    # server: `hcbench serve` warms it up in a thread, and most processes never need it.
    from analysis.figures import study_figures
    from analysis.html_report import html_tables

    statistics, _ = filtered_statistics(
        session, study, trial_side=cached_trial_side(session, study), **asdict(filters)
    )
    figures = {
        name: plain_json(figure)
        for name, figure in study_figures(statistics, as_dicts=True).items()
    }
    return {
        "study": study.slug,
        "filters": asdict(filters),
        "generated_at": utcnow().isoformat(),
        "synthetic": statistics["synthetic"],
        "n": statistics["n"],
        "quality_counts": statistics["quality"]["counts"],
        "caveats": statistics["caveats"],
        "tables": html_tables(statistics),
        "figures": figures,
    }


def quality_flag_counts(session: Session, study: Study) -> dict[str, int]:
    """How many data-quality flags the study's data raise now, per kind (for the studies page).

    A flag stays open while its cause is in the data: a straight-lined or too fast response, an
    aborted trial, a robot trial without metrics, a value out of range, a time shorter than the
    task allows. The results page lists each one.
    """
    return RESULTS_CACHE.get(
        cache_key(session, study, "quality"), lambda: _quality_flag_counts(session, study)
    )


def _quality_flag_counts(session: Session, study: Study) -> dict[str, int]:
    frames = load_study_frames(session, study, robot_lists=False)
    return study_data_quality(study, frames)["counts"]


def plain_json(value: Any) -> Any:
    """Plotly figure data as plain JSON lists (NaN as null).

    plotly encodes numpy arrays as base64 typed arrays (``{"dtype", "bdata"}``); plain lists
    cost little at these sizes (one bar per condition) and keep the view readable for any
    client.
    """
    import numpy as np

    if isinstance(value, dict):
        if set(value) in ({"dtype", "bdata"}, {"dtype", "bdata", "shape"}):
            array = np.frombuffer(base64.b64decode(value["bdata"]), dtype=value["dtype"])
            if "shape" in value:
                shape = value["shape"]
                shape = [int(x) for x in shape.split(",")] if isinstance(shape, str) else shape
                array = array.reshape(shape)
            return plain_json(array)
        return {k: plain_json(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [plain_json(v) for v in value]
    if isinstance(value, np.ndarray):
        return [plain_json(v) for v in value.tolist()]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value
