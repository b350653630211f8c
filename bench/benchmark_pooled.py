"""Pooled analysis of 50 studies x 20 participants against statsmodels, and 10,000 predictions.

Issue 18's targets: the pooled comparison of methods across studies <= 5 s, predictions of a
dependence function for 10,000 simulated runs <= 1 s.

**Pooled analysis.** Synthetic cells of 50 labs x 20 participants x the four robot methods of
Table II (:func:`analysis.synthetic_multilab.synthetic_multilab`, seed 1; every RoSAS factor
and the six robot metrics, 9 measures, 4,000 cells). Ours: for all measures
:func:`analysis.pooled.pooled_mixed_model_table` (per measure a REML fit of ``y ~ condition +
(1 | study/participant)`` and the ML fits of it and of the model without the condition) plus
:func:`analysis.meta.meta_table` (REML random-effects meta-analysis of the 6 contrasts per
measure), median of several runs. Baseline: statsmodels' ``MixedLM`` called directly on the
same frame, as an analyst would write the nested model, ``smf.mixedlm(formula, cells,
groups="study", re_formula="1", vc_formula={"participant": "0 + C(participant)"})``, the same
three fits per measure with statsmodels' default optimisers (no meta-analysis: statsmodels has
no REML random-effects pooling, so ours is timed with a handicap). The ratio is ours (pooled +
meta) / statsmodels. Agreement: the likelihood-ratio chi-squared and the REML estimated
marginal means of both; a statsmodels fit that raises or ends unconverged is a failure and
left out of the comparison. Seconds are wall-clock and CPU (``time.process_time``) of this
process: on a shared machine the CPU figure is the one to compare.

**Predictions.** :func:`analysis.dependence.fit_dependence` of warmth on the six metrics, fitted
on synthetic data with a known dependence (4 labs x 6 participants; fit time shown, not a
target: its cross-validation refits once per participant and per lab), then
:meth:`~analysis.dependence.DependenceModel.predict` for 10,000 simulated runs' metrics, with
both kinds of 95% prediction interval (median of several runs).
"""

from __future__ import annotations

import statistics
import time
import warnings
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import pandas as pd
import statsmodels.formula.api as smf

from analysis.dependence import fit_dependence
from analysis.meta import meta_table
from analysis.pooled import pooled_mixed_model_table
from analysis.rcm import METRICS
from analysis.synthetic_multilab import DEFAULT_MEANS, synthetic_multilab

TARGET_POOLED_S = 5.0
TARGET_PREDICT_S = 1.0
#: The known dependence of the prediction model's training data (per unit of each metric).
SLOPES = {"R_haza": -0.8, "R_dist": 0.5, "R_extra_h": 0.2}


def run(quick: bool) -> dict[str, Any]:
    if quick:
        return {
            "pooled": pooled_comparison(6, 5, repeats=1),
            "predictions": predictions(500, train_studies=3, train_participants=4),
        }
    return {"pooled": pooled_comparison(50, 20), "predictions": predictions(10_000)}


