"""A study's statistics from the database: the loaded frames, the documented filters, the report.

The filters (docs/statistics.md, "Statistics of a live study": ``include_aborted``,
``scenario``, ``exclude_flagged``) and the data-quality flags live in
:mod:`app.services.study_filters`, which the exports share without this module's statistics
libraries; :func:`filter_frames`, :func:`task_minimum_times` and :data:`MIN_SECONDS_PER_ITEM`
are importable from here too.

Every result says which filters were applied and what they removed (``filters``).
"""

from __future__ import annotations

import copy
import inspect
from typing import Any, Literal

import pandas as pd
from pydantic import BaseModel, ConfigDict, Field
from sqlmodel import Session

from app.models import Study
from app.models.protocol import Protocol
from app.services.caches import ResultsCache, database_of, study_data_version
from app.services.frame_loader import StudyFrames, TrialSide, load_study_frames
from app.services.protocols import study_protocol
from app.services.study_filters import (
    MIN_SECONDS_PER_ITEM,
    filter_frames,
    human_conditions,
    task_minimum_times,
)

__all__ = [
    "MIN_SECONDS_PER_ITEM",
    "StatisticsFormat",
    "StudyFilters",
    "descriptive_statistics_of_frames",
    "filter_frames",
    "render_statistics",
    "filtered_statistics",
    "statistics_of_frames",
    "study_data_quality",
    "study_statistics_for",
    "task_minimum_times",
]

StatisticsFormat = Literal["json", "html", "latex"]


class StudyFilters(BaseModel):
    """The documented filters, as every route that reads a study's data takes them.

    ``GET /statistics`` and ``GET /metrics`` take the same query parameters with the same
    defaults, so that the same query string gives the same trials to both.
    """

    model_config = ConfigDict(frozen=True)

    scenario: str | None = Field(
        default=None, description="only the condition trials of this scenario"
    )
    include_aborted: bool = Field(
        default=False, description="keep aborted visits and withdrawn participants"
    )
    exclude_flagged: bool = Field(
        default=False, description="leave out straight-lined and too-fast questionnaires"
    )
    include_excluded: bool = Field(
        default=False,
        description="keep the questionnaires a reviewer excluded from the analysis "
        "(GET /api/studies/{slug}/quality-flags lists them with their reasons)",
    )


def study_data_quality(
    study: Study, frames: StudyFrames, answers: pd.DataFrame | None = None
) -> dict[str, Any]:
    """The statistics' data-quality part (flags and counts) for a study's frames.

    ``answers`` replaces ``frames.answers`` where a caller has read only those the checks
    need (the quality-flags export keeps only straight-lined responses' answers).
    """
    from analysis.statistics import data_quality  # with scipy and pingouin: on first use

    return data_quality(
        frames.answers if answers is None else answers,
        frames.responses,
        frames.trials,
        human_conditions(frames),
        MIN_SECONDS_PER_ITEM,
        minimum_times=task_minimum_times(study_protocol(study)),
        robot_baselines=frames.robot_baselines,
    )


def statistics_of_frames(
    frames: StudyFrames,
    *,
    filters: dict[str, Any] | None = None,
    protocol: Protocol | None = None,
) -> dict[str, Any]:
    """:func:`analysis.statistics.study_statistics` of loaded frames, plus the study's facts.

    With the study's ``protocol``, times shorter than its task allows are flagged.
    """
    from analysis.statistics import study_statistics  # with scipy and pingouin: on first use

    result = study_statistics(
        frames.answers,
        frames.responses,
        frames.trials,
        frames.participants,
        instrument_factors=frames.instrument_factors,
        condition_order=_condition_order(frames),
        synthetic=frames.synthetic,
        min_seconds_per_item=MIN_SECONDS_PER_ITEM,
        minimum_times=task_minimum_times(protocol) if protocol is not None else None,
        robot_baselines=frames.robot_baselines,
    )
    result["protocol_sha256"] = frames.protocol_sha256
    result["filters"] = filters or {
        "scenario": None,
        "include_aborted": True,
        "exclude_flagged": False,
        "removed": {},
    }
    return result


def descriptive_statistics_of_frames(frames: StudyFrames) -> dict[str, Any]:
    """:func:`analysis.statistics.descriptive_statistics` of (filtered) frames: the keys of
    :func:`statistics_of_frames` that need neither the answers nor a model fit."""
    from analysis.statistics import descriptive_statistics

    return descriptive_statistics(
        frames.responses,
        frames.trials,
        frames.participants,
        factors=frames.factors,
        condition_order=_condition_order(frames),
        synthetic=frames.synthetic,
    )


def _condition_order(frames: StudyFrames) -> list[str]:
    """The protocol's conditions, then any other condition found in the data."""
    seen = pd.concat([frames.responses["condition"], frames.trials["condition"]]).dropna()
    return list(dict.fromkeys([*frames.conditions, *(str(c) for c in pd.unique(seen))]))


