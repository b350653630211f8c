"""The protocol editor in Chromium: an experimenter edits a draft (labels, speeds, D_social, a
waypoint dragged on the room map) and sees each refusal next to its field; a frozen protocol
is read-only and offers a new version, whose changes the diff shows; a viewer only reads.

One server for the module (the frozen demo study of `hcbench setup`); each test writes only
studies of its own slugs, except the new version of the demo (demo-v2), made by one test.
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path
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

PASSWORD = "a-long-enough-password"
EXPERIMENTER = "protocol-experimenter"
VIEWER = "protocol-viewer"


@pytest.fixture(scope="module")
def server(server: LiveServer) -> LiveServer:
    """The module's server, once its experimenter and viewer exist."""
    with server.api() as api:
        create_users(api, {EXPERIMENTER: "experimenter", VIEWER: "viewer"}, PASSWORD)
    return server


@pytest.fixture
def open_page(browser, server: LiveServer) -> Iterator[Any]:  # type: ignore[no-untyped-def]
    """A signed-in page factory: open_page(username, width, height); asserts no script errors."""
    contexts = []
    pages = []

    def factory(username: str, width: int = 1366, height: int = 768):  # type: ignore[no-untyped-def]
        context, page = new_page(browser, width, height)
        contexts.append(context)
        page.problems = page.errors  # uncaught exceptions (new_page collects them), console errors
        page.on(
            "console",
            lambda m: (
                page.problems.append(m.text)
                # A refused request is logged by Chromium itself; the page shows it in words.
                if m.type == "error" and "Failed to load resource" not in m.text
                else None
            ),
        )
        sign_in_as(page, server, username, PASSWORD)
        pages.append(page)
        return page

    yield factory
    for page in pages:
        assert page.problems == [], page.problems
    for context in contexts:
        context.close()


def field(page, path: str):  # type: ignore[no-untyped-def]
    return page.locator(f'[data-path="{path}"]')


def problem_next_to(page, path: str):  # type: ignore[no-untyped-def]
    """The message the page placed right after the field."""
    return page.locator(f'[data-path="{path}"] + .field-error')


def screen_point(page, scenario: int, x: float, y: float) -> tuple[float, float]:  # type: ignore[no-untyped-def]
    """Where the room point (x, y) in metres is on the screen, on that scenario's map."""
    return page.evaluate(
        """([scenario, x, y]) => {
            const svg = document.querySelector(`svg[data-scenario="${scenario}"]`);
            const room = document.querySelector('[data-path="parameters.room_length_m"]');
            const length = Number(room.value);
            const point = new DOMPoint(x, length - y).matrixTransform(svg.getScreenCTM());
            return [point.x, point.y];
        }""",
        [scenario, x, y],
    )


def save(page):  # type: ignore[no-untyped-def]
    with page.expect_response(
        lambda r: r.request.method == "PUT" and r.url.endswith("/protocol")
    ) as answer:
        page.get_by_test_id("save-protocol").click()
    return answer.value


