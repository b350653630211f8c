"""The statistics document as LaTeX: reliability, Tables I-III and the repeated-measures ANOVA.

:func:`to_latex` renders the output of :func:`analysis.statistics.study_statistics` as
``table`` floats with booktabs rules, ready to paste into a paper; the metric names are
typeset as in the reference paper. Small samples are said: every cell of Tables II and III
carries its n, and an alpha that cannot be read yet is marked and explained.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from typing import Any

from analysis._format import display_name, integer, number, p_value
from analysis.statistics import STATISTICS_SCHEMA

__all__ = ["benchmark_to_latex", "to_latex"]

_METRIC_LATEX = {
    "R_extra_r": r"$R^{r}_{extra}$",
    "R_extra_h": r"$R^{h}_{extra}$",
    "R_dist": r"$R_{dist}$",
    "R_succ": r"$R_{succ}$",
    "R_haza": r"$R_{haza}$",
    "R_dec": r"$R_{dec}$",
}


def to_latex(statistics: Mapping[str, Any]) -> str:
    """Tables I-III and the repeated-measures ANOVA as LaTeX ``table`` environments.

    Parameters
    ----------
    statistics : mapping
        Output of :func:`analysis.statistics.study_statistics`.

    Returns
    -------
    str
        Six ``table`` floats (labels ``tab:reliability``, ``tab:anova``, ``tab:rm-anova``,
        ``tab:mixed-models``, ``tab:descriptives``, ``tab:correlations``) using booktabs rules
        (``\\usepackage{booktabs}``). Missing values are ``--``; p-values below 0.001 are
        ``<0.001``; in Table III a star marks p < 0.05. Each cell of Tables II and III has
        its n as a subscript (participants, trials); Table I has an n column. An alpha with
        a caveat (:func:`analysis.statistics.alpha_note`) is marked with a dagger and the
        caveat is in the caption. Names are escaped; metric names are typeset as in the
        paper.
    """
    conditions = [str(c) for c in statistics["conditions"]]
    factors = list(statistics["factors"])
    synthetic = " Synthetic data." if statistics.get("synthetic") else ""
    parts = [
        "% hcbench statistics (" + STATISTICS_SCHEMA + "); needs \\usepackage{booktabs}",
        _latex_reliability(statistics, synthetic),
        _latex_table(
            caption="One-way ANOVA of each measure across conditions (factors on the raw "
            "scale, robot-centered metrics over the robot conditions)." + synthetic,
            label="tab:anova",
            header=["Metric", "Sum Sq", "df", "$F$", "$p$", r"$\eta^2$", "$n$"],
            align="lrrrrrr",
            rows=[
                [
                    _latex_name(row["metric"]),
                    number(row["sum_sq"]),
                    _df(row["df_between"], row["df_within"]),
                    number(row["F"]),
                    _latex_p(row["p"]),
                    number(row["eta2"]),
                    integer(row.get("n")),
                ]
                for row in statistics["table_1"]
            ],
        ),
        _latex_table(
            caption="Repeated-measures ANOVA (Greenhouse--Geisser corrected $p$, partial "
            r"$\eta^2$, $n$ participants with complete data)." + synthetic,
            label="tab:rm-anova",
            header=[
                "Metric",
                "$F$",
                "df",
                "$p$",
                r"$\varepsilon_{GG}$",
                "$p_{GG}$",
                r"$\eta_p^2$",
                "$n$",
            ],
            align="lrrrrrrr",
            rows=[
                [
                    _latex_name(row["metric"]),
                    number(row["F"]),
                    _df(row["df1"], row["df2"]),
                    _latex_p(row["p"]),
                    number(row["eps_gg"]),
                    _latex_p(row["p_gg"]),
                    number(row["np2"]),
                    integer(row["n_subjects"]),
                ]
                for row in statistics["rm_anova"]
            ],
        ),
        _latex_mixed_models(statistics, conditions, synthetic),
        _latex_table(
            caption="Mean (SD) per condition over participants; factors normalised to "
            f"[0, 1]; {_n_phrase(statistics['table_2'])}, each cell's $n$ as its subscript."
            + synthetic,
            label="tab:descriptives",
            header=["Metric", *map(_latex_escape, conditions)],
            align="l" + "r" * len(conditions),
            rows=_latex_descriptive_rows(statistics["table_2"], conditions),
        ),
        _latex_table(
            caption="Correlation of the robot-centered metrics with the factors across "
            + _TABLE_3_UNIT_PHRASES[statistics.get("table_3_unit", "trial")]
            + ": Pearson $r$, then the repeated-measures correlation; "
            r"$^{*}$\,$p < 0.05$; the subscript is $n$, the "
            + ("blocks" if statistics.get("table_3_unit", "trial") == "block" else "trials")
            + " with both values."
            + synthetic,
            label="tab:correlations",
            header=["Factor", *(_latex_name(m) for m in statistics["metrics"])],
            align="l" + "r" * len(statistics["metrics"]),
            rows=_latex_correlation_rows(statistics, factors),
        ),
    ]
    return "\n\n".join(parts) + "\n"


#: How the caption of Table III names its unit (``table_3_unit``; older documents: trials).
_TABLE_3_UNIT_PHRASES = {
    "block": "blocks (one per participant and robot condition, the metrics averaged over the "
    "block's completed trials)",
    "trial": r"robot trials (trial level: each block's factor scores repeated on its trials)",
}


def _latex_table(
    *, caption: str, label: str, header: list[str], align: str, rows: list[list[str] | str]
) -> str:
    body = [r if isinstance(r, str) else " & ".join(r) + r" \\" for r in rows]
    return "\n".join(
        [
            r"\begin{table}[t]",
            r"\centering",
            r"\caption{" + caption + "}",
            r"\label{" + label + "}",
            r"\begin{tabular}{" + align + "}",
            r"\toprule",
            " & ".join(header) + r" \\",
            r"\midrule",
            *body,
            r"\bottomrule",
            r"\end{tabular}",
            r"\end{table}",
        ]
    )


def _latex_reliability(statistics: Mapping[str, Any], synthetic: str) -> str:
    """Cronbach's alpha per factor; an alpha with a caveat gets a dagger, the caption says why."""
    rows = statistics.get("reliability", {}).get("alpha", [])
    notes = list(dict.fromkeys(row["note"] for row in rows if row.get("note")))
    symbols = [r"\dagger", r"\ddagger", r"\dagger\dagger", r"\ddagger\ddagger"]
    marks = {
        note: "$^{" + (symbols[i] if i < len(symbols) else r"\dagger" * (i + 1)) + "}$"
        for i, note in enumerate(notes)
    }
    explained = "".join(f" {marks[note]}\\,{_latex_escape(_sentence(note))}" for note in notes)
    return _latex_table(
        caption="Internal consistency of each questionnaire factor: Cronbach's $\\alpha$ with "
        f"its 95\\% CI ({_ci_methods(rows)}), from $n$ complete responses to $k$ items."
        + explained
        + synthetic,
        label="tab:reliability",
        header=["Factor", r"$\alpha$", "95\\% CI", "$n$", "$k$"],
        align="lrrrr",
        rows=[
            [
                _latex_name(row["factor"]),
                number(row.get("alpha")) + marks.get(row.get("note") or "", ""),
                _ci(row.get("ci_low"), row.get("ci_high")),
                integer(row.get("n_responses")),
                integer(row.get("n_items")),
            ]
            for row in rows
        ],
    )


