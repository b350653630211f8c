"""Exports for analysts: datasets (CSV, JSON, Parquet), the codebook, the bundle, imports."""

from __future__ import annotations

from typing import Annotated, Literal

from fastapi import APIRouter, Query, Request
from fastapi.responses import StreamingResponse
from starlette.concurrency import run_in_threadpool

from app.deps import (
    EngineDep,
    ExperimenterUser,
    SessionDep,
    StudyDep,
    UploadSlotDep,
    ViewerUser,
)
from app.errors import ERROR_RESPONSES, ErrorResponse
from app.models.study import StudyPublic
from app.services import (
    bundles as bundle_service,
    exports as export_service,
    studies as study_service,
)
from app.services.frame_loader import protocol_sha256
from app.uploads import uploaded_bundle

router = APIRouter(prefix="/api/studies", tags=["exports"], responses=ERROR_RESPONSES)


def _stream(file: export_service.ExportFile) -> StreamingResponse:
    return StreamingResponse(file.chunks, media_type=file.media_type, headers=file.headers)


@router.get(
    "/{slug}/export/bundle.zip",
    summary="The reproducibility bundle: protocol, datasets, codebook, statistics, report",
    response_class=StreamingResponse,
)
def export_bundle(engine: EngineDep, _user: ViewerUser, study: StudyDep) -> StreamingResponse:
    file = bundle_service.build_bundle(engine, study)
    return StreamingResponse(
        bundle_service.iter_file(file),
        media_type="application/zip",
        headers={
            "X-Protocol-SHA256": protocol_sha256(study),
            "Content-Disposition": f'attachment; filename="{study.slug}-bundle.zip"',
        },
    )


@router.post(
    "/import",
    status_code=201,
    summary="Create a study from a bundle: its protocol (mode=protocol) or with its data",
    responses={
        429: {
            "model": ErrorResponse,
            "description": "HCBENCH_MAX_CONCURRENT_UPLOADS imports are being read: wait "
            "Retry-After seconds",
        }
    },
)
async def import_bundle(
    request: Request,
    db: SessionDep,
    user: ExperimenterUser,
    _slot: UploadSlotDep,
    mode: Annotated[
        Literal["protocol", "data"],
        Query(description="protocol: a new study with the protocol only; data: with its data"),
    ] = "protocol",
    slug: Annotated[str | None, Query(description="default: the bundle's slug")] = None,
) -> StudyPublic:
    upload = await uploaded_bundle(request)
    try:
        study = await run_in_threadpool(
            bundle_service.import_bundle, db, upload, mode=mode, slug=slug, actor=user
        )
    finally:
        upload.close()
    return study_service.study_public(db, study)


@router.get(
    "/{slug}/export/{name}",
    summary="A dataset as .csv, .json or .parquet (streamed), or codebook.json / codebook.csv",
    response_class=StreamingResponse,
)
def export_dataset(
    engine: EngineDep, _user: ViewerUser, study: StudyDep, name: str
) -> StreamingResponse:
    dataset, fmt = export_service.parse_export_name(name)
    return _stream(export_service.export_file(engine, study, dataset, fmt))
