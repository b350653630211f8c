"""The benchmark page's data after a change: the pooled comparison of 50 studies x 20 participants.

Issue 18's target: the benchmark page's first view after a change <= 2 s at that size. The page
draws everything from ``GET /api/benchmarks/{slug}/comparison`` (the replication report and the
predictions are separate, smaller requests); nothing is cached, so the first view after a
change costs what one comparison costs: :func:`app.services.benchmarks.benchmark_comparison`,
which reads every member's cells from the database (the study statistics' loader and filters)
and fits the pooled models and meta-analyses.

A SQLite file migrated to head holds 50 carton-task studies of 20 synthetic participants each
(:func:`analysis.synthetic.synthetic_study`, seeds 1-50) in one benchmark. Measured: the
comparison (every request computes it afresh, so each is a first view after a change), and,
as the baseline in the same run, the analysis alone on the cells it read
(:func:`app.services.benchmarks.comparison_of_cells`): the ratio is what reading the
database adds. Wall and CPU seconds of this process, median of the runs.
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


def run(quick: bool) -> dict[str, Any]:
    from analysis.synthetic import synthetic_study
    from app.db import make_engine, upgrade_database
    from app.models.benchmark import BenchmarkCreate, BenchmarkStudyAdd
    from app.models.study import StudyCreate
    from app.services import benchmarks
    from app.services.frame_writer import write_synthetic_study
    from app.services.studies import DEFAULT_TEMPLATE, create_study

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
                first, baseline = [], []
                for _ in range(repeats):
                    (document, cells), wall, cpu = _timed(
                        lambda: benchmarks.benchmark_comparison(db, benchmark)
                    )
                    first.append((wall, cpu))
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
        f"| baseline: the analysis alone on the same cells | {result['analysis_wall_s']:.2f}"
        f" | {result['analysis_cpu_s']:.2f} |",
        f"ratio first view / analysis alone: {ratio:.2f}x;"
        f" target first view <= {result['target_s']} s: {verdict}",
    ]
