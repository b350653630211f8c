"""The benchmark page's data after a change: the pooled comparison of 50 studies x 20 participants.

Issue 18's target: the benchmark page's first view after a change <= 2 s at that size. The page
draws everything from ``GET /api/benchmarks/{slug}/comparison`` (the replication report and the
predictions are separate, smaller requests): :func:`app.services.benchmarks.benchmark_comparison`,
which keeps each member's cells per version of that member's data and the whole document per
versions of all of them. After a change to one member the view reads that member again and
fits the pooled models and meta-analyses again.

A SQLite file migrated to head holds 50 carton-task studies of 20 synthetic participants each
(:func:`analysis.synthetic.synthetic_study`, seeds 1-50) in one benchmark. Measured: the cold
view (nothing kept: every member read), then per run an answer corrected in one member and
the view after it (the first view after a change), the same view again (nothing changed) and,
as the baseline in the same run, the analysis alone on the cells it read
(:func:`app.services.benchmarks.comparison_of_cells`): the ratio is what reading the
database adds. A view is what the route does: the document, then its JSON body (the
route's ``JSONResponse``). Wall and CPU seconds of this process, median of the runs.
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from sqlmodel import Session

TARGET_FIRST_VIEW_S = 2.0


def _timed(call: Any) -> tuple[Any, float, float]:
    wall, cpu = time.perf_counter(), time.process_time()
    result = call()
    return result, time.perf_counter() - wall, time.process_time() - cpu


def _view(benchmarks: Any, db: Session, benchmark: Any) -> tuple[dict[str, Any], Any]:
    """What ``GET /api/benchmarks/{slug}/comparison`` does: the document, then its JSON body."""
    from fastapi.responses import JSONResponse

    document, cells = benchmarks.benchmark_comparison(db, benchmark)
    JSONResponse(document)  # renders the body, as the route returns it
    return document, cells


def _correct_one_answer(db: Session, study: Any, actor: Any, index: int) -> None:
    """Correct the first item of one of ``study``'s responses to another value."""
    from sqlmodel import select

    from app.models import Answer, Response
    from app.models.questionnaire import CorrectionCreate
    from app.services.questionnaires import correct_answer

    responses = db.exec(select(Response).where(Response.study_id == study.id)).all()
    response = responses[index % len(responses)]
    answer = db.exec(
        select(Answer).where(Answer.response_id == response.id).order_by(Answer.id)
    ).first()
    assert answer is not None
    correction = CorrectionCreate(
        item=answer.item, value=1 if answer.value != 1 else 9, reason="bench: a change"
    )
    correct_answer(db, study=study, response=response, correction=correction, actor=actor)
    db.commit()


