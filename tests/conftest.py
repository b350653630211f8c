"""Fixtures shared by the whole suite: real databases, the app, authenticated clients."""

from __future__ import annotations

import asyncio
import shutil
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import sqlalchemy as sa
from fastapi.testclient import TestClient
from sqlmodel import Session

from app.config import Settings
from app.db import make_engine, upgrade_database
from app.heap import freeze_startup_heap, tune_collector
from app.main import create_app
from app.models import Role
from hcbench_robot.client import RobotClient
from tests import factories
from tests.support.bus import loopback_endpoint
from tests.support.databases import (
    backends,
    fresh_sqlite_copy,
    migrated_sqlite_template,
    postgres_server_url,
    private_postgres_database,
    truncate_all,
)


def clear_in_process_caches() -> None:
    from app.services.benchmarks import COMPARISON_CACHE, MEMBER_CELLS_CACHE
    from app.services.results import FIGURE_CACHE, RESULTS_CACHE, TRIAL_SIDE_CACHE
    from app.services.statistics import STATISTICS_CACHE

    caches = (
        RESULTS_CACHE,
        TRIAL_SIDE_CACHE,
        FIGURE_CACHE,
        MEMBER_CELLS_CACHE,
        COMPARISON_CACHE,
        STATISTICS_CACHE,
    )
    for cache in caches:
        cache.clear()


@pytest.fixture(autouse=True)
def no_stale_running_loop(request: pytest.FixtureRequest) -> Iterator[None]:
    """A test that is not a browser test runs with no event loop marked running.

    Playwright's sync API (the browser tests' session-scoped ``browser``) leaves its loop
    marked as running in the worker's main thread between browser tests, and ``asyncio.run``
    (the SSE tests, the benches' load clients) refuses to start beside it. Which tests run on
    a worker after a browser test is xdist's choice (and changes with ``--dist``), so the mark
    is lifted for every other test and put back after it, for the next browser test.
    """
    stale = asyncio._get_running_loop()
    if stale is None or "browser" in request.fixturenames:
        yield
        return
    asyncio._set_running_loop(None)
    try:
        yield
    finally:
        asyncio._set_running_loop(stale)


def pytest_collection_finish(session: pytest.Session) -> None:
    """Every test module is imported: keep the collector off that heap, as `hcbench serve`
    does after its start-up (app/heap.py; docs/benchmarks.md has what it saves the suite)."""
    tune_collector()
    freeze_startup_heap()


TEST_SECRET = "test-secret-key-that-is-long-enough-0123456789"


