"""Benchmarks: methods compared across studies and labs, and replications (issue 18).

A benchmark names the conditions it compares; a member study maps its condition codes onto
them. Membership is checked here, and refused with the reason when the pooled analysis could
not mean anything: the questionnaires (ids and versions) differ from the other members', a
condition has no benchmark label, the map names labels that do not exist, the study is a member
already, or the study it claims to replicate is not a member. Imported bundles are studies on
this server like any other.

The pooled comparison reads each member's ``cells`` (one row per participant x condition, the
export's frame, after the default filters of the study statistics), relabels the conditions by
the map and adds a ``study`` column, then fits
:func:`analysis.pooled.pooled_mixed_model_table` (condition fixed, study and
participant-within-study random intercepts; EMMs, Holm contrasts) and pools the per-study
paired effects of every contrast by :func:`analysis.meta.random_effects` (as
:func:`analysis.meta.meta_table`). The replication report compares, per effect, a replication
with its original by the criteria of :func:`replication_verdict`.
"""

from __future__ import annotations

import io
import itertools
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any, Literal

import numpy as np
import pandas as pd
from sqlmodel import Session, col, select

from analysis._format import json_records, json_value
from analysis.rcm import METRICS
from app.errors import Conflict, InvalidInput, NotFound
from app.instruments import load_instrument
from app.models import Study, User
from app.models.benchmark import (
    Benchmark,
    BenchmarkCreate,
    BenchmarkMemberPublic,
    BenchmarkPublic,
    BenchmarkStudy,
    BenchmarkStudyAdd,
)
from app.services.audit import record_event
from app.services.caches import ResultsCache, database_of, study_data_version
from app.services.export_datasets import cells_frame
from app.services.frame_loader import load_study_frames, protocol_sha256
from app.services.protocols import study_protocol
from app.services.studies import get_study, study_conditions
from app.services.study_filters import filter_frames

__all__ = [
    "COMPARISON_SCHEMA",
    "COMPARISON_TABLES",
    "REPLICATION_SCHEMA",
    "SIMULATION_LEFT_OUT",
    "ComparisonFormat",
    "ComparisonTable",
    "MeasureMethod",
    "add_study",
    "benchmark_comparison",
    "benchmark_public",
    "comparison_frames",
    "comparison_of_cells",
    "create_benchmark",
    "full_condition_map",
    "get_benchmark",
    "list_benchmarks",
    "member_cells",
    "pooled_cells",
    "remove_study",
    "render_comparison",
    "replication_effects",
    "replication_report",
    "replication_verdict",
]

COMPARISON_SCHEMA = "hcbench.benchmark-comparison/1"
REPLICATION_SCHEMA = "hcbench.benchmark-replication/1"
ComparisonFormat = Literal["json", "csv", "latex"]
ComparisonTable = Literal["cells", "models", "emmeans", "contrasts", "meta", "study_effects"]
COMPARISON_TABLES: tuple[str, ...] = (
    "cells",
    "models",
    "emmeans",
    "contrasts",
    "meta",
    "study_effects",
)
MeasureMethod = Literal["REML", "DL"]

#: Why a simulation member is left out of the measured comparison.
SIMULATION_LEFT_OUT = (
    "simulation study (robot runs only): its scores are predicted from robot metrics "
    "(GET /api/benchmarks/{slug}/predictions), never pooled with measured ones"
)
#: Normal quantile of the 95% intervals (the pooled EMMs and meta-analysis use it too).
_Z95 = 1.959963984540054


# --------------------------------------------------------------------------------------------
# Benchmarks and their members
# --------------------------------------------------------------------------------------------


def get_benchmark(session: Session, slug: str) -> Benchmark:
    benchmark = session.exec(select(Benchmark).where(Benchmark.slug == slug)).first()
    if benchmark is None:
        raise NotFound(f"No benchmark with slug {slug!r}; GET /api/benchmarks lists them.")
    return benchmark


def list_benchmarks(session: Session) -> list[Benchmark]:
    """Benchmarks oldest first."""
    query = select(Benchmark).order_by(col(Benchmark.created_at), col(Benchmark.id))
    return list(session.exec(query))


