"""docker-compose.yml: valid for Compose, and its services wired as documented."""

from __future__ import annotations

import os
import shutil
import subprocess

import pytest
import yaml

from app.config import PROJECT_ROOT
from hcbench_wire.zenoh_config import SERVER_USERNAME

COMPOSE_ENV = {
    "HCBENCH_SECRET_KEY": "s" * 48,
    "POSTGRES_PASSWORD": "pw",
    "HCBENCH_ZENOH_PASSWORD": "zenoh-pw",
}


def compose_config() -> dict:
    binary = shutil.which("docker-compose")
    if binary is None:
        message = (
            "docker-compose is not installed: `apt-get install --no-install-recommends "
            "docker-compose` (make test does this when run as root)."
        )
        if os.environ.get("HCBENCH_REQUIRE_BROWSER") == "1":
            pytest.fail(message)
        pytest.skip(message)
    env = {**os.environ, **COMPOSE_ENV}
    check = subprocess.run(
        [binary, "config", "-q"], cwd=PROJECT_ROOT, env=env, capture_output=True, text=True
    )
    assert check.returncode == 0, check.stderr
    rendered = subprocess.run(
        [binary, "config"], cwd=PROJECT_ROOT, env=env, capture_output=True, text=True, check=True
    )
    return yaml.safe_load(rendered.stdout)


def _volume_source(volume: str | dict) -> str:
    # Compose v1 renders "name:/path:rw", v2 renders {"source": name, ...}.
    return volume["source"] if isinstance(volume, dict) else volume.split(":")[0]


def _volume_target(volume: str | dict) -> str:
    return volume["target"] if isinstance(volume, dict) else volume.split(":")[1]


def _port(port: str | dict) -> tuple[str, int]:
    """(host address, container port) from either Compose rendering of a published port."""
    if isinstance(port, dict):
        return port.get("host_ip", "0.0.0.0"), int(port["target"])
    parts = port.split("/")[0].split(":")
    host = parts[0] if len(parts) == 3 else "0.0.0.0"
    return host, int(parts[-1])


def test_compose_file_is_valid_and_wires_app_to_db_and_zenoh() -> None:
    config = compose_config()
    services = config["services"]
    assert set(services) == {"db", "zenoh", "app"}

    db = services["db"]
    assert db["image"].startswith("postgres")
    assert "healthcheck" in db
    assert any(_volume_source(v) == "db-data" for v in db["volumes"])

    zenoh = services["zenoh"]
    assert zenoh["image"].startswith("eclipse/zenoh")
    assert "--no-multicast-scouting" in zenoh["command"]
    assert [_port(p) for p in zenoh["ports"]] == [("127.0.0.1", 7447)]

    app = services["app"]
    assert app["build"]["context"]
    env = app["environment"]
    assert env["HCBENCH_DATABASE_URL"].startswith("postgresql+psycopg://")
    assert "@db:5432/" in env["HCBENCH_DATABASE_URL"]
    assert env["HCBENCH_ZENOH_CONNECT"] == "tcp/zenoh:7447"
    assert env["HCBENCH_ENVIRONMENT"] == "production"
    assert app["depends_on"]["db"]["condition"] == "service_healthy"
    assert [_port(p) for p in app["ports"]] == [("127.0.0.1", 8000)]


def test_compose_refuses_to_start_without_a_secret() -> None:
    binary = shutil.which("docker-compose")
    if binary is None:
        pytest.skip("docker-compose is not installed")
    env = {k: v for k, v in os.environ.items() if k not in COMPOSE_ENV}
    env["POSTGRES_PASSWORD"] = "pw"
    env["HCBENCH_ZENOH_PASSWORD"] = "zenoh-pw"
    result = subprocess.run(
        [binary, "config", "-q"], cwd=PROJECT_ROOT, env=env, capture_output=True, text=True
    )
    assert result.returncode != 0
    assert "HCBENCH_SECRET_KEY" in result.stderr


def test_the_router_runs_the_generated_config_and_the_app_its_credentials() -> None:
    services = compose_config()["services"]
    zenoh = services["zenoh"]
    command = zenoh["command"]
    config_file = command[command.index("-c") + 1]
    mounts = [_volume_target(v) for v in zenoh["volumes"]]
    assert any(config_file.startswith(target + "/") for target in mounts)
    # The path the generate command in the comment writes the dictionary for.
    assert "--router-dir /etc/hcbench-zenoh" in (PROJECT_ROOT / "docker-compose.yml").read_text()
    assert config_file == "/etc/hcbench-zenoh/router.json5"
    env = services["app"]["environment"]
    assert env["HCBENCH_ZENOH_USERNAME"] == SERVER_USERNAME
    assert env["HCBENCH_ZENOH_PASSWORD"] == COMPOSE_ENV["HCBENCH_ZENOH_PASSWORD"]


def test_compose_refuses_to_start_without_the_zenoh_password() -> None:
    binary = shutil.which("docker-compose")
    if binary is None:
        pytest.skip("docker-compose is not installed")
    env = {k: v for k, v in os.environ.items() if k != "HCBENCH_ZENOH_PASSWORD"}
    env.update({k: v for k, v in COMPOSE_ENV.items() if k != "HCBENCH_ZENOH_PASSWORD"})
    result = subprocess.run(
        [binary, "config", "-q"], cwd=PROJECT_ROOT, env=env, capture_output=True, text=True
    )
    assert result.returncode != 0
    assert "deploy/zenoh/server.password" in result.stderr


def test_dockerfile_runs_migrations_before_serving() -> None:
    dockerfile = (PROJECT_ROOT / "Dockerfile").read_text()
    assert "hcbench setup && exec hcbench serve" in dockerfile


def test_compose_marks_cookies_secure_behind_the_https_proxy(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # The compose app faces the network through the HTTPS reverse proxy: Secure by default.
    raw = yaml.safe_load((PROJECT_ROOT / "docker-compose.yml").read_text())
    assert raw["services"]["app"]["environment"]["HCBENCH_COOKIE_SECURE"].endswith(":-true}")
    monkeypatch.delenv("HCBENCH_COOKIE_SECURE", raising=False)
    env = compose_config()["services"]["app"]["environment"]
    assert env["HCBENCH_COOKIE_SECURE"] == "true"
