"""Dependence models of a benchmark, simulation runs and the scores predicted for them (issue 18).

A dependence model is :func:`analysis.dependence.fit_dependence` of one RoSAS factor (on the
0..1 scale, e.g. ``warmth_norm``) on robot metrics, fitted on the block-level cells of the
benchmark's *measured* members (:func:`app.services.benchmarks.pooled_cells`: one row per
participant x condition, the export's ``cells``, default filters, benchmark labels; simulation
members are left out there). Each fit is stored as a versioned artefact
(:class:`app.models.benchmark.DependenceModelRow`): the version counts up per benchmark,
measure and name, and the artefact is the model's JSON with the training data's SHA-256.

A simulation study (``Study.kind == "simulation"``) has robot runs only: condition trials
without a visit, each with its assigned robot summary (what robot-sim, a simulator over Zenoh
or a ROS bag sends), and robot-alone runs for T^r and D^r. Their metrics come from
:func:`analysis.rcm.trial_metrics` as for any trial; R_extra_h needs a participant's task
times and is missing, so the default models leave it out. The predictions average each
condition's runs (the block-level unit the models were fitted on) and give
:meth:`analysis.dependence.DependenceModel.predict` with its 95% interval for a method's mean
in a new study; they are always labelled, and never mixed with measured figures.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import pandas as pd
import sqlalchemy as sa
from sqlmodel import Session, col, select

from analysis.rcm import METRICS, trial_metrics
from app.errors import InvalidInput, NotFound
from app.models import RobotSummary, Study, SummaryStatus, Trial, TrialKind, TrialStatus, User
from app.models.benchmark import (
    Benchmark,
    BenchmarkStudy,
    DependenceModelFit,
    DependenceModelPublic,
    DependenceModelRow,
)
from app.services.audit import record_event
from app.services.benchmarks import pooled_cells
from app.services.studies import study_conditions
from app.services.trial_inputs import gather_trial_inputs

if TYPE_CHECKING:  # scipy and scikit-learn load when a model is fitted or read, not at start
    from analysis.dependence import DependenceModel

__all__ = [
    "DEFAULT_METRICS",
    "PREDICTIONS_SCHEMA",
    "benchmark_predictions",
    "dependence_model_of",
    "fit_dependence_models",
    "get_dependence_model",
    "list_dependence_models",
    "model_label",
    "model_public",
    "simulation_runs",
    "training_cells",
]

PREDICTIONS_SCHEMA = "hcbench.benchmark-predictions/1"
#: The metrics a simulation run has: every metric but R_extra_h (a participant's task times).
DEFAULT_METRICS: tuple[str, ...] = tuple(m for m in METRICS if m != "R_extra_h")
_SCHEME_SHORT = {"leave_one_study_out": "LOSO", "leave_one_participant_out": "LOPO"}


# --------------------------------------------------------------------------------------------
# Fitting and storing
# --------------------------------------------------------------------------------------------


def training_cells(session: Session, benchmark: Benchmark) -> pd.DataFrame:
    """The block-level cells the models are fitted on: the measured members' pooled cells."""
    cells, _, _ = pooled_cells(session, benchmark)
    return cells


def _factors(cells: pd.DataFrame) -> list[str]:
    return [c for c in cells.columns if c.endswith("_norm")]


def _skill_summary(model: DependenceModel) -> dict[str, Any]:
    """Per model and scheme, R^2 and RMSE (None where undefined)."""

    def number(value: Any) -> float | None:
        return float(value) if value is not None and math.isfinite(float(value)) else None

    return {
        name: {
            scheme: {"r2": number(s["r2"]), "rmse": number(s["rmse"]), "n": int(s["n"])}
            for scheme, s in schemes.items()
        }
        for name, schemes in model.skill.items()
    }


