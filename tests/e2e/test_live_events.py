"""The live event stream of a visit, on a real server: snapshot, live events, resume."""

from __future__ import annotations

import itertools
import threading
from pathlib import Path

import httpx
import pytest

from tests.support.server import (
    create_token_in_process,
    running_server,
    server_client,
    server_env,
    set_up_like_hcbench_setup,
)
from tests.support.sse import sse_events

pytestmark = pytest.mark.slow


def read_events(response: httpx.Response, count: int) -> list[tuple[str | None, str, dict]]:
    """The first ``count`` server-sent events (id, event, data) of a streaming response."""
    return list(itertools.islice(sse_events(response.iter_lines()), count))


def test_session_stream_snapshot_live_and_resume(tmp_path: Path) -> None:
    env = server_env(tmp_path)
    username, _password = set_up_like_hcbench_setup(env)
    token = create_token_in_process(env, username, "e2e")
    headers = {"Authorization": f"Bearer {token}"}
    with running_server(env, tmp_path) as server:
        api = server_client(server.base_url, headers=headers, timeout=10)
        api.post("/api/studies/demo/participants", json={"consent_given": True})
        sid = api.post("/api/studies/demo/participants/P001/sessions").json()["id"]
        url = f"{server.base_url}/api/studies/demo/sessions/{sid}/events"
        received: list = []
        subscribed = threading.Event()

        def listen() -> None:
            with httpx.stream("GET", url, headers=headers, timeout=20) as response:
                assert response.headers["content-type"].startswith("text/event-stream")
                events = sse_events(response.iter_lines())
                # The stream subscribes before it reads the snapshot: from here on, nothing
                # published is missed.
                received.append(next(events))
                subscribed.set()
                received.extend(itertools.islice(events, 2))

        listener = threading.Thread(target=listen)
        listener.start()
        assert subscribed.wait(timeout=20), "no snapshot"
        api.post(f"/api/studies/demo/sessions/{sid}/start")
        state = api.get(f"/api/studies/demo/sessions/{sid}").json()
        api.post(f"/api/studies/demo/trials/{state['next_action']['trial_id']}/start")
        listener.join(timeout=20)
        kinds = [kind for _id, kind, _data in received]
        assert kinds == ["snapshot", "session.started", "trial.running"]
        assert received[0][2]["session"]["id"] == sid
        started_id = received[1][0]
        assert started_id

        # Reconnect after the first live event: the missed one is replayed, no snapshot.
        with httpx.stream(
            "GET", url, headers={**headers, "Last-Event-ID": started_id}, timeout=20
        ) as r:
            (replayed,) = read_events(r, 1)
        assert replayed[1] == "trial.running" and replayed[0] == received[2][0]

        # An id the server does not know (e.g. after a restart) gets a fresh snapshot.
        with httpx.stream(
            "GET", url, headers={**headers, "Last-Event-ID": "gone"}, timeout=20
        ) as r:
            (fresh,) = read_events(r, 1)
        assert fresh[1] == "snapshot"
        assert fresh[2]["session"]["next_action"]["kind"] == "stop_trial"

        other = httpx.get(
            f"{server.base_url}/api/studies/demo/sessions/999/events", headers=headers
        )
        assert other.status_code == 404
        anonymous = httpx.get(url)
        assert anonymous.status_code == 401
