"""Paper entry and corrections in Chromium: an experimenter types in a paper questionnaire
(refused first for a missing item), corrects an answer with a reason and sees the history; a
viewer sees the same pages without a form, and the server refuses the viewer's correction.
The same for a trial's task time on the response page (its block's trials, the original kept).

One server for the module (the demo study of `hcbench setup`); each test drives its own visit
through the API to the point where a block awaits its questionnaire.
"""

from __future__ import annotations

import csv
import io
import re
import uuid
from typing import Any

import httpx
import pytest
from playwright.sync_api import expect

from app.instruments import load_instrument
from tests.browser.conftest import (
    LiveServer,
    create_users,
    new_page,
    no_horizontal_scroll,
    sign_in_as,
)

pytestmark = [pytest.mark.browser, pytest.mark.slow]

PASSWORD = "a-long-enough-password"
BASE = "/api/studies/demo"
ITEMS = [item.id for item in load_instrument("rosas").items]


@pytest.fixture(scope="module")
def api(api: httpx.Client) -> httpx.Client:
    """The module's admin client, once its experimenter (runner) and viewer (watcher) exist."""
    create_users(api, {"runner": "experimenter", "watcher": "viewer"}, PASSWORD)
    return api


def visit_awaiting_questionnaire(api: Any) -> tuple[int, int]:
    """A new participant's visit, run through the API until block 1 awaits its questionnaire."""
    code = api.post(f"{BASE}/participants", json={"consent_given": True}).json()["code"]
    session_id = api.post(f"{BASE}/participants/{code}/sessions").json()["id"]
    api.post(f"{BASE}/sessions/{session_id}/start").raise_for_status()
    for _ in range(20):
        action = api.get(f"{BASE}/sessions/{session_id}").json()["next_action"]
        if action["kind"] == "await_questionnaire":
            return session_id, action["block_id"]
        assert action["kind"] == "start_trial", action
        api.post(f"{BASE}/trials/{action['trial_id']}/start").raise_for_status()
        api.post(f"{BASE}/trials/{action['trial_id']}/stop").raise_for_status()
    raise AssertionError("block 1 never awaited its questionnaire")


