"""The Data and exports page in Chromium: every download is the API's, the report follows the
filters, a bundle imports as a new study, and a viewer downloads but cannot import.

One server for the module (the demo study of `hcbench setup`); each test writes only studies of
its own slugs.
"""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path
from typing import Any

import pandas as pd
import pytest
from playwright.sync_api import expect

from app.services.exports import DATASETS, FORMATS
from tests.browser.conftest import (
    LiveServer,
    create_users,
    new_page,
    no_horizontal_scroll,
    sign_in,
    sign_in_as,
)

pytestmark = [pytest.mark.browser, pytest.mark.slow]

#: Generous: the machine runs other suites; a bundle is built and read in seconds.
SLOW_MS = 90_000
PASSWORD = "a-long-enough-password"


def download(page, testid: str) -> tuple[bytes, Any]:  # type: ignore[no-untyped-def]
    """Click the page's link and return the downloaded bytes and the download."""
    with page.expect_download(timeout=SLOW_MS) as info:
        page.get_by_test_id(testid).click()
    file = info.value
    assert file.failure() is None, file.failure()
    return Path(file.path()).read_bytes(), file


def import_through_page(page, bundle: Path | dict[str, Any], mode: str, slug: str) -> None:  # type: ignore[no-untyped-def]
    form = page.get_by_test_id("import-form")
    form.get_by_test_id("import-file").set_input_files(bundle)
    form.get_by_test_id(f"import-mode-{mode}").check()
    form.get_by_test_id("import-slug").fill(slug)
    with page.expect_response(lambda r: "/api/studies/import" in r.url, timeout=SLOW_MS):
        form.get_by_test_id("import-submit").click()


def test_admin_downloads_everything_and_imports_the_bundle(
    browser, server: LiveServer, api: Any, tmp_path: Path, artifacts_dir: Path
) -> None:  # type: ignore[no-untyped-def]
    context, page = new_page(browser, accept_downloads=True)
    sign_in(page, server)
    page.goto(f"{server.url}/studies/demo")
    page.get_by_test_id("data-link").click()
    page.wait_for_url(f"{server.url}/studies/demo/data")
    expect(page.get_by_role("heading", name="Data & exports")).to_be_visible()
    assert no_horizontal_scroll(page), "the data page scrolls sideways at 1366x768"
    page.screenshot(path=str(artifacts_dir / "page-data-1366x768.png"), full_page=True)

    # Datasets and the codebook: what the page downloads is what the API sends.
    csv, file = download(page, "export-trials-csv")
    assert file.suggested_filename == "demo-trials.csv"
    assert csv == api.get("/api/studies/demo/export/trials.csv").content
    assert csv.startswith(b'"trial_id","participant",')
    parquet, _ = download(page, "export-responses-parquet")
    from_page = pd.read_parquet(io.BytesIO(parquet))
    from_api = pd.read_parquet(
        io.BytesIO(api.get("/api/studies/demo/export/responses.parquet").content)
    )
    assert len(from_page) > 0
    pd.testing.assert_frame_equal(from_page, from_api)
    participants, _ = download(page, "export-participants-json")
    assert json.loads(participants) == api.get("/api/studies/demo/export/participants.json").json()
    assert len(json.loads(participants)) == 20
    codebook, _ = download(page, "codebook-json")
    assert json.loads(codebook) == api.get("/api/studies/demo/export/codebook.json").json()

    # A filter goes into every report link and into the page's address.
    page.get_by_test_id("filter-scenario").select_option("perpendicular")
    page.get_by_test_id("filter-exclude_flagged").check()
    filtered = "scenario=perpendicular&exclude_flagged=true"
    expect(page.get_by_test_id("report-latex")).to_have_attribute(
        "href", f"/api/studies/demo/statistics?{filtered}&format=latex"
    )
    assert page.url == f"{server.url}/studies/demo/data?{filtered}"
    latex, file = download(page, "report-latex")
    assert file.suggested_filename == "demo-statistics-perpendicular-exclude-flagged.tex"
    assert filtered in file.url
    expected = api.get(f"/api/studies/demo/statistics?{filtered}&format=latex").text
    unfiltered = api.get("/api/studies/demo/statistics?format=latex").text
    assert latex.decode() == expected != unfiltered
    statistics, _ = download(page, "report-json")
    applied = json.loads(statistics)["filters"]
    assert applied["scenario"] == "perpendicular" and applied["exclude_flagged"] is True
    html, file = download(page, "report-html")
    assert filtered in file.url and b"<html" in html[:2000].lower()

    # The filters survive a reload (they are in the address).
    page.reload()
    expect(page.get_by_test_id("filter-scenario")).to_have_value("perpendicular")
    expect(page.get_by_test_id("filter-exclude_flagged")).to_be_checked()
    expect(page.get_by_test_id("filter-include_aborted")).not_to_be_checked()
    expect(page.get_by_test_id("report-html")).to_have_attribute(
        "href", f"/api/studies/demo/statistics?{filtered}&format=html"
    )

    # The bundle, imported back: the protocol only, then with its data.
    bundle_bytes, file = download(page, "bundle-link")
    bundle = tmp_path / file.suggested_filename
    bundle.write_bytes(bundle_bytes)
    with zipfile.ZipFile(bundle) as archive:
        assert json.loads(archive.read("manifest.json"))["study"]["slug"] == "demo"

    import_through_page(page, bundle, "protocol", "demo-protocol-copy")
    result = page.get_by_test_id("import-result")
    expect(result).to_contain_text("demo-protocol-copy")
    expect(result).to_contain_text("protocol only")
    page.get_by_test_id("imported-study-link").click()
    page.wait_for_url(f"{server.url}/studies/demo-protocol-copy")
    copy = api.get("/api/studies/demo-protocol-copy").json()
    assert copy["participants_enrolled"] == 0
    demo = api.get("/api/studies/demo").json()
    assert [c["code"] for c in copy["conditions"]] == [c["code"] for c in demo["conditions"]]

    page.goto(f"{server.url}/studies/demo/data")
    import_through_page(page, bundle, "data", "demo-data-copy")
    expect(page.get_by_test_id("import-result")).to_contain_text("with 20 participants")
    assert len(api.get("/api/studies/demo-data-copy/participants").json()) == 20

    # Refusals, in the API's words, next to what was wrong.
    import_through_page(page, bundle, "data", "demo-data-copy")
    slug_error = page.locator("#import-slug-error")
    expect(slug_error).to_contain_text("A study with slug 'demo-data-copy' exists already")
    expect(page.get_by_test_id("import-result")).to_be_hidden()
    not_a_bundle = {"name": "notes.txt", "mimeType": "text/plain", "buffer": b"not a zip"}
    import_through_page(page, not_a_bundle, "protocol", "demo-notes")
    expect(slug_error).to_be_hidden()
    expect(page.locator("#import-file-error")).to_contain_text("The upload is not a zip file")
    page.get_by_test_id("import-form").screenshot(path=str(artifacts_dir / "page-data-refusal.png"))
    assert api.get("/api/studies/demo-notes").status_code == 404
    assert page.errors == []
    context.close()


