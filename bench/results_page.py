"""The live results page for 2,000 participants: server view and Chromium render, vs 20.

For each size (20 participants, the baseline, and 2,000) a migrated SQLite database gets a
carton-task study filled with :func:`analysis.synthetic.synthetic_study` written through the
models (:func:`app.services.frame_writer.write_synthetic_study`; not timed). Then:

* ``statistics s``: :func:`analysis.statistics.study_statistics` on the in-memory frames, the bare
  statistics with no database and no rendering (the in-run baseline of the server's work);
* ``compute s``: :func:`app.services.results.compute_results_view`, what the first view
  after a change costs the server: load the frames from the database, the statistics, the
  HTML tables and the plotly figure JSON;
* ``load stored s`` / ``load raw s`` (CPU seconds, the two run alternately, median of 5):
  :func:`app.services.frame_loader.load_study_frames` as
  the statistics call it (the trial figures each robot summary stored when it was written) and
  as the full recomputation does (decoding every summary's people and speed samples): the
  part of ``compute s`` the stored figures take out, measured in the same run;
* ``cached s``: :func:`app.services.results.results_view` while the data are unchanged (the
  data-version fingerprint and a cache hit), what every other view costs;
* ``first view s`` / ``first view CPU s`` (issue 17, median of 3): with the previous view
  cached, an answer is corrected through the service (what a new answer changes: the
  questionnaires only) and the live page's view is asked for at once
  (:func:`app.services.results.results_view` with ``allow_stale``): wall time and the calling
  thread's CPU (``time.thread_time``) until it answers (the JSON body rendered, as the route
  does) with the descriptive part of the new data (counts, sample, Table II, Fig. 3, the
  metric means; the stored factor scores and the kept trial side) over the previous
  inference marked updating; the background computation starts after it and is waited out
  before the next change;
* ``full CPU s`` (median of 3): :func:`app.services.results.compute_results_view` after such
  a change, the process's CPU (the whole view, as the background refresh computes it);
* ``page s``: in Debian's Chromium (when installed), a real ``hcbench serve`` process, from
  navigation start until the page has drawn every table and chart: ``first`` is the first
  load after the server started and went idle, in a new browser (the cold load: plotly.js
  fetched and compiled, the view as the server has it after its start-up, which computes the
  results of the studies changed last: ``HCBENCH_WARM_RESULTS_VIEWS``, default 4),
  ``first unwarmed`` the same with that turned off (the view computed for this request),
  ``again`` the median of 3 more;
* ``live s``: with the page open, a participant is withdrawn through the API (in the page, as
  the experimenter would); the time until the page has redrawn itself from the event stream
  with the new numbers (event, debounce, the server computing the new view in the
  background while the page shows the previous one marked "updating", drawing).

Target (issue 7): the results page with 2,000 participants renders in under 2 s. Issue 17: the
first view after a new answer <= 0.5 s at 2,000 participants.
"""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from fastapi.responses import JSONResponse
from sqlmodel import Session, select

from analysis.statistics import study_statistics
from analysis.synthetic import synthetic_study
from app.db import make_engine, upgrade_database
from app.errors import Conflict
from app.heap import freeze_startup_heap, tune_collector
from app.models import Answer, Response, Role
from app.models.questionnaire import CorrectionCreate
from app.models.study import StudyCreate
from app.models.user import UserCreate
from app.services import results
from app.services.frame_loader import load_study_frames
from app.services.frame_writer import write_synthetic_study
from app.services.questionnaires import correct_answer
from app.services.results import ResultFilters, compute_results_view, results_view
from app.services.statistics import STATISTICS_CACHE
from app.services.studies import create_study, get_study
from app.services.users import create_user
from bench._process import wait_until_idle
from tests.support.server import running_server, server_env

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]
TARGET_PAGE_S = 2.0
#: Issue 17: the first load after the server started, at 20 participants.
TARGET_COLD_PAGE_S = 1.0
#: Issue 17: the first view after a new answer, at 2,000 participants.
TARGET_FIRST_VIEW_S = 0.5
SLUG = "bench"
PASSWORD = "bench-password-0123456789"
DRAWN = (
    "() => { const r = document.getElementById('results');"
    " return Number(r.dataset.updates) >= 1"
    " && document.querySelectorAll('[data-figure] .main-svg').length >= 4; }"
)