def create_benchmark(
    session: Session, *, benchmark_create: BenchmarkCreate, actor: User | None
) -> Benchmark:
    """A new benchmark without members; its conditions are unique codes."""
    if session.exec(select(Benchmark).where(Benchmark.slug == benchmark_create.slug)).first():
        raise Conflict(f"A benchmark with slug {benchmark_create.slug!r} exists; choose another.")
    conditions = list(benchmark_create.conditions)
    repeated = sorted({c for c in conditions if conditions.count(c) > 1})
    if repeated:
        raise InvalidInput(f"Benchmark conditions must be unique; repeated: {repeated}.")
    benchmark = Benchmark(
        slug=benchmark_create.slug,
        name=benchmark_create.name,
        description=benchmark_create.description,
        conditions=conditions,
        created_by_id=actor.id if actor else None,
    )
    session.add(benchmark)
    session.flush()
    record_event(
        session,
        actor=actor,
        action="benchmark.create",
        entity_type="benchmark",
        entity_id=benchmark.id,
        after={"slug": benchmark.slug, "conditions": conditions},
    )
    session.commit()
    return benchmark


@dataclass(frozen=True)
class _Member:
    row: BenchmarkStudy
    study: Study


def _members(session: Session, benchmark: Benchmark) -> list[_Member]:
    """The members in the order they were added."""
    rows = session.exec(
        select(BenchmarkStudy, Study)
        .join(Study, col(Study.id) == col(BenchmarkStudy.study_id))
        .where(BenchmarkStudy.benchmark_id == benchmark.id)
        .order_by(col(BenchmarkStudy.added_at), col(BenchmarkStudy.id))
    ).all()
    return [_Member(row, study) for row, study in rows]


def study_instruments(study: Study) -> list[str]:
    """The protocol's questionnaires as ``id/version`` keys, a version left open resolved."""
    return sorted(
        {load_instrument(use.id, use.version).key for use in study_protocol(study).instruments}
    )


def full_condition_map(
    study_slug: str,
    codes: Sequence[str],
    condition_map: Mapping[str, str | None],
    benchmark_conditions: Sequence[str],
) -> dict[str, str | None]:
    """Every condition code of a study -> its benchmark label (None: left out), or why not.

    A code the map does not name keeps its own name, which must then be one of the
    benchmark's labels; the map may name only the study's codes and the benchmark's labels;
    no two codes may become one label, and at least two labels must remain.

    Raises
    ------
    InvalidInput
        With what is wrong and how to fix the map.

    Examples
    --------
    >>> full_condition_map("lab-b", ["SOC", "MB", "X"], {"SOC": "SNL", "X": None}, ["SNL", "MB"])
    {'SOC': 'SNL', 'MB': 'MB', 'X': None}
    """
    labels = list(benchmark_conditions)
    unknown_codes = [c for c in condition_map if c not in codes]
    if unknown_codes:
        raise InvalidInput(
            f"condition_map names {unknown_codes}, which study {study_slug!r} does not have; "
            f"its conditions are {list(codes)}."
        )
    unknown_labels = sorted({v for v in condition_map.values() if v is not None} - set(labels))
    if unknown_labels:
        raise InvalidInput(
            f"condition_map maps onto {unknown_labels}, which are not conditions of the "
            f"benchmark; its conditions are {labels}."
        )
    full = {code: condition_map.get(code, code) for code in codes}
    unmapped = [code for code, label in full.items() if label is not None and label not in labels]
    if unmapped:
        raise InvalidInput(
            f"Condition {unmapped} of study {study_slug!r} is not one of the benchmark's "
            f"conditions {labels}: map it in condition_map (e.g. "
            f'{{"{unmapped[0]}": "{labels[0]}"}}), or map it to null to leave it out.'
        )
    by_label: dict[str, list[str]] = {}
    for code, label in full.items():
        if label is not None:
            by_label.setdefault(label, []).append(code)
    merged = {label: cs for label, cs in by_label.items() if len(cs) > 1}
    if merged:
        label, cs = next(iter(merged.items()))
        raise InvalidInput(
            f"Conditions {cs} of study {study_slug!r} would all become {label!r}: a benchmark "
            "condition is one method; map the others to other labels or to null."
        )
    if len(by_label) < 2:
        raise InvalidInput(
            f"Study {study_slug!r} would bring {len(by_label)} of the benchmark's conditions "
            f"{labels}; a member needs at least 2 to compare."
        )
    return full


