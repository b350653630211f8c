"""ROS 2 ingestion: CDR decoded and ingested per second for 20 robots at once, beside a raw Zenoh
subscriber counting the same traffic in the same run; server CPU per message; the end-of-run
summary of a 10-minute trial.

Three processes on loopback TCP, multicast scouting off:

* **robots** (spawned): a zenoh-python session in router mode (standing in for zenohd) with
  20 `hcbench_ros.sim.RosSimPublisher` on it, route rmw_zenoh (33-byte attachments with
  sequence numbers), namespaces ``/robot_0`` .. ``/robot_19``. They publish one simulated
  carton-task run (`hcbench_ros.sim.ros_messages`, encoded once): odometry at 50 Hz, tf and
  people at 10 Hz each, the goal's status at both ends; congestion control BLOCK;
* **server** (this process): the real `RobotBridge` on a migrated SQLite file, connected as a
  Zenoh client, with one study per robot whose protocol has a ``ros`` block; its `RosIngest`
  (`app/bus/ros_ingest.py`) subscribes to the 4 topics of each robot, queues each sample,
  and its worker checks the key's type hash, decodes the CDR (rosbags), feeds the robot's
  `RunRecorder` and relays thinned telemetry to the event hub;
* **raw** (spawned): a client session subscribed to the same 80 keys whose callback counts.

Two loads: **offered** (every robot in real time, 20 x 70 = 1,400 msg/s, for a few seconds)
and **flooded** (each robot's next messages flat out, round-robin over the robots). Messages
per second: decoded (server) from the first publish until the worker is done, against counted
(raw) over the same span. Server CPU is this process's CPU time (every thread: Zenoh's, the
worker, the writer) over that span, per decoded message.

The summary: a 10-minute run (50 Hz odometry + 10 Hz people + 10 Hz tf) decoded into one
`RunRecorder`, then what the server does at the console's stop: `summary_document` at every
pose, thinned to the rates of `SUMMARY_RATES_HZ` until the JSON fits the summary size limit.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

ROBOTS = 20
PACED_S = 10.0
FLOOD_PER_ROBOT = 5_000
TRIAL_S = 600.0
ROUTE = "rmw_zenoh"
DEADLINE_S = 300
SETTLE_S = 2.0
"""A count that has not moved for this long is final."""

WAYPOINTS = {
    "HS": (0.3, 0.3),
    "H1": (1.25, 0.8),
    "H2": (1.25, 3.2),
    "RS": (2.2, 3.7),
    "R1": (0.45, 2.0),
    "R2": (2.05, 2.0),
}


def ros_robot(index: int) -> Any:
    from hcbench_ros.config import RosRobot

    return RosRobot(route=ROUTE, namespace=f"/robot_{index}")


def simulated_run(min_duration_s: float) -> Any:
    """One carton-task run (SNL, a person present) lasting at least ``min_duration_s``."""
    from hcbench_robot.sim.kinematics import CartonTaskSim, SimTask

    round_trips = max(1, int(min_duration_s / 10) + 2)
    task = SimTask(
        waypoints=WAYPOINTS,
        room=(2.5, 4.0),
        v_max_mps=0.3,
        a_max_mps2=0.3,
        round_trips=round_trips,
        cartons=max(3, round_trips),
    )
    result = CartonTaskSim(task).run()
    if result.duration_s < min_duration_s:
        raise RuntimeError(f"the simulated run lasts {result.duration_s} s < {min_duration_s} s")
    return result


# --------------------------------------------------------------------------------------------
# The robots and the raw subscriber: spawned processes
# --------------------------------------------------------------------------------------------


def _robots(endpoint: str, robots: int, messages_needed: int, commands: Any, replies: Any) -> None:
    """Router session + one RosSimPublisher per robot; runs the loads ``commands`` asks for."""
    from hcbench_ros import messages
    from hcbench_ros.sim import ODOMETRY_PERIOD_NS, RosSimPublisher, ros_messages
    from hcbench_wire.zenoh_config import close_quietly, open_session

    # ~70 messages per simulated second and robot.
    result = simulated_run(messages_needed / 70 + 5)
    template = ros_messages(result, ros_robot(0), t0_s=time.time())[:messages_needed]
    # One encoding serves every robot: the payload does not name the topic.
    relative = [
        (topic.removeprefix("/robot_0"), t_ns - template[0][2]) for topic, _, t_ns, _ in template
    ]
    payloads = [messages.encode(message, msgtype) for _, msgtype, _, message in template]
    session = open_session(mode="router", listen=[endpoint])
    publishers = [RosSimPublisher(session, ros_robot(i), f"robot-{i}") for i in range(robots)]
    next_index = [0] * robots
    replies.put(("ready", len(payloads)))
    try:
        while True:
            command, size = commands.get()
            if command == "quit":
                return
            started = time.monotonic()
            sent = 0
            if command == "paced":
                # Every robot in real time: a message goes out once its stamp is due.
                base = [relative[next_index[i]][1] for i in range(robots)]
                horizon_ns = int(size * 1e9)
                while True:
                    due_ns = min(int((time.monotonic() - started) * 1e9), horizon_ns)
                    for i, publisher in enumerate(publishers):
                        k = next_index[i]
                        while k < len(payloads) and relative[k][1] - base[i] <= due_ns:
                            publisher.publish_encoded(f"/robot_{i}{relative[k][0]}", payloads[k])
                            k += 1
                            sent += 1
                        next_index[i] = k
                    if due_ns >= horizon_ns:
                        break
                    time.sleep(ODOMETRY_PERIOD_NS / 4e9)
            else:  # flood: every robot's next `size` messages, round-robin, flat out
                for _ in range(size):
                    for i, publisher in enumerate(publishers):
                        k = next_index[i]
                        if k >= len(payloads):
                            continue
                        publisher.publish_encoded(f"/robot_{i}{relative[k][0]}", payloads[k])
                        next_index[i] = k + 1
                        sent += 1
            replies.put(("done", (started, time.monotonic(), sent)))
    finally:
        for publisher in publishers:
            publisher.close()
        close_quietly(session)


def _raw(endpoint: str, robots: int, commands: Any, replies: Any) -> None:
    """A client session on the same keys whose callback only counts (and notes the time)."""
    from hcbench_wire.zenoh_config import close_quietly, open_session

    session = open_session(mode="client", connect=[endpoint])
    lock = threading.Lock()
    tally = {"count": 0, "first": None, "last": None}

    def count(_sample: Any) -> None:
        now = time.monotonic()
        with lock:
            tally["count"] += 1
            tally["last"] = now
            if tally["first"] is None:
                tally["first"] = now

    def counted() -> int:
        with lock:
            return tally["count"]

    subscribers = [
        session.declare_subscriber(key, count)
        for i in range(robots)
        for key, _spec in ros_robot(i).subscriptions().values()
    ]
    probe = threading.Event()
    # Declared last: once a probe arrives through the router, so do the data keys before it.
    subscribers.append(session.declare_subscriber("bench/probe", lambda _s: probe.set()))
    try:
        while True:
            command, expected = commands.get()
            if command == "quit":
                return
            if command == "probe":
                replies.put(("probe", probe.wait(0.2)))
            else:  # snapshot: the tally since the last one
                if expected:
                    # This subscriber may still be receiving when the server's worker is done:
                    # wait until it counted what was sent, or its count stopped moving.
                    _settle(counted, expected)
                with lock:
                    replies.put(("tally", dict(tally)))
                    tally.update(count=0, first=None, last=None)
    finally:
        for subscriber in subscribers:
            subscriber.undeclare()
        close_quietly(session)


class Child:
    """A spawned helper process answering commands on a queue."""

    def __init__(self, target: Any, *args: Any) -> None:
        context = mp.get_context("spawn")
        self.commands, self.replies = context.Queue(), context.Queue()
        self.process = context.Process(
            target=target, args=(*args, self.commands, self.replies), daemon=True
        )
        self.process.start()

    def ask(self, command: str, size: Any = None, timeout_s: float = DEADLINE_S) -> Any:
        self.commands.put((command, size))
        return self.reply(timeout_s)

    def reply(self, timeout_s: float = DEADLINE_S) -> Any:
        _, value = self.replies.get(timeout=timeout_s)
        return value

    def close(self) -> None:
        if self.process.is_alive():
            self.commands.put(("quit", None))
            self.process.join(30)
        if self.process.is_alive():
            self.process.kill()


# --------------------------------------------------------------------------------------------
# The server: the real bridge in this process
# --------------------------------------------------------------------------------------------


class Server:
    """`RobotBridge` on a migrated SQLite file with one ROS study per robot, as a Zenoh client."""

    def __init__(self, directory: Path, endpoint: str, robots: int) -> None:
        import asyncio

        from sqlmodel import Session

        from app.bus.bridge import RobotBridge
        from app.config import Settings
        from app.db import make_engine, upgrade_database
        from app.events import LocalEventHub
        from app.heap import freeze_startup_heap, tune_collector
        from hcbench_wire.clock import utcnow
        from tests import factories

        url = f"sqlite:///{directory / 'bench.sqlite3'}"
        upgrade_database(url)
        self.engine = make_engine(url)
        with Session(self.engine) as db:
            for i in range(robots):
                study = factories.make_carton_study(db, slug=f"ros-{i}", robot_id=f"robot-{i}")
                study.protocol = {**study.protocol, "ros": ros_robot(i).model_dump(mode="json")}
                study.frozen_at = utcnow()  # an active study: the bus listens to its robot
                db.add(study)
                db.commit()
        self.loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self.loop.run_forever, daemon=True)
        self._thread.start()
        self.hub = LocalEventHub()
        self.telemetry_events = 0

        def on_event(event: Any) -> None:
            if event.type == "robot.telemetry":
                self.telemetry_events += 1

        self.hub.subscribe(on_event)
        settings = Settings(
            _env_file=None,
            environment="test",
            database_url=url,
            secret_key="b" * 48,
            data_dir=directory,
            zenoh_mode="client",
            zenoh_listen=[],
            zenoh_connect=[endpoint],
        )
        self.bridge = RobotBridge(settings, engine=self.engine, events=self.hub, loop=self.loop)
        self.bridge.start()
        expected = robots * 4 + 1  # 4 topics each, and the route's liveliness subscriber
        deadline = time.monotonic() + 60
        while self.bridge.ros.health()["subscribers"] < expected:
            if time.monotonic() > deadline:
                raise RuntimeError(f"the ROS subscribers were not declared: {self.health()}")
            time.sleep(0.05)
        # What `hcbench serve` does once started (app/heap.py).
        tune_collector()
        freeze_startup_heap()

    def health(self) -> dict[str, Any]:
        return self.bridge.ros.health()

    def close(self) -> None:
        self.bridge.stop()
        self.loop.call_soon_threadsafe(self.loop.stop)
        self._thread.join(5)
        self.engine.dispose()


def _settle(read: Any, target: int, deadline_s: float = DEADLINE_S) -> float:
    """When ``read()`` reached ``target`` (or last moved, when it stopped short of it)."""
    end = time.monotonic() + deadline_s
    last, last_change = read(), time.monotonic()
    while last < target and time.monotonic() - last_change < SETTLE_S:
        if time.monotonic() > end:
            break
        time.sleep(0.002)
        value = read()
        if value != last:
            last, last_change = value, time.monotonic()
    return time.monotonic() if last >= target else last_change


def _load(server: Server, robots: Child, raw: Child, command: str, size: float) -> dict[str, Any]:
    """One load: publish, wait for the server's worker and the raw subscriber, compare."""
    ros = server.bridge.ros

    def handled() -> int:
        # Every sample ends decoded or as a (counted) dead letter: refused or dropped at the
        # full queue.
        return ros.counters["decoded"] + ros.counters["dead_letters"]

    before = dict(ros.counters)
    handled_before = handled()
    cpu_before = time.process_time()
    started, published, sent = robots.ask(command, size)
    finished = _settle(lambda: handled() - handled_before, sent)
    cpu_s = time.process_time() - cpu_before
    tally = raw.ask("snapshot", sent)
    after = dict(ros.counters)
    delta = {name: after[name] - before[name] for name in after}
    span_s = max(finished - started, 1e-9)
    raw_span_s = max((tally["last"] or started) - started, 1e-9)
    decoded_per_s = delta["decoded"] / span_s
    raw_per_s = tally["count"] / raw_span_s
    return {
        "sent": sent,
        "publish_s": round(published - started, 3),
        "raw_counted": tally["count"],
        "raw_per_s": round(raw_per_s),
        "server_received": delta["samples"],
        "decoded": delta["decoded"],
        "decoded_per_s": round(decoded_per_s),
        "dropped_queue_full": delta["dropped_queue_full"],
        "dead_letters": delta["dead_letters"],
        "telemetry_relayed": delta["telemetry_relayed"],
        "seconds": round(span_s, 3),
        "ratio_to_raw": round(decoded_per_s / raw_per_s, 3) if raw_per_s else None,
        "server_cpu_s": round(cpu_s, 3),
        "server_cpu_us_per_message": round(cpu_s / delta["decoded"] * 1e6, 1)
        if delta["decoded"]
        else None,
    }