def run(quick: bool = False) -> dict[str, Any]:
    sizes = (20, 200) if quick else (20, 2_000)
    return {"sizes": [_one_size(n) for n in sizes], "target_page_s": TARGET_PAGE_S}


def _one_size(n: int) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="hcbench-bench-results-") as tmp:
        data_dir = Path(tmp)
        url = f"sqlite:///{data_dir / 'hcbench.sqlite3'}"
        upgrade_database(url)
        study = synthetic_study(n, seed=7)
        engine = make_engine(url)
        with Session(engine) as session:
            record = create_study(
                session, study_create=StudyCreate(slug=SLUG, template="carton-task"), actor=None
            )
            write_synthetic_study(session, study=record, generated=study)
        # What `hcbench serve` does once started, so that this process's collector works as
        # the server's does (app/heap.py).
        tune_collector()
        freeze_startup_heap()
        bare = _median_s(
            lambda: study_statistics(
                study.answers,
                study.responses,
                study.trials,
                study.participants,
                instrument_factors=study.instrument_factors,
            )
        )
        with Session(engine) as session:
            record = get_study(session, SLUG)
            compute = _median_s(lambda: _computed_afresh(session, record))
            # The loader alone, as the statistics read it (the figures each summary stored)
            # and as the full recomputation does (every summary's people and speed samples).
            load_stored, load_raw = _interleaved_cpu_s(
                lambda: load_study_frames(session, record, robot_lists=False),
                lambda: load_study_frames(session, record, robot_lists=True),
            )
            results_view(session, record, ResultFilters())  # fill the cache
            cached = _median_s(lambda: results_view(session, record, ResultFilters()))
            first_wall, first_cpu, full_cpu = _first_view_after_a_change(session, record)
            load_average = os.getloadavg()[0]
        engine.dispose()
        if Path(CHROMIUM).exists():
            _create_bench_user(data_dir, url)
        # Unwarmed first: the warmed server's live update withdraws a participant.
        unwarmed, _, _ = _page_s(data_dir, url, None, warm_views=0)
        first, again, live = _page_s(
            data_dir, url, str(study.participants["participant"].iloc[0]), warm_views=4
        )
    return {
        "participants": n,
        "answers": len(study.answers),
        "trials": len(study.trials),
        "statistics_s": bare,
        "compute_s": compute,
        "load_stored_s": load_stored,
        "load_raw_s": load_raw,
        "cached_s": cached,
        "first_view_s": first_wall,
        "first_view_cpu_s": first_cpu,
        "full_cpu_s": full_cpu,
        "page_first_s": first,
        "page_first_unwarmed_s": unwarmed,
        "page_s": again,
        "live_s": live,
        # The machine is shared: the 1-minute load average as the timings were taken.
        "load_average": round(load_average, 2),
    }


