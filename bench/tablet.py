"""Tablet submissions against a bare endpoint of the same durability, on SQLite and PostgreSQL.

Each server runs as a real process on 127.0.0.1 pinned to one core, the load client on the
other (``os.sched_setaffinity``), at 1, 10 and 50 tablets at a time. hcbench is measured twice:
``POST /api/tablet/responses`` alone (device token, CSRF, block state, instrument, values, the
response and its 18 answers, the audit event and the block's new state in one transaction),
and the whole tablet flow (``GET /tablet``, ``GET /api/tablet/state``, the POST, the state
again). The yardstick (``bench/_baseline_app.py``) is FastAPI inserting the same response and
18 answers in one transaction: SQLite in WAL mode with ``synchronous=FULL``, or psycopg on
PostgreSQL. Every acknowledged submission is checked stored exactly once, with its 18 answers.
Figures: submissions per second, p50 and p99 latency, the server's CPU per submission (from
/proc), the load average, and each hcbench figure as a ratio of the bare endpoint's.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import statistics
import subprocess
import sys
import tempfile
import time
import uuid
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import httpx
import sqlalchemy as sa
from sqlmodel import Session

from app.db import make_engine, upgrade_database
from app.security import CSRF_COOKIE, CookieSigner, new_csrf_cookie
from app.services import questionnaires, tablets
from bench._process import cpu_seconds, wait_until_idle
from tests import factories
from tests.support.server import (
    LOOPBACK,
    RunningServer,
    free_port,
    server_env,
    stop_server,
    wait_until_healthy as _wait_until_healthy,
)

SECRET = "bench-secret-key-0123456789-abcdefghijklmnopqrstuvwxyz"
CONCURRENCY = (1, 10, 50)
SERVER_CORE, CLIENT_CORE = 0, 1
PG_ADMIN_URL = "postgresql+psycopg://postgres@127.0.0.1:5432/postgres"
ANSWERS_PER_SUBMISSION = 18
WARM_UP = 5  # submissions (and flows) sent first and not counted: imports, caches, pools


# --- preparing the visits -------------------------------------------------------------------


def prepare(url: str, visits: int, *, with_state: bool = True) -> list[dict[str, Any]]:
    """Visits whose first questionnaire is due, each with a paired tablet (and its submission).

    ``with_state`` asks for the state here, so that the job can submit at once; without it
    the load client asks for the state itself (the whole flow).
    """
    upgrade_database(url)
    engine = make_engine(url)
    signer = CookieSigner(SECRET, 3600)
    prepared = []
    with Session(engine, expire_on_commit=False) as db:
        protocol = factories.carton_protocol(target_participants=visits)
        study = factories.make_study(db, slug=f"bench-{uuid.uuid4().hex[:8]}", protocol=protocol)
        for _ in range(visits):
            visit = factories.visit_awaiting_questionnaire(db, study)
            pairing = tablets.create_pairing(db, visit=visit, public_url="http://x", actor=None)
            _device, token = tablets.pair_device(db, code=pairing.code)
            csrf_cookie = new_csrf_cookie()
            job: dict[str, Any] = {
                "cookies": {"hcbench_tablet": token, CSRF_COOKIE: csrf_cookie},
                "headers": {"X-CSRF-Token": signer.csrf_token_for(csrf_cookie)},
            }
            if with_state:
                state = questionnaires.tablet_state(db, study=study, visit=visit)
                job["body"] = submission_body(state["questionnaire"])
            prepared.append(job)
    engine.dispose()
    return prepared


def submission_body(questionnaire: Mapping[str, Any]) -> dict[str, Any]:
    """What the tablet sends once all 18 RoSAS items are answered."""
    return {
        "client_id": questionnaire["client_id"],
        "block_id": questionnaire["block_id"],
        "instrument": "rosas",
        "version": "1",
        "item_order_seed": questionnaire["item_order_seed"],
        "answers": factories.rosas_answers(6),
        "total_time_s": 61.0,
    }


def _bare_jobs(count: int) -> list[dict[str, Any]]:
    body = submission_body({"client_id": "", "block_id": 1, "item_order_seed": 7})
    return [
        {"body": {**body, "client_id": str(uuid.uuid4())}, "headers": {}, "cookies": {}}
        for _ in range(count)
    ]


# --- the servers, pinned to one core -------------------------------------------------------


def _pin_to(core: int) -> None:
    if len(os.sched_getaffinity(0)) > 1:
        os.sched_setaffinity(0, {core})


def _start(command: list[str], env: Mapping[str, str], log_dir: Path) -> RunningServer:
    port = free_port()
    log_path = log_dir / f"server-{port}.log"
    with log_path.open("w") as log:
        process = subprocess.Popen(
            [*command, "--host", LOOPBACK, "--port", str(port)],
            env=dict(env),
            stdout=log,
            stderr=subprocess.STDOUT,
            text=True,
            preexec_fn=lambda: _pin_to(SERVER_CORE),  # before any thread starts
        )
    server = RunningServer(f"http://{LOOPBACK}:{port}", process, log_path)
    try:
        _wait_until_healthy(server)
    except BaseException:
        stop_server(server)
        raise
    return server


@contextlib.contextmanager
def _serving(command: list[str], env: Mapping[str, str], log_dir: Path) -> Iterator[RunningServer]:
    server = _start(command, env, log_dir)
    try:
        wait_until_idle(server.process.pid)
        yield server
    finally:
        stop_server(server)


# --- the load --------------------------------------------------------------------------------


async def _submit(client: httpx.AsyncClient, path: str, job: dict[str, Any]) -> str | None:
    response = await client.post(
        path, json=job["body"], headers=job["headers"], cookies=job["cookies"]
    )
    return job["body"]["client_id"] if response.status_code == 201 else None


async def _flow(client: httpx.AsyncClient, _path: str, job: dict[str, Any]) -> str | None:
    """The tablet's whole round: page, state, submission, the state that follows."""
    cookies, headers = job["cookies"], job["headers"]
    page = await client.get("/tablet", cookies=cookies)
    state = await client.get("/api/tablet/state", cookies=cookies)
    if page.status_code != 200 or state.status_code != 200:
        return None
    body = submission_body(state.json()["questionnaire"])
    submitted = await client.post(
        "/api/tablet/responses", json=body, headers=headers, cookies=cookies
    )
    after = await client.get("/api/tablet/state", cookies=cookies)
    if submitted.status_code != 201 or after.status_code != 200:
        return None
    return body["client_id"]


