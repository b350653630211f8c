"""Uploads: no body byte read before the caller is known, bounded memory, bounded concurrency.

The in-process tests drive the ASGI app with httpx's ASGITransport, which hands the app one
request chunk per ``receive``: a counting body generator shows how much the app pulled. The
first test runs the real server (``hcbench serve``) and writes the body on a raw socket.
"""

from __future__ import annotations

import asyncio
import select
import socket
import tracemalloc
from collections.abc import AsyncIterator, Callable, Iterator
from contextlib import asynccontextmanager
from pathlib import Path

import httpx
import pytest

from app.config import Settings
from app.main import create_app
from app.models import Role
from app.uploads import UploadSlots
from tests.support.server import (
    RunningServer,
    hcbench,
    server_env,
    start_server,
    stop_server,
)
from tests.support.waiting import wait_until_async

MiB = 2**20
IMPORT = "/api/studies/import?mode=protocol"
ZIP = {"Content-Type": "application/zip"}


def upload_slots_of(client: httpx.AsyncClient) -> UploadSlots:
    return client.app.state.upload_slots  # type: ignore[attr-defined]


class CountingBody:
    """A chunked request body of ``total`` bytes that counts what the server pulled."""

    def __init__(self, total: int, chunk: int = 64 * 1024, gate: asyncio.Event | None = None):
        self.total, self.chunk, self.gate = total, chunk, gate
        self.pulled = 0

    async def __aiter__(self) -> AsyncIterator[bytes]:
        while self.pulled < self.total:
            if self.gate is not None:
                await self.gate.wait()
            self.pulled += self.chunk
            yield b"z" * self.chunk


SLOTS_TAKEN_TIMEOUT_S = 60.0
"""How long two uploads may take to start being read on a loaded machine."""


@asynccontextmanager
async def asgi_client(settings: Settings) -> AsyncIterator[httpx.AsyncClient]:
    """A client of the app (lifespan started) that streams request bodies chunk by chunk."""
    app = create_app(settings)
    async with app.router.lifespan_context(app):
        transport = httpx.ASGITransport(app=app)
        async with httpx.AsyncClient(transport=transport, base_url="http://127.0.0.1") as client:
            client.app = app  # type: ignore[attr-defined]
            yield client


# --------------------------------------------------------------------------------------------
# The real server: an anonymous 50 MB upload is answered before it is sent
# --------------------------------------------------------------------------------------------


@pytest.fixture
def server(tmp_path: Path) -> Iterator[tuple[RunningServer, dict[str, str]]]:
    env = server_env(tmp_path)
    hcbench(["migrate"], env)
    tokens = {}
    for role in ("viewer", "experimenter"):
        hcbench(["create-user", role, "--role", role, "--password-stdin"], env, stdin="pw-" * 6)
        tokens[role] = hcbench(["create-token", role], env).strip().splitlines()[-1].strip()
    running = start_server(env, tmp_path)
    try:
        yield running, tokens
    finally:
        stop_server(running)


def _chunked_upload(base_url: str, extra_headers: bytes, total: int) -> tuple[int, bytes]:
    """Write a chunked upload of ``total`` bytes until an answer comes; (bytes written, answer)."""
    host, port = base_url.removeprefix("http://").split(":")
    chunk = b"%x\r\n" % (64 * 1024) + b"z" * (64 * 1024) + b"\r\n"
    written, answer = 0, b""
    with socket.create_connection((host, int(port)), timeout=30) as sock:
        sock.sendall(
            b"POST " + IMPORT.encode() + b" HTTP/1.1\r\nHost: 127.0.0.1\r\n"
            b"Content-Type: application/zip\r\nTransfer-Encoding: chunked\r\n"
            + extra_headers
            + b"\r\n"
        )
        sock.setblocking(False)
        while b"\r\n\r\n" not in answer:
            readable, writable, _ = select.select([sock], [sock] if written < total else [], [], 30)
            assert readable or writable, f"no answer after {written} bytes written"
            if readable:
                data = sock.recv(65536)
                if not data:
                    break
                answer += data
            elif writable:
                try:
                    written += sock.send(chunk)
                except (BrokenPipeError, ConnectionResetError):
                    break  # the server closed after answering: read what it said
        if b"\r\n\r\n" not in answer:
            sock.setblocking(True)
            answer += sock.recv(65536)
    return written, answer


