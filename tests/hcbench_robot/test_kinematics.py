"""The simulated carton task: the robot keeps to v_max and a_max, and profiles differ."""

from __future__ import annotations

import math
from itertools import pairwise

import pytest

from analysis.rcm import summarize_trajectory
from app.models.protocol import Protocol
from app.services.protocols import load_template
from hcbench_robot.sim.kinematics import DT_S, PROFILES, CartonTaskSim, SimTask, profile_for

PROTOCOL: Protocol = load_template("carton-task")
SCENARIOS = {s.code: dict(s.waypoints) for s in PROTOCOL.scenarios}


def task(scenario: str, profile: str, **changes) -> SimTask:  # type: ignore[no-untyped-def]
    fields = {
        "waypoints": SCENARIOS[scenario],
        "room": (2.5, 4.0),
        "v_max_mps": 0.3,
        "a_max_mps2": 0.3,
        "round_trips": 4,
        "profile": profile,
    }
    fields.update(changes)
    return SimTask(**fields)


def path_length(rows: list[list[float]]) -> float:
    return sum(math.dist(a[1:3], b[1:3]) for a, b in pairwise(rows))


@pytest.mark.parametrize("scenario", sorted(SCENARIOS))
@pytest.mark.parametrize("profile", PROFILES)
def test_every_profile_finishes_within_v_max_and_a_max(scenario: str, profile: str) -> None:
    sim = CartonTaskSim(task(scenario, profile))
    speeds = [sim.speed]
    while sim.step():
        speeds.append(sim.speed)
    speeds.append(sim.speed)
    result = sim.result
    assert result.finished
    # The commanded speed, step by step (DT = 0.05 s): never above 0.3 m/s, and never
    # changing by more than a_max * DT = 0.015 m/s.
    assert max(speeds) <= 0.3 + 1e-12
    assert max(abs(b - a) for a, b in pairwise(speeds)) <= 0.3 * DT_S + 1e-12
    # Measured from the recorded 10 Hz trajectory the way rcm does, the same limits hold up
    # to the sampling: chords of a curve are shorter than the arc, not longer.
    chord_speeds = [math.dist(a[1:3], b[1:3]) / (b[0] - a[0]) for a, b in pairwise(result.robot)]
    assert max(chord_speeds) <= 0.3 + 1e-9  # (rounding of the timestamps only)
    summary = summarize_trajectory(result.robot, {"p1": result.person}, d_safe=0.2, d_social=0.4)
    assert summary.peak_abs_acceleration_mps2 == pytest.approx(0.3, rel=0.02)
    assert result.human_time_s is not None and result.human_time_s > 0
    assert all(0 < x < 2.5 and 0 < y < 4.0 for _t, x, y, _theta in result.robot)


def test_the_route_is_rs_r1_then_the_round_trips() -> None:
    robot = CartonTaskSim(task("perpendicular", "MB", person_present=False)).run().robot
    waypoints = SCENARIOS["perpendicular"]
    assert math.dist(robot[0][1:3], waypoints["RS"]) < 1e-9
    assert math.dist(robot[-1][1:3], waypoints["R1"]) < 0.06
    # RS -> R1 is |(0.45, 2.0) - (2.2, 3.7)| = 2.44 m; 8 legs R1 <-> R2 of 1.6 m: 12.8 m.
    # The robot turns on the spot at the ends, so the path is the straight legs: about 15.2 m.
    assert path_length(robot) == pytest.approx(2.44 + 12.8, abs=0.2)


def test_a_robot_baseline_has_no_person_and_is_the_fastest() -> None:
    alone = CartonTaskSim(task("perpendicular", "TDP", person_present=False)).run()
    assert alone.person == [] and alone.human_time_s is None and alone.collisions == 0
    with_person = CartonTaskSim(task("perpendicular", "TDP")).run()
    assert with_person.duration_s > alone.duration_s


def test_profiles_behave_differently_and_deterministically() -> None:
    durations = {p: CartonTaskSim(task("perpendicular", p)).run().duration_s for p in PROFILES}
    assert len(set(durations.values())) == len(PROFILES)
    assert durations["TDP"] > durations["MB"]  # TDP waits for the predicted path to clear
    again = CartonTaskSim(task("perpendicular", "CADRL")).run()
    assert again.duration_s == durations["CADRL"]
    snl = CartonTaskSim(task("perpendicular", "SNL")).run().robot
    mb = CartonTaskSim(task("perpendicular", "MB")).run().robot
    assert path_length(snl) > path_length(mb)  # SNL detours around the social zone


def test_condition_codes_map_to_profiles() -> None:
    assert [profile_for(c) for c in ("MB", "snl", "TDP", "CADRL", "XYZ", None)] == [
        "MB",
        "SNL",
        "TDP",
        "CADRL",
        "SNL",
        "SNL",
    ]


def test_a_run_that_cannot_finish_is_cut_off() -> None:
    # R2 outside the room (the robot is kept inside): it never arrives.
    waypoints = {**SCENARIOS["perpendicular"], "R2": (5.0, 2.0)}
    result = CartonTaskSim(task("perpendicular", "MB", waypoints=waypoints)).run()
    assert not result.finished and result.duration_s > 0
