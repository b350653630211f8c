"""The attacks of issue 13, re-run against a real `hcbench serve` on 127.0.0.1: what each costs now.

Each attack is a function that starts its own server (a fresh SQLite file, or a private
PostgreSQL database where the issue gave a PostgreSQL figure and one answers), attacks it over
HTTP or Zenoh (loopback, multicast scouting off) and returns a dict of figures; the scale is in
the dict (``scale``). One attack failing is reported beside the others, never fatal. Server
memory is read from ``/proc/<pid>/status`` (VmRSS now, VmHWM the peak). Every wait is bounded.
"""

from __future__ import annotations

import io
import json
import os
import select
import socket
import threading
import time
import traceback
import uuid
import zipfile
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import sqlalchemy as sa
import zenoh
from sqlmodel import Session

from app.db import make_engine, upgrade_database
from bench.load import SECRET, bus_server_env, process_memory
from hcbench_wire.keys import RobotKeys
from hcbench_wire.zenoh_config import close_quietly, open_session
from tests import factories
from tests.support.bus import loopback_endpoint
from tests.support.databases import private_postgres_database
from tests.support.load import Tally, prepare_tablets, submit_until_acknowledged
from tests.support.server import LOOPBACK, running_server
from tests.support.web import csrf_token_in

MB = 2**20
KEYS = RobotKeys("hcbench")
LOCAL_POSTGRES = "postgresql+psycopg://postgres@127.0.0.1:5432/postgres"


# --------------------------------------------------------------------------------------------
# A server to attack
# --------------------------------------------------------------------------------------------


@dataclass
class Target:
    """A running server, its database, its Zenoh endpoint and an admin's API token."""

    base_url: str
    pid: int
    endpoint: str
    database_url: str
    token: str
    slug: str
    data_dir: Path

    @property
    def auth(self) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.token}"}

    def memory(self) -> dict[str, float]:
        return process_memory(self.pid)

    def health(self) -> dict[str, Any]:
        return httpx.get(f"{self.base_url}/healthz", timeout=60).json()

    def scalar(self, sql: str) -> Any:
        engine = make_engine(self.database_url)
        try:
            with engine.connect() as connection:
                return connection.execute(sa.text(sql)).scalar()
        finally:
            engine.dispose()


def postgres_server() -> str | None:
    """The PostgreSQL server to use: the suite's, else a local one if it answers."""
    url = os.environ.get("HCBENCH_TEST_POSTGRES_URL") or LOCAL_POSTGRES
    engine = sa.create_engine(url, connect_args={"connect_timeout": 2})
    try:
        with engine.connect():
            return url
    except Exception:  # no server: the PostgreSQL figure is skipped
        return None
    finally:
        engine.dispose()


@contextmanager
def target(
    tmp: Path,
    *,
    backend: str = "sqlite",
    seed: Callable[[Session], None] | None = None,
    **settings: str,
) -> Iterator[Target]:
    """A fresh, migrated database with an admin and a study, and `hcbench serve` on it."""
    with ExitStack() as stack:
        data_dir = tmp / f"{backend}-{uuid.uuid4().hex[:8]}"
        data_dir.mkdir(parents=True)
        if backend == "postgresql":
            server = postgres_server()
            if server is None:
                raise RuntimeError("no PostgreSQL answers on 127.0.0.1:5432")
            url = stack.enter_context(private_postgres_database(server, "attack"))
        else:
            url = f"sqlite:///{data_dir / 'hcbench.sqlite3'}"
        upgrade_database(url)
        engine = make_engine(url)
        try:
            with Session(engine, expire_on_commit=False) as db:
                admin = factories.make_user(db, "admin", username="admin")
                token = factories.make_token(db, admin)
                factories.make_study(db, slug="attack")
                if seed is not None:
                    seed(db)
        finally:
            engine.dispose()
        endpoint = loopback_endpoint()
        env = bus_server_env(data_dir, url, endpoint, **settings)
        server = stack.enter_context(running_server(env, data_dir))
        yield Target(server.base_url, server.process.pid, endpoint, url, token, "attack", data_dir)