def fit_dependence_models(
    session: Session,
    *,
    benchmark: Benchmark,
    fit: DependenceModelFit,
    actor: User | None,
) -> list[DependenceModelRow]:
    """Fit and store one model per measure; all or nothing.

    Raises
    ------
    InvalidInput
        With the reason, when the data cannot give a model: no measured member with data,
        a measure or metric the cells lack, too few participants, a metric without spread,
        or skill that cannot be written (e.g. no variance in the held-out data).
    """
    cells = training_cells(session, benchmark)
    factors = _factors(cells)
    if not len(cells) or not factors:
        raise InvalidInput(
            f"Benchmark {benchmark.slug!r} has no measured member study with factor scores; "
            "a dependence model is fitted on measured studies (simulation studies are not)."
        )
    measures = list(fit.measures) if fit.measures else factors
    unknown = [m for m in measures if m not in factors]
    if unknown:
        raise InvalidInput(f"No measure {unknown} in the benchmark's cells; measures: {factors}.")
    metrics = list(fit.metrics) if fit.metrics else list(DEFAULT_METRICS)
    unknown = [m for m in metrics if m not in METRICS]
    if unknown:
        raise InvalidInput(f"No robot metric {unknown}; metrics: {list(METRICS)}.")
    from analysis.dependence import fit_dependence

    rows = []
    for measure in measures:
        try:
            model = fit_dependence(cells, measure, metrics, cross_validation=fit.cross_validation)
            artefact = model.to_json()
        except (ValueError, ArithmeticError) as exc:
            raise InvalidInput(f"{measure}: no dependence model can be fitted ({exc}).") from None
        latest = session.exec(
            select(sa.func.max(DependenceModelRow.version)).where(
                DependenceModelRow.benchmark_id == benchmark.id,
                DependenceModelRow.measure == measure,
                DependenceModelRow.name == fit.name,
            )
        ).one()
        row = DependenceModelRow(
            benchmark_id=benchmark.id,
            name=fit.name,
            version=(latest or 0) + 1,
            measure=measure,
            created_by_id=actor.id if actor else None,
            artefact=artefact,
            training_sha256=model.training["data_sha256"],
            skill=_skill_summary(model),
        )
        session.add(row)
        session.flush()
        rows.append(row)
    record_event(
        session,
        actor=actor,
        action="benchmark.fit_dependence",
        entity_type="benchmark",
        entity_id=benchmark.id,
        after={
            "benchmark": benchmark.slug,
            "models": [
                {"id": r.id, "measure": r.measure, "name": r.name, "version": r.version}
                for r in rows
            ],
            "metrics": metrics,
        },
    )
    session.commit()
    return rows


def list_dependence_models(session: Session, benchmark: Benchmark) -> list[DependenceModelRow]:
    """The benchmark's models, newest first."""
    query = (
        select(DependenceModelRow)
        .where(DependenceModelRow.benchmark_id == benchmark.id)
        .order_by(col(DependenceModelRow.created_at).desc(), col(DependenceModelRow.id).desc())
    )
    return list(session.exec(query))


def get_dependence_model(session: Session, model_id: int) -> DependenceModelRow:
    row = session.get(DependenceModelRow, model_id)
    if row is None:
        raise NotFound(
            f"No dependence model {model_id}; GET /api/benchmarks/{{slug}}/dependence-models "
            "lists a benchmark's."
        )
    return row


def dependence_model_of(row: DependenceModelRow) -> DependenceModel:
    """The stored artefact as a model again."""
    from analysis.dependence import DependenceModel

    return DependenceModel.from_json(row.artefact)


def _skill_scheme(skill: dict[str, Any]) -> str:
    mixed = skill.get("mixed", {})
    return "leave_one_study_out" if "leave_one_study_out" in mixed else "leave_one_participant_out"


def _r2_text(row: DependenceModelRow) -> str:
    r2 = row.skill.get("mixed", {}).get(_skill_scheme(row.skill), {}).get("r2")
    return "n/a" if r2 is None else f"{r2:.2f}"


def model_label(row: DependenceModelRow) -> str:
    """``predicted from robot metrics (model <name> v<version>, skill R^2 <x> LOSO)``."""
    scheme = _SCHEME_SHORT[_skill_scheme(row.skill)]
    return (
        f"predicted from robot metrics (model {row.name} v{row.version}, "
        f"skill R^2 {_r2_text(row)} {scheme})"
    )


def model_public(session: Session, row: DependenceModelRow) -> DependenceModelPublic:
    benchmark = session.get(Benchmark, row.benchmark_id)
    creator = session.get(User, row.created_by_id) if row.created_by_id else None
    return DependenceModelPublic(
        id=row.id or 0,
        benchmark=benchmark.slug if benchmark else "",
        name=row.name,
        version=row.version,
        measure=row.measure,
        created_at=row.created_at,
        created_by=creator.username if creator else None,
        training_sha256=row.training_sha256,
        skill=row.skill,
        label=model_label(row),
    )


# --------------------------------------------------------------------------------------------
# Simulation runs and predictions
# --------------------------------------------------------------------------------------------


