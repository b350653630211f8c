"""Third-party browser assets, served from their Python packages so pages work offline.

Labs often run the study laptop without internet, and a CDN would also leak page views off
the machine. plotly.js ships inside the plotly wheel, so the version always matches the
figures the server builds; Swagger UI (the API docs at /docs) ships inside the
``swagger-ui-bundle-v2`` wheel, whose ``swagger_ui_path`` is its documented way in.
"""

from __future__ import annotations

from functools import cache
from importlib.metadata import version
from pathlib import Path

from fastapi import APIRouter
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import FileResponse, HTMLResponse

from app.errors import NotFound

router = APIRouter(tags=["pages"], include_in_schema=False)

# The files change only with the installed package; pages ask with ?v=<version>.
CACHE_A_DAY = {"Cache-Control": "public, max-age=86400"}

#: The only Swagger UI files the docs page needs (the bundle's other builds stay unserved).
SWAGGER_UI_FILES = {
    "swagger-ui-bundle.js": "text/javascript",
    "swagger-ui.css": "text/css",
}


@cache
def plotly_js_path() -> Path:
    import plotly  # heavy: only when a page first asks for it

    return Path(plotly.__file__).parent / "package_data" / "plotly.min.js"


@router.get("/vendor/plotly.min.js")
def plotly_js() -> FileResponse:
    from plotly import __version__

    return FileResponse(
        plotly_js_path(),
        media_type="text/javascript",
        headers={**CACHE_A_DAY, "X-Plotly-Version": __version__},
    )


@cache
def swagger_ui_version() -> str:
    return version("swagger-ui-bundle-v2")


@router.get("/vendor/swagger-ui/{name}")
def swagger_ui_asset(name: str) -> FileResponse:
    if name not in SWAGGER_UI_FILES:
        raise NotFound(f"No Swagger UI file {name!r}; there are {sorted(SWAGGER_UI_FILES)}.")
    from swagger_ui_bundle import swagger_ui_path

    return FileResponse(
        Path(str(swagger_ui_path)) / name, media_type=SWAGGER_UI_FILES[name], headers=CACHE_A_DAY
    )


def swagger_ui_page(*, openapi_url: str, title: str) -> HTMLResponse:
    """FastAPI's Swagger UI page, with every asset from this server (main.py serves it)."""
    query = f"?v={swagger_ui_version()}"
    return get_swagger_ui_html(
        openapi_url=openapi_url,
        title=title,
        swagger_js_url=f"/vendor/swagger-ui/swagger-ui-bundle.js{query}",
        swagger_css_url=f"/vendor/swagger-ui/swagger-ui.css{query}",
        swagger_favicon_url="/static/favicon.svg",
        # Swagger UI would send the schema's address to its online validator for a badge.
        swagger_ui_parameters={"validatorUrl": None},
    )
