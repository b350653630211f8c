"""Where a tablet submission's CPU goes: cProfile over a few hundred submissions, in-process.

``python -m bench._submit_profile [N] [--flow]`` drives the real app (middleware,
dependencies, route, services) through ASGI in this process: N submissions, or with
``--flow`` N tablet rounds (page, state, submission, state). Half are timed without the
profiler (CPU per request, mean and median), half are profiled. FastAPI's thread-pool hop is
replaced by a direct call, so that cProfile (which follows one thread) sees the sync endpoint
and its dependencies; the hop itself is measured by the HTTP benchmark (bench/tablet.py). A
SQLAlchemy listener counts the statements and commits of each request. Under
``valgrind --tool=callgrind --instr-atstart=no`` with BENCH_CALLGRIND=1 the unprofiled half's
instructions are counted (a figure a busy machine does not change).
"""

from __future__ import annotations

import asyncio
import cProfile
import io
import os
import pstats
import statistics
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path
from typing import Any

import httpx
import sqlalchemy as sa

PARTS = {
    # part of the request path -> functions whose cumulative time is that part
    "FastAPI route matching": ("_match",),
    "FastAPI dependency solving (incl. the deps below)": ("solve_dependencies",),
    "device token + visit + study + CSRF (deps)": ("get_tablet_visit",),
    "body parsing + validation": ("request_body_to_args", "_validate_json_body", "json"),
    "submit_response (service)": ("submit_response",),
    "- block's new state (sessions)": ("record_questionnaire_submitted",),
    "- audit events": ("record_event", "insert_events"),
    "- ORM unit-of-work flushes": ("_flush",),
    "- commit": ("commit",),
    "events published": ("_visit_changed",),
    "ack serialisation": ("serialize_response", "render"),
    "flow: GET /tablet page": ("tablet_page",),
    "flow: GET /api/tablet/state": ("state",),
}


def _inline_threadpool() -> None:
    """Run sync endpoints and dependencies on the calling thread (so cProfile sees them)."""
    import fastapi.dependencies.utils as dep_utils
    import fastapi.routing as routing

    async def inline(func: Any, *args: Any, **kwargs: Any) -> Any:
        return func(*args, **kwargs)

    routing.run_in_threadpool = inline  # type: ignore[assignment]
    dep_utils.run_in_threadpool = inline  # type: ignore[assignment]