def _first_view_after_a_change(
    session: Session, study: Any, runs: int = 3
) -> tuple[float, float, float]:
    """Median wall s and calling-thread CPU s of the live page's first view after an answer
    is corrected, and median process CPU s of the whole view after such a change."""
    actor = create_user(
        session,
        user_create=UserCreate(
            username="bench-corrector", role=Role.experimenter, password=PASSWORD
        ),
    )
    results_view(session, study, ResultFilters(), allow_stale=True)  # the previous view
    responses = session.exec(
        select(Response).where(Response.study_id == study.id).order_by(Response.id).limit(runs)
    ).all()
    walls, cpus, fulls = [], [], []
    for response in responses:
        answer = session.exec(select(Answer).where(Answer.response_id == response.id)).first()
        assert answer is not None
        try:
            correct_answer(
                session,
                study=study,
                response=response,
                correction=CorrectionCreate(item=answer.item, value=1, reason="benchmark"),
                actor=actor,
            )
        except Conflict:  # it is 1 already
            correct_answer(
                session,
                study=study,
                response=response,
                correction=CorrectionCreate(item=answer.item, value=2, reason="benchmark"),
                actor=actor,
            )
        started, cpu = time.perf_counter(), time.thread_time()
        view = results_view(session, study, ResultFilters(), allow_stale=True)
        JSONResponse(view)  # its body, as GET /api/studies/{slug}/results renders it
        cpus.append(time.thread_time() - cpu)
        walls.append(time.perf_counter() - started)
        assert view["stale"] and "tables.table-2" not in view["updating"], view["updating"]
        # The background refresh, waited out so that it does not share the next measurement.
        while results_view(session, study, ResultFilters(), allow_stale=True)["stale"]:
            time.sleep(0.1)
        results.RESULTS_CACHE.clear()  # the trial side stays: only a questionnaire changed
        started = time.process_time()
        _computed_afresh(session, study)
        fulls.append(time.process_time() - started)
        results_view(session, study, ResultFilters(), allow_stale=True)  # the previous view
    return (
        round(statistics.median(walls), 3),
        round(statistics.median(cpus), 3),
        round(statistics.median(fulls), 3),
    )


def _computed_afresh(session: Session, study: Any) -> dict[str, Any]:
    """The whole view computed, its statistics too (not those kept for the same data)."""
    STATISTICS_CACHE.clear()
    return compute_results_view(session, study, ResultFilters())


def _median_s(call: Any, runs: int = 3) -> float:
    times = []
    for _ in range(runs):
        started = time.perf_counter()
        call()
        times.append(time.perf_counter() - started)
    return round(statistics.median(times), 3)


def _interleaved_cpu_s(first: Any, second: Any, runs: int = 5) -> tuple[float, float]:
    """Median CPU seconds of each of two calls, run alternately: on a shared machine the
    wall time of back-to-back medians swung both ways by more than the difference."""
    times: tuple[list[float], list[float]] = ([], [])
    for _ in range(runs):
        for call, spent in ((first, times[0]), (second, times[1])):
            started = time.process_time()
            call()
            spent.append(time.process_time() - started)
    return round(statistics.median(times[0]), 3), round(statistics.median(times[1]), 3)


def _create_bench_user(data_dir: Path, url: str) -> None:
    subprocess.run(
        [sys.executable, "-m", "app.cli", "create-user", "bench", "--role", "experimenter",
         "--password-stdin"],
        input=PASSWORD, env=server_env(data_dir, url), check=True, capture_output=True,
        text=True,
    )  # fmt: skip


def _page_s(
    data_dir: Path, url: str, withdrawn: str | None, *, warm_views: int
) -> tuple[float | None, float | None, float | None]:
    """The cold load, the median of 3 more, and (when ``withdrawn`` names a participant) the
    live update after withdrawing them."""
    if not Path(CHROMIUM).exists():
        return None, None, None
    from playwright.sync_api import sync_playwright

    env = server_env(data_dir, url, HCBENCH_WARM_RESULTS_VIEWS=str(warm_views))
    with running_server(env, data_dir) as server, sync_playwright() as playwright:
        # A cold load: a new browser (empty cache) and a server done starting (its warm-up
        # thread imports the statistics stack and, unless turned off, computes the view).
        wait_until_idle(server.process.pid)
        browser = playwright.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        page = browser.new_context(viewport={"width": 1920, "height": 1080}).new_page()
        page.goto(f"{server.base_url}/login")
        page.get_by_label("Username").fill("bench")
        page.get_by_label("Password").fill(PASSWORD)
        page.get_by_role("button", name="Sign in").click()
        page.wait_for_url(f"{server.base_url}/")
        times = []
        for _ in range(4):
            started = time.perf_counter()
            page.goto(f"{server.base_url}/studies/{SLUG}/results")
            page.wait_for_function(DRAWN, timeout=120_000)
            times.append(time.perf_counter() - started)
        if withdrawn is None:
            browser.close()
            return round(times[0], 3), round(statistics.median(times[1:]), 3), None
        page.wait_for_selector("#live-indicator.on")
        updates = int(page.get_by_test_id("results").get_attribute("data-updates"))
        started = time.perf_counter()
        page.evaluate(
            "code => hcbench.api('POST', `/api/studies/bench/participants/${code}/withdraw`,"
            " {reason: 'benchmark: a live update'})",
            withdrawn,
        )
        page.wait_for_function(
            "n => { const d = document.getElementById('results').dataset;"
            " return Number(d.updates) > n && d.stale === 'false'; }",
            arg=updates,
            timeout=120_000,
        )
        live = time.perf_counter() - started
        browser.close()
    return round(times[0], 3), round(statistics.median(times[1:]), 3), round(live, 3)


