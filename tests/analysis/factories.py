"""Frames and statistics shared by the analysis tests (no database: analysis/ stands alone)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

from analysis.statistics import study_statistics
from analysis.synthetic import SyntheticStudy

CONDITIONS = ["SNL", "TDP", "CADRL", "MB", "HH"]


def long_study_frame(
    n_participants: int = 8, trials_per_block: int = 1, seed: int = 0
) -> pd.DataFrame:
    """Long frame like an hcbench export: participant × condition (× trial), RoSAS factors on
    0..1 and two robot metrics, which HH (no robot) does not have."""
    rng = np.random.default_rng(seed)
    effect = {"SNL": 0.0, "TDP": 0.05, "CADRL": -0.15, "MB": 0.0, "HH": 0.3}
    rows = []
    for p in range(1, n_participants + 1):
        person = rng.normal(0, 0.08)
        for c in CONDITIONS:
            for t in range(trials_per_block):
                robot = c != "HH"
                rows.append(
                    {
                        "participant": f"P{p:02d}",
                        "condition": c,
                        "trial": t,
                        "warmth": 0.45 + effect[c] + person + rng.normal(0, 0.05),
                        "competence": 0.6 + effect[c] + person + rng.normal(0, 0.05),
                        "R_dist": 0.95 + rng.normal(0, 0.02) if robot else np.nan,
                        "R_haza": 0.6 - effect[c] + rng.normal(0, 0.05) if robot else np.nan,
                    }
                )
    df = pd.DataFrame(rows)
    df["condition"] = pd.Categorical(df["condition"], categories=CONDITIONS)
    return df


def statistics_of(study: SyntheticStudy, **kwargs: Any) -> dict[str, Any]:
    """:func:`analysis.statistics.study_statistics` of a synthetic study's frames."""
    return study_statistics(
        study.answers,
        study.responses,
        study.trials,
        study.participants,
        instrument_factors=study.instrument_factors,
        **kwargs,
    )


def rows_by(table: list[dict[str, Any]], key: str = "metric") -> dict[Any, dict[str, Any]]:
    """A table of the statistics document keyed by one of its columns."""
    return {row[key]: row for row in table}
