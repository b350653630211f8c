"""Zenoh authentication and access control, over real sessions on loopback.

A zenoh-python session in router mode, opened from the file `hcbench zenoh-router-config`
writes (user-password dictionary, default-deny access control), stands in for zenohd; the app
connects to it as a client with the server's credentials, robots with theirs.
"""

from __future__ import annotations

import json
import os
import shutil
import stat
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh
from fastapi.testclient import TestClient
from sqlmodel import Session, select

from app.config import Settings
from app.main import create_app
from app.models import RobotDeadLetter, RobotSummary
from app.zenoh_router import RouterFiles, write_router_files
from hcbench_robot.client import RobotClient
from hcbench_wire.zenoh_config import SERVER_USERNAME, RouterTls, ZenohSecurity, close_quietly
from tests import factories
from tests.support.server import LOOPBACK, free_port, server_env
from tests.support.waiting import wait_until

ROBOTS = ["robot-1", "robot-2"]


def stored(db: Session) -> list[tuple[str, str]]:
    db.expire_all()
    rows = db.exec(select(RobotSummary).order_by(RobotSummary.id))
    return [(row.robot_id, row.message_id) for row in rows]


def dead_letters(db: Session) -> list[RobotDeadLetter]:
    db.expire_all()
    return list(db.exec(select(RobotDeadLetter)))


def robot_security(files: RouterFiles, robot_id: str, **tls: object) -> ZenohSecurity:
    return ZenohSecurity(username=robot_id, password=files.passwords[robot_id], **tls)  # type: ignore[arg-type]


@pytest.fixture
def endpoint() -> str:
    return f"tcp/{LOOPBACK}:{free_port()}"


@pytest.fixture
def router_files(tmp_path: Path, endpoint: str) -> RouterFiles:
    return write_router_files(tmp_path / "zenoh", robot_ids=ROBOTS, listen=[endpoint])


def open_router(files: RouterFiles) -> zenoh.Session:
    """The generated router.json5, as zenohd would read it (`zenohd -c router.json5`)."""
    return zenoh.open(zenoh.Config.from_file(str(files.router_config)))


@pytest.fixture
def router(router_files: RouterFiles) -> Iterator[zenoh.Session]:
    session = open_router(router_files)
    yield session
    close_quietly(session)


def server_settings(
    bus_settings: Settings, endpoint: str, files: RouterFiles, **extra: object
) -> Settings:
    return bus_settings.model_copy(
        update={
            "zenoh_mode": "client",
            "zenoh_listen": [],
            "zenoh_connect": [endpoint],
            "zenoh_username": SERVER_USERNAME,
            "zenoh_password": (files.directory / "server.password").read_text().strip(),
            **extra,
        }
    )


def serve(settings: Settings) -> TestClient:
    client = TestClient(create_app(settings), base_url="http://127.0.0.1")
    client.__enter__()
    wait_until(
        lambda: client.get("/healthz").json()["bus"]["ok"], what="the app's session to the router"
    )
    return client


@pytest.fixture
def secure_app(
    router: zenoh.Session, bus_settings: Settings, endpoint: str, router_files: RouterFiles
) -> Iterator[TestClient]:
    client = serve(server_settings(bus_settings, endpoint, router_files))
    yield client
    client.__exit__(None, None, None)


def test_a_robot_with_its_credentials_is_stored_and_acked(
    secure_app: TestClient, router_files: RouterFiles, endpoint: str, db: Session
) -> None:
    security = robot_security(router_files, "robot-1")
    with RobotClient("robot-1", mode="client", connect=[endpoint], security=security) as robot:
        assert robot.wait_for_server()
        document = factories.summary_document()
        ack = robot.publish_summary(document)
        assert robot.query_assignment() is not None  # its own assignment queryable answers
    assert ack is not None and ack.outcome == "stored"
    assert stored(db) == [("robot-1", document["message_id"])]
    bus = secure_app.get("/healthz").json()["bus"]
    assert bus["security"] == {
        "auth": "usrpwd",
        "user": SERVER_USERNAME,
        "tls": False,
        "mtls": False,
    }
    assert router_files.passwords[SERVER_USERNAME] not in json.dumps(bus)


@pytest.mark.parametrize("password", [None, "wrong-password"])
def test_a_robot_without_its_password_cannot_open_a_session(
    router: zenoh.Session, router_files: RouterFiles, endpoint: str, password: str | None
) -> None:
    security = ZenohSecurity(username="robot-1", password=password) if password else ZenohSecurity()
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        RobotClient("robot-1", mode="client", connect=[endpoint], security=security).open()
    # The same router takes the right password (the refusal was the credentials, not the port).
    with RobotClient(
        "robot-1",
        mode="client",
        connect=[endpoint],
        security=robot_security(router_files, "robot-1"),
    ) as robot:
        assert robot.session is not None and robot.session.info.routers_zid()


