"""Plotly figures for study results.

Every function returns a :class:`plotly.graph_objects.Figure` built from a tidy DataFrame
(usually the output of :mod:`analysis.stats`); none of them shows or saves anything, so the
server can embed the figure as JSON and a notebook can call ``fig.show()``.
:func:`study_figures` draws them all from the statistics document
(:func:`analysis.statistics.study_statistics`): the report's figures and the live page's.

Each figure is first written as the plain dict plotly's own validation would turn it into
(what ``Figure.to_dict()`` gives: titles as ``{"text": ...}``, the colour scale spelled out,
the template's contents, subplot axes and titles laid out by :func:`plotly.subplots.make_subplots`),
and only then wrapped in a ``Figure``. The live results page takes the dicts as they are
(``study_figures(..., as_dicts=True)``): plotly's validation and template copies cost it about
0.2 s of CPU for the study's four figures, to give the same JSON. A test checks that
validating each dict changes nothing.

Colours are fixed per condition code (:data:`CONDITION_COLORS`), so SNL has the same colour in
every figure of every study, whichever conditions a figure happens to contain. Conditions and
factors use disjoint colours from the Okabe–Ito palette, which stays distinguishable with the
common forms of colour blindness; bars also carry a pattern so they do not rely on colour
alone.
"""

from __future__ import annotations

import copy
import json
from collections.abc import Hashable, Mapping, Sequence
from functools import cache
from typing import Any, Literal, overload

import numpy as np
import pandas as pd
import plotly.graph_objects as go

from analysis._checks import require_columns
from analysis.frames import TRIAL_STATUS_COMPLETED

__all__ = [
    "CONDITION_COLORS",
    "CONDITION_ORDER",
    "FACTOR_COLORS",
    "FALLBACK_COLORS",
    "condition_color",
    "condition_order",
    "correlation_heatmap",
    "factor_means_figure",
    "metric_distribution_figure",
    "metric_means_figure",
    "study_figures",
]

#: Order in which the reference paper reports the methods; HH (human-human) is the control.
CONDITION_ORDER: tuple[str, ...] = ("SNL", "TDP", "CADRL", "MB", "HH")

#: Fixed colour per known condition code (Okabe–Ito).
CONDITION_COLORS: dict[str, str] = {
    "SNL": "#0072B2",  # blue
    "TDP": "#009E73",  # bluish green
    "CADRL": "#D55E00",  # vermillion
    "MB": "#E69F00",  # orange
    "HH": "#000000",  # black: the human reference, not a robot method
}

#: Colours for any other condition code, assigned in order of appearance (Paul Tol "muted",
#: also colour-blind safe and disjoint from the colours above).
FALLBACK_COLORS: tuple[str, ...] = (
    "#332288",
    "#88CCEE",
    "#44AA99",
    "#117733",
    "#999933",
    "#DDCC77",
    "#CC6677",
    "#882255",
    "#AA4499",
)

#: Colour and bar pattern per RoSAS factor (the remaining Okabe–Ito colours).
FACTOR_COLORS: dict[str, str] = {
    "warmth": "#CC79A7",  # reddish purple
    "competence": "#56B4E9",  # sky blue
    "discomfort": "#F0E442",  # yellow, drawn with a dark outline
}
_FACTOR_PATTERNS: dict[str, str] = {"warmth": "", "competence": "/", "discomfort": "x"}
_OUTLINE = "#333333"
_TEMPLATE = "plotly_white"
_HEATMAP_COLORSCALE = "RdBu_r"

FigureDict = dict[str, Any]
"""A figure as plotly validates it: ``{"data": [trace, ...], "layout": {...}}``."""


@cache
def _template_json() -> str:
    """The contents of :data:`_TEMPLATE`, as a figure's ``layout.template`` holds them; as
    JSON, since parsing it again is a tenth of the cost of a deep copy."""
    import plotly.io as pio

    return json.dumps(pio.templates[_TEMPLATE].to_plotly_json())


@cache
def _colorscale(name: str) -> tuple[tuple[float, str], ...]:
    """A named plotly colour scale spelled out, as validation stores it in a trace."""
    from _plotly_utils.basevalidators import ColorscaleValidator

    scale = ColorscaleValidator("colorscale", "heatmap").validate_coerce(name)
    return tuple((float(at), str(color)) for at, color in scale)


