"""The robot bridge as the app runs it: started and stopped in the lifespan.

It opens the Zenoh session (retrying until it opens), declares the summary and telemetry
subscribers, the subscriber to robots' liveliness tokens and the assignment queryable, runs
the writer thread, and offers the robot command sink and the /healthz probe.
"""

from __future__ import annotations

import asyncio
import logging
import threading
from datetime import timedelta
from typing import Any

import sqlalchemy as sa
import zenoh

from app.bus.event_relay import ZenohEventRelay
from app.bus.publisher import ZenohRobotCommands, publish_acks
from app.bus.ros_ingest import RosCommandTap, RosIngest
from app.bus.session import BusConnection, security_from_settings
from app.bus.subscriber import (
    QUEUE_MAX_BYTES,
    AssignmentResponder,
    BusCounters,
    ByteBudget,
    LivelinessWatch,
    LoadShedder,
    LoopHandoff,
    Presence,
    SummaryIngest,
    SummaryQueue,
    SummaryWriter,
    TelemetryRelay,
)
from app.config import Settings
from app.db import session_scope
from app.events import Event, EventPublisher, LocalEventHub
from app.services.robot_summaries import (
    DeadLetterAllowance,
    DeadLetterLimits,
    DeadLetterPrune,
    SummaryOutcome,
    count_dead_letters,
    prune_dead_letters,
    registered_robot_ids,
)
from hcbench_wire.clock import utcnow
from hcbench_wire.keys import RobotKeys

logger = logging.getLogger(__name__)

DEAD_LETTER_PRUNE_EVERY_S = 60.0
"""The dead-letter table is pruned this often, and within a second after new dead letters."""


class DeadLetterJanitor:
    """A thread keeping the dead-letter table within its caps and retention.

    It prunes when started, every ``every_s``, and (at most once a second) soon after the
    writer stored dead letters (:meth:`kick`); each time it also refreshes which robots are
    registered, for the :class:`DeadLetterAllowance`.
    """

    def __init__(
        self,
        *,
        engine: sa.Engine,
        limits: DeadLetterLimits,
        allowance: DeadLetterAllowance,
        every_s: float = DEAD_LETTER_PRUNE_EVERY_S,
        min_gap_s: float = 1.0,
    ) -> None:
        self._engine, self._limits, self._allowance = engine, limits, allowance
        self._every_s, self._min_gap_s = every_s, min_gap_s
        self._wake, self._stopping = threading.Event(), threading.Event()
        self._thread = threading.Thread(
            target=self._run, name="hcbench-bus-dead-letters", daemon=True
        )
        self.last: DeadLetterPrune | None = None
        self.pruned_expired = self.pruned_over_cap = 0
        self.error: str | None = None

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stopping.set()
        self._wake.set()
        if self._thread.is_alive():
            self._thread.join(timeout=30)

    def kick(self) -> None:
        """New dead letters were stored: prune soon."""
        self._wake.set()

    def _run(self) -> None:
        while not self._stopping.is_set():
            self._prune()
            self._wake.wait(self._every_s)
            self._wake.clear()
            self._stopping.wait(self._min_gap_s)  # a burst of writes: one prune a second

    def _prune(self) -> None:
        try:
            with session_scope(self._engine) as session:
                pruned = prune_dead_letters(session, limits=self._limits, now=utcnow())
                self._allowance.register(registered_robot_ids(session))
        except sa.exc.SQLAlchemyError as exc:  # the next round tries again
            self.error = f"cannot prune the dead letters: {exc.__class__.__name__}"
            logger.warning("%s: %s", self.error, exc)
            return
        self.error = None
        self.last = pruned
        self.pruned_expired += pruned.expired
        self.pruned_over_cap += pruned.over_cap
        if pruned.expired or pruned.over_cap:
            logger.info(
                "deleted %d expired dead letters and %d beyond the cap",
                pruned.expired,
                pruned.over_cap,
            )

    def report(self) -> dict[str, Any]:
        """The dead-letter part of /healthz (rows and bytes as of the last prune)."""
        return {
            "rows": self.last.rows if self.last else None,
            "stored_bytes": self.last.stored_bytes if self.last else None,
            "max_rows": self._limits.max_rows,
            "max_bytes": self._limits.max_bytes,
            "retention_days": self._limits.retention / timedelta(days=1),
            "pruned_expired": self.pruned_expired,
            "pruned_over_cap": self.pruned_over_cap,
            "rate_limited": self._allowance.refused,
            "per_minute": self._allowance.per_minute,
            **({"error": self.error} if self.error else {}),
        }


