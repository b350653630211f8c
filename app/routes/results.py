"""The live results page's data: statistics as HTML tables and plotly figures."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query
from fastapi.responses import JSONResponse

from app.deps import SessionDep, StudyDep, ViewerUser
from app.errors import ERROR_RESPONSES
from app.services.results import ResultFilters, results_view

router = APIRouter(prefix="/api/studies/{slug}", tags=["statistics"], responses=ERROR_RESPONSES)


@router.get(
    "/results",
    summary="The results page's view: the statistics as HTML tables and plotly figures",
    response_model=dict[str, Any],
)
def get_results(
    db: SessionDep,
    _user: ViewerUser,
    study: StudyDep,
    scenario: Annotated[str | None, Query(description="only trials of this scenario")] = None,
    include_aborted: Annotated[bool, Query(description="analyse aborted trials too")] = False,
    exclude_flagged: Annotated[bool, Query(description="leave out flagged responses")] = False,
    allow_stale: Annotated[
        bool,
        Query(
            description="answer at once with the previous numbers (stale: true) while the "
            "new ones are computed; ask again until stale is false"
        ),
    ] = False,
) -> JSONResponse:
    filters = ResultFilters(scenario, include_aborted, exclude_flagged)
    # The view is JSON-ready (plain_json): json.dumps it as it is, without FastAPI's walk of
    # every figure's numbers once more (the live page asks for it after every change).
    return JSONResponse(results_view(db, study, filters, allow_stale=allow_stale))
