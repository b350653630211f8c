"""The synthetic study (and so the demo) reproduces the reference paper's Table III.

Table III of Okunevich et al. gives the Pearson r of each robot-centered metric with each RoSAS
factor. Here it is computed at the block level (one row per participant and robot condition,
each metric the mean over the block's completed trials, the factor score the block's
questionnaire), from metrics recomputed with analysis.rcm from the generated robot summaries
and factor scores recomputed with analysis.scoring from the generated answers; the reference
Pearson r is scipy.stats.pearsonr. The numbers compared with are copied from the paper.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from scipy import stats as scipy_stats
from sqlmodel import Session

from analysis import rcm, scoring
from analysis.synthetic import (
    DEFAULT_TARGETS,
    PAPER_TABLE_III,
    ROSAS_ITEM_FACTORS,
    TABLE_III_SIGNIFICANT,
    TABLE_III_TOLERANCE,
    synthetic_study,
)
from app.services.demo import DEMO_PARTICIPANTS, DEMO_SEED, load_demo_study
from app.services.frame_loader import load_study_frames

FACTORS = ["warmth_norm", "competence_norm", "discomfort_norm"]
METRICS = list(rcm.METRICS)
SEEDS = [DEMO_SEED, 1, 2, 3]
TABLE_II_TOLERANCE = 0.03  # as tests/analysis/test_synthetic.py


def block_frame(answers: pd.DataFrame, trials: pd.DataFrame, baselines: pd.DataFrame):
    """One row per participant x robot condition: metric means over the block's completed
    trials (recomputed by analysis.rcm) and the block's factor scores (analysis.scoring)."""
    scores = scoring.pivot_factor_scores(
        scoring.factor_scores(
            answers[["response_id", "condition", "item", "value"]],
            dict(ROSAS_ITEM_FACTORS),
            scale_min=1,
            scale_max=9,
        )
    )
    keys = answers.drop_duplicates("response_id")[["response_id", "participant", "block_index"]]
    scores = scores.merge(keys, on="response_id")
    completed = trials[(trials["status"] == "completed") & (trials["condition_kind"] == "robot")]
    metrics = rcm.trial_metrics(completed[list(rcm.TRIAL_COLUMNS)], baselines)
    metrics = pd.concat(
        [completed[["participant", "block_index"]].reset_index(drop=True), metrics], axis=1
    )
    blocks = metrics.groupby(["participant", "block_index"], as_index=False)[METRICS].mean()
    return blocks.merge(scores, on=["participant", "block_index"], validate="one_to_one")


def table_iii(blocks: pd.DataFrame) -> pd.DataFrame:
    """Factor x metric Pearson r (reference: scipy.stats.pearsonr)."""
    return pd.DataFrame(
        {
            metric: {f: scipy_stats.pearsonr(blocks[metric], blocks[f])[0] for f in FACTORS}
            for metric in METRICS
        }
    )


def paper() -> pd.DataFrame:
    return pd.DataFrame({f: dict(row) for f, row in PAPER_TABLE_III.items()}).T.loc[
        FACTORS, METRICS
    ]


@pytest.fixture(scope="module")
def studies():
    return {seed: synthetic_study(DEMO_PARTICIPANTS, seed=seed) for seed in SEEDS}


def test_paper_table_iii_is_transcribed():
    # Spot checks against the paper's Table III (its strongest cells and a small one).
    assert PAPER_TABLE_III["warmth_norm"]["R_haza"] == -0.700
    assert PAPER_TABLE_III["discomfort_norm"]["R_extra_h"] == -0.456
    assert PAPER_TABLE_III["competence_norm"]["R_extra_r"] == 0.029
    assert paper().shape == (3, 6) and not paper().isna().any().any()


