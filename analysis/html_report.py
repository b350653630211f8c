"""The statistics document as HTML: a self-contained report and the live page's tables.

:func:`to_html` renders the output of :func:`analysis.statistics.study_statistics` as one
offline page with the figures of :func:`analysis.figures.study_figures` (plotly.js inlined
once, nothing fetched from the network); :func:`html_tables` gives the same tables as
fragments, which the live results page swaps in as data arrive.

The report embeds plotly.js's *cartesian* partial bundle (bar, box, heatmap and the other 2-D
traces: all the report draws), gzipped and base64-encoded, once: 0.66 MB instead of the full
4.8 MB bundle, so a report stays under 1 MB. The page unpacks it with the browser's
``DecompressionStream`` (Chrome/Edge 80, Firefox 113, Safari 16.4 and later) and then draws
each figure from its JSON. The bundle (``analysis/vendor/``, MIT, see its licence beside it)
is the same plotly.js version as the one plotly.py ships; a test keeps the two equal.
"""

from __future__ import annotations

import base64
import html
import json
import re
from collections.abc import Callable, Iterable, Mapping, Sequence
from functools import cache
from typing import Any

import numpy as np
import pandas as pd
import plotly.graph_objects as go

from analysis import PLOTLY_BUNDLE
from analysis._format import display_name, integer, number, p_value
from analysis.figures import study_figures
from analysis.statistics import STATISTICS_SCHEMA

__all__ = [
    "DESCRIPTIVE_SECTIONS",
    "PLOTLY_BUNDLE",
    "html_descriptive_tables",
    "html_tables",
    "to_html",
]

_FIGURE_CONFIG = {"displaylogo": False, "responsive": True}
# Unpacks the embedded plotly.js, runs it, then draws every figure from its JSON.
_PLOTLY_LOADER = """
(async () => {
  const packed = document.getElementById("plotly-js").textContent.trim();
  const bytes = Uint8Array.from(atob(packed), (c) => c.charCodeAt(0));
  const unpacked = new Blob([bytes]).stream().pipeThrough(new DecompressionStream("gzip"));
  const plotly = document.createElement("script");
  plotly.textContent = await new Response(unpacked).text();
  document.head.appendChild(plotly);
  for (const holder of document.querySelectorAll("script[data-figure-for]")) {
    const figure = JSON.parse(holder.textContent);
    Plotly.newPlot(holder.dataset.figureFor, figure.data, figure.layout, FIGURE_CONFIG);
  }
})();
""".replace("FIGURE_CONFIG", json.dumps(_FIGURE_CONFIG))

_HEX64 = re.compile(r"^[0-9a-f]{64}$")

_CSS = """
body { font: 15px/1.5 system-ui, sans-serif; margin: 2rem auto; max-width: 72rem; padding: 0 1rem;
       color: #222; }
h1 { margin-bottom: .2rem; } h2 { margin-top: 2.5rem; border-bottom: 1px solid #ccc; }
table { border-collapse: collapse; margin: .8rem 0; font-variant-numeric: tabular-nums; }
th, td { padding: .25rem .6rem; border-bottom: 1px solid #e3e3e3; text-align: right; }
th:first-child, td:first-child, td.text, th.text { text-align: left; }
thead th { border-bottom: 2px solid #555; }
.banner { background: #fff3cd; border: 1px solid #c9a227; padding: .6rem 1rem; font-weight: 600; }
.meta { color: #555; } code { font-size: 90%; } .note { color: #666; font-size: 90%; }
nav ol { columns: 2; }
.table-2 .mean { font-weight: 600; }
.table-2 .detail { display: block; font-size: 0.8em; color: #555; }
.caveats { background: #fdf0e6; border: 1px solid #d08a4c; padding: .4rem 1rem; }
"""