def test_an_experimenter_edits_a_draft_and_sees_each_refusal_in_place(
    server: LiveServer, api: Any, open_page: Any
) -> None:
    created = api.post("/api/studies", json={"slug": "draft-edit", "template": "carton-task"})
    assert created.status_code == 201, created.text
    page = open_page(EXPERIMENTER)
    page.goto(f"{server.url}/studies/draft-edit")
    page.get_by_test_id("protocol-link").click()
    page.wait_for_url(f"{server.url}/studies/draft-edit/protocol")
    expect(page.get_by_test_id("protocol-state")).to_contain_text("draft")
    expect(field(page, "conditions.0.label")).to_have_value("Social Navigation Layers")

    field(page, "conditions.0.label").fill("SNL, tuned")
    field(page, "parameters.v_max_mps").fill("0.45")
    field(page, "parameters.d_social_m").fill("0.55")
    # Drag R1 of the perpendicular scenario (0.45, 2.0) on its map to (0.8, 1.5).
    page.get_by_test_id("map-1").scroll_into_view_if_needed()
    start = screen_point(page, 1, 0.45, 2.0)
    target = screen_point(page, 1, 0.8, 1.5)
    page.mouse.move(*start)
    page.mouse.down()
    page.mouse.move(*target, steps=8)
    page.mouse.up()
    dragged_x = float(field(page, "scenarios.1.waypoints.R1.0").input_value())
    dragged_y = float(field(page, "scenarios.1.waypoints.R1.1").input_value())
    assert dragged_x == pytest.approx(0.8, abs=0.03) and dragged_y == pytest.approx(1.5, abs=0.03)
    # The map is redrawn where the fields say.
    circle = page.locator('svg[data-scenario="1"] [data-waypoint="R1"] circle')
    assert float(circle.get_attribute("cx")) == pytest.approx(dragged_x)
    assert page.locator('svg[data-scenario="0"] [data-waypoint="R1"] circle').get_attribute(
        "cx"
    ) == str(1.25)  # the other scenario's map is untouched
    # A click on the floor places the chosen waypoint there.
    page.get_by_test_id("map-0").scroll_into_view_if_needed()
    page.locator('input[name="place-0"][value="RS"]').check()
    page.mouse.click(*screen_point(page, 0, 2.0, 3.5))
    expect(field(page, "scenarios.0.waypoints.RS.0")).to_have_value(
        re.compile(r"^(1\.9[89]|2(\.0[12])?)$")
    )

    assert save(page).status == 200
    expect(page.get_by_test_id("save-status")).to_contain_text("Saved")
    stored = api.get("/api/studies/draft-edit/protocol").json()["protocol"]
    assert stored["conditions"][0]["label"] == "SNL, tuned"
    assert stored["parameters"]["v_max_mps"] == 0.45
    assert stored["parameters"]["d_social_m"] == 0.55
    assert stored["scenarios"][1]["waypoints"]["R1"] == [dragged_x, dragged_y]
    assert stored["scenarios"][0]["waypoints"]["RS"][0] == pytest.approx(2.0, abs=0.03)

    page.reload()
    expect(field(page, "conditions.0.label")).to_have_value("SNL, tuned")
    expect(field(page, "parameters.v_max_mps")).to_have_value("0.45")
    expect(field(page, "parameters.d_social_m")).to_have_value("0.55")
    expect(field(page, "scenarios.1.waypoints.R1.0")).to_have_value(str(dragged_x))
    assert no_horizontal_scroll(page)

    # A negative speed: the model's message under v_max, nothing stored.
    field(page, "parameters.v_max_mps").fill("-1")
    assert save(page).status == 422
    expect(problem_next_to(page, "parameters.v_max_mps")).to_have_text(
        "Input should be greater than 0"
    )
    expect(field(page, "parameters.v_max_mps")).to_have_attribute("aria-invalid", "true")
    expect(page.get_by_test_id("form-error")).to_contain_text("Not saved")
    # D_social below D_safe: a rule across two fields, said under D_social, both marked.
    field(page, "parameters.v_max_mps").fill("0.45")
    expect(problem_next_to(page, "parameters.v_max_mps")).to_have_count(0)
    field(page, "parameters.d_social_m").fill("0.1")
    assert save(page).status == 422
    expect(problem_next_to(page, "parameters.d_social_m")).to_contain_text(
        "d_safe_m (0.2) must be smaller than d_social_m (0.1)"
    )
    expect(field(page, "parameters.d_safe_m")).to_have_attribute("aria-invalid", "true")
    # A waypoint typed outside the room: said in its row.
    field(page, "parameters.d_social_m").fill("0.55")
    field(page, "scenarios.0.waypoints.HS.0").fill("9")
    assert save(page).status == 422
    row_problem = page.locator('[data-errors-for="scenarios.0.waypoints.HS"] .field-error')
    expect(row_problem).to_contain_text(
        "waypoint HS (9.0, 0.3) lies outside the 2.5 m x 4.0 m room"
    )
    after = api.get("/api/studies/draft-edit/protocol").json()["protocol"]
    assert after == stored

    # Frozen meanwhile (a visit started elsewhere): the refusal is said in words.
    field(page, "scenarios.0.waypoints.HS.0").fill("0.3")
    code = api.post("/api/studies/draft-edit/participants", json={"consent_given": True})
    visit = api.post(f"/api/studies/draft-edit/participants/{code.json()['code']}/sessions")
    started = api.post(f"/api/studies/draft-edit/sessions/{visit.json()['id']}/start")
    assert started.status_code == 200, started.text
    assert save(page).status == 409
    expect(page.get_by_test_id("form-error")).to_contain_text("frozen")
    expect(page.get_by_test_id("form-error")).to_contain_text(
        "Reload this page to create a new version"
    )


