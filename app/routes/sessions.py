"""Running a visit: sessions, trials (start/stop/abort/markers), blocks, robot baselines."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query, Request, Response
from pydantic import BaseModel
from sqlmodel import Session

from app import flows
from app.deps import (
    BlockDep,
    EventsDep,
    ExperimenterUser,
    RobotCommandsDep,
    RowOffset,
    SessionDep,
    StudyDep,
    TrialDep,
    ViewerUser,
    VisitDep,
)
from app.errors import ERROR_RESPONSES
from app.models import Study, Trial
from app.models.base import Page
from app.models.session import (
    BlockTaskTimes,
    HumanTimeCorrection,
    MarkerCreate,
    MarkerPublic,
    Reason,
    RobotBaselineCreate,
    SessionNotes,
    SessionState,
    TrialPublic,
    TrialUpdate,
)
from app.routes.paging import paged
from app.services import sessions as session_service
from app.services.studies import conditions_by_id

router = APIRouter(prefix="/api/studies/{slug}", tags=["sessions"], responses=ERROR_RESPONSES)


class AbortResult(BaseModel):
    aborted: TrialPublic
    repeat: TrialPublic | None


def _trial_view(db: Session, study: Study, trial: Trial) -> TrialPublic:
    corrected = session_service.corrected_time_trials(db, [trial.id] if trial.id else [])
    return session_service.trial_public(trial, conditions_by_id(db, study), corrected=corrected)


# A visit's whole state (plan, blocks, trials, markers, tablet) takes several statements: a
# page of them is kept smaller than other listings' so one page stays quick.
DEFAULT_SESSION_ROWS = 20
MAX_SESSION_ROWS = 200
SessionLimit = Annotated[
    int,
    Query(
        ge=1,
        le=MAX_SESSION_ROWS,
        description=f"at most this many (default {DEFAULT_SESSION_ROWS}, at most "
        f"{MAX_SESSION_ROWS}); X-Total-Count says how many, Link gives the next page",
    ),
]


@router.get(
    "/sessions",
    summary="The study's visits in planned order, in pages (X-Total-Count, Link: the next)",
)
def list_sessions(
    request: Request,
    response: Response,
    db: SessionDep,
    _user: ViewerUser,
    study: StudyDep,
    limit: SessionLimit = DEFAULT_SESSION_ROWS,
    offset: RowOffset = 0,
) -> list[SessionState]:
    page = session_service.sessions_page(db, study, limit=limit, offset=offset)
    states = session_service.session_states(db, study=study, visits=page.items)
    return paged(request, response, Page(states, page.total), limit=limit, offset=offset)


@router.get("/sessions/{session_id}", summary="A visit: plan, states, next action")
def get_session(
    db: SessionDep, _user: ViewerUser, study: StudyDep, visit: VisitDep
) -> SessionState:
    return session_service.session_state(db, study=study, visit=visit)


@router.post("/sessions/{session_id}/start", summary="Start the visit (freezes the protocol)")
def start_session(
    db: SessionDep, events: EventsDep, user: ExperimenterUser, study: StudyDep, visit: VisitDep
) -> SessionState:
    visit = flows.start_session(db, events=events, study=study, visit=visit, actor=user)
    return session_service.session_state(db, study=study, visit=visit)


@router.post("/sessions/{session_id}/abort", summary="Abort the visit, with a reason")
def abort_session(
    db: SessionDep,
    events: EventsDep,
    user: ExperimenterUser,
    study: StudyDep,
    visit: VisitDep,
    body: Reason,
) -> SessionState:
    visit = flows.abort_session(
        db, events=events, study=study, visit=visit, reason=body.reason, actor=user
    )
    return session_service.session_state(db, study=study, visit=visit)


@router.put("/sessions/{session_id}/notes", summary="Replace the visit's free notes")
def set_notes(
    db: SessionDep, user: ExperimenterUser, study: StudyDep, visit: VisitDep, body: SessionNotes
) -> SessionState:
    visit = session_service.set_session_notes(
        db, study=study, visit=visit, notes=body.notes, actor=user
    )
    return session_service.session_state(db, study=study, visit=visit)


@router.post("/trials/{trial_id}/start", summary="Start a trial (tells its robot to start)")
def start_trial(
    db: SessionDep,
    events: EventsDep,
    commands: RobotCommandsDep,
    user: ExperimenterUser,
    study: StudyDep,
    trial: TrialDep,
) -> TrialPublic:
    trial = flows.start_trial(
        db, events=events, commands=commands, study=study, trial=trial, actor=user
    )
    return _trial_view(db, study, trial)


@router.post("/trials/{trial_id}/stop", summary="Stop a running trial (records T^h_r)")
def stop_trial(
    db: SessionDep,
    events: EventsDep,
    commands: RobotCommandsDep,
    user: ExperimenterUser,
    study: StudyDep,
    trial: TrialDep,
) -> TrialPublic:
    trial = flows.stop_trial(
        db, events=events, commands=commands, study=study, trial=trial, actor=user
    )
    return _trial_view(db, study, trial)


@router.post("/trials/{trial_id}/abort", summary="Abort a running trial; a repeat is planned")
def abort_trial(
    db: SessionDep,
    events: EventsDep,
    commands: RobotCommandsDep,
    user: ExperimenterUser,
    study: StudyDep,
    trial: TrialDep,
    body: Reason,
) -> AbortResult:
    trial, repeat = flows.abort_trial(
        db,
        events=events,
        commands=commands,
        study=study,
        trial=trial,
        reason=body.reason,
        actor=user,
    )
    return AbortResult(
        aborted=_trial_view(db, study, trial),
        repeat=_trial_view(db, study, repeat) if repeat else None,
    )


@router.post("/trials/{trial_id}/markers", status_code=201, summary="Mark a collision, ...")
def add_marker(
    db: SessionDep,
    events: EventsDep,
    user: ExperimenterUser,
    study: StudyDep,
    trial: TrialDep,
    body: MarkerCreate,
) -> MarkerPublic:
    marker = flows.add_marker(db, events=events, study=study, trial=trial, marker=body, actor=user)
    assert marker.id is not None
    return MarkerPublic(id=marker.id, kind=marker.kind, at=marker.at, note=marker.note)


@router.patch("/trials/{trial_id}", summary="Notes; validity of a robot baseline run")
def update_trial(
    db: SessionDep, user: ExperimenterUser, study: StudyDep, trial: TrialDep, body: TrialUpdate
) -> TrialPublic:
    trial = session_service.update_trial(db, study=study, trial=trial, update=body, actor=user)
    return _trial_view(db, study, trial)


@router.post(
    "/trials/{trial_id}/human-time",
    summary="Enter or correct the participant's task time of a completed trial (audited)",
)
def correct_human_time(
    db: SessionDep,
    events: EventsDep,
    user: ExperimenterUser,
    study: StudyDep,
    trial: TrialDep,
    body: HumanTimeCorrection,
) -> TrialPublic:
    trial = flows.correct_human_time(
        db, events=events, study=study, trial=trial, correction=body, actor=user
    )
    return _trial_view(db, study, trial)


@router.get("/trials/{trial_id}", summary="One trial")
def get_trial(db: SessionDep, _user: ViewerUser, study: StudyDep, trial: TrialDep) -> TrialPublic:
    return _trial_view(db, study, trial)


@router.post(
    "/blocks/{block_id}/override",
    summary="Go on without this block's questionnaire (reason kept, audited)",
)
def override_block(
    db: SessionDep,
    events: EventsDep,
    user: ExperimenterUser,
    study: StudyDep,
    block: BlockDep,
    body: Reason,
) -> SessionState:
    block = flows.override_block(
        db, events=events, study=study, block=block, reason=body.reason, actor=user
    )
    visit = session_service.get_session(db, study, block.session_id)
    return session_service.session_state(db, study=study, visit=visit)


@router.get(
    "/blocks/{block_id}/task-times",
    summary="The block's trials: task time now, the original, and who corrected it when and why",
)
def block_task_times(
    db: SessionDep, _user: ViewerUser, study: StudyDep, block: BlockDep
) -> BlockTaskTimes:
    return session_service.block_task_times(db, study=study, block=block)


@router.get("/robot-baselines", summary="Robot-alone baseline runs")
def list_robot_baselines(db: SessionDep, _user: ViewerUser, study: StudyDep) -> list[TrialPublic]:
    conditions = conditions_by_id(db, study)
    return [
        session_service.trial_public(t, conditions)
        for t in session_service.robot_baseline_trials(db, study)
    ]


@router.post("/robot-baselines", status_code=201, summary="Plan a robot-alone baseline run")
def create_robot_baseline(
    db: SessionDep,
    user: ExperimenterUser,
    study: StudyDep,
    body: RobotBaselineCreate,
) -> TrialPublic:
    trial = session_service.create_robot_baseline(
        db, study=study, condition_code=body.condition, scenario=body.scenario, actor=user
    )
    return _trial_view(db, study, trial)