def to_html(
    statistics: Mapping[str, Any],
    *,
    title: str,
    protocol_sha256: str | None,
    trials: pd.DataFrame | None = None,
) -> str:
    """A self-contained HTML report of :func:`study_statistics` output, figures included.

    Parameters
    ----------
    statistics : mapping
        Output of :func:`analysis.statistics.study_statistics`.
    title : str
        Page title, e.g. the study's name.
    protocol_sha256 : str or None
        SHA-256 (64 lowercase hex digits) of the study protocol, printed so the report can be
        matched to its protocol; None prints "not given".
    trials : pandas.DataFrame, optional
        Adds the metric distribution figures (see :func:`analysis.figures.study_figures`).

    Returns
    -------
    str
        One HTML document: the small-sample caveats (under the title, when there are any),
        the sample, the missing-data policy, reliability, Fig. 3, Tables I-III with the
        within-subject tests, planning and data-quality flags.
        plotly.js (its cartesian bundle, gzipped) is inlined once, the figures as JSON;
        nothing is loaded from the network, so the file opens offline.

    Raises
    ------
    ValueError
        If ``protocol_sha256`` is not 64 lowercase hex digits.
    """
    if protocol_sha256 is not None and not _HEX64.match(protocol_sha256):
        raise ValueError("protocol_sha256 must be 64 lowercase hexadecimal digits")
    figs = study_figures(statistics, trials=trials)
    embedded = _embedded_figures(figs)
    s = statistics
    tables = html_tables(s)
    sections: list[tuple[str, str, str]] = [
        ("sample", "Sample", tables["sample"]),
        ("missing-data", "Missing data and n", tables["missing-data"]),
        ("reliability", "Reliability", tables["reliability"]),
        ("figure-3", "Factor means (Fig. 3)", embedded.get("factor_means", _empty())),
        ("metric-means", "Robot-centered metrics", embedded.get("metric_means", _empty())),
        ("table-1", "Table I: one-way ANOVA", tables["table-1"]),
        ("rm-anova", "Repeated-measures ANOVA", tables["rm-anova"]),
        ("friedman", "Friedman test", tables["friedman"]),
        ("posthoc", "Post-hoc comparisons (Holm)", tables["posthoc"]),
        ("mixed-models", "Linear mixed models", tables["mixed-models"]),
        ("table-2", "Table II: descriptives", tables["table-2"]),
        (
            "table-3",
            "Table III: correlations",
            tables["table-3"]
            + embedded.get("correlations_pearson", "")
            + embedded.get("correlations_rm", ""),
        ),
    ]
    distributions = "".join(v for k, v in embedded.items() if k.startswith("distribution_"))
    if distributions:
        sections.append(("distributions", "Metric distributions", distributions))
    sections += [
        ("planning", "Planning: participants for the target power", tables["planning"]),
        ("quality", "Data quality", tables["quality"]),
    ]
    banner = (
        f'<p class="banner">Synthetic data. {html.escape(_SYNTHETIC_BANNER)}</p>'
        if s.get("synthetic")
        else ""
    )
    sha = f"<code>{protocol_sha256}</code>" if protocol_sha256 else "not given"
    nav = "".join(f'<li><a href="#{key}">{html.escape(name)}</a></li>' for key, name, _ in sections)
    body = "".join(
        f'<section id="{key}"><h2>{html.escape(name)}</h2>{content}</section>'
        for key, name, content in sections
    )
    return (
        '<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
        '<meta name="viewport" content="width=device-width, initial-scale=1">\n'
        f"<title>{html.escape(title)}</title>\n<style>{_CSS}</style>\n</head>\n<body>\n"
        f"<header><h1>{html.escape(title)}</h1>"
        f'<p class="meta">Protocol SHA-256: {sha} &middot; {html.escape(STATISTICS_SCHEMA)} '
        f"&middot; {s['n']['participants']} participants</p>{banner}{_html_caveats(s)}"
        "</header>\n"
        f"<nav><ol>{nav}</ol></nav>\n{body}\n{_plotly_script() if embedded else ''}"
        "</body>\n</html>\n"
    )


