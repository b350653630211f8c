"""Cronbach's alpha per factor and item-rest statistics, against published and hand values."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pingouin as pg
import pytest
from scipy.stats import f

from analysis.reliability import cronbach_alpha_by_factor, item_total_correlations

# Hand case: 4 responses x 3 items of one factor.
#   x1 = 1 2 3 4   var = 5/3   (squared deviations 2.25 + .25 + .25 + 2.25 = 5, over n - 1 = 3)
#   x2 = 2 2 4 4   var = 4/3
#   x3 = 1 3 3 5   var = 8/3
#   total = 4 7 10 13, var = 45/3 = 15
#   alpha = 3/2 * (1 - (17/3) / 15) = 3/2 * 28/45 = 14/15
HAND_ITEMS = {"x1": [1, 2, 3, 4], "x2": [2, 2, 4, 4], "x3": [1, 3, 3, 5]}
HAND_ALPHA = 14 / 15
ONE_FACTOR = {"x1": "f", "x2": "f", "x3": "f"}


def long_from_wide(wide: pd.DataFrame, **constant: object) -> pd.DataFrame:
    """Long answers (response_id, item, value) from a response x item table."""
    long = (
        wide.rename_axis("response_id")
        .reset_index()
        .melt(id_vars="response_id", var_name="item", value_name="value")
    )
    return long.assign(**constant)


def hand_answers(**constant: object) -> pd.DataFrame:
    return long_from_wide(pd.DataFrame(HAND_ITEMS), **constant)


def test_alpha_matches_pingouins_documented_example() -> None:
    # pingouin.cronbach_alpha docstring (v0.7.0): this dataset gives
    # (0.5917188485995826, array([0.195, 0.84])); pingouin checks alpha against R psych.
    data = pg.read_dataset("cronbach_alpha")
    answers = data.rename(columns={"Subj": "response_id", "Items": "item", "Scores": "value"})
    item_factors = dict.fromkeys(answers["item"].unique(), "all")

    stats = cronbach_alpha_by_factor(answers, item_factors)

    row = stats.iloc[0]
    assert row["alpha"] == pytest.approx(0.5917188485995826, abs=1e-12)
    assert [row["ci_low"], row["ci_high"]] == pytest.approx([0.195, 0.84], abs=1e-9)
    assert (row["n_responses"], row["n_items"]) == (15, 10)  # 15 subjects x 10 items


def test_pairwise_and_listwise_missing_data_match_r_psych() -> None:
    # pingouin.cronbach_alpha docstring, citing R: psych::alpha(data, use="pairwise")
    # -> 0.732660835214447, CI [0.435, 0.909]; use="complete.obs" -> 0.8016949152542373.
    wide = pg.read_dataset("cronbach_wide_missing")
    answers = long_from_wide(wide)
    item_factors = dict.fromkeys(wide.columns, "all")

    pairwise = cronbach_alpha_by_factor(answers, item_factors, nan_policy="pairwise").iloc[0]
    listwise = cronbach_alpha_by_factor(answers, item_factors, nan_policy="listwise").iloc[0]

    assert pairwise["alpha"] == pytest.approx(0.732660835214447, abs=1e-12)
    assert [pairwise["ci_low"], pairwise["ci_high"]] == pytest.approx([0.435, 0.909], abs=1e-9)
    assert pairwise["n_responses"] == len(wide)
    assert listwise["alpha"] == pytest.approx(0.8016949152542373, abs=1e-12)
    complete = len(wide.dropna())
    assert listwise["n_responses"] == complete < len(wide)
    # Feldt's interval on the complete responses only (pingouin's docstring value
    # [0.581, 0.933] counts the incomplete ones too): 1 - (1 - alpha) * F quantiles.
    df1, df2 = complete - 1, (complete - 1) * (wide.shape[1] - 1)
    expected_low = 1 - (1 - listwise["alpha"]) * f.isf(0.025, df1, df2)
    expected_high = 1 - (1 - listwise["alpha"]) * f.isf(0.975, df1, df2)
    assert listwise["ci_low"] == pytest.approx(expected_low, abs=5e-4)
    assert listwise["ci_high"] == pytest.approx(expected_high, abs=5e-4)


def test_alpha_of_the_hand_case() -> None:
    stats = cronbach_alpha_by_factor(hand_answers(), ONE_FACTOR)

    assert list(stats.columns) == [
        "factor",
        "alpha",
        "ci_low",
        "ci_high",
        "ci_method",
        "feldt_ci_low",
        "feldt_ci_high",
        "n_responses",
        "n_participants",
        "n_items",
    ]
    assert stats["alpha"].iloc[0] == pytest.approx(HAND_ALPHA)
    assert stats["ci_low"].iloc[0] < HAND_ALPHA < stats["ci_high"].iloc[0]


def test_reverse_keyed_item_is_turned_back_before_alpha() -> None:
    # Store x2 as answered on a reversed 1..5 item (6 - x); keying it back restores 14/15.
    answers = hand_answers()
    is_x2 = answers["item"] == "x2"
    answers.loc[is_x2, "value"] = 6 - answers.loc[is_x2, "value"]

    raw = cronbach_alpha_by_factor(answers, ONE_FACTOR)["alpha"].iloc[0]
    keyed = cronbach_alpha_by_factor(answers, ONE_FACTOR, reverse_items=["x2"])["alpha"].iloc[0]

    assert keyed == pytest.approx(HAND_ALPHA)
    assert raw < 0.5  # the unkeyed item fights the other two


def test_alpha_is_computed_per_factor_and_per_group() -> None:
    answers = pd.concat(
        [
            hand_answers(condition="TDP"),
            long_from_wide(
                pd.DataFrame({"x1": [1, 2, 3, 4], "x2": [2, 2, 4, 4], "x3": [2, 1, 4, 3]}),
                condition="HH",
            ).assign(response_id=lambda a: a["response_id"] + 100),
        ]
    )
    answers["condition"] = pd.Categorical(answers["condition"], categories=["TDP", "HH", "MB"])
    item_factors = {"x1": "f", "x3": "f", "x2": "g"}

    stats = cronbach_alpha_by_factor(answers, item_factors, groups="condition")

    # The unused category MB gets no row; factor g has a single item, so alpha is undefined.
    assert stats[["condition", "factor"]].values.tolist() == [
        ["TDP", "f"],
        ["TDP", "g"],
        ["HH", "f"],
        ["HH", "g"],
    ]
    f_rows = stats[stats["factor"] == "f"]
    # TDP, x1 and x3: var 5/3 and 8/3, total 2 5 6 9 with var 25/3,
    #   alpha = 2 * (1 - (13/3) / (25/3)) = 0.96.
    # HH, x1 and x3 = 2 1 4 3: var 5/3 and 5/3, total 3 3 7 7 with var 16/3,
    #   alpha = 2 * (1 - (10/3) / (16/3)) = 0.75.
    assert f_rows["alpha"].tolist() == pytest.approx([0.96, 0.75])
    g_rows = stats[stats["factor"] == "g"]
    assert g_rows["alpha"].isna().all()
    assert g_rows["n_items"].tolist() == [1, 1]


def test_listwise_deletion_drops_incomplete_responses_only_from_their_factor() -> None:
    answers = pd.concat(
        [
            hand_answers(),
            pd.DataFrame({"response_id": [9, 9], "item": ["x1", "x2"], "value": [5, np.nan]}),
        ]
    )

    listwise = cronbach_alpha_by_factor(answers, ONE_FACTOR).iloc[0]
    pairwise = cronbach_alpha_by_factor(answers, ONE_FACTOR, nan_policy="pairwise").iloc[0]

    assert listwise["n_responses"] == 4
    assert listwise["alpha"] == pytest.approx(HAND_ALPHA)
    assert pairwise["n_responses"] == 5
    assert pairwise["alpha"] != pytest.approx(HAND_ALPHA)


def test_too_few_responses_give_nan_rather_than_an_error() -> None:
    one_response = hand_answers().query("response_id == 0")

    stats = cronbach_alpha_by_factor(one_response, ONE_FACTOR)

    assert np.isnan(stats["alpha"].iloc[0])
    assert np.isnan(stats["ci_low"].iloc[0])
    assert stats["n_responses"].iloc[0] == 1


def test_identical_answers_give_nan_alpha() -> None:
    answers = hand_answers().assign(value=3)
    assert np.isnan(cronbach_alpha_by_factor(answers, ONE_FACTOR)["alpha"].iloc[0])


def test_unknown_items_are_rejected() -> None:
    with pytest.raises(ValueError, match=r"not in item_factors.*x3"):
        cronbach_alpha_by_factor(hand_answers(), {"x1": "f", "x2": "f"})


def test_item_rest_correlations_and_alpha_if_deleted_of_the_hand_case() -> None:
    stats = item_total_correlations(hand_answers(), ONE_FACTOR)

    assert list(stats.columns) == ["factor", "item", "r_item_rest", "alpha_if_deleted", "n"]
    assert stats["item"].tolist() == ["x1", "x2", "x3"]
    # Rest scores: x1 vs x2 + x3 = 3 5 7 9 (a straight line in x1) -> r = 1;
    # x2 vs 2 5 6 9: cross-products 8 / sqrt(4 * 25) = 0.8;
    # x3 vs 3 4 7 8: 10 / sqrt(8 * 17) = 0.857493.
    np.testing.assert_allclose(stats["r_item_rest"], [1.0, 0.8, 10 / np.sqrt(136)])
    # Without x1: 2 * (1 - (4/3 + 8/3) / (20/3)) = 0.8; without x2: 0.96;
    # without x3: 2 * (1 - (5/3 + 4/3) / (17/3)) = 16/17.
    np.testing.assert_allclose(stats["alpha_if_deleted"], [0.8, 0.96, 16 / 17])
    assert stats["n"].tolist() == [4, 4, 4]


def test_item_rest_statistics_use_complete_responses_and_keyed_items() -> None:
    answers = hand_answers()
    is_x2 = answers["item"] == "x2"
    answers.loc[is_x2, "value"] = 6 - answers.loc[is_x2, "value"]
    answers = pd.concat([answers, pd.DataFrame({"response_id": [9], "item": ["x1"], "value": [5]})])

    stats = item_total_correlations(answers, ONE_FACTOR, reverse_items=["x2"])

    assert stats["n"].tolist() == [4, 4, 4]
    np.testing.assert_allclose(stats["r_item_rest"], [1.0, 0.8, 10 / np.sqrt(136)])


def test_item_rest_statistics_per_group() -> None:
    answers = pd.concat(
        [
            hand_answers(condition="TDP"),
            hand_answers(condition="HH").assign(response_id=lambda a: a["response_id"] + 100),
        ]
    )

    stats = item_total_correlations(answers, ONE_FACTOR, groups=["condition"])

    assert stats["condition"].tolist() == ["TDP"] * 3 + ["HH"] * 3
    np.testing.assert_allclose(stats["alpha_if_deleted"], [0.8, 0.96, 16 / 17] * 2)
