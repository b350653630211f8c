"""The benchmark pages: the list (and a create form), and one benchmark, live (issue 18).

The pages are shells: their script (static/js/benchmark.js) reads and changes everything
through the benchmarks API, which says why it refuses a change.
"""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Request
from fastapi.responses import Response
from sqlmodel import Session

from app.deps import BenchmarkDep, PageUser, SessionDep
from app.routes.pages import can_write
from app.services import (
    benchmarks as benchmark_service,
    protocols as protocol_service,
    studies as study_service,
)
from app.templating import render

router = APIRouter(tags=["pages"], include_in_schema=False)


@router.get("/benchmarks")
def benchmarks_page(request: Request, db: SessionDep, user: PageUser) -> Response:
    context = {
        "benchmarks": [
            benchmark_service.benchmark_public(db, b) for b in benchmark_service.list_benchmarks(db)
        ],
        "can_write": can_write(user),
    }
    return render(request, "benchmarks.html", context, user=user)


@router.get("/benchmarks/{slug}")
def benchmark_page(
    request: Request, db: SessionDep, user: PageUser, benchmark: BenchmarkDep
) -> Response:
    from plotly import __version__ as plotly_version

    context = {
        "benchmark": benchmark_service.benchmark_public(db, benchmark),
        "studies": _study_choices(db),
        "can_write": can_write(user),
        "plotly_version": plotly_version,
    }
    return render(request, "benchmark.html", context, user=user)


def _study_choices(db: Session) -> list[dict[str, Any]]:
    """This server's studies with their conditions and scenarios: the add form and the filters.

    Archived studies are listed too: their data stay readable, so a benchmark may pool them.
    """
    return [
        {
            "slug": study.slug,
            "name": study.name,
            "archived": study.archived_at is not None,
            "conditions": [
                {"code": c.code, "label": c.label, "kind": c.kind}
                for c in study_service.study_conditions(db, study)
            ],
            "scenarios": [s.code for s in protocol_service.study_protocol(study).scenarios],
        }
        for study in study_service.list_studies(db, archived="include")
    ]
