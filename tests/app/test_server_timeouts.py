"""The real server (``hcbench serve``) closes connections that hold it without a request.

uvicorn alone never closes a connection that sends nothing, or half a request, or stops
halfway through a body; app/http_server.py does, within HCBENCH_HTTP_HEADER_TIMEOUT_S and
HCBENCH_HTTP_BODY_IDLE_S. Idle kept-alive connections go after HCBENCH_HTTP_KEEP_ALIVE_S.
"""

from __future__ import annotations

import socket
import time
from collections.abc import Iterator

import pytest

from tests.support.server import RunningServer, hcbench, server_env, start_server, stop_server

TIMEOUT_S = 1
SLACK_S = 10  # a busy test machine; the point is that it closes at all


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[RunningServer]:
    data_dir = tmp_path_factory.mktemp("timeouts")
    env = server_env(
        data_dir,
        HCBENCH_HTTP_HEADER_TIMEOUT_S=str(TIMEOUT_S),
        HCBENCH_HTTP_BODY_IDLE_S=str(TIMEOUT_S),
        HCBENCH_HTTP_KEEP_ALIVE_S=str(TIMEOUT_S),
    )
    hcbench(["migrate"], env)
    running = start_server(env, data_dir)
    try:
        yield running
    finally:
        stop_server(running)


def _connect(server: RunningServer) -> socket.socket:
    host, port = server.base_url.removeprefix("http://").split(":")
    sock = socket.create_connection((host, int(port)), timeout=TIMEOUT_S + SLACK_S)
    return sock


def _seconds_until_closed(sock: socket.socket) -> float:
    """Read until the server closes (EOF or reset); how long that took. Fails on the timeout."""
    start = time.monotonic()
    try:
        while sock.recv(65536):
            pass
    except ConnectionResetError:
        pass
    except TimeoutError:
        pytest.fail(f"the server kept the connection open for over {TIMEOUT_S + SLACK_S} s")
    return time.monotonic() - start


def test_a_connection_that_sends_nothing_is_closed(server: RunningServer) -> None:
    with _connect(server) as sock:
        assert _seconds_until_closed(sock) < TIMEOUT_S + SLACK_S


def test_half_a_request_line_is_closed(server: RunningServer) -> None:
    with _connect(server) as sock:
        sock.sendall(b"GET /heal")
        assert _seconds_until_closed(sock) < TIMEOUT_S + SLACK_S


def test_a_trickled_request_head_is_closed_on_its_deadline(server: RunningServer) -> None:
    """One byte at a time keeps uvicorn's own timers off; the head's deadline does not move."""
    trickle = iter(b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Slow: " + b"a" * 100_000)
    with _connect(server) as sock:
        sock.settimeout(0.2)  # the pace of the trickle: each wait is for the server's EOF
        deadline = time.monotonic() + TIMEOUT_S + SLACK_S
        while time.monotonic() < deadline:
            try:
                sock.sendall(bytes([next(trickle)]))
                if sock.recv(1) == b"":
                    return  # closed
            except TimeoutError:
                continue
            except (BrokenPipeError, ConnectionResetError):
                return
        pytest.fail(f"a trickled request head held the connection for {TIMEOUT_S + SLACK_S} s")


def test_a_body_that_stops_halfway_is_closed(server: RunningServer) -> None:
    with _connect(server) as sock:
        sock.sendall(
            b"POST /api/studies HTTP/1.1\r\nHost: 127.0.0.1\r\n"
            b"Content-Type: application/json\r\nContent-Length: 100\r\n\r\n" + b'{"slug": '
        )
        assert _seconds_until_closed(sock) < TIMEOUT_S + SLACK_S


def test_an_idle_kept_alive_connection_is_closed(server: RunningServer) -> None:
    with _connect(server) as sock:
        sock.sendall(b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n")
        answer = b""
        while b"\r\n\r\n" not in answer:
            answer += sock.recv(65536)
        assert answer.startswith(b"HTTP/1.1 200")
        assert b"connection: close" not in answer.lower()  # kept alive, then closed when idle
        assert _seconds_until_closed(sock) < TIMEOUT_S + SLACK_S


def test_a_prompt_request_is_served(server: RunningServer) -> None:
    """The safeguard does not get in the way of an ordinary request."""
    with _connect(server) as sock:
        sock.sendall(b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n")
        answer = b""
        while chunk := sock.recv(65536):
            answer += chunk
        assert answer.startswith(b"HTTP/1.1 200")


def test_an_oversized_request_head_is_400_and_closed(server: RunningServer) -> None:
    with _connect(server) as sock:
        sock.sendall(b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Big: " + b"a" * 20_000)
        answer = b""
        try:
            while chunk := sock.recv(65536):
                answer += chunk
        except ConnectionResetError:
            pass
        assert answer.startswith(b"HTTP/1.1 400"), answer[:100]
