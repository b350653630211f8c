"""Fixtures of the migration tests."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.support.databases import (
    backends,
    postgres_server_url,
    private_postgres_database,
    sqlite_url,
)


@pytest.fixture(params=backends())
def empty_database_url(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[str]:
    """An empty database on each backend (a private one on PostgreSQL), no migration applied."""
    if request.param == "sqlite":
        yield sqlite_url(tmp_path / "empty.sqlite3")
    else:
        server = postgres_server_url()
        assert server is not None
        with private_postgres_database(server, "mig") as url:
            yield url
