"""A real server at debug log level, driven through sign-in, tokens, enrolment with
demographics, tablet pairing and a submission: its log never shows a password, a token, a
pairing code or what a participant said about themselves. Pages carry the security headers
and the cookies their flags."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests import factories
from tests.support.server import (
    REQUEST_TIMEOUT_S,
    running_server,
    server_client,
    server_env,
    set_up_like_hcbench_setup,
)
from tests.support.web import csrf_token_in, login_with_form

pytestmark = pytest.mark.slow

SELF_DESCRIPTION = "zebra-unicorn-7"
NOTES = "allergic to peanuts 4711"
WRONG_PASSWORD = "not-the-password-93c1"


def test_flows_leave_no_secret_or_demographic_in_the_log(tmp_path: Path) -> None:
    env = server_env(tmp_path, HCBENCH_LOG_LEVEL="debug")
    username, password = set_up_like_hcbench_setup(env)
    secrets: dict[str, str] = {"admin password": password, "wrong password": WRONG_PASSWORD}
    with (
        running_server(env, tmp_path) as server,
        server_client(server.base_url, timeout=REQUEST_TIMEOUT_S) as web,
    ):
        assert login_with_form(web, username, WRONG_PASSWORD).status_code == 401
        signed_in = login_with_form(web, username, password)
        assert signed_in.status_code == 303, signed_in.text
        cookie_flags = signed_in.headers.get_list("set-cookie")
        assert all("httponly" in c.lower() for c in cookie_flags), cookie_flags
        assert all("samesite" in c.lower() for c in cookie_flags), cookie_flags

        page = web.get("/")
        for header in (
            "content-security-policy",
            "x-frame-options",
            "x-content-type-options",
            "referrer-policy",
        ):
            assert header in page.headers, header
        csrf = {"X-CSRF-Token": csrf_token_in(page.text)}
        created = web.post("/api/tokens", json={"name": "script"}, headers=csrf)
        assert created.status_code == 201, created.text
        secrets["api token"] = token = created.json()["token"]

        with server_client(server.base_url, headers=factories.bearer(token)) as api:
            study = api.post("/api/studies", json={"slug": "logs", "template": "carton-task"})
            assert study.status_code == 201, study.text
            enrolled = api.post(
                "/api/studies/logs/participants",
                json={
                    "consent_given": True,
                    "age": 77,
                    "gender": "self_described",
                    "gender_self_description": SELF_DESCRIPTION,
                    "notes": NOTES,
                },
            )
            assert enrolled.status_code == 201, enrolled.text
            code = enrolled.json()["code"]
            visit = api.post(f"/api/studies/logs/participants/{code}/sessions")
            assert visit.status_code == 201, visit.text
            session_id = visit.json()["id"]
            pairing = api.post(f"/api/studies/logs/sessions/{session_id}/tablet/pairing")
            assert pairing.status_code in (200, 201), pairing.text
            secrets["pairing code"] = pairing_code = pairing.json()["code"]

        with server_client(server.base_url, timeout=REQUEST_TIMEOUT_S) as tablet:
            tablet_page = tablet.get(f"/tablet?code={pairing_code}")
            paired = tablet.post(
                "/api/tablet/pair",
                json={"code": pairing_code},
                headers={"X-CSRF-Token": csrf_token_in(tablet_page.text)},
            )
            assert paired.status_code == 200, paired.text
            device_cookie = paired.headers["set-cookie"]
            assert (
                "httponly" in device_cookie.lower() and "samesite=strict" in device_cookie.lower()
            )
            secrets["device token"] = tablet.cookies["hcbench_tablet"]
            assert tablet.get("/api/tablet/state").status_code == 200
        web.post("/logout", headers=csrf)
        log = server.log()

    assert "GET /" in log, "the access log is on: the check below means something"
    leaked = [name for name, value in secrets.items() if value in log]
    leaked += [text for text in (SELF_DESCRIPTION, NOTES) if text in log]
    assert not leaked, f"found in the server log: {leaked}"
