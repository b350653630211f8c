"""Domain errors and the one place that maps them (and framework errors) to 4xx answers.

Services raise these; they never see HTTP. Every API error body has the same shape:
``{"detail": "<what went wrong and what to do>"}`` (validation errors add ``errors``).
"""

from __future__ import annotations

import logging
from typing import Any

import sqlalchemy as sa
from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, RedirectResponse, Response
from pydantic import BaseModel
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import Match

from app.models.types import MAX_ROW_ID

logger = logging.getLogger(__name__)


class DomainError(Exception):
    """A request that cannot be carried out, with a message a person can act on."""

    status_code = 400

    def __init__(self, detail: str) -> None:
        super().__init__(detail)
        self.detail = detail


class InvalidInput(DomainError):
    status_code = 422


class NotAuthenticated(DomainError):
    status_code = 401


class PermissionDenied(DomainError):
    status_code = 403


class NotFound(DomainError):
    status_code = 404


class Conflict(DomainError):
    status_code = 409


class PayloadTooLarge(DomainError):
    status_code = 413


class LoginRequired(NotAuthenticated):
    """Raised by page dependencies: the browser is sent to the login page."""


class ErrorResponse(BaseModel):
    detail: str
    errors: list[dict[str, Any]] | None = None


ERROR_RESPONSES: dict[int | str, dict[str, Any]] = {
    code: {"model": ErrorResponse} for code in (400, 401, 403, 404, 409, 413, 422)
}
"""For routers' ``responses=``: documents the error shape in OpenAPI."""


def _wants_html(request: Request) -> bool:
    return not request.url.path.startswith("/api") and "text/html" in request.headers.get(
        "accept", ""
    )


def _location(error: dict[str, Any]) -> str:
    parts = [str(p) for p in error.get("loc", ()) if p not in ("body",)]
    return ".".join(parts) or "request"


def _message(error: dict[str, Any]) -> str:
    message = str(error.get("msg", "invalid value"))
    return message.removeprefix("Value error, ")


def describe_validation_errors(errors: list[dict[str, Any]]) -> str:
    """One readable sentence per problem: ``'conditions.0.code: String should match ...'``."""
    messages = [f"{_location(e)}: {_message(e)}" for e in errors[:10]]
    more = f" (and {len(errors) - 10} more)" if len(errors) > 10 else ""
    return "Invalid request: " + "; ".join(messages) + more


def _clean(errors: list[dict[str, Any]]) -> list[dict[str, Any]]:
    # Pydantic puts the exception object and the raw input in ctx/input: neither is JSON-safe.
    return [
        {"loc": list(e.get("loc", ())), "msg": str(e.get("msg", "")), "type": e.get("type", "")}
        for e in errors
    ]


def allowed_methods(request: Request) -> list[str]:
    """Every method some route accepts on this path (Starlette's Allow names only one route's)."""
    allowed = []
    for method in ("GET", "POST", "PUT", "PATCH", "DELETE"):
        scope = {**request.scope, "method": method}
        if any(route.matches(scope)[0] == Match.FULL for route in request.app.router.routes):
            allowed.append(method)
    return allowed


def install_error_handlers(app: FastAPI) -> None:
    from app.templating import render_error_page

    @app.exception_handler(LoginRequired)
    async def _login_required(request: Request, exc: LoginRequired) -> Response:
        if _wants_html(request) or request.method == "GET":
            target = request.url.path + (f"?{request.url.query}" if request.url.query else "")
            from urllib.parse import quote

            return RedirectResponse(f"/login?next={quote(target)}", status_code=303)
        return JSONResponse({"detail": exc.detail}, status_code=exc.status_code)

    @app.exception_handler(DomainError)
    async def _domain_error(request: Request, exc: DomainError) -> Response:
        if _wants_html(request):
            return render_error_page(request, exc.status_code, exc.detail)
        headers = {"WWW-Authenticate": "Bearer"} if exc.status_code == 401 else None
        return JSONResponse({"detail": exc.detail}, status_code=exc.status_code, headers=headers)

    @app.exception_handler(RequestValidationError)
    async def _validation_error(request: Request, exc: RequestValidationError) -> Response:
        errors = list(exc.errors())
        detail = describe_validation_errors(errors)
        content_type = request.headers.get("content-type", "")
        body_errors = [e for e in errors if tuple(e.get("loc", ())) == ("body",)]
        if (
            body_errors
            and request.method in ("POST", "PUT", "PATCH")
            and ("json" not in content_type)
        ):
            detail = (
                f"Send the request body as JSON with Content-Type: application/json "
                f"(got {content_type or 'no content type'})."
            )
        return JSONResponse({"detail": detail, "errors": _clean(errors)}, status_code=422)

    @app.exception_handler(sa.exc.DataError)
    async def _data_error(request: Request, exc: sa.exc.DataError) -> Response:
        # A value that passed validation but that the database cannot hold (PostgreSQL
        # refuses NUL characters in text and integers beyond 32 bits): the request is at fault.
        cause = str(getattr(exc, "orig", exc)).splitlines()[0]
        detail = (
            f"The database cannot store a value of this request ({cause}). Remove NUL "
            f"characters from texts and keep numbers between 0 and {MAX_ROW_ID}."
        )
        return JSONResponse({"detail": detail}, status_code=422)

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(request: Request, exc: StarletteHTTPException) -> Response:
        detail = exc.detail
        if exc.status_code == 400 and detail == "There was an error parsing the body":
            detail = (
                "The request body could not be parsed: send UTF-8 JSON "
                "(or the form the page sends), nested at most a few hundred levels deep."
            )
        if exc.status_code == 404 and detail == "Not Found":
            detail = (
                f"No such page or API route: {request.method} {request.url.path}. "
                "The API is described at /docs."
            )
        headers = getattr(exc, "headers", None)
        if exc.status_code == 405:
            methods = allowed_methods(request)
            allowed = ", ".join(methods)
            detail = (
                f"{request.method} is not allowed on {request.url.path}; "
                f"allowed: {allowed or 'none'}."
            )
            # Starlette's Allow names the first matching route's methods only: state the same
            # list as the body, so a client reading either learns the same thing.
            headers = {**(headers or {}), "Allow": allowed}
        if _wants_html(request):
            page = render_error_page(request, exc.status_code, str(detail))
            page.headers.update(headers or {})
            return page
        return JSONResponse({"detail": detail}, status_code=exc.status_code, headers=headers)
