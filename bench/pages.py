"""Every page and listing at 20 and 2,000 participants, beside a static page of the same size.

For each size a migrated SQLite database gets a carton-task study filled with
:func:`analysis.synthetic.synthetic_study` written through the models (not timed), a viewer
account and an API token. A real ``hcbench serve`` answers, one request at a time over
loopback, each page the experimenter opens (studies, study, console, results, responses,
monitor, data, audit) and each listing a script reads (participants, sessions, responses,
robot summaries): two requests to warm up, then the median of ``REQUESTS`` of

* ``client ms``: request to the last byte of the answer, measured by the client;
* ``server ms``: the server's own time until the answer starts (its ``Server-Timing`` header);
* ``CPU ms``: the server process's CPU time (user + system, from ``/proc``) over the measured
  requests, per request: unlike the two times it hardly grows when other work shares the
  machine, so it is the figure to hold against the targets on a busy machine.

The baseline, in the same run: ``bench/_baseline_pages.py``'s ``GET /page`` (a bare FastAPI
endpoint answering a static HTML page) asked for a page of the same number of bytes as each
hcbench answer, so ``ratio`` is hcbench's client time over the bare endpoint's.

Target (issue 17): server time <= 50 ms at 20 participants and <= 200 ms at 2,000 on a quiet
machine, with pagination where a list can grow.
"""

from __future__ import annotations

import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx
from sqlmodel import Session, col, select

from analysis.synthetic import synthetic_study
from app.db import make_engine, upgrade_database
from app.models import StudySession
from app.models.study import StudyCreate
from app.services.frame_writer import write_synthetic_study
from app.services.studies import create_study
from bench._process import cpu_seconds, wait_until_idle
from tests.support.server import (
    LOOPBACK,
    create_token_in_process,
    free_port,
    running_server,
    server_env,
)
from tests.support.waiting import wait_until

SLUG = "bench"
USER = "bench"
PASSWORD = "bench-password-0123456789"
REQUESTS = 7
WARM_UP = 2
TARGET_MS = {20: 50.0, 2_000: 200.0}
BASELINE_START_TIMEOUT_S = 60.0
SERVER_TIMING = re.compile(r"app;dur=([0-9.]+)")


def targets(console_session_id: int) -> list[tuple[str, str]]:
    """(name, path) of every page and listing measured."""
    study = f"/studies/{SLUG}"
    api = f"/api/studies/{SLUG}"
    return [
        ("studies page", "/"),
        ("study page", study),
        ("console page", f"{study}/sessions/{console_session_id}"),
        ("results page", f"{study}/results"),
        ("results view (API, cached)", f"{api}/results"),
        ("responses page", f"{study}/responses"),
        ("monitor page", f"{study}/monitor"),
        ("data page", f"{study}/data"),
        ("audit page", "/audit"),
        ("studies (API)", "/api/studies"),
        ("participants (API)", f"{api}/participants"),
        ("sessions (API)", f"{api}/sessions"),
        ("responses (API)", f"{api}/responses"),
        ("robot summaries (API)", f"/api/robot-summaries?study={SLUG}"),
        ("monitor (API)", f"{api}/monitor"),
    ]


def run(quick: bool = False) -> dict[str, Any]:
    sizes = (20, 200) if quick else (20, 2_000)
    return {
        "sizes": [_one_size(n) for n in sizes],
        "target_ms": TARGET_MS,
        "requests": REQUESTS,
        "load_average": os.getloadavg(),
    }


def _one_size(n: int) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="hcbench-bench-pages-") as tmp:
        data_dir = Path(tmp)
        url = f"sqlite:///{data_dir / 'hcbench.sqlite3'}"
        upgrade_database(url)
        engine = make_engine(url)
        with Session(engine) as session:
            record = create_study(
                session, study_create=StudyCreate(slug=SLUG, template="carton-task"), actor=None
            )
            write_synthetic_study(session, study=record, generated=synthetic_study(n, seed=7))
            session.commit()
            console_session_id = session.exec(
                select(StudySession.id).order_by(col(StudySession.id))
            ).first()
        engine.dispose()
        env = server_env(data_dir, url, HCBENCH_LOG_LEVEL="error")
        subprocess.run(
            [sys.executable, "-m", "app.cli", "create-user", USER, "--role", "experimenter",
             "--password-stdin"],
            input=PASSWORD, env=env, check=True, capture_output=True, text=True,
        )  # fmt: skip
        token = create_token_in_process(env, USER, "bench-pages")
        headers = {"Authorization": f"Bearer {token}"}
        load_before = os.getloadavg()[0]
        with (
            running_server(env, data_dir) as server,
            httpx.Client(base_url=server.base_url, headers=headers, timeout=120) as client,
        ):
            # Not before the warm-up thread's import of the statistics stack is done: it used
            # to land on the first size's pages (20 participants), as CPU and latency.
            wait_until_idle(server.process.pid)
            rows = [
                {"name": name, "path": path, **_measure(client, path, server.process.pid)}
                for name, path in targets(console_session_id or 1)
            ]
        with _baseline_server() as base_url, httpx.Client(base_url=base_url) as client:
            for row in rows:
                row["baseline"] = _measure(client, f"/page?size={row['bytes']}")
                row["ratio"] = round(row["client_ms"] / row["baseline"]["client_ms"], 1)
    return {"participants": n, "load_average_1m": (load_before, os.getloadavg()[0]), "rows": rows}


