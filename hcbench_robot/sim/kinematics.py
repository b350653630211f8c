"""A small kinematic simulation of the carton task, for rehearsing a session without a robot.

The robot drives from RS to R1, then shuttles R1 -> R2 -> R1 the protocol's number of round
trips, as a unicycle: it turns towards where it wants to go (at most ``YAW_RATE_MAX``), moves
forward only when roughly facing there, and never exceeds v_max or changes speed faster than
a_max. A simulated person walks HS -> (H2 -> H1) per carton -> HS and steps aside when the robot
blocks the way. What the robot does near the person depends on the condition's profile:

* ``MB`` (move_base): drives straight and stops while someone stands in its way;
* ``SNL`` (social navigation layers): bends its path around the person's social zone;
* ``TDP`` (time-dependent planning): waits while the person's predicted path crosses its own;
* ``CADRL``: steers around the person reactively but now and then freezes for a moment.

Everything is deterministic for a given seed. It is a rehearsal aid, not a model of any real
planner.
"""

from __future__ import annotations

import math
import random
from dataclasses import dataclass, field
from itertools import pairwise

Point = tuple[float, float]

DT_S = 0.05
"""Simulation step: 20 Hz."""
RECORD_EVERY = 2
"""Record the trajectory (and publish telemetry) every second step: 10 Hz."""
YAW_RATE_MAX = 1.5
ARRIVED_M = 0.05
CONTACT_M = 0.15
"""Closer than this (robot centre to person centre) is a collision."""
PERSON_SPEED_MPS = 0.8
PERSON_PAUSE_S = 1.0
PERSON_CLEARANCE_M = 0.45
ROOM_MARGIN_M = 0.1
TIME_LIMIT_FACTOR = 12.0
"""A run is cut off at this many times its unhindered duration (a deadlock guard)."""

PROFILES = ("MB", "SNL", "TDP", "CADRL")


def _norm(x: float, y: float) -> float:
    return math.hypot(x, y)


def _unit(x: float, y: float) -> Point:
    length = _norm(x, y)
    return (x / length, y / length) if length > 1e-12 else (0.0, 0.0)


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2 * math.pi) - math.pi


def profile_for(condition: str | None) -> str:
    """The behaviour profile of a condition code; unknown codes drive like SNL."""
    code = (condition or "").upper()
    return code if code in PROFILES else "SNL"


@dataclass(frozen=True)
class SimTask:
    """One run to simulate, from a control message's protocol."""

    waypoints: dict[str, Point]
    room: Point
    v_max_mps: float
    a_max_mps2: float
    round_trips: int
    person_present: bool = True
    profile: str = "SNL"
    cartons: int = 3
    seed: int = 0

    def robot_route(self) -> list[Point]:
        r1, r2 = self.waypoints["R1"], self.waypoints["R2"]
        return [r1] + [r2, r1] * self.round_trips

    def person_route(self) -> list[tuple[Point, float]]:
        """(where, pause there in seconds) for the person, ending back at HS."""
        h1, h2 = self.waypoints["H1"], self.waypoints["H2"]
        route = [(h2, PERSON_PAUSE_S), (h1, PERSON_PAUSE_S)] * self.cartons
        return [*route, (self.waypoints["HS"], 0.0)]

    def nominal_duration_s(self) -> float:
        """Time of the robot's route without anyone in the way (a coarse estimate)."""
        points = [self.waypoints["RS"], *self.robot_route()]
        length = sum(_norm(b[0] - a[0], b[1] - a[1]) for a, b in pairwise(points))
        legs = len(points) - 1
        return length / self.v_max_mps + legs * (self.v_max_mps / self.a_max_mps2 + 2.5)