def _ci_methods(rows: list[dict[str, Any]]) -> str:
    """The CI methods of the alpha rows, for the caption (``Feldt`` for older documents)."""
    methods = list(dict.fromkeys(row["ci_method"] for row in rows if row.get("ci_method")))
    phrases = []
    for method in methods or ["Feldt"]:
        boot = re.fullmatch(r"participant bootstrap \(B=(\d+), seed=(-?\d+)\)", method)
        phrases.append(
            f"participant bootstrap: $B = {boot[1]}$ resamples of participants with all their "
            f"responses, seed {boot[2]}, percentile interval"
            if boot
            else _latex_escape(method)
        )
    return "; ".join(phrases)


def _sentence(note: str) -> str:
    return note[:1].upper() + note[1:] + "."


def _ci(low: Any, high: Any) -> str:
    if low is None or high is None:
        return "--"
    return f"[{number(low, 2)}, {number(high, 2)}]"


def _n_subscript(n: Any) -> str:
    """The n of a cell as a subscript, e.g. ``$_{n=4}$``; nothing when it is unknown."""
    return "" if n is None else f"$_{{n={int(n)}}}$"


def _latex_mixed_models(
    statistics: Mapping[str, Any], conditions: list[str], synthetic: str
) -> str:
    """Per measure: the LRT of the condition, then each condition's EMM with its 95% CI."""
    models = statistics.get("mixed_models") or []
    shown = [
        c for c in conditions if any(e["condition"] == c for m in models for e in m["emmeans"])
    ]
    rows = []
    for model in models:
        emm = {e["condition"]: e for e in model["emmeans"]}
        chi2 = (
            "--"
            if model.get("lrt_chi2") is None
            else f"{number(model['lrt_chi2'], 2)} ({integer(model['lrt_df'])})"
        )
        cells = [
            "--"
            if c not in emm or emm[c]["estimate"] is None
            else f"{number(emm[c]['estimate'], 2)} "
            f"[{number(emm[c]['ci_low'], 2)}, {number(emm[c]['ci_high'], 2)}]"
            for c in shown
        ]
        rows.append(
            [
                _latex_name(model["measure"]),
                chi2,
                _latex_p(model.get("lrt_p")),
                integer(model.get("n_participants")),
                *cells,
            ]
        )
    return _latex_table(
        caption="Linear mixed models: condition as a fixed effect, a random intercept per "
        "participant (factors: a row per response; robot-centered metrics: a row per robot "
        "trial, the scenario as a fixed effect). Likelihood-ratio test of the condition "
        r"($\chi^2$ (df), ML fits) and estimated marginal means with 95\% CI (REML fit, "
        "normal quantile); $n$ participants, missing conditions included." + synthetic,
        label="tab:mixed-models",
        header=["Metric", r"$\chi^2$ (df)", "$p$", "$n$", *map(_latex_escape, shown)],
        align="lrrr" + "r" * len(shown),
        rows=rows,
    )


