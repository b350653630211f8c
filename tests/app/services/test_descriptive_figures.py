"""The live results page's descriptive figures, kept per the Table II rows they are drawn from."""

from __future__ import annotations

import copy

import pytest

from analysis.figures import study_figures
from analysis.synthetic import synthetic_study
from app.services.results import FIGURE_CACHE, descriptive_figures, plain_json
from tests.analysis.factories import statistics_of


@pytest.fixture(scope="module")
def statistics() -> dict:
    return statistics_of(synthetic_study(8, seed=5))


def _drawn_now(statistics: dict) -> dict:
    # The reference: every figure drawn by analysis.figures from the whole document, as the
    # descriptive view drew them before it kept them.
    figures = study_figures({**statistics, "table_3": []})
    return {name: plain_json(figure.to_dict()) for name, figure in figures.items()}


def test_the_figures_equal_those_drawn_from_the_whole_table(statistics: dict) -> None:
    FIGURE_CACHE.clear()
    figures = descriptive_figures(statistics)
    assert set(figures) == {"factor_means", "metric_means"}
    assert figures == _drawn_now(statistics)
    # Asked again: the same figures, from the cache.
    hits = FIGURE_CACHE.hits
    assert descriptive_figures(statistics) == figures
    assert FIGURE_CACHE.hits == hits + 2


def test_a_new_answer_redraws_fig_3_and_keeps_the_metric_means(statistics: dict) -> None:
    FIGURE_CACHE.clear()
    descriptive_figures(statistics)
    changed = copy.deepcopy(statistics)
    row = next(r for r in changed["table_2"] if r["group"] == "factor" and r["mean"] is not None)
    row["mean"] += 0.05  # one factor mean moved, as after a corrected answer
    hits, misses = FIGURE_CACHE.hits, FIGURE_CACHE.misses
    figures = descriptive_figures(changed)
    assert (FIGURE_CACHE.hits, FIGURE_CACHE.misses) == (hits + 1, misses + 1)
    assert figures == _drawn_now(changed)
    assert figures["factor_means"] != descriptive_figures(statistics)["factor_means"]


def test_a_group_without_values_draws_no_figure(statistics: dict) -> None:
    FIGURE_CACHE.clear()
    no_metrics = {
        **statistics,
        "table_2": [r for r in statistics["table_2"] if r["group"] != "metric"],
    }
    figures = descriptive_figures(no_metrics)
    assert set(figures) == {"factor_means"} == set(_drawn_now(no_metrics))
