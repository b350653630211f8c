"""Robot bus: summaries stored per second, telemetry relayed per second, publish-to-dashboard
latency; each beside a raw Zenoh subscriber measured in the same run.

The server side runs here: the real `RobotBridge` (writer thread, SQLite file with the
production pragmas, event loop on its own thread, the in-process event hub standing in for the
dashboard). The robots run in a separate process (spawned, so that it shares no interpreter lock
with the server) on one Zenoh session over loopback TCP with multicast scouting off.

* **summaries/s**: N summaries (no trajectory, ~600 bytes) published as fast as Zenoh takes
  them; time from the first publish until the last one is committed (and acked).
* **telemetry/s**: M telemetry messages round-robin over 250 robot ids, flat out; time until
  the last one reached the event hub listener on the loop (thinning off: every message).
  Also a paced run at 250 robots x 20 Hz = 5,000 msg/s, counting what arrived.
* **latency**: telemetry at 500 msg/s; the publisher stamps each message with the wall clock,
  the listener on the event loop reads the clock again.
* **CPU per message**: this process's CPU time (every thread) while the messages flow, over
  the messages that arrived; the robots' process is not counted.

The robot process keeps its session open until this side has counted the last message:
closing it earlier drops what Zenoh still queues for a subscriber that is behind.

The raw baseline is a Zenoh subscriber whose callback only counts (or reads the stamp).
"""

from __future__ import annotations

import asyncio
import json
import multiprocessing as mp
import os
import statistics
import tempfile
import threading
import time
import uuid
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

ROBOTS = 250
RELEASE_TIMEOUT_S = 120.0
"""How long the robot process keeps its session open after its last publish at most."""
SUMMARY_DOC = {
    "schema": "hcbench.robot-summary/1",
    "robot_id": "robot-0",
    "trial_id": None,
    "started_at": "2026-12-12T10:00:00+01:00",
    "ended_at": "2026-12-12T10:01:20+01:00",
    "duration_s": 80.0,
    "path_length_m": 12.5,
    "collisions": 0,
    "v_max_mps": 0.3,
    "people": [
        {"track_id": "p1", "social_time_s": 4.0, "hazard_time_s": 1.0, "min_distance_m": 0.15}
    ],
    "near_speed_samples_mps": [0.15, 0.12, 0.1, 0.14],
}


def telemetry_bytes(robot: int, seq: int) -> bytes:
    return json.dumps(
        {
            "schema": "hcbench.robot-telemetry/1",
            "robot_id": f"robot-{robot}",
            "stamp": datetime.now(UTC).isoformat(),
            "seq": seq,
            "pose": {"x": 1.0, "y": 2.0, "theta": 0.5},
            "velocity": {"linear_mps": 0.3, "angular_radps": 0.0},
            "people": [{"track_id": "p1", "x": 1.4, "y": 2.1}],
        }
    ).encode()


# --------------------------------------------------------------------------------------------
# The robots: a spawned process
# --------------------------------------------------------------------------------------------


def _robots(
    endpoint: str, job: dict[str, Any], ready: Any, go: Any, done: Any, release: Any
) -> None:
    import zenoh

    from hcbench_wire.zenoh_config import close_quietly, open_session

    session = open_session(connect=[endpoint])
    try:
        block = zenoh.CongestionControl.BLOCK
        channel, count = job["channel"], job["count"]
        robots = 1 if channel == "summary" else ROBOTS
        publishers = [
            session.declare_publisher(
                f"hcbench/robot/robot-{i}/{channel}", congestion_control=block
            )
            for i in range(robots)
        ]
        deadline = time.monotonic() + 10
        while not all(p.matching_status.matching for p in publishers[:1]):
            if time.monotonic() > deadline:
                raise SystemExit("no subscriber matched")
            time.sleep(0.01)
        if channel == "summary":
            payloads = [
                json.dumps({**SUMMARY_DOC, "message_id": str(uuid.uuid4())}).encode()
                for _ in range(count)
            ]
        else:
            payloads = (
                [telemetry_bytes(i % robots, i) for i in range(count)] if not job["stamped"] else []
            )
        ready.set()
        go.wait()
        rate = job.get("rate")
        started = time.monotonic()
        for i in range(count):
            payload = telemetry_bytes(i % robots, i) if job["stamped"] else payloads[i]
            publishers[i % robots].put(payload)
            if rate:
                lag = (i + 1) / rate - (time.monotonic() - started)
                if lag > 0:
                    time.sleep(lag)
        done.put(time.monotonic() - started)
        # Closing the session drops what its queues still hold for a subscriber that is
        # behind: stay until the measuring side has counted everything (or given up).
        release.wait(RELEASE_TIMEOUT_S)
    finally:
        close_quietly(session)