def _probe(raw: Child, endpoint: str) -> None:
    """Wait until the raw subscriber's declarations have reached the router."""
    from hcbench_wire.zenoh_config import close_quietly, open_session

    session = open_session(mode="client", connect=[endpoint])
    try:
        deadline = time.monotonic() + 60
        while True:
            session.put("bench/probe", b"?")
            if raw.ask("probe"):
                return
            if time.monotonic() > deadline:
                raise RuntimeError("the raw subscriber never heard the probe")
    finally:
        close_quietly(session)


def ingest(
    directory: Path, *, robots: int = ROBOTS, paced_s: float = PACED_S, flood: int = FLOOD_PER_ROBOT
) -> dict[str, Any]:
    """The offered and the flooded load against the server and the raw subscriber."""
    from tests.support.bus import loopback_endpoint

    endpoint = loopback_endpoint()
    needed = int(paced_s * 70) + flood + 10
    publishers = Child(_robots, endpoint, robots, needed)
    server = raw = None
    try:
        publishers.reply()  # ready: the router listens, the publishers are declared
        server = Server(directory, endpoint, robots)
        raw = Child(_raw, endpoint, robots)
        _probe(raw, endpoint)
        raw.ask("snapshot")  # start counting from zero
        offered = _load(server, publishers, raw, "paced", paced_s)
        flooded = _load(server, publishers, raw, "flood", flood)
        health = server.health()
    finally:
        for child in (raw, publishers):
            if child is not None:
                child.close()
        if server is not None:
            server.close()
    return {
        "robots": robots,
        "route": ROUTE,
        "offered_rate_per_s": robots * 70,
        "paced_s": paced_s,
        "flood_per_robot": flood,
        "offered": offered,
        "flooded": flooded,
        "server_health": health,
    }