class AckWatcher:
    """A raw Zenoh session next to the robots: publishes and collects every ack by message id."""

    def __init__(self, endpoint: str) -> None:
        self.session = open_session(connect=[endpoint])
        self.acks: dict[str, tuple[float, str]] = {}
        self._lock = threading.Lock()
        self.subscriber = self.session.declare_subscriber(KEYS.every("ack"), self._on_ack)

    def _on_ack(self, sample: zenoh.Sample) -> None:
        try:
            ack = json.loads(sample.payload.to_bytes())
        except ValueError:
            return
        with self._lock:
            self.acks.setdefault(str(ack.get("message_id")), (time.monotonic(), ack["outcome"]))

    def put(self, key: str, payload: bytes) -> None:
        self.session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)

    def acked(self, message_id: str) -> bool:
        with self._lock:
            return message_id in self.acks

    def outcomes(self) -> dict[str, int]:
        with self._lock:
            counts: dict[str, int] = {}
            for _at, outcome in self.acks.values():
                counts[outcome] = counts.get(outcome, 0) + 1
            return counts

    def close(self) -> None:
        self.subscriber.undeclare()
        close_quietly(self.session)


def publish_until_acked(
    watcher: AckWatcher,
    messages: list[tuple[str, str, bytes]],
    *,
    resend_every_s: float,
    deadline_s: float,
) -> dict[str, Any]:
    """Put every (message id, key, payload), resend the unacked ones every ``resend_every_s``
    until all are acked or the deadline; returns the seconds taken and the resends."""
    started = time.monotonic()
    end = started + deadline_s
    for _id, key, payload in messages:
        watcher.put(key, payload)
    resends = 0
    pending = [m for m in messages if not watcher.acked(m[0])]
    next_resend = time.monotonic() + resend_every_s
    while pending and time.monotonic() < end:
        time.sleep(0.02)
        pending = [m for m in pending if not watcher.acked(m[0])]
        if pending and time.monotonic() >= next_resend:
            for _id, key, payload in pending:
                watcher.put(key, payload)
            resends += len(pending)
            next_resend = time.monotonic() + resend_every_s
    return {
        "seconds": round(time.monotonic() - started, 2),
        "acked": len(messages) - len(pending),
        "of": len(messages),
        "resends": resends,
    }


def _summary(robot_id: str, **fields: Any) -> tuple[str, str, bytes]:
    document = factories.summary_document(robot_id=robot_id, **fields)
    key = KEYS.key(robot_id, "summary")
    return document["message_id"], key, json.dumps(document).encode()


def _wait(check: Callable[[], Any], timeout_s: float, interval_s: float = 0.2) -> bool:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if check():
            return True
        time.sleep(interval_s)
    return bool(check())


# --------------------------------------------------------------------------------------------
# The attacks
# --------------------------------------------------------------------------------------------


