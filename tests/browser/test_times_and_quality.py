"""Times and plausibility in Debian's Chromium: a task time corrected on the console, and a
results page at N = 4 that says its samples are small.

A real server (SQLite); the console test drives the visit through the API up to the first
condition trial (Start and Stop a moment apart, as a slip of the finger would), then the
experimenter types the stopwatch times on the console. The results test stores four synthetic
participants who have each done one block, as a pilot would have after its first block.
"""

from __future__ import annotations

from types import SimpleNamespace
from typing import Any

import pytest
from sqlmodel import Session, select

from analysis.synthetic import synthetic_study
from app.db import make_engine
from app.models import Study
from app.services.frame_writer import write_synthetic_study
from tests.browser.conftest import LiveServer, sign_in

pytestmark = [pytest.mark.browser, pytest.mark.slow]


def _all_trials(state: dict[str, Any]) -> list[dict[str, Any]]:
    return state["baselines"] + [t for b in state["blocks"] for t in b["trials"]]


def _visit_to_first_condition_trial(api, slug: str) -> tuple[int, dict[str, Any]]:  # type: ignore[no-untyped-def]
    """Create the study, a participant and a visit; run the baselines and one condition trial."""
    assert (
        api.post("/api/studies", json={"slug": slug, "template": "carton-task"}).status_code == 201
    )
    base = f"/api/studies/{slug}"
    assert api.post(f"{base}/participants", json={"consent_given": True}).status_code == 201
    session_id = api.post(f"{base}/participants/P001/sessions").json()["id"]
    assert api.post(f"{base}/sessions/{session_id}/start").status_code == 200
    for _ in range(3):  # two human-alone baselines, then the first condition trial
        action = api.get(f"{base}/sessions/{session_id}").json()["next_action"]
        assert api.post(f"{base}/trials/{action['trial_id']}/start").status_code == 200
        assert api.post(f"{base}/trials/{action['trial_id']}/stop").status_code == 200
    state = api.get(f"{base}/sessions/{session_id}").json()
    trial = next(t for t in _all_trials(state) if t["kind"] == "condition")
    assert trial["status"] == "completed"
    return session_id, state


def _correct_on_console(page, trial_id: int, typed: str, reason: str) -> None:  # type: ignore[no-untyped-def]
    page.locator(f'li[data-trial="{trial_id}"] button[data-correct-time]').click()
    page.get_by_label("Participant's task time").fill(typed)
    page.get_by_label("Why enter it by hand?").fill(reason)
    page.get_by_role("button", name="Save the time").click()


def test_the_experimenter_corrects_a_task_time_on_the_console(
    page, live_server: LiveServer, artifacts_dir
) -> None:  # type: ignore[no-untyped-def]
    api = live_server.api()
    slug = "times"
    session_id, state = _visit_to_first_condition_trial(api, slug)
    trial = next(t for t in _all_trials(state) if t["kind"] == "condition")
    baseline = next(b for b in state["baselines"] if b["scenario"] == trial["scenario"])
    measured = trial["human_time_s"]

    sign_in(page, live_server)
    page.goto(f"{live_server.url}/studies/{slug}/sessions/{session_id}")
    page.wait_for_selector(f'li[data-trial="{trial["id"]}"] button[data-correct-time]')

    # A value that is no time is refused on the page; nothing is sent.
    _correct_on_console(page, trial["id"], "half a minute", "stopwatch")
    flash = page.locator("#flash")
    flash.wait_for(state="visible")
    assert "seconds (41.3) or minutes:seconds" in flash.inner_text()
    assert page.get_by_test_id("time-form").is_visible()

    # The stopwatch times: the baseline in seconds, the trial as minutes:seconds.
    page.get_by_role("button", name="Cancel").click()
    _correct_on_console(page, baseline["id"], "30", "stopwatch: Start pressed late")
    page.wait_for_function(
        "id => (document.querySelector(`[data-time='${id}']`) || {}).textContent === "
        "'30.0 s (entered by hand)'",
        arg=baseline["id"],
    )
    _correct_on_console(page, trial["id"], "0:33.5", "stopwatch: Stop pressed late")
    page.wait_for_function(
        "id => (document.querySelector(`[data-time='${id}']`) || {}).textContent === "
        "'33.5 s (entered by hand)'",
        arg=trial["id"],
    )
    assert page.get_by_test_id("time-form").is_hidden()
    page.screenshot(path=str(artifacts_dir / "console-time-corrected.png"), full_page=True)

    # Stored.
    base = f"/api/studies/{slug}"
    stored = api.get(f"{base}/trials/{trial['id']}").json()
    assert stored["human_time_s"] == 33.5 and stored["human_time_corrected"] is True
    # Audited: who (the signed-in experimenter), when, before, after, why.
    events = [e for e in api.get(f"{base}/audit").json() if e["action"] == "trial.human_time"]
    assert [e["entity_id"] for e in events] == [str(baseline["id"]), str(trial["id"])]
    last = events[-1]
    assert last["actor"] == f"user:{live_server.admin_username}" and last["at"]
    assert last["before"] == {"human_time_s": measured}
    assert last["after"] == {"human_time_s": 33.5, "reason": "stopwatch: Stop pressed late"}
    # Used: R_extra_h = T^h / T^h_r = 30 / 33.5 (docs/metrics.md).
    metrics = api.get(f"{base}/trials/{trial['id']}/metrics").json()
    assert metrics["metrics"]["R_extra_h"]["value"] == pytest.approx(30 / 33.5)
    # The other baseline kept its Start-Stop time, a fraction of a second: still flagged.
    flags = api.get(f"{base}/statistics").json()["quality"]["flags"]
    flagged = {f["entity"] for f in flags if f["kind"] == "implausible_baseline"}
    other = next(b for b in state["baselines"] if b["id"] != baseline["id"])
    assert flagged == {f"{session_id}/{other['scenario']}"}


