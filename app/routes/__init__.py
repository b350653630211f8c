"""Routers, one per resource or audience; `include_routers` is the one list of them."""

from __future__ import annotations

from fastapi import FastAPI

from app.routes import (
    account_pages,
    audit,
    audit_pages,
    auth,
    benchmark_pages,
    benchmarks,
    data_pages,
    dependence_models,
    exports,
    health,
    live,
    metrics,
    monitor,
    pages,
    participants,
    protocol_pages,
    protocols,
    quality,
    questionnaires,
    response_pages,
    results,
    robots,
    ros_bags,
    schemas,
    sessions,
    statistics,
    studies,
    tablet,
    users,
    vendor,
)


def include_routers(app: FastAPI) -> None:
    # FastAPI tries the routes in this order: the tablet's come first, as its requests are
    # the most frequent (a submission matched 14th spent 2 ms of its CPU on matching).
    app.include_router(tablet.router)
    app.include_router(tablet.pages)
    app.include_router(health.router)
    app.include_router(auth.pages)
    app.include_router(auth.api)
    app.include_router(users.router)
    app.include_router(account_pages.router)
    app.include_router(studies.router)
    app.include_router(audit.router)
    app.include_router(audit_pages.router)
    app.include_router(protocols.router)
    app.include_router(protocol_pages.router)
    app.include_router(participants.router)
    app.include_router(sessions.router)
    app.include_router(questionnaires.router)
    app.include_router(live.router)
    app.include_router(monitor.api)
    app.include_router(monitor.router)
    app.include_router(metrics.router)
    app.include_router(statistics.router)
    app.include_router(benchmarks.router)
    app.include_router(dependence_models.router)
    app.include_router(exports.router)
    app.include_router(robots.router)
    app.include_router(ros_bags.router)
    app.include_router(schemas.router)
    app.include_router(results.router)
    app.include_router(quality.api)
    app.include_router(quality.pages)
    app.include_router(data_pages.router)
    app.include_router(vendor.router)
    app.include_router(response_pages.router)
    app.include_router(benchmark_pages.router)
    app.include_router(pages.router)