async def _load(
    server: RunningServer, jobs: list[dict[str, Any]], concurrency: int, step: Any, path: str
) -> dict[str, Any]:
    latencies: list[float] = []
    acknowledged: list[str] = []
    failures = 0
    queue: asyncio.Queue[dict[str, Any]] = asyncio.Queue()
    for job in jobs:
        queue.put_nowait(job)

    async def tablet() -> None:
        nonlocal failures
        async with httpx.AsyncClient(base_url=server.base_url, timeout=60) as client:
            while not queue.empty():
                job = queue.get_nowait()
                started = time.perf_counter()
                client_id = await step(client, path, job)
                latencies.append(time.perf_counter() - started)
                if client_id is None:
                    failures += 1
                else:
                    acknowledged.append(client_id)

    cpu_before = cpu_seconds(server.process.pid)
    started = time.perf_counter()
    await asyncio.gather(*(tablet() for _ in range(concurrency)))
    elapsed = time.perf_counter() - started
    cpu = cpu_seconds(server.process.pid) - cpu_before
    latencies.sort()
    return {
        "concurrency": concurrency,
        "requests": len(latencies),
        "failures": failures,
        "per_second": round(len(latencies) / elapsed, 1),
        "p50_ms": round(statistics.median(latencies) * 1000, 2),
        "p99_ms": round(latencies[min(len(latencies) - 1, int(len(latencies) * 0.99))] * 1000, 2),
        "server_cpu_ms_per_submission": round(cpu / len(latencies) * 1000, 2),
        "server_core_busy": round(cpu / elapsed, 2),
        "load_average_1min": round(os.getloadavg()[0], 2),
        "acknowledged": acknowledged,
    }


