"""Third-party browser assets, served from their Python packages so pages work offline.

Labs often run the study laptop without internet, and a CDN would also leak page views off
the machine. plotly.js's cartesian bundle lies in ``analysis/vendor/``, the same version as
the plotly.js inside the plotly wheel (a test keeps them equal), so it reads the figures the
server builds; Swagger UI (the API docs at /docs) ships inside the
``swagger-ui-bundle-v2`` wheel, whose ``swagger_ui_path`` is its documented way in.
"""

from __future__ import annotations

import gzip
from functools import cache
from importlib.metadata import version
from pathlib import Path

from fastapi import APIRouter, Request
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import FileResponse, HTMLResponse, Response

from analysis import PLOTLY_BUNDLE
from app.errors import NotFound

router = APIRouter(tags=["pages"], include_in_schema=False)

# The files change only with the installed package; pages ask with ?v=<version>.
CACHE_A_DAY = {"Cache-Control": "public, max-age=86400"}

#: The only Swagger UI files the docs page needs (the bundle's other builds stay unserved).
SWAGGER_UI_FILES = {
    "swagger-ui-bundle.js": "text/javascript",
    "swagger-ui.css": "text/css",
}


@router.get("/vendor/plotly-cartesian.min.js")
def plotly_cartesian_js(request: Request) -> Response:
    """plotly.js's cartesian bundle for the live pages: 1.5 MB of script for the browser to
    compile instead of the full bundle's 4.8 MB (a second of a cold page load), sent as the
    gzip file it is stored as (0.5 MB) to every browser that accepts gzip."""
    from plotly import __version__

    headers = {**CACHE_A_DAY, "X-Plotly-Version": __version__, "Vary": "Accept-Encoding"}
    if "gzip" in request.headers.get("accept-encoding", "").lower():
        return Response(
            _plotly_cartesian(gzipped=True),
            media_type="text/javascript",
            headers={**headers, "Content-Encoding": "gzip"},
        )
    return Response(_plotly_cartesian(gzipped=False), media_type="text/javascript", headers=headers)


@cache
def _plotly_cartesian(*, gzipped: bool) -> bytes:
    packed = PLOTLY_BUNDLE.read_bytes()
    return packed if gzipped else gzip.decompress(packed)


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
