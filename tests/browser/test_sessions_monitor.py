"""The sessions monitor in Chromium: every visit of a study on one live page (block, trial, the
robot's and the tablet's state, time in block, last event), updated by the study's event stream
without a reload, sortable, read-only for a viewer, closed to anonymous.

One server for the module; the tests share the study ``watch`` and run in file order (the
admin's walk-through plans the visits the viewer then sees).
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import httpx
import pytest
from playwright.sync_api import expect

from tests.browser.conftest import (
    LiveServer,
    create_users,
    new_page,
    no_horizontal_scroll,
    sign_in,
    sign_in_as,
)

pytestmark = [pytest.mark.browser, pytest.mark.slow]

PASSWORD = "a-long-enough-password"
SLUG = "watch"


@pytest.fixture(scope="module")
def api(api: httpx.Client) -> httpx.Client:
    """The module's admin client, once the study it watches exists."""
    created = api.post("/api/studies", json={"slug": SLUG, "name": "Monitor walk"})
    assert created.status_code == 201, created.text
    return api


def enrol_and_plan(api: Any) -> int:
    code = api.post(f"/api/studies/{SLUG}/participants", json={"consent_given": True}).json()
    planned = api.post(f"/api/studies/{SLUG}/participants/{code['code']}/sessions")
    assert planned.status_code == 201, planned.text
    return int(planned.json()["id"])


def step(api: Any, session_id: int, expected: str) -> None:
    """Take the visit's next action, which must be ``expected`` (start_trial, stop_trial)."""
    action = api.get(f"/api/studies/{SLUG}/sessions/{session_id}").json()["next_action"]
    assert action["kind"] == expected, action
    verb = "start" if expected == "start_trial" else "stop"
    answer = api.post(f"/api/studies/{SLUG}/trials/{action['trial_id']}/{verb}")
    assert answer.is_success, answer.text


def row(page, participant: str):  # type: ignore[no-untyped-def]
    return page.locator(f'tr[data-participant="{participant}"]')


def order(page) -> list[str]:  # type: ignore[no-untyped-def]
    return page.locator("#monitor-rows tr").evaluate_all(
        "rows => rows.map(r => r.dataset.participant)"
    )


