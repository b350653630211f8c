"""Benchmarks: studies compared across labs, their pooled comparison and replication report."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, Query, Request
from fastapi.responses import JSONResponse, PlainTextResponse, Response, StreamingResponse
from starlette.concurrency import run_in_threadpool

from app.deps import (
    BenchmarkDep,
    EngineDep,
    ExperimenterUser,
    SessionDep,
    UploadSlotDep,
    ViewerUser,
)
from app.errors import ERROR_RESPONSES, ErrorResponse
from app.models.benchmark import BenchmarkCreate, BenchmarkPublic, BenchmarkStudyAdd
from app.models.types import Slug
from app.services import (
    benchmark_bundles as benchmark_bundle_service,
    benchmarks as benchmark_service,
    bundles as bundle_service,
)
from app.uploads import uploaded_bundle

router = APIRouter(prefix="/api/benchmarks", tags=["benchmarks"], responses=ERROR_RESPONSES)

ScenarioQuery = Annotated[
    str | None, Query(description="only the condition trials of this scenario", max_length=64)
]


def _listed(text: str | None) -> list[str] | None:
    return [part.strip() for part in text.split(",") if part.strip()] or None if text else None


@router.get("", summary="List benchmarks with their member studies")
def list_benchmarks(db: SessionDep, _user: ViewerUser) -> list[BenchmarkPublic]:
    return [
        benchmark_service.benchmark_public(db, b) for b in benchmark_service.list_benchmarks(db)
    ]


@router.post("", status_code=201, summary="Create a benchmark: the conditions it compares")
def create_benchmark(
    db: SessionDep, user: ExperimenterUser, body: BenchmarkCreate
) -> BenchmarkPublic:
    benchmark = benchmark_service.create_benchmark(db, benchmark_create=body, actor=user)
    return benchmark_service.benchmark_public(db, benchmark)


@router.get("/{slug}", summary="One benchmark: members, protocol hashes, condition maps")
def get_benchmark(db: SessionDep, _user: ViewerUser, benchmark: BenchmarkDep) -> BenchmarkPublic:
    return benchmark_service.benchmark_public(db, benchmark)


@router.post(
    "/{slug}/studies",
    status_code=201,
    summary="Add a study (refused, with the reason, when it cannot be pooled with the members)",
)
def add_study(
    db: SessionDep, user: ExperimenterUser, benchmark: BenchmarkDep, body: BenchmarkStudyAdd
) -> BenchmarkPublic:
    benchmark_service.add_study(db, benchmark=benchmark, member_add=body, actor=user)
    return benchmark_service.benchmark_public(db, benchmark)


@router.delete("/{slug}/studies/{study_slug}", summary="Take a study out of the benchmark")
def remove_study(
    db: SessionDep, user: ExperimenterUser, benchmark: BenchmarkDep, study_slug: Slug
) -> BenchmarkPublic:
    benchmark_service.remove_study(db, benchmark=benchmark, study_slug=study_slug, actor=user)
    return benchmark_service.benchmark_public(db, benchmark)


@router.get(
    "/{slug}/comparison",
    summary="Pooled comparison: mixed models, EMMs, Holm contrasts, meta-analyses (JSON/CSV/LaTeX)",
    response_model=None,
    responses={
        200: {
            "description": "the document (?format=json), one table (csv) or the tables (latex)",
            "content": {"application/json": {}, "text/csv": {}, "application/x-latex": {}},
        }
    },
)
def comparison(
    db: SessionDep,
    _user: ViewerUser,
    benchmark: BenchmarkDep,
    scenario: ScenarioQuery = None,
    studies: Annotated[
        str | None,
        Query(description="comma-separated member slugs (default: every member)", max_length=4000),
    ] = None,
    measures: Annotated[
        str | None,
        Query(
            description="comma-separated measures, e.g. warmth_norm,R_dist (default: every "
            "RoSAS factor and robot metric)",
            max_length=4000,
        ),
    ] = None,
    method: Annotated[
        benchmark_service.MeasureMethod, Query(description="tau^2 estimator of the meta-analyses")
    ] = "REML",
    format: Literal["json", "csv", "latex"] = "json",
    table: Annotated[
        benchmark_service.ComparisonTable,
        Query(description="the table of format=csv (cells: the pooled cells)"),
    ] = "cells",
) -> dict[str, Any] | Response:
    document, cells = benchmark_service.benchmark_comparison(
        db,
        benchmark,
        scenario=scenario,
        studies=_listed(studies),
        measures=_listed(measures),
        method=method,
    )
    if format == "json":
        # JSON-ready already (json_records): FastAPI's jsonable_encoder walk of its thousands of
        # rows would cost more than the json.dumps JSONResponse does (0.22 s at 50 x 20).
        return JSONResponse(document)
    text = benchmark_service.render_comparison(document, cells, format, table=table)
    if format == "csv":
        return PlainTextResponse(
            text,
            media_type="text/csv; charset=utf-8",
            headers={"Content-Disposition": f'attachment; filename="{benchmark.slug}-{table}.csv"'},
        )
    return PlainTextResponse(text, media_type="application/x-latex; charset=utf-8")


@router.get(
    "/{slug}/replication",
    summary="Replication report: each declared replication against its original, per effect",
)
def replication(
    db: SessionDep, _user: ViewerUser, benchmark: BenchmarkDep, scenario: ScenarioQuery = None
) -> dict[str, Any]:
    return benchmark_service.replication_report(db, benchmark, scenario=scenario)


@router.get(
    "/{slug}/bundle.zip",
    summary="The benchmark bundle: benchmark.json, comparison.json, each member's study bundle",
    response_class=StreamingResponse,
)
def export_benchmark_bundle(
    engine: EngineDep, _user: ViewerUser, benchmark: BenchmarkDep
) -> StreamingResponse:
    file = benchmark_bundle_service.build_benchmark_bundle(engine, benchmark)
    return StreamingResponse(
        bundle_service.iter_file(file),
        media_type="application/zip",
        headers={"Content-Disposition": f'attachment; filename="{benchmark.slug}-benchmark.zip"'},
    )


@router.post(
    "/import",
    status_code=201,
    summary="Create a benchmark and its member studies from a benchmark bundle",
    responses={
        429: {
            "model": ErrorResponse,
            "description": "HCBENCH_MAX_CONCURRENT_UPLOADS imports are being read: wait "
            "Retry-After seconds",
        }
    },
)
async def import_benchmark_bundle(
    request: Request,
    db: SessionDep,
    user: ExperimenterUser,
    _slot: UploadSlotDep,
    prefix: Annotated[
        str,
        Query(
            description="put before every member study's slug (a taken slug is refused)",
            max_length=32,
        ),
    ] = "",
    slug: Annotated[Slug | None, Query(description="default: the bundle's benchmark slug")] = None,
) -> BenchmarkPublic:
    upload = await uploaded_bundle(request)
    try:
        benchmark = await run_in_threadpool(
            benchmark_bundle_service.import_benchmark_bundle,
            db,
            upload,
            prefix=prefix,
            slug=slug,
            actor=user,
        )
    finally:
        upload.close()
    return benchmark_service.benchmark_public(db, benchmark)
