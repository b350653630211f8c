"""GET /metrics and GET /statistics read the same trials: the per-condition means are Table II's.

Both read a study's trials through the one gatherer (app/services/trial_inputs.py) and the same
filters; before that they disagreed (the metrics counted withdrawn participants' and aborted
visits' trials). The study here has every case that made them differ: a withdrawn participant,
an aborted visit, aborted trials with their repeats, a robot condition without robot-alone
runs in one scenario, a visit without a human-alone run of a scenario, a trial without a
recorded human time and a robot trial whose summary was discarded.
"""

from __future__ import annotations

import io
import math
from typing import Any

import pandas as pd
import pytest
import sqlalchemy as sa
from fastapi.testclient import TestClient
from sqlmodel import Session

from analysis.rcm import METRICS
from analysis.synthetic import synthetic_study
from app.models import RobotSummary, Study, SummaryStatus
from app.services.frame_writer import write_study_frames
from app.services.trial_inputs import (
    NO_HUMAN_BASELINE_REASON,
    NO_HUMAN_TIME_REASON,
    NO_SUMMARY_REASON,
)
from tests import factories

WITHDRAWN, ABORTED_VISIT, NO_HUMAN_BASELINE, NO_HUMAN_TIME = (
    "SYN-002",
    "SYN-003",
    "SYN-004",
    "SYN-005",
)


@pytest.fixture
def study(db: Session) -> Study:
    study = factories.make_carton_study(db)
    generated = synthetic_study(10, seed=11, n_aborted_trials=3)
    trials, participants = generated.trials.copy(), generated.participants.copy()
    participants.loc[participants["participant"] == WITHDRAWN, "status"] = "withdrawn"
    trials["session_status"] = "completed"
    trials.loc[trials["participant"] == ABORTED_VISIT, "session_status"] = "aborted"
    no_baseline = (trials["participant"] == NO_HUMAN_BASELINE) & (
        trials["scenario"] == "coinciding"
    )
    trials.loc[no_baseline, "human_baseline_time_s"] = math.nan
    first_of_p5 = trials.index[trials["participant"] == NO_HUMAN_TIME][0]
    trials.loc[first_of_p5, "human_time_s"] = math.nan
    baselines = generated.robot_baselines
    baselines = baselines[
        ~((baselines["condition"] == "CADRL") & (baselines["scenario"] == "perpendicular"))
    ]
    assert (trials["status"] == "aborted").sum() == 3  # repeats: each aborted trial is re-run
    write_study_frames(
        db,
        study=study,
        answers=generated.answers,
        trials=trials,
        participants=participants,
        robot_baselines=baselines,
        responses=generated.responses,
        synthetic=True,
        source="synthetic",
    )
    # A robot trial whose summary the experimenter discarded: its metrics say so.
    discarded = db.exec(
        sa.select(RobotSummary.id)
        .where(RobotSummary.study_id == study.id, RobotSummary.trial_id.is_not(None))  # type: ignore[union-attr]
        .order_by(RobotSummary.id)
        .limit(1)
    ).scalar_one()
    db.execute(
        sa.update(RobotSummary)
        .where(RobotSummary.id == discarded)  # type: ignore[arg-type]
        .values(status=SummaryStatus.discarded)
    )
    db.commit()
    return study


def _table_ii(statistics: dict[str, Any]) -> dict[tuple[str, str], dict[str, Any]]:
    return {
        (row["metric"], row["condition"]): row
        for row in statistics["table_2"]
        if row["group"] == "metric"
    }


def _same(a: float | None, b: float | None) -> bool:
    if a is None or b is None or (isinstance(b, float) and math.isnan(b)):
        return a is None and (b is None or math.isnan(b))
    return a == pytest.approx(b, rel=1e-12, abs=1e-12)


