"""The experimenter's pages (Jinja2); their scripts call the REST API."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Form, Query, Request
from fastapi.responses import RedirectResponse, Response

from app.bus import ros_ingest
from app.deps import (
    ROLE_RANK,
    PageUser,
    RowId,
    RowOffset,
    SessionDep,
    SettingsDep,
    StudyDep,
    VisitDep,
)
from app.models import Role, User
from app.routes.paging import page_controls
from app.services import (
    participants as participant_service,
    protocols as protocol_service,
    results as results_service,
    robots as robot_service,
    ros_robots,
    sessions as session_service,
    studies as study_service,
    users as user_service,
)
from app.services.studies import conditions_by_id
from app.templating import condition_style, render
from hcbench_wire.clock import utcnow

router = APIRouter(tags=["pages"], include_in_schema=False)


def can_write(user: User) -> bool:
    return ROLE_RANK[Role(user.role)] >= ROLE_RANK[Role.experimenter]


@router.get("/")
def studies_page(
    request: Request,
    db: SessionDep,
    user: PageUser,
    archived: Annotated[study_service.ArchivedFilter, Query()] = "exclude",
) -> Response:
    studies = [
        {
            **study_service.study_public(db, s).model_dump(),
            "quality_flags": results_service.quality_flag_counts(db, s),
        }
        for s in study_service.list_studies(db, archived=archived)
    ]
    context = {
        "studies": studies,
        "templates": protocol_service.template_names(),
        "can_write": can_write(user),
        "archived": archived,
        "archived_count": study_service.archived_count(db),
    }
    return render(request, "studies.html", context, user=user)


PARTICIPANTS_PER_PAGE = 50


@router.get("/studies/{slug}")
def study_page(
    request: Request,
    db: SessionDep,
    settings: SettingsDep,
    user: PageUser,
    study: StudyDep,
    offset: RowOffset = 0,
) -> Response:
    allocation = participant_service.allocation(db, study)
    counts = {
        (row["condition"], row["position"]): row["count"]
        for row in allocation["balance"]["position_counts"]
    }
    carryover = {
        (row["first"], row["second"]): row["count"]
        for row in allocation["balance"]["carryover_counts"]
    }
    participants = participant_service.participants_page(
        db, study, limit=PARTICIPANTS_PER_PAGE, offset=offset
    )
    conditions = conditions_by_id(db, study)
    context = {
        "study": study_service.study_public(db, study),
        "consent_version": protocol_service.study_protocol(study).consent_version,
        "allocation": allocation,
        "position_counts": counts,
        "max_count": max(counts.values(), default=0),
        "carryover": carryover,
        "max_carryover": max(carryover.values(), default=0),
        "participants": participants.items,
        "pager": page_controls(
            request, total=participants.total, offset=offset, per_page=PARTICIPANTS_PER_PAGE
        ),
        "baselines": session_service.baseline_overview(db, study),
        "baseline_runs": [
            session_service.trial_public(t, conditions)
            for t in session_service.robot_baseline_trials(db, study)
        ],
        "robots": [
            robot.model_dump()
            for robot in robot_service.robots_of_study(
                db, study, now=utcnow(), offline_after_s=settings.robot_offline_after_s
            )
        ],
        # A ROS 2 robot's topics as its liveliness tokens offer them ("no people topic found").
        "ros_report": (
            ros_ingest.discovery_report(getattr(request.app.state, "robot_bridge", None), target)
            if (target := ros_robots.study_ros_target(study)) is not None
            else None
        ),
        "can_write": can_write(user),
    }
    return render(request, "study.html", context, user=user)


@router.get("/studies/{slug}/results")
def results_page(request: Request, user: PageUser, study: StudyDep) -> Response:
    from plotly import __version__ as plotly_version

    protocol = protocol_service.study_protocol(study)
    context = {
        "study": study,
        "scenarios": protocol.scenarios,
        "plotly_version": plotly_version,
    }
    return render(request, "results.html", context, user=user)


@router.get("/studies/{slug}/sessions/{session_id}")
def console_page(
    request: Request, db: SessionDep, user: PageUser, study: StudyDep, visit: VisitDep
) -> Response:
    state = session_service.session_state(db, study=study, visit=visit)
    codes = [c.code for c in conditions_by_id(db, study).values()]
    protocol = protocol_service.study_protocol(study)
    parameters = protocol.parameters
    room = {
        "width_m": parameters.room_width_m,
        "length_m": parameters.room_length_m,
        "d_safe_m": parameters.d_safe_m,
        "d_social_m": parameters.d_social_m,
        "scenarios": {s.code: s.waypoints for s in protocol.scenarios},
    }
    context = {
        "study": study,
        "room": room,
        "robot_id": protocol.robot_id,
        "ros_robot": protocol.ros is not None,
        "condition_styles": {code: condition_style(code, codes) for code in codes},
        "session_id": visit.id,
        "participant": state.participant,
        "can_write": can_write(user),
    }
    return render(request, "console.html", context, user=user)


@router.get("/account")
def account_page(request: Request, db: SessionDep, user: PageUser) -> Response:
    tokens = user_service.list_api_tokens(db, user=user)
    return render(request, "account.html", {"tokens": tokens}, user=user)


@router.post("/account/tokens")
def create_token_from_page(
    request: Request,
    db: SessionDep,
    user: PageUser,
    name: Annotated[str, Form(min_length=1, max_length=100)],
) -> Response:
    _token, secret = user_service.create_api_token(db, user=user, name=name)
    tokens = user_service.list_api_tokens(db, user=user)
    context = {"tokens": tokens, "new_token": secret, "new_token_name": name}
    return render(request, "account.html", context, user=user, status_code=201)


@router.post("/account/tokens/{token_id}/revoke")
def revoke_token_from_page(db: SessionDep, user: PageUser, token_id: RowId) -> Response:
    user_service.revoke_api_token(db, user=user, token_id=token_id)
    return RedirectResponse("/account", status_code=303)
