"""The benchmark page's bench runs at tiny scale and reports both sides (no timings)."""

from __future__ import annotations

from bench import benchmark_page


def test_the_benchmark_page_bench_measures_the_view_and_its_baseline() -> None:
    result = benchmark_page.run(quick=True)

    assert (result["studies"], result["participants_per_study"]) == (2, 4)
    # Every member's cells: 4 participants x the carton task's 5 conditions.
    assert result["cells"] == 2 * 4 * 5
    assert result["measures"] == 9  # three RoSAS factors and six robot metrics
    assert result["first_view_cpu_s"] > 0 and result["analysis_cpu_s"] > 0
    assert result["cold_cpu_s"] > 0 and result["repeat_cpu_s"] >= 0
    lines = benchmark_page.report(result)
    assert any(line.startswith("ratio first view / analysis alone:") for line in lines)
    assert any("first view after a change" in line for line in lines)
    assert any(line.startswith("| cold: nothing kept") for line in lines)
