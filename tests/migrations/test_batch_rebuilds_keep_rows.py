"""A migration that rebuilds a SQLite table (batch mode) keeps the rows that reference it.

Batch mode alters a SQLite table by copying it, dropping the original and renaming the copy.
hcbench's connections enforce foreign keys, and with them the DROP of ``studies`` would
delete, through ON DELETE CASCADE, every participant, visit and answer of every study. The
migrations' environment turns enforcement off while migrating; without that, this test loses
the participants when 0009's downgrade rebuilds ``studies`` (drop of ``archived_at``).
"""

from __future__ import annotations

import sqlalchemy as sa
from sqlmodel import Session

from app.db import downgrade_database, make_engine, upgrade_database
from tests import factories


def _count(engine: sa.Engine, table: str) -> int:
    with engine.connect() as connection:
        return connection.execute(sa.text(f"SELECT count(*) FROM {table}")).scalar_one()


def test_rebuilding_studies_keeps_its_participants(empty_database_url: str) -> None:
    upgrade_database(empty_database_url)
    engine = make_engine(empty_database_url)
    try:
        with Session(engine) as db:
            study = factories.make_carton_study(db)
            factories.enrol(db, study, n=3)
            db.commit()
        assert (_count(engine, "studies"), _count(engine, "participants")) == (1, 3)

        downgrade_database(empty_database_url, "0008")  # 0009's downgrade rebuilds studies
        assert (_count(engine, "studies"), _count(engine, "participants")) == (1, 3)
        upgrade_database(empty_database_url)
        assert (_count(engine, "studies"), _count(engine, "participants")) == (1, 3)
        if engine.dialect.name == "sqlite":  # and enforcement is on again afterwards
            with engine.connect() as connection:
                assert connection.exec_driver_sql("PRAGMA foreign_keys").scalar_one() == 1
    finally:
        engine.dispose()
