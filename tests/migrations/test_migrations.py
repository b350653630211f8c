"""Migrations: empty -> head -> base on every backend; no drift between models and migrations."""

from __future__ import annotations

import sqlalchemy as sa
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from sqlmodel import SQLModel

import app.models  # noqa: F401
from app.db import (
    current_revision,
    downgrade_database,
    head_revision,
    make_engine,
    upgrade_database,
)

CORE_TABLES = {
    "users",
    "api_tokens",
    "studies",
    "conditions",
    "participants",
    "study_sessions",
    "trials",
    "audit_events",
}


def table_names(url: str) -> set[str]:
    engine = make_engine(url)
    try:
        return set(sa.inspect(engine).get_table_names())
    finally:
        engine.dispose()


def test_upgrade_from_empty_to_head_then_downgrade_to_base(empty_database_url: str) -> None:
    assert table_names(empty_database_url) == set()

    upgrade_database(empty_database_url)
    tables = table_names(empty_database_url)
    assert set(SQLModel.metadata.tables) <= tables
    assert tables >= CORE_TABLES
    engine = make_engine(empty_database_url)
    try:
        assert current_revision(engine) == head_revision()
    finally:
        engine.dispose()

    downgrade_database(empty_database_url, "base")
    assert table_names(empty_database_url) <= {"alembic_version"}


def test_models_and_migrations_do_not_drift(empty_database_url: str) -> None:
    upgrade_database(empty_database_url)
    engine = make_engine(empty_database_url)
    try:
        with engine.connect() as connection:
            context = MigrationContext.configure(connection, opts={"compare_type": True})
            differences = compare_metadata(context, SQLModel.metadata)
    finally:
        engine.dispose()
    assert differences == [], f"models differ from migrations: {differences}"


def test_upgrade_is_idempotent(empty_database_url: str) -> None:
    upgrade_database(empty_database_url)
    upgrade_database(empty_database_url)
    assert table_names(empty_database_url) >= CORE_TABLES
