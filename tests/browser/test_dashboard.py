"""The experimenter's dashboard live in Debian's Chromium: results, live map, every page.

A real server with its Zenoh bus; the test plays the robot (a real Zenoh session publishing
telemetry and a summary) and the participant (a tablet page answering RoSAS), and watches the
results page and the console change without a reload.
"""

from __future__ import annotations

import json
import time
from typing import Any

import pytest

from hcbench_robot.client import RobotClient
from tests.browser.conftest import sign_in
from tests.factories import summary_document
from tests.support.waiting import wait_until

pytestmark = [pytest.mark.browser, pytest.mark.slow]

STUDY = "live"
# The bar is "on screen within 2 s"; speed is measured in bench/results_page.py, not
# asserted here (a loaded CI machine would make a timed assertion flaky). The test asserts that
# the page changes by itself, without a reload, and records how long it took.
LIVE_TIMEOUT_MS = 15_000
LATENCIES_MS: dict[str, float] = {}


def session_state(api, session_id: int) -> dict[str, Any]:  # type: ignore[no-untyped-def]
    return api.get(f"/api/studies/{STUDY}/sessions/{session_id}").json()


def all_trials(state: dict[str, Any]) -> list[dict[str, Any]]:
    return state["baselines"] + [t for b in state["blocks"] for t in b["trials"]]


def advance_to_robot_trial(api, session_id: int) -> dict[str, Any]:  # type: ignore[no-untyped-def]
    """Run (start, stop) every trial before the first robot trial, then start that one."""
    for _ in range(20):
        state = session_state(api, session_id)
        action = state["next_action"]
        assert action["kind"] == "start_trial", action
        trial = next(t for t in all_trials(state) if t["id"] == action["trial_id"])
        assert api.post(f"/api/studies/{STUDY}/trials/{trial['id']}/start").status_code == 200
        if trial["robot_id"] and trial["kind"] == "condition":
            return trial
        assert api.post(f"/api/studies/{STUDY}/trials/{trial['id']}/stop").status_code == 200
    raise AssertionError("no robot trial in the plan")


def finish_block(api, session_id: int) -> None:  # type: ignore[no-untyped-def]
    """Run the trials left until the block's questionnaire is due."""
    for _ in range(10):
        action = session_state(api, session_id)["next_action"]
        if action["kind"] == "await_questionnaire":
            return
        assert action["kind"] == "start_trial", action
        api.post(f"/api/studies/{STUDY}/trials/{action['trial_id']}/start")
        api.post(f"/api/studies/{STUDY}/trials/{action['trial_id']}/stop")
    raise AssertionError("the block never asked for its questionnaire")


def stream_pose_until_drawn(robot, console, trial_id: int, x: float, y: float) -> float:  # type: ignore[no-untyped-def]
    """Publish the pose at about 20 Hz, as a robot does, until the console's map shows it; in ms."""
    started = time.monotonic()
    expected = [f"{x:.3f}", f"{y:.3f}"]

    def drawn() -> bool:
        robot.publish_telemetry(
            {
                "schema": "hcbench.robot-telemetry/1",
                "robot_id": "robot-1",
                "stamp": "2026-12-12T10:00:00+00:00",
                "trial_id": trial_id,
                "pose": {"x": x, "y": y, "theta": 0.5},
                "velocity": {"linear_mps": 0.3},
                "people": [{"track_id": "p1", "x": 1.8, "y": 3.0}],
            }
        )
        shown = console.evaluate(
            "() => { const d = document.getElementById('room-map').dataset;"
            " return [d.robotX, d.robotY]; }"
        )
        return shown == expected

    wait_until(
        drawn,
        timeout_s=LIVE_TIMEOUT_MS / 1000,
        what=f"the map to draw the robot at ({x}, {y})",
        interval_s=0.05,
    )
    return (time.monotonic() - started) * 1000


def counter(page, name: str) -> int:  # type: ignore[no-untyped-def]
    return int(page.get_by_test_id("results").get_attribute(f"data-{name}") or -1)


def wait_for_change(page, selector: str, before: str) -> float:  # type: ignore[no-untyped-def]
    """Milliseconds until the element's HTML differs from ``before``."""
    started = time.monotonic()
    page.wait_for_function(
        "([s, before]) => document.querySelector(s).innerHTML !== before",
        arg=[selector, before],
        timeout=LIVE_TIMEOUT_MS,
    )
    return (time.monotonic() - started) * 1000


