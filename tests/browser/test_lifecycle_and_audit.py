"""Study lifecycle and the audit log in Chromium: an experimenter archives, restores and deletes
studies on the pages; the audit page filters, pages through and exports what it shows; a viewer
sees neither the controls nor the log.

One server for the module (the demo study of `hcbench setup`); each test writes only studies of
its own slugs.
"""

from __future__ import annotations

import csv
import io
import re
from datetime import date, timedelta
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
    sign_in_as,
)

pytestmark = [pytest.mark.browser, pytest.mark.slow]

PASSWORD = "a-long-enough-password"
EXPERIMENTER = "life-experimenter"
VIEWER = "life-viewer"


@pytest.fixture(scope="module")
def api(api: httpx.Client) -> httpx.Client:
    """The module's admin client, once this module's experimenter and viewer exist."""
    create_users(api, {EXPERIMENTER: "experimenter", VIEWER: "viewer"}, PASSWORD)
    return api


def signed_in(browser, live: LiveServer, username: str, width: int = 1366, height: int = 768):  # type: ignore[no-untyped-def]
    """A fresh browser context signed in as ``username``, and its page."""
    context, page = new_page(browser, width, height, accept_downloads=True)
    sign_in_as(page, live, username, PASSWORD)
    return context, page


def create_study(api: Any, slug: str) -> None:
    answer = api.post("/api/studies", json={"slug": slug, "template": "carton-task"})
    assert answer.status_code == 201, answer.text


def test_experimenter_archives_restores_and_deletes(browser, server: LiveServer, api: Any) -> None:  # type: ignore[no-untyped-def]
    create_study(api, "life-archive")
    context, page = signed_in(browser, server, EXPERIMENTER)
    studies = page.get_by_test_id("study-list")
    expect(studies.locator('[data-slug="life-archive"]')).to_be_visible()

    # Archive: the banner says so, and a write on the page is refused with the reason.
    page.goto(f"{server.url}/studies/life-archive")
    expect(page.get_by_test_id("delete-study")).to_be_visible()  # empty: deletable
    with page.expect_response(lambda r: r.url.endswith("/archive")) as archived:
        page.get_by_test_id("archive-study").click()
    assert archived.value.status == 200
    banner = page.get_by_test_id("archived-banner")
    expect(banner).to_contain_text("Archived on")
    expect(page.get_by_test_id("archive-study")).to_have_count(0)
    expect(page.get_by_test_id("delete-study")).to_have_count(0)
    page.locator("#enrol-form input[name=consent_given]").check()
    with page.expect_response(lambda r: r.url.endswith("/participants")) as enrolled:
        page.locator("#enrol-form button[type=submit]").click()
    assert enrolled.value.status == 409
    expect(page.locator("#flash")).to_contain_text("restore it to change it")
    expect(page.get_by_test_id("enrolled")).to_have_text("0")

    # The list hides it; "Show archived" shows it with its badge.
    page.goto(f"{server.url}/")
    expect(studies.locator('[data-slug="demo"]')).to_be_visible()
    expect(studies.locator('[data-slug="life-archive"]')).to_have_count(0)
    show = page.get_by_test_id("show-archived")
    expect(show).to_have_text(re.compile(r"Show archived \(\d+\)"))
    show.click()
    page.wait_for_url(re.compile(r"archived=include"))
    archived_item = studies.locator('[data-slug="life-archive"]')
    expect(archived_item.get_by_test_id("archived-badge")).to_have_text("archived")
    expect(studies.locator('[data-slug="demo"]').get_by_test_id("archived-badge")).to_have_count(0)

    # Restore: writable and listed again.
    archived_item.get_by_role("link", name=re.compile(".")).first.click()
    page.wait_for_url(f"{server.url}/studies/life-archive")
    with page.expect_response(lambda r: r.url.endswith("/restore")) as restored:
        page.get_by_test_id("restore-study").click()
    assert restored.value.status == 200
    expect(page.get_by_test_id("archive-study")).to_be_visible()
    expect(page.get_by_test_id("archived-banner")).to_have_count(0)
    page.goto(f"{server.url}/")
    expect(studies.locator('[data-slug="life-archive"]')).to_be_visible()

    # An empty study made on the studies page is deleted after a confirm step.
    form = page.locator("#new-study")
    form.locator("input[name=slug]").fill("life-mistake")
    form.get_by_role("button", name="Create").click()
    page.wait_for_url(f"{server.url}/studies/life-mistake")
    confirm = page.get_by_test_id("delete-confirm")
    expect(confirm).to_be_hidden()
    page.get_by_test_id("delete-study").click()
    expect(confirm).to_be_visible()
    expect(confirm).to_contain_text("cannot be undone")
    with page.expect_response(lambda r: r.request.method == "DELETE") as deleted:
        page.get_by_test_id("delete-confirm-button").click()
    assert deleted.value.status == 204
    page.wait_for_url(f"{server.url}/")
    expect(studies.locator('[data-slug="life-mistake"]')).to_have_count(0)
    assert api.get("/api/studies/life-mistake").status_code == 404

    # The demo study holds data: Archive only, and a DELETE is refused.
    page.goto(f"{server.url}/studies/demo")
    expect(page.get_by_test_id("archive-study")).to_be_visible()
    expect(page.get_by_test_id("delete-study")).to_have_count(0)
    expect(page.get_by_test_id("lifecycle")).to_contain_text("cannot be deleted, only archived")
    refused = page.evaluate(
        """async () => {
            try { await hcbench.api("DELETE", "/api/studies/demo"); return null; }
            catch (error) { return {status: error.status, message: error.message}; }
        }"""
    )
    assert refused["status"] == 409 and "archive it instead" in refused["message"]
    assert page.errors == []
    context.close()


