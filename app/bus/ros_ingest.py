"""Live ROS 2 ingestion: what a Nav2 robot publishes over Zenoh becomes its trial's summary.

For every robot with a ``ros`` block in an active study protocol
(:func:`app.services.ros_robots.ros_targets`, polled every :data:`ROS_REFRESH_EVERY_S` and
at once when a trial starts for a robot not yet known), :class:`RosIngest` declares one Zenoh
subscriber per topic the block names (``RosRobot.subscriptions()``, never ``<ns>/**``) and a
liveliness subscriber per route and domain (with history, so tokens declared before the
server started count) that tells which of those topics are offered, and as which type.

Zenoh's callbacks only copy the bytes into a bounded queue (:class:`RosQueue`; beyond it a
sample is dropped, counted and dead-lettered at a bounded rate). One worker thread takes the
samples in arrival order, checks an rmw_zenoh key's type and hash against the expected type,
decodes the CDR (``hcbench_ros.messages.decode``), feeds the robot's
:class:`~hcbench_ros.run.RunRecorder` and relays the live map's telemetry (thinned as JSON
telemetry is). Bad samples become dead letters saying why; the next one is processed as usual.

Trial boundaries come from the console: the bridge's command sink (:class:`RosCommandTap`)
queues a marker behind the samples already received when a trial is started, stopped or
aborted (an aborted trial gets no summary, as with a JSON robot). The
trial covers the odometry stamps received between the two markers (robot clocks need not
agree with the server's). On stop the recorder's ``summary_document`` is offered to the
summary lane of that robot as if it had come off the bus, so storing, placement, dedup,
metrics and events run unchanged. A navigation goal that ends while no trial is open is
summarised on its own and stored unassigned, like a JSON summary without a trial.

zenoh-python calls each subscriber's callback on a thread of its own: samples of one topic
arrive in order, topics among themselves do not. The summary does not depend on it (the
recorder orders by header stamps); the live pose and a goal's end time do, by a message or
two for a robot publishing in real time.
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from collections import OrderedDict, deque
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime
from typing import Any

import sqlalchemy as sa
import zenoh

from app.bus.subscriber import RawMessage
from app.db import session_scope
from app.events import Event, RobotCommand
from app.services.robot_summaries import DEAD_LETTER_RAW_BYTES, RejectedMessage
from app.services.ros_robots import RosTarget, ros_targets
from hcbench_ros import keys as ros_keys, messages
from hcbench_ros.config import RosRobot, TopicSpec
from hcbench_ros.run import RunRecorder
from hcbench_wire.clock import utcnow
from hcbench_wire.keys import RobotKeys

logger = logging.getLogger(__name__)

ROS_REFRESH_EVERY_S = 5.0
"""How often the active protocols are read again for robots' ``ros`` blocks."""
ROS_QUEUE_MAX_MESSAGES = 50_000
"""Samples waiting for the worker (20 robots at ~70 Hz: about half a minute of backlog)."""
ROS_QUEUE_MAX_BYTES = 64 * 1024 * 1024
ROS_DEAD_LETTER_EVERY_S = 10.0
"""One dead letter per robot, topic and kind of fault per this many seconds (50 Hz of garbage
must not fill the table); every one is counted."""
IDLE_KEEP_S = 60.0
"""With no trial open and no goal running, a robot's messages older than this are forgotten."""
FORGET_EVERY_S = 5.0
DONE_GOALS_MAX = 1000
OFFERS_MAX = 10_000
PENDING_SUMMARIES_MAX = 16
"""Summaries per robot waiting for room in the writer's queue (a ROS robot never resends)."""
SUMMARY_RATES_HZ: tuple[float | None, ...] = (None, 20.0, 10.0, 5.0)
"""Pose rates tried in turn until a summary fits the size limit (None: every pose)."""
ROLE_LABELS = {
    "odometry": "odometry",
    "tf": "tf",
    "people": "people",
    "navigation_status": "navigation status",
}


@dataclass(frozen=True)
class RosSample:
    """A sample as it came off the bus, for one robot's topic."""

    robot_id: str
    role: str
    key: str
    payload: bytes
    attachment: bytes | None
    received_at: datetime


@dataclass(frozen=True)
class TrialBoundary:
    """The console started or stopped a robot's trial (queued behind the samples before it)."""

    robot_id: str
    command: RobotCommand
    context: dict[str, Any]