def _stored_once(url: str, responses: str, key: str, client_ids: list[str]) -> dict[str, int]:
    """How many acknowledged client ids are stored exactly once, each with its 18 answers."""
    engine = make_engine(url)
    try:
        with engine.connect() as connection:
            rows = connection.execute(
                sa.text(
                    f"SELECT r.client_id, COUNT(DISTINCT r.id), COUNT(a.id) FROM {responses} r "
                    f"LEFT JOIN answers a ON a.{key} = r.id "
                    "WHERE r.client_id IN :ids GROUP BY r.client_id"
                ).bindparams(sa.bindparam("ids", expanding=True)),
                {"ids": client_ids},
            ).all()
    finally:
        engine.dispose()
    once = sum(
        1 for _, copies, answers in rows if copies == 1 and answers == ANSWERS_PER_SUBMISSION
    )
    return {"expected": len(client_ids), "stored_once": once, "not_once": len(client_ids) - once}


def _checked(result: dict[str, Any], url: str, responses: str, key: str) -> dict[str, Any]:
    acknowledged = result.pop("acknowledged")
    result["stored"] = _stored_once(url, responses, key, acknowledged)
    return result


# --- one database backend --------------------------------------------------------------------


def _measure(
    data_dir: Path, hcbench_url: str, bare_url: str, bare_env: Mapping[str, str], per_run: int
) -> dict[str, Any]:
    runs = len(CONCURRENCY)
    submit_jobs = prepare(hcbench_url, per_run * runs + WARM_UP)
    flow_jobs = prepare(hcbench_url, per_run * runs + WARM_UP, with_state=False)
    env = server_env(data_dir, hcbench_url, HCBENCH_SECRET_KEY=SECRET, HCBENCH_LOG_LEVEL="error")
    hcbench_command = [sys.executable, "-m", "app.cli", "serve"]
    submit: list[dict[str, Any]] = []
    flow: list[dict[str, Any]] = []
    with _serving(hcbench_command, env, data_dir) as server:
        path = "/api/tablet/responses"
        asyncio.run(_load(server, submit_jobs[-WARM_UP:], 1, _submit, path))
        asyncio.run(_load(server, flow_jobs[-WARM_UP:], 1, _flow, path))
        for index, concurrency in enumerate(CONCURRENCY):
            batch = slice(index * per_run, (index + 1) * per_run)
            measured = asyncio.run(_load(server, submit_jobs[batch], concurrency, _submit, path))
            submit.append(_checked(measured, hcbench_url, "responses", "response_id"))
            measured = asyncio.run(_load(server, flow_jobs[batch], concurrency, _flow, path))
            flow.append(_checked(measured, hcbench_url, "responses", "response_id"))
    bare_command = [sys.executable, "-m", "uvicorn", "bench._baseline_app:app"]
    bare: list[dict[str, Any]] = []
    with _serving([*bare_command, "--log-level", "error"], {**env, **bare_env}, data_dir) as server:
        asyncio.run(_load(server, _bare_jobs(WARM_UP), 1, _submit, "/responses"))
        for concurrency in CONCURRENCY:
            jobs = _bare_jobs(per_run)
            measured = asyncio.run(_load(server, jobs, concurrency, _submit, "/responses"))
            bare.append(_checked(measured, bare_url, "responses", "response_id"))
    ratios = [
        {
            "concurrency": b["concurrency"],
            "submit_vs_bare": round(s["per_second"] / b["per_second"], 3),
            "flow_vs_bare": round(f["per_second"] / b["per_second"], 3),
            "cpu_submit_vs_bare": round(
                s["server_cpu_ms_per_submission"] / b["server_cpu_ms_per_submission"], 2
            ),
        }
        for s, f, b in zip(submit, flow, bare, strict=True)
    ]
    return {"submit": submit, "flow": flow, "bare": bare, "ratios": ratios}