def add_study(
    session: Session,
    *,
    benchmark: Benchmark,
    member_add: BenchmarkStudyAdd,
    actor: User | None,
) -> BenchmarkStudy:
    """Add a study to a benchmark, after every compatibility check (see the module).

    Raises
    ------
    NotFound
        No such study.
    Conflict
        The study is a member already, its questionnaires differ from the members', a
        condition's kind (robot or human) differs from the members' for the same label, or
        ``replication_of`` is not a member.
    InvalidInput
        The condition map (:func:`full_condition_map`), or a study replicating itself.
    """
    study = get_study(session, member_add.study)
    members = _members(session, benchmark)
    if any(m.study.id == study.id for m in members):
        raise Conflict(
            f"Study {study.slug!r} is a member of benchmark {benchmark.slug!r} already; to "
            f"change its condition map, remove it (DELETE /api/benchmarks/{benchmark.slug}/"
            f"studies/{study.slug}) and add it again."
        )
    instruments = study_instruments(study)
    if members:
        reference = members[0].study
        expected = study_instruments(reference)
        if instruments != expected:
            raise Conflict(
                f"Study {study.slug!r} uses the questionnaires {instruments}, the members of "
                f"benchmark {benchmark.slug!r} use {expected} (as its first member "
                f"{reference.slug!r}): their factor scores cannot be pooled. Add studies that "
                "use the same questionnaire versions, or create a benchmark for these."
            )
    conditions = study_conditions(session, study)
    full = full_condition_map(
        study.slug, [c.code for c in conditions], member_add.condition_map, benchmark.conditions
    )
    kinds = _label_kinds(session, members)
    for condition in conditions:
        label = full[condition.code]
        known = kinds.get(label or "")
        if label is not None and known is not None and known[0] != condition.kind:
            raise Conflict(
                f"Condition {condition.code!r} of study {study.slug!r} is a {condition.kind} "
                f"condition, but benchmark label {label!r} is a {known[0]} condition in "
                f"study {known[1]!r}: map it to another label or to null."
            )
    original: Study | None = None
    if member_add.replication_of is not None:
        if member_add.replication_of == study.slug:
            raise InvalidInput(f"Study {study.slug!r} cannot be a replication of itself.")
        if study.kind == "simulation":
            raise InvalidInput(
                f"Study {study.slug!r} is a simulation study (robot runs only): it has no "
                "measured effects to replicate anything with."
            )
        original = next(
            (m.study for m in members if m.study.slug == member_add.replication_of), None
        )
        if original is not None and original.kind == "simulation":
            raise InvalidInput(
                f"Study {original.slug!r} is a simulation study: it has no measured effects "
                "to replicate."
            )
        if original is None:
            raise Conflict(
                f"replication_of {member_add.replication_of!r} is not a member of benchmark "
                f"{benchmark.slug!r} (members: {[m.study.slug for m in members]}); add the "
                "original study first."
            )
    row = BenchmarkStudy(
        benchmark_id=benchmark.id,
        study_id=study.id,
        condition_map=full,
        replication_of_study_id=original.id if original else None,
    )
    session.add(row)
    session.flush()
    record_event(
        session,
        actor=actor,
        action="benchmark.add_study",
        entity_type="benchmark",
        entity_id=benchmark.id,
        study_id=study.id,
        after={
            "benchmark": benchmark.slug,
            "study": study.slug,
            "condition_map": full,
            "replication_of": original.slug if original else None,
            "protocol_sha256": protocol_sha256(study),
        },
    )
    session.commit()
    return row


def _label_kinds(session: Session, members: Iterable[_Member]) -> dict[str, tuple[str, str]]:
    """Benchmark label -> (kind of the condition behind it, the first member that has it)."""
    kinds: dict[str, tuple[str, str]] = {}
    for member in members:
        for condition in study_conditions(session, member.study):
            label = member.row.condition_map.get(condition.code)
            if label is not None and label not in kinds:
                kinds[label] = (condition.kind, member.study.slug)
    return kinds