# --------------------------------------------------------------------------------------------
# The end-of-run summary of a long trial
# --------------------------------------------------------------------------------------------


def trial_summary(trial_s: float = TRIAL_S) -> dict[str, Any]:
    """A ``trial_s`` run's messages decoded into one RunRecorder; the summary at stop, timed."""
    from app.bus.ros_ingest import SUMMARY_RATES_HZ
    from hcbench_ros import messages
    from hcbench_ros.run import RunRecorder
    from hcbench_ros.sim import ros_messages

    robot = ros_robot(1)
    result = simulated_run(trial_s)
    batch = ros_messages(result, robot, t0_s=1_797_000_000.0)
    horizon_ns = batch[0][2] + int(trial_s * 1e9)
    roles = {robot.topic_name(spec): role for role, (_, spec) in robot.subscriptions().items()}
    recorder = RunRecorder(robot.frames)
    counts: dict[str, int] = {}
    started = time.perf_counter()
    for topic, msgtype, t_ns, message in batch:
        if t_ns > horizon_ns:
            break  # stamp order: the trial's ten minutes are in
        decoded = messages.decode(messages.encode(message, msgtype), msgtype)
        recorder.add(roles[topic], decoded, topic=topic, msgtype=msgtype, time_ns=t_ns)
        counts[roles[topic]] = counts.get(roles[topic], 0) + 1
    feed_s = time.perf_counter() - started
    start_s, end_s = batch[0][2] / 1e9, horizon_ns / 1e9

    def summarise(max_rate_hz: float | None) -> tuple[dict[str, Any], bytes]:
        document = recorder.summary_document(
            robot_id="robot-1",
            trial_id=1,
            d_safe_m=0.2,
            d_social_m=0.4,
            v_max_mps=0.3,
            start_s=start_s,
            end_s=end_s,
            route=robot.route,
            max_rate_hz=max_rate_hz,
        )
        assert document is not None
        return document, json.dumps(document, separators=(",", ":")).encode()

    # The first call also pays one-off costs (imports, numpy's first use): timed apart.
    timings = []
    for _ in range(3):
        started = time.perf_counter()
        _, full_raw = summarise(None)
        timings.append(time.perf_counter() - started)
    first_s, full_s = timings[0], min(timings[1:])
    # What the server does at stop: every pose first, thinner until it fits 4 MiB.
    limit = 4 * 1024 * 1024
    started = time.perf_counter()
    for rate in SUMMARY_RATES_HZ:
        document, raw = summarise(rate)
        if len(raw) <= limit:
            break
    at_stop_s = time.perf_counter() - started
    return {
        "trial_s": trial_s,
        "messages": counts,
        "decode_and_record_s": round(feed_s, 2),
        "summary_first_call_s": round(first_s, 3),
        "summary_every_pose_s": round(full_s, 3),
        "summary_every_pose_bytes": len(full_raw),
        "summary_at_stop_s": round(at_stop_s, 3),
        "summary_at_stop_rate_hz": rate,
        "summary_at_stop_bytes": len(raw),
        "robot_poses_in_summary": len(document["trajectory"]["robot"]),
        "duration_s": document["duration_s"],
        "path_length_m": round(document["path_length_m"], 3),
    }


