"""The benchmarks API: roles, refusals as 409/422 with their reason, the three formats."""

from __future__ import annotations

import csv
import io

from fastapi.testclient import TestClient
from sqlmodel import Session

from analysis.synthetic import synthetic_study
from app.services.frame_loader import protocol_sha256
from app.services.frame_writer import write_synthetic_study
from tests import factories

CARTON = ["SNL", "TDP", "CADRL", "MB", "HH"]


def create(client: TestClient, headers: dict[str, str], **fields: object) -> dict[str, object]:
    body = {"slug": "bench", "name": "Carton methods", "conditions": CARTON, **fields}
    response = client.post("/api/benchmarks", json=body, headers=headers)
    assert response.status_code == 201, response.text
    return response.json()


def test_viewers_read_experimenters_create_and_edit(
    client: TestClient,
    db: Session,
    viewer_headers: dict[str, str],
    experimenter_headers: dict[str, str],
) -> None:
    body = {"slug": "bench", "name": "Carton methods", "conditions": CARTON}
    denied = client.post("/api/benchmarks", json=body, headers=viewer_headers)
    assert denied.status_code == 403 and "experimenter role" in denied.json()["detail"]
    assert client.get("/api/benchmarks").status_code == 401
    created = create(client, experimenter_headers)
    assert created["members"] == [] and created["conditions"] == CARTON
    assert created["created_by"] is not None

    study = factories.make_study(db, slug="lab-a")
    url = "/api/benchmarks/bench/studies"
    denied = client.post(url, json={"study": "lab-a"}, headers=viewer_headers)
    assert denied.status_code == 403
    added = client.post(url, json={"study": "lab-a"}, headers=experimenter_headers)
    assert added.status_code == 201, added.text
    (member,) = added.json()["members"]
    assert member["protocol_sha256"] == protocol_sha256(study)

    listed = client.get("/api/benchmarks", headers=viewer_headers).json()
    assert [b["slug"] for b in listed] == ["bench"]
    one = client.get("/api/benchmarks/bench", headers=viewer_headers).json()
    assert [m["study"] for m in one["members"]] == ["lab-a"]
    assert client.get("/api/benchmarks/nope", headers=viewer_headers).status_code == 404

    gone = client.delete(f"{url}/lab-a", headers=viewer_headers)
    assert gone.status_code == 403
    gone = client.delete(f"{url}/lab-a", headers=experimenter_headers)
    assert gone.status_code == 200 and gone.json()["members"] == []


def test_refusals_carry_their_reason(
    client: TestClient, db: Session, experimenter_headers: dict[str, str]
) -> None:
    create(client, experimenter_headers, conditions=["SNL", "MB"])
    url = "/api/benchmarks/bench/studies"
    factories.make_study(db, slug="lab-a")
    taken = client.post(
        "/api/benchmarks",
        json={"slug": "bench", "name": "x", "conditions": ["A", "B"]},
        headers=experimenter_headers,
    )
    assert taken.status_code == 409
    unmapped = client.post(url, json={"study": "lab-a"}, headers=experimenter_headers)
    assert unmapped.status_code == 422
    assert unmapped.json()["detail"].startswith(
        "Condition ['TDP', 'CADRL', 'HH'] of study 'lab-a' is not one of the benchmark's"
    )
    mapped = {"TDP": None, "CADRL": None, "HH": None}
    ok = client.post(
        url, json={"study": "lab-a", "condition_map": mapped}, headers=experimenter_headers
    )
    assert ok.status_code == 201, ok.text
    twice = client.post(
        url, json={"study": "lab-a", "condition_map": mapped}, headers=experimenter_headers
    )
    assert twice.status_code == 409 and "member of benchmark 'bench' already" in twice.text
    factories.make_study(db, slug="lab-b")
    not_member = client.post(
        url,
        json={"study": "lab-b", "condition_map": mapped, "replication_of": "lab-x"},
        headers=experimenter_headers,
    )
    assert not_member.status_code == 409
    assert "replication_of 'lab-x' is not a member" in not_member.json()["detail"]
    bad_code = client.post(
        url, json={"study": "lab-b", "condition_map": {"9x": "SNL"}}, headers=experimenter_headers
    )
    assert bad_code.status_code == 422
    no_study = client.post(url, json={"study": "lab-zz"}, headers=experimenter_headers)
    assert no_study.status_code == 404
    few = client.post(
        "/api/benchmarks",
        json={"slug": "one", "name": "x", "conditions": ["A"]},
        headers=experimenter_headers,
    )
    assert few.status_code == 422


def test_comparison_in_three_formats_and_the_replication_report(
    client: TestClient,
    db: Session,
    viewer_headers: dict[str, str],
    experimenter_headers: dict[str, str],
) -> None:
    create(client, experimenter_headers)
    for i, slug in enumerate(("lab-a", "lab-b")):
        study = factories.make_study(db, slug=slug)
        write_synthetic_study(db, study=study, generated=synthetic_study(3, seed=70 + i))
        db.commit()
        body = {"study": slug, **({"replication_of": "lab-a"} if slug == "lab-b" else {})}
        added = client.post(
            "/api/benchmarks/bench/studies", json=body, headers=experimenter_headers
        )
        assert added.status_code == 201, added.text

    url = "/api/benchmarks/bench/comparison"
    params = {"measures": "warmth_norm,R_dist"}
    document = client.get(url, params=params, headers=viewer_headers)
    assert document.status_code == 200, document.text
    body = document.json()
    assert [m["measure"] for m in body["models"]] == ["warmth_norm", "R_dist"]
    assert [m["study"] for m in body["members"]] == ["lab-a", "lab-b"]
    assert {row["studies"] for row in body["meta"]} == {2}

    table = client.get(
        url, params={**params, "format": "csv", "table": "emmeans"}, headers=viewer_headers
    )
    assert table.status_code == 200 and table.headers["content-type"].startswith("text/csv")
    rows = list(csv.DictReader(io.StringIO(table.text)))
    assert (
        len(rows) == len(body["emmeans"])
        and float(rows[0]["estimate"]) == body["emmeans"][0]["estimate"]
    )
    latex = client.get(url, params={**params, "format": "latex"}, headers=viewer_headers)
    assert latex.headers["content-type"].startswith("application/x-latex")
    assert r"\label{tab:benchmark-meta}" in latex.text

    for bad, where in (
        ({"studies": "lab-q"}, "not members"),
        ({"measures": "speed"}, "No measure"),
        ({"scenario": "nowhere"}, "has scenario 'nowhere'"),
        ({"format": "csv", "table": "nothing"}, "table"),
    ):
        refused = client.get(url, params=bad, headers=viewer_headers)
        assert refused.status_code == 422 and where in refused.text

    report = client.get("/api/benchmarks/bench/replication", headers=viewer_headers)
    assert report.status_code == 200
    (pair,) = report.json()["replications"]
    assert (pair["original"], pair["replication"]) == ("lab-a", "lab-b")
    assert pair["effects"] and {e["verdict"] for e in pair["effects"]} <= {
        "replicated",
        "inconclusive",
        "inconsistent",
    }
