"""/docs: Swagger UI with its script and styles from this server, nothing from a CDN."""

from __future__ import annotations

import re

from fastapi.testclient import TestClient


def test_the_docs_page_loads_only_this_servers_assets(client: TestClient) -> None:
    page = client.get("/docs")
    assert page.status_code == 200
    assert page.headers["content-type"].startswith("text/html")
    sources = re.findall(r'(?:src|href)="([^"]+)"', page.text)
    assert sorted(s.split("?")[0] for s in sources) == [
        "/static/favicon.svg",
        "/vendor/swagger-ui/swagger-ui-bundle.js",
        "/vendor/swagger-ui/swagger-ui.css",
    ]
    assert "url: '/openapi.json'" in page.text
    # No address of another host anywhere in the page (not even the validator's badge).
    assert re.findall(r"https?://", page.text) == []
    assert '"validatorUrl": null' in page.text


def test_swagger_ui_assets_come_from_the_installed_package(client: TestClient) -> None:
    from swagger_ui_bundle import swagger_ui_path

    script = client.get("/vendor/swagger-ui/swagger-ui-bundle.js")
    assert script.status_code == 200
    assert script.headers["content-type"].startswith("text/javascript")
    assert script.content == (swagger_ui_path / "swagger-ui-bundle.js").read_bytes()
    assert "max-age" in script.headers["cache-control"]
    styles = client.get("/vendor/swagger-ui/swagger-ui.css")
    assert styles.status_code == 200
    assert styles.headers["content-type"].startswith("text/css")


def test_only_the_docs_files_are_served(client: TestClient) -> None:
    for name in ("index.html", "swagger-initializer.js", "..%2F..%2F__init__.py"):
        response = client.get(f"/vendor/swagger-ui/{name}")
        assert response.status_code == 404, name
    assert "swagger-ui-bundle.js" in client.get("/vendor/swagger-ui/index.html").json()["detail"]


def test_redoc_is_off(client: TestClient) -> None:
    assert client.get("/redoc").status_code == 404