@cache
def _subplot_layout(
    rows: int, cols: int, titles: tuple[str, ...], vertical_spacing: float
) -> dict[str, Any]:
    """The axes (domains, anchors) and title annotations of a grid of subplots, as
    :func:`plotly.subplots.make_subplots` lays them out (it alone knows its spacing rules)."""
    from plotly.subplots import make_subplots

    layout = make_subplots(
        rows=rows, cols=cols, subplot_titles=list(titles), vertical_spacing=vertical_spacing
    ).layout.to_plotly_json()
    layout.pop("template", None)
    return layout


def _figure_dict(data: list[dict[str, Any]], layout: dict[str, Any]) -> FigureDict:
    """A figure dict on the report's template (a copy: the caller may change it)."""
    return {"data": data, "layout": {**layout, "template": json.loads(_template_json())}}


def _title(text: str) -> dict[str, str]:
    return {"text": text}


def condition_order(codes: Sequence[Hashable] | pd.Series) -> list[Hashable]:
    """Conditions in display order: known codes as in :data:`CONDITION_ORDER`, then the rest.

    Parameters
    ----------
    codes : sequence or pandas.Series
        Condition codes, possibly repeated. A categorical Series keeps its category order
        (all categories, used or not).

    Returns
    -------
    list
        Each code once. Unknown codes follow the known ones in order of first appearance.

    Examples
    --------
    >>> from analysis.figures import condition_order
    >>> condition_order(["HH", "MB", "XYZ", "SNL", "MB"])
    ['SNL', 'MB', 'HH', 'XYZ']
    """
    if isinstance(codes, pd.Series) and isinstance(codes.dtype, pd.CategoricalDtype):
        return list(codes.cat.categories)
    unique = list(dict.fromkeys(c for c in codes if not pd.isna(c)))
    rank = {c: i for i, c in enumerate(CONDITION_ORDER)}
    known = sorted((c for c in unique if _key(c) in rank), key=lambda c: rank[_key(c)])
    return known + [c for c in unique if _key(c) not in rank]


def _key(code: Hashable) -> str:
    return str(code).upper()


def condition_color(code: Hashable, order: Sequence[Hashable] = CONDITION_ORDER) -> str:
    """Colour of a condition, stable across figures.

    Parameters
    ----------
    code : hashable
        Condition code. Known codes (:data:`CONDITION_COLORS`, case-insensitive) always get
        their fixed colour.
    order : sequence
        All condition codes of the study. An unknown code gets the fallback colour of its rank
        among the unknown codes of ``order`` (cycling through :data:`FALLBACK_COLORS`); a code
        not in ``order`` gets the next one after them. Pass the study's full list, not only
        the conditions of one figure, to keep colours consistent between figures.

    Returns
    -------
    str
        Hex colour.

    Examples
    --------
    >>> from analysis.figures import condition_color
    >>> condition_color("TDP")
    '#009E73'
    >>> condition_color("ORCA", order=["SNL", "ORCA", "DWA"])
    '#332288'
    >>> condition_color("DWA", order=["SNL", "ORCA", "DWA"])
    '#88CCEE'
    """
    key = _key(code)
    if key in CONDITION_COLORS:
        return CONDITION_COLORS[key]
    unknown = list(dict.fromkeys(c for c in order if _key(c) not in CONDITION_COLORS))
    rank = unknown.index(code) if code in unknown else len(unknown)
    return FALLBACK_COLORS[rank % len(FALLBACK_COLORS)]


def _resolve_order(
    values: pd.Series, condition_order_: Sequence[Hashable] | None
) -> list[Hashable]:
    if condition_order_ is not None:
        return list(condition_order_)
    return condition_order(values)