def anonymous_uploads(tmp: Path, *, uploads: int = 4, upload_mb: int = 100) -> dict[str, Any]:
    """Parallel anonymous chunked uploads to /api/studies/import: statuses and server RSS."""
    with target(tmp) as server:
        before = server.memory()
        results: list[dict[str, Any]] = []
        lock = threading.Lock()

        def upload() -> None:
            pushed = 0

            def body() -> Iterator[bytes]:
                nonlocal pushed
                chunk = b"\0" * MB
                for _ in range(upload_mb):
                    pushed += len(chunk)
                    yield chunk

            try:
                response = httpx.post(
                    f"{server.base_url}/api/studies/import",
                    content=body(),
                    headers={"Content-Type": "application/zip"},
                    timeout=120,
                )
                outcome: Any = response.status_code
            except httpx.HTTPError as exc:
                outcome = type(exc).__name__
            with lock:
                results.append({"status": outcome, "sent_mb": round(pushed / MB)})

        threads = [threading.Thread(target=upload) for _ in range(uploads)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join(timeout=300)
        after = server.memory()
    return {
        "scale": f"{uploads} x {upload_mb} MB chunked, anonymous",
        "statuses": sorted(str(r["status"]) for r in results),
        "client_sent_mb": sorted(r["sent_mb"] for r in results),
        "rss_before_mb": before["rss_mb"],
        "rss_after_mb": after["rss_mb"],
        "rss_peak_mb": after["peak_mb"],
    }


def zip_bomb(tmp: Path, *, unpacked_mb: int = 400) -> dict[str, Any]:
    """A bundle whose protocol.json unpacks to ``unpacked_mb``, imported by an admin."""
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_DEFLATED, compresslevel=9) as bundle:
        bundle.writestr("manifest.json", json.dumps({"format": "hcbench.bundle/1"}))
        with bundle.open("protocol.json", "w", force_zip64=True) as member:
            chunk = b" " * MB
            for _ in range(unpacked_mb):
                member.write(chunk)
    data = buffer.getvalue()
    with target(tmp) as server:
        before = server.memory()
        response = httpx.post(
            f"{server.base_url}/api/studies/import",
            content=data,
            headers={**server.auth, "Content-Type": "application/zip"},
            timeout=300,
        )
        after = server.memory()
    return {
        "scale": f"{len(data) // 1024} KB zip, protocol.json {unpacked_mb} MB unpacked",
        "status": response.status_code,
        "detail": str(response.json().get("detail", ""))[:160] if response.content else "",
        "rss_before_mb": before["rss_mb"],
        "rss_peak_mb": after["peak_mb"],
        "rss_peak_growth_mb": round(after["peak_mb"] - before["rss_mb"], 1),
    }


BAD_STARTED_AT = "0001-01-01T00:00:00+14:00"