def _measure(client: httpx.Client, path: str, pid: int | None = None) -> dict[str, Any]:
    client_ms: list[float] = []
    server_ms: list[float] = []
    answer = None
    cpu_before = 0.0
    for attempt in range(WARM_UP + REQUESTS):
        if attempt == WARM_UP and pid is not None:
            cpu_before = cpu_seconds(pid)
        started = time.perf_counter()
        answer = client.get(path)
        elapsed = (time.perf_counter() - started) * 1000
        if answer.status_code != 200:
            raise RuntimeError(f"GET {path}: {answer.status_code} {answer.text[:300]}")
        if attempt < WARM_UP:
            continue
        client_ms.append(elapsed)
        timing = SERVER_TIMING.search(answer.headers.get("server-timing", ""))
        if timing:
            server_ms.append(float(timing.group(1)))
    assert answer is not None
    cpu_ms = (cpu_seconds(pid) - cpu_before) * 1000 / REQUESTS if pid is not None else None
    return {
        "cpu_ms": None if cpu_ms is None else round(cpu_ms, 1),
        "client_ms": round(statistics.median(client_ms), 2),
        "server_ms": round(statistics.median(server_ms), 2) if server_ms else None,
        "bytes": len(answer.content),
        "rows": answer.headers.get("x-total-count"),
    }


class _baseline_server:
    """``bench/_baseline_pages.py`` under uvicorn on a free loopback port."""

    def __init__(self) -> None:
        self.port = free_port()

    def __enter__(self) -> str:
        self.process = subprocess.Popen(
            [sys.executable, "-m", "uvicorn", "bench._baseline_pages:app", "--host", LOOPBACK,
             "--port", str(self.port), "--log-level", "error"],
        )  # fmt: skip
        base_url = f"http://{LOOPBACK}:{self.port}"

        def healthy() -> bool:
            try:
                return httpx.get(f"{base_url}/healthz", timeout=1).status_code == 200
            except httpx.TransportError:
                return False

        wait_until(healthy, timeout_s=BASELINE_START_TIMEOUT_S, what="the baseline app")
        return base_url

    def __exit__(self, *_exc: object) -> None:
        self.process.terminate()
        self.process.wait(timeout=10)


def report(result: dict[str, Any]) -> list[str]:
    lines = []
    for size in result["sizes"]:
        n = size["participants"]
        target = result["target_ms"].get(n)
        load = ", ".join(f"{x:.2f}" for x in size["load_average_1m"])
        lines += [
            f"\n{n:,} participants (load average 1 min before/after: {load}; "
            f"median of {result['requests']})",
            "| page or listing | total rows | KB | CPU ms | server ms | client ms | bare page ms "
            "| ratio |",
            "|---|---:|---:|---:|---:|---:|---:|---:|",
        ]
        for row in size["rows"]:
            server = "-" if row["server_ms"] is None else f"{row['server_ms']:.1f}"
            over = (
                " **over**"
                if target and row["server_ms"] is not None and row["server_ms"] > target
                else ""
            )
            lines.append(
                f"| {row['name']} | {row['rows'] or ''} | {row['bytes'] / 1000:.1f} "
                f"| {row['cpu_ms']} | {server}{over} | {row['client_ms']:.1f} "
                f"| {row['baseline']['client_ms']:.1f} | {row['ratio']}x |"
            )
        if target:
            for figure in ("server_ms", "cpu_ms"):
                worst = max(size["rows"], key=lambda r, f=figure: r[f] or 0)
                verdict = "meets" if (worst[figure] or 0) <= target else "MISSES"
                over = [r["name"] for r in size["rows"] if (r[figure] or 0) > target]
                lines.append(
                    f"slowest by {figure.replace('_', ' ')}: {worst['name']} {worst[figure]} "
                    f"({verdict} the <= {target:.0f} ms target; over: {', '.join(over) or 'none'})"
                )
    return lines
