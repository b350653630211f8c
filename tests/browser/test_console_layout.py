"""The session console in Chromium: one screen during a trial, and no write controls for viewers.

At 1366x768, the laptop size the issue names, the running trial's card, the room (robot
status, live map, last run's metrics) and the tablet's card with its pairing code all lie
inside the viewport without scrolling. A viewer's console shows the visit but no control
that could only fail (notes editor, Save, trial buttons), and the API still refuses the
viewer's writes.
"""

from __future__ import annotations

from typing import Any

import httpx
import pytest

from hcbench_robot.client import RobotClient
from tests.browser.conftest import sign_in, sign_in_as
from tests.factories import summary_document
from tests.support.server import create_token_in_process, server_client
from tests.support.waiting import wait_until

pytestmark = [pytest.mark.browser, pytest.mark.slow]

WIDTH, HEIGHT = 1366, 768
STUDY = "layout"


def all_trials(state: dict[str, Any]) -> list[dict[str, Any]]:
    return state["baselines"] + [t for b in state["blocks"] for t in b["trials"]]


def start_next_trial(api: httpx.Client, slug: str, session_id: int) -> dict[str, Any]:
    state = api.get(f"/api/studies/{slug}/sessions/{session_id}").json()
    action = state["next_action"]
    assert action["kind"] == "start_trial", action
    trial = next(t for t in all_trials(state) if t["id"] == action["trial_id"])
    assert api.post(f"/api/studies/{slug}/trials/{trial['id']}/start").status_code == 200
    return trial


def in_viewport(box: dict[str, float] | None) -> bool:
    return (
        box is not None
        and box["x"] >= 0
        and box["y"] >= 0
        and box["x"] + box["width"] <= WIDTH
        and box["y"] + box["height"] <= HEIGHT
    )


def test_running_trial_robot_and_tablet_fit_one_screen(
    browser, bus_live_server, artifacts_dir
) -> None:  # type: ignore[no-untyped-def]
    live = bus_live_server
    api = live.api()
    assert (
        api.post("/api/studies", json={"slug": STUDY, "template": "carton-task"}).status_code == 201
    )
    api.post(f"/api/studies/{STUDY}/participants", json={"consent_given": True})
    session_id = api.post(f"/api/studies/{STUDY}/participants/P001/sessions").json()["id"]
    api.post(f"/api/studies/{STUDY}/sessions/{session_id}/start")

    context = browser.new_context(viewport={"width": WIDTH, "height": HEIGHT})
    page = context.new_page()
    sign_in(page, live)
    with RobotClient("robot-1", connect=[live.zenoh_endpoint]) as robot:
        assert robot.wait_for_server(10), "the server's bus never answered"
        for _ in range(20):
            trial = start_next_trial(api, STUDY, session_id)
            if trial["robot_id"] and trial["kind"] == "condition":
                break
            assert api.post(f"/api/studies/{STUDY}/trials/{trial['id']}/stop").status_code == 200
        # The experimenter watches a robot run end and its metrics arrive...
        page.goto(f"{live.url}/studies/{STUDY}/sessions/{session_id}")
        page.wait_for_selector("#room-map circle")
        assert api.post(f"/api/studies/{STUDY}/trials/{trial['id']}/stop").status_code == 200
        ack = robot.publish_summary(summary_document(trial_id=trial["id"]))
        assert ack is not None and ack.status == "assigned", ack
        page.wait_for_selector("#last-run:not([hidden])")
        # ...then runs the next trial and shows the tablet's pairing code: the busiest screen.
        start_next_trial(api, STUDY, session_id)
        page.wait_for_selector("#markers:not([hidden])")
        page.get_by_role("button", name="Show pairing code").click()
        page.wait_for_selector("#pairing-qr svg")
    # Playwright scrolled the button into view to click it; the question is the screen as opened.
    page.evaluate("window.scrollTo(0, 0)")
    assert page.get_by_test_id("next-label").inner_text().startswith("Stop trial")
    page.screenshot(path=str(artifacts_dir / "console-layout-1366x768.png"))

    cards = {
        "running trial": page.locator(".console-grid .next"),
        "stop button": page.locator("#primary-action"),
        "room": page.get_by_test_id("room-card"),
        "map": page.get_by_test_id("room-map"),
        "last run": page.get_by_test_id("last-run"),
        "tablet": page.get_by_test_id("tablet-card"),
        "pairing code": page.get_by_test_id("pairing-code"),
    }
    boxes = {name: card.bounding_box() for name, card in cards.items()}
    outside = {name: box for name, box in boxes.items() if not in_viewport(box)}
    assert outside == {}, f"outside the {WIDTH}x{HEIGHT} viewport: {outside}"
    # Nothing runs off the side either, and the map is still a usable size.
    assert page.evaluate("document.documentElement.scrollWidth <= window.innerWidth")
    assert boxes["map"] is not None and boxes["map"]["height"] >= 220
    context.close()


