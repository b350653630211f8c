"""Two app instances behind one database and one Zenoh network show the same live state.

Instance A and instance B are separate `hcbench serve` processes sharing the database (the
local PostgreSQL when the suite has one, else one SQLite file) and a Zenoh network (B
connects to A's endpoint). The experimenter acts on A through its API; the browser watches
pages served by B, which learn of it only through Zenoh.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from tests.browser.conftest import LiveServer, serving, sign_in
from tests.support.bus import loopback_endpoint
from tests.support.databases import postgres_server_url, private_postgres_database, sqlite_url
from tests.support.server import (
    create_token_in_process,
    running_server,
    server_client,
    server_env,
    setup_and_read_admin,
)

pytestmark = [pytest.mark.browser, pytest.mark.slow]


@contextlib.contextmanager
def shared_database(tmp_path: Path) -> Iterator[str]:
    server = postgres_server_url()
    if server:
        with private_postgres_database(server, "two") as url:
            yield url
    else:
        yield sqlite_url(tmp_path / "shared.sqlite3")


def test_an_event_on_one_instance_reaches_a_browser_on_the_other(
    browser, tmp_path, artifacts_dir
) -> None:  # type: ignore[no-untyped-def]
    endpoint_a, endpoint_b = loopback_endpoint(), loopback_endpoint()
    with shared_database(tmp_path) as database_url:
        (tmp_path / "a").mkdir()
        (tmp_path / "b").mkdir()
        env_a = server_env(
            tmp_path / "a", database_url, HCBENCH_ZENOH_ENABLED="true",
            HCBENCH_ZENOH_LISTEN=endpoint_a,
        )  # fmt: skip
        env_b = server_env(
            tmp_path / "b", database_url, HCBENCH_ZENOH_ENABLED="true",
            HCBENCH_ZENOH_LISTEN=endpoint_b, HCBENCH_ZENOH_CONNECT=endpoint_a,
        )  # fmt: skip
        username, password = setup_and_read_admin(env_a)
        token = create_token_in_process(env_a, username, "two-instances")
        with (
            running_server(env_a, tmp_path / "a") as a,
            serving(env_b, tmp_path / "b", browser) as b,  # B's page closed before it stops
        ):
            api_a = server_client(
                a.base_url, headers={"Authorization": f"Bearer {token}"}, timeout=20
            )
            # Both instances see each other's bus.
            for server in (a, b):
                health = httpx.get(f"{server.base_url}/healthz").json()
                assert health["status"] == "ok", health

            page = browser.new_context(viewport={"width": 1366, "height": 768}).new_page()
            sign_in(page, LiveServer(b, username, password, tmp_path / "b", env_b))
            enrolled_before = api_a.get("/api/studies/demo").json()["participants_enrolled"]

            # The study overview on B counts an enrolment made on A.
            # The page's event stream has answered (its headers arrived) before A enrols.
            with page.expect_response(lambda r: r.url.endswith("/api/studies/demo/events")):
                page.goto(f"{b.base_url}/studies/demo")
            response = api_a.post("/api/studies/demo/participants", json={"consent_given": True})
            assert response.status_code == 201, response.text
            code = response.json()["code"]
            page.wait_for_selector(f'tr[data-code="{code}"]')
            assert page.get_by_test_id("enrolled").inner_text() == str(enrolled_before + 1)

            # The results page on B recounts when a trial completes on A.
            page.goto(f"{b.base_url}/studies/demo/results")
            page.wait_for_function(
                "Number(document.getElementById('results').dataset.updates) >= 1"
            )
            page.wait_for_selector("#live-indicator.on")
            completed_before = int(page.get_by_test_id("results").get_attribute(
                "data-trials-completed"
            ))  # fmt: skip
            sid = api_a.post(f"/api/studies/demo/participants/{code}/sessions").json()["id"]
            api_a.post(f"/api/studies/demo/sessions/{sid}/start")
            for _ in range(20):
                state = api_a.get(f"/api/studies/demo/sessions/{sid}").json()
                action = state["next_action"]
                assert action["kind"] == "start_trial", action
                trials = state["baselines"] + [t for bl in state["blocks"] for t in bl["trials"]]
                trial = next(t for t in trials if t["id"] == action["trial_id"])
                api_a.post(f"/api/studies/demo/trials/{trial['id']}/start")
                api_a.post(f"/api/studies/demo/trials/{trial['id']}/stop")
                if trial["kind"] == "condition":
                    break
            page.wait_for_function(
                "n => Number(document.getElementById('results').dataset.trialsCompleted) > n",
                arg=completed_before,
            )
            page.screenshot(path=str(artifacts_dir / "results-instance-b.png"), full_page=True)
            # B never saw the API calls (they went to A): it learnt of them over Zenoh.
            relay = httpx.get(f"{b.base_url}/healthz").json()["bus"]["live_events"]
            assert relay["received"] > 0, relay