def report(result: dict[str, Any]) -> list[str]:
    pooled, base = result["pooled"], result["pooled"]["statsmodels"]
    ours_wall = pooled["pooled_s"] + pooled["meta_s"]
    ours_cpu = pooled["pooled_cpu_s"] + pooled["meta_cpu_s"]
    lines = [
        "| studies x participants | cells | measures | ours pooled s | ours meta s | ours s "
        "| ours CPU s | statsmodels s | statsmodels CPU s | ours / statsmodels (CPU) | target "
        "| statsmodels failures | max abs diff chi2 | max abs diff EMM |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
        f"| {pooled['studies']} x {pooled['participants']} | {pooled['cells']:,} "
        f"| {pooled['measures']} | {pooled['pooled_s']:.2f} | {pooled['meta_s']:.2f} "
        f"| {ours_wall:.2f} | {ours_cpu:.2f} | {base['total_s']:.2f} | {base['total_cpu_s']:.2f} "
        f"| {ours_wall / base['total_s']:.3g} ({ours_cpu / base['total_cpu_s']:.3g}) "
        f"| <= {TARGET_POOLED_S:g} s | {base['failed_fits']} of {base['fits']} "
        f"| {_maybe(base['max_abs_diff_chi2'])} | {_maybe(base['max_abs_diff_emm'])} |",
        "",
        "ours s: pooled_mixed_model_table (3 fits per measure) + meta_table (REML, 6 contrasts "
        "per measure); statsmodels s: MixedLM groups=study, vc_formula participant, the same 3 "
        "fits per measure, no meta-analysis.",
    ]
    if base["failures"]:
        lines.append("- statsmodels failures: " + "; ".join(base["failures"][:6]))
    worst = sorted(base["ml_loglik_ours_minus_statsmodels"].items(), key=lambda kv: -abs(kv[1]))
    if worst:
        lines.append(
            "- ML log-likelihood, ours - statsmodels (> 0: statsmodels stopped below our "
            "maximum): " + "; ".join(f"{name} {diff:+.2g}" for name, diff in worst[:3])
        )
    pred = result["predictions"]
    lines += [
        "",
        "| simulated runs | predict s (mean PI) | predict s (new-participant PI) | target "
        "| model fit s (not a target) | training blocks |",
        "|---:|---:|---:|---:|---:|---:|",
        f"| {pred['runs']:,} | {pred['predict_mean_s']:.4f} "
        f"| {pred['predict_new_participant_s']:.4f} | <= {TARGET_PREDICT_S:g} s "
        f"| {pred['fit_s']:.2f} | {pred['training_blocks']:,} |",
    ]
    return lines


def _timed(call: Callable[[], Any], repeats: int) -> tuple[Any, float, float]:
    """The last result, the median wall seconds and the median CPU seconds of ``repeats`` runs."""
    walls, cpus, value = [], [], None
    for _ in range(repeats):
        wall, cpu = time.perf_counter(), time.process_time()
        value = call()
        walls.append(time.perf_counter() - wall)
        cpus.append(time.process_time() - cpu)
    return value, statistics.median(walls), statistics.median(cpus)


def pooled_comparison(
    studies: int,
    participants: int,
    *,
    repeats: int = 3,
    measures: Sequence[str] | None = None,
) -> dict[str, Any]:
    """Time ours and statsmodels on the same synthetic cells (all measures by default)."""
    lab = synthetic_multilab(studies, participants, seed=1)
    measures = list(lab.truth.measures if measures is None else measures)
    levels = list(lab.truth.conditions)
    cells = lab.cells[["study", "participant", "condition", *measures]]
    # Warm up lazy imports and caches on a small frame.
    small = synthetic_multilab(3, 3, seed=2).cells
    pooled_mixed_model_table(small, measures[:1], conditions=levels)
    meta_table(small, measures=measures[:1], conditions=levels)
    fit, pooled_s, pooled_cpu_s = _timed(
        lambda: pooled_mixed_model_table(cells, measures, conditions=levels), repeats
    )
    _, meta_s, meta_cpu_s = _timed(
        lambda: meta_table(cells, measures=measures, conditions=levels), repeats
    )
    return {
        "studies": studies,
        "participants": participants,
        "cells": len(cells),
        "measures": len(measures),
        "pooled_s": round(pooled_s, 3),
        "pooled_cpu_s": round(pooled_cpu_s, 3),
        "meta_s": round(meta_s, 3),
        "meta_cpu_s": round(meta_cpu_s, 3),
        "converged": int(fit.models["converged"].sum()),
        "statsmodels": _statsmodels(cells, measures, levels, fit.models, fit.emmeans),
    }


