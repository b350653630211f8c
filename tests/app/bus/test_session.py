"""The server's bus connection: loopback by default, and a server that serves without it."""

from __future__ import annotations

from fastapi.testclient import TestClient

from app.config import Settings
from app.main import create_app
from hcbench_wire.zenoh_config import close_quietly, open_session
from tests.support.bus import loopback_endpoint
from tests.support.waiting import wait_until


def test_the_default_settings_are_a_loopback_peer_on_7447() -> None:
    settings = Settings(_env_file=None)
    assert (settings.zenoh_mode, settings.zenoh_listen, settings.zenoh_connect) == (
        "peer",
        ["tcp/127.0.0.1:7447"],
        [],
    )


def test_healthz_reports_the_open_bus(bus_client: TestClient, bus_endpoint: str) -> None:
    bus = bus_client.get("/healthz").json()["bus"]
    assert bus["ok"] is True and bus["state"] == "open"
    assert bus["listen"] == [bus_endpoint] and bus["mode"] == "peer"


def test_the_app_serves_with_a_degraded_bus_and_retries_until_it_opens(
    bus_settings: Settings, bus_endpoint: str
) -> None:
    squatter = open_session(listen=[bus_endpoint])  # the port is taken: Zenoh cannot listen
    released = False
    try:
        with TestClient(create_app(bus_settings), base_url="http://127.0.0.1") as client:
            health = client.get("/healthz")
            assert health.status_code == 200
            body = health.json()
            assert body["status"] == "degraded" and body["database"]["ok"] is True
            assert body["bus"]["ok"] is False and body["bus"]["state"] == "retrying"
            assert "Address already in use" in body["bus"]["error"]
            assert client.get("/api/version").status_code == 200  # the app serves regardless

            close_quietly(squatter)
            released = True
            wait_until(
                lambda: client.get("/healthz").json()["status"] == "ok",
                what="the bus to open on a retry",
            )
            assert client.get("/healthz").json()["bus"]["attempts"] >= 2
    finally:
        if not released:
            close_quietly(squatter)


def test_a_client_without_a_router_is_degraded(bus_settings: Settings) -> None:
    settings = bus_settings.model_copy(
        update={"zenoh_mode": "client", "zenoh_listen": [], "zenoh_connect": [loopback_endpoint()]}
    )
    with TestClient(create_app(settings), base_url="http://127.0.0.1") as client:
        bus = client.get("/healthz").json()["bus"]
    assert bus["ok"] is False and "Unable to connect" in bus["error"]


def test_without_the_bus_healthz_says_it_is_disabled(client: TestClient) -> None:
    body = client.get("/healthz").json()
    assert body["status"] == "ok" and body["bus"]["state"] == "disabled"