def test_the_monitor_follows_the_visits_live_and_sorts(
    browser, server: LiveServer, api: Any, artifacts_dir: Path
) -> None:  # type: ignore[no-untyped-def]
    first = enrol_and_plan(api)
    enrol_and_plan(api)
    assert api.post(f"/api/studies/{SLUG}/sessions/{first}/start").is_success

    context, page = new_page(browser)
    sign_in(page, server)
    page.goto(f"{server.url}/studies/{SLUG}")
    page.get_by_test_id("monitor-link").click()
    page.wait_for_url(f"{server.url}/studies/{SLUG}/monitor")
    expect(page.get_by_role("heading", name="Sessions monitor")).to_be_visible()
    expect(page.get_by_test_id("live-indicator")).to_have_text("live")
    expect(page.get_by_test_id("monitor-row")).to_have_count(2)
    expect(row(page, "P001").locator('[data-col="status"]')).to_have_text("in progress")
    expect(row(page, "P002").locator('[data-col="status"]')).to_have_text("planned")
    trial_cell = row(page, "P001").locator('[data-col="trial"]')
    expect(trial_cell).to_have_text(re.compile(r"1/12 coinciding\s+next"))
    expect(row(page, "P001").locator('[data-col="block"]')).to_have_text("Human baselines")
    expect(row(page, "P001").locator('[data-col="time"]')).to_have_text("—")
    assert no_horizontal_scroll(page), "the monitor scrolls sideways at 1366x768"

    # A trial started through the API reaches the page by its event stream, without a reload.
    page.evaluate("window.notReloaded = true")
    step(api, first, "start_trial")
    expect(trial_cell).to_have_text(re.compile(r"1/12 coinciding\s+running"))
    expect(row(page, "P001").locator('[data-col="last"]')).to_contain_text("trial.start")
    assert page.evaluate("window.notReloaded === true")

    # Robot and tablet: no robot has been heard from, and no tablet is paired yet.
    expect(row(page, "P002").locator('[data-col="robot"]')).to_have_text(
        re.compile(r"^robot-1\s+offline$")
    )
    tablet_cell = row(page, "P001").locator('[data-col="tablet"]')
    expect(tablet_cell).to_have_text("No tablet paired.")
    # The participant's tablet pairs with its code: the row says so by itself.
    pairing = api.post(f"/api/studies/{SLUG}/sessions/{first}/tablet/pairing")
    assert pairing.status_code in (200, 201), pairing.text
    tablet_context, tablet = new_page(browser, 800, 1280)
    tablet.goto(pairing.json()["url"])
    tablet.wait_for_selector("#screen-waiting:not([hidden])")
    expect(tablet_cell).to_have_text(re.compile(r"^paired\s+Waiting screen$"))
    expect(row(page, "P002").locator('[data-col="tablet"]')).to_have_text("No tablet paired.")
    tablet_context.close()
    assert page.evaluate("window.notReloaded === true")

    # A third visit, one block ahead of the first: both blocks under way, started apart.
    third = enrol_and_plan(api)
    expect(page.get_by_test_id("monitor-row")).to_have_count(3)
    assert api.post(f"/api/studies/{SLUG}/sessions/{third}/start").is_success
    for expected in ("start_trial", "stop_trial") * 3:  # two baselines and block 1's first trial
        step(api, third, expected)
    step(api, first, "stop_trial")
    for expected in ("start_trial", "stop_trial", "start_trial"):
        step(api, first, expected)
    first_time = row(page, "P001").locator('[data-col="time"]')
    third_time = row(page, "P003").locator('[data-col="time"]')
    expect(first_time).to_have_text(re.compile(r"^\d+:\d\d$"))
    expect(third_time).to_have_text(re.compile(r"^\d+:\d\d$"))
    expect(row(page, "P001").locator('[data-col="block"]')).to_contain_text("Block 1/5")
    expect(row(page, "P001").locator('[data-col="trial"]')).to_contain_text("running")
    # A robot condition's trial runs on the protocol's robot: the row says it is in use.
    state = api.get(f"/api/studies/{SLUG}/sessions/{first}").json()
    running = [t for b in state["blocks"] for t in b["trials"] if t["status"] == "running"]
    assert [t["robot_id"] for t in running] == ["robot-1"], running
    expect(row(page, "P001").locator('[data-col="robot"]')).to_have_text(
        re.compile(r"^robot-1\s+running$")
    )
    # The time in block ticks in the page, between fetches.
    table = page.get_by_test_id("monitor-table")
    for _attempt in range(3):  # a fetch still under way may land meanwhile: then look again
        updates = table.get_attribute("data-updates")
        ticking = first_time.inner_text()
        expect(first_time).not_to_have_text(ticking)
        if table.get_attribute("data-updates") == updates:
            break
    else:
        raise AssertionError("the time in block changed only with fetches, never by itself")

    header = page.locator('th[data-sort="participant"]')
    header.get_by_role("button").click()
    expect(header).to_have_attribute("aria-sort", "ascending")
    assert order(page) == ["P001", "P002", "P003"]
    header.get_by_role("button").click()
    expect(header).to_have_attribute("aria-sort", "descending")
    assert order(page) == ["P003", "P002", "P001"]

    time_header = page.locator('th[data-sort="time"]')
    time_header.get_by_role("button").click()
    expect(time_header).to_have_attribute("aria-sort", "ascending")
    assert header.get_attribute("aria-sort") is None
    # P001's block started last; P002 has none and sorts last either way.
    assert order(page) == ["P001", "P003", "P002"]
    time_header.get_by_role("button").click()
    expect(time_header).to_have_attribute("aria-sort", "descending")
    assert order(page) == ["P003", "P001", "P002"]
    # A live update keeps the chosen order.
    step(api, first, "stop_trial")
    expect(row(page, "P001").locator('[data-col="trial"]')).to_contain_text("next")
    assert order(page) == ["P003", "P001", "P002"]

    page.screenshot(path=str(artifacts_dir / "sessions-monitor.png"), full_page=True)

    # Each participant opens the visit's console.
    row(page, "P001").get_by_test_id("console-link").click()
    page.wait_for_url(f"{server.url}/studies/{SLUG}/sessions/{first}")
    assert page.errors == []
    context.close()


def test_a_viewer_reads_the_monitor_and_anonymous_is_sent_to_login(
    browser, server: LiveServer, api: Any
) -> None:  # type: ignore[no-untyped-def]
    if not api.get(f"/api/studies/{SLUG}/sessions").json():
        enrol_and_plan(api)
    create_users(api, {"onlooker": "viewer"}, PASSWORD)

    context, page = new_page(browser, 1920, 1080)
    sign_in_as(page, server, "onlooker", PASSWORD)
    page.goto(f"{server.url}/studies/{SLUG}/monitor")
    expect(page.get_by_test_id("live-indicator")).to_have_text("live")
    rows = page.get_by_test_id("monitor-row")
    expect(rows.first).to_be_visible()
    expect(page.get_by_test_id("console-link")).to_have_count(rows.count())
    # Read-only: the only buttons in the page's content are the sort headings.
    buttons = page.locator("main button")
    assert buttons.count() == page.locator("main th[data-sort] button").count() == 8
    assert no_horizontal_scroll(page), "the monitor scrolls sideways at 1920x1080"
    page.get_by_test_id("console-link").first.click()
    page.wait_for_url(re.compile(rf"/studies/{SLUG}/sessions/\d+$"))
    assert page.errors == []
    context.close()

    context, page = new_page(browser)
    page.goto(f"{server.url}/studies/{SLUG}/monitor")
    page.wait_for_url(re.compile(r"/login"))
    expect(page.get_by_label("Username")).to_be_visible()
    context.close()