def html_tables(statistics: Mapping[str, Any]) -> dict[str, str]:
    """The report's tables as HTML fragments, keyed by section.

    The live results page swaps these fragments in place as data arrive, and :func:`to_html`
    assembles the same fragments into the report, so the two never disagree.

    Parameters
    ----------
    statistics : mapping
        Output of :func:`analysis.statistics.study_statistics`.

    Returns
    -------
    dict of str to str
        ``sample``, ``missing-data``, ``alpha`` (Cronbach's alpha per factor),
        ``reliability`` (that, per condition, and item-total correlations), ``table-1``,
        ``rm-anova``, ``friedman``, ``posthoc``, ``mixed-models``, ``table-2``, ``table-3``,
        ``planning``, ``quality``: each an HTML fragment (a table, a list, or a "No data
        yet." note), every value escaped. Every table shows its n; an alpha that cannot be
        read yet carries its caveat (a Note column, or a dagger and the note under the short
        table).
    """
    s = statistics
    descriptive = html_descriptive_tables(s)
    return {
        "sample": descriptive["sample"],
        "missing-data": _html_list(s["missing_data"]) + _html_counts(s) + _html_caveats(s),
        "alpha": _html_alpha_short(s),
        "reliability": _html_reliability(s),
        "table-1": _html_table_1(s),
        "rm-anova": _html_rm_anova(s),
        "friedman": _html_friedman(s),
        "posthoc": _html_posthoc(s),
        "mixed-models": _html_mixed_models(s),
        "table-2": descriptive["table-2"],
        "table-3": _html_table_3(s),
        "planning": _html_planning(s),
        "quality": _html_quality(s),
    }


#: The sections of :func:`html_tables` that :func:`analysis.statistics.descriptive_statistics`
#: alone fills (the live page shows them at once after a change, the rest when computed).
DESCRIPTIVE_SECTIONS = ("sample", "table-2")


def html_descriptive_tables(statistics: Mapping[str, Any]) -> dict[str, str]:
    """The :data:`DESCRIPTIVE_SECTIONS` of :func:`html_tables`, from the keys
    :func:`analysis.statistics.descriptive_statistics` gives (``sample``, ``conditions``,
    ``table_2``)."""
    return {"sample": _html_sample(statistics), "table-2": _html_table_2(statistics)}


_SYNTHETIC_BANNER = (
    "These participants were invented by hcbench's generator to show what the report looks "
    "like; the condition means are calibrated to the reference paper. Do not cite them."
)


MAX_BOX_POINTS = 1000
"""Above this many observations a box is drawn from its quartiles, without its points: 4,000
points per box took 0.2 MB per figure at 2,000 participants."""


def _summarised_boxes(fig: go.Figure) -> go.Figure:
    """``fig`` with every box of more than :data:`MAX_BOX_POINTS` observations replaced by the
    same box drawn from its statistics: quartiles by linear interpolation (NumPy's default,
    R's type 7), whiskers to the furthest observation within 1.5 IQR as plotly draws them, the
    mean; its points are not drawn."""
    if not any(t.type == "box" and t.y is not None and len(t.y) > MAX_BOX_POINTS for t in fig.data):
        return fig
    fig = go.Figure(fig)
    for trace in fig.data:
        if trace.type != "box" or trace.y is None or len(trace.y) <= MAX_BOX_POINTS:
            continue
        y = np.asarray(trace.y, dtype=float)
        y = y[~np.isnan(y)]
        q1, median, q3 = np.percentile(y, [25, 50, 75])
        low, high = q1 - 1.5 * (q3 - q1), q3 + 1.5 * (q3 - q1)
        trace.update(
            y=None,
            x=[trace.name],
            q1=[q1],
            median=[median],
            q3=[q3],
            lowerfence=[y[y >= low].min()],
            upperfence=[y[y <= high].max()],
            mean=[y.mean()],
            boxpoints=False,
            hovertemplate=None,
            hoverinfo="y",
        )
    return fig


