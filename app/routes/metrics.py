"""Robot-centered metrics of a study: per trial and per condition."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Query

from app.deps import SessionDep, StudyDep, TrialDep, ViewerUser
from app.errors import ERROR_RESPONSES
from app.models.robot import ConditionMetricsPublic, TrialMetricsPublic
from app.services import robot_metrics
from app.services.statistics import StudyFilters

router = APIRouter(prefix="/api/studies", tags=["metrics"], responses=ERROR_RESPONSES)


@router.get(
    "/{slug}/trials/{trial_id}/metrics",
    summary="The six robot-centered metrics of a trial, each a value or a reason",
)
def trial_metrics(
    session: SessionDep, _user: ViewerUser, study: StudyDep, trial: TrialDep
) -> TrialMetricsPublic:
    return robot_metrics.trial_metrics(session, study, trial)


@router.get(
    "/{slug}/metrics",
    summary="Per condition (by_scenario: per condition and scenario): Table II's means",
)
def study_metrics(
    session: SessionDep,
    _user: ViewerUser,
    study: StudyDep,
    filters: Annotated[StudyFilters, Query()],
    by_scenario: bool = False,
) -> list[ConditionMetricsPublic]:
    return robot_metrics.study_metrics(session, study, filters=filters, by_scenario=by_scenario)
