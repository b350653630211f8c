"""Signing in and out (pages) and who-am-I / personal API tokens (API)."""

from __future__ import annotations

from typing import Annotated
from urllib.parse import urlsplit

from fastapi import APIRouter, Depends, Form, Request
from fastapi.responses import RedirectResponse, Response

from app.deps import (
    ClientAddressDep,
    CurrentUser,
    LoginThrottleDep,
    OptionalUser,
    RowId,
    SessionDep,
    SettingsDep,
    SignerDep,
    require_csrf,
)
from app.errors import ERROR_RESPONSES, NotAuthenticated
from app.models.user import ApiTokenCreate, ApiTokenCreated, ApiTokenPublic, UserPublic
from app.security import CSRF_COOKIE, SESSION_COOKIE, SessionClaims, new_csrf_cookie
from app.services import users as user_service
from app.services.throttle import TooManyAttempts
from app.templating import render, set_csrf_cookie

pages = APIRouter(tags=["pages"], include_in_schema=False)
api = APIRouter(prefix="/api", tags=["auth"], responses=ERROR_RESPONSES)


def safe_next(target: str | None) -> str:
    """Only same-site relative paths: a login link must not bounce users to another site."""
    if not target:
        return "/"
    parts = urlsplit(target)
    if parts.scheme or parts.netloc or not target.startswith("/") or target.startswith("//"):
        return "/"
    return target


@pages.get("/login")
def login_page(request: Request, user: OptionalUser, next: str = "/") -> Response:
    if user is not None:
        return RedirectResponse(safe_next(next), status_code=303)
    return render(request, "login.html", {"next": safe_next(next), "error": None})


@pages.post("/login")
def login(
    request: Request,
    session: SessionDep,
    settings: SettingsDep,
    signer: SignerDep,
    throttle: LoginThrottleDep,
    address: ClientAddressDep,
    _csrf: Annotated[None, Depends(require_csrf)],
    username: Annotated[str, Form(max_length=64)],
    password: Annotated[str, Form(max_length=1024)],
    next: Annotated[str, Form(max_length=2000)] = "/",
) -> Response:
    try:
        # Checked before the password: a guess made while waiting is not even heard.
        throttle.check(username, address)
        user = user_service.authenticate(session, username=username, password=password)
    except TooManyAttempts as exc:
        context = {"next": safe_next(next), "error": exc.detail, "username": username}
        page = render(request, "login.html", context, status_code=429)
        page.headers["Retry-After"] = str(exc.retry_after_s)
        return page
    except NotAuthenticated as exc:
        throttle.failed(username, address)
        context = {"next": safe_next(next), "error": exc.detail, "username": username}
        return render(request, "login.html", context, status_code=401)
    throttle.succeeded(username, address)
    response = RedirectResponse(safe_next(next), status_code=303)
    assert user.id is not None
    response.set_cookie(
        SESSION_COOKIE,
        signer.sign_session(SessionClaims(user.id, user.session_version)),
        max_age=settings.session_max_age_s,
        httponly=True,
        samesite="lax",
        secure=settings.cookie_secure,
        path="/",
    )
    # A fresh CSRF cookie at login, so a token planted before sign-in is useless after it.
    set_csrf_cookie(request, response, new_csrf_cookie())
    return response


@pages.post("/logout")
def logout(session: SessionDep, user: OptionalUser) -> Response:
    if user is not None:
        user_service.end_all_sessions(session, user=user)
    response = RedirectResponse("/login", status_code=303)
    response.delete_cookie(SESSION_COOKIE, path="/")
    response.delete_cookie(CSRF_COOKIE, path="/")
    return response


@api.get("/me", summary="The signed-in account")
def me(user: CurrentUser) -> UserPublic:
    return UserPublic.model_validate(user, from_attributes=True)


@api.get("/tokens", summary="Your personal API tokens (secrets are never shown again)")
def list_tokens(session: SessionDep, user: CurrentUser) -> list[ApiTokenPublic]:
    return [
        ApiTokenPublic.model_validate(t, from_attributes=True)
        for t in user_service.list_api_tokens(session, user=user)
    ]


@api.post("/tokens", status_code=201, summary="Create a personal API token (shown once)")
def create_token(session: SessionDep, user: CurrentUser, body: ApiTokenCreate) -> ApiTokenCreated:
    token, secret = user_service.create_api_token(session, user=user, name=body.name)
    return ApiTokenCreated(
        **ApiTokenPublic.model_validate(token, from_attributes=True).model_dump(), token=secret
    )


@api.delete("/tokens/{token_id}", summary="Revoke a token; it fails at once")
def revoke_token(session: SessionDep, user: CurrentUser, token_id: RowId) -> ApiTokenPublic:
    token = user_service.revoke_api_token(session, user=user, token_id=token_id)
    return ApiTokenPublic.model_validate(token, from_attributes=True)
