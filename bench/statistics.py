"""Full study statistics for 20, 2,000 and 20,000 synthetic participants, against pingouin.

For each size: generate a synthetic study (:func:`analysis.synthetic.synthetic_study`, not
timed against the target), time :func:`analysis.statistics.study_statistics` (median of several
runs for the small sizes), measure its peak memory in separate runs (tracemalloc: what the
call allocates; VmHWM after a reset: the process's peak RSS, frames included), then time
pingouin's own calls on the same frames as the baseline: ``anova``, ``rm_anova``,
``friedman``, ``pairwise_tests`` and ``cronbach_alpha`` for every measure, ``rm_corr`` for
every metric x factor pair. Targets (issue 6): 20 participants <= 0.5 s, 20,000 participants
<= 10 s.

Two baseline calls cannot run at every size and are reported as such rather than left out:

* ``pingouin.rm_corr`` fits an OLS with one dummy column per participant. At 2,000
  participants one pair (16,000 trials x 2,000 columns) is timed and multiplied by the 18
  pairs; at 20,000 the design matrix alone would take 25.6 GB, so it is not run.
* ``pingouin.pairwise_tests(parametric=False)`` computes a common-language effect size from an
  n x n matrix; it is timed up to 2,000 participants only.

The 20,000-participant study is generated with one speed sample per second near people
instead of ten (``speed_sample_rate_hz=1``): R_dec is the same by construction, generation is
quicker and lighter, and the statistics read the metrics, not the samples.
"""

from __future__ import annotations

import gc
import statistics
import time
import tracemalloc
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pandas as pd
import pingouin as pg

from analysis.rcm import METRICS
from analysis.statistics import study_statistics
from analysis.synthetic import synthetic_study

FACTORS = ("warmth", "competence", "discomfort")
NORM = tuple(f"{f}_norm" for f in FACTORS)
TARGETS_S = {20: 0.5, 20_000: 10.0}
# Above this many participants one rm_corr pair stands for all (dense n x S design matrix).
RM_CORR_ALL_PAIRS_UP_TO = 200
RM_CORR_ONE_PAIR_UP_TO = 2_000
WILCOXON_UP_TO = 2_000


def run(quick: bool) -> dict[str, Any]:
    sizes = (20, 200) if quick else (20, 2_000, 20_000)
    _warm_up_pingouin()
    return {"sizes": [_one_size(n) for n in sizes]}


def report(result: dict[str, Any]) -> list[str]:
    lines = [
        "| participants | answers | trials | generate s | statistics s | peak traced MB "
        "| peak RSS MB | pingouin s | ours / pingouin | target |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|",
    ]
    for size in result["sizes"]:
        base = size["baseline"]
        target = size["target_s"]
        verdict = (
            "--"
            if target is None
            else f"<= {target:g} s: {'met' if size['statistics_s'] <= target else 'MISSED'}"
        )
        lines.append(
            f"| {size['participants']:,} | {size['answer_rows']:,} | {size['trial_rows']:,} "
            f"| {size['generate_s']:.1f} | {size['statistics_s']:.3f} "
            f"| {size['peak_traced_mb']:.0f} | {_maybe(size['peak_rss_mb'], '.0f')} "
            f"| {base['total_s']:.2f}{_marks(base)} "
            f"| {size['statistics_s'] / base['total_s']:.3g} | {verdict} |"
        )
    lines.append("")
    lines.append(
        "pingouin s: the baseline calls on the same frames; * includes an estimate, "
        "+ some calls could not run (see below), so the figure is a lower bound."
    )
    lines.append("")
    lines.append("pingouin baseline per call family (s):")
    for size in result["sizes"]:
        parts = ", ".join(f"{k} {_maybe(v, '.2f')}" for k, v in size["baseline"]["calls_s"].items())
        lines.append(f"- {size['participants']:,}: {parts}")
        lines.extend(f"  - {note}" for note in size["baseline"]["notes"])
    return lines


def _one_size(n: int) -> dict[str, Any]:
    rate = 1.0 if n >= 20_000 else 10.0
    started = time.perf_counter()
    study = synthetic_study(n, seed=1, speed_sample_rate_hz=rate)
    generate_s = time.perf_counter() - started

    def compute() -> dict[str, Any]:
        return study_statistics(
            study.answers,
            study.responses,
            study.trials,
            study.participants,
            instrument_factors=study.instrument_factors,
        )

    compute()  # warm caches and lazy imports once, as a running server would have
    repeats = 7 if n <= 200 else 3 if n <= 2_000 else 1
    times = []
    for _ in range(repeats):
        gc.collect()
        started = time.perf_counter()
        compute()
        times.append(time.perf_counter() - started)

    gc.collect()
    resident_before = _resident_mb()
    peak_rss = None
    if _reset_peak_rss():
        compute()
        peak_rss = _peak_rss_mb()
    tracemalloc.start()
    compute()
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()

    return {
        "participants": n,
        "answer_rows": len(study.answers),
        "trial_rows": len(study.trials),
        "speed_sample_rate_hz": rate,
        "generate_s": round(generate_s, 2),
        "statistics_s": round(statistics.median(times), 4),
        "statistics_runs_s": [round(t, 4) for t in times],
        "peak_traced_mb": round(peak / 2**20, 1),
        "resident_before_mb": None if resident_before is None else round(resident_before, 1),
        "peak_rss_mb": None if peak_rss is None else round(peak_rss, 1),
        "baseline": _pingouin_baseline(study, n),
        "target_s": TARGETS_S.get(n),
    }