def simulation_runs(session: Session, study: Study) -> pd.DataFrame:
    """One row per completed run of a simulation study with its summary: the metrics.

    Columns ``trial_id``, ``condition`` (the study's code), ``scenario`` and
    :data:`analysis.rcm.METRICS` (R_extra_h missing: no participant).
    """
    conditions = {c.id: c for c in study_conditions(session, study)}
    rows = session.exec(
        select(Trial, RobotSummary)
        .join(RobotSummary, col(RobotSummary.trial_id) == col(Trial.id))
        .where(
            Trial.study_id == study.id,
            Trial.kind == TrialKind.condition,
            col(Trial.session_id).is_(None),
            Trial.status == TrialStatus.completed,
            RobotSummary.status == SummaryStatus.assigned,
        )
        .order_by(col(Trial.position), col(Trial.id))
    ).all()
    records = [
        {
            "trial_id": trial.id,
            "condition": conditions[trial.condition_id].code,
            "scenario": trial.scenario,
            "condition_kind": conditions[trial.condition_id].kind,
            "human_time_s": None,
            "human_baseline_time_s": None,
            "robot_duration_s": summary.duration_s,
            "robot_path_length_m": summary.path_length_m,
            "collisions": summary.collisions,
            "v_max_mps": summary.v_max_mps,
            "people": summary.people,
            "near_speed_samples_mps": summary.near_speed_samples_mps,
        }
        for trial, summary in rows
        if trial.condition_id in conditions
    ]
    columns = ["trial_id", "condition", "scenario", *METRICS]
    if not records:
        return pd.DataFrame(columns=columns)
    baselines = gather_trial_inputs(session, study).robot_baselines
    return trial_metrics(pd.DataFrame.from_records(records), baselines)[columns]


def _newest_per_measure(session: Session, benchmark: Benchmark) -> list[DependenceModelRow]:
    newest: dict[str, DependenceModelRow] = {}
    for row in list_dependence_models(session, benchmark):
        newest.setdefault(row.measure, row)
    return sorted(newest.values(), key=lambda r: r.measure)


def _simulation_members(
    session: Session, benchmark: Benchmark
) -> list[tuple[BenchmarkStudy, Study]]:
    query = (
        select(BenchmarkStudy, Study)
        .join(Study, col(Study.id) == col(BenchmarkStudy.study_id))
        .where(BenchmarkStudy.benchmark_id == benchmark.id, Study.kind == "simulation")
        .order_by(col(BenchmarkStudy.added_at), col(BenchmarkStudy.id))
    )
    return [(member, study) for member, study in session.exec(query).all()]


def _label(models: Sequence[DependenceModelRow]) -> str:
    if len(models) == 1:
        return model_label(models[0])
    names = sorted({f"{m.name}" for m in models})
    skills = ", ".join(
        f"{m.measure} v{m.version} R^2 {_r2_text(m)} {_SCHEME_SHORT[_skill_scheme(m.skill)]}"
        for m in models
    )
    return f"predicted from robot metrics (model {', '.join(names)}: {skills})"


def benchmark_predictions(
    session: Session, benchmark: Benchmark, *, model_id: int | None = None
) -> dict[str, Any]:
    """Predicted scores of every simulation member's conditions (``PREDICTIONS_SCHEMA``).

    ``model_id`` names one model of the benchmark; by default the newest model of each
    measure is used. ``model`` is that model (None when several or none are used; ``models``
    lists them all), ``rows`` one per simulation study, condition (benchmark label) and
    measure: the prediction for the mean of the condition's runs with its 95% interval
    (``interval="mean"``), the number of runs, and the model's id.
    """
    if model_id is not None:
        row = get_dependence_model(session, model_id)
        if row.benchmark_id != benchmark.id:
            raise NotFound(f"Dependence model {model_id} is not a model of {benchmark.slug!r}.")
        models = [row]
    else:
        models = _newest_per_measure(session, benchmark)
    publics = [model_public(session, m).model_dump(mode="json") for m in models]
    document: dict[str, Any] = {
        "schema": PREDICTIONS_SCHEMA,
        "benchmark": benchmark.slug,
        "label": _label(models) if models else "predicted from robot metrics (no model yet)",
        "model": publics[0] if len(publics) == 1 else None,
        "models": publics,
        "interval": "95% prediction interval of a method's mean score in a new study",
        "rows": [],
    }
    if not models:
        return document
    fitted = [(m, dependence_model_of(m)) for m in models]
    for member, study in _simulation_members(session, benchmark):
        runs = simulation_runs(session, study)
        label_of = dict(member.condition_map)
        runs["condition"] = [label_of.get(c, c) for c in runs["condition"]]
        runs = runs[runs["condition"].notna()]
        for condition in [c for c in benchmark.conditions if (runs["condition"] == c).any()]:
            mine = runs[runs["condition"] == condition]
            for row, model in fitted:
                usable = mine.dropna(subset=model.metrics)
                if not len(usable):
                    continue
                # The block-level unit of the training data: the condition's runs averaged.
                means = usable[model.metrics].astype(float).mean().to_frame().T
                predicted = model.predict(means, interval="mean").iloc[0]
                document["rows"].append(
                    {
                        "study": study.slug,
                        "condition": condition,
                        "measure": row.measure,
                        "predicted": float(predicted["predicted"]),
                        "pi_low": float(predicted["pi_low"]),
                        "pi_high": float(predicted["pi_high"]),
                        "runs": len(usable),
                        "model_id": row.id,
                    }
                )
    return document