class RobotProcess:
    """The publishing robots in their own interpreter."""

    def __init__(self, endpoint: str, **job: Any) -> None:
        context = mp.get_context("spawn")
        self.ready, self.go, self.done = context.Event(), context.Event(), context.Queue()
        self.release = context.Event()
        self.process = context.Process(
            target=_robots,
            args=(endpoint, job, self.ready, self.go, self.done, self.release),
            daemon=True,
        )

    def __enter__(self) -> RobotProcess:
        self.process.start()
        if not self.ready.wait(60):
            raise RuntimeError("the robot process did not get ready")
        return self

    def start(self) -> float:
        self.go.set()
        return time.monotonic()

    def publish_seconds(self) -> float:
        return float(self.done.get(timeout=120))

    def __exit__(self, *_exc: object) -> None:
        self.release.set()
        self.process.join(30)
        if self.process.is_alive():
            self.process.kill()


def _wait_for(check: Callable[[], bool], timeout_s: float) -> float:
    deadline = time.monotonic() + timeout_s
    while not check():
        if time.monotonic() > deadline:
            raise RuntimeError("timed out")
        time.sleep(0.001)
    return time.monotonic()


# --------------------------------------------------------------------------------------------
# The server side
# --------------------------------------------------------------------------------------------


class Server:
    """The real bridge on a migrated SQLite file, with its own event loop thread."""

    def __init__(self, directory: Path, endpoint: str) -> None:
        from app.bus.bridge import RobotBridge
        from app.config import Settings
        from app.db import make_engine, upgrade_database
        from app.events import LocalEventHub
        from app.heap import freeze_startup_heap, tune_collector

        url = f"sqlite:///{directory / 'bench.sqlite3'}"
        upgrade_database(url)
        self.engine = make_engine(url)
        self.loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self.loop.run_forever, daemon=True)
        self._thread.start()
        self.hub = LocalEventHub()
        settings = Settings(
            _env_file=None,
            environment="test",
            database_url=url,
            secret_key="b" * 48,
            data_dir=directory,
            zenoh_listen=[endpoint],
            robot_telemetry_event_hz=0.0,
        )
        self.bridge = RobotBridge(settings, engine=self.engine, events=self.hub, loop=self.loop)
        self.bridge.start()
        if not self.bridge.health()["ok"]:
            raise RuntimeError(f"bridge did not open: {self.bridge.health()}")
        # What `hcbench serve` does once started (app/heap.py), so that this process's
        # collector works as the server's does.
        tune_collector()
        freeze_startup_heap()

    def close(self) -> None:
        self.bridge.stop()
        self.loop.call_soon_threadsafe(self.loop.stop)
        self._thread.join(5)
        self.engine.dispose()


class RawSubscriber:
    """The baseline: a Zenoh subscriber whose callback does almost nothing."""

    def __init__(self, endpoint: str, channel: str, on_payload: Callable[[bytes], None]) -> None:
        from hcbench_wire.zenoh_config import open_session

        self.session = open_session(listen=[endpoint])
        self.session.declare_subscriber(
            f"hcbench/robot/*/{channel}", lambda sample: on_payload(sample.payload.to_bytes())
        )

    def close(self) -> None:
        from hcbench_wire.zenoh_config import close_quietly

        close_quietly(self.session)


def _endpoint() -> str:
    import socket

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{sock.getsockname()[1]}"


def _stamp_latency_ms(payload: bytes | dict[str, Any]) -> float:
    stamp = payload["stamp"] if isinstance(payload, dict) else json.loads(payload)["stamp"]
    return (datetime.now(UTC) - datetime.fromisoformat(stamp)).total_seconds() * 1000


def _percentiles(samples: list[float]) -> dict[str, float]:
    ordered = sorted(samples)
    return {
        "p50_ms": round(statistics.median(ordered), 3),
        "p99_ms": round(ordered[min(len(ordered) - 1, int(0.99 * len(ordered)))], 3),
        "max_ms": round(ordered[-1], 3),
    }


# --------------------------------------------------------------------------------------------
# The measurements
# --------------------------------------------------------------------------------------------


