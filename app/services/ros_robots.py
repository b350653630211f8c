"""Which robots the server listens to over ROS 2: those with a ``ros`` block in the protocol of
an active study (frozen, or with a trial running now).

The bus (``app/bus/ros_ingest.py``) polls :func:`ros_targets` and subscribes to exactly the
topics each block names; nothing here touches the bus.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from datetime import datetime

from pydantic import ValidationError
from sqlmodel import Session, col, or_, select

from app.errors import NotFound
from app.models import Study, Trial, TrialStatus
from app.models.protocol import TaskParameters
from hcbench_ros.config import RosRobot

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class RosTarget:
    """A robot to take ROS 2 traffic from, with the thresholds its summaries are computed with."""

    robot_id: str
    study: str
    ros: RosRobot
    d_safe_m: float
    d_social_m: float
    v_max_mps: float


def ros_targets(session: Session) -> dict[str, RosTarget]:
    """robot id -> its ROS 2 block, from the active study protocols that name one.

    A study is active when frozen or running a trial, and not archived. When several name the
    same robot, the one running a trial with it wins, then the most recently frozen.
    """
    running = select(Trial.study_id, Trial.robot_id).where(Trial.status == TrialStatus.running)
    running_pairs = {(study_id, robot_id) for study_id, robot_id in session.exec(running)}
    running_studies = {study_id for study_id, _ in running_pairs}
    query = select(Study.id, Study.slug, Study.protocol, Study.frozen_at).where(
        or_(col(Study.frozen_at).is_not(None), col(Study.id).in_(running_studies or {-1})),
        col(Study.archived_at).is_(None),
    )
    ranked: dict[str, tuple[tuple[bool, datetime], RosTarget]] = {}
    for study_id, slug, protocol, frozen_at in session.exec(query):
        target = _target_of(slug, protocol or {})
        if target is None:
            continue
        rank = ((study_id, target.robot_id) in running_pairs, frozen_at or datetime.min)
        earlier = ranked.get(target.robot_id)
        if earlier is None or _later(rank, earlier[0]):
            ranked[target.robot_id] = (rank, target)
    return {robot_id: target for robot_id, (_, target) in sorted(ranked.items())}


def _later(rank: tuple[bool, datetime], other: tuple[bool, datetime]) -> bool:
    if rank[0] != other[0]:
        return rank[0]
    # Stored times may come back naive (SQLite) or aware; compare them as naive UTC.
    return rank[1].replace(tzinfo=None) > other[1].replace(tzinfo=None)


def study_ros_target(study: Study) -> RosTarget | None:
    """The study's robot's ROS 2 block (its own protocol, active or not), or None."""
    return _target_of(study.slug, study.protocol or {})


def _target_of(slug: str, protocol: dict) -> RosTarget | None:
    block, robot_id = protocol.get("ros"), protocol.get("robot_id", "robot-1")
    if not isinstance(block, dict) or not isinstance(robot_id, str):
        return None
    try:
        ros = RosRobot.model_validate(block)
    except ValidationError as exc:  # stored protocols were validated; an older rule changed
        logger.warning("study %s: its protocol's ros block is no longer valid: %s", slug, exc)
        return None
    try:
        parameters = TaskParameters.model_validate(protocol.get("parameters") or {})
    except ValidationError:
        parameters = TaskParameters()
    return RosTarget(
        robot_id=robot_id,
        study=slug,
        ros=ros,
        d_safe_m=parameters.d_safe_m,
        d_social_m=parameters.d_social_m,
        v_max_mps=parameters.v_max_mps,
    )


def ros_target_of(session: Session, robot_id: str) -> RosTarget:
    """The robot's ROS 2 block from the active protocols, or NotFound saying how to add one."""
    target = ros_targets(session).get(robot_id)
    if target is None:
        raise NotFound(
            f"Robot {robot_id!r} has no ros block in the protocol of an active (frozen or "
            "running) study; add one (docs/protocol.md#ros-2-robots) to take its ROS 2 topics."
        )
    return target
