"""The participant's tablet: pairing, its state (live), drafts and submissions.

Only a paired device token (cookie) opens these routes, and only for its own visit.
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse, Response, StreamingResponse

from app import flows
from app.db import session_scope
from app.deps import (
    TABLET_COOKIE,
    CsrfDep,
    EngineDep,
    EventHubDep,
    EventsDep,
    RowId,
    SessionDep,
    SettingsDep,
    SignerDep,
    TabletVisitDep,
    require_csrf,
)
from app.errors import ERROR_RESPONSES
from app.events import Event
from app.models.questionnaire import DraftSave, PairRequest, ResponseAck, ResponseSubmit
from app.routes import sse
from app.services import (
    questionnaires as questionnaire_service,
    sessions as session_service,
    studies as study_service,
    tablets as tablet_service,
)
from app.templating import render

router = APIRouter(prefix="/api/tablet", tags=["tablet"], responses=ERROR_RESPONSES)
pages = APIRouter(tags=["pages"], include_in_schema=False)


@pages.get("/tablet")
def tablet_page(request: Request, code: str = "") -> Response:
    return render(request, "tablet.html", {"code": tablet_service.normalize_code(code)})


@router.post("/pair", summary="Pair this tablet with the code shown on the console")
def pair(
    request: Request,
    db: SessionDep,
    events: EventsDep,
    settings: SettingsDep,
    signer: SignerDep,
    submitted: CsrfDep,
    body: PairRequest,
) -> JSONResponse:
    require_csrf(request, signer, submitted)
    device, token = flows.pair_device(db, events=events, code=body.code)
    response = JSONResponse({"paired": True, "session_id": device.session_id})
    response.set_cookie(
        TABLET_COOKIE,
        token,
        httponly=True,
        samesite="strict",
        secure=settings.cookie_secure,
        max_age=7 * 24 * 3600,
        path="/",
    )
    return response


@router.get("/state", summary="What the tablet should show now")
def state(db: SessionDep, tablet: TabletVisitDep) -> dict[str, Any]:
    return questionnaire_service.tablet_state(db, study=tablet.study, visit=tablet.visit)


@router.get("/events", summary="Server-sent events: the tablet state whenever it changes")
def events(
    request: Request,
    db: SessionDep,
    engine: EngineDep,
    hub: EventHubDep,
    tablet: TabletVisitDep,
) -> StreamingResponse:
    slug, session_id = tablet.study.slug, tablet.device.session_id

    def redraws_tablet(event: Event) -> bool:
        # Progress events come from this tablet's own taps: nothing for it to redraw.
        return event.session_id == session_id and event.type != "session.tablet_progress"

    def current_state() -> dict[str, Any]:
        with session_scope(engine) as state_db:
            study = study_service.get_study(state_db, slug)
            visit = session_service.get_session(state_db, study, session_id)
            return questionnaire_service.tablet_state(state_db, study=study, visit=visit)

    stream = sse.state_stream(request, hub=hub, wants=redraws_tablet, state=current_state)
    return sse.sse_response(stream, request_db=db)


@router.put(
    "/drafts/{block_id}/{instrument}", summary="Save the answers so far (called at every tap)"
)
def save_draft(
    db: SessionDep,
    events: EventsDep,
    tablet: TabletVisitDep,
    block_id: RowId,
    instrument: str,
    body: DraftSave,
) -> dict[str, Any]:
    draft = flows.save_draft(
        db,
        events=events,
        study=tablet.study,
        visit=tablet.visit,
        block_id=block_id,
        instrument_id=instrument,
        draft_in=body,
    )
    return {"saved": len(draft.answers), "total": len(draft.item_order)}


@router.post(
    "/responses",
    status_code=201,
    summary="Submit a questionnaire (idempotent on client_id: a retry answers 200)",
    responses={200: {"description": "already stored (a retry)", "model": ResponseAck}},
)
def submit(
    db: SessionDep, events: EventsDep, tablet: TabletVisitDep, body: ResponseSubmit
) -> JSONResponse:
    response, created = flows.submit_response(
        db,
        events=events,
        study=tablet.study,
        visit=tablet.visit,
        submission=body,
        device=tablet.device,
    )
    assert response.id is not None
    ack = ResponseAck(
        id=response.id,
        client_id=response.client_id,
        block_id=response.block_id,
        instrument=response.instrument,
        submitted_at=response.submitted_at,
        created=created,
    )
    return JSONResponse(ack.model_dump(mode="json"), status_code=201 if created else 200)