def summaries_raw(count: int) -> dict[str, float]:
    endpoint, received = _endpoint(), []
    raw = RawSubscriber(endpoint, "summary", lambda payload: received.append(1))
    try:
        with RobotProcess(endpoint, channel="summary", count=count, stamped=False) as robots:
            started = robots.start()
            finished = _wait_for(lambda: len(received) >= count, 120)
            publish_s = robots.publish_seconds()
    finally:
        raw.close()
    return {"per_s": round(count / (finished - started)), "publish_s": round(publish_s, 3)}


def summaries_stored(count: int, directory: Path) -> dict[str, float]:
    endpoint = _endpoint()
    server = Server(directory, endpoint)
    counters = server.bridge.counters
    try:
        with RobotProcess(endpoint, channel="summary", count=count, stamped=False) as robots:
            started = robots.start()
            finished = _wait_for(
                lambda: counters.summaries_stored + counters.dead_letters >= count, 300
            )
            publish_s = robots.publish_seconds()
        with server.engine.connect() as connection:
            import sqlalchemy as sa

            rows = connection.execute(sa.text("SELECT count(*) FROM robot_summaries")).scalar()
    finally:
        server.close()
    assert rows == count, f"{rows} rows for {count} summaries ({counters.as_dict()})"
    return {
        "per_s": round(count / (finished - started)),
        "publish_s": round(publish_s, 3),
        "rows": rows,
        "dropped": counters.dropped_queue_full,
    }


def _telemetry_run(
    endpoint: str, count: int, arrived: Callable[[], int], *, stamped: bool, rate: float | None
) -> dict[str, float]:
    """Publish telemetry from the robot process; report how fast (and how much) arrived."""
    with RobotProcess(
        endpoint, channel="telemetry", count=count, stamped=stamped, rate=rate
    ) as robots:
        cpu_started = time.process_time()
        started = robots.start()
        publish_s = robots.publish_seconds()
        finished = _settle(arrived, count)
        # This process's CPU (every thread: Zenoh's, the bridge's, the loop's) while the
        # messages flowed; the robots run in their own process. The polling in _settle is
        # included on both sides alike.
        cpu_s = time.process_time() - cpu_started
    return {
        "per_s": round(arrived() / (finished - started)),
        "sent": count,
        "arrived": arrived(),
        "publish_s": round(publish_s, 3),
        "cpu_us_per_message": round(cpu_s / max(1, arrived()) * 1e6, 2),
    }


def _on_raw(count: int, on_payload: Callable[[bytes], None], **job: Any) -> dict[str, float]:
    """A telemetry run against the raw subscriber."""
    endpoint, calls = _endpoint(), []

    def receive(payload: bytes) -> None:
        on_payload(payload)
        calls.append(1)

    raw = RawSubscriber(endpoint, "telemetry", receive)
    try:
        return _telemetry_run(endpoint, count, lambda: len(calls), **job)
    finally:
        raw.close()


def _on_bridge(
    count: int, directory: Path, on_event: Callable[[dict[str, Any]], None], **job: Any
) -> dict[str, float]:
    """A telemetry run against the bridge, counting robot.telemetry events on the hub."""
    endpoint, calls = _endpoint(), []
    server = Server(directory, endpoint)

    def receive(event: Any) -> None:
        if event.type == "robot.telemetry":
            on_event(event.data)
            calls.append(1)

    server.hub.subscribe(receive)
    try:
        figures = _telemetry_run(endpoint, count, lambda: len(calls), **job)
        counters = server.bridge.counters
        return {**figures, "shed": counters.telemetry_shed, "refused": counters.telemetry_rejected}
    finally:
        server.close()


def _settle(arrived: Callable[[], int], count: int) -> float:
    """When the last message arrived (or arrivals stopped for 2 s short of ``count``)."""
    last, last_change = arrived(), time.monotonic()
    while arrived() < count and time.monotonic() - last_change < 2.0:
        time.sleep(0.001)
        if arrived() != last:
            last, last_change = arrived(), time.monotonic()
    return time.monotonic() if arrived() >= count else last_change


def telemetry_raw(count: int, rate: float | None = None) -> dict[str, float]:
    return _on_raw(count, lambda _payload: None, stamped=False, rate=rate)


def telemetry_relayed(count: int, directory: Path, rate: float | None = None) -> dict[str, float]:
    return _on_bridge(count, directory, lambda _data: None, stamped=False, rate=rate)