def _embedded_figures(figs: Mapping[str, go.Figure]) -> dict[str, str]:
    """Each figure as an empty div and its JSON, which the loader draws once plotly.js is in."""
    out = {}
    for name, fig in figs.items():
        fig = _summarised_boxes(fig)
        # plotly's JSON writes "<" and "/" as \u escapes: no name can end the script early.
        data = fig.to_json()
        out[name] = (
            f'<div id="figure-{name}" class="figure"></div>'
            f'<script type="application/json" data-figure-for="figure-{name}">{data}</script>'
        )
    return out


@cache
def _plotly_script() -> str:
    """plotly.js, gzipped and base64-encoded, and the script that unpacks it and draws."""
    packed = base64.b64encode(PLOTLY_BUNDLE.read_bytes()).decode("ascii")
    return (
        f'<script type="application/gzip+base64" id="plotly-js">{packed}</script>\n'
        f"<script>{_PLOTLY_LOADER}</script>\n"
    )


_Column = tuple[str, str, Callable[[Any], str]]


def _html_table(rows: Iterable[Mapping[str, Any]], columns: Sequence[_Column]) -> str:
    rows = list(rows)
    if not rows:
        return _empty()
    head = "".join(f"<th>{html.escape(header)}</th>" for _, header, _ in columns)
    body = "".join(
        "<tr>"
        + "".join(f"<td>{html.escape(render(row.get(key)))}</td>" for key, _, render in columns)
        + "</tr>"
        for row in rows
    )
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def _empty() -> str:
    return '<p class="note">No data yet.</p>'


def _html_list(items: Iterable[str]) -> str:
    return "<ul>" + "".join(f"<li>{html.escape(i)}</li>" for i in items) + "</ul>"


def _html_caveats(s: Mapping[str, Any]) -> str:
    """The document's small-sample caveats as a highlighted list; empty when there are none."""
    caveats = s.get("caveats") or []
    if not caveats:
        return ""
    return (
        '<div class="caveats" data-caveats><strong>Small samples.</strong>'
        + _html_list(caveats)
        + "</div>"
    )


def _html_counts(s: Mapping[str, Any]) -> str:
    n = s["n"]
    excluded = ", ".join(f"{k}: {v}" for k, v in n["trials_excluded"].items()) or "none"
    return _html_list(
        [
            f"{n['participants']} participants, {n['responses']} questionnaire responses "
            f"({n['answers']} answers).",
            f"{n['trials']} trials, {n['trials_completed']} completed "
            f"({n['trials_robot_completed']} with a robot); not analysed: {excluded}.",
        ]
    )


def _html_sample(s: Mapping[str, Any]) -> str:
    sample = s["sample"]
    age = sample["age"]
    genders = ", ".join(f"{k}: {v}" for k, v in sample["gender"].items()) or "none given"
    status = ", ".join(f"{k}: {v}" for k, v in sample["status"].items())
    age_text = (
        f"M = {number(age['mean'], 1)}, SD = {number(age['sd'], 1)}, "
        f"range {number(age['min'], 0)}-{number(age['max'], 0)} (n = {age['n']})"
        if age["n"]
        else "not given"
    )
    return _html_list(
        [
            f"N = {sample['n']} ({status}).",
            f"Gender: {genders}; not given: {sample['gender_n_missing']}.",
            f"Age: {age_text}; not given: {age['n_missing']}.",
        ]
    )


def _html_reliability(s: Mapping[str, Any]) -> str:
    rel = s["reliability"]
    alpha_columns = _alpha_columns()
    per_condition = [("condition", "Condition", str), *alpha_columns[1:]]
    item_columns: list[_Column] = [
        ("factor", "Factor", display_name),
        ("item", "Item", str),
        ("r_item_rest", "r item-rest", number),
        ("alpha_if_deleted", "α if deleted", number),
        ("n", "n", integer),
    ]
    return (
        _html_table(rel["alpha"], alpha_columns)
        + "<h3>Per condition</h3>"
        + _html_table(rel["alpha_by_condition"], per_condition)
        + "<h3>Item-total correlations</h3>"
        + _html_table(rel["item_total"], item_columns)
    )