@pytest.fixture(scope="session")
def sqlite_template(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return migrated_sqlite_template(tmp_path_factory.mktemp("sqlite-template"))


@pytest.fixture(scope="session")
def postgres_database() -> Iterator[str | None]:
    """One migrated private database per test process; tests empty it between them."""
    server = postgres_server_url()
    if server is None:
        yield None
        return
    with private_postgres_database(server, "suite") as url:
        upgrade_database(url)
        yield url


@pytest.fixture(params=backends())
def database_url(
    request: pytest.FixtureRequest,
    sqlite_template: Path,
    postgres_database: str | None,
    tmp_path: Path,
) -> str:
    """A migrated, empty database on each configured backend (SQLite file, PostgreSQL)."""
    if request.param == "sqlite":
        return fresh_sqlite_copy(sqlite_template, tmp_path)
    assert postgres_database is not None
    truncate_all(postgres_database)
    # Emptying restarts the sequences, so the next test's ids (and the data versions the
    # in-process caches are keyed by) repeat the last test's: forget what was cached.
    clear_in_process_caches()
    return postgres_database


def _load_demo_study(url: str) -> None:
    from app.services.demo import load_demo_study

    engine = make_engine(url)
    try:
        with Session(engine) as session:
            assert load_demo_study(session) is not None
            session.commit()
    finally:
        engine.dispose()  # a PostgreSQL template may have nobody connected


@pytest.fixture(scope="session")
def demo_sqlite_template(sqlite_template: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("demo") / "demo.sqlite3"
    shutil.copyfile(sqlite_template, path)
    _load_demo_study(f"sqlite:///{path}")
    return path


@pytest.fixture(scope="session")
def demo_postgres_template() -> Iterator[str]:
    server = postgres_server_url()
    assert server is not None
    with private_postgres_database(server, "demo") as url:
        upgrade_database(url)
        _load_demo_study(url)
        yield url


@pytest.fixture(params=backends())
def demo_database_url(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[str]:
    """A migrated database holding the demo study of ``load_demo_study`` (20 synthetic
    participants, no benchmark), on each backend: a copy per test of one loaded per test
    process (loading it costs seconds; a copy, a file copy or a PostgreSQL template, ms).

    A module whose tests all read the demo study overrides ``database_url`` with it.
    """
    if request.param == "sqlite":
        template = request.getfixturevalue("demo_sqlite_template")
        yield fresh_sqlite_copy(template, tmp_path)
        return
    template_url = request.getfixturevalue("demo_postgres_template")
    server = postgres_server_url()
    assert server is not None
    with private_postgres_database(server, "democopy", copy_of=template_url) as url:
        yield url


@pytest.fixture
def engine(database_url: str) -> Iterator[sa.Engine]:
    engine = make_engine(database_url)
    yield engine
    engine.dispose()


@pytest.fixture
def db(engine: sa.Engine) -> Iterator[Session]:
    with Session(engine, expire_on_commit=False) as session:
        yield session


@pytest.fixture
def settings(database_url: str, tmp_path: Path) -> Settings:
    return Settings(
        environment="test",
        database_url=database_url,
        secret_key=TEST_SECRET,
        data_dir=tmp_path,
        zenoh_enabled=False,
    )


@pytest.fixture
def app(settings: Settings):  # type: ignore[no-untyped-def]
    return create_app(settings)


@pytest.fixture
def client(app) -> Iterator[TestClient]:  # type: ignore[no-untyped-def]
    with TestClient(app, base_url="http://127.0.0.1") as test_client:
        yield test_client


@pytest.fixture
def token_for(db: Session) -> Callable[[Role | str], dict[str, str]]:
    """Bearer headers for a fresh user of the given role."""

    def make(role: Role | str) -> dict[str, str]:
        user = factories.make_user(db, role)
        return factories.bearer(factories.make_token(db, user))

    return make


@pytest.fixture
def experimenter_headers(token_for) -> dict[str, str]:  # type: ignore[no-untyped-def]
    return token_for(Role.experimenter)


@pytest.fixture
def viewer_headers(token_for) -> dict[str, str]:  # type: ignore[no-untyped-def]
    return token_for(Role.viewer)


@pytest.fixture
def admin_headers(token_for) -> dict[str, str]:  # type: ignore[no-untyped-def]
    return token_for(Role.admin)


# --------------------------------------------------------------------------------------------
# The robot bus: a real Zenoh session on a free loopback port, multicast scouting off
# --------------------------------------------------------------------------------------------


@pytest.fixture
def bus_endpoint() -> str:
    return loopback_endpoint()


@pytest.fixture
def bus_settings(settings: Settings, bus_endpoint: str) -> Settings:
    """The test settings with the bus on: a peer listening on ``bus_endpoint`` only."""
    return settings.model_copy(
        update={
            "zenoh_enabled": True,
            "zenoh_mode": "peer",
            "zenoh_listen": [bus_endpoint],
            "zenoh_connect": [],
            "zenoh_retry_max_s": 0.5,
            "robot_telemetry_event_hz": 0.0,
        }
    )


@pytest.fixture
def bus_app(bus_settings: Settings):  # type: ignore[no-untyped-def]
    return create_app(bus_settings)


@pytest.fixture
def bus_client(bus_app) -> Iterator[TestClient]:  # type: ignore[no-untyped-def]
    """A client of the app with its bus running (the lifespan opens and closes it)."""
    with TestClient(bus_app, base_url="http://127.0.0.1") as test_client:
        yield test_client


@pytest.fixture
def robot(bus_client: TestClient, bus_endpoint: str) -> Iterator[RobotClient]:
    """`robot-1` connected to the running app's bus."""
    with RobotClient("robot-1", connect=[bus_endpoint]) as client:
        assert client.wait_for_server(), "the app's summary subscriber never matched"
        yield client