def test_a_viewer_sees_no_write_controls_and_the_api_refuses_its_writes(
    browser, live_server
) -> None:  # type: ignore[no-untyped-def]
    live = live_server
    password = "viewer-password-0123"
    api = live.api()
    # The admin creates the viewer's account (POST /api/users; the CLI's is tested in test_cli).
    created = api.post(
        "/api/users", json={"username": "watcher", "role": "viewer", "password": password}
    )
    assert created.status_code == 201, created.text
    code = api.post("/api/studies/demo/participants", json={"consent_given": True}).json()["code"]
    session_id = api.post(f"/api/studies/demo/participants/{code}/sessions").json()["id"]
    api.post(f"/api/studies/demo/sessions/{session_id}/start")
    start_next_trial(api, "demo", session_id)  # a running trial: Stop, Abort and markers are due
    console_path = f"/studies/demo/sessions/{session_id}"

    # The experimenter still writes notes from the console.
    context = browser.new_context(viewport={"width": WIDTH, "height": HEIGHT})
    page = context.new_page()
    sign_in(page, live)
    page.goto(f"{live.url}{console_path}")
    page.wait_for_selector("#markers:not([hidden])")
    page.get_by_placeholder("Anything to remember about this visit").fill("calm participant")
    page.get_by_role("button", name="Save notes").click()
    page.wait_for_function(
        "() => document.getElementById('session-notes').value === 'calm participant'"
    )
    state_url = f"/api/studies/demo/sessions/{session_id}"

    def notes() -> str:
        return api.get(state_url).json()["notes"]

    wait_until(lambda: notes() == "calm participant", what="the saved notes", interval_s=0.1)
    context.close()

    errors: list[str] = []
    context = browser.new_context(viewport={"width": WIDTH, "height": HEIGHT})
    page = context.new_page()
    page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    page.on("pageerror", lambda error: errors.append(str(error)))
    sign_in_as(page, live, "watcher", password)
    page.goto(f"{live.url}{console_path}")
    page.wait_for_function("document.getElementById('next-label').textContent.startsWith('Stop')")
    page.wait_for_selector("#room-map circle")
    console = page.locator("#console")
    assert console.locator("#session-notes, #save-notes").count() == 0
    assert page.get_by_test_id("session-notes-text").inner_text() == "calm participant"
    visible_controls = console.locator("button:visible, input:visible, textarea:visible")
    assert visible_controls.count() == 0, visible_controls.evaluate_all(
        "nodes => nodes.map(n => n.outerHTML)"
    )
    assert errors == [], errors
    context.close()

    token = create_token_in_process(live.env, "watcher", "viewer-test")
    viewer = server_client(live.url, headers={"Authorization": f"Bearer {token}"}, timeout=10)
    refused = viewer.put(f"{state_url}/notes", json={"notes": "overwritten"})
    assert refused.status_code == 403, refused.text
    assert notes() == "calm participant"
