"""Dependence models of a benchmark (robot metrics -> RoSAS factors) and predicted scores."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query
from fastapi.responses import Response

from app.deps import BenchmarkDep, ExperimenterUser, RowId, SessionDep, StudyDep, ViewerUser
from app.errors import ERROR_RESPONSES
from app.models.benchmark import DependenceModelFit, DependenceModelPublic
from app.models.session import SimulationRunsCreate, SimulationRunsPlanned
from app.models.types import MAX_ROW_ID
from app.services import dependence_models as dependence_service
from app.services.simulation_runs import plan_simulation_runs

router = APIRouter(tags=["benchmarks"], responses=ERROR_RESPONSES)


@router.post(
    "/api/benchmarks/{slug}/dependence-models",
    status_code=201,
    summary="Fit and store one dependence model per factor (422 with the reason if it cannot)",
)
def fit_models(
    db: SessionDep, user: ExperimenterUser, benchmark: BenchmarkDep, body: DependenceModelFit
) -> list[DependenceModelPublic]:
    rows = dependence_service.fit_dependence_models(db, benchmark=benchmark, fit=body, actor=user)
    return [dependence_service.model_public(db, row) for row in rows]


@router.get(
    "/api/benchmarks/{slug}/dependence-models", summary="The benchmark's models, newest first"
)
def list_models(
    db: SessionDep, _user: ViewerUser, benchmark: BenchmarkDep
) -> list[DependenceModelPublic]:
    return [
        dependence_service.model_public(db, row)
        for row in dependence_service.list_dependence_models(db, benchmark)
    ]


@router.get(
    "/api/benchmarks/{slug}/predictions",
    summary="Predicted factor scores of the simulation members (labelled, never measured)",
)
def predictions(
    db: SessionDep,
    _user: ViewerUser,
    benchmark: BenchmarkDep,
    model: Annotated[
        int | None,
        Query(ge=1, le=MAX_ROW_ID, description="a model id (default: the newest model per factor)"),
    ] = None,
) -> dict[str, Any]:
    return dependence_service.benchmark_predictions(db, benchmark, model_id=model)


@router.get(
    "/api/dependence-models/{model_id}",
    summary="A model's artefact (JSON, as stored: its training data SHA-256 inside)",
    response_class=Response,
    responses={200: {"content": {"application/json": {}}}},
)
def artefact(db: SessionDep, _user: ViewerUser, model_id: RowId) -> Response:
    row = dependence_service.get_dependence_model(db, model_id)
    name = f"dependence-{row.measure}-{row.name}-v{row.version}.json"
    return Response(
        row.artefact,
        media_type="application/json",
        headers={"Content-Disposition": f'attachment; filename="{name}"'},
    )


@router.post(
    "/api/studies/{slug}/simulation-runs",
    status_code=201,
    summary="Plan robot runs of a simulation study (start, summary, stop as any robot trial)",
)
def plan_runs(
    db: SessionDep, user: ExperimenterUser, study: StudyDep, body: SimulationRunsCreate
) -> SimulationRunsPlanned:
    trials = plan_simulation_runs(
        db,
        study=study,
        condition_code=body.condition,
        scenario=body.scenario,
        count=body.count,
        actor=user,
    )
    return SimulationRunsPlanned(
        trial_ids=[t.id for t in trials if t.id is not None],
        robot_id=trials[0].robot_id if trials else None,
    )
