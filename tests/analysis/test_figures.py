"""Tests for analysis.figures: structure of the returned figures, not their pixels."""

from __future__ import annotations

import base64
import doctest
import json

import numpy as np
import pandas as pd
import plotly.graph_objects as go
import plotly.io
import pytest

import analysis.figures
from analysis.figures import (
    CONDITION_COLORS,
    FACTOR_COLORS,
    FALLBACK_COLORS,
    condition_color,
    condition_order,
    correlation_heatmap,
    factor_means_figure,
    metric_distribution_figure,
    metric_means_figure,
    study_figures,
)
from analysis.rcm import METRICS
from analysis.stats import correlation_table, descriptives
from tests.analysis.factories import CONDITIONS

FACTORS = ["warmth", "competence", "discomfort"]


def make_trials(seed: int = 1) -> pd.DataFrame:
    rng = np.random.default_rng(seed)
    rows = []
    for p in range(6):
        for c in ["HH", "MB", "CADRL", "TDP", "SNL"]:  # deliberately not in paper order
            robot = c != "HH"
            rows.append(
                {
                    "participant": p,
                    "condition": c,
                    **{f: float(rng.uniform(0.1, 0.9)) for f in FACTORS},
                    "R_dist": float(rng.uniform(0.9, 1.0)) if robot else np.nan,
                    "R_haza": float(rng.uniform(0.4, 0.7)) if robot else np.nan,
                }
            )
    return pd.DataFrame(rows)