def _pingouin_baseline(study: Any, n: int) -> dict[str, Any]:
    """pingouin's own calls for the same tables, on the same frames, with their data prep."""
    calls: dict[str, float | None] = {}
    notes: list[str] = []
    estimated = False
    scores = study.responses
    completed = study.trials[study.trials["status"] == "completed"]
    robot = completed[completed["condition_kind"] == "robot"]

    def timed(name: str, work: Callable[[], object]) -> None:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            gc.collect()
            started = time.perf_counter()
            work()
            calls[name] = time.perf_counter() - started

    def robot_means() -> pd.DataFrame:
        return robot.groupby(["participant", "condition"])[list(METRICS)].mean().reset_index()

    def per_measure(test: Callable[..., object], **kwargs: Any) -> Callable[[], None]:
        def work() -> None:
            for dv in NORM:
                test(data=scores, dv=dv, **kwargs)
            means = robot_means()
            for dv in METRICS:
                test(data=means, dv=dv, **kwargs)

        return work

    def anova() -> None:
        for dv in FACTORS:
            pg.anova(data=scores, dv=dv, between="condition", detailed=True)
        means = robot_means()
        for dv in METRICS:
            pg.anova(data=means, dv=dv, between="condition", detailed=True)

    within = {"within": "condition", "subject": "participant"}
    timed("anova", anova)
    timed(
        "rm_anova",
        per_measure(pg.rm_anova, correction=True, detailed=True, effsize="np2", **within),
    )
    timed("friedman", per_measure(pg.friedman, **within))
    timed(
        "pairwise_tests t",
        per_measure(pg.pairwise_tests, padjust="holm", effsize="hedges", **within),
    )
    if n <= WILCOXON_UP_TO:
        timed(
            "pairwise_tests wilcoxon",
            per_measure(pg.pairwise_tests, parametric=False, padjust="holm", **within),
        )
    else:
        calls["pairwise_tests wilcoxon"] = None
        notes.append(
            "pairwise_tests(parametric=False) not run: its n x n common-language effect size "
            "took 73 s for one measure at 20,000 participants"
        )

    def cronbach() -> None:
        for factor in FACTORS:
            rows = study.answers[study.answers["factor"] == factor]
            pg.cronbach_alpha(data=rows.pivot(index="response_id", columns="item", values="value"))
            for _, group in rows.groupby("condition"):
                wide = group.pivot(index="response_id", columns="item", values="value")
                pg.cronbach_alpha(data=wide)

    timed("cronbach_alpha", cronbach)

    pairs = [(x, y) for x in METRICS for y in NORM]
    if n <= RM_CORR_ALL_PAIRS_UP_TO:
        timed(
            "rm_corr",
            lambda: [pg.rm_corr(data=robot, x=x, y=y, subject="participant") for x, y in pairs],
        )
    elif n <= RM_CORR_ONE_PAIR_UP_TO:
        x, y = pairs[0]
        timed("rm_corr", lambda: pg.rm_corr(data=robot, x=x, y=y, subject="participant"))
        calls["rm_corr"] = calls["rm_corr"] * len(pairs)
        estimated = True
        notes.append(f"rm_corr: one pair timed and multiplied by {len(pairs)} (estimate)")
    else:
        calls["rm_corr"] = None
        gigabytes = len(robot) * robot["participant"].nunique() * 8 / 1e9
        notes.append(
            f"rm_corr not run: its design matrix would take {gigabytes:.1f} GB "
            f"({len(robot):,} trials x {robot['participant'].nunique():,} participant columns)"
        )
    measured = [v for v in calls.values() if v is not None]
    return {
        "calls_s": {k: None if v is None else round(v, 3) for k, v in calls.items()},
        "total_s": round(sum(measured), 3),
        "estimated": estimated,
        "complete": all(v is not None for v in calls.values()),
        "notes": notes,
    }


def _marks(baseline: dict[str, Any]) -> str:
    return ("*" if baseline["estimated"] else "") + ("" if baseline["complete"] else "+")


def _maybe(value: float | None, spec: str) -> str:
    return "n/a" if value is None else format(value, spec)


_STATUS = Path("/proc/self/status")
_CLEAR_REFS = Path("/proc/self/clear_refs")


def _peak_rss_mb() -> float | None:
    """The process's peak resident set size since the last reset (VmHWM), MiB; None off Linux."""
    return _status_mb("VmHWM:")


def _resident_mb() -> float | None:
    """The process's resident set size now (VmRSS), MiB; None off Linux."""
    return _status_mb("VmRSS:")


def _status_mb(field: str) -> float | None:
    try:
        for line in _STATUS.read_text().splitlines():
            if line.startswith(field):
                return int(line.split()[1]) / 1024
    except OSError:
        return None
    return None


def _reset_peak_rss() -> bool:
    """Reset VmHWM to the current RSS (Linux: write 5 to clear_refs); False if impossible."""
    try:
        _CLEAR_REFS.write_text("5")
    except OSError:
        return False
    return True


def _warm_up_pingouin() -> None:
    """Call pingouin once before timing it: statsmodels is imported on the first rm_corr."""
    study = synthetic_study(4, seed=0, n_aborted_trials=0, n_fast_responses=0)
    robot = study.trials[study.trials["condition_kind"] == "robot"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        pg.rm_corr(data=robot, x="R_haza", y="warmth_norm", subject="participant")
        pg.rm_anova(
            data=study.responses, dv="warmth_norm", within="condition", subject="participant"
        )
        pg.pairwise_tests(
            data=study.responses, dv="warmth_norm", within="condition", subject="participant"
        )
