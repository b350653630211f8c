"""Guessing passwords or pairing codes slows the guesser down, and nobody else.

Addresses are varied with the TestClient's ``client`` (no network); the throttle runs on an
injected clock, so the delays are arithmetic, never timings.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import httpx
import pytest
from fastapi.testclient import TestClient
from sqlmodel import Session

from app.config import Settings
from app.main import create_app
from app.services.throttle import LoginThrottle
from tests import factories
from tests.support.web import csrf_token_in, login_with_form

ATTACKER = "203.0.113.66"
OWNER = "198.51.100.4"


class FakeClock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


@pytest.fixture
def clock(app) -> FakeClock:  # type: ignore[no-untyped-def]
    fake = FakeClock()
    app.state.login_throttle = LoginThrottle(clock=fake)
    return fake


def from_address(app, address: str) -> TestClient:  # type: ignore[no-untyped-def]
    return TestClient(app, base_url="http://127.0.0.1", client=(address, 50000))


def fail_five_times(browser: httpx.Client, username: str, **headers: str) -> None:
    for _ in range(5):
        assert login_with(browser, username, "wrong password", headers).status_code == 401


def login_with(
    browser: httpx.Client, username: str, password: str, headers: dict[str, str]
) -> httpx.Response:
    page = browser.get("/login", headers=headers)
    data = {"username": username, "password": password, "csrf_token": csrf_token_in(page.text)}
    return browser.post("/login", data=data, headers=headers, follow_redirects=False)


def test_an_attacker_locked_out_does_not_lock_the_owner_out(
    client: TestClient, app, db: Session, clock: FakeClock
) -> None:  # type: ignore[no-untyped-def]
    factories.make_user(db, username="target")
    attacker = from_address(app, ATTACKER)
    fail_five_times(attacker, "target")
    refused = login_with_form(attacker, "target", factories.DEFAULT_PASSWORD)
    assert refused.status_code == 429  # even the right password is not heard while waiting
    assert "Too many failed sign-ins" in refused.text
    # The owner, from elsewhere, signs in at once with the right password.
    assert (
        login_with_form(from_address(app, OWNER), "target", factories.DEFAULT_PASSWORD).status_code
        == 303
    )


def test_429_carries_retry_after_and_it_grows(
    client: TestClient, app, db: Session, clock: FakeClock
) -> None:  # type: ignore[no-untyped-def]
    factories.make_user(db, username="target")
    attacker = from_address(app, ATTACKER)
    fail_five_times(attacker, "target")
    waits = []
    for _ in range(4):
        refused = login_with_form(attacker, "target", "another guess")
        assert refused.status_code == 429
        waits.append(int(refused.headers["Retry-After"]))
        clock.now += waits[-1]
        assert login_with_form(attacker, "target", "another guess").status_code == 401
    assert waits == [1, 2, 4, 8]
    # A success resets this (account, address): the next failure is free again.
    clock.now += 16
    assert login_with_form(attacker, "target", factories.DEFAULT_PASSWORD).status_code == 303
    assert login_with_form(attacker, "target", "typo").status_code == 401
    assert login_with_form(attacker, "target", factories.DEFAULT_PASSWORD).status_code == 303


@contextmanager
def behind_proxy(settings: Settings, trusted: list[str]) -> Iterator[tuple[TestClient, FakeClock]]:
    app = create_app(settings.model_copy(update={"trusted_proxies": trusted}))
    fake = FakeClock()
    app.state.login_throttle = LoginThrottle(clock=fake)
    with TestClient(app, base_url="http://127.0.0.1", client=("127.0.0.1", 50000)) as proxy:
        yield proxy, fake


def test_a_trusted_proxys_forwarded_for_separates_clients(settings: Settings, db: Session) -> None:
    factories.make_user(db, username="target")
    with behind_proxy(settings, ["127.0.0.1"]) as (proxy, _clock):
        fail_five_times(proxy, "target", **{"X-Forwarded-For": ATTACKER})
        attacker = login_with(
            proxy, "target", factories.DEFAULT_PASSWORD, {"X-Forwarded-For": ATTACKER}
        )
        assert attacker.status_code == 429
        # The attacker's own left-hand entry is not believed: the proxy appended the real one.
        spoofed = login_with(
            proxy,
            "target",
            factories.DEFAULT_PASSWORD,
            {"X-Forwarded-For": f"{OWNER}, {ATTACKER}"},
        )
        assert spoofed.status_code == 429
        owner = login_with(proxy, "target", factories.DEFAULT_PASSWORD, {"X-Forwarded-For": OWNER})
        assert owner.status_code == 303


def test_an_untrusted_peers_forwarded_for_is_ignored(
    client: TestClient, app, db: Session, clock: FakeClock
) -> None:  # type: ignore[no-untyped-def]
    # Default: no proxy trusted, so a header cannot buy an attacker fresh addresses.
    factories.make_user(db, username="target")
    attacker = from_address(app, ATTACKER)
    for n in range(5):
        wrong = login_with(attacker, "target", "wrong", {"X-Forwarded-For": f"10.9.9.{n}"})
        assert wrong.status_code == 401
    fresh = login_with(attacker, "target", "wrong", {"X-Forwarded-For": "10.9.9.200"})
    assert fresh.status_code == 429


def test_a_listed_proxy_is_trusted_only_when_it_is_the_peer(
    settings: Settings, db: Session
) -> None:
    factories.make_user(db, username="target")
    app = create_app(settings.model_copy(update={"trusted_proxies": ["127.0.0.1"]}))
    app.state.login_throttle = LoginThrottle(clock=FakeClock())
    with TestClient(app, base_url="http://127.0.0.1", client=(ATTACKER, 50000)) as attacker:
        for n in range(5):
            wrong = login_with(attacker, "target", "wrong", {"X-Forwarded-For": f"10.9.9.{n}"})
            assert wrong.status_code == 401
        assert login_with(attacker, "target", "wrong", {}).status_code == 429


def tablet_from(app, address: str) -> tuple[TestClient, dict[str, str]]:  # type: ignore[no-untyped-def]
    tablet = from_address(app, address)
    return tablet, {"X-CSRF-Token": csrf_token_in(tablet.get("/tablet").text)}


def test_pairing_guesses_from_one_address_are_throttled_and_another_can_still_pair(
    client: TestClient, app, db: Session, clock: FakeClock, experimenter_headers
) -> None:  # type: ignore[no-untyped-def]
    study = factories.make_study(db, slug="thr")
    visit = factories.started_visit(db, study)
    shown = client.post(
        f"/api/studies/thr/sessions/{visit.id}/tablet/pairing", headers=experimenter_headers
    )
    assert shown.status_code == 201, shown.text
    code = shown.json()["code"]
    guesser, guesser_headers = tablet_from(app, ATTACKER)
    for guess in ("AAAAAA", "BBBBBB", "CCCCCC", "DDDDDD", "EEEEEE"):
        answer = guesser.post("/api/tablet/pair", json={"code": guess}, headers=guesser_headers)
        assert answer.status_code == 401
    refused = guesser.post("/api/tablet/pair", json={"code": code}, headers=guesser_headers)
    assert refused.status_code == 429  # the right code is not heard either while waiting
    assert refused.headers["Retry-After"] == "1"
    assert refused.json()["detail"].startswith("Too many wrong codes from this tablet; wait 1 s")
    tablet, headers = tablet_from(app, OWNER)
    paired = tablet.post("/api/tablet/pair", json={"code": code}, headers=headers)
    assert paired.status_code == 200, paired.text
    assert paired.json()["session_id"] == visit.id