def _statsmodels(
    cells: pd.DataFrame,
    measures: list[str],
    levels: list[str],
    models: pd.DataFrame,
    emmeans: pd.DataFrame,
) -> dict[str, Any]:
    # Treatment coding with our reference level (the first condition) first.
    data = cells.assign(condition=pd.Categorical(cells["condition"], categories=levels))
    ours_models = models.set_index("measure")
    ours_emm = emmeans.set_index(["measure", "condition"])["estimate"]
    total = total_cpu = 0.0
    fits, failures, chi2_diffs, emm_diffs, shortfalls = 0, [], [], [], {}
    for measure in measures:
        llf: dict[str, float] = {}
        for name, formula, reml in (
            ("reml", f"{measure} ~ condition", True),
            ("full", f"{measure} ~ condition", False),
            ("null", f"{measure} ~ 1", False),
        ):
            fits += 1
            wall, cpu = time.perf_counter(), time.process_time()
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")  # retries and boundary warnings
                    result = smf.mixedlm(
                        formula,
                        data,
                        groups="study",
                        re_formula="1",
                        vc_formula={"participant": "0 + C(participant)"},
                    ).fit(reml=reml)
            except (np.linalg.LinAlgError, ValueError) as exc:
                failures.append(f"{measure} {name}: {type(exc).__name__}")
                continue
            finally:
                total += time.perf_counter() - wall
                total_cpu += time.process_time() - cpu
            if not result.converged:
                failures.append(f"{measure} {name}: did not converge")
                continue
            llf[name] = float(result.llf)
            if not reml:  # how far statsmodels' ML optimum is below ours (> 0: ours is higher)
                ours_llf = float(ours_models.at[measure, f"loglik_ml_{name}"])
                shortfalls[f"{measure} {name}"] = ours_llf - llf[name]
            if name == "reml":
                params = result.fe_params.to_numpy()
                theirs = params[0] + np.concatenate([[0.0], params[1:]])
                ours = np.array([ours_emm[measure, c] for c in levels])
                emm_diffs.append(float(np.max(np.abs(theirs - ours))))
        if "full" in llf and "null" in llf:
            ours_chi2 = float(ours_models.at[measure, "lrt_chi2"])
            chi2_diffs.append(abs(2 * (llf["full"] - llf["null"]) - ours_chi2))
    return {
        "total_s": round(total, 3),
        "total_cpu_s": round(total_cpu, 3),
        "fits": fits,
        "failed_fits": len(failures),
        "failures": failures,
        "max_abs_diff_chi2": max(chi2_diffs) if chi2_diffs else None,
        "max_abs_diff_emm": max(emm_diffs) if emm_diffs else None,
        "ml_loglik_ours_minus_statsmodels": shortfalls,
    }


def predictions(
    runs: int, *, train_studies: int = 4, train_participants: int = 6, repeats: int = 5
) -> dict[str, Any]:
    """Fit a dependence model on synthetic blocks, then time predictions for ``runs`` runs."""
    metric_means = {m: DEFAULT_MEANS[m] for m in METRICS}
    train = synthetic_multilab(
        train_studies,
        train_participants,
        seed=2,
        means=metric_means,
        slopes={"warmth_norm": SLOPES},
        intercepts={"warmth_norm": 0.5},
        tau=0.0,
    )
    wall = time.perf_counter()
    model = fit_dependence(train.cells, "warmth_norm", list(METRICS))
    fit_s = time.perf_counter() - wall
    # Simulated runs: the six metrics of `runs` blocks (4 methods each, as many labs as needed).
    per_lab = 4 * 20
    simulated = synthetic_multilab(-(-runs // per_lab), 20, seed=3, means=metric_means).cells
    simulated = simulated.iloc[:runs][list(METRICS)]
    mean_pi, mean_s, _ = _timed(lambda: model.predict(simulated, interval="mean"), repeats)
    new_pi, new_s, _ = _timed(lambda: model.predict(simulated, interval="new participant"), repeats)
    return {
        "runs": len(simulated),
        "predict_mean_s": round(mean_s, 5),
        "predict_new_participant_s": round(new_s, 5),
        "fit_s": round(fit_s, 3),
        "training_blocks": len(train.cells),
        "predicted_rows": len(mean_pi),
        "intervals_finite": bool(
            np.isfinite(mean_pi[["pi_low", "pi_high"]].to_numpy()).all()
            and np.isfinite(new_pi[["pi_low", "pi_high"]].to_numpy()).all()
        ),
        "new_participant_wider": bool(
            (
                (new_pi["pi_high"] - new_pi["pi_low"]) > (mean_pi["pi_high"] - mean_pi["pi_low"])
            ).all()
        ),
        "label": str(mean_pi["label"].iloc[0]) if len(mean_pi) else "",
    }


def _maybe(value: float | None) -> str:
    return "--" if value is None else f"{value:.1e}"