@pytest.mark.parametrize(
    "query",
    [
        {},
        {"include_aborted": "true"},
        {"scenario": "coinciding"},
        {"scenario": "perpendicular", "include_aborted": "true", "exclude_flagged": "true"},
    ],
)
def test_per_condition_means_are_table_ii(
    client: TestClient, study: Study, viewer_headers: dict[str, str], query: dict[str, str]
) -> None:
    base = f"/api/studies/{study.slug}"
    statistics = client.get(f"{base}/statistics", params=query, headers=viewer_headers)
    metrics = client.get(f"{base}/metrics", params=query, headers=viewer_headers)
    assert statistics.status_code == 200, statistics.text
    assert metrics.status_code == 200, metrics.text
    table_ii = _table_ii(statistics.json())

    rows = metrics.json()
    assert [row["condition"] for row in rows] == ["SNL", "TDP", "CADRL", "MB", "HH"]
    compared = 0
    for row in rows:
        for metric in METRICS:
            reference = table_ii[(metric, row["condition"])]
            got = row["metrics"][metric]
            assert _same(got["value"], reference["mean"]), (row["condition"], metric)
            assert _same(got["sd"], reference["sd"]) and _same(got["se"], reference["se"])
            assert got["n"] == reference["n"], (row["condition"], metric)
            compared += 1
    assert compared == 5 * len(METRICS)


def test_default_filters_leave_out_withdrawn_and_aborted(
    client: TestClient, study: Study, viewer_headers: dict[str, str]
) -> None:
    """The hand count: 10 participants, two left out by default; each has 2 trials of SNL."""
    base = f"/api/studies/{study.slug}/metrics"
    default = {r["condition"]: r for r in client.get(base, headers=viewer_headers).json()}
    kept = {
        r["condition"]: r
        for r in client.get(base, params={"include_aborted": True}, headers=viewer_headers).json()
    }
    # A trial aborted and repeated counts once (the repeat); so the completed SNL trials are
    # two per participant whatever the repeats.
    assert default["SNL"]["n"] == 2 * 8 and kept["SNL"]["n"] == 2 * 10
    assert default["SNL"]["metrics"]["R_dist"]["n"] == 8
    assert kept["SNL"]["metrics"]["R_dist"]["n"] == 10
    # No robot-alone runs of CADRL in the perpendicular scenario: R_extra_r of CADRL comes from
    # the coinciding trials only.
    by_scenario = client.get(base, params={"by_scenario": True}, headers=viewer_headers).json()
    cadrl = {r["scenario"]: r for r in by_scenario if r["condition"] == "CADRL"}
    assert cadrl["perpendicular"]["metrics"]["R_extra_r"]["value"] is None
    assert "baseline" in cadrl["perpendicular"]["metrics"]["R_extra_r"]["reason"]
    assert cadrl["coinciding"]["metrics"]["R_extra_r"]["value"] is not None


def test_metrics_and_frames_give_the_same_reasons(
    client: TestClient, study: Study, viewer_headers: dict[str, str]
) -> None:
    """The per-trial API and the exported trials say the same thing about a missing metric."""
    export = client.get(f"/api/studies/{study.slug}/export/trials.csv", headers=viewer_headers)
    assert export.status_code == 200, export.text
    exported = pd.read_csv(io.StringIO(export.text))
    reasons = {NO_SUMMARY_REASON, NO_HUMAN_TIME_REASON}
    baseline_reason = NO_HUMAN_BASELINE_REASON.format(scenario="coinciding")
    seen: set[str] = set()
    for record in exported.to_dict("records"):
        for metric in ("R_extra_h", "R_dist"):
            reason = record[f"{metric}_missing"]
            if not isinstance(reason, str) or reason not in {*reasons, baseline_reason}:
                continue
            seen.add(reason)
            trial = client.get(
                f"/api/studies/{study.slug}/trials/{record['trial_id']}/metrics",
                headers=viewer_headers,
            ).json()
            assert trial["metrics"][metric] == {"value": None, "reason": reason}
    assert seen == {*reasons, baseline_reason}