def _mean_se_bar(
    descr: pd.DataFrame,
    measure: str,
    *,
    by: str,
    order: Sequence[Hashable],
    digits: int,
    **bar: Any,
) -> dict[str, Any]:
    """A bar trace per condition of ``order``: the mean of ``measure``, its SE as error bar, n
    on hover.

    ``bar`` (name, marker, ...) goes into the trace as is; a condition without a row of
    ``measure`` gets no bar.
    """
    rows = descr[descr["metric"] == measure].set_index(by).reindex(order)
    se = rows["se"].to_numpy(dtype=float)
    n = rows["n"].to_numpy(dtype=float) if "n" in rows else np.full(len(order), np.nan)
    return {
        "type": "bar",
        "x": [str(c) for c in order],
        "y": rows["mean"].to_numpy(dtype=float),
        "error_y": {"type": "data", "array": se, "visible": True, "color": _OUTLINE},
        "customdata": np.column_stack([se, n]),
        "hovertemplate": (
            f"{measure}<br>%{{x}}: %{{y:.{digits}f}} ± %{{customdata[0]:.{digits}f}} (SE)"
            "<br>n = %{customdata[1]}<extra></extra>"
        ),
        **bar,
    }


def factor_means_figure(
    descr: pd.DataFrame,
    *,
    factors: Sequence[str] = ("warmth", "competence", "discomfort"),
    condition_order: Sequence[Hashable] | None = None,
    by: str = "condition",
) -> go.Figure:
    """Grouped bars of normalised factor means ± standard error per condition (Fig. 3).

    Parameters
    ----------
    descr : pandas.DataFrame
        Output of :func:`analysis.stats.descriptives` on the normalised (0..1) factor scores:
        columns ``metric``, ``by``, ``mean``, ``se`` (``n`` is shown on hover if present).
    factors : sequence of str
        Factors to draw, one bar per condition each, in this order.
    condition_order : sequence, optional
        Conditions on the x axis, in this order. Defaults to :func:`condition_order` of the
        conditions in ``descr``. Conditions with no data for a factor get no bar.
    by : str
        Column of ``descr`` with the condition.

    Returns
    -------
    plotly.graph_objects.Figure
        One ``Bar`` trace per factor (legend = factor), x = condition, y = mean, error bars =
        ``se``; y axis fixed to [0, 1].

    Examples
    --------
    >>> import pandas as pd
    >>> from analysis.figures import factor_means_figure
    >>> descr = pd.DataFrame(
    ...     {
    ...         "metric": ["warmth", "warmth", "competence", "competence"],
    ...         "condition": ["TDP", "HH", "TDP", "HH"],
    ...         "mean": [0.45, 0.8, 0.65, 0.85],
    ...         "se": [0.04, 0.03, 0.05, 0.02],
    ...     }
    ... )
    >>> fig = factor_means_figure(descr, factors=["warmth", "competence"])
    >>> [t.name for t in fig.data], list(fig.data[0].x)
    (['Warmth', 'Competence'], ['TDP', 'HH'])
    """
    return go.Figure(
        _factor_means_dict(descr, factors=factors, condition_order=condition_order, by=by)
    )


def _factor_means_dict(
    descr: pd.DataFrame,
    *,
    factors: Sequence[str],
    condition_order: Sequence[Hashable] | None,
    by: str,
) -> FigureDict:
    require_columns(descr, ["metric", by, "mean", "se"], name="descr")
    missing = [f for f in factors if f not in set(descr["metric"])]
    if missing:
        raise ValueError(f"factor(s) not in descr['metric']: {missing}")
    order = _resolve_order(descr[by], condition_order)
    bars = [
        _mean_se_bar(
            descr,
            factor,
            by=by,
            order=order,
            digits=2,
            name=factor.capitalize(),
            marker={
                "color": FACTOR_COLORS.get(factor.lower()),
                "line": {"color": _OUTLINE, "width": 1},
                "pattern": {"shape": _FACTOR_PATTERNS.get(factor.lower(), "")},
            },
        )
        for factor in factors
    ]
    return _figure_dict(
        bars,
        {
            "barmode": "group",
            "title": _title("RoSAS factors per condition (mean ± SE)"),
            "xaxis": {"title": _title("Condition")},
            "yaxis": {"title": _title("Normalised score"), "range": [0, 1]},
            "legend": {"title": _title("Factor")},
        },
    )