def bad_timestamps(
    tmp: Path, *, summaries: int = 1000, bad: int = 20, backends: tuple[str, ...] = ("sqlite",)
) -> dict[str, Any]:
    """Time to ack every summary of a burst: all clean, then the same count with ``bad`` whose
    started_at is year 1 at +14:00 (year 0 in UTC) mixed in; on each backend."""
    result: dict[str, Any] = {"scale": f"{summaries} summaries, {bad} bad mixed in"}
    for backend in backends:
        if backend == "postgresql" and postgres_server() is None:
            result[backend] = "skipped: no PostgreSQL on 127.0.0.1:5432"
            continue
        with target(tmp, backend=backend) as server:
            watcher = AckWatcher(server.endpoint)
            try:
                if not _wait(lambda: server.health()["bus"]["peers"] > 0, 10):
                    raise RuntimeError("the watcher's session did not reach the server")
                clean = [_summary(f"clean-{i % 10}") for i in range(summaries)]
                mixed = [
                    _summary(f"mixed-{i % 10}", started_at=BAD_STARTED_AT)
                    if i % (summaries // bad) == 0
                    else _summary(f"mixed-{i % 10}")
                    for i in range(summaries)
                ]
                clean_run = publish_until_acked(watcher, clean, resend_every_s=5, deadline_s=120)
                mixed_run = publish_until_acked(watcher, mixed, resend_every_s=5, deadline_s=120)
                result[backend] = {
                    "clean_s": clean_run["seconds"],
                    "mixed_s": mixed_run["seconds"],
                    "acked_clean": f"{clean_run['acked']}/{clean_run['of']}",
                    "acked_mixed": f"{mixed_run['acked']}/{mixed_run['of']}",
                    "outcomes": watcher.outcomes(),
                    "resends": clean_run["resends"] + mixed_run["resends"],
                }
            finally:
                watcher.close()
    return result


def big_summaries_first(
    tmp: Path, *, big: int = 20, big_bytes: int = 4 * MB - 4096
) -> dict[str, Any]:
    """One robot sends ``big`` valid summaries of about 4 MiB, then another robot a small one:
    how long the small one waits for its ack and how often it is resent (every second)."""
    samples = (big_bytes - 1000) // len("0.123456789, ")
    with target(tmp) as server:
        watcher = AckWatcher(server.endpoint)
        try:
            if not _wait(lambda: server.health()["bus"]["peers"] > 0, 10):
                raise RuntimeError("the watcher's session did not reach the server")
            large = [
                _summary("heavy", near_speed_samples_mps=[0.123456789] * samples)
                for _ in range(big)
            ]
            size = len(large[0][2])
            for _id, key, payload in large:
                watcher.put(key, payload)
            small = publish_until_acked(
                watcher, [_summary("light")], resend_every_s=1, deadline_s=240
            )
            heavy = publish_until_acked(watcher, large, resend_every_s=1, deadline_s=120)
            rss = server.memory()
        finally:
            watcher.close()
    return {
        "scale": f"{big} x {size / MB:.2f} MiB summaries, then one small",
        "small_ack_s": small["seconds"],
        "small_resends": small["resends"],
        "small_acked": small["acked"] == 1,
        "big_acked": f"{heavy['acked']}/{heavy['of']} ({heavy['seconds']} s after the small)",
        "rss_peak_mb": rss["peak_mb"],
    }


def bad_messages(tmp: Path, *, bad: int = 5000, ids: int = 600) -> dict[str, Any]:
    """``bad`` invalid summaries (about 5 KB) and "not json" telemetry from ``ids`` made-up
    robot ids each: dead-letter rows and bytes, robots rows."""
    with target(tmp) as server:
        session = open_session(connect=[server.endpoint])
        try:
            if not _wait(lambda: server.health()["bus"]["peers"] > 0, 10):
                raise RuntimeError("the attacker's session did not reach the server")
            before = server.health()["bus"]["counters"]
            padding = [0.5] * 1000
            for n in range(bad):
                document = factories.summary_document(
                    robot_id=f"made-up-{n % ids}",
                    collisions="many",
                    near_speed_samples_mps=padding,
                )
                session.put(
                    KEYS.key(f"made-up-{n % ids}", "summary"),
                    json.dumps(document),
                    congestion_control=zenoh.CongestionControl.BLOCK,
                )
            for n in range(ids):
                session.put(
                    KEYS.key(f"ghost-{n}", "telemetry"),
                    b"not json",
                    congestion_control=zenoh.CongestionControl.BLOCK,
                )

            def settled() -> bool:
                counters = server.health()["bus"]
                c = counters["counters"]
                heard = c["summaries_received"] - before["summaries_received"]
                return heard >= bad and counters["load"]["queue_depth"] == 0

            _wait(settled, 120, interval_s=0.5)
            # the telemetry's effects (presence, dead letters) land on the writer's next flush
            _wait(lambda: False, 3, interval_s=0.5)
            bus = server.health()["bus"]
            counters = bus["counters"]
            limits = bus.get("dead_letters")
        finally:
            close_quietly(session)
        rows = server.scalar("SELECT count(*) FROM robot_dead_letters")
        stored_bytes = server.scalar(
            "SELECT coalesce(sum(length(raw)) + sum(length(reason)), 0) FROM robot_dead_letters"
        )
        robots = server.scalar("SELECT count(*) FROM robots")
        ghost_robots = server.scalar(
            "SELECT count(*) FROM robots WHERE robot_id LIKE 'ghost-%' OR robot_id LIKE 'made-up-%'"
        )
    return {
        "scale": f"{bad} bad summaries + {ids} 'not json' telemetry, {ids} made-up ids each",
        "summaries_received": counters["summaries_received"] - before["summaries_received"],
        "dead_letter_rows": rows,
        "dead_letter_mb": round((stored_bytes or 0) / MB, 2),
        "robots_rows": robots,
        "robots_rows_from_made_up_ids": ghost_robots,
        "healthz_dead_letters": {
            k: v
            for k, v in (limits if isinstance(limits, dict) else {}).items()
            if k in ("max_rows", "max_bytes", "rate_limited", "pruned_over_cap")
        },
    }


def _seed_summaries(count: int, samples: int) -> Callable[[Session], None]:
    def seed(db: Session) -> None:
        for n in range(count):
            factories.store_summary(
                db, robot_id=f"robot-{n % 5}", near_speed_samples_mps=[0.25] * samples
            )

    return seed


def listings(
    tmp: Path, *, summaries: int = 300, samples: int = 10_000, responses: int = 100
) -> dict[str, Any]:
    """4 concurrent GET /api/robot-summaries over ``summaries`` summaries of ``samples`` speed
    samples each, then GET /api/studies/{slug}/responses with ``responses`` responses."""
    with target(tmp, seed=_seed_summaries(summaries, samples)) as server:
        jobs = prepare_tablets(server.database_url, SECRET, responses, "listed")
        tally = Tally()
        import asyncio

        asyncio.run(
            submit_until_acknowledged(
                server.base_url,
                jobs,
                concurrency=4,
                tally=tally,
                deadline=time.monotonic() + 120,
            )
        )
        before = server.memory()
        timings: list[float] = []
        sizes: list[str] = []
        lock = threading.Lock()

        def listing() -> None:
            started = time.perf_counter()
            response = httpx.get(
                f"{server.base_url}/api/robot-summaries", headers=server.auth, timeout=300
            )
            with lock:
                timings.append(time.perf_counter() - started)
                body = response.json()
                items = body if isinstance(body, list) else body.get("items", [])
                sizes.append(f"{response.status_code}: {len(items)} items")

        threads = [threading.Thread(target=listing) for _ in range(4)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join(timeout=300)
        after_summaries = server.memory()
        started = time.perf_counter()
        response = httpx.get(
            f"{server.base_url}/api/studies/listed/responses", headers=server.auth, timeout=300
        )
        responses_s = time.perf_counter() - started
        body = response.json()
        listed = body if isinstance(body, list) else body.get("items", [])
    return {
        "scale": f"4 x /api/robot-summaries over {summaries} x {samples:,} samples; "
        f"/responses of {len(tally.acknowledged)} responses",
        "summaries_listing_s": sorted(round(t, 2) for t in timings),
        "summaries_listing_answers": sorted(set(sizes)),
        "rss_before_mb": before["rss_mb"],
        "rss_growth_mb": round(after_summaries["peak_mb"] - before["rss_mb"], 1),
        "responses_listing_s": round(responses_s, 2),
        "responses_listed": f"{response.status_code}: {len(listed)}",
    }


def held_connections(
    tmp: Path, *, idle: int = 200, half: int = 200, hold_s: float = 15
) -> dict[str, Any]:
    """Connections that send nothing and connections that send half a request, held open:
    how many the server has closed after ``hold_s`` seconds."""
    with target(tmp) as server:
        port = int(server.base_url.rsplit(":", 1)[1])
        sockets: list[tuple[str, socket.socket]] = []
        try:
            for n in range(idle + half):
                sock = socket.create_connection((LOOPBACK, port), timeout=5)
                if n >= idle:
                    sock.sendall(b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\n")
                sock.setblocking(False)
                sockets.append(("idle" if n < idle else "half", sock))
            opened = time.monotonic()
            closed_at: dict[int, float] = {}
            while time.monotonic() - opened < hold_s:
                readable, _, _ = select.select(
                    [s for i, (_k, s) in enumerate(sockets) if i not in closed_at], [], [], 0.25
                )
                for sock in readable:
                    index = next(i for i, (_k, s) in enumerate(sockets) if s is sock)
                    try:
                        data = sock.recv(65536)
                    except (ConnectionResetError, BlockingIOError):
                        data = b""
                    if not data:
                        closed_at[index] = time.monotonic() - opened
            still_serving = httpx.get(f"{server.base_url}/healthz", timeout=10).status_code
        finally:
            for _kind, sock in sockets:
                sock.close()

    def closed(kind: str) -> int:
        return sum(1 for i in closed_at if sockets[i][0] == kind)

    times = sorted(closed_at.values())
    return {
        "scale": f"{idle} idle + {half} half-sent connections held {hold_s} s",
        "idle_closed": f"{closed('idle')}/{idle}",
        "half_sent_closed": f"{closed('half')}/{half}",
        "median_close_s": round(times[len(times) // 2], 1) if times else None,
        "healthz_meanwhile": still_serving,
    }


def guessing(tmp: Path, *, codes: int = 300, passwords: int = 5) -> dict[str, Any]:
    """Wrong pairing codes from one address; wrong passwords from another, then the owner's
    right one from a third (loopback addresses 127.0.0.1, .2, .3)."""

    def client(address: str) -> httpx.Client:
        return httpx.Client(
            base_url=server.base_url,
            transport=httpx.HTTPTransport(local_address=address),
            timeout=30,
        )

    with target(tmp) as server:
        statuses: dict[int, int] = {}
        started = time.monotonic()
        with client("127.0.0.1") as tablet:
            headers = {"X-CSRF-Token": csrf_token_in(tablet.get("/tablet").text)}
            for n in range(codes):
                status = tablet.post(
                    "/api/tablet/pair", json={"code": f"{n:06d}"}, headers=headers
                ).status_code
                statuses[status] = statuses.get(status, 0) + 1
        codes_s = time.monotonic() - started
        with client("127.0.0.2") as other:
            headers = {"X-CSRF-Token": csrf_token_in(other.get("/tablet").text)}
            other_status = other.post(
                "/api/tablet/pair", json={"code": "999999"}, headers=headers
            ).status_code
        logins: list[int] = []
        with client("127.0.0.2") as attacker:
            for _ in range(passwords):
                logins.append(_login(attacker, "admin", "wrong password").status_code)
        with client("127.0.0.3") as owner:
            owner_status = _login(owner, "admin", factories.DEFAULT_PASSWORD).status_code
    return {
        "scale": f"{codes} wrong codes from one address; {passwords} wrong passwords, then the "
        "owner from another address",
        "pairing_statuses": {str(k): v for k, v in sorted(statuses.items())},
        "pairing_heard": sum(v for k, v in statuses.items() if k != 429),
        "pairing_s": round(codes_s, 1),
        "other_address_wrong_code": other_status,
        "wrong_password_statuses": logins,
        "owner_sign_in": owner_status,
    }


def _login(client: httpx.Client, username: str, password: str) -> httpx.Response:
    page = client.get("/login")
    return client.post(
        "/login",
        data={
            "username": username,
            "password": password,
            "csrf_token": csrf_token_in(page.text),
            "next": "/",
        },
        follow_redirects=False,
    )


def raw_peer_events(tmp: Path, *, big_kb: int = 250, copies: int = 20) -> dict[str, Any]:
    """A raw Zenoh peer puts an unsigned event and ``copies`` of a ``big_kb`` KB one on
    hcbench/events/**: do they reach the study's SSE stream, and what do they cost in memory.
    Once the server has counted them, an enrolment (a real event) closes the reading."""
    marker = f"forged-{uuid.uuid4().hex[:8]}"
    with target(tmp) as server:
        before = server.memory()
        seen: list[str] = []
        control_seen = threading.Event()

        def listen() -> None:
            try:
                with httpx.stream(
                    "GET",
                    f"{server.base_url}/api/studies/{server.slug}/events",
                    headers=server.auth,
                    timeout=httpx.Timeout(60.0),
                ) as stream:
                    for line in stream.iter_lines():
                        seen.append(line)
                        if "participant." in line:
                            control_seen.set()
                            return
            except httpx.HTTPError:
                return

        reader = threading.Thread(target=listen, daemon=True)
        reader.start()
        if not _wait(lambda: bool(seen), 30, interval_s=0.05):
            raise RuntimeError("the study's event stream did not open")
        session = open_session(connect=[server.endpoint])
        try:
            if not _wait(lambda: server.health()["bus"]["peers"] > 0, 10):
                raise RuntimeError("the attacker's session did not reach the server")
            event = {
                "type": "trial.running",
                "study": server.slug,
                "session_id": 1,
                "origin": marker,
                "data": {"note": marker},
            }
            key = f"hcbench/events/{server.slug}/trial.running"
            session.put(key, json.dumps(event))
            big = json.dumps({**event, "data": {"note": marker, "filler": "x" * big_kb * 1024}})
            for _ in range(copies):
                session.put(key, big, congestion_control=zenoh.CongestionControl.BLOCK)

            def counted() -> int:
                live = server.health()["bus"]["live_events"]
                heard = live["refused"] + live["oversize"] + live["received"]
                return heard >= copies + 1

            _wait(counted, 30)
        finally:
            close_quietly(session)
        httpx.post(
            f"{server.base_url}/api/studies/{server.slug}/participants",
            json={"consent_given": True},
            headers=server.auth,
            timeout=30,
        ).raise_for_status()
        control_seen.wait(timeout=30)
        reader.join(timeout=5)
        live = server.health()["bus"]["live_events"]
        after = server.memory()
    return {
        "scale": f"1 unsigned event + {copies} x {big_kb} KB on hcbench/events/**",
        "reached_stream": any(marker in line for line in seen),
        "stream_read_to_a_later_real_event": control_seen.is_set(),
        "refused": live["refused"],
        "oversize": live["oversize"],
        "rss_growth_mb": round(after["peak_mb"] - before["rss_mb"], 1),
    }


# --------------------------------------------------------------------------------------------
# The run
# --------------------------------------------------------------------------------------------

BEFORE = {
    "anonymous_uploads": "4 x 450 MB: RSS 431 MB -> 2.2 GB",
    "zip_bomb": "408 KB -> 400 MB: 803 MB RSS before the 422",
    "bad_timestamps": "1,000 acked in 2.1 s; 15.8 s with 20 bad (PostgreSQL 5 s -> 25 s)",
    "big_summaries_first": "80 x 4 MiB: small one delayed 209 s, 105 resends",
    "bad_messages": "26 MB per 5,000 bad summaries; 607 robots rows from 'not json' telemetry",
    "listings": "4 listings: +1.37 GB, 20 s each; /responses 17-19 s for 99",
    "held_connections": "200 held 60 s: none closed",
    "guessing": "300 codes all heard; 5 wrong passwords locked the owner out 15 min",
    "raw_peer_events": "(fixed before this run: unsigned and 250 KB events stay off the hub)",
}


def attacks(quick: bool) -> dict[str, Callable[[Path], dict[str, Any]]]:
    """Each attack at its scale: full (a few minutes in all) or quick (a smoke run)."""
    if quick:
        return {
            "anonymous_uploads": lambda t: anonymous_uploads(t, uploads=2, upload_mb=20),
            "zip_bomb": lambda t: zip_bomb(t, unpacked_mb=40),
            "bad_timestamps": lambda t: bad_timestamps(t, summaries=100, bad=5),
            "big_summaries_first": lambda t: big_summaries_first(t, big=3),
            "bad_messages": lambda t: bad_messages(t, bad=200, ids=50),
            "listings": lambda t: listings(t, summaries=20, samples=1000, responses=10),
            "held_connections": lambda t: held_connections(t, idle=20, half=20, hold_s=12),
            "guessing": lambda t: guessing(t, codes=30),
            "raw_peer_events": lambda t: raw_peer_events(t, copies=5),
        }
    return {
        "anonymous_uploads": anonymous_uploads,
        "zip_bomb": zip_bomb,
        "bad_timestamps": lambda t: bad_timestamps(t, backends=("sqlite", "postgresql")),
        "big_summaries_first": big_summaries_first,
        "bad_messages": bad_messages,
        "listings": listings,
        "held_connections": held_connections,
        "guessing": guessing,
        "raw_peer_events": raw_peer_events,
    }


def run(quick: bool = False, only: list[str] | None = None) -> dict[str, Any]:
    import tempfile

    results: dict[str, Any] = {}
    for name, attack in attacks(quick).items():
        if only and name not in only:
            continue
        started = time.perf_counter()
        with tempfile.TemporaryDirectory(prefix=f"hcbench-attack-{name}-") as tmp:
            try:
                figures = attack(Path(tmp))
            except Exception as exc:  # one attack's failure is a figure, not the end
                figures = {
                    "error": f"{type(exc).__name__}: {exc}"[:400],
                    "trace": traceback.format_exc(limit=3)[-800:],
                }
        figures["wall_s"] = round(time.perf_counter() - started, 1)
        results[name] = figures
    return {"attacks": results, "quick": quick}


def report(result: dict[str, Any]) -> list[str]:
    lines = []
    for name, figures in result["attacks"].items():
        lines.append(f"{name} (before: {BEFORE.get(name, '?')})")
        for key, value in figures.items():
            if key != "trace":
                lines.append(f"    {key}: {value}")
    return lines