def report(result: dict[str, Any]) -> list[str]:
    lines = [
        "| participants | answers | trials | statistics s | compute s | load stored CPU s "
        "| load raw CPU s | cached s | first view s | first view CPU s | full CPU s "
        "| page first s | page first unwarmed s | page s (Chromium) | live s | load avg |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for row in result["sizes"]:
        first, unwarmed, again, live = (
            ("not run (no Chromium)",) * 4
            if row["page_s"] is None
            else (
                f"{row['page_first_s']:.3f}",
                f"{row['page_first_unwarmed_s']:.3f}",
                f"{row['page_s']:.3f}",
                f"{row['live_s']:.3f}",
            )
        )
        lines.append(
            f"| {row['participants']:,} | {row['answers']:,} | {row['trials']:,} "
            f"| {row['statistics_s']:.3f} | {row['compute_s']:.3f} "
            f"| {row['load_stored_s']:.3f} | {row['load_raw_s']:.3f} | {row['cached_s']:.4f} "
            f"| {row['first_view_s']:.3f} | {row['first_view_cpu_s']:.3f} "
            f"| {row['full_cpu_s']:.3f} "
            f"| {first} | {unwarmed} | {again} | {live} | {row['load_average']:.1f} |"
        )
    small, large = result["sizes"][0], result["sizes"][-1]
    lines.append(
        f"\ncompute / bare statistics at {large['participants']:,}: "
        f"{large['compute_s'] / large['statistics_s']:.2f}x; "
        f"compute {large['participants']:,} / {small['participants']:,}: "
        f"{large['compute_s'] / small['compute_s']:.1f}x"
    )
    lines.append(
        f"loader CPU, stored trial figures / raw rows at {large['participants']:,}: "
        f"{large['load_stored_s'] / large['load_raw_s']:.2f}x "
        f"({large['load_raw_s'] - large['load_stored_s']:.3f} s of CPU saved per view)"
    )
    verdict = "meets" if large["first_view_s"] <= TARGET_FIRST_VIEW_S else "MISSES"
    lines.append(
        f"first view after a new answer at {large['participants']:,}: "
        f"{large['first_view_s']:.3f} s ({large['first_view_cpu_s']:.3f} s CPU; {verdict} the "
        f"<= {TARGET_FIRST_VIEW_S} s target of issue 17); the whole view "
        f"{large['full_cpu_s']:.3f} s CPU, computed after it in the background"
    )
    if small["page_first_s"] is not None:
        verdict = "meets" if small["page_first_s"] <= TARGET_COLD_PAGE_S else "MISSES"
        lines.append(
            f"cold page at {small['participants']} participants: {small['page_first_s']:.2f} s "
            f"({verdict} the <= {TARGET_COLD_PAGE_S:.0f} s target of issue 17); "
            f"{small['page_first_unwarmed_s']:.2f} s with the view computed for that request "
            f"(HCBENCH_WARM_RESULTS_VIEWS=0)"
        )
    if large["page_s"] is not None:
        verdict = "meets" if large["page_s"] < result["target_page_s"] else "MISSES"
        lines.append(
            f"page with {large['participants']:,} participants: {large['page_s']:.2f} s "
            f"({verdict} the < {result['target_page_s']:.0f} s target); "
            f"{large['page_s'] / small['page_s']:.1f}x the {small['participants']}-participant page"
        )
    return lines
