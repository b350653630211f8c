"""The simulated robot on the bus: obeys control commands, publishes telemetry and summaries.

It behaves as `docs/robot-integration.md` asks a real robot to: on start it runs the trial
(echoing its trial_id), publishes telemetry at 10 Hz of simulated time and, at the end, a
summary with the trajectory, resending it until the server acks it; stop ends the run early
and still reports it; abort ends it without a summary. On start-up it asks the assignment
queryable whether a trial is already running for it, and resumes that one. With a ROS
publisher (``robot-sim --ros``) it publishes each run as ROS 2 traffic instead of telemetry and
a summary (`hcbench_ros.sim`), and the server makes the summary.
"""

from __future__ import annotations

import logging
import threading
import time
import uuid
from collections.abc import Callable
from datetime import timedelta
from typing import TYPE_CHECKING, Any

from analysis.rcm import summarize_trajectory
from hcbench_robot.client import RobotClient
from hcbench_robot.sim.kinematics import (
    DT_S,
    RECORD_EVERY,
    CartonTaskSim,
    SimResult,
    SimTask,
    profile_for,
)
from hcbench_wire.clock import utcnow
from hcbench_wire.schemas import (
    SUMMARY_SCHEMA,
    TELEMETRY_SCHEMA,
    AckMessage,
    ControlMessage,
    TrialOrder,
)

if TYPE_CHECKING:
    from hcbench_ros.sim import RosSimPublisher, RosTraffic

logger = logging.getLogger(__name__)

PERSON_TRACK = "p1"


def task_for(order: TrialOrder, *, profile: str | None = None, seed: int = 0) -> SimTask:
    """The simulation of a trial: a person is present except in robot-alone baselines."""
    protocol = order.protocol
    return SimTask(
        waypoints={name: (point[0], point[1]) for name, point in protocol.waypoints.items()},
        room=(protocol.room.width_m, protocol.room.length_m),
        v_max_mps=protocol.v_max_mps,
        a_max_mps2=protocol.a_max_mps2,
        round_trips=protocol.robot_round_trips,
        person_present=order.kind != "robot_baseline",
        profile=profile or profile_for(order.condition),
        seed=seed + order.trial_id,
    )


def summary_document(
    robot_id: str, order: TrialOrder, result: SimResult, started_at: Any
) -> dict[str, Any]:
    """The hcbench.robot-summary/1 message of a finished (or stopped) run."""
    people = {PERSON_TRACK: result.person} if result.person else {}
    figures = summarize_trajectory(
        result.robot,
        people,
        d_safe=order.protocol.d_safe_m,
        d_social=order.protocol.d_social_m,
    )
    duration_s = result.robot[-1][0] - result.robot[0][0]
    return {
        "schema": SUMMARY_SCHEMA,
        "message_id": str(uuid.uuid4()),
        "robot_id": robot_id,
        "trial_id": order.trial_id,
        "started_at": started_at.isoformat(),
        "ended_at": (started_at + timedelta(seconds=duration_s)).isoformat(),
        "duration_s": figures.duration_s,
        "path_length_m": figures.path_length_m,
        "collisions": result.collisions,
        "v_max_mps": order.protocol.v_max_mps,
        "people": [person.to_dict() for person in figures.people],
        "near_speed_samples_mps": list(figures.near_speed_samples_mps),
        "trajectory": {"robot": result.robot, "people": people},
        "extra": {
            "simulated": True,
            "profile": task_for(order).profile,
            "finished": result.finished,
            "human_time_s": result.human_time_s,
        },
    }


