"""The sessions monitor: every visit of a study on one live page, and the API it reads."""

from __future__ import annotations

from datetime import datetime

from fastapi import APIRouter, Request
from fastapi.responses import Response
from pydantic import BaseModel, Field
from pydantic_core import to_json

from app.deps import PageUser, SessionDep, SettingsDep, StudyDep, ViewerUser
from app.errors import ERROR_RESPONSES
from app.services.monitor import MonitorRow, monitor_rows
from app.services.studies import conditions_by_id
from app.templating import condition_style, render
from hcbench_wire.clock import utcnow

api = APIRouter(prefix="/api/studies/{slug}", tags=["live"], responses=ERROR_RESPONSES)
router = APIRouter(tags=["pages"], include_in_schema=False)


class StudyMonitor(BaseModel):
    study: str
    server_time: datetime = Field(description="the server's clock, for the time-in-block timers")
    rows: list[MonitorRow] = Field(description="one per visit, in the order they were planned")


@api.get(
    "/monitor",
    summary="Every visit of the study now: block, trial, robot, tablet, last event",
    response_model=StudyMonitor,
)
def get_monitor(
    db: SessionDep, settings: SettingsDep, _user: ViewerUser, study: StudyDep
) -> Response:
    now = utcnow()
    rows = monitor_rows(db, study, now=now, offline_after_s=settings.robot_offline_after_s)
    # The rows are plain dicts with the models' fields in their order, encoded by pydantic in
    # one pass: the same bytes as ``StudyMonitor(...).model_dump_json()`` without building and
    # validating the ~10,000 models of 2,000 visits (tests/app/services/test_monitor.py
    # compares them), and the page re-fetches this after every live event. Returned as a
    # model, FastAPI would also validate every row again; ``response_model`` keeps the schema.
    body = to_json({"study": study.slug, "server_time": now, "rows": rows})
    return Response(body, media_type="application/json")


@router.get("/studies/{slug}/monitor")
def monitor_page(request: Request, db: SessionDep, user: PageUser, study: StudyDep) -> Response:
    codes = [c.code for c in conditions_by_id(db, study).values()]
    styles = {code: condition_style(code, codes) for code in codes}
    return render(request, "monitor.html", {"study": study, "condition_styles": styles}, user=user)