def test_an_experimenter_enters_a_paper_questionnaire_and_corrects_an_answer(
    browser, server: LiveServer, api: Any, artifacts_dir
) -> None:  # type: ignore[no-untyped-def]
    session_id, block_id = visit_awaiting_questionnaire(api)
    context, page = new_page(browser)
    sign_in_as(page, server, "runner", PASSWORD)

    # The console offers paper entry beside the override while the block awaits it.
    page.goto(f"{server.url}/studies/demo/sessions/{session_id}")
    link = page.get_by_test_id("paper-entry-link")
    expect(link).to_be_visible()
    link.click()
    page.wait_for_url(f"**/studies/demo/sessions/{session_id}/paper?block={block_id}")
    form = page.get_by_test_id("paper-form")
    expect(form.locator("tr[data-item]")).to_have_count(len(ITEMS))
    expect(form).to_contain_text("Compassionate")  # the instrument's own wording
    expect(form).to_contain_text("Definitely associated")  # the scale's anchors
    assert no_horizontal_scroll(page)

    # Every item but one: the API's refusal is shown, and the blank row is marked.
    for item in ITEMS:
        if item != "awful":
            form.locator(f'tr[data-item="{item}"] input[value="4"]').check()
    form.get_by_label("Time taken").fill("1:35")
    form.get_by_role("button", name="Store as paper response").click()
    error = form.get_by_test_id("paper-error")
    expect(error).to_contain_text("missing answers for ['awful']")
    expect(form.locator('tr[data-item="awful"]')).to_have_class(re.compile(r"\bmissing\b"))
    expect(form.locator('tr[data-item="happy"]')).not_to_have_class(re.compile(r"\bmissing\b"))
    page.screenshot(path=str(artifacts_dir / "paper-entry-refused.png"), full_page=True)

    form.locator('tr[data-item="awful"] input[value="2"]').check()
    form.get_by_role("button", name="Store as paper response").click()
    page.wait_for_url(re.compile(r".*/studies/demo/responses/\d+$"))
    response_id = int(page.url.rsplit("/", 1)[1])
    expect(page.get_by_test_id("response-source")).to_have_text("paper")
    expect(page.get_by_test_id("total-time")).to_contain_text("95.0 s")
    expect(page.get_by_test_id("no-history")).to_be_visible()
    stored = api.get(f"{BASE}/responses/{response_id}").json()
    assert stored["source"] == "paper" and stored["total_time_s"] == 95.0
    assert {a["item"]: a["value"] for a in stored["answers"]}["awful"] == 2
    # Marked as paper in the data: the responses dataset says so.
    exported = api.get(f"{BASE}/export/responses.csv")
    assert exported.status_code == 200, exported.text
    exported_rows = csv.DictReader(io.StringIO(exported.text))
    (in_export,) = [r for r in exported_rows if r["response_id"] == str(response_id)]
    assert in_export["source"] == "paper"

    # A value outside the scale is refused in the row's form, in the API's words.
    answers = page.get_by_test_id("answers")
    answers.locator('button[data-correct="happy"]').click()
    correction = answers.locator('form[data-item="happy"]')
    correction.locator('input[name="value"]').fill("12")
    correction.locator('input[name="reason"]').fill("sheet says 12")
    correction.get_by_role("button", name="Save correction").click()
    expect(correction.get_by_test_id("correction-error")).to_contain_text(
        "values outside the scale 1..9 for ['happy']"
    )
    correction.locator('input[name="value"]').fill("8")
    correction.locator('input[name="reason"]').fill("paper sheet says 8; typed 4")
    with page.expect_navigation():
        correction.get_by_role("button", name="Save correction").click()

    happy = page.get_by_test_id("answers").locator('tr[data-item="happy"]')
    expect(happy.get_by_test_id("value")).to_contain_text("8")
    expect(happy.get_by_test_id("original")).to_have_text("original 4")
    history = page.get_by_test_id("history").locator("tbody tr")
    expect(history).to_have_count(1)
    cells = [c.strip() for c in history.first.locator("td").all_inner_texts()]
    assert re.fullmatch(r"\d{4}-\d\d-\d\d \d\d:\d\d:\d\d UTC", cells[0]), cells
    assert cells[1:] == ["runner", "Happy", "4", "8", "paper sheet says 8; typed 4"], cells
    page.screenshot(path=str(artifacts_dir / "response-corrected.png"), full_page=True)
    # The original answer stays as it was stored; the correction is kept beside it.
    now_stored = api.get(f"{BASE}/responses/{response_id}").json()["answers"]
    happy_now = next(a for a in now_stored if a["item"] == "happy")
    assert (happy_now["value"], happy_now["original_value"], happy_now["corrected"]) == (8, 4, True)

    # The entered block cannot be entered again: the page says so instead of a form.
    page.goto(f"{server.url}/studies/demo/sessions/{session_id}/paper?block={block_id}")
    expect(page.get_by_test_id("paper-refusal")).to_contain_text("cannot be entered twice")
    expect(page.get_by_test_id("paper-form")).to_have_count(0)

    # The listing: the response with its source and its one correction (it is the newest).
    total = int(api.get(f"{BASE}/responses", params={"limit": 1}).headers["X-Total-Count"])
    page.goto(f"{server.url}/studies/demo/responses?offset={total - 1}")
    row = page.locator(f'tr[data-response="{response_id}"]')
    expect(row.get_by_test_id("source")).to_have_text("paper")
    expect(row.get_by_test_id("corrections-count")).to_have_text("1")
    row.get_by_role("link", name="Open").click()
    page.wait_for_url(f"**/studies/demo/responses/{response_id}")
    assert not page.errors, page.errors
    context.close()

    # At 1920x1080 the paper form, the response page and the listing fit the width as well.
    other_visit, other_block = visit_awaiting_questionnaire(api)
    wide, page = new_page(browser, 1920, 1080)
    sign_in_as(page, server, "runner", PASSWORD)
    page.goto(f"{server.url}/studies/demo/sessions/{other_visit}/paper?block={other_block}")
    expect(page.get_by_test_id("paper-form").locator("tr[data-item]")).to_have_count(len(ITEMS))
    assert no_horizontal_scroll(page), "the paper form scrolls sideways at 1920x1080"
    for path in (f"/studies/demo/responses/{response_id}", "/studies/demo/responses"):
        page.goto(f"{server.url}{path}")
        expect(page.locator("h1")).to_be_visible()
        assert no_horizontal_scroll(page), path
    page.screenshot(path=str(artifacts_dir / "responses-1920.png"), full_page=True)
    wide.close()