def test_results_and_live_map_follow_the_bus_and_the_tablet(
    browser, bus_live_server, artifacts_dir
) -> None:  # type: ignore[no-untyped-def]
    live = bus_live_server
    api = live.api()
    created = api.post("/api/studies", json={"slug": STUDY, "template": "carton-task"})
    assert created.status_code == 201, created.text
    api.post(f"/api/studies/{STUDY}/participants", json={"consent_given": True, "age": 31})
    session_id = api.post(f"/api/studies/{STUDY}/participants/P001/sessions").json()["id"]
    api.post(f"/api/studies/{STUDY}/sessions/{session_id}/start")

    requests: list[str] = []
    context = browser.new_context(viewport={"width": 1366, "height": 768})
    context.on("request", lambda r: requests.append(r.url))
    results = context.new_page()
    sign_in(results, live)
    results.goto(f"{live.url}/studies/{STUDY}/results")
    results.wait_for_function("Number(document.getElementById('results').dataset.updates) >= 1")
    results.wait_for_selector("#live-indicator.on")
    assert counter(results, "responses") == 0
    assert "No data yet" in results.get_by_test_id("figure-factor_means").inner_text()
    results.screenshot(path=str(artifacts_dir / "results-empty.png"), full_page=True)

    with RobotClient("robot-1", connect=[live.zenoh_endpoint]) as robot:
        assert robot.wait_for_server(10), "the server's bus never answered"
        trial = advance_to_robot_trial(api, session_id)

        # The live map on the console follows telemetry.
        console = context.new_page()
        console.goto(f"{live.url}/studies/{STUDY}/sessions/{session_id}")
        console.wait_for_selector("#room-map circle")
        console.wait_for_function(
            "document.getElementById('robot-status').textContent.includes('running trial')"
        )
        for x, y in [(0.6, 1.0), (1.2, 2.5)]:
            LATENCIES_MS[f"map ({x}, {y})"] = stream_pose_until_drawn(
                robot, console, trial["id"], x, y
            )
        assert console.locator('#room-map [data-track="p1"]').count() == 1
        # The badge turns online once the robot has been heard (the registry flushes each second).
        console.wait_for_function(
            "document.getElementById('robot-status').classList.contains('online')",
            timeout=LIVE_TIMEOUT_MS,
        )
        console.screenshot(path=str(artifacts_dir / "console-live-map.png"), full_page=True)

        # The trial ends without metrics first: the results count it...
        # (Wait for the count itself: on a busy machine the quality table may also change
        # from an earlier event's refresh, before the stop's one lands.)
        assert counter(results, "trials-completed") < 1
        started = time.monotonic()
        api.post(f"/api/studies/{STUDY}/trials/{trial['id']}/stop")
        results.wait_for_function(
            "() => Number(document.querySelector('[data-testid=results]')"
            ".getAttribute('data-trials-completed')) >= 1",
            timeout=LIVE_TIMEOUT_MS,
        )
        LATENCIES_MS["results after trial stop"] = (time.monotonic() - started) * 1000
        # ...then its robot's summary arrives over Zenoh, and Table II gains the metrics.
        before = results.inner_html("[data-table='table-2']")
        ack = robot.publish_summary(summary_document(trial_id=trial["id"]))
        assert ack is not None and ack.status == "assigned", ack
        LATENCIES_MS["results after summary"] = wait_for_change(
            results, "[data-table='table-2']", before
        )
        assert "R_dist" in results.get_by_test_id("table-2").inner_text()
        results.wait_for_selector("[data-figure='metric_means'] .main-svg")
        # The console shows the run's metrics the moment the summary is stored.
        console.wait_for_selector("#last-run:not([hidden])", timeout=LIVE_TIMEOUT_MS)
        assert "R dist" in console.get_by_test_id("last-run").inner_text()

    # The participant answers on the tablet; Fig. 3 appears on the results page.
    finish_block(api, session_id)
    pairing = api.post(f"/api/studies/{STUDY}/sessions/{session_id}/tablet/pairing").json()
    tablet_context = browser.new_context(viewport={"width": 800, "height": 1280}, has_touch=True)
    tablet_context.on("request", lambda r: requests.append(r.url))
    tablet = tablet_context.new_page()
    tablet.goto(pairing["url"])
    tablet.wait_for_selector("#screen-questionnaire:not([hidden])")
    for item in tablet.locator("li.item").all():
        word = item.get_attribute("data-item")
        tablet.locator(f'.choice[data-item="{word}"][data-value="7"]').tap()
    before = results.inner_html("[data-table='alpha']")
    tapped = time.monotonic()
    tablet.locator("#q-submit").tap()
    tablet.wait_for_selector("#screen-thanks:not([hidden])")
    results.wait_for_function(
        "Number(document.getElementById('results').dataset.responses) === 1",
        timeout=LIVE_TIMEOUT_MS,
    )
    LATENCIES_MS["results after tablet submit"] = (time.monotonic() - tapped) * 1000
    # Alpha needs every item: the first view after the answer shows the fresh descriptives
    # and the previous alpha marked updating; the recomputed view follows.
    results.wait_for_function(
        "before => document.querySelector(\"[data-table='alpha']\").innerHTML !== before",
        arg=before,
        timeout=LIVE_TIMEOUT_MS,
    )
    results.wait_for_selector("[data-figure='factor_means'] .main-svg")
    results.screenshot(path=str(artifacts_dir / "results-live.png"), full_page=True)
    tablet_context.close()

    # Filters re-ask the server; a scenario without data shows no trials.
    results.get_by_label("Scenario").select_option("perpendicular")
    results.wait_for_function(
        "document.querySelector('[data-download=json]').href.includes('scenario=perpendicular')"
    )
    context.close()

    (artifacts_dir / "live-latency.json").write_text(json.dumps(LATENCIES_MS, indent=2))

    # Nothing left the machine: every request of every page went to the local server.
    assert requests, "the pages made no requests at all?"
    assert all(url.startswith(f"{live.url}/") for url in requests), sorted(
        {u for u in requests if not u.startswith(live.url)}
    )
