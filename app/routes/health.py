"""Liveness and readiness: is the database reachable and migrated?"""

from __future__ import annotations

from fastapi import APIRouter
from fastapi.responses import JSONResponse

from app import __version__
from app.deps import EngineDep, HealthProbesDep, MigrationHeadDep
from app.services.health import health_report

router = APIRouter(tags=["health"])


@router.get("/healthz", summary="Health of the server, its database and its bus")
def healthz(
    engine: EngineDep, migration_head: MigrationHeadDep, probes: HealthProbesDep
) -> JSONResponse:
    report = health_report(engine=engine, migration_head=migration_head, probes=probes)
    return JSONResponse(report, status_code=200 if report["status"] != "down" else 503)


@router.get("/api/version", summary="The server's version")
def api_version() -> dict[str, str]:
    return {"version": __version__}
