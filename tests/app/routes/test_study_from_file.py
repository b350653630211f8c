"""POST /api/studies/from-file: a study from an uploaded protocol file, JSON or YAML."""

from __future__ import annotations

import json

import pytest
import yaml
from fastapi.testclient import TestClient
from sqlmodel import Session, select

from app.models import AuditEvent, Study
from app.services.protocols import load_template

TEMPLATE = load_template("carton-task")


def upload(
    client: TestClient,
    headers: dict[str, str],
    *,
    slug: str,
    filename: str,
    content: str | bytes,
    name: str | None = None,
):  # type: ignore[no-untyped-def]
    fields = {"slug": slug, **({"name": name} if name else {})}
    return client.post(
        "/api/studies/from-file",
        data=fields,
        files={"protocol": (filename, content, "application/octet-stream")},
        headers=headers,
    )


@pytest.mark.parametrize(
    ("filename", "dump"),
    [
        ("carton.yaml", lambda doc: yaml.safe_dump(doc, sort_keys=False)),
        ("carton.yml", lambda doc: yaml.safe_dump(doc)),
        ("carton.json", lambda doc: json.dumps(doc)),
        # The export wrapper, as GET /api/studies/{slug}/protocol?format=yaml writes it.
        ("export.yaml", lambda doc: yaml.safe_dump({"sha256": "x", "protocol": doc})),
    ],
)
def test_a_protocol_file_creates_the_study_with_that_protocol(
    client: TestClient, db: Session, experimenter_headers: dict[str, str], filename, dump
) -> None:  # type: ignore[no-untyped-def]
    response = upload(
        client,
        experimenter_headers,
        slug="from-file",
        filename=filename,
        content=dump(TEMPLATE.document()),
    )
    assert response.status_code == 201, response.text
    assert response.json()["slug"] == "from-file"
    exported = client.get("/api/studies/from-file/protocol", headers=experimenter_headers).json()
    assert exported["sha256"] == TEMPLATE.sha256()
    study = db.exec(select(Study).where(Study.slug == "from-file")).one()
    audit = db.exec(select(AuditEvent).where(AuditEvent.study_id == study.id)).all()
    assert [event.action for event in audit] == ["study.create"]


def test_a_name_given_with_the_file_replaces_the_protocols(
    client: TestClient, experimenter_headers: dict[str, str]
) -> None:
    response = upload(
        client,
        experimenter_headers,
        slug="renamed",
        filename="p.yaml",
        content=yaml.safe_dump(TEMPLATE.document()),
        name="Renamed pilot",
    )
    assert response.status_code == 201, response.text
    assert response.json()["name"] == "Renamed pilot"


@pytest.mark.parametrize(
    ("slug", "filename", "content", "expected"),
    [
        ("broken", "p.yaml", "name: [unclosed\n", "Protocol document is not valid YAML"),
        ("broken", "p.json", '{"name": ', "Protocol document is not valid JSON"),
        ("broken", "p.yaml", "- just\n- a list\n", "expected a JSON/YAML object"),
        ("broken", "p.yaml", "name: only a name\n", "Invalid protocol:"),
        ("broken", "p.yaml", b"\xff\xfe", "not UTF-8"),
        ("a", "p.yaml", yaml.safe_dump(TEMPLATE.document()), "slug: use 2-64 lowercase"),
    ],
)
def test_a_bad_file_or_slug_is_a_422_that_says_why_and_creates_nothing(
    client: TestClient,
    db: Session,
    experimenter_headers: dict[str, str],
    slug: str,
    filename: str,
    content: str | bytes,
    expected: str,
) -> None:
    response = upload(client, experimenter_headers, slug=slug, filename=filename, content=content)
    assert response.status_code == 422, response.text
    assert expected in response.json()["detail"]
    assert db.exec(select(Study).where(Study.slug == slug)).first() is None


def test_a_taken_slug_is_a_409(client: TestClient, experimenter_headers: dict[str, str]) -> None:
    content = yaml.safe_dump(TEMPLATE.document())
    first = upload(client, experimenter_headers, slug="twice", filename="p.yaml", content=content)
    assert first.status_code == 201
    again = upload(client, experimenter_headers, slug="twice", filename="p.yaml", content=content)
    assert again.status_code == 409
    assert "already exists" in again.json()["detail"]


def test_a_viewer_cannot_create_a_study_from_a_file(
    client: TestClient, db: Session, viewer_headers: dict[str, str]
) -> None:
    content = yaml.safe_dump(TEMPLATE.document())
    response = upload(client, viewer_headers, slug="viewer", filename="p.yaml", content=content)
    assert response.status_code == 403
    assert db.exec(select(Study).where(Study.slug == "viewer")).first() is None
