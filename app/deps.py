"""FastAPI dependencies: what the app holds, who is asking, and the rows a path names.

Route handlers never read ``request.app.state``: the functions here do, and handlers declare
what they need (``EventsDep``, ``RobotCommandsDep``, ``EngineDep``, ...). A path's study,
visit, trial or participant is loaded here too, once ("load or 404"): the services raise
:class:`~app.errors.NotFound` and the one exception handler answers 404.
"""

from __future__ import annotations

from collections.abc import AsyncIterator, Callable, Mapping
from dataclasses import dataclass
from typing import Annotated

import anyio
import sqlalchemy as sa
from fastapi import Depends, HTTPException, Path, Query, Request
from sqlmodel import Session

from app.config import Settings
from app.errors import LoginRequired, NotAuthenticated, PermissionDenied
from app.events import EventLog, EventPublisher, LocalEventHub, RobotCommandSink
from app.models import (
    Participant,
    Response,
    Role,
    SessionBlock,
    Study,
    StudySession,
    TabletDevice,
    Trial,
    User,
)
from app.models.benchmark import Benchmark
from app.models.types import MAX_ROW_ID
from app.security import CSRF_COOKIE, CSRF_FORM_FIELD, CSRF_HEADER, SESSION_COOKIE, CookieSigner
from app.services.benchmarks import get_benchmark
from app.services.health import HealthProbe
from app.services.participants import get_participant
from app.services.questionnaires import get_response
from app.services.sessions import get_block, get_session, get_trial
from app.services.studies import ensure_writable, get_study
from app.services.tablets import device_for_report, tablet_visit_for_token
from app.services.throttle import LoginThrottle, client_address, parse_networks
from app.services.users import user_for_api_token
from app.uploads import UPLOAD_RETRY_AFTER_S, UploadSlots

SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
FORM_TYPES = ("application/x-www-form-urlencoded", "multipart/form-data")


async def get_db(request: Request) -> AsyncIterator[Session]:
    """The request's session, opened and mostly closed on the event loop: no thread-pool hop.

    A plain ``def`` generator costs two hops per request (open, close; 0.15 ms of CPU each on
    the tablet's submission). Opening a Session touches no connection. Closing one that holds
    no transaction (its service committed) is bookkeeping; closing one that still holds one (a
    read, an error mid-write) rolls back on the database, so that close runs on a thread, with
    a limiter of its own as FastAPI's: a close must never wait for a thread that is itself
    waiting for the connection this close would give back.
    """
    session = Session(request.app.state.engine, expire_on_commit=False)
    try:
        yield session
    finally:
        if session.in_transaction():
            await anyio.to_thread.run_sync(session.close, limiter=anyio.CapacityLimiter(1))
        else:
            session.close()


# The app's own objects are read with ``async def``: FastAPI runs a plain ``def`` dependency
# on the thread pool, a hop (and a wait for a free thread under load) per dependency per request.


async def get_app_settings(request: Request) -> Settings:
    return request.app.state.settings


async def get_signer(request: Request) -> CookieSigner:
    return request.app.state.signer


async def get_engine(request: Request) -> sa.Engine:
    return request.app.state.engine


async def get_event_hub(request: Request) -> LocalEventHub:
    return request.app.state.events


async def get_event_log(request: Request) -> EventLog:
    return request.app.state.event_log


def get_robot_commands(request: Request) -> RobotCommandSink:
    # Read per request: the lifespan swaps in the bus's sink once Zenoh is open.
    return request.app.state.robot_commands


def get_login_throttle(request: Request) -> LoginThrottle:
    return request.app.state.login_throttle


def get_client_address(request: Request) -> str:
    """Who is asking: the peer, or behind a trusted proxy (HCBENCH_TRUSTED_PROXIES) its client."""
    settings: Settings = request.app.state.settings
    peer = request.client.host if request.client else None
    forwarded = request.headers.getlist("x-forwarded-for")
    return client_address(peer, forwarded, parse_networks(settings.trusted_proxies))


def get_migration_head(request: Request) -> str | None:
    return request.app.state.migration_head


def get_health_probes(request: Request) -> Mapping[str, HealthProbe]:
    return request.app.state.health_probes


async def hold_upload_slot(request: Request) -> AsyncIterator[None]:
    """One of the HCBENCH_MAX_CONCURRENT_UPLOADS places for reading an upload, or 429.

    Declare it after the user: an anonymous caller learns 401 first, and nobody's body is
    read while the places are taken.
    """
    slots: UploadSlots = request.app.state.upload_slots
    if not slots.try_acquire():
        raise HTTPException(
            status_code=429,
            detail=(
                f"{slots.limit} uploads are being read already (HCBENCH_MAX_CONCURRENT_UPLOADS); "
                f"send it again in {UPLOAD_RETRY_AFTER_S} seconds."
            ),
            headers={"Retry-After": str(UPLOAD_RETRY_AFTER_S)},
        )
    try:
        yield
    finally:
        slots.release()