def run(quick: bool) -> dict[str, Any]:
    from analysis.synthetic import synthetic_study
    from app.db import make_engine, upgrade_database
    from app.models import Role
    from app.models.benchmark import BenchmarkCreate, BenchmarkStudyAdd
    from app.models.study import StudyCreate
    from app.models.user import UserCreate
    from app.services import benchmarks
    from app.services.frame_writer import write_synthetic_study
    from app.services.studies import DEFAULT_TEMPLATE, create_study, get_study
    from app.services.users import create_user

    n_studies, n_participants, repeats = (2, 4, 1) if quick else (50, 20, 3)
    with tempfile.TemporaryDirectory(prefix="hcbench-bench-benchmark-") as folder:
        url = f"sqlite:///{Path(folder) / 'bench.sqlite3'}"
        upgrade_database(url)
        engine = make_engine(url)
        try:
            with Session(engine) as db:
                started = time.perf_counter()
                benchmark = benchmarks.create_benchmark(
                    db,
                    benchmark_create=BenchmarkCreate(
                        slug="bench", name="Bench", conditions=["SNL", "TDP", "CADRL", "MB", "HH"]
                    ),
                    actor=None,
                )
                for i in range(n_studies):
                    study = create_study(
                        db,
                        study_create=StudyCreate(slug=f"lab-{i:02d}", template=DEFAULT_TEMPLATE),
                        actor=None,
                    )
                    write_synthetic_study(
                        db, study=study, generated=synthetic_study(n_participants, seed=i + 1)
                    )
                    db.commit()
                    benchmarks.add_study(
                        db,
                        benchmark=benchmark,
                        member_add=BenchmarkStudyAdd(study=study.slug),
                        actor=None,
                    )
                setup_s = time.perf_counter() - started
                actor = create_user(
                    db,
                    user_create=UserCreate(
                        username="bench", role=Role.experimenter, password="bench password 1"
                    ),
                )
                members = [get_study(db, f"lab-{i:02d}") for i in range(n_studies)]
                benchmarks.MEMBER_CELLS_CACHE.clear()
                benchmarks.COMPARISON_CACHE.clear()
                (document, cells), cold_wall, cold_cpu = _timed(
                    lambda: _view(benchmarks, db, benchmark)
                )
                first, repeat, baseline = [], [], []
                for index in range(repeats):
                    # A change to one member (an answer corrected, as the live page sees one),
                    # then the view: that member is read again, the models fitted again.
                    _correct_one_answer(db, members[index % n_studies], actor, index)
                    (document, cells), wall, cpu = _timed(lambda: _view(benchmarks, db, benchmark))
                    first.append((wall, cpu))
                    _, wall, cpu = _timed(lambda: _view(benchmarks, db, benchmark))
                    repeat.append((wall, cpu))
                    _, wall, cpu = _timed(
                        lambda c=cells, m=document["measures"]: benchmarks.comparison_of_cells(
                            c, conditions=benchmark.conditions, measures=m
                        )
                    )
                    baseline.append((wall, cpu))
        finally:
            engine.dispose()
    return {
        "studies": n_studies,
        "participants_per_study": n_participants,
        "cells": int(len(cells)),
        "measures": len(document["measures"]),
        "setup_s": round(setup_s, 1),
        "cold_wall_s": cold_wall,
        "cold_cpu_s": cold_cpu,
        "repeat_wall_s": statistics.median(w for w, _ in repeat),
        "repeat_cpu_s": statistics.median(c for _, c in repeat),
        "first_view_wall_s": statistics.median(w for w, _ in first),
        "first_view_cpu_s": statistics.median(c for _, c in first),
        "analysis_wall_s": statistics.median(w for w, _ in baseline),
        "analysis_cpu_s": statistics.median(c for _, c in baseline),
        "target_s": TARGET_FIRST_VIEW_S,
    }


def report(result: dict[str, Any]) -> list[str]:
    ratio = result["first_view_wall_s"] / max(result["analysis_wall_s"], 1e-9)
    verdict = "met" if result["first_view_wall_s"] <= result["target_s"] else "missed"
    return [
        f"benchmark of {result['studies']} studies x {result['participants_per_study']}"
        f" participants ({result['cells']} cells, {result['measures']} measures;"
        f" set up in {result['setup_s']} s)",
        "| | wall s | CPU s |",
        "|---|---:|---:|",
        f"| first view after a change (GET .../comparison) | {result['first_view_wall_s']:.2f}"
        f" | {result['first_view_cpu_s']:.2f} |",
        f"| cold: nothing kept (every member read) | {result['cold_wall_s']:.2f}"
        f" | {result['cold_cpu_s']:.2f} |",
        f"| the same view again, nothing changed | {result['repeat_wall_s']:.3f}"
        f" | {result['repeat_cpu_s']:.3f} |",
        f"| baseline: the analysis alone on the same cells | {result['analysis_wall_s']:.2f}"
        f" | {result['analysis_cpu_s']:.2f} |",
        f"ratio first view / analysis alone: {ratio:.2f}x;"
        f" target first view <= {result['target_s']} s: {verdict}",
    ]
