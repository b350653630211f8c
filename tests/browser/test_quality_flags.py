"""Data-quality flags reviewed in Debian's Chromium (issue 16, item 9).

One server for the module (SQLite, the demo study, whose SYN-018 answered one questionnaire at
0.44 s per item: a fast_response flag). An experimenter acknowledges that flag with a reason
and excludes the questionnaire, sees it reviewed, sees the results page count one
questionnaire less and the quality-flags CSV carry the review; a viewer sees the review but no
Acknowledge, and the server refuses the viewer's PUT; an admin withdraws it at 1920x1080.
"""

from __future__ import annotations

import csv
import io
from typing import Any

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

PASSWORDS = {"flagger": "experimenter-password-0123", "onlooker": "viewer-password-0123"}
STATISTICS_TIMEOUT_MS = 120_000


@pytest.fixture(scope="module")
def live(server: LiveServer) -> LiveServer:
    """The module's server, once its experimenter (flagger) and viewer (onlooker) exist."""
    with server.api() as api:
        for (username, password), role in zip(
            PASSWORDS.items(), ("experimenter", "viewer"), strict=True
        ):
            create_users(api, {username: role}, password)
    return server


def _signed_in(browser, live: LiveServer, username: str, width: int = 1366, height: int = 768):  # type: ignore[no-untyped-def]
    context, page = new_page(browser, width, height)
    sign_in_as(page, live, username, PASSWORDS.get(username, live.admin_password))
    return context, page


def _fast_row(page: Any) -> Any:
    return page.locator('tr[data-testid="flag-row"][data-kind="fast_response"]')


def test_an_experimenter_excludes_a_fast_questionnaire(browser, live: LiveServer, api) -> None:  # type: ignore[no-untyped-def]
    context, page = _signed_in(browser, live, "flagger")
    page.goto(f"{live.url}/studies/demo")
    page.get_by_test_id("quality-link").click()
    page.wait_for_url(f"{live.url}/studies/demo/quality")
    row = _fast_row(page)
    expect(row).to_have_count(1)
    expect(row.get_by_test_id("review-status")).to_have_text("unreviewed")
    entity = row.get_attribute("data-entity")

    # The kind filter hides the other flags; "unreviewed only" keeps this one.
    page.get_by_test_id("kind-filter").select_option("aborted_trial")
    expect(row).to_be_hidden()
    page.get_by_test_id("kind-filter").select_option("fast_response")
    page.get_by_test_id("unreviewed-filter").check()
    expect(row).to_be_visible()
    expect(page.locator('tr[data-testid="flag-row"]:visible')).to_have_count(1)

    # Without a reason the server refuses, in words, beside the form; nothing is stored.
    row.get_by_role("button", name="Acknowledge").click()
    form = page.get_by_test_id("review-form")
    form.get_by_role("button", name="Save review").click()
    expect(form.get_by_test_id("review-error")).to_contain_text("Give a reason")
    assert api.get("/api/studies/demo/quality-flags").json()[0]["review"] is None

    form.get_by_label("Reason (required)").fill("Said she tapped through to finish quickly.")
    form.get_by_label("Exclude this questionnaire from the analysis").check()
    with page.expect_response(lambda r: r.request.method == "PUT") as answer:
        form.get_by_role("button", name="Save review").click()
    assert answer.value.status == 200
    expect(form).to_have_count(0)
    expect(row.get_by_test_id("review-status")).to_have_text("excluded from analysis")
    expect(row.get_by_test_id("review-reason")).to_have_text(
        "Said she tapped through to finish quickly."
    )
    expect(row).to_contain_text("flagger")
    expect(page.get_by_test_id("quality-summary")).to_contain_text("1 excluded from the analysis")
    # Reviewed now: "unreviewed only" hides it, as the filter says.
    expect(row).to_be_hidden()
    expect(page.get_by_test_id("filter-empty")).to_be_visible()
    assert no_horizontal_scroll(page)

    # The results page counts one questionnaire less (100 in the demo) and links the flags.
    page.goto(f"{live.url}/studies/demo/results")
    # The statistics take a while on a busy machine: the page says "stale" until they are in.
    results = page.get_by_test_id("results")
    expect(results).to_have_attribute("data-stale", "false", timeout=STATISTICS_TIMEOUT_MS)
    expect(results).to_have_attribute("data-responses", "99")
    page.get_by_test_id("quality-review-link").click()
    page.wait_for_url(f"{live.url}/studies/demo/quality")

    # The quality-flags CSV (the page's download link) carries the review.
    href = page.get_by_test_id("flags-csv").get_attribute("href")
    download = page.request.get(f"{live.url}{href}")
    assert download.status == 200
    rows = list(csv.DictReader(io.StringIO(download.text())))
    reviewed = next(r for r in rows if r["kind"] == "fast_response" and r["entity"] == entity)
    assert reviewed["reviewed"] == "true" and reviewed["excluded"] == "true"
    assert reviewed["review_reason"] == "Said she tapped through to finish quickly."
    assert reviewed["reviewed_by"] == "flagger"
    assert all(r["reviewed"] == "false" for r in rows if r is not reviewed)

    # The review is audited: the audit log names who, with the reason and the exclusion.
    page.goto(f"{live.url}/audit?study=demo&actor=flagger&action=quality_flag.review")
    events = page.get_by_test_id("audit-events").locator("tbody tr")
    expect(events).to_have_count(1)
    expect(events.first).to_contain_text("user:flagger")
    expect(events.first).to_contain_text(f"quality_flag fast_response/{entity}")
    events.first.get_by_text("details").click()
    after = events.first.locator("pre").last
    expect(after).to_contain_text('"reason": "Said she tapped through to finish quickly."')
    expect(after).to_contain_text('"exclude": true')
    context.close()


