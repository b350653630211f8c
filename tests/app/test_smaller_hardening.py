"""Issue 13, "Smaller": acks, 405s, the OpenAPI rules, audit, NUL, file modes, backups, caching."""

from __future__ import annotations

import os
import stat
import subprocess
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import sqlalchemy as sa
import zenoh
from fastapi.testclient import TestClient
from sqlmodel import Session

from app.bus.publisher import publish_acks
from app.db import make_engine
from app.services import backup as backup_service
from app.services.robot_summaries import SummaryOutcome
from hcbench_wire.keys import RobotKeys
from tests import factories
from tests.support.databases import backends
from tests.support.tablet import TabletClient


def mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


@pytest.fixture
def permissive_umask() -> Iterator[None]:
    # The usual 022 would make new files 0644: the code, not the umask, must keep them private.
    previous = os.umask(0o022)
    try:
        yield
    finally:
        os.umask(previous)


# --- acks -----------------------------------------------------------------------------------


class RecordingSession:
    def __init__(self) -> None:
        self.puts: list[tuple[str, dict[str, Any]]] = []

    def put(self, key: str, payload: str, **options: Any) -> None:
        self.puts.append((key, options))


def test_acks_block_for_room_instead_of_being_dropped_when_the_link_is_busy() -> None:
    session = RecordingSession()
    outcome = SummaryOutcome(
        channel="summary", robot_id="robot-1", message_id="m-1", outcome="stored"
    )
    publish_acks(session, RobotKeys("hcbench"), [outcome])  # type: ignore[arg-type]
    ((key, options),) = session.puts
    assert key == "hcbench/robot/robot-1/ack"
    assert options["congestion_control"] == zenoh.CongestionControl.BLOCK
    # put has no reliability option: RELIABLE is its default, nobody may set BEST_EFFORT.
    assert options.get("reliability", zenoh.Reliability.RELIABLE) == zenoh.Reliability.RELIABLE


# --- 405 ------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("method", "path", "allowed"),
    [
        ("PUT", "/api/studies", ["GET", "POST"]),
        ("DELETE", "/api/studies/some-study/participants", ["GET", "POST"]),
    ],
)
def test_a_405s_allow_header_names_the_same_methods_as_its_body(
    client: TestClient, method: str, path: str, allowed: list[str]
) -> None:
    response = client.request(method, path)
    assert response.status_code == 405
    header = [m.strip() for m in response.headers["allow"].split(",")]
    assert header == allowed
    assert response.json()["detail"].endswith(f"allowed: {', '.join(allowed)}.")


# --- OpenAPI --------------------------------------------------------------------------------


@pytest.fixture
def schemas(client: TestClient) -> dict[str, Any]:
    return client.get("/openapi.json").json()["components"]["schemas"]


def test_openapi_states_that_client_ids_are_uuids(schemas: dict[str, Any]) -> None:
    assert schemas["ResponseSubmit"]["properties"]["client_id"]["format"] == "uuid"
    assert schemas["DraftSave"]["properties"]["client_id"]["format"] == "uuid"


def test_openapi_states_that_consent_must_be_given(schemas: dict[str, Any]) -> None:
    assert schemas["ParticipantCreate"]["properties"]["consent_given"]["const"] is True


def test_openapi_states_which_scenarios_and_codes_are_allowed(schemas: dict[str, Any]) -> None:
    scenario = schemas["RobotBaselineCreate"]["properties"]["scenario"]
    # Scenarios come from each study's protocol: the schema gives their form and where to look.
    assert scenario["pattern"] == r"^[A-Za-z][A-Za-z0-9_-]{0,15}$"
    assert "protocol" in scenario["description"]
    assert "pattern" in schemas["StudyCreate"]["properties"]["slug"]
    assert "pattern" in schemas["ConditionIn"]["properties"]["code"]


# --- audit ----------------------------------------------------------------------------------


def test_tablet_pair_audit_events_carry_their_study(
    client: TestClient, app, db: Session, experimenter_headers: dict[str, str]
) -> None:  # type: ignore[no-untyped-def]
    study = factories.make_study(db, slug="pair-audit")
    visit = factories.visit_awaiting_questionnaire(db, study)
    code = client.post(
        f"/api/studies/pair-audit/sessions/{visit.id}/tablet/pairing", headers=experimenter_headers
    ).json()["code"]
    assert TabletClient(app).pair(code).status_code == 200

    events = client.get("/api/studies/pair-audit/audit", headers=experimenter_headers).json()
    actions = [e["action"] for e in (events["items"] if isinstance(events, dict) else events)]
    assert "tablet.pair" in actions


# --- NUL ------------------------------------------------------------------------------------


def test_a_nul_in_a_study_name_is_refused_on_every_database(
    client: TestClient, experimenter_headers: dict[str, str]
) -> None:
    response = client.post(
        "/api/studies",
        json={"slug": "nul-name", "name": "before\x00after", "template": "carton-task"},
        headers=experimenter_headers,
    )
    assert response.status_code == 422, response.text
    assert "name" in response.json()["detail"] and "NUL" in response.json()["detail"]
    assert client.get("/api/studies/nul-name", headers=experimenter_headers).status_code == 404