def remove_study(
    session: Session, *, benchmark: Benchmark, study_slug: str, actor: User | None
) -> None:
    """Take a study out of a benchmark (refused while a member replicates it)."""
    members = _members(session, benchmark)
    member = next((m for m in members if m.study.slug == study_slug), None)
    if member is None:
        raise NotFound(
            f"Study {study_slug!r} is not a member of benchmark {benchmark.slug!r}; its "
            f"members are {[m.study.slug for m in members]}."
        )
    replications = [
        m.study.slug for m in members if m.row.replication_of_study_id == member.study.id
    ]
    if replications:
        raise Conflict(
            f"Members {replications} are declared replications of {study_slug!r}; remove them "
            "first."
        )
    session.delete(member.row)
    record_event(
        session,
        actor=actor,
        action="benchmark.remove_study",
        entity_type="benchmark",
        entity_id=benchmark.id,
        study_id=member.study.id,
        before={
            "benchmark": benchmark.slug,
            "study": study_slug,
            "condition_map": member.row.condition_map,
        },
    )
    session.commit()


def benchmark_public(session: Session, benchmark: Benchmark) -> BenchmarkPublic:
    members = _members(session, benchmark)
    slug_of = {m.study.id: m.study.slug for m in members}
    creator = session.get(User, benchmark.created_by_id) if benchmark.created_by_id else None
    return BenchmarkPublic(
        slug=benchmark.slug,
        name=benchmark.name,
        description=benchmark.description,
        conditions=list(benchmark.conditions),
        instruments=study_instruments(members[0].study) if members else [],
        created_at=benchmark.created_at,
        created_by=creator.username if creator else None,
        members=[
            BenchmarkMemberPublic(
                study=m.study.slug,
                name=m.study.name,
                protocol_sha256=protocol_sha256(m.study),
                instruments=study_instruments(m.study),
                conditions=[c.code for c in study_conditions(session, m.study)],
                condition_map=dict(m.row.condition_map),
                replication_of=slug_of.get(m.row.replication_of_study_id or -1),
                added_at=m.row.added_at,
            )
            for m in members
        ],
    )


# --------------------------------------------------------------------------------------------
# Pooled cells
# --------------------------------------------------------------------------------------------


#: Each member's cells per version of that member's data (:func:`member_cells`): after a change
#: to one study the benchmark re-reads that member only. 50 members x a few scenarios; a
#: member's frame is one row per participant and condition.
MEMBER_CELLS_CACHE = ResultsCache(size=256)
#: Whole comparison documents per filters and versions of every member's data.
COMPARISON_CACHE = ResultsCache(size=16)


def member_cells(
    session: Session,
    study: Study,
    condition_map: Mapping[str, str | None],
    *,
    scenario: str | None = None,
) -> pd.DataFrame:
    """A member's ``cells`` (the export's frame, default filters), relabelled, with ``study``.

    ``condition`` becomes the benchmark label and ``study_condition`` keeps the study's own
    code; conditions mapped to None are left out. Kept in :data:`MEMBER_CELLS_CACHE` while
    the study's data are unchanged (:func:`study_data_version`); the frame returned is shared,
    so callers copy before changing it.
    """
    key = (
        database_of(session),
        study.id,
        tuple(sorted(condition_map.items())),
        scenario,
        study_data_version(session, study.id),
    )
    return MEMBER_CELLS_CACHE.get(
        key, lambda: _read_member_cells(session, study, condition_map, scenario)
    )


def _read_member_cells(
    session: Session,
    study: Study,
    condition_map: Mapping[str, str | None],
    scenario: str | None,
) -> pd.DataFrame:
    # Stored factor scores (app.services.response_scores): no answer is read, and a response
    # without a current stored row is scored from its answers as before.
    loaded = load_study_frames(
        session, study, with_answers=False, robot_lists=False, stored_scores=True
    )
    frames, _ = filter_frames(loaded, scenario=scenario)
    cells = cells_frame(frames)
    cells.insert(0, "study", study.slug)
    cells.insert(3, "study_condition", cells["condition"])
    # A code the protocol does not list (seen only in the data) keeps its name: no benchmark
    # label has it, so the pooled tables leave it out.
    cells["condition"] = cells["condition"].map(lambda code: condition_map.get(code, code))
    return cells[cells["condition"].notna()].reset_index(drop=True)


def _selected(members: list[_Member], studies: Sequence[str] | None) -> list[_Member]:
    if not studies:
        return members
    slugs = [m.study.slug for m in members]
    unknown = [s for s in studies if s not in slugs]
    if unknown:
        raise InvalidInput(f"studies {unknown} are not members of the benchmark; members: {slugs}.")
    return [m for m in members if m.study.slug in studies]


