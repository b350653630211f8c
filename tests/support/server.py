"""Start the real `hcbench` server process on a free loopback port."""

from __future__ import annotations

import atexit
import os
import re
import shutil
import socket
import subprocess
import sys
import tempfile
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import httpx

from tests.support.waiting import wait_until

LOOPBACK = "127.0.0.1"


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((LOOPBACK, 0))
        return sock.getsockname()[1]


def server_env(data_dir: Path, database_url: str | None = None, **extra: str) -> dict[str, str]:
    env = {
        k: v
        for k, v in os.environ.items()
        if not k.startswith("HCBENCH_") or k.startswith("HCBENCH_TEST")
    }
    env.update(
        HCBENCH_DATA_DIR=str(data_dir),
        HCBENCH_SECRET_KEY="server-test-secret-key-0123456789-abcdefghijkl",
        HCBENCH_ZENOH_ENABLED="false",
        HCBENCH_LOG_LEVEL="warning",
        # A test server computes no results page as it starts (tests of that turn it on):
        # seconds of CPU each, beside the other tests on two cores.
        HCBENCH_WARM_RESULTS_VIEWS="0",
    )
    if database_url:
        env["HCBENCH_DATABASE_URL"] = database_url
    env.update(extra)
    return env


def hcbench(args: list[str], env: Mapping[str, str], stdin: str | None = None) -> str:
    """Run the CLI as a separate process and return its standard output (fails on error)."""
    result = subprocess.run(
        [sys.executable, "-m", "app.cli", *args],
        env=dict(env),
        input=stdin,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert result.returncode == 0, f"hcbench {args} failed:\n{result.stdout}\n{result.stderr}"
    return result.stdout


_ADMIN = re.compile(r"username: (\S+)\s+password: (\S+)")


def setup_and_read_admin(env: Mapping[str, str]) -> tuple[str, str]:
    output = hcbench(["setup"], env)
    match = _ADMIN.search(output)
    assert match, f"setup printed no admin credentials:\n{output}"
    return match.group(1), match.group(2)


SQLITE_FILE = "hcbench.sqlite3"
_setup_template: tuple[Path, str, str] | None = None


def set_up_like_hcbench_setup(env: Mapping[str, str]) -> tuple[str, str]:
    """Leave in ``env``'s data directory what `hcbench setup` leaves there (the migrated SQLite
    file, the first admin, the demo study); return the admin's username and password.

    `hcbench setup` runs for real once per test process, into a template directory, and each
    call copies its database file: the run costs seconds of CPU (a process importing the app,
    the migrations, 20 demo participants) and reads nothing of ``env`` but where the database
    is. A server on PostgreSQL (HCBENCH_DATABASE_URL) gets the real run each time. Tests of
    `hcbench setup` itself call :func:`setup_and_read_admin`.
    """
    global _setup_template
    if env.get("HCBENCH_DATABASE_URL"):
        return setup_and_read_admin(env)
    target = Path(env["HCBENCH_DATA_DIR"])
    assert not (target / SQLITE_FILE).exists(), f"{target} is set up already"
    if _setup_template is None:
        template = Path(tempfile.mkdtemp(prefix="hcbench-setup-template-"))
        atexit.register(shutil.rmtree, template, ignore_errors=True)
        username, password = setup_and_read_admin({**env, "HCBENCH_DATA_DIR": str(template)})
        _setup_template = (template, username, password)
    template, username, password = _setup_template
    target.mkdir(parents=True, exist_ok=True)
    for name in (SQLITE_FILE, f"{SQLITE_FILE}-wal", f"{SQLITE_FILE}-shm"):
        if (template / name).exists():
            shutil.copy(template / name, target / name)  # keeps the file private (0600)
    return username, password


def create_token_in_process(env: Mapping[str, str], username: str, name: str) -> str:
    """A new API token of ``username`` in ``env``'s database, made by the service function
    `hcbench create-token` calls, in this process (a CLI process spends seconds importing).
    """
    from app.db import make_engine, session_scope
    from app.services.users import create_api_token, get_user_by_username

    url = env.get("HCBENCH_DATABASE_URL") or (
        f"sqlite:///{Path(env['HCBENCH_DATA_DIR']) / SQLITE_FILE}"
    )
    engine = make_engine(url)
    try:
        with session_scope(engine) as session:
            user = get_user_by_username(session, username)
            assert user is not None, f"no user {username!r} in {url}"
            _token, secret = create_api_token(session, user=user, name=name)
    finally:
        engine.dispose()
    return secret


@dataclass
class RunningServer:
    base_url: str
    process: subprocess.Popen[str]
    log_path: Path

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")


def start_server(
    env: Mapping[str, str], log_dir: Path, port: int | None = None, *, label: str = ""
) -> RunningServer:
    """Start `hcbench serve` on 127.0.0.1 and wait until /healthz answers 200."""
    port = port or free_port()
    log_path = log_dir / f"server-{port}{label}.log"
    with log_path.open("w") as log:
        process = subprocess.Popen(
            [sys.executable, "-m", "app.cli", "serve", "--host", LOOPBACK, "--port", str(port)],
            env=dict(env),
            stdout=log,
            stderr=subprocess.STDOUT,
            text=True,
        )
    server = RunningServer(f"http://{LOOPBACK}:{port}", process, log_path)
    try:
        wait_until_healthy(server)
    except BaseException:
        stop_server(server)
        raise
    return server


def stop_server(server: RunningServer) -> None:
    server.process.terminate()
    try:
        server.process.wait(timeout=10)
    except subprocess.TimeoutExpired:
        server.process.kill()
        server.process.wait(timeout=10)


@contextmanager
def running_server(
    env: Mapping[str, str], log_dir: Path, port: int | None = None
) -> Iterator[RunningServer]:
    server = start_server(env, log_dir, port)
    try:
        yield server
    finally:
        stop_server(server)


REQUEST_TIMEOUT_S = 60.0
"""How long a test's client waits for a page of a real server: the studies page computes each
study's data-quality counts, seconds of CPU on a 2-core machine running the suite (httpx's
default of 5 s timed out there)."""

SERVER_START_TIMEOUT_S = 120.0
"""How long a `hcbench serve` may take to answer /healthz: importing pandas and the app
and opening Zenoh takes a few seconds alone, and far longer on a 2-core machine under load."""


CLIENT_KEEPALIVE_EXPIRY_S = 1.0
"""A test's client drops a pooled connection idle for this long, well inside the server's
keep-alive (5 s): a client that reuses a connection the moment the server closes it gets
'connection reset by peer' (seen in CI, when a browser step left the API client idle ~5 s)."""


def server_client(
    base_url: str,
    *,
    headers: Mapping[str, str] | None = None,
    timeout: float = REQUEST_TIMEOUT_S,
) -> httpx.Client:
    """An httpx client for a real test server, which never reuses a connection the server
    may be closing."""
    return httpx.Client(
        base_url=base_url,
        headers=dict(headers or {}),
        timeout=timeout,
        limits=httpx.Limits(keepalive_expiry=CLIENT_KEEPALIVE_EXPIRY_S),
    )


def wait_until_healthy(server: RunningServer, timeout_s: float = SERVER_START_TIMEOUT_S) -> None:
    def healthy() -> bool:
        if server.process.poll() is not None:
            raise AssertionError(f"server exited early:\n{server.log()}")
        try:
            return httpx.get(f"{server.base_url}/healthz", timeout=1.0).status_code == 200
        except httpx.TransportError:
            return False

    try:
        wait_until(healthy, timeout_s=timeout_s, what="/healthz", interval_s=0.05)
    except AssertionError as failed:
        raise AssertionError(f"{failed}; server log:\n{server.log()}") from None
