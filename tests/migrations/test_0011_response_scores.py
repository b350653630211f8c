"""Migration 0011: existing questionnaire responses get their stored factor scores."""

from __future__ import annotations

import json
import uuid

import pytest
import sqlalchemy as sa
from sqlmodel import Session

from app.db import downgrade_database, make_engine, upgrade_database
from app.instruments import item_factor_map, load_instrument
from app.models import Answer, Response
from app.models.questionnaire import CorrectionCreate
from app.services.questionnaires import correct_answer
from tests import factories


def test_0011_stores_the_factor_scores_of_existing_responses(empty_database_url: str) -> None:
    url = empty_database_url
    upgrade_database(url)
    engine = make_engine(url)
    try:
        factors = item_factor_map(load_instrument("rosas"))
        by_factor = {"warmth": 7, "competence": 3, "discomfort": 5}
        with Session(engine, expire_on_commit=False) as db:
            study = factories.make_study(db, slug="m0011")
            visit = factories.visit_awaiting_questionnaire(db, study)
            block = factories.first_block(db, visit)
            values = {item: by_factor[factor] for item, factor in factors.items()}
            scored = factories.make_response(db, study, visit, block, values, time_ms=1500)
            first_warmth = next(i for i, f in factors.items() if f == "warmth")
            correction = correct_answer(
                db,
                study=study,
                response=scored,
                correction=CorrectionCreate(item=first_warmth, value=1, reason="typo"),
                actor=factories.make_user(db),
            )
            # A response of an instrument this server does not ship, and one without answers.
            other = factories.visit_awaiting_questionnaire(db, study)
            unknown = Response(
                client_id=str(uuid.uuid4()),
                study_id=study.id,
                session_id=other.id,
                block_id=factories.first_block(db, other).id,
                instrument="nosuch/1",
                language="en",
                item_order_seed=0,
                item_order=["x"],
            )
            db.add(unknown)
            db.flush()
            db.add(Answer(response_id=unknown.id, item="x", value=3, item_time_ms=None))
            db.commit()

        # As written before 0011: no table of scores (a later revision's downgrade rebuilds
        # `studies` on SQLite; the rows stay: tests/migrations/test_batch_rebuilds_keep_rows.py).
        engine.dispose()
        downgrade_database(url, "0010")
        assert "response_scores" not in sa.inspect(engine).get_table_names()
        upgrade_database(url, "0011")
        with engine.connect() as connection:
            rows = {
                row.response_id: row
                for row in connection.execute(sa.text("SELECT * FROM response_scores"))
            }
        assert set(rows) == {scored.id}  # the unknown instrument is left to the loader
        row = rows[scored.id]
        scores = row.scores if isinstance(row.scores, dict) else json.loads(row.scores)
        # By hand: warmth (7 * 5 + 1) / 6 = 6 after the correction, on the 1..9 scale.
        assert scores == {
            "warmth": 6.0,
            "competence": 3.0,
            "discomfort": 5.0,
            "warmth_norm": pytest.approx(5 / 8),
            "competence_norm": 0.25,
            "discomfort_norm": 0.5,
        }
        assert row.n_items == 18 and row.item_time_s == pytest.approx(27.0)
        assert row.corrections_through == correction.id

        downgrade_database(url, "0010")
        assert "response_scores" not in sa.inspect(engine).get_table_names()
    finally:
        engine.dispose()
