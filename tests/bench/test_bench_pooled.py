"""The pooled-analysis benchmark runs at tiny scale and reports its figures (no timings)."""

from __future__ import annotations

from bench import benchmark_pooled


def test_the_pooled_bench_compares_both_sides_and_reports_every_figure() -> None:
    result = {
        "pooled": benchmark_pooled.pooled_comparison(
            4, 4, repeats=1, measures=["warmth_norm", "R_dist"]
        ),
        "predictions": benchmark_pooled.predictions(
            300, train_studies=3, train_participants=4, repeats=1
        ),
    }

    pooled, base = result["pooled"], result["pooled"]["statsmodels"]
    assert (pooled["studies"], pooled["participants"], pooled["measures"]) == (4, 4, 2)
    assert pooled["cells"] == 4 * 4 * 4  # studies x participants x Table II's four methods
    assert pooled["pooled_s"] > 0 and pooled["meta_s"] > 0 and base["total_s"] > 0
    assert base["fits"] == 3 * 2  # REML model, ML model, ML null per measure
    if base["max_abs_diff_emm"] is not None:  # statsmodels agrees where it converges
        assert base["max_abs_diff_emm"] < 1e-3
    predictions = result["predictions"]
    assert predictions["runs"] == predictions["predicted_rows"] == 300
    assert predictions["intervals_finite"] and predictions["new_participant_wider"]
    assert predictions["label"].startswith("predicted from robot metrics")
    lines = benchmark_pooled.report(result)
    assert any(line.startswith("| 4 x 4 | 64 | 2 |") for line in lines)
    assert any(line.startswith("| 300 |") for line in lines)
    assert any("<= 5 s" in line for line in lines) and any("<= 1 s" in line for line in lines)