class SimulatedRobot:
    """Runs one trial at a time on its own thread; ``speed`` > 1 runs faster than real time
    (0: as fast as the machine can)."""

    def __init__(
        self,
        client: RobotClient,
        *,
        speed: float = 1.0,
        profile: str | None = None,
        seed: int = 0,
        report: Callable[[str], None] = logger.info,
        ros: RosSimPublisher | None = None,
        people_frame: str = "map",
    ) -> None:
        self.client = client
        self.speed, self.profile, self.seed = speed, profile, seed
        self.report = report
        # With a ROS publisher the motion goes out as ROS 2 traffic (hcbench_ros.sim) instead
        # of JSON telemetry and a summary: the server computes the summary from it.
        self.ros, self.people_frame = ros, people_frame
        self._ros_clock_ns = 0
        self.acks: list[AckMessage | None] = []
        self.runs_reported = threading.Semaphore(0)
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._running_trial: int | None = None
        # A start that came while a run was still ending (its summary stored, the ack on its
        # way back): the console moves on as soon as it sees the summary. Runs next.
        self._next: TrialOrder | None = None
        self._halt: str | None = None

    def listen(self) -> None:
        """Subscribe to control, then pick up a trial already running for this robot."""
        self.client.on_control(self.handle)
        assignment = self.client.query_assignment()
        if assignment is not None and assignment.trial is not None:
            self.report(f"resuming trial {assignment.trial.trial_id} (from the assignment)")
            self.start(assignment.trial)

    def handle(self, message: ControlMessage) -> None:
        if message.command == "start":
            self.start(message)
        elif message.trial_id == self._running_trial:
            self.report(f"{message.command} trial {message.trial_id}")
            self._halt = message.command
        else:
            with self._lock:
                if self._next is not None and self._next.trial_id == message.trial_id:
                    self.report(f"{message.command} trial {message.trial_id} before it ran")
                    self._next = None

    def start(self, order: TrialOrder) -> None:
        if order.kind == "human_baseline":
            self.report(f"trial {order.trial_id} is a human baseline; nothing for a robot to do")
            return
        with self._lock:
            if self._running_trial == order.trial_id:
                return  # a repeated start of the run under way
            if self._running_trial is not None:
                self.report(
                    f"trial {order.trial_id} starts when trial {self._running_trial} has ended"
                )
                self._next = order
                return
            self._running_trial, self._halt = order.trial_id, None
            self._thread = threading.Thread(
                target=self._run, args=(order,), name=f"robot-sim-{order.trial_id}", daemon=True
            )
            self._thread.start()

    def wait_idle(self, timeout_s: float | None = None) -> None:
        thread = self._thread
        if thread is not None:
            thread.join(timeout_s)

    def _run(self, order: TrialOrder) -> None:
        try:
            task = task_for(order, profile=self.profile, seed=self.seed)
            self.report(
                f"trial {order.trial_id}: {order.kind} {order.condition or ''} "
                f"{order.scenario} ({task.profile} profile)"
            )
            started_at = utcnow()
            sim = CartonTaskSim(task)
            if self.ros is not None:
                self._run_ros(sim, order)
                return
            if self._drive(sim, order) == "abort":
                self.report(f"trial {order.trial_id} aborted; no summary")
                return
            document = summary_document(self.client.robot_id, order, sim.result, started_at)
            ack = self.client.publish_summary(document, timeout_s=30.0)
            self.acks.append(ack)
            self.report(_describe(order.trial_id, document, ack))
            self.runs_reported.release()
        except Exception:
            logger.exception("simulated run of trial %s failed", order.trial_id)
        finally:
            with self._lock:
                self._running_trial = None
                pending, self._next = self._next, None
            if pending is not None:
                self.start(pending)

    def _run_ros(self, sim: CartonTaskSim, order: TrialOrder) -> None:
        """Run the trial as ROS traffic: odometry, tf, people and the goal's status."""
        from hcbench_ros.sim import ODOMETRY_PERIOD_NS, RosTraffic

        assert self.ros is not None
        # The stamps are the simulation's clock: sped up, a run's last stamp lies ahead of the
        # wall clock, and the next run must not start before it (ROS clocks never go back).
        t0_ns = max(time.time_ns(), self._ros_clock_ns + ODOMETRY_PERIOD_NS)
        traffic = RosTraffic(self.ros.robot, t0_ns=t0_ns, people_frame=self.people_frame)
        self.ros.publish_all(traffic.start())
        halt = self._drive(sim, order, traffic)
        self.ros.publish_all(traffic.extend(sim.result))
        status = "canceled" if halt else "succeeded" if sim.result.finished else "aborted"
        self.ros.publish_all(traffic.finish(status))
        self._ros_clock_ns = traffic.last_stamp_ns
        self.report(
            f"trial {order.trial_id}: ROS run {status} after {sim.t:.1f} s "
            f"({self.ros.published} messages published so far); the server makes the summary"
        )
        self.runs_reported.release()

    def _drive(
        self, sim: CartonTaskSim, order: TrialOrder, traffic: RosTraffic | None = None
    ) -> str | None:
        """Step the simulation in (scaled) real time, publishing telemetry at 10 Hz (or, with
        ``traffic``, the ROS messages of each new sample)."""
        wall_start = time.monotonic()
        seq = 0
        while sim.step():
            if self._halt is not None:
                return self._halt
            if traffic is not None:
                assert self.ros is not None
                self.ros.publish_all(traffic.extend(sim.result))
            elif round(sim.t / DT_S) % RECORD_EVERY == 0:
                self.client.publish_telemetry(self._telemetry(sim, order, seq))
                seq += 1
            if self.speed > 0:
                lag = sim.t / self.speed - (time.monotonic() - wall_start)
                if lag > 0:
                    time.sleep(lag)
        return self._halt

    def _telemetry(self, sim: CartonTaskSim, order: TrialOrder, seq: int) -> dict[str, Any]:
        person = sim.person
        return {
            "schema": TELEMETRY_SCHEMA,
            "robot_id": self.client.robot_id,
            "stamp": utcnow().isoformat(),
            "seq": seq,
            "trial_id": order.trial_id,
            "pose": {"x": sim.x, "y": sim.y, "theta": sim.theta},
            "velocity": {"linear_mps": sim.speed, "angular_radps": sim.omega},
            "people": [{"track_id": PERSON_TRACK, "x": person.x, "y": person.y}]
            if person is not None
            else [],
        }


def _describe(trial_id: int, document: dict[str, Any], ack: AckMessage | None) -> str:
    head = (
        f"trial {trial_id}: T={document['duration_s']:.1f} s, D={document['path_length_m']:.2f} m, "
        f"{document['collisions']} collision(s)"
    )
    if ack is None:
        return head + "; no ack from the server (summary not confirmed)"
    if ack.outcome == "rejected":
        return head + f"; REJECTED: {ack.reason}"
    where = f"trial {ack.trial_id}" if ack.trial_id else f"unassigned ({ack.reason})"
    return head + f"; summary #{ack.summary_id} {ack.outcome}, {where}"
