"""The browser-test harness: Debian's Chromium driven by Playwright against a real server.

Never downloads a browser. Without /usr/bin/chromium the tests skip, unless
HCBENCH_REQUIRE_BROWSER=1 (set by CI), which makes a missing browser a failure.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import httpx
import pytest

from app.config import PROJECT_ROOT
from tests.support.server import (
    RunningServer,
    create_token_in_process,
    running_server,
    server_client,
    server_env,
    set_up_like_hcbench_setup,
)

CHROMIUM = os.environ.get("HCBENCH_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
    "--disable-quic",
]
ARTIFACTS = PROJECT_ROOT / "test-artifacts"


def _require_browser() -> None:
    if Path(CHROMIUM).exists() or shutil.which(CHROMIUM):
        return
    message = (
        f"Debian's Chromium is not installed at {CHROMIUM}: install it with "
        "`apt-get install chromium` (make test does this when run as root)."
    )
    if os.environ.get("HCBENCH_REQUIRE_BROWSER") == "1":
        pytest.fail(message + " HCBENCH_REQUIRE_BROWSER=1 makes this a failure.")
    pytest.skip(message)


@pytest.fixture(scope="session")
def browser() -> Iterator[object]:
    _require_browser()
    from playwright.sync_api import sync_playwright

    with sync_playwright() as playwright:
        instance = playwright.chromium.launch(
            executable_path=CHROMIUM, args=CHROMIUM_ARGS, headless=True
        )
        yield instance
        instance.close()


@dataclass
class LiveServer:
    server: RunningServer
    admin_username: str
    admin_password: str
    data_dir: Path
    env: dict[str, str]
    zenoh_endpoint: str | None = None

    @property
    def url(self) -> str:
        return self.server.base_url

    def api(self) -> httpx.Client:
        """An API client authenticated with a fresh admin token (an experimenter's script)."""
        token = create_token_in_process(self.env, self.admin_username, "browser-test")
        return server_client(self.url, headers={"Authorization": f"Bearer {token}"}, timeout=10)


def close_pages(browser) -> None:  # type: ignore[no-untyped-def]
    """Close every page the test left open, before its server stops.

    An open page holds its event stream, and the server's graceful shutdown waits for every
    open connection: stop_server would wait its full 10 s and then kill the server.
    """
    for context in list(browser.contexts):
        context.close()


@contextmanager
def serving(env: dict[str, str], data_dir: Path, browser) -> Iterator[RunningServer]:  # type: ignore[no-untyped-def]
    """running_server for a browser test: the browser's pages are closed before it stops."""
    with running_server(env, data_dir) as server:
        try:
            yield server
        finally:
            close_pages(browser)


@contextmanager
def set_up_server(data_dir: Path, browser, **extra_env: str) -> Iterator[LiveServer]:  # type: ignore[no-untyped-def]
    """A real server on SQLite in ``data_dir`` as `hcbench setup` leaves it (admin, demo)."""
    env = server_env(data_dir, **extra_env)
    username, password = set_up_like_hcbench_setup(env)
    with serving(env, data_dir, browser) as server:
        yield LiveServer(
            server, username, password, data_dir, env, extra_env.get("HCBENCH_ZENOH_LISTEN")
        )


@pytest.fixture
def live_server(tmp_path: Path, browser) -> Iterator[LiveServer]:  # type: ignore[no-untyped-def]
    with set_up_server(tmp_path, browser) as live:
        yield live


@pytest.fixture
def bus_live_server(tmp_path: Path, browser) -> Iterator[LiveServer]:  # type: ignore[no-untyped-def]
    """A real server with its Zenoh bus listening on a free loopback endpoint."""
    from tests.support.bus import loopback_endpoint

    endpoint = loopback_endpoint()
    with set_up_server(
        tmp_path, browser, HCBENCH_ZENOH_ENABLED="true", HCBENCH_ZENOH_LISTEN=endpoint
    ) as live:
        yield live


@pytest.fixture
def page(browser, request: pytest.FixtureRequest) -> Iterator[object]:  # type: ignore[no-untyped-def]
    context = browser.new_context(viewport={"width": 1366, "height": 768})
    page = context.new_page()
    yield page
    context.close()


@pytest.fixture(scope="session")
def artifacts_dir() -> Path:
    ARTIFACTS.mkdir(exist_ok=True)
    return ARTIFACTS


def sign_in(page, live: LiveServer) -> None:  # type: ignore[no-untyped-def]
    sign_in_as(page, live, live.admin_username, live.admin_password)


def submit_sign_in(page, live: LiveServer, username: str, password: str) -> None:  # type: ignore[no-untyped-def]
    """Fill in and send the sign-in form (where it leads depends on the account)."""
    page.goto(f"{live.url}/login")
    page.get_by_label("Username").fill(username)
    page.get_by_label("Password").fill(password)
    page.get_by_role("button", name="Sign in").click()


def sign_in_as(page, live: LiveServer, username: str, password: str) -> None:  # type: ignore[no-untyped-def]
    submit_sign_in(page, live, username, password)
    page.wait_for_url(f"{live.url}/")


# --------------------------------------------------------------------------------------------
# One server per module: the walks through the admin pages share it (and its admin API client)
# --------------------------------------------------------------------------------------------

MODULE_API_TIMEOUT_S = 90.0
"""How long the module's API client waits for an answer: a statistics report or a bundle import
takes seconds of the server's CPU, far more on a 2-core machine running the suite."""


@pytest.fixture(scope="module")
def server(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory, browser):  # type: ignore[no-untyped-def]
    """A real server as `hcbench setup` leaves it, shared by the module's tests."""
    module = request.module.__name__.rsplit(".", 1)[-1]
    with set_up_server(tmp_path_factory.mktemp(module), browser) as live:
        yield live


@pytest.fixture(scope="module")
def api(server: LiveServer) -> Iterator[httpx.Client]:
    """The module's admin API client (each new one writes a token into the database)."""
    with server.api() as client:
        client.timeout = MODULE_API_TIMEOUT_S
        yield client


def create_users(api: httpx.Client, roles: dict[str, str], password: str) -> None:
    """Create each ``username: role`` with ``password`` through the API."""
    for username, role in roles.items():
        body = {"username": username, "role": role, "password": password}
        created = api.post("/api/users", json=body)
        assert created.status_code == 201, created.text


PAGE_TIMEOUT_MS = 90_000
"""How long a page waits for a navigation, an element or an expectation: generous, for a 2-core
machine running the suite (a statistics report takes seconds of the server's CPU)."""


def new_page(browser, width: int = 1366, height: int = 768, *, accept_downloads: bool = False):  # type: ignore[no-untyped-def]
    """A fresh context and page; ``page.errors`` collects the page's uncaught exceptions."""
    from playwright.sync_api import expect

    context = browser.new_context(
        viewport={"width": width, "height": height}, accept_downloads=accept_downloads
    )
    page = context.new_page()
    page.set_default_timeout(PAGE_TIMEOUT_MS)
    expect.set_options(timeout=PAGE_TIMEOUT_MS)
    page.errors = []
    page.on("pageerror", lambda error: page.errors.append(str(error)))
    return context, page


def no_horizontal_scroll(page) -> bool:  # type: ignore[no-untyped-def]
    return page.evaluate("document.documentElement.scrollWidth <= window.innerWidth")
