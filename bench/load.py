"""Mixed load: N tablets answering questionnaires while M robots publish telemetry at 20 Hz and
a summary at the end of each run, against a real server; beside a bare baseline, same run.

hcbench runs as a real `hcbench serve` process (SQLite, WAL, `synchronous=FULL`, Zenoh peer
listening on a loopback port, multicast scouting off). The load runs here: tablets are asyncio
tasks with httpx (each reads `GET /api/tablet/state`, then posts its RoSAS answers, retrying
until acknowledged), robots are threads with a real Zenoh session each (telemetry at 20 Hz,
then a summary resent until its ack arrives). The baseline is the same load against
`bench/_baseline_app.py` (`GET /healthz`, `POST /insert`: one insert of the same body) and a
raw Zenoh subscriber that acks each summary at once without storing it.

The flood comparison: the same tablet submissions against one real server, first with no
robot traffic, then while ``FLOOD_PUBLISHERS`` Zenoh sessions (in a spawned process, so they
share no interpreter lock with the tablets) publish telemetry as fast as they can with
congestion control DROP: valid messages for distinct robot ids and, one in ten, "not json".
Every acknowledged submission is checked in the database: stored exactly once.

Bounded: at most ``TABLETS`` submissions, ``ROBOTS`` x ``RUNS`` summaries and a deadline.
"""

from __future__ import annotations

import asyncio
import json
import multiprocessing as mp
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path
from typing import Any

import httpx
import sqlalchemy as sa
import zenoh

from app.db import make_engine, upgrade_database
from hcbench_wire.keys import RobotKeys
from hcbench_wire.zenoh_config import open_session
from tests.support.bus import loopback_endpoint
from tests.support.load import (
    SUBMIT_PATH,
    SimulatedRobot,
    TabletJob,
    Tally,
    percentile,
    prepare_tablets,
    submit_until_acknowledged,
)
from tests.support.server import LOOPBACK, free_port, running_server, server_env

SECRET = "bench-secret-key-0123456789-abcdefghijklmnopqrstuvwxyz"
DEADLINE_S = 300
FLOOD_PUBLISHERS = 4
FLOOD_ROBOT_IDS = 200
FLOOD_INVALID_EVERY = 10


def bus_server_env(data_dir: Path, url: str, endpoint: str, **settings: str) -> dict[str, str]:
    """A bench server's environment: quiet logs and a Zenoh peer listening on ``endpoint``."""
    return server_env(
        data_dir,
        url,
        HCBENCH_SECRET_KEY=SECRET,
        HCBENCH_LOG_LEVEL="error",
        HCBENCH_ZENOH_ENABLED="true",
        HCBENCH_ZENOH_LISTEN=endpoint,
        **settings,
    )


async def _tablets(
    base_url: str,
    jobs: list[TabletJob],
    *,
    concurrency: int,
    tally: Tally,
    state_path: str,
    submit_path: str,
) -> float:
    """Every job reads the state, then submits until acknowledged; returns the seconds taken."""
    queue: asyncio.Queue[TabletJob] = asyncio.Queue()
    for job in jobs:
        queue.put_nowait(job)

    async def timed(client: httpx.AsyncClient, route: str, method: str, **kwargs: Any) -> int:
        started = time.perf_counter()
        response = await client.request(method, route, **kwargs)
        tally.record(f"{method} {route}", time.perf_counter() - started)
        tally.statuses[response.status_code] = tally.statuses.get(response.status_code, 0) + 1
        return response.status_code

    async def tablet() -> None:
        async with httpx.AsyncClient(base_url=base_url, timeout=30) as client:
            while not queue.empty():
                job = queue.get_nowait()
                headers = {**job.headers, **job.cookie}
                await timed(client, state_path, "GET", headers=headers)
                while (
                    await timed(client, submit_path, "POST", json=job.body, headers=headers) >= 500
                ):
                    tally.retries += 1

    started = time.perf_counter()
    await asyncio.gather(*(tablet() for _ in range(concurrency)))
    return time.perf_counter() - started