def test_audit_page_filters_pages_and_exports(browser, server: LiveServer, api: Any) -> None:  # type: ignore[no-untyped-def]
    for slug in ("audit-a", "audit-b", "audit-c"):
        create_study(api, slug)
    for _ in range(52):
        answer = api.post("/api/studies/audit-a/participants", json={"consent_given": True})
        assert answer.status_code == 201, answer.text
    context, page = signed_in(browser, server, EXPERIMENTER)
    page.get_by_test_id("nav-audit").click()
    page.wait_for_url(f"{server.url}/audit")
    events = page.get_by_test_id("audit-events")
    expect(events).to_be_visible()

    # By study.
    page.get_by_test_id("filter-study").select_option("audit-b")
    page.get_by_role("button", name="Filter").click()
    page.wait_for_url(re.compile(r"/audit\?study=audit-b$"))
    expect(page.get_by_test_id("audit-range")).to_have_text("1–1 of 1")
    expect(events.locator("tbody tr")).to_have_count(1)
    expect(events.locator("tbody tr").first).to_contain_text("study.create")

    # By action, then both; the details toggle shows the state after.
    page.get_by_test_id("filter-study").select_option("")
    page.get_by_test_id("filter-action").select_option("study.create")
    page.get_by_role("button", name="Filter").click()
    page.wait_for_url(re.compile(r"action=study\.create"))
    rows = events.locator("tbody tr")
    expect(rows.first).to_be_visible()
    actions = rows.locator("td:nth-child(3)").all_inner_texts()
    assert actions and set(actions) == {"study.create"}
    assert len(actions) >= 3
    newest = rows.first
    newest.get_by_text("details").click()
    expect(newest.locator("pre").last).to_contain_text('"slug": "audit-c"')

    # Paging: 52 enrolments of audit-a, 50 to a page, newest first.
    page.goto(f"{server.url}/audit?study=audit-a&action=participant.enrol")
    expect(page.get_by_test_id("audit-range")).to_have_text("1–50 of 52")
    expect(rows).to_have_count(50)
    first_page_ids = rows.evaluate_all("rows => rows.map(r => Number(r.dataset.event))")
    assert first_page_ids == sorted(first_page_ids, reverse=True)
    expect(page.get_by_test_id("audit-previous")).to_have_count(0)
    page.get_by_test_id("audit-next").click()
    expect(page.get_by_test_id("audit-range")).to_have_text("51–52 of 52")
    expect(rows).to_have_count(2)
    second_page_ids = rows.evaluate_all("rows => rows.map(r => Number(r.dataset.event))")
    assert max(second_page_ids) < min(first_page_ids)
    expect(page.get_by_test_id("audit-next")).to_have_count(0)
    page.get_by_test_id("audit-previous").click()
    expect(page.get_by_test_id("audit-range")).to_have_text("1–50 of 52")

    # The CSV export carries the filters: every match, none beyond.
    with page.expect_download() as info:
        page.get_by_test_id("audit-csv").click()
    download = info.value
    assert download.failure() is None, download.failure()
    text = Path(download.path()).read_text(encoding="utf-8")
    exported = list(csv.DictReader(io.StringIO(text)))
    assert len(exported) == 52
    assert {r["study"] for r in exported} == {"audit-a"}
    assert {r["action"] for r in exported} == {"participant.enrol"}
    assert {int(r["id"]) for r in exported} == set(first_page_ids) | set(second_page_ids)

    # By who: the study the experimenter makes on the studies page, none of the admin's events.
    page.goto(f"{server.url}/")
    new_study = page.locator("#new-study")
    new_study.locator("input[name=slug]").fill("audit-mine")
    new_study.get_by_role("button", name="Create").click()
    page.wait_for_url(f"{server.url}/studies/audit-mine")
    page.goto(f"{server.url}/audit")
    page.get_by_test_id("filter-actor").fill("life-exp")
    page.get_by_role("button", name="Filter").click()
    page.wait_for_url(re.compile(r"/audit\?actor=life-exp$"))
    expect(rows.first).to_be_visible()
    assert set(rows.locator("td:nth-child(2)").all_inner_texts()) == {f"user:{EXPERIMENTER}"}
    expect(rows.filter(has_text="study.create").filter(has_text="audit-mine")).to_have_count(1)

    # By date (UTC days, both ends included): the day of the events, then the day before the
    # server's first event, when nothing happened; the filters stay together.
    day = api.get("/api/audit", params={"study": "audit-mine"}).json()[0]["at"][:10]
    total = int(api.get("/api/audit", params={"limit": 1}).headers["X-Total-Count"])
    oldest = api.get("/api/audit", params={"limit": 1, "offset": total - 1}).json()[0]["at"]
    before = (date.fromisoformat(oldest[:10]) - timedelta(days=1)).isoformat()
    page.get_by_test_id("filter-from").fill(day)
    page.get_by_test_id("filter-to").fill(day)
    page.get_by_role("button", name="Filter").click()
    page.wait_for_url(re.compile(rf"actor=life-exp&from={day}&to={day}$"))
    expect(rows.filter(has_text="audit-mine")).to_have_count(1)
    page.get_by_test_id("filter-from").fill(before)
    page.get_by_test_id("filter-to").fill(before)
    page.get_by_role("button", name="Filter").click()
    page.wait_for_url(re.compile(rf"from={before}&to={before}$"))
    expect(page.get_by_test_id("audit-range")).to_have_text("No events match.")
    expect(page.get_by_test_id("audit-events")).to_have_count(0)
    # "To" before "from": refused beside the form, in the API's words.
    page.get_by_test_id("filter-from").fill(day)
    page.get_by_role("button", name="Filter").click()
    expect(page.get_by_test_id("audit-error")).to_have_text(
        api.get("/api/audit", params={"from": day, "to": before}).json()["detail"]
    )
    expect(page.get_by_test_id("filter-from")).to_have_value(day)

    # A bad date typed into the address is refused beside the form, in the API's words.
    page.goto(f"{server.url}/audit?from=yesterday")
    expect(page.get_by_test_id("audit-error")).to_contain_text(
        "'from' must be a date such as 2026-12-17"
    )
    assert page.errors == []
    context.close()


