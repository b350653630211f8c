"""Cronbach's alpha with a participant-clustered bootstrap interval.

References: alpha from pingouin 0.7 ``cronbach_alpha``; the bootstrap from a plain loop over
the same draws (``numpy.random.default_rng(seed).integers(0, S, size=S)`` per replicate) that
calls pingouin on the rows drawn, which must give identical numbers; coverage from simulation.
"""

from __future__ import annotations

import numpy as np
import pandas as pd
import pingouin as pg
import pytest

from analysis.html_report import html_tables
from analysis.latex import to_latex
from analysis.reliability import bootstrap_alphas, cronbach_alpha_by_factor
from analysis.synthetic import synthetic_study
from tests.analysis.factories import statistics_of

ITEMS = ["i1", "i2", "i3", "i4"]
FACTOR = dict.fromkeys(ITEMS, "f")


def clustered_answers(
    n_participants: int = 15, per_participant: int = 4, seed: int = 0, trait_sd: float = 1.0
) -> pd.DataFrame:
    """Long answers: each participant answers ``per_participant`` times (once per condition);
    a participant's responses share a person effect, so they are not independent."""
    rng = np.random.default_rng(seed)
    rows = []
    response = 0
    for p in range(n_participants):
        person = rng.normal(0, trait_sd)
        for c in range(per_participant):
            state = person + rng.normal(0, 0.5)
            for item in ITEMS:
                rows.append(
                    {
                        "response_id": response,
                        "participant": f"P{p:03d}",
                        "condition": f"C{c}",
                        "item": item,
                        "value": state + rng.normal(0, 1.0),
                    }
                )
            response += 1
    return pd.DataFrame(rows)


def hand_bootstrap(answers: pd.DataFrame, n_boot: int, seed: int, ci: float = 0.95):
    """The participant bootstrap as a plain loop: every replicate through pingouin."""
    wide = answers.pivot(index="response_id", columns="item", values="value")[ITEMS]
    participant = answers.drop_duplicates("response_id").set_index("response_id")["participant"]
    people = sorted(participant.unique())
    rng = np.random.default_rng(seed)
    alphas = []
    for _ in range(n_boot):
        drawn = rng.integers(0, len(people), size=len(people))
        parts = [wide[participant.reindex(wide.index) == people[d]] for d in drawn]
        alphas.append(pg.cronbach_alpha(data=pd.concat(parts, ignore_index=True))[0])
    tail = (1 - ci) / 2
    return np.array(alphas), np.quantile(alphas, [tail, 1 - tail])


def test_alpha_matches_pingouin_and_the_bootstrap_a_hand_loop():
    answers = clustered_answers()
    row = cronbach_alpha_by_factor(
        answers, FACTOR, subject="participant", n_boot=300, seed=11
    ).iloc[0]
    wide = answers.pivot(index="response_id", columns="item", values="value")[ITEMS]
    # reference: pingouin.cronbach_alpha on the response x item table (Feldt CI included)
    alpha, feldt = pg.cronbach_alpha(data=wide)
    assert row["alpha"] == pytest.approx(alpha, rel=1e-12)
    assert [row["feldt_ci_low"], row["feldt_ci_high"]] == pytest.approx(list(feldt), abs=1e-12)
    # reference: the same bootstrap as a plain loop with the same seed
    replicates, (low, high) = hand_bootstrap(answers, n_boot=300, seed=11)
    assert row["ci_low"] == pytest.approx(low, abs=1e-12)
    assert row["ci_high"] == pytest.approx(high, abs=1e-12)
    assert row["ci_method"] == "participant bootstrap (B=300, seed=11)"
    assert (row["n_responses"], row["n_participants"], row["n_items"]) == (60, 15, 4)
    participant = answers.drop_duplicates("response_id")["participant"]
    codes = pd.factorize(participant, sort=True)[0]
    assert bootstrap_alphas(wide.to_numpy(), codes, 300, 11) == pytest.approx(replicates, abs=1e-12)


def test_bootstrap_with_missing_answers_matches_pingouins_pairwise_alpha():
    answers = clustered_answers(n_participants=10, seed=4)
    answers.loc[answers.sample(frac=0.1, random_state=1).index, "value"] = np.nan
    wide = answers.pivot(index="response_id", columns="item", values="value")[ITEMS]
    participant = answers.drop_duplicates("response_id").set_index("response_id")["participant"]
    codes = pd.factorize(participant.reindex(wide.index), sort=True)[0]
    replicates = bootstrap_alphas(wide.to_numpy(), codes, 50, 3)
    people = sorted(participant.unique())
    rng = np.random.default_rng(3)
    for replicate in replicates:
        drawn = rng.integers(0, len(people), size=len(people))
        rows = pd.concat([wide[codes == d] for d in drawn])
        # reference: pingouin.cronbach_alpha(nan_policy="pairwise") on the rows drawn
        ref = pg.cronbach_alpha(data=rows, nan_policy="pairwise")[0]
        assert replicate == pytest.approx(ref, abs=1e-12)


