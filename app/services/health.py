"""What /healthz reports: the database (reachable, migrated) and each probed component."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import sqlalchemy as sa

from app import __version__
from app.db import current_revision

HealthProbe = Callable[[], Mapping[str, Any]]
"""Reports one component (e.g. the robot bus); ``"ok": False`` makes the server degraded."""


def database_health(engine: sa.Engine, head: str | None) -> dict[str, Any]:
    backend = engine.dialect.name
    try:
        revision = current_revision(engine)
    except sa.exc.SQLAlchemyError as exc:
        return {"ok": False, "backend": backend, "error": exc.__class__.__name__}
    up_to_date = revision == head
    report: dict[str, Any] = {
        "ok": up_to_date,
        "backend": backend,
        "revision": revision,
        "head": head,
        "up_to_date": up_to_date,
    }
    if not up_to_date:
        report["error"] = "database schema is not at the latest migration; run `hcbench migrate`"
    return report


def health_report(
    *, engine: sa.Engine, migration_head: str | None, probes: Mapping[str, HealthProbe]
) -> dict[str, Any]:
    """``status``: down without a migrated database, degraded when a probe is not ok."""
    database = database_health(engine, migration_head)
    components: dict[str, Any] = {"database": database}
    for name, probe in probes.items():
        components[name] = probe()
    if not database["ok"]:
        status = "down"
    elif all(c.get("ok", True) for c in components.values()):
        status = "ok"
    else:
        status = "degraded"
    return {"status": status, "version": __version__, **components}
