"""Exports for analysts: datasets (CSV, JSON, Parquet), the codebook, the bundle, imports."""

from __future__ import annotations

import tempfile
from typing import IO, Annotated, Literal

from fastapi import APIRouter, Query, Request
from fastapi.responses import StreamingResponse
from starlette.concurrency import run_in_threadpool
from starlette.datastructures import UploadFile

from app.deps import EngineDep, ExperimenterUser, SessionDep, StudyDep, ViewerUser
from app.errors import ERROR_RESPONSES, InvalidInput
from app.models.study import StudyPublic
from app.services import (
    bundles as bundle_service,
    exports as export_service,
    studies as study_service,
)
from app.services.frame_loader import protocol_sha256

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
)
async def import_bundle(
    request: Request,
    db: SessionDep,
    user: ExperimenterUser,
    mode: Annotated[
        Literal["protocol", "data"],
        Query(description="protocol: a new study with the protocol only; data: with its data"),
    ] = "protocol",
    slug: Annotated[str | None, Query(description="default: the bundle's slug")] = None,
) -> StudyPublic:
    upload = await _uploaded_bundle(request)
    try:
        study = await run_in_threadpool(
            bundle_service.import_bundle, db, upload, mode=mode, slug=slug, actor=user
        )
    finally:
        upload.close()
    return study_service.study_public(db, study)


async def _uploaded_bundle(request: Request) -> IO[bytes]:
    """The zip from a multipart form (field ``bundle``) or the raw request body."""
    content_type = request.headers.get("content-type", "")
    if content_type.startswith("multipart/form-data"):
        form = await request.form()
        upload = form.get("bundle")
        if not isinstance(upload, UploadFile):
            raise InvalidInput(
                "Send the bundle as the form field 'bundle' (curl -F bundle=@demo-bundle.zip), "
                "or as the raw body with Content-Type: application/zip."
            )
        return upload.file
    spool = tempfile.SpooledTemporaryFile(max_size=64 * 2**20)  # noqa: SIM115 - closed by caller
    async for chunk in request.stream():
        spool.write(chunk)
    if spool.tell() == 0:
        raise InvalidInput(
            "The request has no body: send the bundle.zip (curl --data-binary @demo-bundle.zip "
            "-H 'Content-Type: application/zip')."
        )
    spool.seek(0)
    return spool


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