@dataclass
class _Person:
    x: float
    y: float
    route: list[tuple[Point, float]]
    leg: int = 0
    pause_left_s: float = 0.0
    vx: float = 0.0
    vy: float = 0.0
    done_at_s: float | None = None
    wait_spot: Point | None = None

    def step(self, t: float, robot: Point) -> None:
        self.vx = self.vy = 0.0
        if self.leg >= len(self.route):
            return
        if self.pause_left_s > 0:
            self.pause_left_s -= DT_S
            return
        (gx, gy), pause = self.route[self.leg]
        to_goal = _norm(gx - self.x, gy - self.y)
        if to_goal < ARRIVED_M:
            self.leg += 1
            self.pause_left_s = pause
            if self.leg == len(self.route) - 1:  # the last carton is down
                self.done_at_s = round(t, 6)
            return
        ux, uy = _unit(gx - self.x, gy - self.y)
        rx, ry = robot[0] - self.x, robot[1] - self.y
        ahead = rx * ux + ry * uy
        blocked = 0 < ahead < PERSON_CLEARANCE_M + 0.2 and abs(rx * uy - ry * ux) < 0.35
        goal_taken = _norm(robot[0] - gx, robot[1] - gy) < PERSON_CLEARANCE_M
        if goal_taken and to_goal < PERSON_CLEARANCE_M + 0.3:
            # The robot is on the spot the carton goes to: wait beside the way, not in it.
            if self.wait_spot is None:
                self.wait_spot = (gx - uy * 0.6, gy + ux * 0.6)
            ux, uy = _unit(self.wait_spot[0] - self.x, self.wait_spot[1] - self.y)
            speed = min(0.4, _norm(self.wait_spot[0] - self.x, self.wait_spot[1] - self.y) / DT_S)
        elif blocked:
            # Step aside (to the left of the walking direction), the way people make room.
            ux, uy = -uy, ux
            speed = 0.4
        else:
            speed = min(PERSON_SPEED_MPS, to_goal / DT_S)
        if not goal_taken:
            self.wait_spot = None
        self.vx, self.vy = ux * speed, uy * speed
        self.x += self.vx * DT_S
        self.y += self.vy * DT_S


@dataclass
class SimResult:
    """The run as recorded at 10 Hz, and what happened."""

    robot: list[list[float]] = field(default_factory=list)
    person: list[list[float]] = field(default_factory=list)
    collisions: int = 0
    finished: bool = False
    duration_s: float = 0.0
    human_time_s: float | None = None