def _html_alpha_short(s: Mapping[str, Any]) -> str:
    """Alpha per factor in four narrow columns, for a dashboard card; a dagger marks an alpha
    with a caveat, and the caveats follow the table."""
    rows = [
        {
            **row,
            "alpha_text": number(row.get("alpha")) + (" †" if row.get("note") else ""),
            "ci": f"[{number(row.get('ci_low'))}, {number(row.get('ci_high'))}]",
        }
        for row in s["reliability"]["alpha"]
    ]
    columns: list[_Column] = [
        ("factor", "Factor", display_name),
        ("alpha_text", "α", str),
        ("ci", "95% CI", str),
        ("n_responses", "n", integer),
    ]
    notes = [f"† {display_name(row['factor'])}: {row['note']}." for row in rows if row.get("note")]
    methods = list(dict.fromkeys(row["ci_method"] for row in rows if row.get("ci_method")))
    shown = (
        f'<p class="note" data-ci-method>95% CI: {html.escape("; ".join(methods))}.</p>'
        if methods
        else ""
    )
    caveats = (
        f'<ul class="caveats" data-caveats>{"".join(f"<li>{html.escape(n)}</li>" for n in notes)}'
        "</ul>"
        if notes
        else ""
    )
    return _html_table(rows, columns) + shown + caveats


def _alpha_columns() -> list[_Column]:
    return [
        ("instrument", "Instrument", str),
        ("factor", "Factor", display_name),
        ("alpha", "Cronbach's α", number),
        ("ci_low", "95% CI low", number),
        ("ci_high", "95% CI high", number),
        ("ci_method", "CI method", _text),
        ("n_responses", "Responses", integer),
        ("n_items", "Items", integer),
        ("note", "Note", _text),
    ]


def _html_table_1(s: Mapping[str, Any]) -> str:
    return _html_table(
        s["table_1"],
        [
            ("metric", "Metric", display_name),
            ("sum_sq", "Sum Sq", number),
            ("df_between", "df", integer),
            ("df_within", "df error", integer),
            ("F", "F", number),
            ("p", "p", _p),
            ("eta2", "η²", number),
            ("n", "n", integer),
            ("note", "Note", _text),
        ],
    )


def _html_rm_anova(s: Mapping[str, Any]) -> str:
    return _html_table(
        s["rm_anova"],
        [
            ("metric", "Metric", display_name),
            ("F", "F", number),
            ("df1", "df1", integer),
            ("df2", "df2", integer),
            ("p", "p", _p),
            ("eps_gg", "ε GG", number),
            ("p_gg", "p GG", _p),
            ("sphericity", "Sphericity", _yes_no),
            ("p_mauchly", "p Mauchly", _p),
            ("np2", "ηp²", number),
            ("n_subjects", "n", integer),
            ("note", "Note", _text),
        ],
    )


def _html_friedman(s: Mapping[str, Any]) -> str:
    return _html_table(
        s["friedman"],
        [
            ("metric", "Metric", display_name),
            ("Q", "Q", number),
            ("df", "df", integer),
            ("p", "p", _p),
            ("W", "Kendall's W", number),
            ("n_subjects", "n", integer),
            ("note", "Note", _text),
        ],
    )


def _html_posthoc(s: Mapping[str, Any]) -> str:
    columns: list[_Column] = [
        ("metric", "Metric", display_name),
        ("A", "A", str),
        ("B", "B", str),
        ("statistic", "Statistic", number),
        ("p_unc", "p", _p),
        ("p_adj", "p Holm", _p),
        ("effect_size", "Effect size", number),
        ("effect_size_type", "Type", _text),
        ("n", "n", integer),
        ("note", "Note", _text),
    ]
    return (
        "<h3>Paired t-tests</h3>"
        + _html_table(s["posthoc"]["paired_t"], columns)
        + "<h3>Wilcoxon signed-rank tests</h3>"
        + _html_table(s["posthoc"]["wilcoxon"], columns)
    )


