"""Mixed models for 20 and 2,000 synthetic participants, against statsmodels' MixedLM.

For each size: generate a synthetic study (:func:`analysis.synthetic.synthetic_study`), build
the two frames the statistics fit (every questionnaire response for the three factors, every
completed robot trial for the six metrics, as :func:`analysis.statistics.study_statistics`
does), time :func:`analysis.mixed.mixed_model_table` on them (median of several runs), then
time statsmodels' ``MixedLM`` called directly on the same frames with the same formulas, as an
analyst would: for every measure the REML fit of the model and the ML fits of the model and
of the model without the condition (``smf.mixedlm(formula, frame,
groups="participant").fit(reml=...)`` with statsmodels' default optimisers, which retry with
others when one fails). The ratio is ours / statsmodels. The agreement columns compare the
likelihood-ratio chi-squared and the REML fixed effects of both; a fit that raises (a singular
matrix at the boundary of the participant variance) or ends unconverged is counted as a
failure and left out of the comparison.
"""

from __future__ import annotations

import statistics
import time
import warnings
from typing import Any

import numpy as np
import pandas as pd
import statsmodels.formula.api as smf

from analysis.mixed import mixed_model_fit, mixed_model_table
from analysis.rcm import METRICS
from analysis.synthetic import synthetic_study

FACTORS = ("warmth_norm", "competence_norm", "discomfort_norm")


def run(quick: bool) -> dict[str, Any]:
    sizes = (20, 200) if quick else (20, 2_000)
    return {"sizes": [_one_size(n) for n in sizes]}


def report(result: dict[str, Any]) -> list[str]:
    lines = [
        "| participants | responses | robot trials | ours s | statsmodels s | ours / statsmodels "
        "| statsmodels failures | max abs diff chi2 | max abs diff fixed effects |",
        "|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for size in result["sizes"]:
        base = size["statsmodels"]
        lines.append(
            f"| {size['participants']:,} | {size['responses']:,} | {size['robot_trials']:,} "
            f"| {size['ours_s']:.3f} | {base['total_s']:.2f} "
            f"| {size['ours_s'] / base['total_s']:.3g} "
            f"| {base['failed_fits']} of {base['fits']} "
            f"| {_maybe(base['max_abs_diff_chi2'])} | {_maybe(base['max_abs_diff_params'])} |"
        )
    lines.append("")
    lines.append(
        "statsmodels s: MixedLM with its default optimisers, 3 fits per measure (REML model, "
        "ML model, ML null) for 3 factors and 6 metrics; failures raised or did not converge "
        "(their numbers are not in the differences)."
    )
    for size in result["sizes"]:
        if size["statsmodels"]["failures"]:
            shown = "; ".join(size["statsmodels"]["failures"][:4])
            lines.append(f"- {size['participants']:,}: {shown}")
    return lines


def _frames(n: int) -> tuple[pd.DataFrame, pd.DataFrame]:
    study = synthetic_study(n, seed=1)
    trials = study.trials
    robot = trials[(trials["status"] == "completed") & (trials["condition_kind"] == "robot")]
    return study.responses, robot[["participant", "condition", "scenario", *METRICS]]


def _ours(responses: pd.DataFrame, robot: pd.DataFrame) -> tuple[pd.DataFrame, pd.DataFrame]:
    factors = mixed_model_table(responses, list(FACTORS), unit="response")
    metrics = mixed_model_table(robot, list(METRICS), covariates=["scenario"], unit="trial")
    return factors.models, metrics.models


def _one_size(n: int) -> dict[str, Any]:
    responses, robot = _frames(n)
    _ours(responses, robot)  # warm up lazy imports
    repeats = 7 if n <= 200 else 3
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        factor_rows, metric_rows = _ours(responses, robot)
        times.append(time.perf_counter() - started)
    ours = pd.concat([factor_rows, metric_rows], ignore_index=True).set_index("measure")
    jobs = [(m, responses, "") for m in FACTORS] + [(m, robot, " + C(scenario)") for m in METRICS]
    return {
        "participants": n,
        "responses": len(responses),
        "robot_trials": len(robot),
        "ours_s": round(statistics.median(times), 4),
        "ours_runs_s": [round(t, 4) for t in times],
        "statsmodels": _statsmodels(jobs, ours),
    }


def _statsmodels(jobs: list[tuple[str, pd.DataFrame, str]], ours: pd.DataFrame) -> dict[str, Any]:
    total, fits, failures = 0.0, 0, []
    chi2_diffs, param_diffs = [], []
    for measure, frame, covariate in jobs:
        data = frame[["participant", "condition", *(["scenario"] if covariate else []), measure]]
        data = data.dropna()
        llf, params = {}, None
        for name, formula, reml in (
            ("reml", f"{measure} ~ C(condition){covariate}", True),
            ("full", f"{measure} ~ C(condition){covariate}", False),
            ("null", f"{measure} ~ 1{covariate}", False),
        ):
            fits += 1
            started = time.perf_counter()
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")  # retries and boundary warnings
                    fit = smf.mixedlm(formula, data, groups="participant").fit(reml=reml)
                total += time.perf_counter() - started
            except (np.linalg.LinAlgError, ValueError) as exc:
                total += time.perf_counter() - started
                failures.append(f"{measure} {name}: {type(exc).__name__}")
                continue
            if not fit.converged:
                failures.append(f"{measure} {name}: did not converge")
                continue
            llf[name] = fit.llf
            if name == "reml":
                params = fit.fe_params.to_numpy()
        if "full" in llf and "null" in llf:
            chi2_diffs.append(abs(2 * (llf["full"] - llf["null"]) - ours.at[measure, "lrt_chi2"]))
        if params is not None:
            ours_params = _our_reml_params(measure, frame, covariate)
            param_diffs.append(float(np.max(np.abs(params - ours_params))))
    return {
        "total_s": round(total, 3),
        "fits": fits,
        "failed_fits": len(failures),
        "failures": failures,
        "max_abs_diff_chi2": max(chi2_diffs) if chi2_diffs else None,
        "max_abs_diff_params": max(param_diffs) if param_diffs else None,
    }


def _our_reml_params(measure: str, frame: pd.DataFrame, covariate: str) -> np.ndarray:
    """Our REML fixed effects in statsmodels' coding (treatment, same reference levels)."""
    data = frame[["participant", "condition", *(["scenario"] if covariate else []), measure]]
    data = data.dropna()
    model = smf.mixedlm(f"{measure} ~ C(condition){covariate}", data, groups="participant")
    groups = pd.factorize(data["participant"])[0]
    return mixed_model_fit(data[measure].to_numpy(), model.exog, groups, reml=True).params


def _maybe(value: float | None) -> str:
    return "--" if value is None else f"{value:.1e}"
