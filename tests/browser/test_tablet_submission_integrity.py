"""A tablet whose answers lose a race to another tablet of the visit says they were not saved.

Two tablets paired to one visit share the draft's client id. When the other tablet stored
other answers first, the server answers 409 naming what differs; the tablet shows it, never
"saved", and does not send the refused answers again.
"""

from __future__ import annotations

import httpx
import pytest

from tests.support.server import server_client
from tests.support.web import csrf_token_in

pytestmark = [pytest.mark.browser, pytest.mark.slow]


def run_trial(api, trial_id: int) -> None:  # type: ignore[no-untyped-def]
    assert api.post(f"/api/studies/demo/trials/{trial_id}/start").status_code == 200
    assert api.post(f"/api/studies/demo/trials/{trial_id}/stop").status_code == 200


def other_tablet(url: str, code: str) -> httpx.Client:
    """A second tablet of the visit, paired over HTTP as a browser would."""
    tablet = server_client(url, timeout=10)
    csrf = csrf_token_in(tablet.get("/tablet").text)
    tablet.headers["X-CSRF-Token"] = csrf
    assert tablet.post("/api/tablet/pair", json={"code": code}).status_code == 200
    return tablet


def test_a_tablet_shows_that_its_answers_were_refused(browser, live_server, artifacts_dir) -> None:  # type: ignore[no-untyped-def]
    api = live_server.api()
    api.post("/api/studies/demo/participants", json={"consent_given": True})
    session_id = api.post("/api/studies/demo/participants/P001/sessions").json()["id"]
    api.post(f"/api/studies/demo/sessions/{session_id}/start")
    pairing = api.post(f"/api/studies/demo/sessions/{session_id}/tablet/pairing").json()

    context = browser.new_context(viewport={"width": 800, "height": 1280}, has_touch=True)
    tablet = context.new_page()
    answered: list[int] = []  # statuses of submissions that reached the server
    tablet.on(
        "response",
        lambda r: (
            answered.append(r.status)
            if r.request.method == "POST" and "/responses" in r.url
            else None
        ),
    )
    tablet.goto(pairing["url"])
    tablet.wait_for_selector("#screen-waiting:not([hidden])")
    for _ in range(4):
        state = api.get(f"/api/studies/demo/sessions/{session_id}").json()
        run_trial(api, state["next_action"]["trial_id"])
    tablet.wait_for_selector("#screen-questionnaire:not([hidden])")

    second_code = api.post(f"/api/studies/demo/sessions/{session_id}/tablet/pairing").json()
    second = other_tablet(live_server.url, second_code["code"])
    due = second.get("/api/tablet/state").json()["questionnaire"]

    # This tablet's answers wait offline in its outbox while the other tablet stores its own.
    words = [i["id"] for i in due["instrument"]["items"]]
    for word in words:
        tablet.locator(f'.choice[data-item="{word}"][data-value="2"]').tap()
    context.set_offline(True)
    tablet.locator("#q-submit").tap()
    tablet.wait_for_selector("#screen-thanks:not([hidden])")
    stored = second.post(
        "/api/tablet/responses",
        json={
            "client_id": due["client_id"],
            "block_id": due["block_id"],
            "instrument": due["instrument"]["id"],
            "version": due["instrument"]["version"],
            "answers": [{"item": word, "value": 9} for word in words],
        },
    )
    assert stored.status_code == 201, stored.text
    context.set_offline(False)

    title = tablet.locator("#screen-thanks h1")
    tablet.wait_for_function(
        "() => document.querySelector('#screen-thanks h1').textContent.includes('not saved')"
    )
    detail = tablet.locator("#thanks-detail").inner_text()
    assert "call them" in detail and "the answers to all 18 items differ" in detail
    assert "saved." not in title.inner_text().replace("not saved.", "")
    assert tablet.locator("#screen-thanks .check").is_hidden()
    tablet.screenshot(path=str(artifacts_dir / "tablet-submission-refused.png"))

    # Not queued again: the outbox is empty and the refusal is kept for the experimenter.
    tablet.wait_for_function("() => localStorage.getItem('hcbench.tablet.outbox') === '[]'")
    refused = tablet.evaluate("() => JSON.parse(localStorage.getItem('hcbench.tablet.refused'))")
    assert [r["status"] for r in refused] == [409]
    # The visit's state is now "waiting": the refusal stays on screen rather than the calm page.
    tablet.wait_for_function(
        "() => !document.querySelector('#screen-thanks').hidden"
        " && document.querySelector('#screen-waiting').hidden"
    )
    responses = api.get(f"/api/studies/demo/responses?session_id={session_id}").json()
    assert [{a["value"] for a in r["answers"]} for r in responses] == [{9}]
    assert answered == [409]  # sent once, never retried
    context.close()
    second.close()
