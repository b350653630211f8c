"""A small synthetic study and the changes people make to it, for the tests that check stored
or cached numbers against a full recomputation over random sequences of changes."""

from __future__ import annotations

import random
import uuid

from sqlmodel import Session, select

from analysis.synthetic import synthetic_study
from app.errors import Conflict
from app.models import Participant, ParticipantStatus, Response
from app.models.questionnaire import CorrectionCreate
from app.models.study import StudyCreate
from app.services.frame_writer import write_synthetic_study
from app.services.participants import withdraw_participant
from app.services.questionnaires import correct_answer
from app.services.studies import create_study
from tests import factories


class StudyUnderChange:
    """Four synthetic participants written in bulk (as a bundle import writes), and the changes
    every such test makes: an answer corrected, a participant withdrawn. Subclasses add their
    own changes and :meth:`add_someone` (what a withdrawal does instead when too few are left).
    """

    slug_prefix = "changing"

    def __init__(self, db: Session, rng: random.Random) -> None:
        self.db, self.rng = db, rng
        self.study = create_study(
            db,
            study_create=StudyCreate(
                slug=f"{self.slug_prefix}-{uuid.uuid4().hex[:8]}", template="carton-task"
            ),
            actor=None,
        )
        write_synthetic_study(
            db, study=self.study, generated=synthetic_study(4, seed=rng.randint(0, 10**6))
        )
        self.actor = factories.make_user(db)

    def add_someone(self) -> str:
        raise NotImplementedError

    def responses(self) -> list[Response]:
        return list(self.db.exec(select(Response).where(Response.study_id == self.study.id)))

    def correct_an_answer(self) -> str:
        response = self.rng.choice(self.responses())
        item = self.rng.choice(response.item_order or factories.ROSAS_ITEMS)
        for value in self.rng.sample(range(1, 10), 9):
            try:
                correct_answer(
                    self.db,
                    study=self.study,
                    response=response,
                    correction=CorrectionCreate(item=item, value=value, reason="typo"),
                    actor=self.actor,
                )
                return f"correct {item} of response {response.id} to {value}"
            except Conflict:  # already that value
                continue
        raise AssertionError("no value differed")

    def withdraw(self) -> str:
        active = list(
            self.db.exec(
                select(Participant).where(
                    Participant.study_id == self.study.id,
                    Participant.status != ParticipantStatus.withdrawn,
                )
            )
        )
        if len(active) <= 2:  # keep enough people for the statistics to have something
            return self.add_someone()
        participant = self.rng.choice(active)
        withdraw_participant(
            self.db, study=self.study, participant=participant, reason="test", actor=self.actor
        )
        return f"withdraw {participant.code}"
