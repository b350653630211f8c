"""Tests for analysis.latex: Tables I-III of the statistics document as booktabs tables."""

from __future__ import annotations

import re

from analysis.latex import to_latex
from tests.analysis.factories import rows_by


def test_latex_has_six_booktabs_tables_with_consistent_rows(result):
    latex = to_latex(result)
    tables = re.findall(r"\\begin\{table\}.*?\\end\{table\}", latex, flags=re.S)
    assert len(tables) == 6
    labels = [re.search(r"\\label\{([^}]*)\}", t).group(1) for t in tables]
    assert labels == [
        "tab:reliability",
        "tab:anova",
        "tab:rm-anova",
        "tab:mixed-models",
        "tab:descriptives",
        "tab:correlations",
    ]
    for table in tables:
        assert table.count(r"\toprule") == table.count(r"\bottomrule") == 1
        align = re.search(r"\\begin\{tabular\}\{([lr]+)\}", table).group(1)
        body = table.split(r"\toprule")[1].split(r"\bottomrule")[0]
        for line in body.strip().splitlines():
            if line.startswith((r"\midrule", r"\multicolumn")):
                continue
            assert line.endswith(r"\\"), line
            assert line.count("&") == len(align) - 1, line
        assert "Synthetic data." in table
    assert "nan" not in latex.lower().replace("\\caption", "") and "None" not in latex


def test_latex_cells_show_the_statistics(result):
    latex = to_latex(result)
    warmth = rows_by(result["table_1"])["warmth"]
    assert f"Warmth & {warmth['sum_sq']:.3f} & 4, 95 & {warmth['F']:.3f} & $<$0.001" in latex
    assert r"$R^{r}_{extra}$" in latex and r"$R_{haza}$" in latex
    hh_dec = re.search(r"\$R_\{dec\}\$ &.*\\\\", latex.split("tab:descriptives")[1]).group(0)
    assert hh_dec.removesuffix(r" \\").endswith("& --")  # no robot in HH
    outside_math = re.sub(r"\$[^$]*\$", "", latex)
    assert "_" not in outside_math.replace(r"\_", "")


def test_latex_escapes_names():
    fake = {
        "conditions": ["A_1", "B&C"],
        "factors": ["mood_score"],
        "metrics": [],
        "synthetic": False,
        "table_1": [
            {"metric": "mood_score", "sum_sq": 1.0, "df_between": 1, "df_within": 2, "F": 3.0,
             "p": 0.2, "eta2": 0.5},
        ],
        "rm_anova": [],
        "table_2": [{"metric": "mood_score_norm", "condition": "A_1", "mean": 0.5, "sd": None,
                     "n": 1}],
        "table_3": [],
    }  # fmt: skip
    latex = to_latex(fake)
    assert r"A\_1 & B\&C" in latex and r"Mood score & 1.000" in latex
    assert "0.50$_{n=1}$ & --" in latex  # each Table II cell says its n