def _html_mixed_models(s: Mapping[str, Any]) -> str:
    """A row per measure (LRT, an EMM with its CI per condition), then the contrasts."""
    models = s.get("mixed_models") or []
    if not models:
        return _empty()
    conditions = [
        c for c in s["conditions"] if any(e["condition"] == c for m in models for e in m["emmeans"])
    ]
    rows = [{**m, "lrt": m, **{f"emm:{e['condition']}": e for e in m["emmeans"]}} for m in models]
    columns: list[_Column] = [
        ("measure", "Measure", display_name),
        ("unit", "Unit", _text),
        ("n_obs", "n obs", integer),
        ("n_participants", "n participants", integer),
        ("lrt", "χ² (df)", _chi2),
        ("lrt_p", "p", _p),
        *((f"emm:{c}", f"{c} [95% CI]", _estimate_ci) for c in conditions),
        ("note", "Note", _text),
    ]
    contrasts = [{"measure": m["measure"], **c} for m in models for c in m["contrasts"]]
    return (
        '<p class="note">Condition as a fixed effect, a random intercept per participant '
        "(metrics: per robot trial, the scenario as a fixed effect; factors: per response). "
        "Likelihood-ratio test of the condition from ML fits; estimated marginal means and "
        "contrasts from the REML fit (normal 95% CI). Participants missing a condition are "
        "kept.</p>"
        + _html_table(rows, columns)
        + "<h3>Pairwise contrasts (Holm within each measure)</h3>"
        + _html_table(
            contrasts,
            [
                ("measure", "Measure", display_name),
                ("a", "A", str),
                ("b", "B", str),
                ("estimate", "A − B", number),
                ("se", "SE", number),
                ("z", "z", number),
                ("p", "p", _p),
                ("p_holm", "p Holm", _p),
            ],
        )
    )


def _chi2(model: Any) -> str:
    if model is None or model.get("lrt_chi2") is None:
        return "--"
    return f"{number(model['lrt_chi2'], 2)} ({integer(model['lrt_df'])})"


def _estimate_ci(emm: Any) -> str:
    if emm is None or emm.get("estimate") is None:
        return "--"
    return f"{number(emm['estimate'])} [{number(emm['ci_low'])}, {number(emm['ci_high'])}]"


def _html_table_2(s: Mapping[str, Any]) -> str:
    """The paper's layout: one row per measure, one column per condition."""
    rows = s["table_2"]
    if not any(r.get("mean") is not None for r in rows):
        return _empty()
    conditions = [c for c in s["conditions"] if any(r["condition"] == c for r in rows)]
    cells = {(r["metric"], r["condition"]): r for r in rows}
    head = "<th>Measure</th>" + "".join(f"<th>{html.escape(c)}</th>" for c in conditions)
    body = ""
    for metric in dict.fromkeys(r["metric"] for r in rows):
        body += f"<tr><th>{html.escape(display_name(metric))}</th>"
        for condition in conditions:
            cell = cells.get((metric, condition))
            if cell is None or cell.get("mean") is None:
                body += '<td class="none">—</td>'
                continue
            detail = (
                f"SD {number(cell.get('sd'))} · SE {number(cell.get('se'))} "
                f"· n {integer(cell.get('n'))}"
            )
            body += (
                f'<td><span class="mean">{html.escape(number(cell["mean"]))}</span>'
                f'<span class="detail">{html.escape(detail)}</span></td>'
            )
        body += "</tr>"
    return f'<table class="table-2"><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>'