class CartonTaskSim:
    """Step the carton task forward; read the state between steps."""

    def __init__(self, task: SimTask) -> None:
        self.task = task
        self.t = 0.0
        self.x, self.y = task.waypoints["RS"]
        first = task.robot_route()[0]
        self.theta = math.atan2(first[1] - self.y, first[0] - self.x)
        self.speed = 0.0
        self.omega = 0.0
        self._route = task.robot_route()
        self._leg = 0
        self._steps = 0
        self._in_contact = False
        self._rng = random.Random(task.seed)
        self._frozen_until = -1.0
        self._waiting_s = 0.0
        hs = task.waypoints["HS"]
        self.person = _Person(hs[0], hs[1], task.person_route()) if task.person_present else None
        self.result = SimResult()
        self._time_limit_s = TIME_LIMIT_FACTOR * task.nominal_duration_s()
        self._record()

    @property
    def done(self) -> bool:
        return self._leg >= len(self._route) or self.t >= self._time_limit_s

    def step(self) -> bool:
        """Advance one step; False once the robot has finished (or hit the time limit)."""
        if self.done:
            return False
        if self.person is not None:
            self.person.step(self.t, (self.x, self.y))
        heading, wanted_speed = self._plan()
        error = _wrap(heading - self.theta)
        self.omega = max(-YAW_RATE_MAX, min(YAW_RATE_MAX, 3.0 * error))
        self.theta = _wrap(self.theta + self.omega * DT_S)
        facing = max(0.0, math.cos(error)) ** 4
        target = min(wanted_speed * facing, self.task.v_max_mps)
        limit = self.task.a_max_mps2 * DT_S
        self.speed = max(0.0, self.speed + max(-limit, min(limit, target - self.speed)))
        self.x += self.speed * math.cos(self.theta) * DT_S
        self.y += self.speed * math.sin(self.theta) * DT_S
        self._stay_in_room()
        self.t += DT_S
        self._steps += 1
        self._check_contact()
        goal = self._route[self._leg]
        if _norm(goal[0] - self.x, goal[1] - self.y) < ARRIVED_M:
            self._leg += 1
        if self._steps % RECORD_EVERY == 0 or self.done:
            self._record()
        if self.done:
            self.result.finished = self._leg >= len(self._route)
            self.result.duration_s = round(self.t, 6)
        return not self.done

    def run(self) -> SimResult:
        while self.step():
            pass
        return self.result

    # ---------------------------------------------------------------------------- planning

    def _plan(self) -> tuple[float, float]:
        """The heading to turn to and the speed to drive at, by profile."""
        gx, gy = self._route[self._leg]
        ux, uy = _unit(gx - self.x, gy - self.y)
        distance = _norm(gx - self.x, gy - self.y)
        # Brake so as to stop at the waypoint within a_max.
        speed = min(self.task.v_max_mps, math.sqrt(2 * self.task.a_max_mps2 * distance))
        person = self.person
        if person is None:
            return math.atan2(uy, ux), speed
        px, py = person.x - self.x, person.y - self.y
        to_person = _norm(px, py)
        ahead = px * ux + py * uy
        lateral = px * uy - py * ux
        in_the_way = 0 < ahead < 0.6 and abs(lateral) < 0.35 and ahead < distance + 0.2
        profile = self.task.profile
        if profile == "MB":
            return math.atan2(uy, ux), 0.0 if in_the_way else speed
        if profile == "TDP" and self._predicted_crossing(ux, uy, distance):
            self._waiting_s += DT_S
            if self._waiting_s < 8.0:  # do not wait forever for a person who never moves on
                return math.atan2(uy, ux), 0.0
        else:
            self._waiting_s = 0.0
        if profile == "CADRL" and self._freezes(to_person):
            return self.theta, 0.0
        margin = 0.9 if profile == "SNL" else 0.6
        if ahead > 0 and to_person < margin + 0.3 and abs(lateral) < margin:
            # Bend away from the person's side, more the closer they are.
            push = (margin + 0.3 - to_person) / (margin + 0.3)
            side = -1.0 if lateral >= 0 else 1.0
            ux, uy = _unit(ux + side * uy * 2.0 * push, uy - side * ux * 2.0 * push)
            speed *= 0.7 if profile == "SNL" else 0.9
        if profile == "TDP" and in_the_way:
            speed = 0.0
        return math.atan2(uy, ux), speed

    def _predicted_crossing(self, ux: float, uy: float, distance: float) -> bool:
        """Will the person (constant velocity, next 2 s) come near the robot's next stretch?"""
        person = self.person
        assert person is not None
        reach = min(distance, self.task.v_max_mps * 2.0)
        for k in range(1, 11):
            t = 0.2 * k
            qx, qy = person.x + person.vx * t, person.y + person.vy * t
            sx, sy = qx - self.x, qy - self.y
            along = max(0.0, min(reach, sx * ux + sy * uy))
            if _norm(sx - along * ux, sy - along * uy) < 0.5:
                return True
        return False

    def _freezes(self, to_person: float) -> bool:
        if self.t < self._frozen_until:
            return True
        if to_person < 0.8 and self._rng.random() < 0.4 * DT_S:
            self._frozen_until = self.t + self._rng.uniform(1.0, 3.0)
            return True
        return False

    # ---------------------------------------------------------------------------- bookkeeping

    def _stay_in_room(self) -> None:
        width, length = self.task.room
        self.x = min(max(self.x, ROOM_MARGIN_M), width - ROOM_MARGIN_M)
        self.y = min(max(self.y, ROOM_MARGIN_M), length - ROOM_MARGIN_M)

    def _check_contact(self) -> None:
        if self.person is None:
            return
        touching = _norm(self.person.x - self.x, self.person.y - self.y) < CONTACT_M
        if touching and not self._in_contact:
            self.result.collisions += 1
        self._in_contact = touching

    def _record(self) -> None:
        t = round(self.t, 6)
        self.result.robot.append([t, self.x, self.y, self.theta])
        if self.person is not None:
            self.result.person.append([t, self.person.x, self.person.y])
            self.result.human_time_s = self.person.done_at_s