SessionDep = Annotated[Session, Depends(get_db)]

RowId = Annotated[int, Path(ge=1, le=MAX_ROW_ID, description="a row id")]
RowOffset = Annotated[int, Query(ge=0, le=MAX_ROW_ID)]
SettingsDep = Annotated[Settings, Depends(get_app_settings)]
SignerDep = Annotated[CookieSigner, Depends(get_signer)]
EngineDep = Annotated[sa.Engine, Depends(get_engine)]
# Publishing is all most handlers do; live streams also subscribe, so they get the hub itself.
EventsDep = Annotated[EventPublisher, Depends(get_event_hub)]
EventHubDep = Annotated[LocalEventHub, Depends(get_event_hub)]
EventLogDep = Annotated[EventLog, Depends(get_event_log)]
RobotCommandsDep = Annotated[RobotCommandSink, Depends(get_robot_commands)]
LoginThrottleDep = Annotated[LoginThrottle, Depends(get_login_throttle)]
ClientAddressDep = Annotated[str, Depends(get_client_address)]
MigrationHeadDep = Annotated[str | None, Depends(get_migration_head)]
HealthProbesDep = Annotated[Mapping[str, HealthProbe], Depends(get_health_probes)]
UploadSlotDep = Annotated[None, Depends(hold_upload_slot)]


async def submitted_csrf_token(request: Request) -> str | None:
    """The CSRF token sent with an unsafe request: header first, then the form field.

    The form is read for it only when the body declares a Content-Length within
    HCBENCH_MAX_BODY_BYTES (a page's form): this runs before the user is known, and an
    upload (streamed, or a bundle) must never be read for an anonymous caller. Uploads
    send the header.
    """
    if request.method in SAFE_METHODS:
        return None
    header = request.headers.get(CSRF_HEADER)
    if header:
        return header
    declared = request.headers.get("content-length", "")
    small_form = declared.isdigit() and int(declared) <= request.app.state.settings.max_body_bytes
    if small_form and request.headers.get("content-type", "").startswith(FORM_TYPES):
        form = await request.form()
        value = form.get(CSRF_FORM_FIELD)
        return value if isinstance(value, str) else None
    return None


CsrfDep = Annotated[str | None, Depends(submitted_csrf_token)]


def require_csrf(request: Request, signer: SignerDep, submitted: CsrfDep) -> None:
    """Refuse an unsafe cookie-authenticated request that does not echo the page's CSRF token."""
    if request.method in SAFE_METHODS:
        return
    if not signer.csrf_valid(request.cookies.get(CSRF_COOKIE), submitted):
        raise PermissionDenied(
            "Missing or invalid CSRF token: reload the page and submit again "
            f"(scripts: send the {CSRF_HEADER} header, or use an API token)."
        )


def get_optional_user(
    request: Request, session: SessionDep, signer: SignerDep, submitted: CsrfDep
) -> User | None:
    """The signed-in user (bearer token or session cookie), or None for anonymous requests."""
    authorization = request.headers.get("authorization", "")
    if authorization:
        scheme, _, credentials = authorization.partition(" ")
        if scheme.lower() != "bearer" or not credentials.strip():
            raise NotAuthenticated("Malformed Authorization header; send 'Bearer <api token>'.")
        request.state.auth_method = "token"
        return user_for_api_token(session, credentials.strip())
    cookie = request.cookies.get(SESSION_COOKIE)
    if not cookie:
        return None
    claims = signer.read_session(cookie)
    if claims is None:
        return None
    user = session.get(User, claims.user_id)
    if user is None or not user.is_active or user.session_version != claims.session_version:
        return None
    request.state.auth_method = "cookie"
    require_csrf(request, signer, submitted)
    return user


OptionalUser = Annotated[User | None, Depends(get_optional_user)]


def get_current_user(user: OptionalUser) -> User:
    if user is None:
        raise NotAuthenticated(
            "Sign in at /login, or send 'Authorization: Bearer <token>' "
            "(create a token on your account page or with `hcbench create-token`)."
        )
    return user


CurrentUser = Annotated[User, Depends(get_current_user)]

ROLE_RANK = {Role.viewer: 0, Role.experimenter: 1, Role.admin: 2}


def require_role(minimum: Role) -> Callable[[User], User]:
    """A dependency admitting users whose role is ``minimum`` or higher."""

    def dependency(user: CurrentUser) -> User:
        if ROLE_RANK.get(Role(user.role), -1) < ROLE_RANK[minimum]:
            raise PermissionDenied(
                f"This needs the {minimum.value} role or higher; you are {user.role}. "
                "Ask an administrator if you need more access."
            )
        return user

    return dependency