def _latex_descriptive_rows(
    table_2: list[dict[str, Any]], conditions: list[str]
) -> list[list[str]]:
    cells: dict[str, dict[str, str]] = {}
    for row in table_2:
        value = "--" if row["mean"] is None else number(row["mean"], 2)
        if row["mean"] is not None and row["sd"] is not None:
            value += f" ({number(row['sd'], 2)})"
        if row["mean"] is not None:
            value += _n_subscript(row.get("n"))
        cells.setdefault(row["metric"], {})[str(row["condition"])] = value
    return [
        [_latex_name(metric), *(by.get(c, "--") for c in conditions)]
        for metric, by in cells.items()
    ]


def _latex_correlation_rows(
    statistics: Mapping[str, Any], factors: list[str]
) -> list[list[str] | str]:
    by_pair = {(row["y"], row["x"]): row for row in statistics["table_3"]}
    metrics = list(statistics["metrics"])
    rows: list[list[str] | str] = []
    for title, value, p in (
        ("Pearson", "pearson_r", "pearson_p"),
        ("Repeated measures", "rm_r", "rm_p"),
    ):
        rows.append(r"\multicolumn{" + str(len(metrics) + 1) + r"}{l}{\emph{" + title + r"}} \\")
        for factor in factors:
            cells = []
            for metric in metrics:
                pair = by_pair.get((f"{factor}_norm", metric), {})
                r = pair.get(value)
                star = "^{*}" if pair.get(p) is not None and pair[p] < 0.05 else ""
                n = "" if pair.get("n") is None else f"_{{n={int(pair['n'])}}}"
                scripts = f"${star}{n}$" if star or n else ""
                cells.append("--" if r is None else number(r) + scripts)
            rows.append([_latex_name(factor), *cells])
        if title == "Pearson":
            rows.append(r"\midrule")
    return rows


def _latex_name(name: str) -> str:
    if name in _METRIC_LATEX:
        return _METRIC_LATEX[name]
    return _latex_escape(display_name(name))


def _latex_escape(text: str) -> str:
    replacements = {
        "\\": r"\textbackslash{}",
        "&": r"\&",
        "%": r"\%",
        "$": r"\$",
        "#": r"\#",
        "_": r"\_",
        "{": r"\{",
        "}": r"\}",
        "~": r"\textasciitilde{}",
        "^": r"\textasciicircum{}",
    }
    return "".join(replacements.get(ch, ch) for ch in str(text))


def _latex_p(p: float | None) -> str:
    return p_value(p, below="$<$0.001")


def _n_phrase(table_2: list[dict[str, Any]]) -> str:
    counts = sorted({row["n"] for row in table_2 if row["n"]})
    if not counts:
        return "no data"
    if len(counts) == 1:
        return f"$n = {counts[0]}$ participants per cell"
    return f"$n = {counts[0]}$--${counts[-1]}$ participants per cell"