def test_significant_pairs_are_those_with_p_below_005_at_the_papers_80_blocks():
    # Two-sided p of r on n - 2 df (hand formula, scipy's t distribution): 20 participants
    # x 4 robot methods. The paper marks none; this is what p < 0.05 means at its size.
    n = 80
    significant = set()
    for factor, row in PAPER_TABLE_III.items():
        for metric, r in row.items():
            t = r * np.sqrt((n - 2) / (1 - r**2))
            if 2 * scipy_stats.t.sf(abs(t), n - 2) < 0.05:
                significant.add((factor, metric))
    assert set(TABLE_III_SIGNIFICANT) == significant
    assert ("warmth_norm", "R_haza") in significant and ("warmth_norm", "R_dec") in significant
    assert len(significant) == 6


@pytest.mark.parametrize("seed", SEEDS)
def test_block_level_table_iii_is_the_papers_within_the_tolerance(studies, seed):
    study = studies[seed]
    blocks = block_frame(study.answers, study.trials, study.robot_baselines)
    assert len(blocks) == DEMO_PARTICIPANTS * 4  # the paper's 80 robot blocks
    got, want = table_iii(blocks), paper()
    gap = (got - want).abs()
    assert gap.max().max() <= TABLE_III_TOLERANCE, gap.round(3).to_dict()
    for factor, metric in TABLE_III_SIGNIFICANT:
        assert np.sign(got.at[factor, metric]) == np.sign(want.at[factor, metric])


@pytest.mark.parametrize("seed", SEEDS)
def test_table_ii_means_stay_within_their_tolerance(studies, seed):
    study = studies[seed]
    factors = study.responses.groupby("condition")[FACTORS].mean()
    completed = study.trials[study.trials["status"] == "completed"]
    metrics = rcm.condition_metrics(rcm.trial_metrics(completed, study.robot_baselines))
    means = factors.join(metrics.set_index("condition")[METRICS])
    for condition, columns in DEFAULT_TARGETS.items():
        for column, target in columns.items():
            assert abs(means.at[condition, column] - target) <= TABLE_II_TOLERANCE


def test_without_targets_the_table_is_not_the_papers():
    # The correlations come from the calibration, not by chance: switched off (the design of
    # Table II alone), R_dec correlates with warmth the other way round (CADRL is rated worst
    # and has the lowest R_dec) and the table misses the tolerance.
    study = synthetic_study(DEMO_PARTICIPANTS, seed=DEMO_SEED, correlations={})
    got = table_iii(block_frame(study.answers, study.trials, study.robot_baselines))
    assert got.at["warmth_norm", "R_dec"] > 0
    assert (got - paper()).abs().max().max() > TABLE_III_TOLERANCE


def test_a_large_study_lands_closer():
    study = synthetic_study(300, seed=5, speed_sample_rate_hz=2.0)
    gap = (
        table_iii(block_frame(study.answers, study.trials, study.robot_baselines)) - paper()
    ).abs()
    assert gap.drop(columns="R_succ").max().max() <= 0.02
    assert gap["R_succ"].max() <= 0.06  # success is 0/1 per trial: a coarser fit


def test_the_demo_in_the_database_shows_table_iii(db: Session):
    study = load_demo_study(db)
    assert study is not None
    frames = load_study_frames(db, study)
    got = table_iii(block_frame(frames.answers, frames.trials, frames.robot_baselines))
    assert (got - paper()).abs().max().max() <= TABLE_III_TOLERANCE
    for factor, metric in TABLE_III_SIGNIFICANT:
        assert np.sign(got.at[factor, metric]) == np.sign(paper().at[factor, metric])


def test_correlations_for_unknown_columns_are_refused():
    with pytest.raises(ValueError, match=r"rows \['warmth'\]"):
        synthetic_study(4, correlations={"warmth": {"R_haza": -0.7}})
    with pytest.raises(ValueError, match=r"has \['R_speed'\]"):
        synthetic_study(4, correlations={"warmth_norm": {"R_speed": 0.1}})
    with pytest.raises(ValueError, match="strictly between"):
        synthetic_study(4, correlations={"warmth_norm": {"R_haza": -1.0}})
