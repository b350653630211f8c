"""Robots on the bus: the registry, their summaries (attach, discard) and rejected messages."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query, Request, Response

from app import flows
from app.bus import ros_ingest
from app.deps import (
    EventsDep,
    ExperimenterUser,
    RowId,
    RowOffset,
    SessionDep,
    SettingsDep,
    ViewerUser,
)
from app.errors import ERROR_RESPONSES
from app.models import SummaryStatus
from app.models.robot import (
    RobotDeadLetterDetail,
    RobotDeadLetterPublic,
    RobotPublic,
    RobotSummaryPublic,
    SummaryAttach,
    SummaryDiscard,
)
from app.services import robot_summaries, robots as robot_service, ros_robots
from hcbench_wire.clock import utcnow

router = APIRouter(prefix="/api", tags=["robots"], responses=ERROR_RESPONSES)

Limit = Annotated[int, Query(ge=1, le=1000, description="at most this many, newest first")]
Offset = RowOffset


RobotsLimit = Annotated[int, Query(ge=1, le=1000, description="at most this many, by robot id")]


@router.get(
    "/robots",
    summary="Robots: last seen, online or offline, current trial (X-Total-Count: how many)",
)
def list_robots(
    session: SessionDep,
    settings: SettingsDep,
    _user: ViewerUser,
    response: Response,
    robot: Annotated[str | None, Query(description="only this robot id")] = None,
    limit: RobotsLimit = 100,
    offset: Offset = 0,
) -> list[RobotPublic]:
    page = robot_service.robots_page(
        session,
        now=utcnow(),
        offline_after_s=settings.robot_offline_after_s,
        robot=robot,
        limit=limit,
        offset=offset,
    )
    response.headers["X-Total-Count"] = str(page.total)
    return page.items


@router.get(
    "/robots/{robot_id}/ros",
    summary="A ROS 2 robot's topics: configured, offered on the bus (liveliness), received",
)
def robot_ros_topics(
    robot_id: str, session: SessionDep, request: Request, _user: ViewerUser
) -> dict[str, Any]:
    """Per topic of the robot's protocol ``ros`` block: ``state`` publishing, wrong_type,
    wrong_hash or missing (from the robots' liveliness tokens), a sentence for the
    experimenter (``text``) and the counts received; 404 for a robot without a block."""
    target = ros_robots.ros_target_of(session, robot_id)
    return ros_ingest.discovery_report(getattr(request.app.state, "robot_bridge", None), target)


@router.get(
    "/robot-summaries",
    summary="Every stored robot summary, assigned or not (X-Total-Count: how many match)",
)
def list_summaries(
    session: SessionDep,
    _user: ViewerUser,
    response: Response,
    robot: str | None = None,
    study: Annotated[str | None, Query(description="study slug")] = None,
    status: SummaryStatus | None = None,
    limit: Limit = 100,
    offset: Offset = 0,
) -> list[RobotSummaryPublic]:
    page = robot_summaries.list_summaries(
        session, robot=robot, study=study, status=status, limit=limit, offset=offset
    )
    response.headers["X-Total-Count"] = str(page.total)
    return page.items


@router.get("/robot-summaries/{summary_id}", summary="One robot summary")
def get_summary(session: SessionDep, _user: ViewerUser, summary_id: RowId) -> RobotSummaryPublic:
    return robot_summaries.summary_with_study(
        session, robot_summaries.get_summary(session, summary_id)
    )


@router.post(
    "/robot-summaries/{summary_id}/attach",
    summary="Attach a summary to a trial (experimenter); replace=true swaps out the current one",
)
def attach(
    session: SessionDep,
    events: EventsDep,
    user: ExperimenterUser,
    summary_id: RowId,
    body: SummaryAttach,
) -> RobotSummaryPublic:
    return flows.attach_summary(
        session, events=events, summary_id=summary_id, attach=body, actor=user
    )


@router.post(
    "/robot-summaries/{summary_id}/discard",
    summary="Set a summary aside with a reason (experimenter); it is kept but never used",
)
def discard(
    session: SessionDep,
    events: EventsDep,
    user: ExperimenterUser,
    summary_id: RowId,
    body: SummaryDiscard,
) -> RobotSummaryPublic:
    return flows.discard_summary(
        session, events=events, summary_id=summary_id, reason=body.reason, actor=user
    )


@router.get("/robot-dead-letters", summary="Rejected bus messages, with the reasons")
def list_dead_letters(
    session: SessionDep,
    _user: ViewerUser,
    robot: str | None = None,
    channel: Annotated[str | None, Query(description="summary or telemetry")] = None,
    limit: Limit = 100,
    offset: Offset = 0,
) -> list[RobotDeadLetterPublic]:
    return robot_summaries.list_dead_letters(
        session, robot=robot, channel=channel, limit=limit, offset=offset
    )


@router.get("/robot-dead-letters/{letter_id}", summary="One rejected message with its bytes")
def get_dead_letter(
    session: SessionDep, _user: ViewerUser, letter_id: RowId
) -> RobotDeadLetterDetail:
    return robot_summaries.get_dead_letter(session, letter_id)
