"""`hcbench-robot sim` as a real process: the robot side's own command, no server settings."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from sqlmodel import Session

from app.models import TrialStatus
from tests import factories
from tests.support.server import server_env

pytestmark = pytest.mark.slow


def robot_command(*args: str) -> list[str]:
    return [sys.executable, "-m", "hcbench_robot.cli", *args]


@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)
def test_sim_runs_the_running_trial_on_the_endpoint_and_prefix_it_is_given(
    bus_client: TestClient, bus_endpoint: str, db: Session, tmp_path: Path
) -> None:
    study = factories.make_carton_study(db)
    trial = factories.make_trial(
        db, study, condition="SNL", scenario="coinciding", status=TrialStatus.running
    )
    result = subprocess.run(
        robot_command(
            "sim",
            "--robot",
            "robot-1",
            "--connect",
            bus_endpoint,
            "--prefix",
            "hcbench",
            "--speed",
            "0",
            "--runs",
            "1",
        ),
        env=server_env(tmp_path),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    assert f"listening on hcbench/robot/robot-1/control via ['{bus_endpoint}']" in result.stdout
    assert f"resuming trial {trial.id} (from the assignment)" in result.stdout
    assert f"summary #1 stored, trial {trial.id}" in result.stdout


def test_sim_refuses_a_robot_id_that_cannot_be_a_key_chunk(tmp_path: Path) -> None:
    result = subprocess.run(
        robot_command("sim", "--robot", "robot/1"),
        env=server_env(tmp_path),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 1
    assert "robot id 'robot/1' must be 1-64 letters" in result.stderr
