"""The participant's tablet: pairing, its state (live), drafts and submissions.

Only a paired device token (cookie) opens these routes, and only for its own visit; the one
exception is PUT /held, where an unpaired device may still say what it keeps undelivered.
"""

from __future__ import annotations

from collections.abc import AsyncIterator, Callable
from typing import Any

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse, Response, StreamingResponse
from starlette.concurrency import run_in_threadpool

from app import flows
from app.db import session_scope
from app.deps import (
    TABLET_COOKIE,
    ClientAddressDep,
    CsrfDep,
    EngineDep,
    EventHubDep,
    EventsDep,
    LoginThrottleDep,
    ReportingTabletDep,
    RowId,
    SessionDep,
    SettingsDep,
    SignerDep,
    TabletVisitDep,
    require_csrf,
)
from app.errors import ERROR_RESPONSES, ErrorResponse, NotAuthenticated
from app.events import Event
from app.models.questionnaire import (
    DraftSave,
    HeldReport,
    PairRequest,
    ResponseAck,
    ResponseSubmit,
)
from app.routes import sse
from app.services import questionnaires as questionnaire_service, tablets as tablet_service
from app.services.throttle import TooManyAttempts
from app.templating import render

router = APIRouter(prefix="/api/tablet", tags=["tablet"], responses=ERROR_RESPONSES)
pages = APIRouter(tags=["pages"], include_in_schema=False)


@pages.get("/tablet")
def tablet_page(request: Request, db: SessionDep, code: str = "") -> Response:
    # Said in the page, so that an unpaired tablet shows the pairing form without first
    # making a request that can only fail (and that the browser would log as an error).
    paired = tablet_service.token_is_paired(db, request.cookies.get(TABLET_COOKIE))
    return render(
        request, "tablet.html", {"code": tablet_service.normalize_code(code), "paired": paired}
    )


@router.post(
    "/pair",
    summary="Pair this tablet with the code shown on the console",
    responses={
        429: {
            "model": ErrorResponse,
            "description": "Too many wrong codes from this address: wait Retry-After seconds",
        }
    },
)
def pair(
    request: Request,
    db: SessionDep,
    events: EventsDep,
    settings: SettingsDep,
    signer: SignerDep,
    submitted: CsrfDep,
    body: PairRequest,
    throttle: LoginThrottleDep,
    address: ClientAddressDep,
) -> JSONResponse:
    require_csrf(request, signer, submitted)
    try:
        throttle.check_pairing(address)  # before the code: a guess while waiting is not heard
        device, token = flows.pair_device(db, events=events, code=body.code)
    except TooManyAttempts as exc:
        headers = {"Retry-After": str(exc.retry_after_s)}
        return JSONResponse({"detail": exc.detail}, status_code=429, headers=headers)
    except NotAuthenticated:
        throttle.pairing_failed(address)
        raise
    throttle.pairing_succeeded(address)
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
    shown = questionnaire_service.tablet_state(db, study=tablet.study, visit=tablet.visit)
    tablet_service.commit_seen(db)  # unless a new draft's commit carried it already
    return shown


@router.get("/events", summary="Server-sent events: the tablet state whenever it changes")
def events(
    request: Request,
    db: SessionDep,
    engine: EngineDep,
    hub: EventHubDep,
    tablet: TabletVisitDep,
) -> StreamingResponse:
    session_id, device_id = tablet.device.session_id, tablet.device.id
    assert device_id is not None

    def redraws_tablet(event: Event) -> bool:
        # Progress events come from this tablet's own taps: nothing for it to redraw.
        return event.session_id == session_id and event.type != "session.tablet_progress"

    def current_state() -> dict[str, Any]:
        # Re-checks the device each time: an unpairing reaches the open stream at once.
        with session_scope(engine) as state_db:
            return questionnaire_service.device_tablet_state(state_db, device_id=device_id)

    def still_paired() -> bool:
        with session_scope(engine) as check_db:
            return tablet_service.device_is_paired(check_db, device_id)

    tablet_service.commit_seen(db)
    stream = sse.state_stream(request, hub=hub, wants=redraws_tablet, state=current_state)
    return sse.sse_response(_until_unpaired(stream, still_paired, session_id), request_db=db)


async def _until_unpaired(
    stream: AsyncIterator[str], still_paired: Callable[[], bool], session_id: int
) -> AsyncIterator[str]:
    """The tablet's stream, ended once its device is unpaired (after saying so).

    The unpairing event redraws the state, which then says "unpaired"; a heartbeat also
    re-checks the device, for an unpairing whose event this instance never saw.
    """
    try:
        async for chunk in stream:
            if chunk == sse.KEEP_ALIVE and not await run_in_threadpool(still_paired):
                chunk = sse.sse_message("state", tablet_service.unpaired_state(session_id))
            yield chunk
            if chunk.startswith("event: state\n") and '"state": "unpaired"' in chunk:
                return
    finally:
        await stream.aclose()  # type: ignore[attr-defined]


@router.put(
    "/held",
    summary="Say what this tablet keeps and has not delivered (accepted even once unpaired)",
)
def report_held(
    db: SessionDep, events: EventsDep, device: ReportingTabletDep, body: HeldReport
) -> dict[str, int]:
    kept = flows.report_held(db, events=events, device=device, report=body)
    return {"reported": kept, "ignored": len(body.items) - kept}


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
    responses={
        200: {
            "description": "already stored (a retry: same client_id, same content)",
            "model": ResponseAck,
        },
        409: {
            "description": "this client_id was stored with other content (the detail says "
            "what differs: nothing was stored), or the questionnaire is not due"
        },
    },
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
