"""The benchmark pages in Chromium: create a benchmark, add two studies with data (one refused
first, in words), the leaderboard, forest plots, heterogeneity and replication report, live
after a member study changes; a viewer reads but is offered no change and is refused one.

One server for the module (the demo study of `hcbench setup`); each test makes its own
benchmark and studies.
"""

from __future__ import annotations

from typing import Any

import pytest
from playwright.sync_api import expect
from sqlmodel import Session, select

from analysis.synthetic import synthetic_study
from app.db import make_engine
from app.models import Study
from app.services.frame_writer import write_synthetic_study
from tests.browser.conftest import (
    LiveServer,
    create_users,
    new_page,
    no_horizontal_scroll,
    sign_in_as,
)

pytestmark = [pytest.mark.browser, pytest.mark.slow]

PASSWORD = "a-long-enough-password"
#: The benchmark's labels: the demo's human condition is HH, here HUMAN, so it must be mapped.
LABELS = ["SNL", "TDP", "CADRL", "MB", "HUMAN"]


def _study_with_data(live: LiveServer, api: Any, slug: str, participants: int, seed: int) -> None:
    """A carton-task study holding synthetic participants, written into the server's database."""
    created = api.post("/api/studies", json={"slug": slug, "template": "carton-task"})
    assert created.status_code == 201, created.text
    engine = make_engine(f"sqlite:///{live.data_dir / 'hcbench.sqlite3'}")
    try:
        with Session(engine) as session:
            study = session.exec(select(Study).where(Study.slug == slug)).one()
            write_synthetic_study(
                session, study=study, generated=synthetic_study(participants, seed=seed)
            )
    finally:
        engine.dispose()


def _add(page, study: str, mapping: dict[str, str], replication_of: str = "") -> None:  # type: ignore[no-untyped-def]
    form = page.get_by_test_id("add-study")
    form.get_by_test_id("add-study-select").select_option(study)
    for code, label in mapping.items():
        form.get_by_test_id(f"map-{code}").select_option(label)
    form.get_by_test_id("add-replication-of").select_option(replication_of)
    form.get_by_test_id("add-study-submit").click()


def _updates(page) -> int:  # type: ignore[no-untyped-def]
    return int(page.get_by_test_id("benchmark").get_attribute("data-updates"))


def _wait_loaded(page, after: int) -> None:  # type: ignore[no-untyped-def]
    """Until the page has drawn a comparison newer than the ``after``-th and is idle."""
    page.wait_for_function(
        "n => { const r = document.getElementById('benchmark');"
        " return Number(r.dataset.updates) > n && r.dataset.busy === 'false'; }",
        arg=after,
    )