def test_the_seed_is_fixed_and_reported():
    answers = clustered_answers()
    first = cronbach_alpha_by_factor(answers, FACTOR, subject="participant")
    again = cronbach_alpha_by_factor(answers, FACTOR, subject="participant")
    other = cronbach_alpha_by_factor(answers, FACTOR, subject="participant", seed=1)
    pd.testing.assert_frame_equal(first, again)
    assert first.at[0, "ci_method"] == "participant bootstrap (B=2000, seed=42)"
    assert other.at[0, "ci_low"] != first.at[0, "ci_low"]


def test_one_response_per_participant_shows_feldt_and_says_so():
    answers = clustered_answers()
    by_condition = cronbach_alpha_by_factor(
        answers, FACTOR, subject="participant", groups="condition"
    )
    assert set(by_condition["ci_method"]) == {"Feldt (one response per participant)"}
    assert by_condition["ci_low"].tolist() == by_condition["feldt_ci_low"].tolist()
    assert by_condition["n_participants"].tolist() == [15] * 4
    no_subject = cronbach_alpha_by_factor(answers, FACTOR).iloc[0]
    assert no_subject["ci_method"].startswith("Feldt (responses treated as independent")
    assert pd.isna(no_subject["n_participants"])
    assert no_subject["ci_low"] == no_subject["feldt_ci_low"]


def test_too_few_participants_and_inconsistent_subjects():
    answers = clustered_answers(n_participants=2)
    row = cronbach_alpha_by_factor(answers, FACTOR, subject="participant").iloc[0]
    assert np.isnan(row["ci_low"]) and not np.isnan(row["feldt_ci_low"])
    assert row["ci_method"] == "none: participant bootstrap needs 3 participants (2)"
    broken = answers.copy()
    broken.loc[0, "participant"] = "P999"  # response 0 now belongs to two participants
    with pytest.raises(ValueError, match="more than one 'participant'"):
        cronbach_alpha_by_factor(broken, FACTOR, subject="participant")
    with pytest.raises(ValueError, match="n_boot must be at least 1"):
        cronbach_alpha_by_factor(answers, FACTOR, subject="participant", n_boot=0)


def test_clustered_interval_covers_and_feldt_is_too_narrow():
    # Sanity of coverage, not a timing test: with strongly clustered responses (a large person
    # effect), the population alpha is approximated by one very large sample; the participant
    # bootstrap covers it in most of 40 studies, and it is wider than Feldt's interval, which
    # treats the 4 responses of a participant as 4 independent people.
    population = cronbach_alpha_by_factor(
        clustered_answers(n_participants=3000, seed=99, trait_sd=1.5), FACTOR
    ).at[0, "alpha"]
    covered, wider = 0, 0
    for seed in range(40):
        row = cronbach_alpha_by_factor(
            clustered_answers(n_participants=30, seed=seed, trait_sd=1.5),
            FACTOR,
            subject="participant",
            n_boot=500,
        ).iloc[0]
        covered += row["ci_low"] <= population <= row["ci_high"]
        wider += (row["ci_high"] - row["ci_low"]) > (row["feldt_ci_high"] - row["feldt_ci_low"])
    assert covered >= 32  # nominal 95%: 38 of 40; 32 allows for the bootstrap's small-n bias
    assert wider >= 36


def test_statistics_json_report_and_latex_say_which_interval():
    result = statistics_of(synthetic_study(20, seed=7))
    pooled = result["reliability"]["alpha"]
    assert {r["ci_method"] for r in pooled} == {"participant bootstrap (B=2000, seed=42)"}
    assert all(r["n_participants"] == 20 and r["n_responses"] > 20 for r in pooled)
    assert all(r["feldt_ci_low"] is not None for r in pooled)
    per_condition = result["reliability"]["alpha_by_condition"]
    assert {r["ci_method"] for r in per_condition} == {"Feldt (one response per participant)"}
    fragments = html_tables(result)
    assert "participant bootstrap (B=2000, seed=42)" in fragments["alpha"]
    assert "participant bootstrap (B=2000, seed=42)" in fragments["reliability"]
    reliability = to_latex(result).split(r"\label{tab:reliability}")[0].rsplit(r"\caption{", 1)[1]
    assert "participant bootstrap" in reliability and "B = 2000" in reliability
