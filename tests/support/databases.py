"""Real test databases: a migrated SQLite file per test, a private PostgreSQL database per run."""

from __future__ import annotations

import os
import shutil
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import sqlalchemy as sa

from app.db import make_engine, upgrade_database

POSTGRES_URL_ENV = "HCBENCH_TEST_POSTGRES_URL"


def postgres_server_url() -> str | None:
    """The PostgreSQL server the suite may use (CI: the local one), or None."""
    return os.environ.get(POSTGRES_URL_ENV) or None


def backends() -> list[str]:
    return ["sqlite", "postgresql"] if postgres_server_url() else ["sqlite"]


def sqlite_url(path: Path) -> str:
    return f"sqlite:///{path}"


@contextmanager
def private_postgres_database(
    server_url: str, label: str = "t", *, copy_of: str | None = None
) -> Iterator[str]:
    """Create a database with a random name on the server, yield its URL, drop it afterwards.

    ``copy_of`` (another database's URL, nobody connected to it) makes it a copy of that one:
    PostgreSQL copies a database of a few MB in well under 0.1 s.
    """
    name = f"hcbench_{label}_{uuid.uuid4().hex[:12]}"
    admin = sa.create_engine(server_url, isolation_level="AUTOCOMMIT")
    try:
        with admin.connect() as connection:
            template = f' TEMPLATE "{sa.make_url(copy_of).database}"' if copy_of else ""
            connection.execute(sa.text(f'CREATE DATABASE "{name}"{template}'))
        url = sa.make_url(server_url).set(database=name).render_as_string(hide_password=False)
        try:
            yield url
        finally:
            if url in _emptying:  # truncate_all's connection to it
                _emptying.pop(url)[0].dispose()
            with admin.connect() as connection:
                connection.execute(sa.text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
    finally:
        admin.dispose()


def migrated_sqlite_template(directory: Path) -> Path:
    path = directory / "template.sqlite3"
    upgrade_database(sqlite_url(path))
    return path


def fresh_sqlite_copy(template: Path, directory: Path) -> str:
    target = directory / "hcbench.sqlite3"
    shutil.copyfile(template, target)
    return sqlite_url(target)


#: Per PostgreSQL test database: its engine and its tables, children before parents. The suite's
#: database is migrated once per test process and never changes schema afterwards; reflecting
#: it and connecting anew for every test cost 0.2-0.6 s of a loaded machine per test.
_emptying: dict[str, tuple[sa.Engine, list[str]]] = {}


def truncate_all(url: str) -> None:
    """Empty every table but Alembic's and restart their ids (PostgreSQL), so a test starts
    from a migrated, empty database: what ``TRUNCATE ... RESTART IDENTITY CASCADE`` does.

    It DELETEs, children before parents, instead: on tables holding one test's few rows,
    TRUNCATE (a new file per table, fsynced) took 0.3-0.8 s per test, DELETE a few ms. The
    order comes from the database's own foreign keys (read once per database), so tables a new
    migration adds are emptied too; a self-reference (a repeat trial) is checked at the end of
    its statement.
    """
    if url not in _emptying:
        engine = make_engine(url)
        with engine.connect() as connection:
            ordered = sa.inspect(connection).get_sorted_table_and_fkc_names()
        parents_first = [table for table, _ in ordered if table not in (None, "alembic_version")]
        _emptying[url] = (engine, list(reversed(parents_first)))
    engine, children_first = _emptying[url]
    with engine.begin() as connection:
        # An emptied test database need not survive a crash of PostgreSQL.
        connection.execute(sa.text("SET LOCAL synchronous_commit = off"))
        for table in children_first:
            connection.execute(sa.text(f'DELETE FROM "{table}"'))
        used_sequences = connection.execute(
            sa.text(
                "SELECT sequencename FROM pg_sequences "
                "WHERE schemaname = 'public' AND last_value IS NOT NULL"
            )
        ).scalars()
        for sequence in list(used_sequences):
            connection.execute(sa.text(f'ALTER SEQUENCE "{sequence}" RESTART'))


@contextmanager
def two_databases(backend: str, directory: Path, label: str) -> Iterator[tuple[str, str]]:
    """Two empty databases of ``backend`` (e.g. a live one and one to restore into)."""
    if backend == "sqlite":
        yield (
            sqlite_url(directory / f"{label}-a.sqlite3"),
            sqlite_url(directory / f"{label}-b.sqlite3"),
        )
        return
    server = postgres_server_url()
    assert server is not None, "PostgreSQL backend without HCBENCH_TEST_POSTGRES_URL"
    with (
        private_postgres_database(server, f"{label}a") as first,
        private_postgres_database(server, f"{label}b") as second,
    ):
        yield first, second