def metric_distribution_figure(
    trials: pd.DataFrame,
    metric: str,
    *,
    by: str = "condition",
    condition_order: Sequence[Hashable] | None = None,
) -> go.Figure:
    """Box plot with every observation of one metric, per condition.

    Parameters
    ----------
    trials : pandas.DataFrame
        One row per observation (e.g. trial), with columns ``by`` and ``metric``.
    metric : str
        Numeric column to plot.
    by : str
        Column with the condition.
    condition_order : sequence, optional
        Conditions in display order, and the study's condition list for colours
        (:func:`condition_color`). Defaults to :func:`condition_order` of ``trials[by]``.

    Returns
    -------
    plotly.graph_objects.Figure
        One ``Box`` trace per condition that has at least one non-missing value (e.g. no HH
        box for a robot metric), coloured by condition, with all points drawn beside the box.

    Examples
    --------
    >>> import pandas as pd
    >>> from analysis.figures import metric_distribution_figure
    >>> trials = pd.DataFrame(
    ...     {"condition": ["SNL", "SNL", "HH", "TDP"], "R_dist": [0.95, 0.97, None, 1.0]}
    ... )
    >>> fig = metric_distribution_figure(trials, "R_dist")
    >>> [(t.name, t.marker.color) for t in fig.data]
    [('SNL', '#0072B2'), ('TDP', '#009E73')]
    """
    return go.Figure(
        _metric_distribution_dict(trials, metric, by=by, condition_order=condition_order)
    )


def _metric_distribution_dict(
    trials: pd.DataFrame, metric: str, *, by: str, condition_order: Sequence[Hashable] | None
) -> FigureDict:
    require_columns(trials, [by, metric], name="trials")
    order = _resolve_order(trials[by], condition_order)
    values = trials[metric].astype("float64")
    boxes = []
    for code in order:
        y = values[(trials[by] == code).to_numpy()].dropna().to_numpy()
        if y.size == 0:
            continue
        color = condition_color(code, order)
        boxes.append(
            {
                "type": "box",
                "name": str(code),
                "y": y,
                "boxpoints": "all",
                "jitter": 0.4,
                "pointpos": 0,
                "marker": {"color": color, "size": 6, "opacity": 0.7},
                "line": {"color": color},
                "fillcolor": "rgba(0,0,0,0)",
                "hovertemplate": f"{code}: %{{y:.3f}}<extra></extra>",
            }
        )
    return _figure_dict(
        boxes,
        {
            "title": _title(f"{metric} per condition"),
            "xaxis": {"title": _title("Condition")},
            "yaxis": {"title": _title(metric)},
            "showlegend": False,
        },
    )


def metric_means_figure(
    descr: pd.DataFrame,
    *,
    metrics: Sequence[str],
    condition_order: Sequence[Hashable] | None = None,
    by: str = "condition",
    columns: int = 3,
) -> go.Figure:
    """Small multiples of metric means ± standard error per condition, one panel per metric.

    The robot-centered metrics have different ranges (a success ratio near 1, an extra-time
    ratio near 0.3), so each gets its own y axis; bars keep the condition's colour of
    :func:`condition_color` in every panel.

    Parameters
    ----------
    descr : pandas.DataFrame
        Output of :func:`analysis.stats.descriptives`: columns ``metric``, ``by``, ``mean``,
        ``se`` (``n`` is shown on hover if present).
    metrics : sequence of str
        Metrics to draw, one panel each, in this order; a metric without rows gets an empty
        panel (so the layout does not move as data arrive).
    condition_order : sequence, optional
        Conditions on each x axis, and the study's condition list for colours. Defaults to
        :func:`condition_order` of the conditions in ``descr``.
    by : str
        Column of ``descr`` with the condition.
    columns : int
        Panels per row.

    Returns
    -------
    plotly.graph_objects.Figure
        One ``Bar`` trace per metric (x = condition, y = mean, error bars = ``se``), each on
        its own subplot titled with the metric.

    Examples
    --------
    >>> import pandas as pd
    >>> from analysis.figures import metric_means_figure
    >>> descr = pd.DataFrame(
    ...     {
    ...         "metric": ["R_dist", "R_dist", "R_succ"],
    ...         "condition": ["SNL", "TDP", "SNL"],
    ...         "mean": [0.95, 0.9, 1.0],
    ...         "se": [0.01, 0.02, 0.0],
    ...     }
    ... )
    >>> fig = metric_means_figure(descr, metrics=["R_dist", "R_succ"])
    >>> [list(t.x) for t in fig.data]
    [['SNL', 'TDP'], ['SNL', 'TDP']]
    """
    return go.Figure(
        _metric_means_dict(
            descr, metrics=metrics, condition_order=condition_order, by=by, columns=columns
        )
    )