def test_viewer_downloads_but_cannot_import(browser, server: LiveServer, api: Any) -> None:  # type: ignore[no-untyped-def]
    create_users(api, {"data-viewer": "viewer"}, PASSWORD)
    context, page = new_page(browser, accept_downloads=True)
    sign_in_as(page, server, "data-viewer", PASSWORD)
    page.goto(f"{server.url}/studies/demo/data")
    allocation, _ = download(page, "export-allocation-csv")
    assert allocation == api.get("/api/studies/demo/export/allocation.csv").content
    codebook, _ = download(page, "codebook-csv")
    assert codebook == api.get("/api/studies/demo/export/codebook.csv").content
    expect(page.get_by_test_id("import-needs-role")).to_be_visible()
    expect(page.get_by_test_id("import-form")).to_have_count(0)

    # The server refuses the viewer's import anyway (the page's cookie and CSRF token).
    refused = page.evaluate(
        """async () => {
          const csrf = document.querySelector('meta[name="csrf-token"]').content;
          const r = await fetch('/api/studies/import?mode=protocol&slug=viewer-copy', {
            method: 'POST', body: new Uint8Array([80, 75, 5, 6]), credentials: 'same-origin',
            headers: {'Content-Type': 'application/zip', 'X-CSRF-Token': csrf,
                      Accept: 'application/json'}});
          return {status: r.status, body: await r.json()};
        }"""
    )
    assert refused["status"] == 403, refused
    assert "experimenter" in refused["body"]["detail"]
    assert api.get("/api/studies/viewer-copy").status_code == 404
    assert page.errors == []
    context.close()

    # An experimenter sees the import form.
    create_users(api, {"data-experimenter": "experimenter"}, PASSWORD)
    context, page = new_page(browser, accept_downloads=True)
    sign_in_as(page, server, "data-experimenter", PASSWORD)
    page.goto(f"{server.url}/studies/demo/data")
    expect(page.get_by_test_id("import-form")).to_be_visible()
    context.close()


def test_page_fits_a_1920x1080_screen(browser, server: LiveServer, artifacts_dir: Path) -> None:  # type: ignore[no-untyped-def]
    context, page = new_page(browser, 1920, 1080, accept_downloads=True)
    sign_in(page, server)
    page.goto(f"{server.url}/studies/demo/data?scenario=coinciding")
    expect(page.get_by_test_id("datasets")).to_be_visible()
    expect(page.get_by_test_id("import-form")).to_be_visible()
    expect(page.get_by_test_id("filter-scenario")).to_have_value("coinciding")
    assert no_horizontal_scroll(page), "the data page scrolls sideways at 1920x1080"
    page.screenshot(path=str(artifacts_dir / "page-data-1920x1080.png"), full_page=True)
    # Every dataset of the registry has its three links, side by side on one line.
    rows = page.locator("[data-testid=datasets] tbody tr")
    assert rows.count() > 10
    heights = page.eval_on_selector_all(
        "[data-testid=datasets] tbody tr", "rows => rows.map(r => r.getBoundingClientRect().height)"
    )
    assert max(heights) < 60, heights
    # Every dataset of the export registry, in its order, in every format; and each link answers
    # with the page's own cookie (the CSV, the cheapest to ask for every one).
    assert rows.evaluate_all("rows => rows.map(r => r.dataset.dataset)") == list(DATASETS)
    for name in DATASETS:
        for fmt in FORMATS:
            expect(page.get_by_test_id(f"export-{name}-{fmt}")).to_have_attribute(
                "href", f"/api/studies/demo/export/{name}.{fmt}"
            )
        answer = page.request.get(f"{server.url}/api/studies/demo/export/{name}.csv")
        assert answer.status == 200, (name, answer.status, answer.text()[:200])
    assert page.errors == []
    context.close()