class RosQueue:
    """Samples and trial markers for the worker, bounded in count and bytes. Thread-safe."""

    def __init__(self, max_messages: int, max_bytes: int) -> None:
        self.max_messages, self.max_bytes = max_messages, max_bytes
        self.bytes = 0
        self.dropped = 0
        self._items: deque[RosSample | TrialBoundary] = deque()
        self._stopping = False
        self._changed = threading.Condition()

    def __len__(self) -> int:
        return len(self._items)

    def offer(self, item: RosSample | TrialBoundary) -> bool:
        """Queue an item; False (and counted) when the queue is full. Markers always get in."""
        size = len(item.payload) if isinstance(item, RosSample) else 0
        with self._changed:
            if isinstance(item, RosSample) and (
                len(self._items) >= self.max_messages or self.bytes + size > self.max_bytes
            ):
                self.dropped += 1
                return False
            self._items.append(item)
            self.bytes += size
            self._changed.notify()
        return True

    def take(self, timeout: float, max_items: int = 500) -> tuple[list[Any], bool]:
        """Up to ``max_items`` in arrival order, waiting up to ``timeout`` for the first; True
        once stopped and empty."""
        with self._changed:
            self._changed.wait_for(lambda: self._items or self._stopping, timeout)
            batch = []
            while self._items and len(batch) < max_items:
                item = self._items.popleft()
                if isinstance(item, RosSample):
                    self.bytes -= len(item.payload)
                batch.append(item)
            return batch, self._stopping and not self._items

    def stop(self) -> None:
        with self._changed:
            self._stopping = True
            self._changed.notify_all()


@dataclass
class TopicCounts:
    """What one configured topic delivered since the server started listening.

    ``gaps`` and ``missing`` are the robot's recorder's (``hcbench_ros.run.TopicTally``: jumps
    in the sequence numbers, and the numbers skipped in them), copied in when reported, so
    the robot's report and its summaries count them one way.
    """

    messages: int = 0
    decoded: int = 0
    dead_letters: int = 0
    gaps: int = 0
    missing: int = 0
    last_key: str | None = None
    last_received_at: datetime | None = None

    def as_dict(self) -> dict[str, Any]:
        return {
            "messages": self.messages,
            "decoded": self.decoded,
            "dead_letters": self.dead_letters,
            "gaps": self.gaps,
            "missing": self.missing,
            "last_key": self.last_key,
            "last_received_at": (
                self.last_received_at.isoformat() if self.last_received_at else None
            ),
        }


@dataclass
class OpenTrial:
    """A trial the console started for a robot, as the worker sees it."""

    trial_id: int | None
    kind: str
    d_safe_m: float
    d_social_m: float
    v_max_mps: float
    start_s: float | None = None
    """The first odometry stamp received after the start marker."""


@dataclass
class RobotFeed:
    """The worker's state for one robot: its recorder, open trial, live pose and counts."""

    target: RosTarget
    recorder: RunRecorder
    specs: dict[str, TopicSpec]
    """role -> the topic the protocol names for it."""
    checked_keys: set[str] = field(default_factory=set)
    """Data keys whose type and hash were found to be the expected ones."""
    counts: dict[str, TopicCounts] = field(default_factory=dict)
    trial: OpenTrial | None = None
    last_odometry_s: float | None = None
    last_pose: tuple[float, float, float] | None = None
    """The robot's latest pose in the map frame (for people given in its base frame)."""
    map_from_odom: tuple[float, float, float] = (0.0, 0.0, 0.0)
    people: list[dict[str, Any]] = field(default_factory=list)
    done_goals: OrderedDict[str, None] = field(default_factory=OrderedDict)
    pending_summaries: deque[Any] = field(
        default_factory=lambda: deque(maxlen=PENDING_SUMMARIES_MAX)
    )
    last_forget: float = 0.0
    last_telemetry: float = -1e9


def _compose(
    frame: tuple[float, float, float], x: float, y: float, yaw: float
) -> tuple[float, float, float]:
    """A pose given in ``frame`` (x, y, yaw of the frame in its parent), in the parent."""
    fx, fy, fyaw = frame
    cos, sin = math.cos(fyaw), math.sin(fyaw)
    heading = (fyaw + yaw + math.pi) % (2 * math.pi) - math.pi
    return fx + cos * x - sin * y, fy + sin * x + cos * y, heading


def expected_hash(spec: TopicSpec, robot: RosRobot) -> str:
    if robot.distro == "humble":
        return ros_keys.HUMBLE_TYPE_HASH
    return messages.type_hash(spec.type, robot.distro)


