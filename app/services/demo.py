"""The demo study a new user sees on first start: the carton task with 20 synthetic participants."""

from __future__ import annotations

from sqlmodel import Session, select

from analysis.synthetic import synthetic_study
from app.models import Participant, Study
from app.models.study import StudyCreate
from app.services.frame_writer import write_synthetic_study
from app.services.studies import DEFAULT_TEMPLATE, create_study

DEMO_SLUG = "demo"
DEMO_NAME = "Demo: carton task (paper replication)"
DEMO_DESCRIPTION = (
    "SYNTHETIC DATA: 20 invented participants whose condition means are calibrated to the "
    "reference paper's Table II and whose metric-factor correlations to its Table III "
    "(analysis.synthetic). Use it to see what the results look like; enrol real participants "
    "in a study of your own."
)
DEMO_PARTICIPANTS = 20
DEMO_SEED = 7


def load_demo_study(session: Session) -> Study | None:
    """Create the demo study and fill it with synthetic data; None if it had data already.

    A demo study that exists without participants (made before demo data existed) is filled.
    """
    study = session.exec(select(Study).where(Study.slug == DEMO_SLUG)).first()
    if study is None:
        study = create_study(
            session,
            study_create=StudyCreate(
                slug=DEMO_SLUG,
                name=DEMO_NAME,
                description=DEMO_DESCRIPTION,
                template=DEFAULT_TEMPLATE,
            ),
            actor=None,
        )
    elif session.exec(select(Participant).where(Participant.study_id == study.id)).first():
        return None
    write_synthetic_study(
        session, study=study, generated=synthetic_study(DEMO_PARTICIPANTS, seed=DEMO_SEED)
    )
    return study


def database_is_empty(session: Session) -> bool:
    return session.exec(select(Study)).first() is None
