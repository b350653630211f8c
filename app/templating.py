"""Jinja2 page rendering with the signed-in user and a CSRF token in every context."""

from __future__ import annotations

from typing import Any

from fastapi import Request
from fastapi.responses import HTMLResponse
from fastapi.templating import Jinja2Templates

from analysis.figures import CONDITION_ORDER, condition_color
from app import __version__
from app.config import PROJECT_ROOT
from app.security import CSRF_COOKIE, new_csrf_cookie


def readable_text_color(background: str) -> str:
    """Black or white, whichever contrasts more with a #rrggbb background (WCAG luminance)."""
    channels = [int(background[i : i + 2], 16) / 255 for i in (1, 3, 5)]
    linear = [c / 12.92 if c <= 0.04045 else ((c + 0.055) / 1.055) ** 2.4 for c in channels]
    luminance = 0.2126 * linear[0] + 0.7152 * linear[1] + 0.0722 * linear[2]
    return "#000000" if (luminance + 0.05) / 0.05 > 1.05 / (luminance + 0.05) else "#ffffff"


def condition_style(code: str, order: list[str] | None = None) -> str:
    """Inline style for a condition chip: the condition's chart colour, readable text."""
    background = condition_color(code, order or CONDITION_ORDER)
    return f"background:{background};color:{readable_text_color(background)}"


templates = Jinja2Templates(directory=str(PROJECT_ROOT / "templates"))
templates.env.globals["hcbench_version"] = __version__
templates.env.globals["condition_style"] = condition_style


def csrf_cookie_value(request: Request) -> str:
    """The browser's CSRF cookie, creating one for this response if it has none yet."""
    existing = getattr(request.state, "csrf_cookie", None) or request.cookies.get(CSRF_COOKIE)
    if existing:
        return existing
    request.state.csrf_cookie_new = True
    request.state.csrf_cookie = new_csrf_cookie()
    return request.state.csrf_cookie


def set_csrf_cookie(request: Request, response: Any, value: str) -> None:
    settings = request.app.state.settings
    response.set_cookie(
        CSRF_COOKIE,
        value,
        httponly=True,
        samesite="strict",
        secure=settings.cookie_secure,
        path="/",
    )


def render(
    request: Request,
    name: str,
    context: dict[str, Any] | None = None,
    *,
    status_code: int = 200,
    user: Any = None,
) -> HTMLResponse:
    cookie = csrf_cookie_value(request)
    ctx = {
        "user": user,
        "csrf_token": request.app.state.signer.csrf_token_for(cookie),
        **(context or {}),
    }
    response = templates.TemplateResponse(request, name, ctx, status_code=status_code)
    if getattr(request.state, "csrf_cookie_new", False):
        set_csrf_cookie(request, response, cookie)
    return response


def render_error_page(request: Request, status_code: int, detail: str) -> HTMLResponse:
    return render(
        request,
        "error.html",
        {"status_code": status_code, "detail": detail},
        status_code=status_code,
    )
