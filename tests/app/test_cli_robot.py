"""`hcbench robot-publish` and `hcbench robot-sim` as real processes against a running bus."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from sqlmodel import Session

from app.models import TrialStatus
from app.services.robot_context import trial_command_context
from tests import factories
from tests.support.bus import loopback_endpoint
from tests.support.server import server_env

pytestmark = pytest.mark.slow

# Real processes are slow to start; the database behind them is tested on every backend
# elsewhere, so these run on SQLite only.
sqlite_only = pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)


def run(args: list[str], tmp_path: Path, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "app.cli", *args],
        env=server_env(tmp_path),
        capture_output=True,
        text=True,
        timeout=timeout,
    )


@sqlite_only
def test_robot_publish_prints_what_the_server_made_of_the_file(
    bus_client: TestClient, bus_endpoint: str, tmp_path: Path
) -> None:
    summary = tmp_path / "summary.json"
    summary.write_text(json.dumps(factories.summary_document()))
    publish = ["robot-publish", str(summary), "--robot", "robot-1", "--connect", bus_endpoint]

    first = run(publish, tmp_path)
    assert first.returncode == 0, first.stderr
    assert first.stdout.startswith("Stored as summary #1, unassigned: trial_id was null")
    again = run(publish, tmp_path)
    assert again.stdout.startswith("Duplicate as summary #1")
    fresh = run([*publish, "--new-id"], tmp_path)
    assert fresh.stdout.startswith("Stored as summary #2")

    summary.write_text(json.dumps(factories.summary_document(collisions=-1)))
    refused = run(publish, tmp_path)
    assert refused.returncode == 1
    assert "Rejected (kept as a dead letter): collisions: Input should be greater than or" in (
        refused.stdout
    )


def test_robot_publish_says_when_no_server_listens(tmp_path: Path) -> None:
    summary = tmp_path / "summary.json"
    summary.write_text(json.dumps(factories.summary_document()))
    nobody = loopback_endpoint()
    result = run(
        [
            "robot-publish",
            str(summary),
            "--robot",
            "robot-1",
            "--connect",
            nobody,
            "--timeout",
            "1",
        ],
        tmp_path,
    )
    assert result.returncode == 1
    assert f"No hcbench server subscribes to hcbench/robot/robot-1/summary via ['{nobody}']" in (
        result.stderr
    )
    missing = run(["robot-publish", str(tmp_path / "none.json"), "--robot", "r"], tmp_path)
    assert missing.returncode == 1 and "Cannot read" in missing.stderr


@sqlite_only
def test_robot_sim_runs_the_trial_it_is_told_to_and_exits_after_runs(
    bus_client: TestClient, bus_endpoint: str, db: Session, tmp_path: Path
) -> None:
    study = factories.make_carton_study(db)
    trial = factories.make_trial(
        db, study, condition="TDP", scenario="perpendicular", status=TrialStatus.running
    )
    process = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "app.cli",
            "robot-sim",
            "--robot",
            "robot-1",
            "--connect",
            bus_endpoint,
            "--speed",
            "0",
            "--runs",
            "1",
        ],
        env=server_env(tmp_path),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        # It resumes the running trial from the assignment, so no start command is needed;
        # a start for the same trial while it runs is ignored.
        bus_client.app.state.robot_commands.send(
            "robot-1", "start", trial_command_context(db, trial)
        )
        output, _ = process.communicate(timeout=60)
    finally:
        process.kill()
    assert process.returncode == 0, output
    assert f"trial {trial.id}: condition TDP perpendicular (TDP profile)" in output
    assert f"summary #1 stored, trial {trial.id}" in output


def test_the_server_cli_loads_no_robot_code_until_a_robot_command_runs() -> None:
    probe = "import json, sys, app.cli; print(json.dumps(sorted(sys.modules)))"
    result = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, timeout=60, check=True
    )
    loaded = json.loads(result.stdout)
    assert "app.cli" in loaded
    assert [name for name in loaded if name.startswith("hcbench_robot")] == []