def _metric_means_dict(
    descr: pd.DataFrame,
    *,
    metrics: Sequence[str],
    condition_order: Sequence[Hashable] | None,
    by: str,
    columns: int,
) -> FigureDict:
    require_columns(descr, ["metric", by, "mean", "se"], name="descr")
    if not metrics:
        raise ValueError("metrics must name at least one metric")
    order = _resolve_order(descr[by], condition_order)
    rows = -(-len(metrics) // columns)
    cols = min(columns, len(metrics))
    layout = copy.deepcopy(_subplot_layout(rows, cols, tuple(metrics), 0.18 if rows > 1 else 0.1))
    colors = [condition_color(code, order) for code in order]
    bars = []
    for index, metric in enumerate(metrics):
        # make_subplots numbers its axes row by row (x, x2, x3, ...), as the panels go.
        suffix = "" if index == 0 else str(index + 1)
        bar = _mean_se_bar(
            descr,
            metric,
            by=by,
            order=order,
            digits=3,
            name=metric,
            marker={"color": colors, "line": {"color": _OUTLINE, "width": 1}},
            showlegend=False,
        )
        bars.append({**bar, "xaxis": f"x{suffix}", "yaxis": f"y{suffix}"})
    layout.update(title=_title("Robot-centered metrics per condition (mean ± SE)"), bargap=0.25)
    return _figure_dict(bars, layout)


def correlation_heatmap(
    corr_table: pd.DataFrame,
    *,
    value: str = "pearson_r",
    x_order: Sequence[str] | None = None,
    y_order: Sequence[str] | None = None,
) -> go.Figure:
    """Heatmap of correlations, robot metrics across, factors down (Table III).

    Parameters
    ----------
    corr_table : pandas.DataFrame
        Output of :func:`analysis.stats.correlation_table` (columns ``x``, ``y`` and
        ``value``).
    value : str
        Coefficient to show: ``"pearson_r"``, ``"spearman_rho"`` or ``"rm_r"``.
    x_order, y_order : sequence of str, optional
        Order of the columns (x) and rows (y); default: order of first appearance.

    Returns
    -------
    plotly.graph_objects.Figure
        One ``Heatmap`` trace with ``z[i][j]`` the coefficient of ``y_order[i]`` and
        ``x_order[j]``, colour range fixed to [-1, 1] on a diverging scale (blue negative,
        red positive, white 0) and each cell annotated with its value (empty when NaN).

    Examples
    --------
    >>> import pandas as pd
    >>> from analysis.figures import correlation_heatmap
    >>> table = pd.DataFrame(
    ...     {"x": ["R_haza", "R_dist"], "y": ["warmth", "warmth"], "pearson_r": [-0.7, 0.15]}
    ... )
    >>> fig = correlation_heatmap(table)
    >>> fig.data[0].z.tolist(), list(fig.data[0].x)
    ([[-0.7, 0.15]], ['R_haza', 'R_dist'])
    """
    return go.Figure(
        _correlation_heatmap_dict(corr_table, value=value, x_order=x_order, y_order=y_order)
    )


def _correlation_heatmap_dict(
    corr_table: pd.DataFrame,
    *,
    value: str,
    x_order: Sequence[str] | None,
    y_order: Sequence[str] | None,
) -> FigureDict:
    require_columns(corr_table, ["x", "y", value], name="corr_table")
    xs = list(x_order) if x_order is not None else list(dict.fromkeys(corr_table["x"]))
    ys = list(y_order) if y_order is not None else list(dict.fromkeys(corr_table["y"]))
    grid = corr_table.pivot_table(index="y", columns="x", values=value, aggfunc="first")
    z = grid.reindex(index=ys, columns=xs).to_numpy(dtype=float)
    text = [["" if np.isnan(v) else f"{v:.2f}" for v in row] for row in z]
    heatmap = {
        "type": "heatmap",
        "z": z,
        "x": xs,
        "y": ys,
        "zmin": -1,
        "zmax": 1,
        "zmid": 0,
        "colorscale": [list(step) for step in _colorscale(_HEATMAP_COLORSCALE)],
        "text": text,
        "texttemplate": "%{text}",
        "hovertemplate": "%{y} × %{x}: %{z:.3f}<extra></extra>",
        "colorbar": {"title": _title(value)},
    }
    return _figure_dict(
        [heatmap],
        {
            "title": _title(f"Correlation of robot-centered metrics with RoSAS factors ({value})"),
            "yaxis": {"autorange": "reversed"},
        },
    )


@overload
def study_figures(
    statistics: Mapping[str, Any],
    *,
    trials: pd.DataFrame | None = ...,
    as_dicts: Literal[False] = ...,
) -> dict[str, go.Figure]: ...
@overload
def study_figures(
    statistics: Mapping[str, Any], *, trials: pd.DataFrame | None = ..., as_dicts: Literal[True]
) -> dict[str, FigureDict]: ...
def study_figures(
    statistics: Mapping[str, Any],
    *,
    trials: pd.DataFrame | None = None,
    as_dicts: bool = False,
) -> dict[str, go.Figure] | dict[str, FigureDict]:
    """The report's plotly figures, built from the statistics document.

    Parameters
    ----------
    statistics : mapping
        Output of :func:`analysis.statistics.study_statistics`.
    trials : pandas.DataFrame, optional
        The trials frame; adds one distribution figure per metric (the statistics hold
        summaries only, not every trial).
    as_dicts : bool
        Give each figure as the dict plotly's validation makes of it (``Figure.to_dict()``,
        NumPy arrays included) without building a ``Figure``: the same figure at a fraction
        of the CPU, for a server that only sends it on as JSON.

    Returns
    -------
    dict of str to plotly.graph_objects.Figure (or figure dict)
        In display order:

        * ``factor_means``: Fig. 3, normalised factor means ± SE per condition
          (:func:`factor_means_figure`).
        * ``metric_means``: the robot-centered metrics' means ± SE per condition, one panel
          each (:func:`metric_means_figure`).
        * ``correlations_pearson``, ``correlations_rm``: Table III as heatmaps of Pearson r
          and the repeated-measures r (:func:`correlation_heatmap`).
        * ``distribution_<metric>``, with ``trials``: completed trials per condition
          (:func:`metric_distribution_figure`), for metrics with data.
    """
    order = list(statistics["conditions"])
    factors = list(statistics["factors"])
    out: dict[str, FigureDict] = {}
    # A table row without a value (no data yet for that cell) draws nothing; a figure with no
    # value at all is left out, so the page can say "No data yet" instead of empty axes.
    table_2 = pd.DataFrame(statistics["table_2"])
    if not table_2.empty:
        table_2 = table_2[table_2["mean"].notna()]
    if not table_2.empty:
        factor_rows = table_2[table_2["group"] == "factor"].assign(
            metric=lambda t: t["metric"].str.removesuffix("_norm")
        )
        if not factor_rows.empty:
            shown = [f for f in factors if f in set(factor_rows["metric"])]
            out["factor_means"] = _factor_means_dict(
                factor_rows, factors=shown, condition_order=order, by="condition"
            )
        metric_rows = table_2[table_2["group"] == "metric"]
        if not metric_rows.empty:
            out["metric_means"] = _metric_means_dict(
                metric_rows,
                metrics=list(statistics["metrics"]),
                condition_order=order,
                by="condition",
                columns=3,
            )
    table_3 = pd.DataFrame(statistics["table_3"])
    if not table_3.empty:
        table_3 = table_3.assign(y=table_3["y"].str.removesuffix("_norm"))
        for key, value in (("correlations_pearson", "pearson_r"), ("correlations_rm", "rm_r")):
            if table_3[value].isna().all():
                continue
            out[key] = _correlation_heatmap_dict(
                table_3.astype({value: float}),
                value=value,
                x_order=list(statistics["metrics"]),
                y_order=factors,
            )
    if trials is not None:
        completed = trials[trials["status"] == TRIAL_STATUS_COMPLETED]
        for metric in statistics["metrics"]:
            if metric in completed and completed[metric].notna().any():
                out[f"distribution_{metric}"] = _metric_distribution_dict(
                    completed, metric, by="condition", condition_order=order
                )
    if as_dicts:
        return out
    return {name: go.Figure(figure) for name, figure in out.items()}
