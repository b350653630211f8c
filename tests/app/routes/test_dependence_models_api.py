"""The dependence-model API: fit (422 with the reason), list, the artefact, predictions."""

from __future__ import annotations

import json

from fastapi.testclient import TestClient
from sqlmodel import Session

from analysis.dependence import DependenceModel
from analysis.synthetic import synthetic_study
from app.services.frame_writer import write_synthetic_study
from tests import factories

CARTON = ["SNL", "TDP", "CADRL", "MB", "HH"]


def test_fit_list_download_and_predict(
    client: TestClient,
    db: Session,
    viewer_headers: dict[str, str],
    experimenter_headers: dict[str, str],
) -> None:
    body = {"slug": "bench", "name": "Carton methods", "conditions": CARTON}
    assert client.post("/api/benchmarks", json=body, headers=experimenter_headers).is_success
    url = "/api/benchmarks/bench/dependence-models"
    fit = {"measures": ["warmth_norm"], "cross_validation": ["leave_one_study_out"]}
    # No measured member yet: refused with the reason.
    refused = client.post(url, json=fit, headers=experimenter_headers)
    assert refused.status_code == 422 and "no measured member" in refused.json()["detail"]
    for slug, seed in (("lab-a", 1), ("lab-b", 2)):
        study = factories.make_carton_study(db, slug=slug)
        write_synthetic_study(db, study=study, generated=synthetic_study(5, seed=seed))
        added = client.post(
            "/api/benchmarks/bench/studies", json={"study": slug}, headers=experimenter_headers
        )
        assert added.status_code == 201, added.text
    assert client.post(url, json=fit, headers=viewer_headers).status_code == 403
    created = client.post(url, json=fit, headers=experimenter_headers)
    assert created.status_code == 201, created.text
    (model,) = created.json()
    assert (model["measure"], model["version"], model["benchmark"]) == ("warmth_norm", 1, "bench")
    assert model["label"].startswith("predicted from robot metrics (model rosas-from-metrics v1")

    listed = client.get(url, headers=viewer_headers).json()
    assert [m["id"] for m in listed] == [model["id"]]
    artefact = client.get(f"/api/dependence-models/{model['id']}", headers=viewer_headers)
    assert artefact.status_code == 200
    assert "attachment" in artefact.headers["content-disposition"]
    document = json.loads(artefact.content)
    assert document["training"]["data_sha256"] == model["training_sha256"]
    assert DependenceModel.from_json(artefact.text).factor == "warmth_norm"
    missing = client.get("/api/dependence-models/999999", headers=viewer_headers)
    assert missing.status_code == 404

    predicted = client.get(
        f"/api/benchmarks/bench/predictions?model={model['id']}", headers=viewer_headers
    ).json()
    # No simulation member: a labelled, empty table.
    assert predicted["model"]["id"] == model["id"] and predicted["rows"] == []
    assert predicted["label"] == model["label"]
    # Ids a database cannot hold are refused by the API, not passed on (PostgreSQL's integer).
    for bad in ("0", str(2**63)):
        assert client.get(f"/api/dependence-models/{bad}", headers=viewer_headers).status_code == (
            422
        )
        refused_id = client.get(
            f"/api/benchmarks/bench/predictions?model={bad}", headers=viewer_headers
        )
        assert refused_id.status_code == 422