def pooled_cells(
    session: Session,
    benchmark: Benchmark,
    *,
    scenario: str | None = None,
    studies: Sequence[str] | None = None,
) -> tuple[pd.DataFrame, list[dict[str, Any]], list[dict[str, str]]]:
    """The members' cells stacked, the members described, and those left out (with why).

    A member without the ``scenario`` is left out; no member with it is an error.
    """
    members = _selected(_members(session, benchmark), studies)
    parts, described, left_out = [], [], []
    slug_of = {m.study.id: m.study.slug for m in _members(session, benchmark)}
    for member in members:
        study = member.study
        if study.kind == "simulation":
            # Robot runs only: predicted scores (app.services.dependence_models), never pooled
            # with measured ones.
            left_out.append({"study": study.slug, "reason": SIMULATION_LEFT_OUT})
            continue
        scenarios = [s.code for s in study_protocol(study).scenarios]
        if scenario is not None and scenario not in scenarios:
            left_out.append(
                {"study": study.slug, "reason": f"no scenario {scenario!r} (it has {scenarios})"}
            )
            continue
        cells = member_cells(session, study, member.row.condition_map, scenario=scenario)
        parts.append(cells)
        described.append(
            {
                "study": study.slug,
                "name": study.name,
                "protocol_sha256": protocol_sha256(study),
                "instruments": study_instruments(study),
                "condition_map": dict(member.row.condition_map),
                "replication_of": slug_of.get(member.row.replication_of_study_id or -1),
                "participants": int(cells["participant"].nunique()),
                "cells": len(cells),
            }
        )
    if scenario is not None and members and not parts:
        raise InvalidInput(
            f"No member study of benchmark {benchmark.slug!r} has scenario {scenario!r}."
        )
    cells = pd.concat(parts, ignore_index=True) if parts else pd.DataFrame(columns=["study"])
    return cells, described, left_out


def _measures(cells: pd.DataFrame) -> list[str]:
    """The RoSAS factors (0..1, as Table II) then the robot metrics present in ``cells``."""
    factors = [c for c in cells.columns if c.endswith("_norm")]
    return [*factors, *(m for m in METRICS if m in cells.columns)]


# --------------------------------------------------------------------------------------------
# The pooled comparison
# --------------------------------------------------------------------------------------------


def comparison_of_cells(
    cells: pd.DataFrame,
    *,
    conditions: Sequence[str],
    measures: Sequence[str],
    method: MeasureMethod = "REML",
) -> dict[str, Any]:
    """The pooled comparison of stacked cells: JSON-ready tables and the leaderboard.

    ``cells`` has ``study``, ``participant``, ``condition`` (benchmark labels) and the
    ``measures``. Returns ``models``, ``emmeans``, ``contrasts`` (one
    :func:`analysis.pooled.pooled_mixed_model_table` per measure; a measure the model cannot
    fit is named in ``notes``), ``meta`` (the rows of :func:`analysis.meta.meta_table`, plus
    the studies left out of a contrast because their differences have no spread),
    ``study_effects`` (the per-study paired effects behind each contrast, for forest plots)
    and ``leaderboard`` (per measure, the conditions by EMM, highest first, with the studies
    and participants behind each).
    """
    from analysis.meta import paired_contrasts, random_effects
    from analysis.pooled import pooled_mixed_model_table

    models, emmeans, contrasts, meta, effects = [], [], [], [], []
    notes: list[str] = []
    levels = [c for c in conditions if len(cells) and (cells["condition"] == c).any()]
    keys = ["study", "participant", "condition"]
    for measure in measures:
        # One measure's rows with a value: the same numbers, a fraction of the pivoting.
        rows = cells.loc[cells[measure].notna(), [*keys, measure]]
        try:
            fit = pooled_mixed_model_table(rows, [measure], conditions=levels)
        except (ValueError, np.linalg.LinAlgError) as exc:
            notes.append(f"{measure}: the pooled mixed model could not be fitted ({exc}).")
        else:
            models += json_records(fit.models)
            emmeans += _with_counts(json_records(fit.emmeans), rows)
            contrasts += json_records(fit.contrasts)
        by_pair = paired_contrasts(
            rows, value=measure, pairs=list(itertools.combinations(levels, 2))
        )
        for (a, b), per_study in by_pair.items():
            no_spread = per_study[~(per_study["variance"] > 0)]
            per_study = per_study[per_study["variance"] > 0]
            effects += [{"measure": measure, "a": a, "b": b, **r} for r in json_records(per_study)]
            if len(per_study) < 2:
                continue
            pooled = asdict(
                random_effects(per_study["effect"], per_study["variance"], method=method)
            )
            weights = pooled.pop("weights")
            for row, weight in zip(effects[-len(per_study) :], weights, strict=True):
                row["weight"] = weight
            meta.append(
                {
                    "measure": measure,
                    "a": a,
                    "b": b,
                    "studies": len(per_study),
                    "participants": int(per_study["n"].sum()),
                    **_json_values(pooled),
                    "left_out_studies": [str(s) for s in no_spread["study"]],
                }
            )
    return {
        "conditions": levels,
        "measures": list(measures),
        "models": models,
        "emmeans": emmeans,
        "contrasts": contrasts,
        "meta": meta,
        "study_effects": effects,
        "leaderboard": _leaderboard(emmeans),
        "notes": notes,
    }


