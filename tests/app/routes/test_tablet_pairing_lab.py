"""Lab mode: the pairing address a tablet is shown, and the plain warning when it cannot work.

Only the text of addresses is checked: nothing here resolves a name or binds anything but the
test client's loopback.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import pytest
from fastapi.testclient import TestClient
from pydantic import ValidationError
from sqlmodel import Session

from app.config import Settings
from app.main import create_app
from app.services.tablets import pairing_address_warning
from tests import factories

LAB_URL = "http://tablet-lab.test:8000"


@pytest.fixture
def visit(db: Session):  # type: ignore[no-untyped-def]
    study = factories.make_study(db, slug="lab")
    return factories.started_visit(db, study)


@contextmanager
def lab_client(settings: Settings, **changes: object) -> Iterator[TestClient]:
    app = create_app(settings.model_copy(update=changes))
    with TestClient(app, base_url="http://127.0.0.1") as client:
        yield client


def pairing(client: TestClient, visit, headers: dict[str, str]) -> dict:  # type: ignore[no-untyped-def]
    answer = client.post(f"/api/studies/lab/sessions/{visit.id}/tablet/pairing", headers=headers)
    assert answer.status_code == 201, answer.text
    return answer.json()


def test_the_default_loopback_address_warns_the_experimenter(
    client: TestClient, visit, experimenter_headers
) -> None:  # type: ignore[no-untyped-def]
    shown = pairing(client, visit, experimenter_headers)
    assert shown["url"].startswith("http://127.0.0.1:8000/tablet?code=")
    warning = shown["address_warning"]
    assert warning.startswith("A tablet cannot open 127.0.0.1")
    assert "hcbench serve --host 0.0.0.0" in warning and "HCBENCH_PUBLIC_URL" in warning
    assert "Running a session in the lab" in warning


def test_a_lab_public_url_feeds_the_qr_code_without_a_warning(
    settings: Settings, visit, experimenter_headers
) -> None:  # type: ignore[no-untyped-def]
    with lab_client(settings, public_url=LAB_URL) as client:
        shown = pairing(client, visit, experimenter_headers)
        assert shown["url"] == f"{LAB_URL}/tablet?code={shown['code']}"
        assert shown["address_warning"] is None
        assert shown["qr_svg"].startswith("<svg")


def test_serving_on_every_interface_without_a_public_url_says_what_to_set(
    settings: Settings, visit, experimenter_headers
) -> None:  # type: ignore[no-untyped-def]
    # Only the settings say 0.0.0.0: the test client binds nothing.
    with lab_client(settings, host="0.0.0.0", public_url="") as client:
        shown = pairing(client, visit, experimenter_headers)
        assert shown["url"].startswith("http://0.0.0.0:8000/tablet?code=")
        assert shown["address_warning"].startswith("A tablet cannot open 0.0.0.0")
        assert "Set HCBENCH_PUBLIC_URL" in shown["address_warning"]


@pytest.mark.parametrize(
    ("url", "host"),
    [
        ("http://127.0.0.1:8000", "127.0.0.1"),
        ("http://127.0.1.1:8000", "127.0.1.1"),
        ("http://localhost:8000", "localhost"),
        ("https://LOCALHOST", "localhost"),
        ("http://[::1]:8000", "::1"),
        ("http://0.0.0.0:8000", "0.0.0.0"),
        ("http://[::]:8000", "::"),
    ],
)
def test_addresses_a_tablet_cannot_open(url: str, host: str) -> None:
    warning = pairing_address_warning(url)
    assert warning is not None and warning.startswith(f"A tablet cannot open {host}:")


@pytest.mark.parametrize(
    "url",
    [LAB_URL, "http://192.168.1.20:8000", "https://hcbench.lab.example", "http://[fd00::20]:8000"],
)
def test_addresses_a_tablet_can_open(url: str) -> None:
    assert pairing_address_warning(url) is None


def test_an_address_without_a_host_is_named() -> None:
    warning = pairing_address_warning("http://:8000")
    assert warning is not None and "names no host" in warning


def test_a_public_url_without_a_scheme_is_refused_with_an_example() -> None:
    with pytest.raises(ValidationError, match="starting with http:// or https://"):
        Settings(public_url="192.168.1.20:8000")


def test_an_ipv6_host_makes_an_address_a_browser_can_open() -> None:
    assert Settings(host="::1", port=8001).resolved_public_url == "http://[::1]:8001"
    assert Settings(host="0.0.0.0").resolved_public_url == "http://0.0.0.0:8000"
    assert Settings(public_url=LAB_URL).resolved_public_url == LAB_URL
