"""The bundle: its layout, a round trip into a fresh database, and every refusal of an import."""

from __future__ import annotations

import hashlib
import io
import json
import re
import zipfile
from collections.abc import Iterator
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from sqlmodel import Session

from app.config import Settings
from app.db import upgrade_database
from app.main import create_app
from app.models import Study
from app.services import bundles as bundle_service, exports as export_service
from app.services.demo import DEMO_SLUG
from app.services.studies import get_study
from tests import factories
from tests.conftest import TEST_SECRET
from tests.support.databases import (
    fresh_sqlite_copy,
    postgres_server_url,
    private_postgres_database,
)


@pytest.fixture
def database_url(demo_database_url: str) -> str:
    """Every test here reads the demo study: a copy of one loaded once per test process."""
    return demo_database_url


@pytest.fixture
def demo(db: Session) -> Study:
    return get_study(db, DEMO_SLUG)  # 20 synthetic participants written through the models


@pytest.fixture
def bundle(client: TestClient, demo: Study, viewer_headers: dict[str, str]) -> bytes:
    response = client.get("/api/studies/demo/export/bundle.zip", headers=viewer_headers)
    assert response.status_code == 200, response.text
    assert response.headers["content-type"] == "application/zip"
    assert 'filename="demo-bundle.zip"' in response.headers["content-disposition"]
    return response.content


def members(data: bytes) -> dict[str, bytes]:
    with zipfile.ZipFile(io.BytesIO(data)) as archive:
        return {name: archive.read(name) for name in archive.namelist()}


def rezip(files: dict[str, bytes]) -> bytes:
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        for name, content in files.items():
            archive.writestr(name, content)
    return out.getvalue()


def resigned(files: dict[str, bytes], name: str, content: bytes) -> dict[str, bytes]:
    """``files`` with ``name`` replaced and the manifest updated to match (a careful forger)."""
    manifest = json.loads(files["manifest.json"])
    manifest["files"][name]["sha256"] = hashlib.sha256(content).hexdigest()
    return {**files, name: content, "manifest.json": json.dumps(manifest).encode()}


def test_bundle_layout_hashes_and_offline_report(
    client: TestClient, bundle: bytes, viewer_headers: dict[str, str]
) -> None:
    files = members(bundle)
    expected = {
        "manifest.json",
        "protocol.json",
        "codebook.json",
        "codebook.csv",
        "statistics.json",
        "report.html",
        *(f"data/{d}.csv" for d in export_service.DATASETS),
    }
    assert set(files) == expected
    manifest = json.loads(files["manifest.json"])
    assert manifest["schema"] == "hcbench.bundle/1" and manifest["synthetic"] is True
    for name, entry in manifest["files"].items():
        assert hashlib.sha256(files[name]).hexdigest() == entry["sha256"], name
    protocol = json.loads(files["protocol.json"])
    assert protocol["sha256"] == manifest["protocol_sha256"]
    report = files["report.html"].decode()
    assert "plotly" in report.lower() and not re.search(r"<script[^>]+src=", report)
    live = client.get("/api/studies/demo/statistics", headers=viewer_headers).json()
    assert json.loads(files["statistics.json"]) == live


@pytest.fixture
def fresh_database_url(database_url: str, sqlite_template: Path, tmp_path: Path) -> Iterator[str]:
    """Another empty, migrated database of the same backend as ``database_url``."""
    if database_url.startswith("sqlite"):
        target = tmp_path / "fresh"
        target.mkdir()
        yield fresh_sqlite_copy(sqlite_template, target)
        return
    server = postgres_server_url()
    assert server is not None
    with private_postgres_database(server, "fresh") as url:
        upgrade_database(url)
        yield url