def test_a_nul_in_an_imported_protocols_name_is_refused(
    client: TestClient, experimenter_headers: dict[str, str]
) -> None:
    response = client.post(
        "/api/studies",
        json={"slug": "nul-protocol", "protocol": factories.carton_protocol(name="a\x00b")},
        headers=experimenter_headers,
    )
    assert response.status_code == 422, response.text
    assert "NUL" in response.json()["detail"]


# --- file modes -----------------------------------------------------------------------------


def test_the_sqlite_file_and_its_wal_and_shm_are_private(
    tmp_path: Path, permissive_umask: None
) -> None:
    database = tmp_path / "data" / "hcbench.sqlite3"
    engine = make_engine(f"sqlite:///{database}")
    try:
        with engine.connect() as connection:
            connection.execute(sa.text("CREATE TABLE t (x INTEGER)"))
            connection.execute(sa.text("INSERT INTO t VALUES (1)"))
            connection.commit()
            for path in (database, Path(f"{database}-wal"), Path(f"{database}-shm")):
                assert path.exists(), path
                assert mode(path) == 0o600, (path, oct(mode(path)))
    finally:
        engine.dispose()


def test_an_existing_world_readable_sqlite_file_is_made_private(tmp_path: Path) -> None:
    database = tmp_path / "old.sqlite3"
    database.touch()
    database.chmod(0o644)
    make_engine(f"sqlite:///{database}").dispose()
    assert mode(database) == 0o600


def test_sqlite_backups_and_restores_are_private(tmp_path: Path, permissive_umask: None) -> None:
    source = tmp_path / "live.sqlite3"
    engine = make_engine(f"sqlite:///{source}")
    with engine.begin() as connection:
        connection.execute(sa.text("CREATE TABLE t (x INTEGER)"))
    engine.dispose()

    out = tmp_path / "backups" / "copy.sqlite3"
    backup_service.backup_database(f"sqlite:///{source}", out)
    assert mode(out) == 0o600

    restored = tmp_path / "restored.sqlite3"
    backup_service.restore_database(f"sqlite:///{restored}", out)
    assert mode(restored) == 0o600


# --- pg_dump / pg_restore -------------------------------------------------------------------

SECRET_URL = "postgresql+psycopg://hcbench:s3cret-pw@127.0.0.1:5432/hcbench"


def test_pg_dump_and_pg_restore_get_the_password_from_the_environment(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    calls: list[tuple[list[str], dict[str, str]]] = []

    def fake_run(command: list[str], **kwargs: Any) -> subprocess.CompletedProcess[str]:
        calls.append((command, kwargs["env"]))
        Path(command[command.index("--file") + 1]).touch() if "--file" in command else None
        return subprocess.CompletedProcess(command, 0, "", "")

    monkeypatch.setattr(backup_service.shutil, "which", lambda tool: f"/usr/bin/{tool}")
    monkeypatch.setattr(backup_service.subprocess, "run", fake_run)
    backup = tmp_path / "db.dump"
    backup_service.backup_database(SECRET_URL, backup)
    backup_service.restore_database(SECRET_URL, backup, force=True)

    assert [Path(command[0]).name for command, _ in calls] == ["pg_dump", "pg_restore"]
    for command, env in calls:
        assert not any("s3cret-pw" in argument for argument in command), command
        assert "postgresql://hcbench@127.0.0.1:5432/hcbench" in command
        assert env["PGPASSWORD"] == "s3cret-pw"
    assert mode(backup) == 0o600


@pytest.mark.parametrize("backend", [b for b in backends() if b == "postgresql"])
def test_a_real_pg_dump_backup_is_private(
    tmp_path: Path, backend: str, postgres_database: str | None, permissive_umask: None
) -> None:
    # Collected only when the suite runs against PostgreSQL (CI always does).
    assert postgres_database is not None
    assert backup_service.shutil.which("pg_dump"), "the PostgreSQL client tools are missing"
    out = tmp_path / "pg.dump"
    backup_service.backup_database(postgres_database, out)
    assert out.stat().st_size > 0
    assert mode(out) == 0o600


# --- Cache-Control --------------------------------------------------------------------------


def test_answers_with_personal_data_are_not_stored_by_caches(
    client: TestClient, db: Session, experimenter_headers: dict[str, str]
) -> None:
    study = factories.make_study(db, slug="no-store")
    factories.enrol(db, study)
    for path in (
        "/api/studies/no-store/participants",
        "/api/studies/no-store/responses",
        "/api/studies/no-store/sessions",
        "/api/studies/no-store/audit",
        "/api/studies/no-store/export/participants.json",
        "/api/me",
    ):
        response = client.get(path, headers=experimenter_headers)
        assert response.status_code == 200, (path, response.text)
        assert response.headers["cache-control"] == "no-store", path


def test_static_assets_may_still_be_cached(client: TestClient) -> None:
    response = client.get("/static/app.css")
    assert response.status_code == 200
    assert "no-store" not in response.headers.get("cache-control", "")