def test_a_viewer_reads_responses_without_forms_and_cannot_correct(
    browser, server: LiveServer, api: Any
) -> None:  # type: ignore[no-untyped-def]
    session_id, block_id = visit_awaiting_questionnaire(api)
    body = {
        "client_id": "6f1d1c7e-3c0b-4f7e-9a55-0c1f0a9e2b11",
        "block_id": block_id,
        "instrument": "rosas",
        "version": "1",
        "answers": [{"item": item, "value": 6} for item in ITEMS],
    }
    stored = api.post(f"{BASE}/sessions/{session_id}/responses", json=body)
    assert stored.status_code == 201, stored.text
    response_id = stored.json()["id"]

    context, page = new_page(browser)
    sign_in_as(page, server, "watcher", PASSWORD)
    page.goto(f"{server.url}/studies/demo")
    page.get_by_test_id("responses-link").click()
    page.wait_for_url("**/studies/demo/responses")
    expect(page.get_by_test_id("responses").locator("tbody tr").first).to_be_visible()
    assert no_horizontal_scroll(page), "the responses listing scrolls sideways at 1366x768"

    page.goto(f"{server.url}/studies/demo/responses/{response_id}")
    expect(page.get_by_test_id("response-source")).to_have_text("paper")
    expect(page.get_by_test_id("answers").locator("tr[data-item]")).to_have_count(len(ITEMS))
    expect(page.locator("form.correction-form")).to_have_count(0)
    expect(page.locator("button[data-correct]")).to_have_count(0)

    # The server refuses a correction from the viewer's signed-in browser all the same.
    status, detail = page.evaluate(
        """async (url) => {
          const csrf = document.querySelector('meta[name="csrf-token"]').content;
          const r = await fetch(url, { method: "POST", credentials: "same-origin",
            headers: { "Content-Type": "application/json", "X-CSRF-Token": csrf },
            body: JSON.stringify({ item: "happy", value: 2, reason: "viewer tries" }) });
          return [r.status, (await r.json()).detail];
        }""",
        f"{BASE}/responses/{response_id}/corrections",
    )
    assert status == 403 and "experimenter role" in detail, (status, detail)
    assert api.get(f"{BASE}/responses/{response_id}").json()["corrections"] == []

    # Paper entry is the experimenter's: the viewer gets the refusal page, the console no link.
    answer = page.goto(f"{server.url}/studies/demo/sessions/{session_id}/paper?block={block_id}")
    assert answer is not None and answer.status == 403
    expect(page.locator("main")).to_contain_text("experimenter role")
    page.goto(f"{server.url}/studies/demo/sessions/{session_id}")
    expect(page.get_by_test_id("next-label")).not_to_have_text("…")
    expect(page.get_by_test_id("paper-entry-link")).to_be_hidden()
    assert not page.errors, page.errors
    context.close()