def test_the_app_without_the_server_password_is_refused_and_says_so(
    router: zenoh.Session, bus_settings: Settings, endpoint: str, router_files: RouterFiles
) -> None:
    settings = server_settings(bus_settings, endpoint, router_files, zenoh_password="guess")
    with TestClient(create_app(settings), base_url="http://127.0.0.1") as client:
        bus = client.get("/healthz").json()["bus"]
    assert bus["ok"] is False and "Unable to connect" in bus["error"]
    assert "HCBENCH_ZENOH_USERNAME/PASSWORD" in bus["error"]


def test_a_robot_cannot_publish_or_query_as_another_robot(
    secure_app: TestClient, router_files: RouterFiles, endpoint: str, db: Session
) -> None:
    security = robot_security(router_files, "robot-1")
    forged = factories.summary_document(robot_id="robot-2")
    with RobotClient("robot-1", mode="client", connect=[endpoint], security=security) as robot:
        assert robot.wait_for_server() and robot.session is not None
        robot.session.put("hcbench/robot/robot-2/summary", json.dumps(forged))
        robot.session.put("hcbench/events/forged", b"{}")
        foreign = list(robot.session.get("hcbench/robot/robot-2/assignment", timeout=1.0))
        own = factories.summary_document()
        # The positive control: robot-1's own summary, sent after the forged one, arrives.
        ack = robot.publish_summary(own)
    assert ack is not None and ack.outcome == "stored"
    assert stored(db) == [("robot-1", own["message_id"])]
    assert dead_letters(db) == []
    assert foreign == []  # the router dropped the query: no server ever answered it
    counters = secure_app.get("/healthz").json()["bus"]["counters"]
    assert counters.get("live_events_refused", 0) == 0  # the forged event never reached it


# ------------------------------------------------------------------------------ the commands


def hcbench(args: list[str], tmp_path: Path, **env: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "app.cli", *args],
        env={**server_env(tmp_path), **env},
        capture_output=True,
        text=True,
        timeout=60,
    )


def test_the_generate_command_writes_private_files_zenoh_reads(tmp_path: Path) -> None:
    out = tmp_path / "zenoh"
    result = hcbench(
        ["zenoh-router-config", "--robots", "robot-1,robot-2", "--out", str(out)], tmp_path
    )
    assert result.returncode == 0, result.stderr
    written = sorted(p.relative_to(out).as_posix() for p in out.rglob("*") if p.is_file())
    assert written == [
        "robots/robot-1.json5",
        "robots/robot-1.password",
        "robots/robot-2.json5",
        "robots/robot-2.password",
        "router.json5",
        "server.password",
        "usrpwd.txt",
    ]
    assert all(stat.S_IMODE((out / name).stat().st_mode) == 0o600 for name in written)
    assert stat.S_IMODE(out.stat().st_mode) == 0o700
    passwords = dict(line.split(":", 1) for line in (out / "usrpwd.txt").read_text().splitlines())
    assert set(passwords) == {SERVER_USERNAME, "robot-1", "robot-2"}
    assert len(set(passwords.values())) == 3
    assert not any(password in result.stdout for password in passwords.values())
    robot = zenoh.Config.from_file(str(out / "robots" / "robot-1.json5"))
    assert json.loads(robot.get_json("transport/auth/usrpwd/password")) == passwords["robot-1"]
    router = zenoh.Config.from_file(str(out / "router.json5"))
    assert json.loads(router.get_json("transport/auth/usrpwd/dictionary_file")) == str(
        (out / "usrpwd.txt").resolve()
    )
    again = hcbench(["zenoh-router-config", "--robots", "robot-1", "--out", str(out)], tmp_path)
    assert (
        again.returncode == 0
        and (out / "server.password").read_text().strip() != (passwords[SERVER_USERNAME])
    )