def test_an_experimenter_builds_a_benchmark_and_reads_it_live(
    browser, server: LiveServer, api: Any, artifacts_dir
) -> None:  # type: ignore[no-untyped-def]
    create_users(api, {"bench-exp": "experimenter"}, PASSWORD)
    _study_with_data(server, api, "lab-two", participants=6, seed=31)
    context, page = new_page(browser)
    sign_in_as(page, server, "bench-exp", PASSWORD)
    page.get_by_test_id("nav-benchmarks").click()
    page.wait_for_url(f"{server.url}/benchmarks")

    # Creating: the API's refusal is said under the form, then the benchmark is made.
    form = page.get_by_test_id("new-benchmark")
    form.get_by_test_id("benchmark-slug").fill("page-bench")
    form.get_by_test_id("benchmark-name").fill("Carton methods across labs")
    form.get_by_test_id("benchmark-conditions").fill("SNL")
    form.get_by_test_id("benchmark-create").click()
    refusal = page.get_by_test_id("new-benchmark-error")
    expect(refusal).to_contain_text("conditions")
    expect(refusal).to_contain_text("at least 2")
    form.get_by_test_id("benchmark-conditions").fill(", ".join(LABELS))
    form.get_by_test_id("benchmark-create").click()
    page.wait_for_url(f"{server.url}/benchmarks/page-bench")
    expect(page.get_by_test_id("members")).to_contain_text("No member study yet")

    # HH is no label of this benchmark: left unmapped, the server refuses, in words.
    _add(page, "demo", {})
    error = page.get_by_test_id("add-error")
    expect(error).to_contain_text("Condition ['HH'] of study 'demo' is not one of the benchmark's")
    expect(error).to_contain_text("map it in condition_map")
    _add(page, "demo", {"HH": "HUMAN"})
    members = page.get_by_test_id("members")
    expect(members.locator("tr[data-member='demo']")).to_contain_text("HH → HUMAN")
    demo_hash = api.get("/api/benchmarks/page-bench").json()["members"][0]["protocol_sha256"]
    expect(members.locator("tr[data-member='demo'] code.hash")).to_have_attribute(
        "title", demo_hash
    )
    before = _updates(page)
    _add(page, "lab-two", {"HH": "HUMAN"}, replication_of="demo")
    expect(members.locator("tr[data-member='lab-two']")).to_contain_text("demo")
    _wait_loaded(page, before)

    # The leaderboard is the API's: the same order, EMMs, studies and participants.
    document = api.get("/api/benchmarks/page-bench/comparison").json()
    board = next(b for b in document["leaderboard"] if b["measure"] == "warmth_norm")
    rows = page.get_by_test_id("leaderboard-warmth_norm").locator("tbody tr")
    expect(rows).to_have_count(5)
    first = board["methods"][0]
    expect(rows.first).to_contain_text(first["condition"])
    expect(rows.first).to_contain_text(f"{first['estimate']:.3f}")
    expect(rows.first.locator("td").nth(4)).to_have_text("2")
    expect(rows.first.locator("td").nth(5)).to_have_text(str(first["participants"]))
    assert 20 < first["participants"] <= 26  # of the demo's 20 and lab-two's 6

    # A forest plot per ticked contrast: studies, the pooled diamond, the prediction interval.
    forest = page.get_by_test_id("forest-warmth_norm-SNL-TDP")
    expect(forest).to_have_attribute("data-drawn", "true")
    assert forest.locator(".scatterlayer .trace").count() == 3
    for tick in ("Pooled (RE)", "Prediction interval", "demo (n=", "lab-two (n="):
        expect(forest.locator(".ytick", has_text=tick)).to_have_count(1)
    meta = next(
        r
        for r in document["meta"]
        if (r["measure"], r["a"], r["b"]) == ("warmth_norm", "SNL", "TDP")
    )
    expect(forest.locator("figcaption")).to_contain_text(f"τ² = {meta['tau2']:.4f}")
    page.get_by_test_id("forest-contrasts").get_by_test_id("contrast-SNL-HUMAN").check()
    expect(page.get_by_test_id("forest-warmth_norm-SNL-HUMAN")).to_have_attribute(
        "data-drawn", "true"
    )
    expect(page.get_by_test_id("forests").locator("figure.forest")).to_have_count(2)
    heterogeneity = page.get_by_test_id("heterogeneity").locator("tbody tr")
    expect(heterogeneity).to_have_count(
        len([r for r in document["meta"] if r["measure"] == "warmth_norm"])
    )

    # The replication report with its verdicts and the criteria they follow.
    replication = page.get_by_test_id("replication-lab-two")
    expect(replication).to_contain_text("lab-two replicates demo")
    report = api.get("/api/benchmarks/page-bench/replication").json()
    (pair,) = report["replications"]
    expect(replication.locator("tbody tr")).to_have_count(len(pair["effects"]))
    expect(page.get_by_test_id("replication").locator(".criteria")).to_contain_text(
        report["criteria"]["original_in_pi"]
    )

    # Predicted scores only under their label, apart from the measured ones.
    predicted = api.get("/api/benchmarks/page-bench/predictions")
    if predicted.status_code == 200 and predicted.json()["rows"]:
        expect(page.get_by_test_id("predicted-label")).to_have_text(predicted.json()["label"])
        expect(page.get_by_test_id("predictions-table")).to_be_visible()
    else:
        expect(page.get_by_test_id("no-predictions")).to_be_visible()
    assert page.get_by_test_id("leaderboard").locator("text=predicted").count() == 0
    expect(page.get_by_test_id("no-models")).to_be_visible()  # none fitted for this one

    # Filters: the downloads follow them; one study alone is not pooled, and the page says so.
    before = _updates(page)
    page.get_by_test_id("filter-study-lab-two").uncheck()
    _wait_loaded(page, before)
    expect(page.get_by_test_id("notes")).to_contain_text("at least 2 member studies")
    href = page.get_by_test_id("download-csv-emmeans").get_attribute("href")
    assert href == "/api/benchmarks/page-bench/comparison?studies=demo&format=csv&table=emmeans"
    assert api.get(href).headers["content-type"].startswith("text/csv")
    before = _updates(page)
    page.get_by_test_id("filter-study-lab-two").check()
    _wait_loaded(page, before)

    # Taking out the original while its replication is a member is refused, in words.
    page.get_by_test_id("remove-demo").click()
    expect(page.get_by_test_id("members-error")).to_contain_text(
        "Members ['lab-two'] are declared replications of 'demo'; remove them first."
    )

    assert no_horizontal_scroll(page), "the benchmark page scrolls sideways at 1366x768"
    page.screenshot(path=str(artifacts_dir / "page-benchmark-1366x768.png"), full_page=True)
    page.set_viewport_size({"width": 1920, "height": 1080})
    assert no_horizontal_scroll(page), "the benchmark page scrolls sideways at 1920x1080"

    # Live: a participant of a member study withdraws; the page fetches and shows one fewer.
    expect(page.get_by_test_id("live-indicator")).to_have_class("live-indicator on")
    before = _updates(page)
    withdrawn = api.post(
        "/api/studies/lab-two/participants/SYN-001/withdraw", json={"reason": "asked to"}
    )
    assert withdrawn.status_code == 200, withdrawn.text
    _wait_loaded(page, before)
    after = api.get("/api/benchmarks/page-bench/comparison?measures=warmth_norm").json()
    (board,) = after["leaderboard"]
    lab_two = next(m for m in after["members"] if m["study"] == "lab-two")
    assert lab_two["participants"] == 5
    for row, method in zip(rows.all(), board["methods"], strict=True):
        expect(row).to_contain_text(method["condition"])
        expect(row.locator("td").nth(5)).to_have_text(str(method["participants"]))
    assert page.errors == []
    context.close()