def profile(
    submissions: int = 300, database_url: str | None = None, *, flow: bool = False
) -> dict[str, Any]:
    """Half the submissions (or flows) timed without the profiler, then half profiled.

    ``flow`` drives the tablet's whole round (``GET /tablet``, the state, the submission, the
    state again) instead of the submission alone.
    """
    from app.config import Settings
    from app.main import create_app
    from bench.tablet import SECRET, prepare

    with tempfile.TemporaryDirectory(prefix="hcbench-profile-") as tmp:
        data_dir = Path(tmp)
        url = database_url or f"sqlite:///{data_dir / 'hcbench.sqlite3'}"
        jobs = prepare(url, submissions, with_state=not flow)
        settings = Settings(
            data_dir=data_dir,
            database_url=url,
            secret_key=SECRET,
            zenoh_enabled=False,
            log_level="error",
        )
        app = create_app(settings)
        _inline_threadpool()
        step = _flow if flow else _submit
        counts: list[Counter[str]] = []
        each: list[float] = []  # CPU of each unprofiled one (the median resists a busy machine)

        async def drive() -> tuple[cProfile.Profile, float, int, float, int]:
            async with app.router.lifespan_context(app):
                engine: sa.Engine = app.state.engine
                current: Counter[str] = Counter()

                def count(_conn: Any, _cursor: Any, statement: str, *_args: Any) -> None:
                    current[statement.split(None, 1)[0].upper()] += 1

                def count_commit(_conn: Any) -> None:
                    current["COMMIT"] += 1

                sa.event.listen(engine, "before_cursor_execute", count)
                sa.event.listen(engine, "commit", count_commit)
                transport = httpx.ASGITransport(app=app)
                # CPU time, not wall time: fsync waits are the disk's, not the request path's.
                profiler = cProfile.Profile(time.process_time)
                async with httpx.AsyncClient(
                    transport=transport, base_url="http://127.0.0.1"
                ) as client:
                    # One warm-up submission outside the figures (first-use imports, caches).
                    await step(client, jobs.pop())
                    plain, profiled = jobs[: len(jobs) // 2], jobs[len(jobs) // 2 :]
                    _callgrind("on")
                    cpu_started = time.process_time()
                    for job in plain:
                        started = time.thread_time()
                        await step(client, job)
                        each.append(time.thread_time() - started)
                    plain_cpu = time.process_time() - cpu_started
                    _callgrind("off")
                    cpu_started = time.process_time()
                    for job in profiled:
                        current.clear()
                        profiler.enable()
                        await step(client, job)
                        profiler.disable()
                        counts.append(Counter(current))
                    cpu = time.process_time() - cpu_started
                return profiler, cpu, len(profiled), plain_cpu, len(plain)

        profiler, cpu_s, n, plain_cpu_s, n_plain = asyncio.run(drive())
    if dump := os.environ.get("BENCH_PROFILE_OUT"):
        profiler.dump_stats(dump)  # for pstats: callers, callees
    stats = pstats.Stats(profiler)
    per_part = {}
    for part, names in PARTS.items():
        total = 0.0
        for (_file, _line, name), (_cc, _nc, _tt, ct, _callers) in stats.stats.items():  # type: ignore[attr-defined]
            if name in names:
                total = max(total, ct)  # the outermost of recursive or nested calls
        per_part[part] = round(total / n * 1000, 3)
    text = io.StringIO()
    listing = pstats.Stats(profiler, stream=text)
    listing.sort_stats("cumulative").print_stats(r"app/|sqlalchemy/orm/session|pydantic|json", 60)
    listing.sort_stats("tottime").print_stats(25)
    statements = sum(counts, Counter())
    what = "flow" if flow else "submission"
    return {
        "measured": what,
        f"{what}s": n_plain + n,
        "load_average_1min": round(os.getloadavg()[0], 2),
        f"cpu_ms_per_{what}_no_profiler": round(plain_cpu_s / n_plain * 1000, 2),
        f"cpu_ms_per_{what}_no_profiler_median": round(statistics.median(each) * 1000, 2),
        f"cpu_ms_per_{what}_incl_profiler": round(cpu_s / n * 1000, 2),
        f"statements_per_{what}": {k: v / n for k, v in sorted(statements.items())},
        "ms_per_part_profiled": per_part,
        "top": text.getvalue(),
    }


def _callgrind(state: str) -> None:
    """Under ``valgrind --tool=callgrind --instr-atstart=no`` (BENCH_CALLGRIND=1): count the
    instructions of the unprofiled half only, a figure a busy machine does not change."""
    if os.environ.get("BENCH_CALLGRIND"):
        subprocess.run(["callgrind_control", "-i", state, str(os.getpid())], check=True)


async def _submit(client: httpx.AsyncClient, job: dict[str, Any]) -> None:
    response = await client.post(
        "/api/tablet/responses", json=job["body"], headers=job["headers"], cookies=job["cookies"]
    )
    if response.status_code != 201:
        raise RuntimeError(f"submission refused: {response.status_code} {response.text}")


async def _flow(client: httpx.AsyncClient, job: dict[str, Any]) -> None:
    """The tablet's whole round, as bench/tablet.py drives it."""
    from bench.tablet import submission_body

    cookies = job["cookies"]
    page = await client.get("/tablet", cookies=cookies)
    state = await client.get("/api/tablet/state", cookies=cookies)
    if page.status_code != 200 or state.status_code != 200:
        raise RuntimeError(f"page or state refused: {page.status_code} {state.status_code}")
    await _submit(client, {**job, "body": submission_body(state.json()["questionnaire"])})
    after = await client.get("/api/tablet/state", cookies=cookies)
    if after.status_code != 200 or after.json()["state"] == "questionnaire":
        raise RuntimeError(f"state after the submission: {after.status_code} {after.text}")


if __name__ == "__main__":
    args = [a for a in sys.argv[1:] if a != "--flow"]
    n = int(args[0]) if args else 300
    result = profile(n, os.environ.get("BENCH_DATABASE_URL"), flow="--flow" in sys.argv[1:])
    top = result.pop("top")
    for key, value in result.items():
        print(f"{key}: {value}")
    print(top)