class RawAcker:
    """The Zenoh baseline: acks every summary at once, storing nothing."""

    def __init__(self, endpoint: str) -> None:
        self.keys = RobotKeys("hcbench")
        self.session = open_session(listen=[endpoint])
        self.subscriber = self.session.declare_subscriber(
            self.keys.every("summary"), self._on_summary
        )

    def _on_summary(self, sample: zenoh.Sample) -> None:
        document = json.loads(sample.payload.to_bytes())
        robot_id = str(sample.key_expr).split("/")[2]
        ack = {
            "schema": "hcbench.ack/1",
            "message_id": document.get("message_id"),
            "robot_id": robot_id,
            "outcome": "stored",
            "status": "unassigned",
            "summary_id": 1,
            "trial_id": None,
            "reason": None,
        }
        self.session.put(self.keys.key(robot_id, "ack"), json.dumps(ack))

    def close(self) -> None:
        self.subscriber.undeclare()
        self.session.close()


def _mixed_load(
    base_url: str,
    endpoint: str,
    jobs: list[TabletJob],
    *,
    robots: int,
    runs: int,
    run_s: float,
    concurrency: int,
    state_path: str,
    submit_path: str,
) -> dict[str, Any]:
    tally = Tally()
    deadline = time.monotonic() + DEADLINE_S
    fleet = [
        SimulatedRobot(
            f"robot-{index}",
            endpoint,
            runs=runs,
            run_s=run_s,
            telemetry_hz=20,
            tally=tally,
            deadline=deadline,
        )
        for index in range(robots)
    ]
    started = time.perf_counter()
    for robot in fleet:
        robot.start()
    tablet_s = asyncio.run(
        _tablets(
            base_url,
            jobs,
            concurrency=concurrency,
            tally=tally,
            state_path=state_path,
            submit_path=submit_path,
        )
    )
    for robot in fleet:
        robot.join(timeout=max(1.0, deadline - time.monotonic()))
        if robot.error is not None:
            raise robot.error
    robots_s = time.perf_counter() - started
    routes = {}
    for route, samples in sorted(tally.latencies.items()):
        seconds = tablet_s if route.startswith(("GET", "POST")) else robots_s
        routes[route] = {
            "count": len(samples),
            "per_second": round(len(samples) / seconds, 1),
            "p50_ms": round(percentile(samples, 0.5) * 1000, 2),
            "p99_ms": round(percentile(samples, 0.99) * 1000, 2),
        }
    telemetry = sum(robot.telemetry_sent for robot in fleet)
    return {
        "routes": routes,
        "statuses": tally.statuses,
        "retries": tally.retries,
        "telemetry_sent": telemetry,
        "telemetry_per_second": round(telemetry / robots_s, 1),
        "summaries_acked": sum(1 for m in tally.acknowledged if m),
        "seconds": round(robots_s, 2),
    }


def run(quick: bool = False) -> dict[str, Any]:
    tablets = 30 if quick else 120
    robots = 2 if quick else 6
    runs = 2 if quick else 5
    run_s = 1.0 if quick else 2.0
    concurrency = 8 if quick else 16
    with tempfile.TemporaryDirectory(prefix="hcbench-load-") as tmp:
        data_dir = Path(tmp)
        url = f"sqlite:///{data_dir / 'hcbench.sqlite3'}"
        upgrade_database(url)
        jobs = prepare_tablets(url, SECRET, tablets, "load")
        endpoint = loopback_endpoint()
        env = bus_server_env(data_dir, url, endpoint)
        with running_server(env, data_dir) as server:
            hcbench = _mixed_load(
                server.base_url,
                endpoint,
                jobs,
                robots=robots,
                runs=runs,
                run_s=run_s,
                concurrency=concurrency,
                state_path="/api/tablet/state",
                submit_path="/api/tablet/responses",
            )
            health = httpx.get(f"{server.base_url}/healthz", timeout=10).json()
            hcbench["stored"] = stored_once(url, [job.client_id for job in jobs])
        hcbench["server_bus_counters"] = health["bus"]["counters"]
        hcbench["server_load"] = health["bus"]["load"]
        baseline = _baseline(data_dir, env, jobs, robots, runs, run_s, concurrency)
        flood = flood_comparison(data_dir / "flood", tablets=tablets, concurrency=concurrency)
    submit = hcbench["routes"]["POST /api/tablet/responses"]
    insert = baseline["routes"]["POST /insert"]
    ack, raw_ack = (r["routes"]["zenoh summary -> ack"] for r in (hcbench, baseline))
    return {
        "tablets": tablets,
        "concurrency": concurrency,
        "robots": robots,
        "runs_per_robot": runs,
        "run_s": run_s,
        "hcbench": hcbench,
        "baseline": baseline,
        "submit_throughput_ratio": round(submit["per_second"] / insert["per_second"], 3),
        "submit_p50_ratio": round(submit["p50_ms"] / insert["p50_ms"], 2),
        "ack_p50_ratio": round(ack["p50_ms"] / raw_ack["p50_ms"], 2),
        "flood": flood,
    }


