"""A robot's walk-through: the console starts a trial, `hcbench robot-sim` (a real process)
runs it over Zenoh, its summary lands on the trial, and the trial gets its six metrics."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import httpx
import pytest
from fastapi.testclient import TestClient
from sqlmodel import Session, select

from app.models import RobotSummary, Trial, TrialStatus
from app.services.robot_context import trial_command_context
from tests import factories
from tests.support.server import server_env
from tests.support.waiting import wait_until

pytestmark = pytest.mark.slow


def console_start(client: TestClient, db: Session, trial: Trial) -> None:
    """What the console does on Start: mark the trial running, tell its robot."""
    trial.status = TrialStatus.running
    db.add(trial)
    db.commit()
    client.app.state.robot_commands.send(trial.robot_id, "start", trial_command_context(db, trial))


def console_stop(db: Session, trial: Trial, human_time_s: float | None = None) -> None:
    trial.status, trial.human_time_s = TrialStatus.completed, human_time_s
    db.add(trial)
    db.commit()


def summary_of(db: Session, trial: Trial) -> RobotSummary:
    def find() -> RobotSummary | None:
        db.expire_all()
        return db.exec(select(RobotSummary).where(RobotSummary.trial_id == trial.id)).first()

    return wait_until(find, timeout_s=60, what=f"the summary of trial {trial.id}")


def test_console_start_robot_sim_summary_metrics(
    bus_client: TestClient,
    bus_endpoint: str,
    db: Session,
    tmp_path: Path,
    viewer_headers: dict[str, str],
) -> None:
    study = factories.make_carton_study(db)
    visit = factories.make_visit(db, study)
    factories.make_trial(
        db,
        study,
        kind="human_baseline",
        condition=None,
        scenario="perpendicular",
        visit=visit,
        robot_id=None,
        status=TrialStatus.completed,
        human_time_s=26.0,
    )
    baseline = factories.make_trial(
        db, study, kind="robot_baseline", condition="MB", scenario="perpendicular"
    )
    trial = factories.make_trial(db, study, condition="MB", scenario="perpendicular", visit=visit)

    robot_sim = subprocess.Popen(
        [sys.executable, "-m", "app.cli", "robot-sim", "--robot", "robot-1"]
        + ["--connect", bus_endpoint, "--speed", "0", "--runs", "2"],
        env=server_env(tmp_path),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        bridge = bus_client.app.state.robot_bridge
        wait_until(lambda: bridge.connection.session.info.peers_zid(), what="robot-sim to connect")

        console_start(bus_client, db, baseline)
        baseline_summary = summary_of(db, baseline)
        console_stop(db, baseline)

        console_start(bus_client, db, trial)
        trial_summary = summary_of(db, trial)
        # The experimenter's stopwatch; here the simulated person's own time.
        console_stop(db, trial, json.loads(trial_summary.raw_payload)["extra"]["human_time_s"])
        output, _ = robot_sim.communicate(timeout=60)
    finally:
        robot_sim.kill()
    assert robot_sim.returncode == 0, output

    assert baseline_summary.people == [] and trial_summary.people[0]["track_id"] == "p1"
    response = bus_client.get(
        f"/api/studies/{study.slug}/trials/{trial.id}/metrics", headers=viewer_headers
    )
    assert response.status_code == 200, response.text
    result = response.json()
    assert result["figures_from"] == "trajectory" and result["summary_id"] == trial_summary.id
    assert {name: m["reason"] for name, m in result["metrics"].items()} == dict.fromkeys(
        ["R_extra_r", "R_extra_h", "R_dist", "R_succ", "R_haza", "R_dec"]
    )
    metrics = {name: m["value"] for name, m in result["metrics"].items()}
    inputs = result["inputs"]
    assert metrics["R_extra_r"] == pytest.approx(inputs["T_r"] / inputs["T_r_h"])
    assert metrics["R_extra_h"] == pytest.approx(26.0 / inputs["T_h_r"])
    assert inputs["T_r"] == pytest.approx(baseline_summary.computed["duration_s"])
    assert 0 < metrics["R_extra_r"] <= 1  # a person in the way never makes the robot faster
    assert metrics["R_succ"] in (0.0, 1.0) and 0 <= metrics["R_haza"] <= 1
    assert 0 < metrics["R_dec"] <= 1  # never above v_max
    assert result["extras"]["min_distance_m"]["value"] > 0

    (mb,) = [
        row
        for row in bus_client.get(
            f"/api/studies/{study.slug}/metrics", headers=viewer_headers
        ).json()
        if row["condition"] == "MB"
    ]
    assert mb["n"] == 1 and mb["metrics"]["R_dec"]["value"] == pytest.approx(metrics["R_dec"])


def test_the_real_server_process_takes_summaries_and_shuts_down_cleanly(tmp_path: Path) -> None:
    from tests.support.bus import loopback_endpoint
    from tests.support.server import (
        create_token_in_process,
        hcbench,
        running_server,
        set_up_like_hcbench_setup,
    )

    endpoint = loopback_endpoint()
    env = server_env(
        tmp_path,
        HCBENCH_ZENOH_ENABLED="true",
        HCBENCH_ZENOH_LISTEN=endpoint,
        HCBENCH_LOG_LEVEL="info",
    )
    username, _password = set_up_like_hcbench_setup(env)
    token = create_token_in_process(env, username, "e2e")
    summary = tmp_path / "summary.json"
    summary.write_text(json.dumps(factories.summary_document()))
    with running_server(env, tmp_path) as server:
        health = httpx.get(f"{server.base_url}/healthz").json()
        assert health["bus"]["state"] == "open" and health["bus"]["listen"] == [endpoint]
        out = hcbench(
            ["robot-publish", str(summary), "--robot", "robot-1", "--connect", endpoint], env
        )
        # The demo's simulation study holds summaries too: the id is whatever comes next.
        assert re.match(r"Stored as summary #\d+", out), out
        # robot-1's only: the demo study's synthetic summaries come from "synthetic-robot".
        listed = httpx.get(
            f"{server.base_url}/api/robot-summaries?robot=robot-1",
            headers=factories.bearer(token),
        ).json()
        assert [s["message_id"] for s in listed] == [json.loads(summary.read_text())["message_id"]]
        process = server.process
    # running_server sent SIGTERM; the lifespan closed Zenoh and the process ended by itself
    # (uvicorn re-raises the signal after a graceful shutdown: -15, where a kill would be -9).
    assert process.returncode == -15, server.log()
    assert "Application shutdown complete." in server.log()
