"""The robot registry: who was heard from when, who is online, which trial each one runs.

Online means connected: a robot is online while its liveliness token exists (the bus confirms
it in the registry every few seconds, see :class:`app.bus.subscriber.Presence`) or while it was
heard from within ``offline_after_s`` (robots that declare no token), and offline at once when
its token goes away.
"""

from __future__ import annotations

from collections.abc import Collection, Iterable
from dataclasses import dataclass
from datetime import datetime, timedelta
from typing import Any

import sqlalchemy as sa
from sqlmodel import Session, col, func, select

from app.models import Condition, Robot, Study, Trial, TrialStatus
from app.models.base import Page
from app.models.robot import RobotPublic
from app.services.robot_context import trial_command_context
from hcbench_wire.keys import is_robot_id


@dataclass(frozen=True)
class RunningTrial:
    """The trial a robot runs now, with what a live event needs to reach the right page."""

    trial_id: int
    study: str
    session_id: int | None
    condition: str | None
    scenario: str
    kind: str
    started_at: datetime | None

    def to_dict(self) -> dict[str, Any]:
        return {
            "trial_id": self.trial_id,
            "study": self.study,
            "session_id": self.session_id,
            "condition": self.condition,
            "scenario": self.scenario,
            "kind": self.kind,
            "started_at": self.started_at.isoformat() if self.started_at else None,
        }


def running_trials(session: Session, robot_ids: set[str] | None = None) -> dict[str, RunningTrial]:
    """robot id -> the trial it runs now (issue 3 keeps at most one per robot)."""
    query = (
        select(Trial, Study.slug, Condition.code)
        .join(Study, col(Study.id) == col(Trial.study_id))
        .outerjoin(Condition, col(Condition.id) == col(Trial.condition_id))
        .where(Trial.status == TrialStatus.running, col(Trial.robot_id).is_not(None))
    )
    if robot_ids is not None:
        query = query.where(col(Trial.robot_id).in_(robot_ids))
    found: dict[str, RunningTrial] = {}
    for trial, slug, condition in session.exec(query):
        assert trial.id is not None and trial.robot_id is not None
        found[trial.robot_id] = RunningTrial(
            trial_id=trial.id,
            study=slug,
            session_id=trial.session_id,
            condition=condition,
            scenario=trial.scenario,
            kind=trial.kind,
            started_at=trial.started_at,
        )
    return found


CONNECTED = "alive"
"""``last_channel`` when the robot's liveliness token is what the server last confirmed."""
DISCONNECTED = "disconnected"
"""``last_channel`` once the robot's liveliness token went away: offline, however recent."""


def record_presence(
    session: Session,
    seen: dict[str, tuple[datetime, str]],
    *,
    registering: Collection[str] | None = None,
) -> set[str]:
    """Note when each robot was last heard from (robot id -> (when, channel)); commits.

    The channel is the key's (``summary``, ``telemetry``, ``assignment``) or :data:`CONNECTED`
    for a liveliness token that appeared or still exists. A robot not yet in the registry is
    added only if it is in ``registering`` (it sent a valid message; None: all are) or a study
    protocol names it: a token, a query or unread telemetry can come from any made-up id.
    Ids breaking the robot id rule are never added. Returns the ids of ``seen`` registered now.
    """
    seen = {robot_id: when for robot_id, when in seen.items() if is_robot_id(robot_id)}
    if not seen:
        return set()
    query = select(Robot).where(col(Robot.robot_id).in_(seen))
    existing = {robot.robot_id: robot for robot in session.exec(query)}
    new = seen.keys() - existing.keys()
    if registering is not None and (unproven := new - set(registering)):
        new -= unproven - expected_robots(session).keys()
    for robot_id, (at, channel) in seen.items():
        robot = existing.get(robot_id)
        if robot is None and robot_id in new:
            session.add(
                Robot(robot_id=robot_id, first_seen_at=at, last_seen_at=at, last_channel=channel)
            )
        elif robot is not None and at > robot.last_seen_at:
            robot.last_seen_at, robot.last_channel = at, channel
            session.add(robot)
    session.commit()
    return existing.keys() | new