def type_mismatch(route: str, key: str, spec: TopicSpec, robot: RosRobot) -> str | None:
    """Why an rmw_zenoh key's type or type hash is not the expected one (None: it is)."""
    if route != "rmw_zenoh":
        return None  # the bridge's keys carry no type: the CDR decode is the check
    parsed = ros_keys.parse_data_key("rmw_zenoh", key)
    if parsed is None or parsed.dds_type is None:
        return f"key {key!r} is not an rmw_zenoh data key <domain>/<topic>/<dds type>/<hash>"
    expected_dds, expected = messages.dds_type_name(spec.type), expected_hash(spec, robot)
    got_hash = parsed.type_hash or ""
    if parsed.dds_type == expected_dds and got_hash in (expected, ros_keys.HUMBLE_TYPE_HASH):
        return None
    try:
        got_type = messages.ros_type_name(parsed.dds_type)
    except ValueError:
        got_type = parsed.dds_type
    return (
        f"expected {spec.type} ({expected}), got {got_type} ({got_hash}) on "
        f"{robot.topic_name(spec)}; make the robot publish {spec.type} there, or change the "
        "protocol's ros block"
    )


def _other_hashes(robot: RosRobot, spec: TopicSpec, offers: list[ros_keys.Offer]) -> list[str]:
    """Type hashes announced for the expected type that are not the expected one (rmw_zenoh)."""
    if robot.route != "rmw_zenoh" or not offers:
        return []
    accepted = {expected_hash(spec, robot), ros_keys.HUMBLE_TYPE_HASH, None}
    return sorted({o.type_hash for o in offers if o.type_hash not in accepted})  # type: ignore[misc]


def discovery_lines(
    robot: RosRobot, offers: list[ros_keys.Offer], counts: dict[str, TopicCounts]
) -> list[dict[str, Any]]:
    """Per configured topic: is it offered, as which type (and hash), and what arrived."""
    lines = []
    for role, (_key, spec) in robot.subscriptions().items():
        topic = robot.topic_name(spec)
        publishers = [o for o in offers if o.topic == topic and o.kind == "publisher"]
        offered = sorted({o.msgtype for o in publishers})
        label = ROLE_LABELS.get(role, role)
        hashes = _other_hashes(robot, spec, [o for o in publishers if o.msgtype == spec.type])
        if spec.type in offered and hashes:
            # The type's definition differs (another distro, or a changed .msg): samples
            # would be dead-lettered as type-hash mismatches.
            state = "wrong_hash"
            text = (
                f"{topic} is offered as {spec.type} with type hash {', '.join(hashes)}; the "
                f"protocol's distro {robot.distro} expects {expected_hash(spec, robot)}"
            )
        elif spec.type in offered:
            state, text = "publishing", f"publishing {topic} as {spec.type}"
        elif offered:
            state = "wrong_type"
            text = f"{topic} is offered as {', '.join(offered)}, the protocol expects {spec.type}"
        else:
            state = "missing"
            text = f"no {label} topic found (expected {topic} as {spec.type})"
        lines.append(
            {
                "role": role,
                "topic": topic,
                "expected_type": spec.type,
                "offered_types": offered,
                "state": state,
                "text": text,
                **counts.get(role, TopicCounts()).as_dict(),
            }
        )
    if robot.topics.people is None:
        lines.append(
            {
                "role": "people",
                "topic": None,
                "expected_type": None,
                "offered_types": [],
                "state": "not_configured",
                "text": "no people topic configured: the summary has no people",
            }
        )
    return lines


def discovery_report(bridge: Any, target: RosTarget) -> dict[str, Any]:
    """The robot's discovery report from the running bridge, or offline without one."""
    return offline_discovery(target) if bridge is None else bridge.ros.discovery(target)


def offline_discovery(target: RosTarget, *, listening: bool = False) -> dict[str, Any]:
    """The discovery report of a robot nothing was heard from (the bus is off, or the block is
    newer than the last poll)."""
    robot = target.ros
    return {
        "robot_id": target.robot_id,
        "study": target.study,
        "route": robot.route,
        "namespace": robot.namespace,
        "domain": robot.domain,
        "distro": robot.distro,
        "listening": listening,
        "topics": discovery_lines(robot, [], {}),
        "trial_open": False,
    }


class RosCommandTap:
    """The robot command sink the bridge offers: sends as before, and tells :class:`RosIngest`
    when a trial starts or stops (``recent`` and ``close`` are the wrapped sink's)."""

    def __init__(self, inner: Any, ingest: RosIngest) -> None:
        self.inner, self._ingest = inner, ingest

    @property
    def recent(self) -> Any:
        return self.inner.recent

    def send(self, robot_id: str, command: RobotCommand, context: dict[str, Any]) -> None:
        self.inner.send(robot_id, command, context)
        self._ingest.on_command(robot_id, command, context)

    def close(self) -> None:
        self.inner.close()


