"""The real server process: log in through the login page, create a token, use it."""

from __future__ import annotations

from pathlib import Path

import httpx
import pytest

from tests.support.server import (
    REQUEST_TIMEOUT_S,
    running_server,
    server_client,
    server_env,
    set_up_like_hcbench_setup,
)
from tests.support.web import csrf_token_in, login_with_form

pytestmark = pytest.mark.slow


def test_login_page_token_creation_and_token_use_on_a_real_server(tmp_path: Path) -> None:
    env = server_env(tmp_path)
    username, password = set_up_like_hcbench_setup(env)
    with (
        running_server(env, tmp_path) as server,
        server_client(server.base_url, timeout=REQUEST_TIMEOUT_S) as browser,
    ):
        assert login_with_form(browser, username, "wrong password!").status_code == 401
        response = login_with_form(browser, username, password)
        assert response.status_code == 303
        studies_page = browser.get("/")
        assert "Demo: carton task" in studies_page.text

        account = browser.get("/account")
        created = browser.post(
            "/account/tokens", data={"name": "e2e", "csrf_token": csrf_token_in(account.text)}
        )
        assert created.status_code == 201
        token = created.text.split('data-testid="new-token">')[1].split("<")[0]

        with server_client(server.base_url, timeout=REQUEST_TIMEOUT_S) as script:
            listed = script.get("/api/studies", headers={"Authorization": f"Bearer {token}"})
            assert listed.status_code == 200
            assert listed.json()[0]["slug"] == "demo"
            made = script.post(
                "/api/studies",
                json={"slug": "from-script", "name": "Made by a script"},
                headers={"Authorization": f"Bearer {token}"},
            )
            assert made.status_code == 201
            assert script.get("/api/studies").status_code == 401
        health = httpx.get(f"{server.base_url}/healthz").json()
        assert health["status"] == "ok"
