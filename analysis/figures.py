"""Plotly figures for study results.

Every function returns a :class:`plotly.graph_objects.Figure` built from a tidy DataFrame
(usually the output of :mod:`analysis.stats`); none of them shows or saves anything, so the
server can embed the figure as JSON and a notebook can call ``fig.show()``.
:func:`study_figures` draws them all from the statistics document
(:func:`analysis.statistics.study_statistics`): the report's figures and the live page's.

Colours are fixed per condition code (:data:`CONDITION_COLORS`), so SNL has the same colour in
every figure of every study, whichever conditions a figure happens to contain. Conditions and
factors use disjoint colours from the Okabe–Ito palette, which stays distinguishable with the
common forms of colour blindness; bars also carry a pattern so they do not rely on colour
alone.
"""

from __future__ import annotations

from collections.abc import Hashable, Mapping, Sequence
from typing import Any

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
) -> go.Bar:
    """A bar per condition of ``order``: the mean of ``measure``, its SE as error bar, n on hover.

    ``bar`` (name, marker, ...) goes to :class:`plotly.graph_objects.Bar` as is; a condition
    without a row of ``measure`` gets no bar.
    """
    rows = descr[descr["metric"] == measure].set_index(by).reindex(order)
    se = rows["se"].to_numpy(dtype=float)
    n = rows["n"].to_numpy(dtype=float) if "n" in rows else np.full(len(order), np.nan)
    return go.Bar(
        x=[str(c) for c in order],
        y=rows["mean"].to_numpy(dtype=float),
        error_y={"type": "data", "array": se, "visible": True, "color": _OUTLINE},
        customdata=np.column_stack([se, n]),
        hovertemplate=(
            f"{measure}<br>%{{x}}: %{{y:.{digits}f}} ± %{{customdata[0]:.{digits}f}} (SE)"
            "<br>n = %{customdata[1]}<extra></extra>"
        ),
        **bar,
    )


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
    require_columns(descr, ["metric", by, "mean", "se"], name="descr")
    missing = [f for f in factors if f not in set(descr["metric"])]
    if missing:
        raise ValueError(f"factor(s) not in descr['metric']: {missing}")
    order = _resolve_order(descr[by], condition_order)
    fig = go.Figure()
    for factor in factors:
        fig.add_trace(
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
        )
    fig.update_layout(
        barmode="group",
        template="plotly_white",
        title="RoSAS factors per condition (mean ± SE)",
        xaxis_title="Condition",
        yaxis={"title": "Normalised score", "range": [0, 1]},
        legend_title_text="Factor",
    )
    return fig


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
    require_columns(trials, [by, metric], name="trials")
    order = _resolve_order(trials[by], condition_order)
    values = trials[metric].astype("float64")
    fig = go.Figure()
    for code in order:
        y = values[(trials[by] == code).to_numpy()].dropna().to_numpy()
        if y.size == 0:
            continue
        color = condition_color(code, order)
        fig.add_trace(
            go.Box(
                name=str(code),
                y=y,
                boxpoints="all",
                jitter=0.4,
                pointpos=0,
                marker={"color": color, "size": 6, "opacity": 0.7},
                line={"color": color},
                fillcolor="rgba(0,0,0,0)",
                hovertemplate=f"{code}: %{{y:.3f}}<extra></extra>",
            )
        )
    fig.update_layout(
        template="plotly_white",
        title=f"{metric} per condition",
        xaxis_title="Condition",
        yaxis_title=metric,
        showlegend=False,
    )
    return fig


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
    from plotly.subplots import make_subplots  # only this figure needs it

    require_columns(descr, ["metric", by, "mean", "se"], name="descr")
    if not metrics:
        raise ValueError("metrics must name at least one metric")
    order = _resolve_order(descr[by], condition_order)
    rows = -(-len(metrics) // columns)
    fig = make_subplots(
        rows=rows,
        cols=min(columns, len(metrics)),
        subplot_titles=list(metrics),
        vertical_spacing=0.18 if rows > 1 else 0.1,
    )
    colors = [condition_color(code, order) for code in order]
    for index, metric in enumerate(metrics):
        fig.add_trace(
            _mean_se_bar(
                descr,
                metric,
                by=by,
                order=order,
                digits=3,
                name=metric,
                marker={"color": colors, "line": {"color": _OUTLINE, "width": 1}},
                showlegend=False,
            ),
            row=index // columns + 1,
            col=index % columns + 1,
        )
    fig.update_layout(
        template="plotly_white",
        title="Robot-centered metrics per condition (mean ± SE)",
        bargap=0.25,
    )
    return fig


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
    require_columns(corr_table, ["x", "y", value], name="corr_table")
    xs = list(x_order) if x_order is not None else list(dict.fromkeys(corr_table["x"]))
    ys = list(y_order) if y_order is not None else list(dict.fromkeys(corr_table["y"]))
    grid = corr_table.pivot_table(index="y", columns="x", values=value, aggfunc="first")
    z = grid.reindex(index=ys, columns=xs).to_numpy(dtype=float)
    text = [["" if np.isnan(v) else f"{v:.2f}" for v in row] for row in z]
    fig = go.Figure(
        go.Heatmap(
            z=z,
            x=xs,
            y=ys,
            zmin=-1,
            zmax=1,
            zmid=0,
            colorscale="RdBu_r",
            text=text,
            texttemplate="%{text}",
            hovertemplate="%{y} × %{x}: %{z:.3f}<extra></extra>",
            colorbar={"title": {"text": value}},
        )
    )
    fig.update_layout(
        template="plotly_white",
        title=f"Correlation of robot-centered metrics with RoSAS factors ({value})",
        yaxis={"autorange": "reversed"},
    )
    return fig


def study_figures(
    statistics: Mapping[str, Any], *, trials: pd.DataFrame | None = None
) -> dict[str, go.Figure]:
    """The report's plotly figures, built from the statistics document.

    Parameters
    ----------
    statistics : mapping
        Output of :func:`analysis.statistics.study_statistics`.
    trials : pandas.DataFrame, optional
        The trials frame; adds one distribution figure per metric (the statistics hold
        summaries only, not every trial).

    Returns
    -------
    dict of str to plotly.graph_objects.Figure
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
    out: dict[str, go.Figure] = {}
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
            out["factor_means"] = factor_means_figure(
                factor_rows, factors=shown, condition_order=order
            )
        metric_rows = table_2[table_2["group"] == "metric"]
        if not metric_rows.empty:
            out["metric_means"] = metric_means_figure(
                metric_rows, metrics=list(statistics["metrics"]), condition_order=order
            )
    table_3 = pd.DataFrame(statistics["table_3"])
    if not table_3.empty:
        table_3 = table_3.assign(y=table_3["y"].str.removesuffix("_norm"))
        for key, value in (("correlations_pearson", "pearson_r"), ("correlations_rm", "rm_r")):
            if table_3[value].isna().all():
                continue
            out[key] = correlation_heatmap(
                table_3.astype({value: float}),
                value=value,
                x_order=list(statistics["metrics"]),
                y_order=factors,
            )
    if trials is not None:
        completed = trials[trials["status"] == TRIAL_STATUS_COMPLETED]
        for metric in statistics["metrics"]:
            if metric in completed and completed[metric].notna().any():
                out[f"distribution_{metric}"] = metric_distribution_figure(
                    completed, metric, condition_order=order
                )
    return out