def api_problems(api: Any, slug: str, document: dict[str, Any]) -> list[str]:
    """The messages the API itself gives for ``document`` (what the page must show)."""
    answer = api.put(f"/api/studies/{slug}/protocol", json=document)
    assert answer.status_code == 422, answer.text
    return [p["msg"].removeprefix("Value error, ") for p in answer.json()["errors"]]


def test_an_experimenter_sets_the_robot_conditions_and_questionnaires(
    server: LiveServer, api: Any, open_page: Any
) -> None:
    created = api.post("/api/studies", json={"slug": "draft-lists", "template": "carton-task"})
    assert created.status_code == 201, created.text
    original = api.get("/api/studies/draft-lists/protocol").json()["protocol"]
    page = open_page(EXPERIMENTER)
    page.goto(f"{server.url}/studies/draft-lists/protocol")
    expect(field(page, "robot_id")).to_have_value("robot-1")

    # A robot id the bus cannot carry: the API's own words, under the field.
    (expected,) = api_problems(api, "draft-lists", {**original, "robot_id": "robot 2"})
    field(page, "robot_id").fill("robot 2")
    assert save(page).status == 422
    expect(problem_next_to(page, "robot_id")).to_have_text(expected)
    expect(field(page, "robot_id")).to_have_attribute("aria-invalid", "true")
    field(page, "robot_id").fill("tiago-2")

    # A new condition with a code already taken: said over the conditions, in the API's words.
    taken = {"code": "SNL", "label": "ORCA", "description": "", "kind": "robot"}
    (expected,) = api_problems(
        api, "draft-lists", {**original, "conditions": [*original["conditions"], taken]}
    )
    page.get_by_test_id("add-condition").click()
    field(page, "conditions.5.code").fill("SNL")
    field(page, "conditions.5.label").fill("ORCA")
    assert save(page).status == 422
    expect(page.locator('[data-errors-for="conditions"] .field-error')).to_have_text(expected)
    field(page, "conditions.5.code").fill("ORCA")
    field(page, "conditions.5.description").fill("Optimal reciprocal collision avoidance.")
    # move_base is dropped; Godspeed (in French) joins RoSAS after each block.
    page.get_by_test_id("remove-condition-3").click()
    expect(page.locator("#conditions tr")).to_have_count(5)
    page.get_by_test_id("add-instrument").click()
    field(page, "instruments.1.id").select_option("godspeed|")
    field(page, "instruments.1.language").select_option("fr")

    assert save(page).status == 200
    expect(page.get_by_test_id("save-status")).to_contain_text("Saved")
    expect(page.locator(".field-error[data-problem]")).to_have_count(0)
    stored = api.get("/api/studies/draft-lists/protocol").json()["protocol"]
    assert stored["robot_id"] == "tiago-2"
    assert [c["code"] for c in stored["conditions"]] == ["SNL", "TDP", "CADRL", "HH", "ORCA"]
    assert stored["conditions"][4]["label"] == "ORCA"
    assert [(u["id"], u["version"], u["language"]) for u in stored["instruments"]] == [
        ("rosas", "1", "en"),
        ("godspeed", None, "fr"),
    ]
    page.reload()
    expect(field(page, "robot_id")).to_have_value("tiago-2")
    expect(field(page, "instruments.1.id")).to_have_value("godspeed|")
    expect(field(page, "conditions.4.code")).to_have_value("ORCA")