def latency_raw(count: int, rate: float) -> dict[str, float]:
    samples: list[float] = []
    _on_raw(
        count, lambda payload: samples.append(_stamp_latency_ms(payload)), stamped=True, rate=rate
    )
    return {**_percentiles(samples), "n": len(samples)}


def latency_dashboard(count: int, rate: float, directory: Path) -> dict[str, float]:
    samples: list[float] = []
    _on_bridge(
        count,
        directory,
        lambda data: samples.append(_stamp_latency_ms(data)),
        stamped=True,
        rate=rate,
    )
    return {**_percentiles(samples), "n": len(samples)}


def run(quick: bool) -> dict[str, Any]:
    import logging

    for name in ("app.bus", "hcbench_wire"):
        logging.getLogger(name).setLevel(logging.ERROR)
    summaries = 2_000 if quick else 20_000
    telemetry = 10_000 if quick else 100_000
    paced_s = 1 if quick else 5
    latency_n = 1_000 if quick else 5_000
    load_before = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="hcbench-bench-") as tmp:
        base = Path(tmp)

        def fresh(name: str) -> Path:
            path = base / name
            path.mkdir()
            return path

        result = {
            "sizes": {"summaries": summaries, "telemetry": telemetry, "latency": latency_n},
            "summaries": {
                "raw": summaries_raw(summaries),
                "stored": summaries_stored(summaries, fresh("summaries")),
            },
            "telemetry": {
                "raw": telemetry_raw(telemetry),
                "relayed": telemetry_relayed(telemetry, fresh("telemetry")),
                "paced_5000_raw": telemetry_raw(5_000 * paced_s, rate=5_000),
                "paced_5000_relayed": telemetry_relayed(
                    5_000 * paced_s, fresh("paced"), rate=5_000
                ),
            },
            "latency": {
                "raw": latency_raw(latency_n, 500),
                "dashboard": latency_dashboard(latency_n, 500, fresh("latency")),
            },
        }
    result["load_average"] = [load_before, os.getloadavg()[0]]
    return result


def _ratio(measured: float, baseline: float) -> str:
    return f"{measured / baseline:.2f}x" if baseline else "n/a"


def report(result: dict[str, Any]) -> list[str]:
    s, t, lat = result["summaries"], result["telemetry"], result["latency"]
    paced_raw, paced = t["paced_5000_raw"], t["paced_5000_relayed"]
    raw, relayed = t["raw"], t["relayed"]
    return [
        "| measure | raw Zenoh subscriber | hcbench | ratio | target |",
        "|---|---|---|---|---|",
        f"| summaries stored on SQLite (n={result['sizes']['summaries']}) | "
        f"{s['raw']['per_s']:,}/s received | {s['stored']['per_s']:,}/s committed | "
        "| >= 1,000/s |",  # an absolute target: storing is not receiving
        f"| telemetry relayed, flat out (n={result['sizes']['telemetry']}, 250 robots) | "
        f"{raw['per_s']:,}/s | {relayed['per_s']:,}/s to the event hub "
        f"({relayed['arrived']:,} of {relayed['sent']:,}; shed {relayed.get('shed', 0):,}, "
        f"refused {relayed.get('refused', 0):,}) | "
        f"{_ratio(relayed['per_s'], raw['per_s'])} | >= 0.5x raw |",
        f"| server CPU per telemetry message, flat out | {raw['cpu_us_per_message']} µs | "
        f"{relayed['cpu_us_per_message']} µs | "
        f"{_ratio(relayed['cpu_us_per_message'], raw['cpu_us_per_message'])} | documented |",
        f"| telemetry at 250 x 20 Hz | {paced_raw['arrived']:,} of {paced_raw['sent']:,} | "
        f"{paced['arrived']:,} of {paced['sent']:,} | | all |",
        f"| publish-to-dashboard latency at 500 msg/s (n={result['sizes']['latency']}) | "
        f"p50 {lat['raw']['p50_ms']} ms, p99 {lat['raw']['p99_ms']} ms | "
        f"p50 {lat['dashboard']['p50_ms']} ms, p99 {lat['dashboard']['p99_ms']} ms | "
        f"p50 +{lat['dashboard']['p50_ms'] - lat['raw']['p50_ms']:.2f} ms | p50 <= 1 ms |",
        f"load average (1 min) before and after: {result['load_average'][0]:.2f}, "
        f"{result['load_average'][1]:.2f}",
    ]
