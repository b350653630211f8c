"""A whole visit driven from the console API while `hcbench robot-sim` drives the robot.

Real processes on loopback: `hcbench serve` with its Zenoh bus, and the simulated robot as a
separate process connected to it. The experimenter runs the robot-alone baselines, then the
participant's visit; every robot trial gets its robot's summary and its six metrics (values),
and the HH trials get explicit reasons instead.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import httpx
import pytest

from tests.support.bus import loopback_endpoint
from tests.support.server import (
    create_token_in_process,
    running_server,
    server_client,
    server_env,
    set_up_like_hcbench_setup,
)
from tests.support.waiting import wait_until

pytestmark = pytest.mark.slow

METRICS = ("R_extra_r", "R_extra_h", "R_dist", "R_succ", "R_haza", "R_dec")


def wait_for_summary(api: httpx.Client, trial_id: int, timeout_s: float = 60) -> dict:
    def assigned() -> dict | None:
        summaries = api.get("/api/robot-summaries", params={"robot": "robot-1"}).json()
        return next(
            (s for s in summaries if s["trial_id"] == trial_id and s["status"] == "assigned"),
            None,
        )

    return wait_until(
        assigned, timeout_s=timeout_s, what=f"the summary of trial {trial_id}", interval_s=0.1
    )


def run_trial(api: httpx.Client, trial: dict) -> None:
    assert api.post(f"/api/studies/demo/trials/{trial['id']}/start").status_code == 200
    if trial["robot_id"]:
        wait_for_summary(api, trial["id"])
    assert api.post(f"/api/studies/demo/trials/{trial['id']}/stop").status_code == 200


def test_a_whole_visit_with_the_simulated_robot(tmp_path: Path) -> None:
    endpoint = loopback_endpoint()
    env = server_env(tmp_path, HCBENCH_ZENOH_ENABLED="true", HCBENCH_ZENOH_LISTEN=endpoint)
    username, _ = set_up_like_hcbench_setup(env)
    token = create_token_in_process(env, username, "e2e")
    with running_server(env, tmp_path) as server:
        robot = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "app.cli",
                "robot-sim",
                "--robot",
                "robot-1",
                "--speed",
                "0",
                "--connect",
                endpoint,
            ],
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.STDOUT,
        )
        try:
            api = server_client(
                server.base_url, headers={"Authorization": f"Bearer {token}"}, timeout=20
            )
            wait_until(
                lambda: any(r["online"] for r in api.get("/api/robots").json()),
                timeout_s=30,
                what="robot-sim to come online",
                interval_s=0.2,
            )

            # The demo study comes with synthetic data: count what this visit adds to it.
            before = {m["condition"]: m["n"] for m in api.get("/api/studies/demo/metrics").json()}
            # Robot-alone baselines for every robot condition and scenario.
            for baseline in api.get("/api/studies/demo/baselines").json():
                trial = api.post(
                    "/api/studies/demo/robot-baselines",
                    json={"condition": baseline["condition"], "scenario": baseline["scenario"]},
                ).json()
                run_trial(api, trial)
            assert all(b["done"] for b in api.get("/api/studies/demo/baselines").json())

            api.post("/api/studies/demo/participants", json={"consent_given": True})
            sid = api.post("/api/studies/demo/participants/P001/sessions").json()["id"]
            api.post(f"/api/studies/demo/sessions/{sid}/start")
            for _ in range(40):
                state = api.get(f"/api/studies/demo/sessions/{sid}").json()
                action = state["next_action"]
                if action["kind"] == "done":
                    break
                if action["kind"] == "await_questionnaire":
                    api.post(
                        f"/api/studies/demo/blocks/{action['block_id']}/override",
                        json={"reason": "rehearsal without a tablet"},
                    )
                    continue
                assert action["kind"] == "start_trial", action
                trials = state["baselines"] + [t for b in state["blocks"] for t in b["trials"]]
                run_trial(api, next(t for t in trials if t["id"] == action["trial_id"]))
            assert state["status"] == "completed"
        finally:
            robot.terminate()
            robot.wait(timeout=10)

        trials = state["baselines"] + [t for b in state["blocks"] for t in b["trials"]]
        for trial in trials:
            if trial["kind"] != "condition":
                continue
            result = api.get(f"/api/studies/demo/trials/{trial['id']}/metrics").json()
            metrics = result["metrics"]
            assert set(METRICS) <= set(metrics)
            if trial["robot_id"]:
                for name in METRICS:
                    value = metrics[name]
                    # A value, or (only for the proximity metrics) a stated reason.
                    assert value["value"] is not None or (
                        name in ("R_haza", "R_dec") and value["reason"]
                    ), (trial["condition"], name, value)
                assert metrics["R_extra_r"]["value"] > 0 and metrics["R_dist"]["value"] > 0
            else:
                assert metrics["R_extra_r"]["value"] is None
                assert "no robot" in metrics["R_extra_r"]["reason"]
        per_condition = {m["condition"]: m for m in api.get("/api/studies/demo/metrics").json()}
        assert set(per_condition) == {"SNL", "TDP", "CADRL", "MB", "HH"}
        assert all(per_condition[c]["n"] - before[c] == 2 for c in per_condition)
