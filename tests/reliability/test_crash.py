"""kill -9 the real server in the middle of a load, restart it on the same database, let the
clients retry: every acknowledged answer and robot summary is there exactly once, and the
database passes its integrity checks. On SQLite and on PostgreSQL."""

from __future__ import annotations

import asyncio
import contextlib
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
import sqlalchemy as sa

from app.db import make_engine, upgrade_database
from tests.support.bus import loopback_endpoint
from tests.support.databases import (
    backends,
    postgres_server_url,
    private_postgres_database,
    sqlite_url,
)
from tests.support.load import (
    SimulatedRobot,
    Tally,
    prepare_tablets,
    submit_until_acknowledged,
)
from tests.support.server import RunningServer, free_port, server_env, start_server, stop_server
from tests.support.waiting import wait_until

pytestmark = pytest.mark.slow

SECRET = "crash-test-secret-key-0123456789-abcdefghijklmnop"
TABLETS = 40
ROBOTS = 3
RUNS_PER_ROBOT = 5
KILL_AFTER_ACKS = 12
"""Acknowledgements (answers and summaries) seen before the server is killed."""
DEADLINE_S = 150


@pytest.fixture(params=backends())
def crash_database(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[str]:
    if request.param == "sqlite":
        url = sqlite_url(tmp_path / "hcbench.sqlite3")
        upgrade_database(url)
        yield url
        return
    server = postgres_server_url()
    assert server is not None
    with private_postgres_database(server, "crash") as url:
        upgrade_database(url)
        yield url


def integrity_problems(url: str) -> list[str]:
    """What the database's own checks find wrong (empty when none)."""
    engine = make_engine(url)
    problems: list[str] = []
    try:
        with engine.connect() as db:
            if engine.dialect.name == "sqlite":
                verdict = db.exec_driver_sql("PRAGMA integrity_check").scalars().all()
                if verdict != ["ok"]:
                    problems.append(f"integrity_check: {verdict}")
                orphans = db.exec_driver_sql("PRAGMA foreign_key_check").all()
                problems += [f"foreign key broken: {row}" for row in orphans]
            else:
                unvalidated = db.execute(
                    sa.text("SELECT conname FROM pg_constraint WHERE NOT convalidated")
                ).scalars()
                problems += [f"constraint not validated: {name}" for name in unvalidated]
                invalid = db.execute(
                    sa.text(
                        "SELECT c.relname FROM pg_index i JOIN pg_class c "
                        "ON c.oid = i.indexrelid WHERE NOT i.indisvalid"
                    )
                ).scalars()
                problems += [f"index not valid: {name}" for name in invalid]
                orphans = db.execute(
                    sa.text(
                        "SELECT count(*) FROM answers a LEFT JOIN responses r "
                        "ON r.id = a.response_id WHERE r.id IS NULL"
                    )
                ).scalar_one()
                if orphans:
                    problems.append(f"{orphans} answers without their response")
    finally:
        engine.dispose()
    return problems


def stored_counts(url: str) -> tuple[dict[str, int], dict[str, int], dict[int, int]]:
    """Responses per client_id, summaries per message_id, answers per response."""
    engine = make_engine(url)
    try:
        with engine.connect() as db:
            responses = dict(
                db.execute(
                    sa.text("SELECT client_id, count(*) FROM responses GROUP BY client_id")
                ).all()
            )
            summaries = dict(
                db.execute(
                    sa.text("SELECT message_id, count(*) FROM robot_summaries GROUP BY message_id")
                ).all()
            )
            answers = dict(
                db.execute(
                    sa.text("SELECT response_id, count(*) FROM answers GROUP BY response_id")
                ).all()
            )
    finally:
        engine.dispose()
    return (
        {str(k): v for k, v in responses.items()},
        {str(k): v for k, v in summaries.items()},
        answers,
    )


def test_kill_9_mid_load_then_restart_loses_and_duplicates_nothing(
    crash_database: str, tmp_path: Path
) -> None:
    url = crash_database
    jobs = prepare_tablets(url, SECRET, TABLETS, "crash")
    port, endpoint = free_port(), loopback_endpoint()
    env = server_env(
        tmp_path,
        url,
        HCBENCH_SECRET_KEY=SECRET,
        HCBENCH_ZENOH_ENABLED="true",
        HCBENCH_ZENOH_LISTEN=endpoint,
        HCBENCH_ZENOH_RETRY_MAX_S="0.5",
    )
    servers: list[RunningServer] = [start_server(env, tmp_path, port, label="-first")]
    tally = Tally()
    deadline = time.monotonic() + DEADLINE_S
    robots = [
        SimulatedRobot(
            f"robot-{index}",
            endpoint,
            runs=RUNS_PER_ROBOT,
            run_s=0.4,
            telemetry_hz=20,
            tally=tally,
            deadline=deadline,
        )
        for index in range(ROBOTS)
    ]
    killed_at_acks: list[int] = []

    def kill_then_restart() -> None:
        # Kill once enough is acknowledged, or at the load's deadline whatever came through.
        with contextlib.suppress(AssertionError):
            wait_until(
                lambda: len(tally.acknowledged) >= KILL_AFTER_ACKS,
                timeout_s=max(0.0, deadline - time.monotonic()),
                what=f"{KILL_AFTER_ACKS} acknowledged submissions",
                interval_s=0.005,
            )
        first = servers[0]
        first.process.kill()  # SIGKILL: no shutdown, no flush, no goodbye
        first.process.wait(timeout=10)
        killed_at_acks.append(len(tally.acknowledged))
        servers.append(start_server(env, tmp_path, port, label="-restarted"))

    killer = threading.Thread(target=kill_then_restart, daemon=True)
    health: dict = {}
    try:
        for robot in robots:
            robot.start()
        killer.start()
        asyncio.run(
            submit_until_acknowledged(
                servers[0].base_url,
                jobs,
                concurrency=8,
                tally=tally,
                deadline=deadline,
                repeat_acknowledged=True,
            )
        )
        for robot in robots:
            robot.join(timeout=max(1.0, deadline - time.monotonic()))
        killer.join(timeout=30)
    finally:
        for server in servers[1:]:
            if server.process.poll() is None:
                health = httpx.get(f"{server.base_url}/healthz", timeout=5).json()
            stop_server(server)
        if servers[0].process.poll() is None:
            stop_server(servers[0])

    for robot in robots:
        assert robot.error is None, robot.error
    assert killed_at_acks, "the server was never killed"
    assert killed_at_acks[0] < TABLETS + ROBOTS * RUNS_PER_ROBOT, "killed after the load"
    assert tally.transport_errors > 0, "no client ever saw the server down"
    assert len(servers) == 2 and servers[1].process.returncode is not None

    client_ids = {job.client_id for job in jobs}
    message_ids = {m for robot in robots for m in robot.message_ids}
    assert tally.acknowledged == client_ids | message_ids, "a client gave up unacknowledged"

    responses, summaries, answers = stored_counts(url)
    assert responses == dict.fromkeys(client_ids, 1), "an answer lost or stored twice"
    assert summaries == dict.fromkeys(message_ids, 1), "a summary lost or stored twice"
    assert set(answers.values()) == {18} and len(answers) == TABLETS
    assert integrity_problems(url) == []
    assert health["status"] == "ok", health
    print(  # the figures docs/reliability.md quotes (pytest -s shows them)
        f"\ncrash: killed after {killed_at_acks[0]} acks; {tally.transport_errors} transport "
        f"errors, {tally.retries} retries; {len(client_ids)} answers and {len(message_ids)} "
        f"summaries each stored once; duplicates acked after restart: "
        f"{health['bus']['counters']['duplicates']}"
    )
