"""Live server-sent event streams for the experimenter's dashboard pages."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Header, Request
from fastapi.responses import StreamingResponse

from app.db import session_scope
from app.deps import (
    EngineDep,
    EventHubDep,
    EventLogDep,
    SessionDep,
    StudyDep,
    ViewerUser,
    VisitDep,
)
from app.errors import ERROR_RESPONSES
from app.routes import sse
from app.services import sessions as session_service, studies as study_service

router = APIRouter(prefix="/api/studies/{slug}", tags=["live"], responses=ERROR_RESPONSES)

STREAM_DOC = {200: {"content": {"text/event-stream": {}}, "description": "server-sent events"}}
LastEventId = Annotated[str | None, Header()]


@router.get(
    "/events",
    summary="Live events of the study (snapshot first; resumes with Last-Event-ID)",
    response_class=StreamingResponse,
    responses=STREAM_DOC,
)
def study_events(
    request: Request,
    db: SessionDep,
    engine: EngineDep,
    hub: EventHubDep,
    log: EventLogDep,
    _user: ViewerUser,
    study: StudyDep,
    last_event_id: LastEventId = None,
) -> StreamingResponse:
    slug = study.slug

    def snapshot() -> dict[str, Any]:
        with session_scope(engine) as snapshot_db:
            current = study_service.get_study(snapshot_db, slug)
            return {
                "study": study_service.study_public(snapshot_db, current).model_dump(mode="json")
            }

    stream = sse.event_stream(
        request,
        hub=hub,
        log=log,
        wants=sse.StreamScope(slug).wants,
        snapshot=snapshot,
        last_event_id=last_event_id,
    )
    return sse.sse_response(stream, request_db=db)


@router.get(
    "/sessions/{session_id}/events",
    summary="Live events of one visit (snapshot first; resumes with Last-Event-ID)",
    response_class=StreamingResponse,
    responses=STREAM_DOC,
)
def session_events(
    request: Request,
    db: SessionDep,
    engine: EngineDep,
    hub: EventHubDep,
    log: EventLogDep,
    _user: ViewerUser,
    study: StudyDep,
    visit: VisitDep,  # 404 before the stream starts
    last_event_id: LastEventId = None,
) -> StreamingResponse:
    slug, session_id = study.slug, visit.id
    assert session_id is not None

    def snapshot() -> dict[str, Any]:
        with session_scope(engine) as snapshot_db:
            current = study_service.get_study(snapshot_db, slug)
            current_visit = session_service.get_session(snapshot_db, current, session_id)
            state = session_service.session_state(snapshot_db, study=current, visit=current_visit)
            return {"session": state.model_dump(mode="json")}

    stream = sse.event_stream(
        request,
        hub=hub,
        log=log,
        wants=sse.StreamScope(slug, session_id).wants,
        snapshot=snapshot,
        last_event_id=last_event_id,
    )
    return sse.sse_response(stream, request_db=db)
