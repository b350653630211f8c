"""Planning a simulation study's robot runs for a real simulator (issue 18).

A run is a condition trial of a robot condition without a visit (the unit
:func:`app.services.dependence_models.simulation_runs` reads). Planned here, it goes the way
of any robot trial: ``POST .../trials/{id}/start`` tells the protocol's robot to run it (the
bus's assignment, :func:`app.services.robots.assignment_for`, hands it to a robot that asks),
the simulator's robot summary is assigned to it by :func:`app.services.robot_summaries.
store_incoming` (naming the trial, or arriving while the run is running), and ``.../stop``
completes it. :func:`app.services.frame_writer.write_simulation_runs` stores finished runs in
one go instead (the demo's).
"""

from __future__ import annotations

import sqlalchemy as sa
from sqlmodel import Session, col, select

from app.errors import Conflict, InvalidInput
from app.models import ConditionKind, Study, Trial, TrialKind, User
from app.services.audit import record_event
from app.services.protocols import study_protocol
from app.services.studies import study_conditions

__all__ = ["plan_simulation_runs"]


def plan_simulation_runs(
    session: Session,
    *,
    study: Study,
    condition_code: str,
    scenario: str,
    count: int,
    actor: User | None,
) -> list[Trial]:
    """Plan ``count`` runs of a robot condition in a scenario, for the protocol's robot.

    Raises
    ------
    Conflict
        The study is not a simulation study (its condition trials belong to visits).
    InvalidInput
        An unknown condition or scenario, a human condition (no robot to run it), or a
        protocol that names no robot (no summary could be assigned to the runs).
    """
    if study.kind != "simulation":
        raise Conflict(
            f"Study {study.slug!r} is a {study.kind} study: its trials belong to participants' "
            "visits. Robot runs without participants go into a simulation study "
            "(POST /api/studies with kind 'simulation')."
        )
    protocol = study_protocol(study)
    conditions = {c.code: c for c in study_conditions(session, study)}
    condition = conditions.get(condition_code)
    if condition is None:
        raise InvalidInput(
            f"Unknown condition {condition_code!r}; the study has {sorted(conditions)}."
        )
    if condition.kind != ConditionKind.robot:
        raise InvalidInput(
            f"{condition_code} is a human condition; a simulation runs robot conditions only "
            f"({sorted(c for c, v in conditions.items() if v.kind == ConditionKind.robot)})."
        )
    scenarios = [s.code for s in protocol.scenarios]
    if scenario not in scenarios:
        raise InvalidInput(f"Unknown scenario {scenario!r}; the study has {scenarios}.")
    if not protocol.robot_id:
        raise InvalidInput(
            f"Study {study.slug!r}'s protocol names no robot (robot_id); a run's summary is "
            "assigned to the robot that runs it."
        )
    # Runs are read in position order; new ones go after every run the study has.
    last = session.exec(
        select(sa.func.max(Trial.position)).where(
            Trial.study_id == study.id,
            Trial.kind == TrialKind.condition,
            col(Trial.session_id).is_(None),
        )
    ).one()
    start = 0 if last is None else last + 1
    trials = [
        Trial(
            study_id=study.id,
            condition_id=condition.id,
            kind=TrialKind.condition,
            scenario=scenario,
            position=start + i,
            robot_id=protocol.robot_id,
        )
        for i in range(count)
    ]
    session.add_all(trials)
    session.flush()
    record_event(
        session,
        actor=actor,
        action="simulation.plan_runs",
        entity_type="study",
        entity_id=study.id,
        study_id=study.id,
        after={
            "condition": condition_code,
            "scenario": scenario,
            "trial_ids": [t.id for t in trials],
        },
    )
    session.commit()
    return trials