ViewerUser = Annotated[User, Depends(require_role(Role.viewer))]
ExperimenterUser = Annotated[User, Depends(require_role(Role.experimenter))]
AdminUser = Annotated[User, Depends(require_role(Role.admin))]


def get_page_user(user: OptionalUser) -> User:
    """Like CurrentUser, but a browser without a login is redirected to the login page."""
    if user is None:
        raise LoginRequired("Please sign in.")
    return user


PageUser = Annotated[User, Depends(get_page_user)]


def require_page_role(minimum: Role) -> Callable[[User], User]:
    """Like :func:`require_role` for pages: anonymous browsers go to the login page first."""
    check = require_role(minimum)

    def dependency(user: PageUser) -> User:
        return check(user)

    return dependency


PageExperimenter = Annotated[User, Depends(require_page_role(Role.experimenter))]
PageAdmin = Annotated[User, Depends(require_page_role(Role.admin))]


def study_from_path(slug: str, request: Request, session: SessionDep) -> Study:
    """The study named in the path, or 404 (the one "load or 404" for studies).

    An archived study is read-only: any request but a read is refused here, so every write
    route of a study (and of its visits, trials, participants...) refuses it alike.
    """
    study = get_study(session, slug)
    if request.method not in SAFE_METHODS:
        ensure_writable(study)
    return study


def study_from_path_even_archived(slug: str, session: SessionDep) -> Study:
    """The study named in the path, archived or not: for restoring it, and nothing else."""
    return get_study(session, slug)


StudyDep = Annotated[Study, Depends(study_from_path)]
ArchivedStudyDep = Annotated[Study, Depends(study_from_path_even_archived)]


def benchmark_from_path(slug: str, session: SessionDep) -> Benchmark:
    """The benchmark named in the path, or 404."""
    return get_benchmark(session, slug)


BenchmarkDep = Annotated[Benchmark, Depends(benchmark_from_path)]

# Each of these loads a row of the path's study: an id of another study's row is 404, so a
# handler never sees (or changes) a neighbour's data. Declare the user before them: an
# anonymous caller learns 401, not whether an id exists.


def visit_from_path(study: StudyDep, session_id: RowId, session: SessionDep) -> StudySession:
    return get_session(session, study, session_id)


def trial_from_path(study: StudyDep, trial_id: RowId, session: SessionDep) -> Trial:
    return get_trial(session, study, trial_id)


def block_from_path(study: StudyDep, block_id: RowId, session: SessionDep) -> SessionBlock:
    return get_block(session, study, block_id)


def participant_from_path(study: StudyDep, code: str, session: SessionDep) -> Participant:
    return get_participant(session, study, code)


def response_from_path(study: StudyDep, response_id: RowId, session: SessionDep) -> Response:
    return get_response(session, study, response_id)


VisitDep = Annotated[StudySession, Depends(visit_from_path)]
TrialDep = Annotated[Trial, Depends(trial_from_path)]
BlockDep = Annotated[SessionBlock, Depends(block_from_path)]
ParticipantDep = Annotated[Participant, Depends(participant_from_path)]
ResponseDep = Annotated[Response, Depends(response_from_path)]


TABLET_COOKIE = "hcbench_tablet"


def get_reporting_tablet(
    request: Request, session: SessionDep, signer: SignerDep, submitted: CsrfDep
) -> TabletDevice:
    """A tablet saying what it keeps undelivered: paired or unpaired, CSRF-checked."""
    device = device_for_report(session, request.cookies.get(TABLET_COOKIE))
    require_csrf(request, signer, submitted)
    return device


ReportingTabletDep = Annotated[TabletDevice, Depends(get_reporting_tablet)]


@dataclass(frozen=True)
class TabletVisit:
    """The paired tablet making the request, its visit and the visit's study."""

    device: TabletDevice
    visit: StudySession
    study: Study


def get_tablet_visit(
    request: Request, session: SessionDep, signer: SignerDep, submitted: CsrfDep
) -> TabletVisit:
    """The paired tablet (device-token cookie), its visit and study; CSRF-checked on writes."""
    writing = request.method not in SAFE_METHODS
    device, visit, study = tablet_visit_for_token(session, request.cookies.get(TABLET_COOKIE))
    require_csrf(request, signer, submitted)
    if writing:
        ensure_writable(study)  # an archived study takes no answers, from the tablet either
    return TabletVisit(device, visit, study)


TabletVisitDep = Annotated[TabletVisit, Depends(get_tablet_visit)]
