"""Tests for analysis.html_report: the offline HTML report and the live page's tables."""

from __future__ import annotations

import re

import pytest

from analysis.html_report import html_tables, to_html
from tests.analysis.factories import CONDITIONS

SHA = "0123456789abcdef" * 4


@pytest.fixture(scope="module")
def html(result, study):
    return to_html(
        result, title="Carton task <pilot> & co", protocol_sha256=SHA, trials=study.trials
    )


def test_html_is_one_offline_document(html):
    assert html.startswith("<!DOCTYPE html>") and html.rstrip().endswith("</html>")
    # plotly.js is inlined exactly once and nothing is fetched: no script or stylesheet URL.
    assert len(re.findall(r"\* plotly\.js v\d", html)) == 1
    assert not re.search(r"<script[^>]*\bsrc\s*=", html, flags=re.I)
    assert not re.search(r"<link[^>]*href\s*=\s*[\"']?https?://", html, flags=re.I)
    assert not re.search(r"@import\s+url\(\s*[\"']?https?://", html)


def test_html_shows_the_study_and_every_section(html, result):
    assert "<title>Carton task &lt;pilot&gt; &amp; co</title>" in html
    assert f"<code>{SHA}</code>" in html
    assert 'class="banner">Synthetic data.' in html
    for section in ["sample", "missing-data", "reliability", "figure-3", "metric-means",
                    "table-1", "rm-anova", "friedman", "posthoc", "table-2", "table-3",
                    "distributions", "planning", "quality"]:  # fmt: skip
        assert f'<section id="{section}">' in html
    for name in ["factor_means", "metric_means", "correlations_pearson", "correlations_rm",
                 "distribution_R_dec"]:  # fmt: skip
        assert f'id="figure-{name}"' in html
    assert f"<strong>{result['planning']['n_required_max']}</strong> participants" in html
    assert html.count("<table") >= 12


def test_html_tables_are_the_report_sections(html, result):
    tables = html_tables(result)
    assert list(tables) == ["sample", "missing-data", "alpha", "reliability", "table-1",
                            "rm-anova", "friedman", "posthoc", "mixed-models", "table-2",
                            "table-3", "planning", "quality"]  # fmt: skip
    warmth = next(r for r in result["reliability"]["alpha"] if r["factor"] == "warmth")
    assert f"<td>Warmth</td><td>{warmth['alpha']:.3f}</td>" in tables["alpha"]  # the short form
    for key, fragment in ((k, v) for k, v in tables.items() if k != "alpha"):
        # The report is assembled from these very fragments, so the live page and the report
        # cannot disagree.
        assert f'<section id="{key}"><h2>' in html
        assert fragment in html
    first_row = result["table_1"][0]
    assert f"<td>{first_row['df_between']}</td>" in tables["table-1"]
    # Table II as in the paper: a row per measure, a column per condition, the mean first
    warmth_tdp = next(
        r for r in result["table_2"] if (r["metric"], r["condition"]) == ("warmth_norm", "TDP")
    )
    row = re.search(r"<tr><th>Warmth</th>(.*?)</tr>", tables["table-2"]).group(1)
    cells = re.findall(r'<span class="mean">([^<]*)</span>', row)
    assert len(cells) == len(CONDITIONS)
    assert float(cells[CONDITIONS.index("TDP")]) == pytest.approx(warmth_tdp["mean"], abs=5e-4)
    assert f"n {warmth_tdp['n']}" in row


def test_html_refuses_a_malformed_protocol_hash(result):
    with pytest.raises(ValueError, match="64 lowercase hexadecimal"):
        to_html(result, title="x", protocol_sha256="ABC")
    assert "not given" in to_html(result, title="x", protocol_sha256=None)