def test_bundle_imported_into_a_fresh_database_gives_the_same_statistics(
    bundle: bytes, fresh_database_url: str, tmp_path: Path
) -> None:
    settings = Settings(
        environment="test",
        database_url=fresh_database_url,
        secret_key=TEST_SECRET,
        data_dir=tmp_path,
        zenoh_enabled=False,
    )
    with TestClient(create_app(settings), base_url="http://127.0.0.1") as other:
        from sqlmodel import Session as DbSession

        with DbSession(other.app.state.engine) as session:  # type: ignore[attr-defined]
            headers = factories.bearer(
                factories.make_token(session, factories.make_user(session, "experimenter"))
            )
        imported = other.post(
            "/api/studies/import?mode=data",
            files={"bundle": ("demo-bundle.zip", bundle, "application/zip")},
            headers=headers,
        )
        assert imported.status_code == 201, imported.text
        assert imported.json()["slug"] == "demo" and imported.json()["participants_enrolled"] == 20
        again = other.get("/api/studies/demo/statistics", headers=headers).json()
    assert again == json.loads(members(bundle)["statistics.json"])


def test_protocol_mode_makes_an_empty_study_with_the_same_protocol(
    client: TestClient, bundle: bytes, experimenter_headers: dict[str, str]
) -> None:
    response = client.post(
        "/api/studies/import?mode=protocol&slug=replication",
        content=bundle,
        headers={**experimenter_headers, "Content-Type": "application/zip"},
    )
    assert response.status_code == 201, response.text
    body = response.json()
    assert body["participants_enrolled"] == 0 and not body["frozen"]
    sha = client.get("/api/studies/replication/protocol", headers=experimenter_headers).json()
    assert sha["sha256"] == json.loads(members(bundle)["manifest.json"])["protocol_sha256"]


def _import(client: TestClient, data: bytes, headers: dict[str, str], query: str = "mode=data"):  # type: ignore[no-untyped-def]
    return client.post(
        f"/api/studies/import?{query}&slug=copy",
        content=data,
        headers={**headers, "Content-Type": "application/zip"},
    )


def test_unsafe_and_damaged_bundles_are_refused(
    client: TestClient,
    db: Session,
    bundle: bytes,
    experimenter_headers: dict[str, str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    files = members(bundle)
    cases = {
        "zip slip": (rezip({**files, "../outside.txt": b"x"}), 422, "outside it"),
        "absolute": (rezip({**files, "/etc/cron.d/x": b"x"}), 422, "outside it"),
        "not a zip": (b"PK but not really", 422, "not a zip"),
        "missing": (
            rezip({k: v for k, v in files.items() if k != "data/answers.csv"}),
            422,
            "no data/answers.csv",
        ),
        "altered": (
            rezip({**files, "data/answers.csv": files["data/answers.csv"][:-40]}),
            422,
            "does not match its SHA-256",
        ),
        "corrupt csv": (
            rezip(resigned(files, "data/trials.csv", b'\x00\xff"unterminated\n')),
            422,
            "trials.csv",
        ),
    }
    protocol = json.loads(files["protocol.json"])
    protocol["protocol"]["target_participants"] = 99
    cases["protocol changed"] = (
        rezip(resigned(files, "protocol.json", json.dumps(protocol).encode())),
        422,
        "protocol was changed",
    )
    for name, (data, status, message) in cases.items():
        response = _import(client, data, experimenter_headers)
        assert response.status_code == status, (name, response.text)
        assert message in response.json()["detail"], (name, response.json())
    assert db.exec(__import__("sqlmodel").select(Study).where(Study.slug == "copy")).first() is None

    monkeypatch.setattr(bundle_service, "MAX_MEMBER_BYTES", 10_000)
    too_big = _import(client, bundle, experimenter_headers)
    assert too_big.status_code == 413 and "over the limit" in too_big.json()["detail"]


def test_slug_collision_and_roles(
    client: TestClient,
    bundle: bytes,
    experimenter_headers: dict[str, str],
    viewer_headers: dict[str, str],
) -> None:
    taken = client.post(
        "/api/studies/import?mode=protocol",
        content=bundle,
        headers={**experimenter_headers, "Content-Type": "application/zip"},
    )
    assert taken.status_code == 409 and "slug=another-slug" in taken.json()["detail"]
    refused = _import(client, bundle, viewer_headers)
    assert refused.status_code == 403
    empty = client.post(
        "/api/studies/import", headers={**experimenter_headers, "Content-Type": "application/zip"}
    )
    assert empty.status_code == 422 and "no body" in empty.json()["detail"]
