"""The robot bridge as the app runs it: started and stopped in the lifespan.

It opens the Zenoh session (retrying until it opens), declares the summary and telemetry
subscribers, the subscriber to robots' liveliness tokens and the assignment queryable, runs
the writer thread, and offers the robot command sink and the /healthz probe.
"""

from __future__ import annotations

import asyncio
import logging
import queue
from typing import Any

import sqlalchemy as sa
import zenoh

from app.bus.event_relay import ZenohEventRelay
from app.bus.publisher import ZenohRobotCommands, publish_acks
from app.bus.session import BusConnection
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
    SummaryWriter,
    TelemetryRelay,
)
from app.config import Settings
from app.db import session_scope
from app.events import Event, EventPublisher, LocalEventHub
from app.services.robot_summaries import SummaryOutcome, count_dead_letters
from hcbench_wire.keys import RobotKeys

logger = logging.getLogger(__name__)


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
    ) -> None:
        self.keys = RobotKeys(settings.zenoh_prefix)
        self.counters = BusCounters()
        self._engine = engine
        self.presence = Presence(settings.robot_offline_after_s)
        self.handoff = LoopHandoff(loop, events.publish)
        work: queue.SimpleQueue[Any] = queue.SimpleQueue()
        budget = ByteBudget(QUEUE_MAX_BYTES)
        self._work, self._budget = work, budget
        self.connection = BusConnection(
            mode=settings.zenoh_mode,
            listen=settings.zenoh_listen,
            connect=settings.zenoh_connect,
            on_open=self._declare,
            retry_initial_s=retry_initial_s,
            retry_max_s=settings.zenoh_retry_max_s,
        )
        self.ingest = SummaryIngest(work, budget, self.counters, settings.robot_summary_max_bytes)
        self.writer = SummaryWriter(
            engine=engine,
            keys=self.keys,
            work=work,
            budget=budget,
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
        )
        self.assignments = AssignmentResponder(
            engine=engine, keys=self.keys, presence=self.presence, counters=self.counters
        )
        self.liveliness = LivelinessWatch(
            keys=self.keys, presence=self.presence, counters=self.counters
        )
        self.commands = ZenohRobotCommands(self.connection, self.keys, self.counters)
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

    def _declare(self, session: zenoh.Session) -> None:
        self._declared = [
            session.declare_subscriber(self.keys.every("summary"), self.ingest.on_sample),
            session.declare_subscriber(self.keys.every("telemetry"), self.telemetry.on_sample),
            session.declare_queryable(self.keys.every("assignment"), self.assignments.on_query),
            # history: the robots already connected when the server (re)starts count at once.
            session.liveliness().declare_subscriber(
                self.keys.every("alive"), self.liveliness.on_sample, history=True
            ),
        ]
        if self.event_relay is not None:
            relay_subscriber = self.event_relay.declare(session)
            if relay_subscriber is not None:
                self._declared.append(relay_subscriber)

    def _queue_dead_letter(self, letter: Any) -> None:
        if self._budget.take(len(letter.raw)):
            self._work.put(letter)
        else:
            self.counters.dropped_queue_full += 1

    def _after_store(self, outcomes: list[SummaryOutcome]) -> None:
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
        self.writer.start()
        self.connection.start(wait_s=wait_s)

    def stop(self) -> None:
        """Stop listening, store what is queued, then close the session."""
        for entity in self._declared:
            try:
                entity.undeclare()
            except Exception:
                logger.debug("undeclaring %r failed", entity, exc_info=True)
        self._declared = []
        self.assignments.close()
        self.writer.stop()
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
        if self.event_relay is not None:
            report["live_events"] = self.event_relay.health()
        return report