def test_a_frozen_protocol_offers_a_new_version_and_shows_its_changes(
    server: LiveServer, api: Any, open_page: Any
) -> None:
    page = open_page(EXPERIMENTER)
    page.goto(f"{server.url}/studies/demo/protocol")
    expect(page.get_by_test_id("frozen-notice")).to_be_visible()
    expect(page.get_by_test_id("save-protocol")).to_have_count(0)
    expect(field(page, "parameters.v_max_mps")).to_be_disabled()
    expect(page.get_by_test_id("add-condition")).to_have_count(0)
    expect(page.get_by_test_id("protocol-diff")).to_have_count(0)  # version 1: nothing before it

    page.get_by_test_id("new-version").click()
    expect(page.get_by_test_id("new-version-result")).to_contain_text("Version 2 created: demo-v2")
    assert api.get("/api/studies/demo-v2").json()["previous_version"] == "demo"
    # The same name again is refused, and said beside the button.
    page.get_by_test_id("new-version").click()
    expect(page.locator("#new-version-error")).to_contain_text("'demo-v2' already exists")

    page.get_by_test_id("new-version-editor").click()
    page.wait_for_url(f"{server.url}/studies/demo-v2/protocol")
    expect(page.get_by_test_id("no-changes")).to_contain_text("the same protocol as version 1")
    field(page, "parameters.robot_round_trips").fill("6")
    field(page, "conditions.4.label").fill("Human walker")
    assert save(page).status == 200
    diff = page.get_by_test_id("protocol-diff")
    trips = diff.locator('tr[data-change="parameters.robot_round_trips"]')
    expect(trips).to_contain_text("changed")
    expect(trips.locator("td").nth(2)).to_have_text("4")
    expect(trips.locator("td").nth(3)).to_have_text("6")
    expect(diff.locator('tr[data-change="conditions[HH].label"]')).to_contain_text("Human walker")
    page.reload()
    expect(diff.locator("tbody tr")).to_have_count(2)
    changes = api.get("/api/studies/demo-v2/protocol/diff").json()["changes"]
    assert [c["path"] for c in changes] == ["conditions[HH].label", "parameters.robot_round_trips"]


def test_a_viewer_reads_the_protocol_but_cannot_change_it(
    server: LiveServer, api: Any, open_page: Any
) -> None:
    created = api.post("/api/studies", json={"slug": "viewer-read", "template": "carton-task"})
    assert created.status_code == 201, created.text
    page = open_page(VIEWER)
    page.goto(f"{server.url}/studies/viewer-read/protocol")
    expect(page.get_by_test_id("read-only-note")).to_be_visible()
    expect(field(page, "parameters.d_social_m")).to_have_value("0.4")
    expect(field(page, "parameters.d_social_m")).to_be_disabled()
    expect(page.get_by_test_id("save-protocol")).to_have_count(0)
    expect(page.get_by_test_id("add-scenario")).to_have_count(0)
    expect(page.locator('input[name="place-0"]')).to_have_count(0)
    page.goto(f"{server.url}/studies/demo/protocol")
    expect(page.get_by_test_id("frozen-notice")).to_be_visible()
    expect(page.get_by_test_id("new-version")).to_have_count(0)

    # The server refuses anyway, with the API's words.
    document = api.get("/api/studies/viewer-read/protocol").json()["protocol"]
    refusal = page.evaluate(
        """async (document) => {
            try { await hcbench.api("PUT", "/api/studies/viewer-read/protocol", document); }
            catch (error) { return [error.status, error.message]; }
            return [200, ""];
        }""",
        document,
    )
    assert refusal[0] == 403 and "experimenter role" in refusal[1]


def test_the_editor_fits_1366x768_and_1920x1080(
    server: LiveServer, api: Any, open_page: Any, artifacts_dir: Path
) -> None:
    created = api.post("/api/studies", json={"slug": "layout", "template": "carton-task"})
    assert created.status_code == 201, created.text
    for width, height in ((1366, 768), (1920, 1080)):
        page = open_page(EXPERIMENTER, width, height)
        page.goto(f"{server.url}/studies/layout/protocol")
        expect(page.locator('svg[data-scenario="1"] [data-waypoint="R2"]')).to_have_count(1)
        assert no_horizontal_scroll(page), f"the editor scrolls sideways at {width}x{height}"
        page.screenshot(
            path=str(artifacts_dir / f"page-protocol-editor-{width}x{height}.png"), full_page=True
        )
        # The save button stays in reach while scrolling a long protocol.
        page.mouse.wheel(0, 600)
        expect(page.get_by_test_id("save-protocol")).to_be_in_viewport()
        map_box = page.get_by_test_id("map-0").bounding_box()
        assert map_box is not None and map_box["height"] >= 250