def _baseline(
    data_dir: Path,
    env: dict[str, str],
    jobs: list[TabletJob],
    robots: int,
    runs: int,
    run_s: float,
    concurrency: int,
) -> dict[str, Any]:
    port = free_port()
    baseline_env = {**env, "BENCH_DB": str(data_dir / "baseline.sqlite3")}
    process = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "uvicorn",
            "bench._baseline_app:app",
            "--host",
            LOOPBACK,
            "--port",
            str(port),
            "--log-level",
            "error",
        ],
        env=baseline_env,
    )
    endpoint = loopback_endpoint()
    acker = RawAcker(endpoint)
    fresh = [TabletJob({}, {}, {**job.body, "client_id": str(uuid.uuid4())}) for job in jobs]
    try:
        _wait_for(f"http://{LOOPBACK}:{port}/healthz")
        return _mixed_load(
            f"http://{LOOPBACK}:{port}",
            endpoint,
            fresh,
            robots=robots,
            runs=runs,
            run_s=run_s,
            concurrency=concurrency,
            state_path="/healthz",
            submit_path="/insert",
        )
    finally:
        acker.close()
        process.terminate()
        process.wait(timeout=10)


def _wait_for(url: str, timeout_s: float = 30) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            if httpx.get(url, timeout=1).status_code == 200:
                return
        except httpx.TransportError:
            time.sleep(0.1)
    raise RuntimeError(f"{url} did not answer within {timeout_s}s")


# --------------------------------------------------------------------------------------------
# Tablet submissions with and without a telemetry flood
# --------------------------------------------------------------------------------------------


def process_memory(pid: int) -> dict[str, float]:
    """VmRSS and VmHWM (peak) of a process, in MB, from /proc/<pid>/status."""
    figures = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        name, _, value = line.partition(":")
        if name in ("VmRSS", "VmHWM"):
            figures[name] = round(int(value.split()[0]) / 1024, 1)
    return {"rss_mb": figures.get("VmRSS", float("nan")), "peak_mb": figures.get("VmHWM", 0.0)}


def stored_once(database_url: str, client_ids: list[str]) -> dict[str, int]:
    """How many of these client ids have exactly one stored response, and how many not."""
    engine = make_engine(database_url)
    try:
        with engine.connect() as connection:
            rows = connection.execute(
                sa.text("SELECT client_id, count(*) FROM responses GROUP BY client_id")
            ).all()
    finally:
        engine.dispose()
    counts = {str(client_id): count for client_id, count in rows}
    once = sum(1 for c in client_ids if counts.get(c) == 1)
    return {"expected": len(client_ids), "stored_once": once, "not_once": len(client_ids) - once}