def test_an_experimenter_corrects_a_task_time_and_a_viewer_sees_the_history_only(
    browser, server: LiveServer, api: Any, artifacts_dir
) -> None:  # type: ignore[no-untyped-def]
    session_id, block_id = visit_awaiting_questionnaire(api)
    body = {
        "client_id": str(uuid.uuid4()),
        "block_id": block_id,
        "instrument": "rosas",
        "version": "1",
        "answers": [{"item": item, "value": 5} for item in ITEMS],
    }
    stored = api.post(f"{BASE}/sessions/{session_id}/responses", json=body)
    assert stored.status_code == 201, stored.text
    response_id = stored.json()["id"]
    state = api.get(f"{BASE}/sessions/{session_id}").json()
    (block,) = [b for b in state["blocks"] if b["id"] == block_id]
    trial = block["trials"][0]
    measured = f"{trial['human_time_s']:.2f} s"

    context, page = new_page(browser)
    sign_in_as(page, server, "runner", PASSWORD)
    page.goto(f"{server.url}/studies/demo/responses/{response_id}")
    expect(page.get_by_test_id("times-read-only")).to_contain_text("cannot be corrected")
    times = page.get_by_test_id("task-times")
    expect(times.locator("tr[data-trial]")).to_have_count(len(block["trials"]))
    row = times.locator(f'tr[data-trial="{trial["id"]}"]')
    expect(row.get_by_test_id("time")).to_have_text(measured)
    expect(page.get_by_test_id("no-time-history")).to_be_visible()

    # More than a day: the API's refusal, in words, in the trial's form.
    row.get_by_role("button", name="Correct time…").click()
    form = times.locator(f'form[data-trial="{trial["id"]}"]')
    form.locator('input[name="seconds"]').fill("90000")
    form.locator('input[name="reason"]').fill("stopwatch: Stop pressed late")
    form.get_by_role("button", name="Save time").click()
    expect(form.get_by_test_id("time-error")).to_contain_text(
        "human_time_s: Input should be less than or equal to 86400"
    )
    assert no_horizontal_scroll(page)
    form.locator('input[name="seconds"]').fill("41.3")
    with page.expect_navigation():
        form.get_by_role("button", name="Save time").click()

    row = page.get_by_test_id("task-times").locator(f'tr[data-trial="{trial["id"]}"]')
    expect(row.get_by_test_id("time")).to_contain_text("41.30 s")
    expect(row.get_by_test_id("time")).to_contain_text("corrected")
    expect(row.get_by_test_id("original")).to_have_text(measured)
    history = page.get_by_test_id("time-history").locator("tbody tr")
    expect(history).to_have_count(1)
    cells = [c.strip() for c in history.first.locator("td").all_inner_texts()]
    assert re.fullmatch(r"\d{4}-\d\d-\d\d \d\d:\d\d:\d\d UTC", cells[0]), cells
    assert cells[1] == "runner" and cells[2].endswith(trial["scenario"]), cells
    assert cells[3:] == [measured, "41.30 s", "stopwatch: Stop pressed late"], cells
    assert api.get(f"{BASE}/trials/{trial['id']}").json()["human_time_s"] == 41.3
    assert not page.errors, page.errors
    page.screenshot(path=str(artifacts_dir / "response-task-time-corrected.png"), full_page=True)
    context.close()

    # The viewer reads the same times and history, without a form; the server refuses anyway.
    context, page = new_page(browser)
    sign_in_as(page, server, "watcher", PASSWORD)
    page.goto(f"{server.url}/studies/demo/responses/{response_id}")
    row = page.get_by_test_id("task-times").locator(f'tr[data-trial="{trial["id"]}"]')
    expect(row.get_by_test_id("original")).to_have_text(measured)
    expect(page.get_by_test_id("time-history").locator("tbody tr")).to_have_count(1)
    expect(page.locator("form.time-form")).to_have_count(0)
    expect(page.locator("button[data-correct-time]")).to_have_count(0)
    status, detail = page.evaluate(
        """async (url) => {
          const csrf = document.querySelector('meta[name="csrf-token"]').content;
          const r = await fetch(url, { method: "POST", credentials: "same-origin",
            headers: { "Content-Type": "application/json", "X-CSRF-Token": csrf },
            body: JSON.stringify({ human_time_s: 12, reason: "viewer tries" }) });
          return [r.status, (await r.json()).detail];
        }""",
        f"{BASE}/trials/{trial['id']}/human-time",
    )
    assert status == 403 and "experimenter role" in detail, (status, detail)
    assert api.get(f"{BASE}/trials/{trial['id']}").json()["human_time_s"] == 41.3
    assert not page.errors, page.errors
    context.close()
