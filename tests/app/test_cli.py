"""The hcbench command line, run as a real process against a real SQLite file."""

from __future__ import annotations

from pathlib import Path

import httpx
import pytest

from tests.support.server import (
    hcbench,
    running_server,
    server_env,
    set_up_like_hcbench_setup,
    setup_and_read_admin,
)

pytestmark = pytest.mark.slow


def test_setup_is_idempotent_and_prints_the_admin_password_once(tmp_path: Path) -> None:
    env = server_env(tmp_path)
    username, password = setup_and_read_admin(env)
    assert username == "admin" and len(password) >= 16
    second = hcbench(["setup"], env)
    assert "password:" not in second
    assert (tmp_path / "hcbench.sqlite3").exists()


def test_create_user_token_and_version(tmp_path: Path) -> None:
    env = server_env(tmp_path)
    hcbench(["migrate"], env)
    out = hcbench(
        ["create-user", "analyst", "--role", "viewer", "--password-stdin"],
        env,
        stdin="analyst password 123\n",
    )
    assert "Created viewer 'analyst'" in out
    token = hcbench(["create-token", "analyst", "--name", "R scripts"], env).strip()
    assert token.startswith("hcb_")
    assert hcbench(["version"], env).startswith("hcbench ")
    hcbench(["demo"], env)
    with running_server(env, tmp_path) as server:
        response = httpx.get(
            f"{server.base_url}/api/studies", headers={"Authorization": f"Bearer {token}"}
        )
    assert response.status_code == 200
    # The demo study, its imported replication and the simulation study of the demo benchmark.
    slugs = [s["slug"] for s in response.json()]
    assert sorted(slugs) == ["demo", "demo-replication", "demo-simulation"]
    assert [c["code"] for c in response.json()[slugs.index("demo")]["conditions"]] == [
        "SNL",
        "TDP",
        "CADRL",
        "MB",
        "HH",
    ]


def test_cli_refuses_short_passwords(tmp_path: Path) -> None:
    import subprocess
    import sys

    env = server_env(tmp_path)
    hcbench(["migrate"], env)
    result = subprocess.run(
        [
            sys.executable,
            "-m",
            "app.cli",
            "create-user",
            "x1",
            "--role",
            "viewer",
            "--password-stdin",
        ],
        env=env,
        input="short\n",
        capture_output=True,
        text=True,
    )
    assert result.returncode != 0
    assert "at least 10 characters" in result.stderr


def test_protocol_export_and_import_round_trip(tmp_path: Path) -> None:
    import yaml

    env = server_env(tmp_path)
    set_up_like_hcbench_setup(env)  # `hcbench setup` itself: the test above
    out = tmp_path / "demo.yaml"
    printed = hcbench(["protocol", "export", "demo", "--out", str(out)], env)
    exported = yaml.safe_load(out.read_text())
    assert exported["sha256"] in printed
    assert exported["protocol"]["parameters"]["d_social_m"] == 0.4
    created = hcbench(["protocol", "import", str(out), "--slug", "demo-2"], env)
    assert exported["sha256"] in created
    as_json = hcbench(["protocol", "export", "demo-2"], env)
    import json

    assert json.loads(as_json)["sha256"] == exported["sha256"]
    assert "carton-task" in hcbench(["protocol", "templates"], env)


def test_setup_loads_the_demo_data_and_stats_and_export_read_it(tmp_path: Path) -> None:
    import json

    import pandas as pd

    env = server_env(tmp_path)
    set_up_like_hcbench_setup(env)  # what `hcbench setup` left, from this process's real run
    stats = json.loads(hcbench(["stats", "demo"], env))
    assert stats["n"]["participants"] == 20 and stats["synthetic"] is True
    # Reference: the paper's Table II, CADRL warmth 0.30 (analysis.synthetic.PAPER_TABLE_II).
    (cadrl,) = [
        r for r in stats["table_2"] if r["metric"] == "warmth_norm" and r["condition"] == "CADRL"
    ]
    assert abs(cadrl["mean"] - 0.30) <= 0.03
    latex = hcbench(["stats", "demo", "--format", "latex"], env)
    assert latex.count(r"\begin{table}") == 6  # reliability, Tables I-III, rm-ANOVA, LMMs
    page = hcbench(["stats", "demo", "--format", "html", "--scenario", "coinciding"], env)
    assert page.startswith("<!DOCTYPE html>") and "Synthetic data." in page

    out = tmp_path / "export"
    printed = hcbench(["export", "demo", "--out", str(out), "--format", "parquet"], env)
    assert "protocol sha256" in printed
    answers = pd.read_parquet(out / "answers.parquet")
    assert len(answers) == 20 * 5 * 18
    assert (out / "codebook.json").is_file() and (out / "codebook.csv").is_file()
    hcbench(["export", "demo", "--out", str(tmp_path / "csv")], env)
    trials = pd.read_csv(tmp_path / "csv" / "trials.csv")
    assert len(trials) == stats["n"]["trials"]