def test_viewer_sees_no_lifecycle_controls_and_no_audit_log(
    browser, server: LiveServer, api: Any
) -> None:  # type: ignore[no-untyped-def]
    context, page = signed_in(browser, server, VIEWER)
    expect(page.get_by_test_id("nav-audit")).to_have_count(0)
    response = page.goto(f"{server.url}/audit")
    assert response is not None and response.status == 403
    expect(page.locator(".alert.error")).to_contain_text("experimenter role or higher")
    page.goto(f"{server.url}/studies/demo")
    expect(page.get_by_test_id("enrolled")).to_be_visible()
    expect(page.get_by_test_id("lifecycle")).to_have_count(0)
    expect(page.get_by_test_id("archive-study")).to_have_count(0)
    expect(page.get_by_test_id("delete-study")).to_have_count(0)
    refused = page.evaluate(
        """async () => {
            try { await hcbench.api("POST", "/api/studies/demo/archive"); return null; }
            catch (error) { return error.status; }
        }"""
    )
    assert refused == 403
    context.close()


def test_pages_fit_1920x1080_and_1366x768(browser, server: LiveServer, api: Any) -> None:  # type: ignore[no-untyped-def]
    create_study(api, "life-wide")
    assert api.post("/api/studies/life-wide/archive").status_code == 200
    for width, height in ((1920, 1080), (1366, 768)):
        context, page = signed_in(browser, server, EXPERIMENTER, width, height)
        page.goto(f"{server.url}/audit")
        expect(page.get_by_test_id("audit-events")).to_be_visible()
        page.get_by_test_id("audit-events").locator("summary").first.click()
        assert no_horizontal_scroll(page), f"/audit scrolls sideways at {width}x{height}"
        page.goto(f"{server.url}/studies/life-wide")
        expect(page.get_by_test_id("archived-banner")).to_be_visible()
        assert no_horizontal_scroll(page), f"archived study scrolls sideways at {width}x{height}"
        page.goto(f"{server.url}/?archived=include")
        expect(page.get_by_test_id("hide-archived")).to_be_visible()
        assert no_horizontal_scroll(page), f"studies list scrolls sideways at {width}x{height}"
        assert page.errors == []
        context.close()