def _flood(endpoint: str, publishers: int, stop: Any, sent: Any, deadline_s: float) -> None:
    """In a spawned process: ``publishers`` Zenoh sessions publishing telemetry flat out
    (congestion control DROP) until ``stop`` is set; ``sent`` receives (valid, invalid)."""
    import threading

    from hcbench_wire.zenoh_config import close_quietly

    keys = RobotKeys("hcbench")
    end = time.monotonic() + deadline_s
    totals: list[tuple[int, int]] = []

    def publish(index: int) -> None:
        session = open_session(connect=[endpoint])
        valid = invalid = 0
        try:
            ids = [f"flood-{index}-{n}" for n in range(FLOOD_ROBOT_IDS // publishers)]
            messages = [
                (keys.key(robot_id, "telemetry"), json.dumps(_telemetry(robot_id)).encode())
                for robot_id in ids
            ]
            seq = 0
            while not stop.is_set() and time.monotonic() < end:
                key, payload = messages[seq % len(messages)]
                if seq % FLOOD_INVALID_EVERY == 0:
                    payload = b"not json"
                    invalid += 1
                else:
                    valid += 1
                session.put(key, payload, congestion_control=zenoh.CongestionControl.DROP)
                seq += 1
        finally:
            totals.append((valid, invalid))
            close_quietly(session)

    threads = [threading.Thread(target=publish, args=(i,)) for i in range(publishers)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    sent.put((sum(v for v, _ in totals), sum(i for _, i in totals)))


def _telemetry(robot_id: str) -> dict[str, Any]:
    return {
        "schema": "hcbench.robot-telemetry/1",
        "robot_id": robot_id,
        "stamp": "2026-12-12T10:00:00+00:00",
        "seq": 0,
        "pose": {"x": 1.0, "y": 2.0, "theta": 0.0},
        "velocity": {"linear_mps": 0.2},
    }


def _submissions(
    server: Any, database_url: str, jobs: list[TabletJob], concurrency: int
) -> dict[str, Any]:
    tally = Tally()
    before = httpx.get(f"{server.base_url}/healthz", timeout=30).json()["bus"]
    started = time.perf_counter()
    asyncio.run(
        submit_until_acknowledged(
            server.base_url,
            jobs,
            concurrency=concurrency,
            tally=tally,
            deadline=time.monotonic() + DEADLINE_S / 2,
        )
    )
    seconds = time.perf_counter() - started
    after = httpx.get(f"{server.base_url}/healthz", timeout=30).json()["bus"]
    samples = tally.latencies.get(SUBMIT_PATH, [])
    counters = {
        name: after["counters"][name] - before["counters"][name]
        for name in ("telemetry_received", "telemetry_shed", "telemetry_rejected")
    }
    return {
        "submissions": len(jobs),
        "acknowledged": len(tally.acknowledged),
        "per_second": round(len(tally.acknowledged) / seconds, 1),
        "p50_ms": round(percentile(samples, 0.5) * 1000, 1),
        "p99_ms": round(percentile(samples, 0.99) * 1000, 1),
        "retries": tally.retries,
        "statuses": tally.statuses,
        "stored": stored_once(database_url, sorted(tally.acknowledged)),
        "server_telemetry": counters,
        "telemetry_received_per_second": round(counters["telemetry_received"] / seconds),
        "load_state_after": after["load"]["state"],
        "server_memory": process_memory(server.process.pid),
        "seconds": round(seconds, 2),
    }


def flood_comparison(
    data_dir: Path,
    *,
    tablets: int,
    concurrency: int,
    publishers: int = FLOOD_PUBLISHERS,
) -> dict[str, Any]:
    """The same tablet submissions against one server, quiet then during a telemetry flood."""
    data_dir.mkdir(parents=True, exist_ok=True)
    url = f"sqlite:///{data_dir / 'hcbench.sqlite3'}"
    upgrade_database(url)
    quiet_jobs = prepare_tablets(url, SECRET, tablets, "quiet")
    flood_jobs = prepare_tablets(url, SECRET, tablets, "flood")
    endpoint = loopback_endpoint()
    env = bus_server_env(data_dir, url, endpoint)
    context = mp.get_context("spawn")
    with running_server(env, data_dir) as server:
        at_start = process_memory(server.process.pid)
        quiet = _submissions(server, url, quiet_jobs, concurrency)
        stop, sent = context.Event(), context.Queue()
        flooder = context.Process(
            target=_flood, args=(endpoint, publishers, stop, sent, DEADLINE_S / 2), daemon=True
        )
        flood_started = time.perf_counter()
        flooder.start()
        try:
            # the flood is on once the server has heard some of it
            _wait_for_telemetry(server.base_url, flooder, deadline_s=30)
            flooded = _submissions(server, url, flood_jobs, concurrency)
        finally:
            stop.set()
            flooder.join(timeout=30)
            if flooder.is_alive():
                flooder.kill()
            flood_s = time.perf_counter() - flood_started
        valid, invalid = sent.get(timeout=10) if not sent.empty() else (0, 0)
        health = httpx.get(f"{server.base_url}/healthz", timeout=30).json()["bus"]
    return {
        "tablets": tablets,
        "concurrency": concurrency,
        "publishers": publishers,
        "robot_ids": FLOOD_ROBOT_IDS,
        "server_memory_at_start": at_start,
        "quiet": quiet,
        "flood": {
            **flooded,
            "telemetry_sent_valid": valid,
            "telemetry_sent_invalid": invalid,
            "flood_s": round(flood_s, 2),
        },
        "server_counters_at_end": {
            name: health["counters"][name]
            for name in ("telemetry_received", "telemetry_shed", "telemetry_rejected")
        },
        "p50_ratio": round(flooded["p50_ms"] / quiet["p50_ms"], 2),
        "p99_ratio": round(flooded["p99_ms"] / quiet["p99_ms"], 2),
        "throughput_ratio": round(flooded["per_second"] / quiet["per_second"], 3),
    }


def _wait_for_telemetry(base_url: str, flooder: Any, deadline_s: float) -> None:
    end = time.monotonic() + deadline_s
    while time.monotonic() < end:
        if not flooder.is_alive():
            raise RuntimeError(f"the flooding process exited ({flooder.exitcode})")
        counters = httpx.get(f"{base_url}/healthz", timeout=30).json()["bus"]["counters"]
        if counters["telemetry_received"] + counters["telemetry_shed"] > 0:
            return
        time.sleep(0.1)
    raise RuntimeError(f"no flood telemetry reached the server within {deadline_s} s")


def report_flood(flood: dict[str, Any]) -> list[str]:
    lines = [
        f"flood comparison: {flood['tablets']} tablets ({flood['concurrency']} at a time), "
        f"quiet, then while {flood['publishers']} Zenoh publishers flood telemetry (DROP, "
        f"{flood['robot_ids']} robot ids, 1 in {FLOOD_INVALID_EVERY} not json)"
    ]
    for name in ("quiet", "flood"):
        side = flood[name]
        telemetry = side["server_telemetry"]
        lines.append(
            f"{name:6} {SUBMIT_PATH} {side['acknowledged']}/{side['submissions']} acked  "
            f"{side['per_second']:6}/s  p50 {side['p50_ms']:7} ms  p99 {side['p99_ms']:7} ms  "
            f"stored once {side['stored']['stored_once']}/{side['stored']['expected']}  "
            f"telemetry received {telemetry['telemetry_received']} shed "
            f"{telemetry['telemetry_shed']}  server RSS {side['server_memory']['rss_mb']} MB "
            f"(peak {side['server_memory']['peak_mb']})"
        )
    f = flood["flood"]
    lines.append(
        f"flood  sent {f['telemetry_sent_valid']} valid + {f['telemetry_sent_invalid']} "
        f"invalid telemetry messages in {f['flood_s']} s (Zenoh drops what the link cannot "
        f"take); the server received {f['telemetry_received_per_second']}/s during the "
        f"submissions; load state after {f['load_state_after']}"
    )
    lines.append(
        f"ratio flood/quiet: throughput {flood['throughput_ratio']}, "
        f"p50 x{flood['p50_ratio']}, p99 x{flood['p99_ratio']}"
    )
    return lines


def report(result: dict[str, Any]) -> list[str]:
    h, b = result["hcbench"], result["baseline"]
    lines = [
        f"{result['tablets']} tablets ({result['concurrency']} at a time) while "
        f"{result['robots']} robots x {result['runs_per_robot']} runs of {result['run_s']} s "
        "publish telemetry at 20 Hz and a summary per run",
    ]
    for name, side in (("hcbench", h), ("baseline", b)):
        for route, figures in side["routes"].items():
            lines.append(
                f"{name:8} {route:28} {figures['count']:5} x  {figures['per_second']:7}/s  "
                f"p50 {figures['p50_ms']:8} ms  p99 {figures['p99_ms']:8} ms"
            )
        lines.append(
            f"{name:8} telemetry sent {side['telemetry_sent']} ({side['telemetry_per_second']}/s),"
            f" summaries acked {side['summaries_acked']}, retries {side['retries']}, "
            f"statuses {side['statuses']}"
        )
    counters = h["server_bus_counters"]
    lines.append(
        f"server: telemetry received {counters['telemetry_received']}, shed "
        f"{counters['telemetry_shed']}, summaries stored {counters['summaries_stored']}, "
        f"duplicates {counters['duplicates']}, load state {h['server_load']['state']}"
    )
    lines.append(
        f"ratio hcbench/baseline: submit throughput {result['submit_throughput_ratio']}, "
        f"submit p50 x{result['submit_p50_ratio']}, summary ack p50 x{result['ack_p50_ratio']}"
    )
    stored = h.get("stored")
    if stored:
        lines.append(
            f"hcbench  acknowledged submissions stored exactly once: "
            f"{stored['stored_once']} of {stored['expected']}"
        )
    if "flood" in result:
        lines.extend(report_flood(result["flood"]))
    return lines