def test_a_viewer_reads_a_benchmark_but_is_offered_no_change(
    browser, server: LiveServer, api: Any
) -> None:  # type: ignore[no-untyped-def]
    create_users(api, {"bench-viewer": "viewer"}, PASSWORD)
    body = {"slug": "viewer-bench", "name": "Read only", "conditions": ["SNL", "TDP", "HH"]}
    assert api.post("/api/benchmarks", json=body).status_code == 201
    member = {"study": "demo", "condition_map": {"CADRL": None, "MB": None}}
    assert api.post("/api/benchmarks/viewer-bench/studies", json=member).status_code == 201

    context, page = new_page(browser)
    sign_in_as(page, server, "bench-viewer", PASSWORD)
    page.goto(f"{server.url}/benchmarks")
    expect(page.get_by_test_id("benchmark-list")).to_contain_text("Read only")
    expect(page.get_by_test_id("new-benchmark")).to_have_count(0)
    page.goto(f"{server.url}/benchmarks/viewer-bench")
    expect(page.get_by_test_id("members").locator("tr[data-member='demo']")).to_contain_text(
        "CADRL → left out"
    )
    expect(page.get_by_test_id("notes")).to_contain_text("at least 2 member studies")
    expect(page.get_by_test_id("add-study")).to_have_count(0)
    expect(page.get_by_test_id("remove-demo")).to_have_count(0)
    # The API refuses the viewer what the page does not offer (the CSRF token is the page's).
    statuses = page.evaluate(
        """async () => {
          const token = document.querySelector('meta[name="csrf-token"]').content;
          const headers = { "Content-Type": "application/json", "X-CSRF-Token": token };
          const post = await fetch("/api/benchmarks", { method: "POST", headers,
            body: JSON.stringify({ slug: "nope", name: "x", conditions: ["A", "B"] }) });
          const remove = await fetch("/api/benchmarks/viewer-bench/studies/demo",
            { method: "DELETE", headers });
          return [post.status, remove.status];
        }"""
    )
    assert statuses == [403, 403]
    assert page.errors == []
    context.close()


def test_the_demo_benchmark_shows_its_dependence_models_and_their_calibration(
    browser, server: LiveServer, api: Any, artifacts_dir
) -> None:  # type: ignore[no-untyped-def]
    """`hcbench setup`'s benchmark has a model per RoSAS factor: each is listed with the
    skill and the metrics that matter of its artefact, and one calibration plot draws each
    model's binned out-of-sample predictions beside the identity line."""
    from app.services.demo import BENCHMARK_SLUG

    create_users(api, {"models-viewer": "viewer"}, PASSWORD)
    models = api.get(f"/api/benchmarks/{BENCHMARK_SLUG}/dependence-models").json()
    newest = {}
    for row in models:  # newest first
        newest.setdefault((row["measure"], row["name"]), row)
    assert len(newest) == 3, models  # warmth, competence, discomfort
    context, page = new_page(browser)
    sign_in_as(page, server, "models-viewer", PASSWORD)
    page.goto(f"{server.url}/benchmarks/{BENCHMARK_SLUG}")
    _wait_loaded(page, 0)
    rows = page.get_by_test_id("models-table").locator("tbody tr")
    expect(rows).to_have_count(len(newest))
    for (measure, _name), row in newest.items():
        artefact = api.get(f"/api/dependence-models/{row['id']}").json()
        line = page.locator(f"tr[data-model='{measure}']")
        expect(line).to_contain_text(f"{row['name']} v{row['version']}")
        skill = artefact["skill"]["mixed"]["leave_one_study_out"]
        expect(line).to_contain_text(f"leave-one-study-out: R² {skill['r2']:.2f}")
        for coefficient in artefact["coefficients"]:
            if coefficient["matters"]:
                expect(line).to_contain_text(
                    f"{coefficient['metric']} {coefficient['estimate']:.3f}"
                )
        expect(page.get_by_test_id("calibration").locator("figcaption")).to_contain_text(
            f"slope {skill['calibration_slope']:.2f}"
        )
    figure = page.get_by_test_id("calibration")
    expect(figure).to_have_attribute("data-drawn", "true")
    assert figure.locator(".scatterlayer .trace").count() == len(newest)
    page.get_by_test_id("models-section").screenshot(
        path=str(artifacts_dir / "benchmark-models.png")
    )
    assert page.errors == []
    context.close()