def _with_counts(emmeans: list[dict[str, Any]], rows: pd.DataFrame) -> list[dict[str, Any]]:
    """Each EMM of one measure with the studies and participants that have a value there."""
    by_condition = rows.groupby("condition", sort=False)
    studies = by_condition["study"].nunique()
    participants = (
        rows.drop_duplicates(["study", "participant", "condition"])
        .groupby("condition", sort=False)["study"]
        .size()
    )
    return [
        {
            **row,
            "studies": int(studies.get(row["condition"], 0)),
            "participants": int(participants.get(row["condition"], 0)),
        }
        for row in emmeans
    ]


def _leaderboard(emmeans: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per measure, its conditions by EMM (highest first, rank 1): no direction is implied."""
    board: dict[str, list[dict[str, Any]]] = {}
    for row in emmeans:
        board.setdefault(row["measure"], []).append(row)
    out = []
    for measure, rows in board.items():
        ranked = sorted(rows, key=lambda r: -math.inf if r["estimate"] is None else -r["estimate"])
        out.append(
            {
                "measure": measure,
                "methods": [
                    {
                        "rank": i + 1,
                        **{k: r[k] for k in ("condition", "estimate", "se", "ci_low", "ci_high")},
                        "studies": r["studies"],
                        "participants": r["participants"],
                    }
                    for i, r in enumerate(ranked)
                ],
            }
        )
    return out


def benchmark_comparison(
    session: Session,
    benchmark: Benchmark,
    *,
    scenario: str | None = None,
    studies: Sequence[str] | None = None,
    measures: Sequence[str] | None = None,
    method: MeasureMethod = "REML",
) -> tuple[dict[str, Any], pd.DataFrame]:
    """The pooled comparison document (``COMPARISON_SCHEMA``) and the pooled cells behind it.

    ``measures`` (default: every RoSAS factor on the 0..1 scale, then every robot metric)
    limits the models to those named. Kept in :data:`COMPARISON_CACHE` while neither the
    benchmark's members nor any member's data change; both are shared, not to be changed.
    """
    members = tuple(
        (
            m.study.id,
            m.study.kind,
            tuple(sorted(m.row.condition_map.items())),
            m.row.replication_of_study_id,
            study_data_version(session, m.study.id),
        )
        for m in _members(session, benchmark)
    )
    key = (
        database_of(session),
        benchmark.id,
        benchmark.name,
        tuple(benchmark.conditions),
        members,
        scenario,
        tuple(studies) if studies else None,
        tuple(measures) if measures else None,
        method,
    )
    return COMPARISON_CACHE.get(
        key,
        lambda: _compute_comparison(
            session, benchmark, scenario=scenario, studies=studies, measures=measures, method=method
        ),
    )


def _compute_comparison(
    session: Session,
    benchmark: Benchmark,
    *,
    scenario: str | None,
    studies: Sequence[str] | None,
    measures: Sequence[str] | None,
    method: MeasureMethod,
) -> tuple[dict[str, Any], pd.DataFrame]:
    cells, members, left_out = pooled_cells(session, benchmark, scenario=scenario, studies=studies)
    chosen = list(measures) if measures else None
    measures = _measures(cells)
    if chosen and len(cells):
        unknown = [m for m in chosen if m not in measures]
        if unknown:
            raise InvalidInput(f"No measure {unknown} in the pooled cells; measures: {measures}.")
        measures = [m for m in measures if m in chosen]
    document: dict[str, Any] = {
        "schema": COMPARISON_SCHEMA,
        "benchmark": benchmark.slug,
        "name": benchmark.name,
        "filters": {
            "scenario": scenario,
            "studies": list(studies) if studies else None,
            "measures": chosen,
        },
        "method": method,
        "members": members,
        "left_out": left_out,
        "synthetic": bool(len(cells)) and _any_synthetic(session, members),
    }
    if cells["study"].nunique() < 2:
        document |= {
            "conditions": [],
            "measures": measures,
            **{name: [] for name in (*COMPARISON_TABLES[1:], "leaderboard")},
            "notes": ["A pooled comparison needs at least 2 member studies with data."],
        }
        return document, cells
    document |= comparison_of_cells(
        cells, conditions=benchmark.conditions, measures=measures, method=method
    )
    return document, cells


def _any_synthetic(session: Session, members: list[dict[str, Any]]) -> bool:
    from app.models import Participant

    slugs = [m["study"] for m in members]
    query = (
        select(Participant.id)
        .join(Study, col(Study.id) == col(Participant.study_id))
        .where(col(Study.slug).in_(slugs), col(Participant.synthetic).is_(True))
        .limit(1)
    )
    return session.exec(query).first() is not None


def comparison_frames(document: Mapping[str, Any], cells: pd.DataFrame) -> dict[str, pd.DataFrame]:
    """The document's tables as tidy frames (the CSV downloads), the pooled cells first."""
    frames = {"cells": cells.reset_index(drop=True)}
    for name in COMPARISON_TABLES[1:]:
        rows = [
            {k: (";".join(v) if isinstance(v, list) else v) for k, v in row.items()}
            for row in document.get(name, [])
        ]
        frames[name] = pd.DataFrame(rows)
    return frames


def render_comparison(
    document: Mapping[str, Any],
    cells: pd.DataFrame,
    fmt: Literal["csv", "latex"],
    *,
    table: str = "cells",
) -> str:
    """One table of the comparison as CSV, or its LaTeX tables (``json``: the document)."""
    if fmt == "latex":
        from analysis.latex import benchmark_to_latex

        return benchmark_to_latex(document)
    frames = comparison_frames(document, cells)
    if table not in frames:
        raise InvalidInput(f"No table {table!r}; tables: {list(frames)}.")
    buffer = io.StringIO()
    frames[table].to_csv(buffer, index=False, lineterminator="\n")
    return buffer.getvalue()


# --------------------------------------------------------------------------------------------
# Replications
# --------------------------------------------------------------------------------------------


def replication_verdict(
    original_estimate: float,
    original_se: float,
    replication_estimate: float,
    replication_se: float,
    replication_ci: tuple[float, float],
) -> dict[str, Any]:
    """The replication criteria of one effect and the verdict they give.

    * ``same_sign``: original and replication estimates have the same (non-zero) sign;
    * ``ci_excludes_zero``: the replication's 95% CI excludes 0;
    * ``original_in_pi``: the original estimate lies in the 95% prediction interval
      ``replication +- z_0.975 * sqrt(se_original^2 + se_replication^2)``: where the original
      study's estimate should fall, given the replication's, if both estimate the same effect
      with their sampling errors (Patil, Peng & Leek 2016, *Perspect. Psychol. Sci.* 11(4),
      with the roles of the two studies exchanged; the test |o - r| <= z sqrt(se_o^2 + se_r^2)
      is symmetric).

    ``verdict`` is ``"replicated"`` when all three hold, ``"inconsistent"`` when the original
    lies outside the prediction interval (the two studies disagree beyond sampling error),
    and ``"inconclusive"`` otherwise (compatible, but the replication does not show the
    effect with the same sign).

    Examples
    --------
    >>> v = replication_verdict(0.5, 0.1, 0.4, 0.1, (0.2, 0.6))
    >>> v["verdict"], round(v["pi_low"], 4), round(v["pi_high"], 4)
    ('replicated', 0.1228, 0.6772)
    """
    half = _Z95 * math.sqrt(original_se**2 + replication_se**2)
    pi_low, pi_high = replication_estimate - half, replication_estimate + half
    same_sign = bool(np.sign(original_estimate) == np.sign(replication_estimate) != 0)
    excludes_zero = bool(replication_ci[0] > 0 or replication_ci[1] < 0)
    inside = bool(pi_low <= original_estimate <= pi_high)
    if same_sign and excludes_zero and inside:
        verdict = "replicated"
    elif not inside:
        verdict = "inconsistent"
    else:
        verdict = "inconclusive"
    return {
        "pi_low": pi_low,
        "pi_high": pi_high,
        "same_sign": same_sign,
        "ci_excludes_zero": excludes_zero,
        "original_in_pi": inside,
        "verdict": verdict,
    }


def replication_effects(
    original: pd.DataFrame,
    replication: pd.DataFrame,
    *,
    conditions: Sequence[str],
    measures: Sequence[str],
) -> list[dict[str, Any]]:
    """Per measure and contrast ``a - b``: both studies' paired effects and the verdict.

    ``original`` and ``replication`` are one study's cells each (benchmark labels). The
    effects are :func:`analysis.meta.paired_contrast_effects` (mean within-participant
    difference, its se, the study's 95% t interval); a contrast either study cannot estimate
    (fewer than 2 complete pairs, or no spread) is left out.
    """
    from analysis.meta import paired_contrast_effects

    rows = []
    for measure in measures:
        for a, b in itertools.combinations(conditions, 2):
            o = paired_contrast_effects(original, value=measure, a=a, b=b)
            r = paired_contrast_effects(replication, value=measure, a=a, b=b)
            if len(o) != 1 or len(r) != 1:
                continue
            o_row, r_row = o.iloc[0], r.iloc[0]
            if not (o_row["se"] > 0 and r_row["se"] > 0):
                continue
            rows.append(
                {
                    "measure": measure,
                    "a": a,
                    "b": b,
                    "original": _effect(o_row),
                    "replication": _effect(r_row),
                    **replication_verdict(
                        float(o_row["effect"]),
                        float(o_row["se"]),
                        float(r_row["effect"]),
                        float(r_row["se"]),
                        (float(r_row["ci_low"]), float(r_row["ci_high"])),
                    ),
                }
            )
    return rows


def _effect(row: pd.Series) -> dict[str, Any]:
    return {
        "study": str(row["study"]),
        "n": int(row["n"]),
        "estimate": float(row["effect"]),
        "se": float(row["se"]),
        "ci_low": float(row["ci_low"]),
        "ci_high": float(row["ci_high"]),
    }


def replication_report(
    session: Session, benchmark: Benchmark, *, scenario: str | None = None
) -> dict[str, Any]:
    """Every declared replication of the benchmark against its original (``REPLICATION_SCHEMA``)."""
    members = _members(session, benchmark)
    pairs = [
        (m, next(o for o in members if o.study.id == m.row.replication_of_study_id))
        for m in members
        if m.row.replication_of_study_id is not None
    ]
    replications = []
    for replication, original in pairs:
        cells = {
            member.study.slug: member_cells(
                session, member.study, member.row.condition_map, scenario=scenario
            )
            for member in (original, replication)
        }
        measures = _measures(cells[original.study.slug])
        effects = replication_effects(
            cells[original.study.slug],
            cells[replication.study.slug],
            conditions=benchmark.conditions,
            measures=measures,
        )
        verdicts = [e["verdict"] for e in effects]
        replications.append(
            {
                "original": original.study.slug,
                "replication": replication.study.slug,
                "protocol_sha256": {
                    original.study.slug: protocol_sha256(original.study),
                    replication.study.slug: protocol_sha256(replication.study),
                },
                "effects": effects,
                "summary": {
                    v: verdicts.count(v) for v in ("replicated", "inconclusive", "inconsistent")
                },
            }
        )
    return {
        "schema": REPLICATION_SCHEMA,
        "benchmark": benchmark.slug,
        "filters": {"scenario": scenario},
        "criteria": {
            "same_sign": "original and replication estimates have the same sign",
            "ci_excludes_zero": "the replication's 95% CI (t, paired) excludes 0",
            "original_in_pi": "the original estimate lies in replication +- 1.96 * "
            "sqrt(se_original^2 + se_replication^2)",
            "verdict": "replicated: all three; inconsistent: original outside the prediction "
            "interval; inconclusive: otherwise",
        },
        "replications": replications,
    }


# --------------------------------------------------------------------------------------------
# JSON safety
# --------------------------------------------------------------------------------------------


def _json_values(row: Mapping[str, Any]) -> dict[str, Any]:
    return {str(k): json_value(v) for k, v in row.items()}