def _pilot_after_one_block(live: LiveServer, slug: str) -> None:
    """Four synthetic participants who have each done their first block, stored in the server."""
    study = synthetic_study(4, seed=11)

    def first_block(frame):  # type: ignore[no-untyped-def]
        return frame[frame["block_index"] == 0].reset_index(drop=True)

    generated = SimpleNamespace(
        answers=first_block(study.answers),
        responses=first_block(study.responses),
        trials=first_block(study.trials),
        participants=study.participants,
        robot_baselines=study.robot_baselines,
    )
    engine = make_engine(f"sqlite:///{live.data_dir / 'hcbench.sqlite3'}")
    try:
        with Session(engine) as session:
            stored = session.exec(select(Study).where(Study.slug == slug)).one()
            write_synthetic_study(session, study=stored, generated=generated)
    finally:
        engine.dispose()


def test_the_results_page_at_four_participants_says_its_samples_are_small(
    page, live_server: LiveServer, artifacts_dir
) -> None:  # type: ignore[no-untyped-def]
    api = live_server.api()
    slug = "pilot"
    assert (
        api.post("/api/studies", json={"slug": slug, "template": "carton-task"}).status_code == 201
    )
    _pilot_after_one_block(live_server, slug)
    statistics = api.get(f"/api/studies/{slug}/statistics").json()
    assert statistics["n"]["participants"] == 4 and statistics["n"]["responses"] == 4
    # The statistics JSON: each 6-item factor's alpha from 4 responses carries its caveat.
    alphas = statistics["reliability"]["alpha"]
    assert [(a["n_responses"], a["n_items"]) for a in alphas] == [(4, 6)] * 3
    assert all(a["note"].startswith("4 responses for 6 items") for a in alphas)
    assert len(statistics["caveats"]) >= 3
    # The HTML report and the LaTeX tables say it too, and give the n's.
    report = api.get(f"/api/studies/{slug}/statistics?format=html").text
    assert "Small samples." in report and "4 responses for 6 items" in report
    latex = api.get(f"/api/studies/{slug}/statistics?format=latex").text
    assert r"$^{\dagger}$" in latex and "4 responses for 6 items" in latex
    assert "$_{n=" in latex.split(r"\label{tab:descriptives}")[1]

    sign_in(page, live_server)
    page.goto(f"{live_server.url}/studies/{slug}/results")
    page.wait_for_function("Number(document.getElementById('results').dataset.updates) >= 1")

    # Beside the alphas: a dagger on each and the caveat under the table, on screen.
    alpha = page.get_by_test_id("table-alpha")
    caveat = alpha.locator("[data-caveats]")
    assert caveat.is_visible()
    assert "4 responses for 6 items" in caveat.inner_text()
    assert alpha.locator("td", has_text="†").count() == 3
    assert "small-sample caveat" in page.get_by_test_id("results-summary").inner_text()

    # Table II: every cell with a mean says its n.
    table_2 = page.get_by_test_id("table-2")
    cells = table_2.locator("td:not(.none)")
    assert cells.count() > 0
    for text in cells.all_inner_texts():
        assert "· n " in text, text
    # Table III: every correlation with its n, visible without opening anything.
    table_3 = page.get_by_test_id("table-3")
    assert table_3.is_visible()
    headers = [h.strip() for h in table_3.locator("thead th").all_text_contents()]
    n_column = headers.index("n")
    rows = table_3.locator("tbody tr").all()
    shown = [row.locator("td").nth(n_column).text_content() for row in rows]
    assert shown == [str(row["n"]) for row in statistics["table_3"]]
    page.screenshot(path=str(artifacts_dir / "results-small-sample.png"), full_page=True)