class RobotBridge:
    """Everything the server runs on the bus, with one start and one stop."""

    def __init__(
        self,
        settings: Settings,
        *,
        engine: sa.Engine,
        events: EventPublisher,
        loop: asyncio.AbstractEventLoop | None,
        retry_initial_s: float = 0.5,
        presence_flush_s: float = 1.0,
        dead_letter_prune_every_s: float = DEAD_LETTER_PRUNE_EVERY_S,
    ) -> None:
        self.keys = RobotKeys(settings.zenoh_prefix)
        self.counters = BusCounters()
        self._engine = engine
        self.presence = Presence(settings.robot_offline_after_s)
        self.handoff = LoopHandoff(loop, events.publish)
        budget = ByteBudget(QUEUE_MAX_BYTES)
        work = SummaryQueue(self.keys, budget, self.counters, settings.robot_queue_max_bytes)
        self._work, self._budget = work, budget
        self.connection = BusConnection(
            mode=settings.zenoh_mode,
            listen=settings.zenoh_listen,
            connect=settings.zenoh_connect,
            on_open=self._declare,
            security=security_from_settings(settings),
            retry_initial_s=retry_initial_s,
            retry_max_s=settings.zenoh_retry_max_s,
        )
        self.ingest = SummaryIngest(work, self.counters, settings.robot_summary_max_bytes)
        self.writer = SummaryWriter(
            engine=engine,
            keys=self.keys,
            work=work,
            counters=self.counters,
            presence=self.presence,
            max_bytes=settings.robot_summary_max_bytes,
            on_outcomes=self._after_store,
            on_events=self._publish_all,
            flush_every_s=presence_flush_s,
        )
        self.shedder = LoadShedder(
            budget, self.handoff, self.counters, settings.robot_shed_telemetry_above
        )
        self.telemetry = TelemetryRelay(
            keys=self.keys,
            counters=self.counters,
            presence=self.presence,
            handoff=self.handoff,
            dead_letters=self._queue_dead_letter,
            events_per_robot_hz=settings.robot_telemetry_event_hz,
            shedder=self.shedder,
            origin=getattr(events, "origin", ""),
        )
        self.assignments = AssignmentResponder(
            engine=engine, keys=self.keys, presence=self.presence, counters=self.counters
        )
        self.liveliness = LivelinessWatch(
            keys=self.keys, presence=self.presence, counters=self.counters
        )
        # ROS 2 robots (issue 15): their topics, and the console's start/stop as trial bounds.
        self.ros = RosIngest(
            engine=engine,
            keys=self.keys,
            summaries=work.offer,
            dead_letters=self._queue_dead_letter,
            telemetry=self.handoff.put,
            seen=lambda robot_id, at: self.presence.seen(robot_id, at, "ros"),
            trial_of=self.presence.trial_of,
            shed_telemetry=self.shedder.shed_telemetry,
            events_per_robot_hz=settings.robot_telemetry_event_hz,
            summary_max_bytes=settings.robot_summary_max_bytes,
        )
        self.commands = RosCommandTap(
            ZenohRobotCommands(self.connection, self.keys, self.counters), self.ros
        )
        self.event_relay = (
            ZenohEventRelay(
                self.connection,
                events,
                settings.zenoh_prefix,
                key=settings.resolved_event_key(),
                max_bytes=settings.event_max_bytes,
                # The same budget and handoff as robot messages: the overload logic sees them.
                budget=budget,
                counters=self.counters,
                handoff=self.handoff,
            )
            if isinstance(events, LocalEventHub)
            else None
        )
        self._declared: list[Any] = []
        self._dead_letters_before = 0
        self.dead_letter_allowance = DeadLetterAllowance(settings.dead_letters_per_minute)
        self.dead_letters = DeadLetterJanitor(
            engine=engine,
            limits=DeadLetterLimits(
                max_rows=settings.dead_letter_max_rows,
                max_bytes=settings.dead_letter_max_bytes,
                retention=timedelta(days=settings.dead_letter_retention_days),
            ),
            allowance=self.dead_letter_allowance,
            every_s=dead_letter_prune_every_s,
        )

    def _declare(self, session: zenoh.Session) -> None:
        self._declared = [
            session.declare_subscriber(self.keys.every("summary"), self.ingest.on_sample),
            self.telemetry.declare(session),  # a channel and the relay's thread
            session.declare_queryable(self.keys.every("assignment"), self.assignments.on_query),
            # history: the robots already connected when the server (re)starts count at once.
            session.liveliness().declare_subscriber(
                self.keys.every("alive"), self.liveliness.on_sample, history=True
            ),
        ]
        self.ros.declare(session)
        if self.event_relay is not None:
            relay_subscriber = self.event_relay.declare(session)
            if relay_subscriber is not None:
                self._declared.append(relay_subscriber)

    def _queue_dead_letter(self, letter: Any) -> None:
        # Keyed on registered robots, not on the id the message claims (anyone can mint ids).
        if not self.dead_letter_allowance.allow(letter.robot_id):
            return
        self._work.offer(letter)  # a drop (a budget spent) is counted

    def _after_store(self, outcomes: list[SummaryOutcome]) -> None:
        if any(outcome.outcome == "rejected" for outcome in outcomes):
            self.dead_letters.kick()
        publish_acks(self.connection.session, self.keys, outcomes)
        events = []
        for outcome in outcomes:
            if outcome.outcome == "duplicate":
                continue
            if outcome.ended_trial:
                # A robot-alone baseline run ends with its summary: its page shows it done.
                events.append(
                    Event(
                        type="trial.completed",
                        study=outcome.study,
                        session_id=outcome.session_id,
                        data={
                            "trial_id": outcome.trial_id,
                            "status": "completed",
                            "robot_id": outcome.robot_id,
                            "ended_by": "summary",
                        },
                    )
                )
            kind = "robot.summary" if outcome.outcome == "stored" else "robot.dead_letter"
            events.append(
                Event(
                    type=kind,
                    study=outcome.study,
                    session_id=outcome.session_id,
                    data={
                        "robot_id": outcome.robot_id,
                        "message_id": outcome.message_id,
                        "channel": outcome.channel,
                        "summary_id": outcome.summary_id,
                        "status": outcome.status,
                        "trial_id": outcome.trial_id,
                        "reason": outcome.reason,
                        "disagreements": outcome.disagreements,
                    },
                )
            )
        self._publish_all(events)

    def _publish_all(self, events: list[Event]) -> None:
        for event in events:
            self.handoff.put(event)

    def start(self, wait_s: float = 5.0) -> None:
        """Start the writer and the session; returns after the first attempt to open it."""
        try:
            with session_scope(self._engine) as session:
                self._dead_letters_before = count_dead_letters(session)
        except sa.exc.SQLAlchemyError:
            logger.warning("could not count the dead letters; the database is not ready")
        self.dead_letters.start()
        self.writer.start()
        self.ros.start()
        self.connection.start(wait_s=wait_s)

    def stop(self) -> None:
        """Stop listening, store what is queued, then close the session."""
        for entity in self._declared:
            try:
                entity.undeclare()
            except Exception:
                logger.debug("undeclaring %r failed", entity, exc_info=True)
        self._declared = []
        self.telemetry.join()  # its channel closed with the subscriber: what it holds goes on
        self.ros.stop()  # its summaries go to the writer, stopped next
        self.assignments.close()
        self.writer.stop()
        self.dead_letters.stop()
        self.commands.close()
        if self.event_relay is not None:
            self.event_relay.close()
        self.connection.stop()

    def health(self) -> dict[str, Any]:
        """The /healthz component: ok only when the session is open and storing works."""
        report = self.connection.health()
        if self.writer.error:
            report["ok"], report["error"] = False, self.writer.error
        report["dead_letters_total"] = self._dead_letters_before + self.counters.dead_letters
        report["dead_letters"] = self.dead_letters.report()
        report["queued_bytes"] = self._budget.used
        report["load"] = load = self.shedder.report()
        if load["state"] != "normal":
            # Degraded, not down: every summary is still stored (late), answers are unaffected.
            report["ok"] = False
            report["notice"] = (
                "degraded: shedding telemetry (live robot positions) while the database "
                "catches up; summaries and answers are kept"
            )
        report["counters"] = self.counters.as_dict()
        report["ros"] = self.ros.health()
        if self.event_relay is not None:
            report["live_events"] = self.event_relay.health()
        return report
