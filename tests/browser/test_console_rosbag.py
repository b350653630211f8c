"""An experimenter uploads a trial's ROS bag on the console, in Debian's Chromium (issue 15).

A real server (no bus); the visit is brought to its first robot trial by the API, the trial is
run and stopped, then the experimenter (signed in with that role) chooses the fixture bag (the
zip of tests/app/routes/test_ros_bag_upload.py) on the trial's row and sees the summary and
the six metrics; a file that is no bag shows the server's refusal in words.
"""

from __future__ import annotations

import httpx
import pytest

from tests.app.routes.test_ros_bag_upload import recorded_run

pytestmark = [pytest.mark.browser, pytest.mark.slow]

STUDY = "bags"
PASSWORD = "experimenter password 1"
#: The first upload goes to a server that has just started; in a clean-clone run on a busy
#: 2-core machine (2026-12-18) its refusal took longer than 15 s to be drawn.
LIVE_TIMEOUT_MS = 60_000
#: Reading the first bag of a server process imports rosbags and the metrics stack there and
#: decodes every message: 2-8 s here, more on a busy 2-core machine.
BAG_READ_TIMEOUT_MS = 90_000


def stopped_robot_trial(api: httpx.Client) -> tuple[int, int]:
    """(visit id, trial id) of a carton-task visit whose first robot trial ran and stopped."""
    assert api.post("/api/studies", json={"slug": STUDY, "template": "carton-task"}).is_success
    api.post(f"/api/studies/{STUDY}/participants", json={"consent_given": True, "age": 30})
    session_id = api.post(f"/api/studies/{STUDY}/participants/P001/sessions").json()["id"]
    api.post(f"/api/studies/{STUDY}/sessions/{session_id}/start")
    state_url = f"/api/studies/{STUDY}/sessions/{session_id}"
    for _ in range(10):  # the human-alone baselines first, then the first robot trial
        state = api.get(state_url).json()
        trials = state["baselines"] + [t for b in state["blocks"] for t in b["trials"]]
        trial = next(t for t in trials if t["id"] == state["next_action"]["trial_id"])
        assert api.post(f"/api/studies/{STUDY}/trials/{trial['id']}/start").is_success
        assert api.post(f"/api/studies/{STUDY}/trials/{trial['id']}/stop").is_success
        if trial["robot_id"]:
            return session_id, trial["id"]
    raise AssertionError("no robot trial in the plan")


def test_an_experimenter_uploads_a_bag_and_sees_its_metrics(page, live_server) -> None:  # type: ignore[no-untyped-def]
    live = live_server
    api = live.api()  # one token: each `hcbench create-token` is a process of its own
    session_id, trial_id = stopped_robot_trial(api)
    created = api.post(
        "/api/users", json={"username": "runner", "role": "experimenter", "password": PASSWORD}
    )
    assert created.status_code == 201, created.text

    page.goto(f"{live.url}/login")
    page.get_by_label("Username").fill("runner")
    page.get_by_label("Password").fill(PASSWORD)
    page.get_by_role("button", name="Sign in").click()
    page.wait_for_url(f"{live.url}/")
    page.goto(f"{live.url}/studies/{STUDY}/sessions/{session_id}")
    chooser = page.locator(f'input[data-rosbag="{trial_id}"]')
    chooser.wait_for(state="attached")
    assert page.locator(f'li[data-trial="{trial_id}"]').get_by_text("Upload ROS bag").is_visible()

    result = page.get_by_test_id("rosbag-result")
    chooser.set_input_files({"name": "notes.txt", "mimeType": "text/plain", "buffer": b"not a bag"})
    # Refused, and the plan drawn again (that redraw replaces the choosers: a file chosen on
    # the old one before it ends is lost, which on a busy machine this test once did).
    page.wait_for_function(
        "document.getElementById('rosbag-message').textContent.startsWith('ROS bag refused')"
        " && !document.getElementById('rosbag-result').dataset.busy",
        timeout=LIVE_TIMEOUT_MS,
    )
    assert "neither a zip nor an MCAP file" in result.inner_text()
    assert "zip -r run.zip" in result.inner_text()  # and what to send instead

    page.locator(f'input[data-rosbag="{trial_id}"]').set_input_files(
        {"name": "run.zip", "mimeType": "application/zip", "buffer": recorded_run().zip_bytes}
    )
    page.wait_for_function(
        "!document.getElementById('rosbag-result').dataset.busy",
        timeout=BAG_READ_TIMEOUT_MS,
    )
    assert "stored as summary" in page.locator("#rosbag-message").inner_text()
    text = result.inner_text()
    # The bag is stamped in 2023, the trial ran now: the whole bag is taken, and it says so.
    assert f"on trial {trial_id}" in text and "the whole bag was taken" in text
    shown = page.evaluate(
        """() => Object.fromEntries([...document.querySelectorAll('#rosbag-metrics dt')]
            .map((dt) => [dt.textContent, dt.nextElementSibling.textContent]))"""
    )
    assert len(shown) == 6 and shown["R succ"] == "1.00"  # collisions 0: N_succ / N = 1
    metrics = api.get(f"/api/studies/{STUDY}/trials/{trial_id}/metrics").json()["metrics"]
    for label, name in (("R haza", "R_haza"), ("R dec", "R_dec")):
        value = metrics[name]["value"]
        assert shown[label] == ("—" if value is None else f"{value:.2f}"), label
    # The console's last-run panel picks the new summary up too.
    page.wait_for_selector("#last-run:not([hidden])", timeout=LIVE_TIMEOUT_MS)