def record_disconnections(session: Session, robot_ids: Iterable[str]) -> None:
    """Note that these robots' liveliness tokens went away (they are offline now); commits.

    The time they were last heard from is kept; a message or a new token brings them back.
    """
    gone = set(robot_ids)
    if not gone:
        return
    for robot in session.exec(select(Robot).where(col(Robot.robot_id).in_(gone))):
        robot.last_channel = DISCONNECTED
        session.add(robot)
    session.commit()


def expected_robots(session: Session) -> dict[str, list[str]]:
    """robot id -> slugs of the studies whose protocol names it."""
    expected: dict[str, list[str]] = {}
    for slug, protocol in session.exec(select(Study.slug, Study.protocol).order_by(Study.slug)):
        robot_id = (protocol or {}).get("robot_id")
        if isinstance(robot_id, str):
            expected.setdefault(robot_id, []).append(slug)
    return expected


def robots_page(
    session: Session,
    *,
    now: datetime,
    offline_after_s: float,
    robot: str | None = None,
    limit: int | None = None,
    offset: int = 0,
) -> Page[RobotPublic]:
    """Robots heard from, named by a study protocol or running a trial, by robot id, with
    their state now; ``limit``/``offset`` page through them (``robot``: that one only).

    Online: heard from, or its liveliness token confirmed, within ``offline_after_s``, and its
    token has not gone away since. Five queries whatever the number of robots: the ids (one
    UNION in the database), their count, and the page's registry rows, trials and studies.
    """
    protocol_robot = col(Study.protocol)["robot_id"].as_string()
    ids = sa.union(
        select(col(Robot.robot_id).label("robot_id")),
        select(col(Trial.robot_id)).where(
            Trial.status == TrialStatus.running, col(Trial.robot_id).is_not(None)
        ),
        select(protocol_robot).where(protocol_robot.is_not(None)),
    ).subquery("robot_ids")
    chosen = select(ids.c.robot_id)
    if robot is not None:
        chosen = chosen.where(ids.c.robot_id == robot)
    total = session.exec(select(func.count()).select_from(chosen.subquery())).one()
    page_query = chosen.order_by(ids.c.robot_id).offset(offset)
    if limit is not None:
        page_query = page_query.limit(limit)
    page = [str(robot_id) for robot_id in session.exec(page_query)]
    if not page:
        return Page(items=[], total=int(total))
    heard = {
        r.robot_id: r for r in session.exec(select(Robot).where(col(Robot.robot_id).in_(page)))
    }
    running = running_trials(session, set(page))
    expected: dict[str, list[str]] = {}
    by_slug = select(Study.slug, protocol_robot).where(protocol_robot.in_(page))
    for slug, robot_id in session.exec(by_slug.order_by(Study.slug)):
        expected.setdefault(robot_id, []).append(slug)
    cutoff = now - timedelta(seconds=offline_after_s)
    robots = []
    for robot_id in page:
        known = heard.get(robot_id)
        current = running.get(robot_id)
        robots.append(
            RobotPublic(
                robot_id=robot_id,
                online=known is not None
                and known.last_seen_at >= cutoff
                and known.last_channel != DISCONNECTED,
                last_seen_at=known.last_seen_at if known else None,
                last_channel=known.last_channel if known else None,
                current_trial=current.to_dict() if current else None,
                expected_by=expected.get(robot_id, []),
            )
        )
    return Page(items=robots, total=int(total))


def list_robots(session: Session, *, now: datetime, offline_after_s: float) -> list[RobotPublic]:
    """Every robot heard from, named by a study protocol or running a trial (see
    :func:`robots_page`)."""
    return robots_page(session, now=now, offline_after_s=offline_after_s).items


def robots_of_study(
    session: Session, study: Study, *, now: datetime, offline_after_s: float
) -> list[RobotPublic]:
    """The robots the study's protocol names, or that run one of its trials right now."""
    return [
        robot
        for robot in list_robots(session, now=now, offline_after_s=offline_after_s)
        if study.slug in robot.expected_by or (robot.current_trial or {}).get("study") == study.slug
    ]


def assignment_for(session: Session, robot_id: str) -> dict[str, Any] | None:
    """The trial the robot should run now with its protocol context, or None."""
    query = select(Trial).where(Trial.robot_id == robot_id, Trial.status == TrialStatus.running)
    trial = session.exec(query).first()
    if trial is None:
        return None
    context = trial_command_context(session, trial)
    return {**context, "started_at": trial.started_at.isoformat() if trial.started_at else None}