def study_statistics_for(
    session: Session,
    study: Study,
    *,
    scenario: str | None = None,
    include_aborted: bool = False,
    exclude_flagged: bool = False,
    include_excluded: bool = False,
) -> dict[str, Any]:
    """Every statistic of the study (analysis.statistics), after the filters above.

    Returns the dict of :func:`analysis.statistics.study_statistics` plus ``study`` (slug),
    ``protocol_sha256`` and ``filters`` (the filters and what they removed).
    """
    result, _ = filtered_statistics(
        session,
        study,
        scenario=scenario,
        include_aborted=include_aborted,
        exclude_flagged=exclude_flagged,
        include_excluded=include_excluded,
    )
    return result


#: Each study's statistics per filters and version of its data: the results page, the JSON,
#: the LaTeX tables, the HTML report and the bundle's statistics.json of the same data are
#: computed once (the data page alone asked for them six times). Four entries: each holds
#: the filtered frames too, a few MB at 2,000 participants.
STATISTICS_CACHE = ResultsCache(size=4)


def filtered_statistics(
    session: Session,
    study: Study,
    *,
    from_raw_rows: bool = False,
    trial_side: TrialSide | None = None,
    **filters: Any,
) -> tuple[dict[str, Any], StudyFrames]:
    """The statistics of the filtered frames, and those frames (the report draws their trials).

    The one home of a study's statistics document: the API, the report, the CLI and the bundle's
    ``statistics.json`` all come from here, so they cannot differ. The metrics a robot summary
    alone determines are those it stored when it was written; ``from_raw_rows`` recomputes
    them from its people and speed samples instead (the full recomputation, on demand). The
    same holds for the factor scores each response stored when its answers were written or
    corrected (:mod:`app.services.response_scores`): ``from_raw_rows`` scores every answer
    again. A ``trial_side`` read earlier (``robot_lists=False``) is used as it is.

    Kept in :data:`STATISTICS_CACHE` until the study's data change
    (:func:`app.services.caches.study_data_version`); ``from_raw_rows`` always computes. The
    document is the caller's own (a copy); the frames are shared and must not be changed.
    """
    if from_raw_rows:
        return _filtered_statistics(session, study, from_raw_rows=True, **filters)
    # The same filters however they are spelled (a default given or left out): one key.
    chosen = inspect.signature(filter_frames).bind_partial(None, **filters)
    chosen.apply_defaults()
    key = (
        database_of(session),
        study.id,
        tuple(sorted((k, v) for k, v in chosen.arguments.items() if k != "frames")),
        study_data_version(session, study.id),
    )
    statistics, frames = STATISTICS_CACHE.get(
        key, lambda: _filtered_statistics(session, study, trial_side=trial_side, **filters)
    )
    return copy.deepcopy(statistics), frames


def _filtered_statistics(
    session: Session,
    study: Study,
    *,
    from_raw_rows: bool = False,
    trial_side: TrialSide | None = None,
    **filters: Any,
) -> tuple[dict[str, Any], StudyFrames]:
    # The statistics never read the trials' people and speed-sample lists otherwise: decoding
    # them was a third of the first view after a change (docs/benchmarks.md, Results page).
    loaded = load_study_frames(
        session,
        study,
        robot_lists=from_raw_rows,
        stored_scores=not from_raw_rows,
        trial_side=None if from_raw_rows else trial_side,
    )
    frames, account = filter_frames(loaded, **filters)
    # Where the reviewers' reasons for what they excluded are, with every flag's review.
    account["removed"]["excluded_by_review"]["reviews"] = f"/api/studies/{study.slug}/quality-flags"
    statistics = statistics_of_frames(frames, filters=account, protocol=study_protocol(study))
    return {"study": study.slug, **statistics}, frames


def render_statistics(
    statistics: dict[str, Any], fmt: StatisticsFormat, *, title: str, trials: pd.DataFrame | None
) -> str:
    """The statistics as LaTeX tables or the self-contained HTML report (``json``: not here)."""
    from analysis.html_report import to_html  # plotly and the statistics: on first use
    from analysis.latex import to_latex

    if fmt == "latex":
        return to_latex(statistics)
    if fmt == "html":
        return to_html(
            statistics,
            title=title,
            protocol_sha256=statistics.get("protocol_sha256"),
            trials=trials,
        )
    raise ValueError(f"render_statistics renders html or latex, not {fmt!r}")


def study_report(
    session: Session,
    study: Study,
    fmt: StatisticsFormat,
    *,
    scenario: str | None = None,
    include_aborted: bool = False,
    exclude_flagged: bool = False,
    include_excluded: bool = False,
) -> str:
    """The study's statistics as LaTeX (Tables I-III) or the HTML report with its figures."""
    result, frames = filtered_statistics(
        session,
        study,
        scenario=scenario,
        include_aborted=include_aborted,
        exclude_flagged=exclude_flagged,
        include_excluded=include_excluded,
    )
    return render_statistics(result, fmt, title=study.name, trials=frames.trials)