def test_a_viewer_sees_the_review_but_cannot_review(browser, live: LiveServer) -> None:  # type: ignore[no-untyped-def]
    context, page = _signed_in(browser, live, "onlooker")
    page.goto(f"{live.url}/studies/demo/quality")
    row = _fast_row(page)
    expect(row.get_by_test_id("review-status")).to_be_visible()
    expect(page.get_by_role("button", name="Acknowledge")).to_have_count(0)
    expect(page.get_by_role("button", name="Change review")).to_have_count(0)
    expect(page.get_by_role("button", name="Withdraw")).to_have_count(0)
    entity = row.get_attribute("data-entity")
    # The server refuses the viewer's PUT anyway (sent as the page sends it, CSRF header and all).
    refused = page.evaluate(
        """async (url) => {
            try { await hcbench.api("PUT", url, {reason: "mine", exclude: false}); return null; }
            catch (error) { return {status: error.status, detail: error.message}; }
        }""",
        f"/api/studies/demo/quality-flags/fast_response/{entity}/review",
    )
    assert refused is not None and refused["status"] == 403
    assert "experimenter" in refused["detail"]
    context.close()


def test_an_admin_withdraws_the_review_at_1920x1080(browser, live: LiveServer, api) -> None:  # type: ignore[no-untyped-def]
    context, page = _signed_in(browser, live, live.admin_username, 1920, 1080)
    page.goto(f"{live.url}/studies/demo/quality")
    row = _fast_row(page)
    if row.get_attribute("data-reviewed") != "true":  # run alone: review it first, through the API
        entity = row.get_attribute("data-entity")
        api.put(
            f"/api/studies/demo/quality-flags/fast_response/{entity}/review",
            json={"reason": "tapped through", "exclude": True},
        )
        page.reload()
    expect(row.get_by_test_id("review-status")).to_have_text("excluded from analysis")
    assert no_horizontal_scroll(page)
    with page.expect_response(lambda r: r.request.method == "DELETE") as answer:
        row.get_by_role("button", name="Withdraw").click()
    assert answer.value.status == 204
    expect(row.get_by_test_id("review-status")).to_have_text("unreviewed")
    expect(page.get_by_test_id("quality-summary")).to_contain_text("0 excluded from the analysis")
    statistics = api.get("/api/studies/demo/statistics").json()
    assert statistics["n"]["responses"] == 100
    assert statistics["filters"]["removed"]["excluded_by_review"]["n"] == 0
    context.close()