def decode_cost(samples: int = 2_000) -> dict[str, float]:
    """Microseconds per message of the steps the worker runs, on one Odometry and one People."""
    from hcbench_ros import keys, messages
    from hcbench_ros.run import RunRecorder
    from hcbench_ros.sim import ros_messages

    robot = ros_robot(1)
    batch = ros_messages(simulated_run(samples / 50 + 5), robot, t0_s=1_797_000_000.0)
    odometry = [m for m in batch if m[1] == "nav_msgs/msg/Odometry"][:samples]
    people = [m for m in batch if m[1] == "people_msgs/msg/People"][: samples // 5]
    figures: dict[str, float] = {}
    for name, items in (("odometry", odometry), ("people", people)):
        payloads = [messages.encode(m, t) for _, t, _, m in items]
        started = time.perf_counter()
        decoded = [messages.decode(p, items[0][1]) for p in payloads]
        figures[f"{name}_decode_us"] = round((time.perf_counter() - started) / len(items) * 1e6, 1)
        recorder = RunRecorder(robot.frames)
        started = time.perf_counter()
        for message in decoded:
            recorder.add(name, message, topic=items[0][0], msgtype=items[0][1])
        figures[f"{name}_record_us"] = round((time.perf_counter() - started) / len(items) * 1e6, 1)
    from app.bus.ros_ingest import type_mismatch

    key = keys.data_key(ROUTE, topic="/robot_1/odom", msgtype="nav_msgs/msg/Odometry")
    spec = robot.topics.odometry
    # The worker checks a key's type and hash once (RobotFeed.checked_keys) and keeps each
    # role's topic per robot (RobotFeed.specs): neither is a per-message cost.
    started = time.perf_counter()
    for _ in range(samples):
        type_mismatch(ROUTE, key, spec, robot)
    figures["type_check_us"] = round((time.perf_counter() - started) / samples * 1e6, 1)
    attachment = keys.make_attachment(1, 2, b"g" * 16)
    started = time.perf_counter()
    for _ in range(samples):
        keys.parse_attachment(attachment)
    figures["attachment_us"] = round((time.perf_counter() - started) / samples * 1e6, 1)
    return figures


def run(quick: bool = False) -> dict[str, Any]:
    import logging

    for name in ("app.bus", "hcbench_wire"):
        logging.getLogger(name).setLevel(logging.ERROR)
    with tempfile.TemporaryDirectory(prefix="hcbench-ros-") as tmp:
        return {
            "ingest": ingest(
                Path(tmp),
                robots=ROBOTS,
                paced_s=3.0 if quick else PACED_S,
                flood=1_000 if quick else FLOOD_PER_ROBOT,
            ),
            "summary": trial_summary(60.0 if quick else TRIAL_S),
            "cost": decode_cost(500 if quick else 2_000),
        }


def report(result: dict[str, Any]) -> list[str]:
    ingest_figures, summary, cost = result["ingest"], result["summary"], result["cost"]
    lines = [
        f"{ingest_figures['robots']} robots over {ingest_figures['route']}, odometry 50 Hz + tf "
        f"10 Hz + people 10 Hz each ({ingest_figures['offered_rate_per_s']:,} msg/s offered)",
        "| load | sent | raw Zenoh subscriber | hcbench decoded + ingested | ratio | server CPU |",
        "|---|---|---|---|---|---|",
    ]
    for name, label in (("offered", "offered rate"), ("flooded", "flooded")):
        f = ingest_figures[name]
        lines.append(
            f"| {label} | {f['sent']:,} in {f['publish_s']} s | {f['raw_counted']:,} "
            f"({f['raw_per_s']:,}/s) | {f['decoded']:,} ({f['decoded_per_s']:,}/s; "
            f"{f['dropped_queue_full']:,} dropped at the queue) | {f['ratio_to_raw']} | "
            f"{f['server_cpu_us_per_message']} µs/msg |"
        )
    s = summary
    kept = (
        f"thinned to {s['summary_at_stop_rate_hz']} Hz"
        if s["summary_at_stop_rate_hz"]
        else "every pose kept"
    )
    lines.append(
        f"{s['trial_s'] / 60:g}-minute trial ({s['messages']}): summary at stop "
        f"{s['summary_at_stop_s']} s ({s['robot_poses_in_summary']:,} poses, {kept}, "
        f"{s['summary_at_stop_bytes']:,} bytes of JSON); a process's first summary "
        f"{s['summary_first_call_s']} s; target <= 1 s"
    )
    lines.append(
        f"per message: decode odometry {cost['odometry_decode_us']} µs, people "
        f"{cost['people_decode_us']} µs; RunRecorder.add {cost['odometry_record_us']} / "
        f"{cost['people_record_us']} µs; attachment {cost['attachment_us']} µs; once per key: "
        f"the type and hash check {cost['type_check_us']} µs"
    )
    return lines
