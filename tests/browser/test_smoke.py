"""Browser smoke test: sign in and see the study list."""

from __future__ import annotations

import pytest

from tests.browser.conftest import sign_in

pytestmark = [pytest.mark.browser, pytest.mark.slow]


def test_sign_in_and_see_the_demo_study(page, live_server, artifacts_dir) -> None:  # type: ignore[no-untyped-def]
    page.goto(live_server.url + "/")
    assert "/login" in page.url

    page.get_by_label("Username").fill(live_server.admin_username)
    page.get_by_label("Password").fill("definitely wrong")
    page.get_by_role("button", name="Sign in").click()
    assert page.get_by_role("alert").inner_text() == "Wrong username or password."

    sign_in(page, live_server)
    studies = page.get_by_test_id("study-list")
    assert "Demo: carton task" in studies.inner_text()
    # The demo study's conditions (the demo benchmark's other studies are listed beside it).
    demo_chips = page.locator('li.study[data-slug="demo"] .chip')
    assert [chip.inner_text() for chip in demo_chips.all()] == [
        "SNL",
        "TDP",
        "CADRL",
        "MB",
        "HH",
    ]
    page.screenshot(path=str(artifacts_dir / "studies.png"), full_page=True)
