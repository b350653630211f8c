"""GET /api/studies/{slug}/statistics: JSON, the offline HTML report, LaTeX, who may read."""

from __future__ import annotations

import re

from fastapi.testclient import TestClient
from sqlmodel import Session

from tests import factories


def test_viewer_reads_the_json(
    client: TestClient, db: Session, viewer_headers: dict[str, str]
) -> None:
    data = factories.make_small_study(db)
    response = client.get(f"/api/studies/{data.study.slug}/statistics", headers=viewer_headers)
    assert response.status_code == 200, response.text
    body = response.json()
    assert body["schema"] == "hcbench.statistics/1"
    assert {"table_1", "rm_anova", "table_2", "table_3", "planning", "filters"} <= set(body)
    assert body["conditions"] == ["SNL", "TDP", "CADRL", "MB", "HH"]


def test_filters_arrive_as_query_parameters(
    client: TestClient, db: Session, viewer_headers: dict[str, str]
) -> None:
    data = factories.make_small_study(db)
    url = f"/api/studies/{data.study.slug}/statistics"
    body = client.get(
        url,
        params={"scenario": "coinciding", "exclude_flagged": "true", "include_aborted": "true"},
        headers=viewer_headers,
    ).json()
    assert body["filters"]["scenario"] == "coinciding"
    assert body["filters"]["exclude_flagged"] is True and body["n"]["trials"] == 2
    unknown = client.get(url, params={"scenario": "nowhere"}, headers=viewer_headers)
    assert unknown.status_code == 422
    assert "Unknown scenario 'nowhere'" in unknown.json()["detail"]


def test_html_report_is_self_contained(
    client: TestClient, db: Session, viewer_headers: dict[str, str]
) -> None:
    data = factories.make_small_study(db)
    response = client.get(
        f"/api/studies/{data.study.slug}/statistics?format=html", headers=viewer_headers
    )
    assert response.status_code == 200
    assert response.headers["content-type"].startswith("text/html")
    page = response.text
    sha = client.get(f"/api/studies/{data.study.slug}/protocol", headers=viewer_headers)
    assert "Table I: one-way ANOVA" in page and sha.json()["sha256"] in page
    assert "<script" in page and not re.search(r"<script[^>]+src=", page)
    csp = response.headers["content-security-policy"]
    assert "default-src 'none'" in csp and "connect-src" not in csp


def test_latex_has_the_six_tables(
    client: TestClient, db: Session, viewer_headers: dict[str, str]
) -> None:
    data = factories.make_small_study(db)
    response = client.get(
        f"/api/studies/{data.study.slug}/statistics?format=latex", headers=viewer_headers
    )
    assert response.status_code == 200
    # reliability, Tables I-III, rm-ANOVA, mixed models
    assert response.text.count(r"\begin{table}") == 6
    assert r"\label{tab:mixed-models}" in response.text
    assert r"\label{tab:descriptives}" in response.text
    assert r"\label{tab:reliability}" in response.text


def test_errors_say_what_to_do(
    client: TestClient, db: Session, viewer_headers: dict[str, str]
) -> None:
    study = factories.make_carton_study(db)
    assert client.get("/api/studies/nope/statistics").status_code == 401
    missing = client.get("/api/studies/nope/statistics", headers=viewer_headers)
    assert missing.status_code == 404 and "GET /api/studies" in missing.json()["detail"]
    wrong = client.get(f"/api/studies/{study.slug}/statistics?format=pdf", headers=viewer_headers)
    assert wrong.status_code == 422 and "format" in wrong.json()["detail"]
