"""The load and attack benchmarks run at tiny scale and report what they should (no timings)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from bench import attacks, load

pytestmark = pytest.mark.slow


def test_the_flood_comparison_measures_both_sides_and_checks_every_submission(
    tmp_path: Path,
) -> None:
    result = load.flood_comparison(tmp_path, tablets=6, concurrency=2, publishers=2)

    for side in ("quiet", "flood"):
        figures = result[side]
        assert figures["acknowledged"] == figures["submissions"] == 6
        assert figures["stored"] == {"expected": 6, "stored_once": 6, "not_once": 0}
        assert figures["p50_ms"] > 0 and figures["p99_ms"] >= figures["p50_ms"]
        assert figures["server_memory"]["rss_mb"] > 0
    quiet, flood = result["quiet"]["server_telemetry"], result["flood"]["server_telemetry"]
    assert quiet == {"telemetry_received": 0, "telemetry_shed": 0, "telemetry_rejected": 0}
    assert flood["telemetry_received"] + flood["telemetry_shed"] > 0  # the flood reached it
    assert result["flood"]["telemetry_sent_valid"] > result["flood"]["telemetry_sent_invalid"] > 0
    lines = load.report_flood(result)
    assert any(line.startswith("quiet") for line in lines)
    assert any(line.startswith("ratio flood/quiet") for line in lines)


def test_the_guessing_attack_counts_what_was_heard_and_the_owner_signs_in(
    tmp_path: Path,
) -> None:
    figures = attacks.guessing(tmp_path, codes=12, passwords=5)

    assert sum(figures["pairing_statuses"].values()) == 12
    assert figures["pairing_heard"] < 12  # the throttle answered some with 429 unheard
    assert figures["other_address_wrong_code"] != 429  # another address is not throttled
    assert figures["wrong_password_statuses"] == [401] * 5
    assert figures["owner_sign_in"] == 303


def test_raw_peer_events_are_refused_and_counted(tmp_path: Path) -> None:
    figures = attacks.raw_peer_events(tmp_path, big_kb=250, copies=2)

    assert figures["stream_read_to_a_later_real_event"] is True
    assert figures["reached_stream"] is False
    assert figures["refused"] >= 1
    assert figures["oversize"] >= 1


def test_a_failing_attack_is_reported_and_the_others_still_run(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    def broken(_tmp: Path) -> dict[str, Any]:
        raise RuntimeError("the server fell over")

    monkeypatch.setattr(
        attacks, "attacks", lambda quick: {"broken": broken, "fine": lambda t: {"ok": 1}}
    )
    result = attacks.run(quick=True)

    assert result["attacks"]["broken"]["error"] == "RuntimeError: the server fell over"
    assert result["attacks"]["fine"]["ok"] == 1
    assert any("broken" in line for line in attacks.report(result))
