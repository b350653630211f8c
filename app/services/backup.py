"""Consistent backups while the server runs, and restores.

SQLite: the online backup API copies a consistent snapshot page by page, even while the
server writes; the copy is checked with ``PRAGMA integrity_check``. PostgreSQL: ``pg_dump``
in its custom format (itself a consistent snapshot), restored with ``pg_restore``.
"""

from __future__ import annotations

import os
import shutil
import sqlite3
import subprocess
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import sqlalchemy as sa

from app.errors import Conflict, InvalidInput

PRIVATE_UMASK = 0o077
"""Backups hold every participant's data: only the owner may read them (files 0600)."""


def _libpq_url(url: sa.URL) -> str:
    """The libpq URL without its password: argv is visible to every user (``ps``)."""
    # URL.set(password=None) keeps the password: build the URL without it.
    bare = sa.URL.create(
        "postgresql",
        username=url.username,
        host=url.host,
        port=url.port,
        database=url.database,
        query=url.query,
    )
    return bare.render_as_string(hide_password=False)


def _libpq_env(url: sa.URL) -> dict[str, str]:
    """The environment for pg_dump/pg_restore: the password goes here, never on argv."""
    env = dict(os.environ)
    if url.password is not None:
        env["PGPASSWORD"] = str(url.password)
    return env


def pg_dump_command(url: sa.URL, out: Path) -> list[str]:
    return [
        _require("pg_dump"),
        "--format=custom",
        "--no-owner",
        "--file",
        str(out),
        "--dbname",
        _libpq_url(url),
    ]


def pg_restore_command(url: sa.URL, backup: Path, *, force: bool) -> list[str]:
    command = [_require("pg_restore"), "--no-owner", "--dbname", _libpq_url(url)]
    if force:
        command[1:1] = ["--clean", "--if-exists"]
    return [*command, str(backup)]


@contextmanager
def private_files() -> Iterator[None]:
    """Files created inside are 0600 (the umask is per process: the CLI runs alone)."""
    previous = os.umask(PRIVATE_UMASK)
    try:
        yield
    finally:
        os.umask(previous)


def _require(tool: str) -> str:
    path = shutil.which(tool)
    if path is None:
        raise InvalidInput(f"{tool} is not installed; install the PostgreSQL client tools.")
    return path


def backup_database(database_url: str, out: Path) -> str:
    """Write a consistent copy of the database to ``out``; returns what was done."""
    url = sa.make_url(database_url)
    out.parent.mkdir(parents=True, exist_ok=True)
    if url.get_backend_name() == "sqlite":
        if not url.database or not Path(url.database).exists():
            raise InvalidInput(f"No SQLite database at {url.database!r}.")
        partial = out.with_name(out.name + ".partial")
        partial.unlink(missing_ok=True)
        source = sqlite3.connect(url.database)
        with private_files():
            partial.touch(mode=0o600)
            target = sqlite3.connect(partial)
        try:
            source.backup(target)
            (check,) = target.execute("PRAGMA integrity_check").fetchone()
        finally:
            target.close()
            source.close()
        if check != "ok":
            partial.unlink(missing_ok=True)
            raise Conflict(f"The backup copy failed its integrity check: {check}")
        partial.chmod(0o600)
        partial.replace(out)
        return f"SQLite online backup of {url.database} to {out} (integrity ok)"
    if url.get_backend_name() == "postgresql":
        # pg_dump creates the file; the umask makes it 0600, the chmod covers an existing file.
        with private_files():
            subprocess.run(
                pg_dump_command(url, out), check=True, capture_output=True, env=_libpq_env(url)
            )
        out.chmod(0o600)
        return f"pg_dump (custom format) of {url.database} to {out}"
    raise InvalidInput(f"Backups of {url.get_backend_name()} databases are not supported.")


def restore_database(database_url: str, backup: Path, *, force: bool = False) -> str:
    """Replace the database's contents with a backup. Stop the server first."""
    if not backup.is_file():
        raise InvalidInput(f"No backup file at {backup}.")
    url = sa.make_url(database_url)
    if url.get_backend_name() == "sqlite":
        target_path = Path(url.database or "")
        if target_path.exists() and target_path.stat().st_size and not force:
            raise Conflict(
                f"{target_path} exists; restoring replaces it. Stop the server and pass --force."
            )
        source = sqlite3.connect(f"file:{backup}?mode=ro", uri=True)
        try:
            try:
                (check,) = source.execute("PRAGMA integrity_check").fetchone()
            except sqlite3.DatabaseError as exc:
                raise Conflict(f"{backup} is not a SQLite backup made by hcbench: {exc}") from None
            if check != "ok":
                raise Conflict(f"The backup file failed its integrity check: {check}")
            target_path.parent.mkdir(parents=True, exist_ok=True)
            with private_files():
                target = sqlite3.connect(target_path)
            try:
                source.backup(target)
            finally:
                target.close()
            target_path.chmod(0o600)
        finally:
            source.close()
        return f"restored {backup} into {target_path}"
    if url.get_backend_name() == "postgresql":
        result = subprocess.run(
            pg_restore_command(url, backup, force=force),
            capture_output=True,
            text=True,
            env=_libpq_env(url),
        )
        if result.returncode != 0:
            raise Conflict(f"pg_restore failed: {result.stderr.strip()[:2000]}")
        return f"pg_restore of {backup} into {url.database}"
    raise InvalidInput(f"Restores into {url.get_backend_name()} databases are not supported.")