def _sqlite(per_run: int) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="hcbench-bench-") as tmp:
        data_dir = Path(tmp)
        bare_file = data_dir / "bare.sqlite3"
        return _measure(
            data_dir,
            f"sqlite:///{data_dir / 'hcbench.sqlite3'}",
            f"sqlite:///{bare_file}",
            {"BENCH_DB": str(bare_file)},
            per_run,
        )


def _postgres_answers() -> bool:
    engine = sa.create_engine(PG_ADMIN_URL, connect_args={"connect_timeout": 2})
    try:
        with engine.connect():
            return True
    except sa.exc.OperationalError:
        return False
    finally:
        engine.dispose()


@contextlib.contextmanager
def _scratch_databases(*names: str) -> Iterator[None]:
    admin = sa.create_engine(PG_ADMIN_URL, isolation_level="AUTOCOMMIT")
    try:
        with admin.connect() as connection:
            for name in names:
                connection.execute(sa.text(f'CREATE DATABASE "{name}"'))
        yield
    finally:
        with admin.connect() as connection:
            for name in names:
                connection.execute(sa.text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
        admin.dispose()


def _postgres(per_run: int) -> dict[str, Any]:
    suffix = uuid.uuid4().hex[:8]
    hcbench_db, bare_db = f"bench_hcbench_{suffix}", f"bench_bare_{suffix}"
    base = PG_ADMIN_URL.rsplit("/", 1)[0]
    with (
        _scratch_databases(hcbench_db, bare_db),
        tempfile.TemporaryDirectory(prefix="hcbench-bench-") as tmp,
    ):
        return _measure(
            Path(tmp),
            f"{base}/{hcbench_db}",
            f"{base}/{bare_db}",
            {"BENCH_PG": f"host=127.0.0.1 port=5432 user=postgres dbname={bare_db}"},
            per_run,
        )


def run(quick: bool = False) -> dict[str, Any]:
    per_run = 50 if quick else 100
    previous = os.sched_getaffinity(0)
    _pin_to(CLIENT_CORE)
    try:
        result: dict[str, Any] = {
            "submissions_per_run": per_run,
            "cores": {"server": SERVER_CORE, "client": CLIENT_CORE, "available": len(previous)},
            "sqlite": _sqlite(per_run),
        }
        result["postgresql"] = _postgres(per_run) if _postgres_answers() else None
    finally:
        os.sched_setaffinity(0, previous)
    return result


def report(result: dict[str, Any]) -> list[str]:
    lines = [
        f"{result['submissions_per_run']} submissions per run; server on core "
        f"{result['cores']['server']}, client on core {result['cores']['client']}"
    ]
    for backend in ("sqlite", "postgresql"):
        figures = result.get(backend)
        if figures is None:
            lines.append(f"{backend}: not measured (no server on 127.0.0.1:5432)")
            continue
        lines.append(
            f"{backend}: what  c  subm/s  p50 ms  p99 ms  server CPU ms/subm  core busy  "
            "load avg  stored once"
        )
        for what in ("bare", "submit", "flow"):
            for row in figures[what]:
                stored = row["stored"]
                lines.append(
                    f"  {what:6} {row['concurrency']:3} {row['per_second']:7} {row['p50_ms']:7} "
                    f"{row['p99_ms']:7} {row['server_cpu_ms_per_submission']:8} "
                    f"{row['server_core_busy']:9} {row['load_average_1min']:8} "
                    f"{stored['stored_once']}/{stored['expected']} (failures {row['failures']})"
                )
        for ratio in figures["ratios"]:
            lines.append(
                f"  ratio at c={ratio['concurrency']}: submit/bare {ratio['submit_vs_bare']}, "
                f"flow/bare {ratio['flow_vs_bare']}, CPU per submission submit/bare "
                f"x{ratio['cpu_submit_vs_bare']}"
            )
    return lines


if __name__ == "__main__":
    import json

    measured = run(quick="--quick" in sys.argv)
    print("\n".join(report(measured)))
    Path(os.environ.get("BENCH_OUT", "/dev/null")).write_text(json.dumps(measured, indent=2))