_TABLE_3_UNITS = {
    "block": "One row per block (participant × robot condition), the unit the questionnaire "
    "measures: each robot metric is averaged over the block's completed trials; n counts blocks.",
    "trial": "One row per completed robot trial (trial level, on request): each block's "
    "questionnaire score is repeated on its trials, so n counts trials and overstates the "
    "evidence.",
}


def _html_table_3(s: Mapping[str, Any]) -> str:
    unit = str(s.get("table_3_unit", "trial"))  # documents made before the unit was reported
    caption = (
        f'<p class="note" data-unit="{html.escape(unit)}">'
        f"{html.escape(_TABLE_3_UNITS.get(unit, unit))}</p>"
    )
    table = _html_table(
        s["table_3"],
        [
            ("x", "Metric", display_name),
            ("y", "Factor", display_name),
            ("unit", "Unit", _text),
            ("n", "n", integer),
            ("pearson_r", "Pearson r", number),
            ("pearson_p", "p", _p),
            ("spearman_rho", "Spearman ρ", number),
            ("spearman_p", "p", _p),
            ("rm_r", "rm r", number),
            ("rm_p", "p", _p),
            ("rm_dof", "rm df", integer),
            ("note", "Note", _text),
        ],
    )
    return caption + table if s["table_3"] else table


def _html_planning(s: Mapping[str, Any]) -> str:
    plan = s["planning"]
    headline = (
        f"<p><strong>{plan['n_required_max']}</strong> participants give "
        f"{plan['power']:.0%} power (alpha {plan['alpha']}) for every questionnaire factor.</p>"
        if plan["n_required_max"] is not None
        else '<p class="note">No factor has an effect size to plan with yet.</p>'
    )
    return (
        headline
        + f'<p class="note">{html.escape(plan["note"])}</p>'
        + _html_table(
            plan["rows"],
            [
                ("metric", "Metric", display_name),
                ("np2", "ηp²", number),
                ("np2_source", "Source", _text),
                ("n_subjects", "n now", integer),
                ("n_conditions", "Conditions", integer),
                ("epsilon", "ε", number),
                ("n_required", "n required", integer),
                ("note", "Note", _text),
            ],
        )
    )


def _html_quality(s: Mapping[str, Any]) -> str:
    quality = s["quality"]
    counts = quality["counts"]
    summary = _html_list(f"{display_name(kind)}: {count}" for kind, count in counts.items())
    thresholds = _html_minimum_times(quality.get("minimum_times") or [])
    return (
        summary
        + thresholds
        + _html_table(
            quality["flags"],
            [
                ("kind", "Check", display_name),
                ("participant", "Participant", _text),
                ("condition", "Condition", _text),
                ("block_index", "Block", _block),
                ("entity", "Id", str),
                ("reason", "Reason", str),
            ],
        )
    )


def _html_minimum_times(rows: Sequence[Mapping[str, Any]]) -> str:
    """The shortest task times the time checks compare with, one line per scenario."""
    if not rows:
        return ""
    lines = [
        f"{row['scenario']}: participant {number(row['human_route_m'], 1)} m at "
        f"{row['human_speed_max_mps']:g} m/s = {number(row['human_min_s'], 1)} s; robot "
        f"{number(row['robot_route_m'], 1)} m at v_max {row['robot_v_max_mps']:g} m/s = "
        f"{number(row['robot_min_s'], 1)} s"
        for row in rows
    ]
    return (
        '<p class="note">Shortest task times the protocol allows (route over top speed); '
        "faster times are flagged:</p>" + _html_list(lines)
    )


# --------------------------------------------------------------------------------------------
# Formatting
# --------------------------------------------------------------------------------------------


def _p(value: Any) -> str:
    return p_value(value, below="< 0.001")


def _text(value: Any) -> str:
    return "" if value is None else str(value)


def _block(value: Any) -> str:
    """A 0-based block index as the console numbers blocks (from 1)."""
    return "" if value is None else str(int(value) + 1)


def _yes_no(value: Any) -> str:
    return "--" if value is None else ("yes" if value else "no")
