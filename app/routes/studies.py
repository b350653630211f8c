"""Studies: create (template or protocol), read, protocol export/replace, versions, allocation."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, Body, File, Form, Query, UploadFile
from fastapi.responses import PlainTextResponse, Response

from app.deps import MAX_ROW_ID, ExperimenterUser, SessionDep, StudyDep, ViewerUser
from app.errors import ERROR_RESPONSES
from app.models.audit import AuditEventPublic
from app.models.study import StudyCreate, StudyPublic, StudyVersionCreate
from app.models.types import Slug
from app.services import (
    audit as audit_service,
    participants as participant_service,
    protocols as protocol_service,
    sessions as session_service,
    studies as study_service,
)

router = APIRouter(prefix="/api/studies", tags=["studies"], responses=ERROR_RESPONSES)


@router.get("", summary="List studies")
def list_studies(db: SessionDep, _user: ViewerUser) -> list[StudyPublic]:
    return [study_service.study_public(db, s) for s in study_service.list_studies(db)]


@router.post("", status_code=201, summary="Create a study from a template or a protocol")
def create_study(db: SessionDep, user: ExperimenterUser, body: StudyCreate) -> StudyPublic:
    study = study_service.create_study(db, study_create=body, actor=user)
    return study_service.study_public(db, study)


@router.post(
    "/from-file",
    status_code=201,
    summary="Create a study from an uploaded protocol file (JSON or YAML)",
)
def create_study_from_file(
    db: SessionDep,
    user: ExperimenterUser,
    slug: Annotated[Slug, Form(examples=["carton-2026"])],
    protocol: Annotated[
        UploadFile,
        File(description="a protocol document or export: .json, or .yaml/.yml (YAML)"),
    ],
    name: Annotated[
        str | None, Form(min_length=1, max_length=200, description="default: the protocol's")
    ] = None,
) -> StudyPublic:
    # One read past the limit, so an oversized file is refused rather than cut.
    text = protocol.file.read(protocol_service.MAX_DOCUMENT_BYTES + 1)
    document = protocol_service.parse_protocol_text(text, filename=protocol.filename or "")
    body = StudyCreate(slug=slug, name=name, protocol=document.document())
    study = study_service.create_study(db, study_create=body, actor=user)
    return study_service.study_public(db, study)


@router.get("/{slug}", summary="One study")
def get_study(db: SessionDep, _user: ViewerUser, study: StudyDep) -> StudyPublic:
    return study_service.study_public(db, study)


@router.get(
    "/{slug}/protocol",
    summary="Export the protocol with its SHA-256 (JSON, or YAML with ?format=yaml)",
    response_class=Response,
    responses={
        200: {
            "description": "the protocol document",
            "content": {"application/json": {}, "application/yaml": {}},
        }
    },
)
def export_protocol(
    _user: ViewerUser, study: StudyDep, format: Literal["json", "yaml"] = "json"
) -> Response:
    document = protocol_service.export_document(study)
    if format == "yaml":
        return PlainTextResponse(
            protocol_service.dump_document(document, "yaml"), media_type="application/yaml"
        )
    return Response(protocol_service.dump_document(document, "json"), media_type="application/json")


@router.put("/{slug}/protocol", summary="Replace the protocol (refused once frozen)")
def replace_protocol(
    db: SessionDep,
    user: ExperimenterUser,
    study: StudyDep,
    document: Annotated[dict[str, Any], Body(description="a protocol document")],
) -> StudyPublic:
    protocol = protocol_service.validate_protocol(document)
    study = study_service.replace_protocol(db, study=study, protocol=protocol, actor=user)
    return study_service.study_public(db, study)


@router.post("/{slug}/versions", status_code=201, summary="Create a new version of a study")
def create_version(
    db: SessionDep, user: ExperimenterUser, study: StudyDep, body: StudyVersionCreate
) -> StudyPublic:
    created = study_service.create_new_version(db, study=study, version_create=body, actor=user)
    return study_service.study_public(db, created)


@router.get("/{slug}/allocation", summary="Allocation table and balance report")
def allocation(db: SessionDep, _user: ViewerUser, study: StudyDep) -> dict[str, Any]:
    return participant_service.allocation(db, study)


@router.get("/{slug}/demographics", summary="N, gender counts, age M/SD/range")
def demographics(db: SessionDep, _user: ViewerUser, study: StudyDep) -> dict[str, Any]:
    return participant_service.demographics_summary(db, study)


@router.get("/{slug}/baselines", summary="Robot-alone baselines done and missing")
def baselines(db: SessionDep, _user: ViewerUser, study: StudyDep) -> list[dict[str, Any]]:
    return session_service.baseline_overview(db, study)


@router.get("/{slug}/audit", summary="The study's audit events, oldest first")
def audit_events(
    db: SessionDep,
    _user: ViewerUser,
    study: StudyDep,
    limit: Annotated[int, Query(ge=1, le=10000)] = 1000,
    after_id: Annotated[
        int, Query(ge=0, le=MAX_ROW_ID, description="page: events with a larger id")
    ] = 0,
) -> list[AuditEventPublic]:
    events = audit_service.list_events(db, study_id=study.id, after_id=after_id, limit=limit)
    return [AuditEventPublic.model_validate(e, from_attributes=True) for e in events]