class RosIngest:
    """Subscribes to the ROS 2 topics of the active protocols' robots and ingests them."""

    def __init__(
        self,
        *,
        engine: sa.Engine,
        keys: RobotKeys,
        summaries: Callable[[Any], bool],
        dead_letters: Callable[[RejectedMessage], None],
        telemetry: Callable[[Event], None],
        seen: Callable[[str, datetime], None],
        trial_of: Callable[[str], Any],
        shed_telemetry: Callable[[], bool] = lambda: False,
        events_per_robot_hz: float = 5.0,
        refresh_every_s: float = ROS_REFRESH_EVERY_S,
        max_messages: int = ROS_QUEUE_MAX_MESSAGES,
        max_bytes: int = ROS_QUEUE_MAX_BYTES,
        summary_max_bytes: int = 4 * 1024 * 1024,
    ) -> None:
        self._engine, self._keys = engine, keys
        self._summaries, self._dead_letters, self._telemetry = summaries, dead_letters, telemetry
        self._seen, self._trial_of, self._shed = seen, trial_of, shed_telemetry
        self._min_interval_s = 1.0 / events_per_robot_hz if events_per_robot_hz > 0 else 0.0
        self._refresh_every_s = refresh_every_s
        self._summary_max_bytes = summary_max_bytes
        self.queue = RosQueue(max_messages, max_bytes)
        self._targets: dict[str, RosTarget] = {}
        self._feeds: dict[str, RobotFeed] = {}
        self._session: zenoh.Session | None = None
        self._subscribers: dict[tuple[str, ...], Any] = {}
        self._offers: dict[tuple[str, int], dict[str, ros_keys.Offer]] = {}
        self._offers_lock = threading.Lock()
        self._declare_lock = threading.RLock()
        self._last_dead_letter: dict[tuple[str, str, str], float] = {}
        self._dead_letter_lock = threading.Lock()
        self._thread = threading.Thread(target=self._run, name="hcbench-bus-ros", daemon=True)
        self.counters = {
            "samples": 0,
            "decoded": 0,
            "dead_letters": 0,
            "dropped_queue_full": 0,
            "summaries": 0,
            "telemetry_relayed": 0,
            "liveliness_changes": 0,
        }
        self.error: str | None = None

    # --- life cycle ------------------------------------------------------------------------

    def start(self) -> None:
        self.refresh()
        self._thread.start()

    def stop(self) -> None:
        self.undeclare()
        self.queue.stop()
        if self._thread.is_alive():
            self._thread.join(timeout=30)

    def declare(self, session: zenoh.Session) -> None:
        """The bus (re)opened: declare the subscribers of the known robots on it."""
        with self._declare_lock:
            self._session = session
            self._subscribers = {}
            with self._offers_lock:
                self._offers = {}
            self._sync_subscribers()

    def undeclare(self) -> None:
        with self._declare_lock:
            for subscriber in self._subscribers.values():
                try:
                    subscriber.undeclare()
                except Exception:
                    logger.debug("undeclaring %r failed", subscriber, exc_info=True)
            self._subscribers, self._session = {}, None

    def refresh(self) -> None:
        """Read the active protocols' ``ros`` blocks again; (un)declare what changed."""
        try:
            with session_scope(self._engine) as session:
                targets = ros_targets(session)
        except sa.exc.SQLAlchemyError as exc:  # the next round tries again
            self.error = f"cannot read the robots' ros blocks: {exc.__class__.__name__}"
            logger.warning("%s: %s", self.error, exc)
            return
        self.error = None
        with self._declare_lock:
            # An unchanged block keeps its object: the worker tells a change by identity.
            self._targets = {
                robot_id: old if (old := self._targets.get(robot_id)) == target else target
                for robot_id, target in targets.items()
            }
            self._sync_subscribers()

    def _wanted(self) -> dict[tuple[str, ...], tuple[str, Callable[[zenoh.Sample], None], bool]]:
        wanted: dict[tuple[str, ...], tuple[str, Callable[[zenoh.Sample], None], bool]] = {}
        for robot_id, target in self._targets.items():
            robot = target.ros
            for role, (key, _spec) in robot.subscriptions().items():
                wanted[("data", robot_id, role, key)] = (
                    key,
                    self._on_data(robot_id, role),
                    False,
                )
            selector = ros_keys.liveliness_selector(robot.route, domain=robot.domain)
            wanted[("alive", robot.route, selector)] = (
                selector,
                self._on_token(robot.route, robot.domain),
                True,
            )
        return wanted

    def _sync_subscribers(self) -> None:
        session = self._session
        if session is None:
            return
        wanted = self._wanted()
        for name in list(self._subscribers.keys() - wanted.keys()):
            try:
                self._subscribers.pop(name).undeclare()
            except Exception:
                logger.debug("undeclaring %s failed", name, exc_info=True)
        for name, (key, callback, liveliness) in wanted.items():
            if name in self._subscribers:
                continue
            try:
                if liveliness:
                    # history: tokens declared before the server (re)started are seen at once.
                    subscriber = session.liveliness().declare_subscriber(
                        key, callback, history=True
                    )
                else:
                    subscriber = session.declare_subscriber(key, callback)
            except Exception as exc:
                logger.warning("cannot subscribe to ROS key %s: %s", key, exc)
                continue
            self._subscribers[name] = subscriber

    # --- Zenoh's threads: copy and queue, never block ---------------------------------------

    def _on_data(self, robot_id: str, role: str) -> Callable[[zenoh.Sample], None]:
        def on_sample(sample: zenoh.Sample) -> None:
            try:
                attachment = sample.attachment
                item = RosSample(
                    robot_id=robot_id,
                    role=role,
                    key=str(sample.key_expr),
                    payload=sample.payload.to_bytes(),
                    attachment=attachment.to_bytes() if attachment is not None else None,
                    received_at=utcnow(),
                )
                self.counters["samples"] += 1
                if not self.queue.offer(item):
                    self.counters["dropped_queue_full"] += 1
                    self._dead_letter(
                        item,
                        "queue",
                        f"the server's ROS queue was full ({len(self.queue)} samples waiting); "
                        "this sample was dropped unread",
                    )
            except Exception:  # never raise into Zenoh's thread
                logger.exception("could not queue a ROS sample")

        return on_sample

    def _on_token(self, route: str, domain: int) -> Callable[[zenoh.Sample], None]:
        def on_sample(sample: zenoh.Sample) -> None:
            try:
                key = str(sample.key_expr)
                offer = ros_keys.parse_liveliness(route, key)  # type: ignore[arg-type]
                if offer is None:
                    return
                self.counters["liveliness_changes"] += 1
                with self._offers_lock:
                    offers = self._offers.setdefault((route, domain), {})
                    if sample.kind == zenoh.SampleKind.PUT:
                        if len(offers) < OFFERS_MAX or key in offers:
                            offers[key] = offer
                    else:
                        offers.pop(key, None)
            except Exception:  # never raise into Zenoh's thread
                logger.exception("could not note a ROS liveliness token")

        return on_sample

    def on_command(self, robot_id: str, command: RobotCommand, context: dict[str, Any]) -> None:
        """The console started, stopped or aborted a trial: queue its boundary."""
        self.queue.offer(TrialBoundary(robot_id, command, dict(context)))

    # --- the worker ------------------------------------------------------------------------

    def _run(self) -> None:
        next_refresh = time.monotonic() + self._refresh_every_s
        while True:
            wait = max(0.0, next_refresh - time.monotonic())
            batch, stopping = self.queue.take(min(wait, 1.0))
            for item in batch:
                try:
                    if isinstance(item, TrialBoundary):
                        self._boundary(item)
                    else:
                        self._ingest(item)
                except Exception:  # never stop the worker: the next sample is processed
                    logger.exception("could not ingest a ROS message from %s", item.robot_id)
            self._housekeeping()
            if stopping:
                return
            if time.monotonic() >= next_refresh:
                self.refresh()
                next_refresh = time.monotonic() + self._refresh_every_s

    def _feed(self, robot_id: str) -> RobotFeed | None:
        target = self._targets.get(robot_id)
        if target is None:
            return None
        feed = self._feeds.get(robot_id)
        if feed is None or feed.target is not target:
            feed = RobotFeed(
                target=target,
                recorder=RunRecorder(target.ros.frames),
                specs={role: spec for role, (_key, spec) in target.ros.subscriptions().items()},
            )
            self._feeds[robot_id] = feed
        return feed

    def _ingest(self, item: RosSample) -> None:
        feed = self._feed(item.robot_id)
        if feed is None:
            return  # the robot's block went away since the sample arrived
        robot = feed.target.ros
        spec = feed.specs[item.role]
        counts = feed.counts.setdefault(item.role, TopicCounts())
        counts.messages += 1
        counts.last_key, counts.last_received_at = item.key, item.received_at
        # One key per publisher: a key checked once is good for the rest of its samples.
        mismatch = (
            None
            if item.key in feed.checked_keys
            else (type_mismatch(robot.route, item.key, spec, robot))
        )
        if mismatch is None and len(feed.checked_keys) < OFFERS_MAX:
            feed.checked_keys.add(item.key)
        if mismatch is not None:
            counts.dead_letters += 1
            self._dead_letter(item, "type", mismatch)
            return
        try:
            message = messages.decode(item.payload, spec.type, robot.distro)
        except messages.CdrError as exc:
            counts.dead_letters += 1
            reason = f"{robot.topic_name(spec)}: {exc}"
            feed.recorder.count_rejected(robot.topic_name(spec), spec.type, reason)
            self._dead_letter(item, "cdr", reason)
            return
        seq = self._sequence(item)
        counts.decoded += 1
        self.counters["decoded"] += 1
        topic = robot.topic_name(spec)
        feed.recorder.add(item.role, message, topic=topic, msgtype=spec.type, seq=seq)
        self._seen(item.robot_id, item.received_at)
        if item.role == "odometry":
            self._odometry(feed, item, message, seq)
        elif item.role == "tf":
            self._tf(feed, message)
        elif item.role == "people":
            feed.people = self._people_in_map(feed, message)
        elif item.role == "navigation_status":
            self._goals_changed(feed)

    def _sequence(self, item: RosSample) -> int | None:
        """The attachment's sequence number (the recorder counts the gaps in it)."""
        try:
            attachment = ros_keys.parse_attachment(item.attachment)
        except messages.CdrError as exc:
            self._dead_letter(item, "attachment", f"{item.key}: {exc}; the sample was kept")
            return None
        return None if attachment is None else attachment.sequence_number

    # --- trials and goal runs ----------------------------------------------------------------

    def _boundary(self, item: TrialBoundary) -> None:
        if item.robot_id not in self._targets and item.command == "start":
            self.refresh()  # a protocol frozen a moment ago: no need to wait for the poll
        feed = self._feed(item.robot_id)
        if feed is None:
            return
        if item.command == "start":
            protocol = item.context.get("protocol") or {}
            target = feed.target
            feed.trial = OpenTrial(
                trial_id=item.context.get("trial_id"),
                kind=str(item.context.get("kind") or ""),
                d_safe_m=float(protocol.get("d_safe_m", target.d_safe_m)),
                d_social_m=float(protocol.get("d_social_m", target.d_social_m)),
                v_max_mps=float(protocol.get("v_max_mps", target.v_max_mps)),
            )
            # Goals that ended before the trial are not this trial's runs, nor their messages
            # this trial's counts.
            for run in feed.recorder.runs():
                self._mark_done(feed, run.goal_id)
            feed.recorder.restart_counts()
            return
        trial = feed.trial
        if trial is None or trial.trial_id != item.context.get("trial_id"):
            return  # already summarised (a baseline run whose goal ended), or never started
        feed.trial = None
        if item.command == "abort":
            # As a JSON robot does: an aborted trial gets no summary; its goals are done with.
            for run in feed.recorder.runs():
                self._mark_done(feed, run.goal_id)
            return
        self._summarise_trial(feed, trial, trial.start_s, feed.last_odometry_s)

    def _summarise_trial(
        self, feed: RobotFeed, trial: OpenTrial, start_s: float | None, end_s: float | None
    ) -> None:
        for run in feed.recorder.runs():
            if start_s is None or run.started_s >= start_s - 1e-9:
                self._mark_done(feed, run.goal_id)
        self._summarise(
            feed,
            trial_id=trial.trial_id,
            start_s=start_s,
            end_s=end_s,
            thresholds=(trial.d_safe_m, trial.d_social_m, trial.v_max_mps),
            what=f"trial {trial.trial_id}",
        )

    def _summarise(
        self,
        feed: RobotFeed,
        *,
        trial_id: int | None,
        start_s: float | None,
        end_s: float | None,
        thresholds: tuple[float, float, float],
        what: str,
    ) -> None:
        robot_id, robot = feed.target.robot_id, feed.target.ros
        document = None
        raw = b""
        if start_s is not None and end_s is not None and end_s > start_s:
            d_safe, d_social, v_max = thresholds
            # Every pose first (the figures then equal the robot's own); thinned only when
            # the document would be over the summary size limit (a long trial at 50 Hz).
            for max_rate_hz in SUMMARY_RATES_HZ:
                document = feed.recorder.summary_document(
                    robot_id=robot_id,
                    trial_id=trial_id,
                    d_safe_m=d_safe,
                    d_social_m=d_social,
                    v_max_mps=v_max,
                    start_s=start_s,
                    end_s=end_s,
                    route=robot.route,
                    max_rate_hz=max_rate_hz,
                )
                if document is None:
                    break
                raw = json.dumps(document, separators=(",", ":")).encode()
                if len(raw) <= self._summary_max_bytes:
                    break
        if document is None:
            topic = robot.topic_name(robot.topics.odometry)
            self._dead_letters(
                RejectedMessage(
                    key=self._keys.key(robot_id, "summary"),
                    robot_id=robot_id,
                    channel="ros",
                    reason=(
                        f"{what} ended with fewer than 2 odometry poses from {topic}: no "
                        f"summary was made; see GET /api/robots/{robot_id}/ros for what the "
                        "robot offers"
                    ),
                    raw=b"",
                    raw_size=0,
                    received_at=utcnow(),
                )
            )
            return
        # The same path as a summary from the bus: its robot's lane, then the writer.
        message = RawMessage(self._keys.key(robot_id, "summary"), raw, len(raw), utcnow())
        feed.pending_summaries.append(message)
        self._offer_pending(feed)
        feed.recorder.restart_counts()
        if end_s is not None:
            feed.recorder.forget_before(end_s)

    def _offer_pending(self, feed: RobotFeed) -> None:
        while feed.pending_summaries:
            if not self._summaries(feed.pending_summaries[0]):
                return  # the writer's queue is full: offered again on the next round
            feed.pending_summaries.popleft()
            self.counters["summaries"] += 1

    def _mark_done(self, feed: RobotFeed, goal_id: str) -> None:
        feed.done_goals[goal_id] = None
        while len(feed.done_goals) > DONE_GOALS_MAX:
            feed.done_goals.popitem(last=False)

    def _goals_changed(self, feed: RobotFeed) -> None:
        trial = feed.trial
        for run in feed.recorder.runs():
            if run.ended_s is None or run.goal_id in feed.done_goals:
                continue
            if trial is None:
                # A run outside any trial: summarised on its own, stored unassigned.
                self._mark_done(feed, run.goal_id)
                target = feed.target
                self._summarise(
                    feed,
                    trial_id=None,
                    start_s=run.started_s,
                    end_s=run.ended_s,
                    thresholds=(target.d_safe_m, target.d_social_m, target.v_max_mps),
                    what=f"goal {run.goal_id}",
                )
            elif trial.kind == "robot_baseline" and trial.start_s is not None:
                # A robot-alone baseline run ends with its goal (as with a JSON summary).
                feed.trial = None
                self._summarise_trial(feed, trial, trial.start_s, run.ended_s)
                return

    # --- the live map ------------------------------------------------------------------------

    def _tf(self, feed: RobotFeed, message: Any) -> None:
        frames = feed.target.ros.frames
        for transform in message.transforms:
            if transform.header.frame_id == frames.map and transform.child_frame_id == frames.odom:
                t = transform.transform
                feed.map_from_odom = (
                    t.translation.x,
                    t.translation.y,
                    messages.yaw_of(t.rotation),
                )

    def _pose_in_map(self, feed: RobotFeed, message: Any) -> tuple[float, float, float]:
        pose = message.pose.pose
        x, y, yaw = pose.position.x, pose.position.y, messages.yaw_of(pose.orientation)
        if message.header.frame_id == feed.target.ros.frames.map:
            return x, y, yaw
        return _compose(feed.map_from_odom, x, y, yaw)

    def _people_in_map(self, feed: RobotFeed, message: Any) -> list[dict[str, Any]]:
        frames = feed.target.ros.frames
        if hasattr(message, "agents"):  # hunav_msgs/Agents
            found = [
                (str(a.id), a.position.position.x, a.position.position.y) for a in message.agents
            ]
        else:  # people_msgs/People
            found = [
                (p.name or str(i), p.position.x, p.position.y) for i, p in enumerate(message.people)
            ]
        frame = message.header.frame_id
        people = []
        for track, x, y in found[:100]:
            if frame == frames.base and feed.last_pose is not None:
                x, y, _ = _compose(feed.last_pose, x, y, 0.0)
            people.append({"track_id": track[:64] or "?", "x": x, "y": y})
        return people

    def _odometry(self, feed: RobotFeed, item: RosSample, message: Any, seq: int | None) -> None:
        stamp_s = messages.stamp_seconds(message.header.stamp)
        feed.last_odometry_s = stamp_s
        if feed.trial is not None and feed.trial.start_s is None:
            feed.trial.start_s = stamp_s
        x, y, theta = self._pose_in_map(feed, message)
        feed.last_pose = (x, y, theta)
        if self._min_interval_s:
            clock = time.monotonic()
            if clock - feed.last_telemetry < self._min_interval_s:
                return
            feed.last_telemetry = clock
        if self._shed():
            return
        current = self._trial_of(item.robot_id)
        twist = message.twist.twist
        self._telemetry(
            Event(
                type="robot.telemetry",
                study=current.study if current else "",
                session_id=current.session_id if current else None,
                data={
                    "robot_id": item.robot_id,
                    "stamp": datetime.fromtimestamp(stamp_s, UTC).isoformat(),
                    "seq": seq,
                    # The registry's running trial (refreshed each second), else the console's.
                    "trial_id": current.trial_id
                    if current
                    else (feed.trial.trial_id if feed.trial else None),
                    "pose": {"x": x, "y": y, "theta": theta},
                    "velocity": {"linear_mps": twist.linear.x, "angular_radps": twist.angular.z},
                    "people": feed.people,
                },
            )
        )
        self.counters["telemetry_relayed"] += 1

    # --- dead letters, memory -----------------------------------------------------------------

    def _dead_letter(self, item: RosSample, kind: str, reason: str) -> None:
        self.counters["dead_letters"] += 1
        clock, source = time.monotonic(), (item.robot_id, item.role, kind)
        with self._dead_letter_lock:  # Zenoh's threads (queue full) and the worker
            if clock - self._last_dead_letter.get(source, -1e9) < ROS_DEAD_LETTER_EVERY_S:
                return
            if len(self._last_dead_letter) >= OFFERS_MAX:
                self._last_dead_letter.clear()
            self._last_dead_letter[source] = clock
        self._dead_letters(
            RejectedMessage(
                key=item.key,
                robot_id=item.robot_id,
                channel="ros",
                reason=reason,
                raw=item.payload[:DEAD_LETTER_RAW_BYTES],
                raw_size=len(item.payload),
                received_at=item.received_at,
            )
        )

    def _housekeeping(self) -> None:
        clock = time.monotonic()
        for feed in list(self._feeds.values()):
            self._offer_pending(feed)
            if feed.trial is not None or clock - feed.last_forget < FORGET_EVERY_S:
                continue
            feed.last_forget = clock
            if feed.last_odometry_s is None:
                continue
            running = [r.started_s for r in feed.recorder.runs() if r.ended_s is None]
            feed.recorder.forget_before(min([feed.last_odometry_s - IDLE_KEEP_S, *running]))
        for robot_id in list(self._feeds.keys() - self._targets.keys()):
            del self._feeds[robot_id]

    # --- what the experimenter sees -------------------------------------------------------------

    def discovery(self, target: RosTarget) -> dict[str, Any]:
        """What a robot's ``ros`` block asks for, what the bus offers and what arrived."""
        robot_id = target.robot_id
        if self._targets.get(robot_id) != target:
            # Not (yet) listened to with this block: the next poll subscribes.
            return offline_discovery(target, listening=False)
        robot = target.ros
        with self._offers_lock:
            offers = list(self._offers.get((robot.route, robot.domain), {}).values())
        feed = self._feeds.get(robot_id)
        counts: dict[str, TopicCounts] = {}
        if feed is not None:
            tallies = {tally.topic: tally for tally in feed.recorder.tallies}
            for role, seen in list(feed.counts.items()):
                tally = tallies.get(robot.topic_name(feed.specs[role]))
                counts[role] = replace(
                    seen,
                    gaps=tally.gaps if tally else 0,
                    missing=tally.missing if tally else 0,
                )
        return {
            "robot_id": robot_id,
            "study": target.study,
            "route": robot.route,
            "namespace": robot.namespace,
            "domain": robot.domain,
            "distro": robot.distro,
            "listening": self._session is not None,
            "topics": discovery_lines(robot, offers, counts),
            "trial_open": feed is not None and feed.trial is not None,
        }

    def health(self) -> dict[str, Any]:
        return {
            "robots": sorted(self._targets),
            "subscribers": len(self._subscribers),
            "queued": len(self.queue),
            "queued_bytes": self.queue.bytes,
            **self.counters,
            **({"error": self.error} if self.error else {}),
        }