def test_refused_uploads_are_answered_before_the_body_is_read(server) -> None:  # type: ignore[no-untyped-def]
    running, tokens = server
    total = 50 * MiB
    cases = {
        b"": b"401",
        b"Authorization: Bearer " + tokens["viewer"].encode() + b"\r\n": b"403",
    }
    for headers, status in cases.items():
        written, answer = _chunked_upload(running.base_url, headers, total)
        head = answer.split(b"\r\n\r\n")[0].lower()
        assert head.startswith(b"http/1.1 " + status), answer[:300]
        assert b"connection: close" in head
        # Kernel buffers on loopback take a few MB; the old middleware read all 50 before.
        assert written < total // 3, f"{written} bytes were taken before the {status.decode()}"


# --------------------------------------------------------------------------------------------
# In process: memory, the CSRF form, concurrency
# --------------------------------------------------------------------------------------------


def test_an_upload_over_the_limit_is_413_with_bounded_memory(
    settings: Settings, token_for: Callable[[Role], dict[str, str]]
) -> None:
    limit = 24 * MiB
    small = settings.model_copy(update={"max_bundle_bytes": limit})
    headers = {**token_for(Role.experimenter), **ZIP}
    body = CountingBody(3 * limit)

    async def scenario() -> tuple[httpx.Response, int]:
        async with asgi_client(small) as client:
            tracemalloc.start()
            try:
                response = await client.post(IMPORT, content=body, headers=headers)
                return response, tracemalloc.get_traced_memory()[1]
            finally:
                tracemalloc.stop()

    response, peak = asyncio.run(scenario())
    assert response.status_code == 413, response.text
    assert f"the limit is {limit} bytes" in response.json()["detail"]
    assert response.headers["connection"] == "close"
    assert limit < body.pulled <= limit + 2 * body.chunk  # stopped at the limit, not drained
    assert peak < 8 * MiB, f"peak {peak / MiB:.1f} MiB in memory for a {limit / MiB:.0f} MiB limit"


def test_anonymous_multipart_upload_is_not_parsed_for_a_csrf_token(settings: Settings) -> None:
    body = CountingBody(8 * MiB)
    headers = {"Content-Type": "multipart/form-data; boundary=xyz"}

    async def scenario() -> httpx.Response:
        async with asgi_client(settings) as client:
            return await client.post(IMPORT, content=body, headers=headers)

    response = asyncio.run(scenario())
    assert response.status_code == 401, response.text
    assert body.pulled == 0
    assert response.headers["connection"] == "close"


def test_uploads_over_the_concurrency_bound_are_429_unread(
    settings: Settings, token_for: Callable[[Role], dict[str, str]]
) -> None:
    bounded = settings.model_copy(update={"max_concurrent_uploads": 2})
    headers = {**token_for(Role.experimenter), **ZIP}

    async def scenario() -> None:
        gate = asyncio.Event()
        held = [CountingBody(4 * 64 * 1024, gate=gate) for _ in range(2)]
        async with asgi_client(bounded) as client:
            slow = [
                asyncio.create_task(client.post(IMPORT, content=b, headers=headers)) for b in held
            ]
            app_slots = upload_slots_of(client)
            # Both uploads are being read (waiting on the gate).
            await wait_until_async(
                lambda: app_slots.held >= 2,
                timeout_s=SLOTS_TAKEN_TIMEOUT_S,
                what="both uploads to take their places",
                interval_s=0.01,
            )
            third = CountingBody(MiB)
            refused = await client.post(IMPORT, content=third, headers=headers)
            assert refused.status_code == 429, refused.text
            assert refused.headers["retry-after"].isdigit()
            assert "HCBENCH_MAX_CONCURRENT_UPLOADS" in refused.json()["detail"]
            assert third.pulled == 0
            gate.set()
            for task in slow:
                answer = await task
                assert answer.status_code == 422 and "not a zip" in answer.json()["detail"]
            assert app_slots.held == 0
            again = await client.post(IMPORT, content=b"not a zip", headers=headers)
            assert again.status_code == 422  # the places are free again

    asyncio.run(asyncio.wait_for(scenario(), timeout=60))