def _df(first: Any, second: Any) -> str:
    if first is None or second is None:
        return "--"
    return f"{int(first)}, {int(second)}"


def benchmark_to_latex(comparison: Mapping[str, Any]) -> str:
    """A benchmark's pooled comparison as two LaTeX ``table`` floats (issue 18).

    Parameters
    ----------
    comparison : mapping
        The document of :func:`app.services.benchmarks.benchmark_comparison`: ``models`` and
        ``emmeans`` of :func:`analysis.pooled.pooled_mixed_model_table`, ``meta`` of the
        per-contrast random-effects meta-analyses.

    Returns
    -------
    str
        ``tab:benchmark-pooled`` (per measure: LRT of the condition, studies, participants,
        each condition's EMM with its 95% CI) and ``tab:benchmark-meta`` (per measure and
        contrast: k studies, pooled effect and CI, tau^2, I^2, prediction interval), with
        booktabs rules. Missing values are ``--``.
    """
    conditions = [str(c) for c in comparison.get("conditions", [])]
    synthetic = " Synthetic data." if comparison.get("synthetic") else ""
    emm: dict[tuple[str, str], Mapping[str, Any]] = {
        (row["measure"], row["condition"]): row for row in comparison.get("emmeans", [])
    }
    pooled_rows: list[list[str] | str] = []
    for model in comparison.get("models", []):
        cells = []
        for condition in conditions:
            row = emm.get((model["measure"], condition))
            cells.append(
                "--"
                if row is None or row["estimate"] is None
                else f"{number(row['estimate'], 2)} {_ci(row['ci_low'], row['ci_high'])}"
            )
        pooled_rows.append(
            [
                _latex_name(model["measure"]),
                f"{number(model.get('lrt_chi2'), 2)} ({integer(model.get('lrt_df'))})",
                _latex_p(model.get("lrt_p")),
                integer(model.get("n_studies")),
                integer(model.get("n_participants")),
                *cells,
            ]
        )
    meta_rows: list[list[str] | str] = [
        [
            _latex_name(row["measure"]),
            _latex_escape(f"{row['a']} - {row['b']}"),
            integer(row.get("studies")),
            f"{number(row.get('estimate'), 3)} {_ci(row.get('ci_low'), row.get('ci_high'))}",
            _latex_p(row.get("p")),
            number(row.get("tau2"), 4),
            number(row.get("i2"), 1),
            _ci(row.get("pi_low"), row.get("pi_high")),
        ]
        for row in comparison.get("meta", [])
    ]
    name = _latex_escape(comparison.get("name") or comparison.get("benchmark") or "")
    return "\n".join(
        [
            "% hcbench benchmark comparison; needs \\usepackage{booktabs}",
            _latex_table(
                caption=f"Benchmark {name}: pooled linear mixed models, condition fixed, "
                "random intercepts per study and per participant within study "
                r"(\texttt{lme4}: \texttt{y \textasciitilde{} condition + "
                r"(1 | study/participant)}). "
                r"Likelihood-ratio test of the condition ($\chi^2$ (df), ML fits) and estimated "
                r"marginal means with 95\% CI (REML fit, normal quantile)." + synthetic,
                label="tab:benchmark-pooled",
                header=[
                    "Metric",
                    r"$\chi^2$ (df)",
                    "$p$",
                    "studies",
                    "$n$",
                    *map(_latex_escape, conditions),
                ],
                align="lrrrr" + "r" * len(conditions),
                rows=pooled_rows,
            ),
            _latex_table(
                caption="Per-study paired differences of each pair of conditions pooled by a "
                r"random-effects meta-analysis: pooled effect with 95\% CI, between-study "
                r"variance $\tau^2$, $I^2$ (\%) and the 95\% prediction interval of a new "
                "study's effect ("
                + _latex_escape(str(comparison.get("method", "REML")))
                + ")."
                + synthetic,
                label="tab:benchmark-meta",
                header=[
                    "Metric",
                    "Contrast",
                    "$k$",
                    "Effect [95\\% CI]",
                    "$p$",
                    r"$\tau^2$",
                    "$I^2$",
                    "95\\% PI",
                ],
                align="llrrrrrr",
                rows=meta_rows,
            ),
        ]
    )