@pytest.mark.slow
@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)
def test_robot_publish_authenticates_from_a_password_file_or_the_environment(
    secure_app: TestClient, router_files: RouterFiles, endpoint: str, tmp_path: Path
) -> None:
    summary = tmp_path / "summary.json"
    summary.write_text(json.dumps(factories.summary_document()))
    publish = [
        "robot-publish", str(summary), "--robot", "robot-1", "--mode", "client",
        "--connect", endpoint, "--timeout", "5", "--zenoh-user", "robot-1",
    ]  # fmt: skip
    password_file = router_files.robot_password_file("robot-1")

    from_file = hcbench([*publish, "--zenoh-password-file", str(password_file)], tmp_path)
    assert from_file.returncode == 0, from_file.stderr
    assert from_file.stdout.startswith("Stored as summary #1")
    password = router_files.passwords["robot-1"]
    from_env = hcbench([*publish, "--new-id"], tmp_path, HCBENCH_ROBOT_ZENOH_PASSWORD=password)
    assert from_env.stdout.startswith("Stored as summary #2"), from_env.stderr
    missing = hcbench(publish, tmp_path)
    assert missing.returncode == 1 and "--zenoh-user robot-1 needs its password" in missing.stderr
    refused = hcbench(publish[:-2], tmp_path)  # no user at all: the router refuses the session
    assert refused.returncode == 1 and "Unable to connect" in refused.stderr
    assert "are --zenoh-user, its password and the TLS files" in refused.stderr
    assert password not in " ".join(publish) and "HCBENCH_ROBOT_ZENOH_PASSWORD" not in os.environ


# ------------------------------------------------------------------------------ TLS


@pytest.fixture(scope="module")
def pki(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A CA and certificates for the router, the server and robot-1 (openssl, test-only)."""
    openssl = shutil.which("openssl")
    if openssl is None:
        pytest.skip("the openssl binary is needed to make test certificates")
    directory = tmp_path_factory.mktemp("pki")

    def run(*args: str) -> None:
        subprocess.run([openssl, *args], cwd=directory, check=True, capture_output=True)

    ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]
    run("req", "-x509", *ec, "-keyout", "ca.key", "-out", "ca.pem", "-days", "2", "-subj", "/CN=ca")
    for name in ("router", "server", "robot-1"):
        run("req", *ec, "-keyout", f"{name}.key", "-out", f"{name}.csr", "-subj", f"/CN={name}")
        (directory / f"{name}.ext").write_text(
            f"subjectAltName=IP:{LOOPBACK},DNS:localhost\nextendedKeyUsage=serverAuth,clientAuth\n"
        )
        run(
            "x509", "-req", "-in", f"{name}.csr", "-CA", "ca.pem", "-CAkey", "ca.key",
            "-CAcreateserial", "-out", f"{name}.pem", "-days", "2", "-extfile", f"{name}.ext",
        )  # fmt: skip
    return directory


def tls_of(pki: Path, name: str) -> dict[str, object]:
    return {
        "tls_ca": str(pki / "ca.pem"),
        "tls_cert": str(pki / f"{name}.pem"),
        "tls_key": str(pki / f"{name}.key"),
        "mtls": True,
    }


def test_over_mutual_tls_only_a_robot_with_the_ca_and_its_certificate_connects(
    pki: Path, tmp_path: Path, bus_settings: Settings, db: Session
) -> None:
    endpoint = f"tls/{LOOPBACK}:{free_port()}"
    tls = RouterTls(
        ca=str(pki / "ca.pem"), cert=str(pki / "router.pem"), key=str(pki / "router.key"), mtls=True
    )
    files = write_router_files(tmp_path / "zenoh", robot_ids=ROBOTS, listen=[endpoint], tls=tls)
    router = open_router(files)
    try:
        server_tls = {
            f"zenoh_{k}" if k != "mtls" else "zenoh_tls_mtls": v
            for k, v in tls_of(pki, "server").items()
        }
        client = serve(server_settings(bus_settings, endpoint, files, **server_tls))
        try:
            assert client.get("/healthz").json()["bus"]["security"]["mtls"] is True
            for refused in (
                robot_security(files, "robot-1"),  # no CA: the router's certificate is unknown
                robot_security(files, "robot-1", tls_ca=str(pki / "ca.pem")),  # no certificate
            ):
                with pytest.raises(zenoh.ZError, match="Unable to connect"):
                    RobotClient(
                        "robot-1", mode="client", connect=[endpoint], security=refused
                    ).open()
            security = robot_security(files, "robot-1", **tls_of(pki, "robot-1"))
            with RobotClient(
                "robot-1", mode="client", connect=[endpoint], security=security
            ) as robot:
                assert robot.wait_for_server()
                document = factories.summary_document()
                ack = robot.publish_summary(document)
            assert ack is not None and ack.outcome == "stored"
            assert stored(db) == [("robot-1", document["message_id"])]
        finally:
            client.__exit__(None, None, None)
    finally:
        close_quietly(router)