def test_docstring_examples_run():
    result = doctest.testmod(analysis.figures, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.attempted > 5
    assert result.failed == 0


def test_condition_colours_are_fixed_distinct_and_disjoint_from_factor_colours():
    assert list(CONDITION_COLORS) == ["SNL", "TDP", "CADRL", "MB", "HH"]
    assert len(set(CONDITION_COLORS.values())) == 5
    assert not set(CONDITION_COLORS.values()) & set(FACTOR_COLORS.values())
    assert not set(CONDITION_COLORS.values()) & set(FALLBACK_COLORS)
    # Known codes ignore the order they are drawn in, and case.
    assert condition_color("CADRL", ["CADRL"]) == condition_color("cadrl") == "#D55E00"


def test_unknown_conditions_get_fallback_colours_by_rank_in_order():
    order = ["SNL", "ORCA", "TDP", "DWA"]
    assert condition_color("ORCA", order) == FALLBACK_COLORS[0]
    assert condition_color("DWA", order) == FALLBACK_COLORS[1]
    assert condition_color("NEW", order) == FALLBACK_COLORS[2]  # not in order: next free one
    assert condition_order(["HH", "ORCA", "MB", "SNL"]) == ["SNL", "MB", "HH", "ORCA"]


def test_factor_means_figure_bars_and_error_bars_equal_descriptives():
    trials = make_trials()
    descr = descriptives(trials, FACTORS)
    fig = factor_means_figure(descr)

    assert isinstance(fig, go.Figure)
    assert len(fig.data) == 3  # one bar trace per factor
    assert [t.name for t in fig.data] == ["Warmth", "Competence", "Discomfort"]
    assert fig.layout.barmode == "group"
    assert tuple(fig.layout.yaxis.range) == (0, 1)
    for trace, factor in zip(fig.data, FACTORS, strict=True):
        # x in the paper's order even though the data came in another order
        assert list(trace.x) == ["SNL", "TDP", "CADRL", "MB", "HH"]
        expected = descr[descr["metric"] == factor].set_index("condition").loc[list(trace.x)]
        assert np.allclose(trace.y, expected["mean"])
        assert np.allclose(trace.error_y.array, expected["se"])
        assert trace.error_y.visible
        # SE = SD / sqrt(n), with n = 6 participants per condition
        assert np.allclose(trace.error_y.array, expected["sd"] / np.sqrt(6))
        assert trace.marker.color == FACTOR_COLORS[factor]
    json.loads(fig.to_json())  # serialisable for the dashboard


def test_metric_means_figure_one_panel_per_metric_in_condition_colours():
    trials = make_trials()
    descr = descriptives(trials, FACTORS)
    fig = metric_means_figure(descr, metrics=["warmth", "discomfort", "absent"], columns=2)

    assert [t.name for t in fig.data] == ["warmth", "discomfort", "absent"]
    # each metric on its own axes: 2 columns -> the third panel opens a second row
    assert [(t.xaxis, t.yaxis) for t in fig.data] == [("x", "y"), ("x2", "y2"), ("x3", "y3")]
    order = ["SNL", "TDP", "CADRL", "MB", "HH"]
    expected = descr[descr["metric"] == "discomfort"].set_index("condition").loc[order]
    assert list(fig.data[1].x) == order
    assert np.allclose(fig.data[1].y, expected["mean"])
    assert np.allclose(fig.data[1].error_y.array, expected["se"])
    assert list(fig.data[1].marker.color) == [condition_color(c) for c in order]
    # a metric without data keeps its (empty) panel so the layout does not jump
    assert np.isnan(np.asarray(fig.data[2].y, dtype=float)).all()
    json.loads(fig.to_json())
    with pytest.raises(ValueError, match="at least one"):
        metric_means_figure(descr, metrics=[])


def test_factor_means_figure_order_and_missing_factor():
    descr = descriptives(make_trials(), FACTORS)
    fig = factor_means_figure(descr, condition_order=["HH", "TDP"], factors=["warmth"])
    assert list(fig.data[0].x) == ["HH", "TDP"]
    with pytest.raises(ValueError, match="R_dist"):
        factor_means_figure(descr, factors=["warmth", "R_dist"])


def test_distribution_colours_are_consistent_across_figures():
    trials = make_trials()
    with_hh = metric_distribution_figure(trials, "warmth")
    without_hh = metric_distribution_figure(trials, "R_dist")  # HH has no robot metrics

    assert [t.name for t in with_hh.data] == ["SNL", "TDP", "CADRL", "MB", "HH"]
    assert [t.name for t in without_hh.data] == ["SNL", "TDP", "CADRL", "MB"]
    colours_a = {t.name: t.marker.color for t in with_hh.data}
    colours_b = {t.name: t.marker.color for t in without_hh.data}
    for code, colour in colours_b.items():
        assert colours_a[code] == colour == CONDITION_COLORS[code]
    for trace in with_hh.data:
        assert isinstance(trace, go.Box)
        assert trace.boxpoints == "all"
        assert trace.line.color == trace.marker.color
        expected = trials.loc[trials["condition"] == trace.name, "warmth"]
        assert sorted(trace.y) == pytest.approx(sorted(expected))


def test_distribution_figure_respects_categorical_order_and_fallback_colours():
    trials = pd.DataFrame(
        {
            "condition": pd.Categorical(["ORCA", "SNL", "DWA"], categories=["DWA", "SNL", "ORCA"]),
            "y": [1.0, 2.0, 3.0],
        }
    )
    fig = metric_distribution_figure(trials, "y")
    assert [t.name for t in fig.data] == ["DWA", "SNL", "ORCA"]
    assert [t.marker.color for t in fig.data] == [
        FALLBACK_COLORS[0],
        CONDITION_COLORS["SNL"],
        FALLBACK_COLORS[1],
    ]


def test_correlation_heatmap_z_matches_table():
    trials = make_trials()
    table = correlation_table(trials, ["R_haza", "R_dist"], FACTORS)
    table.loc[(table["x"] == "R_dist") & (table["y"] == "competence"), "pearson_r"] = np.nan
    fig = correlation_heatmap(table)

    assert len(fig.data) == 1
    heat = fig.data[0]
    assert list(heat.x) == ["R_haza", "R_dist"]  # robot metrics across
    assert list(heat.y) == FACTORS  # factors down
    assert (heat.zmin, heat.zmax, heat.zmid) == (-1, 1, 0)
    expected = table.pivot(index="y", columns="x", values="pearson_r").loc[FACTORS, heat.x]
    np.testing.assert_allclose(np.asarray(heat.z, dtype=float), expected.to_numpy())
    # Every cell annotated with its value; the NaN cell left blank.
    assert heat.text[0][0] == f"{expected.iat[0, 0]:.2f}"
    assert heat.text[1][1] == ""
    assert heat.texttemplate == "%{text}"
    # Diverging scale: the two ends differ, the middle is near white.
    scale = heat.colorscale
    assert scale[0][1] != scale[-1][1]

    rm = correlation_heatmap(table, value="rm_r", y_order=["discomfort"])
    assert list(rm.data[0].y) == ["discomfort"]
    np.testing.assert_allclose(
        rm.data[0].z[0],
        table.set_index(["y", "x"]).loc["discomfort", "rm_r"].loc[["R_haza", "R_dist"]],
    )


# --- study_figures, from the statistics document -----------------------------------------------


def test_study_figures_are_built_from_the_statistics(result, study):
    figs = study_figures(result)
    assert list(figs) == ["factor_means", "metric_means", "correlations_pearson", "correlations_rm"]
    bars = figs["factor_means"].data
    assert [t.name for t in bars] == ["Warmth", "Competence", "Discomfort"]
    assert list(bars[0].x) == CONDITIONS
    means = {(r["metric"], r["condition"]): r["mean"] for r in result["table_2"]}
    assert list(bars[2].y) == pytest.approx([means[("discomfort_norm", c)] for c in CONDITIONS])
    panels = figs["metric_means"].data
    assert [t.name for t in panels] == list(METRICS)
    haza = [means.get(("R_haza", c)) for c in CONDITIONS]  # None: no HH robot hazard
    assert list(panels[4].y) == pytest.approx(
        [float("nan") if v is None else v for v in haza], nan_ok=True
    )
    heat = figs["correlations_pearson"].data[0]
    assert list(heat.x) == list(METRICS) and list(heat.y) == FACTORS
    pair = {(r["x"], r["y"]): r["pearson_r"] for r in result["table_3"]}
    assert heat.z[0][4] == pytest.approx(pair[("R_haza", "warmth_norm")])

    with_trials = study_figures(result, trials=study.trials)
    assert [k for k in with_trials if k.startswith("distribution_")] == [
        f"distribution_{m}" for m in METRICS
    ]
    assert [t.name for t in with_trials["distribution_R_dec"].data] == CONDITIONS[:4]


def _as_json(value):
    """A figure dict as plain JSON: NumPy arrays, and plotly's base64 typed arrays of them,
    as lists; NaN as null."""
    if isinstance(value, dict) and {"dtype", "bdata"} <= set(value):
        array = np.frombuffer(base64.b64decode(value["bdata"]), dtype=value["dtype"])
        if "shape" in value:
            shape = value["shape"]
            array = array.reshape([int(x) for x in str(shape).split(",")])
        return _as_json(array)
    if isinstance(value, dict):
        return {k: _as_json(v) for k, v in value.items()}
    if isinstance(value, np.ndarray):
        return _as_json(value.tolist())
    if isinstance(value, list | tuple):
        return [_as_json(v) for v in value]
    if isinstance(value, float | np.floating) and np.isnan(value):
        return None
    return value.item() if isinstance(value, np.generic) else value


@pytest.mark.parametrize(
    "columns", [3, 2, 7], ids=["two rows of three", "three rows of two", "one row"]
)
def test_figure_dicts_are_what_plotly_makes_of_them(result, study, columns, monkeypatch):
    """Each figure dict (the live page sends them unvalidated) is exactly what plotly's own
    validation gives for it: ``go.Figure(d).to_dict() == d``, template and subplot grid
    included; and the figures of both paths are the same."""
    if columns != 3:  # the panel grid of the metric means, which make_subplots lays out
        real = analysis.figures._metric_means_dict
        monkeypatch.setattr(
            analysis.figures,
            "_metric_means_dict",
            lambda *a, **k: real(*a, **{**k, "columns": columns}),
        )
    dicts = study_figures(result, trials=study.trials, as_dicts=True)
    figures = study_figures(result, trials=study.trials)
    assert list(dicts) == list(figures) and len(dicts) == 4 + len(METRICS)
    for name, figure in dicts.items():
        validated = go.Figure(figure).to_dict()
        assert _as_json(validated) == _as_json(figure), name
        assert _as_json(figures[name].to_dict()) == _as_json(figure), name
        assert figure["layout"]["template"] == plotly.io.templates["plotly_white"].to_plotly_json()
    # Each dict is its own: changing one figure's template changes no other.
    dicts["factor_means"]["layout"]["template"]["layout"]["font"] = {"size": 99}
    assert "size" not in (dicts["metric_means"]["layout"]["template"]["layout"].get("font") or {})
    panels = dicts["metric_means"]["data"]
    assert [(t["xaxis"], t["yaxis"]) for t in panels] == [
        ("x", "y"),
        *[(f"x{i}", f"y{i}") for i in range(2, len(METRICS) + 1)],
    ]
