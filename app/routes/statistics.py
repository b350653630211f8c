"""A study's statistics: the paper's Tables I-III and more, as JSON, HTML or LaTeX."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from fastapi import APIRouter, Query
from fastapi.responses import HTMLResponse, JSONResponse, PlainTextResponse, Response

from app.deps import SessionDep, StudyDep, ViewerUser
from app.errors import ERROR_RESPONSES
from app.services import statistics as statistics_service
from app.services.statistics import StudyFilters

router = APIRouter(prefix="/api/studies", tags=["statistics"], responses=ERROR_RESPONSES)

# The report inlines plotly.js and its figures; it may run inline scripts but fetch nothing.
REPORT_CSP = (
    "default-src 'none'; script-src 'unsafe-inline' 'unsafe-eval'; "
    "style-src 'unsafe-inline'; img-src data:; font-src data:; frame-ancestors 'none'"
)


@router.get(
    "/{slug}/statistics",
    summary="Every statistic of the study (JSON), the HTML report, or Tables I-III in LaTeX",
    response_model=None,
    responses={
        200: {
            "description": "the statistics (?format=json), the report (html) or the tables (latex)",
            "content": {
                "application/json": {},
                "text/html": {},
                "application/x-latex": {},
            },
        }
    },
)
def study_statistics(
    db: SessionDep,
    _user: ViewerUser,
    study: StudyDep,
    filters: Annotated[StudyFilters, Query()],
    format: Literal["json", "html", "latex"] = "json",
) -> dict[str, Any] | Response:
    if format == "json":
        # JSON-ready already (json_records, json_safe): no jsonable_encoder walk.
        return JSONResponse(
            statistics_service.study_statistics_for(db, study, **filters.model_dump())
        )
    text = statistics_service.study_report(db, study, format, **filters.model_dump())
    if format == "html":
        return HTMLResponse(text, headers={"Content-Security-Policy": REPORT_CSP})
    return PlainTextResponse(text, media_type="application/x-latex; charset=utf-8")
