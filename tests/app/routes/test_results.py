"""The live results page: its data route, the page, the studies page's quality flags, plotly.js."""

from __future__ import annotations

import plotly.graph_objects as go
import pytest
from fastapi.testclient import TestClient
from sqlmodel import Session

from analysis.html_report import html_tables
from app.models import Study
from app.services.demo import DEMO_SLUG
from app.services.studies import get_study
from tests import factories
from tests.support.waiting import wait_until
from tests.support.web import login_with_form


@pytest.fixture
def database_url(demo_database_url: str) -> str:
    """Every test here reads the demo study: a copy of one loaded once per test process."""
    return demo_database_url


@pytest.fixture
def demo(db: Session) -> Study:
    return get_study(db, DEMO_SLUG)  # 20 synthetic participants written through the models


def test_view_has_every_table_and_figure_of_the_statistics(
    client: TestClient, demo, viewer_headers: dict[str, str]
) -> None:  # type: ignore[no-untyped-def]
    view = client.get("/api/studies/demo/results", headers=viewer_headers)
    assert view.status_code == 200, view.text
    body = view.json()
    statistics = client.get("/api/studies/demo/statistics", headers=viewer_headers).json()
    assert body["n"] == statistics["n"] and body["n"]["participants"] == 20
    assert body["synthetic"] is True
    # The tables are the report's own fragments of the same statistics.
    assert body["tables"] == html_tables(statistics)
    assert set(body["figures"]) == {
        "factor_means", "metric_means", "correlations_pearson", "correlations_rm",
    }  # fmt: skip
    # Fig. 3's bars are Table II's normalised means, condition by condition.
    means = {(r["metric"], r["condition"]): r["mean"] for r in statistics["table_2"]}
    warmth = body["figures"]["factor_means"]["data"][0]
    assert warmth["name"] == "Warmth"
    assert warmth["y"] == pytest.approx([means[("warmth_norm", c)] for c in warmth["x"]])
    go.Figure(body["figures"]["metric_means"])  # valid plotly JSON
    assert sum(body["quality_counts"].values()) == len(statistics["quality"]["flags"])


def test_filters_reach_the_statistics(
    client: TestClient, demo, viewer_headers: dict[str, str]
) -> None:  # type: ignore[no-untyped-def]
    everything = client.get("/api/studies/demo/results", headers=viewer_headers).json()
    one = client.get(
        "/api/studies/demo/results", params={"scenario": "coinciding"}, headers=viewer_headers
    ).json()
    assert one["filters"]["scenario"] == "coinciding"
    assert 0 < one["n"]["trials"] < everything["n"]["trials"]
    unknown = client.get(
        "/api/studies/demo/results", params={"scenario": "nowhere"}, headers=viewer_headers
    )
    assert unknown.status_code == 422 and "nowhere" in unknown.json()["detail"]


def test_an_empty_study_has_tables_that_say_so_and_no_figures(
    client: TestClient, db: Session, viewer_headers: dict[str, str]
) -> None:
    study = factories.make_study(db, slug="empty")
    body = client.get(f"/api/studies/{study.slug}/results", headers=viewer_headers).json()
    assert body["n"]["participants"] == 0 and body["figures"] == {}
    assert "No data yet." in body["tables"]["table-2"]


def test_results_need_a_signed_in_user(client: TestClient, demo) -> None:  # type: ignore[no-untyped-def]
    response = client.get("/api/studies/demo/results")
    assert response.status_code == 401
    page = client.get("/studies/demo/results", follow_redirects=False)
    assert page.status_code in (302, 303) and "/login" in page.headers["location"]


def test_pages_link_results_and_show_open_quality_flags(
    client: TestClient, db: Session, demo
) -> None:  # type: ignore[no-untyped-def]
    factories.make_user(db, username="vera", role="viewer")
    login_with_form(client, "vera", factories.DEFAULT_PASSWORD)
    page = client.get("/studies/demo/results")
    assert page.status_code == 200
    assert 'data-slug="demo"' in page.text and "/vendor/plotly-cartesian.min.js?v=" in page.text
    assert '<option value="perpendicular">' in page.text
    studies = client.get("/").text
    flags = client.get("/api/studies/demo/statistics").json()["quality"]["flags"]
    expected = f"{len(flags)} open data-quality flag" if flags else "no data-quality flags"
    assert expected in studies
    overview = client.get("/studies/demo").text
    assert 'href="/studies/demo/results"' in overview and 'data-testid="robots"' in overview


def test_plotly_js_is_the_cartesian_bundle_of_the_installed_version(client: TestClient) -> None:
    import gzip

    import plotly
    from plotly.offline import get_plotlyjs_version

    response = client.get("/vendor/plotly-cartesian.min.js")  # httpx accepts gzip
    assert response.status_code == 200
    assert response.headers["content-type"].startswith("text/javascript")
    assert response.headers["content-encoding"] == "gzip"
    assert response.headers["x-plotly-version"] == plotly.__version__
    script = response.content  # decoded by the client
    assert f"plotly.js (cartesian - minified) v{get_plotlyjs_version()}".encode() in script[:400]
    # A client that takes no gzip gets the same script, uncompressed.
    plain = client.get("/vendor/plotly-cartesian.min.js", headers={"Accept-Encoding": "identity"})
    assert "content-encoding" not in plain.headers and plain.content == script
    assert len(gzip.compress(script)) < len(script) / 2


def test_the_view_is_computed_once_per_version_of_the_data(
    client: TestClient, db: Session, demo, viewer_headers: dict[str, str]
) -> None:  # type: ignore[no-untyped-def]
    from app.services.results import RESULTS_CACHE, data_version

    RESULTS_CACHE.clear()
    misses = RESULTS_CACHE.misses
    first = client.get("/api/studies/demo/results", headers=viewer_headers).json()
    again = client.get("/api/studies/demo/results", headers=viewer_headers).json()
    assert again == first and RESULTS_CACHE.misses == misses + 1

    version = data_version(db)
    factories.enrol(db, demo)  # any change moves the fingerprint...
    assert data_version(db) != version
    changed = client.get("/api/studies/demo/results", headers=viewer_headers).json()
    assert RESULTS_CACHE.misses == misses + 2  # ...and the next view is computed afresh
    assert changed["n"]["participants"] == first["n"]["participants"] + 1


def test_the_live_page_gets_the_previous_view_at_once_while_the_new_one_is_computed(
    db: Session, demo, monkeypatch: pytest.MonkeyPatch
) -> None:  # type: ignore[no-untyped-def]

    from app.services import results
    from app.services.results import RESULTS_CACHE, ResultFilters, results_view

    # Do not wait for the new numbers at all (the page waits up to a second by default).
    monkeypatch.setattr(results, "STALE_AFTER_S", 0.0)
    RESULTS_CACHE.clear()
    first = results_view(db, demo, ResultFilters(), allow_stale=True)
    assert first["stale"] is False  # nothing stored yet: computed now
    factories.enrol(db, demo)
    stale = results_view(db, demo, ResultFilters(), allow_stale=True)
    # At once: the new counts and descriptives over the previous tests, marked as updating.
    assert stale["stale"] is True
    assert stale["n"]["participants"] == first["n"]["participants"] + 1
    assert "tables.table-1" in stale["updating"] and "tables.table-2" not in stale["updating"]
    assert stale["tables"]["table-1"] == first["tables"]["table-1"]
    # Leaving out flagged questionnaires needs their answers: the previous view, all of it.
    flagged = ResultFilters(exclude_flagged=True)
    results_view(db, demo, flagged)
    factories.enrol(db, demo)
    previous = results_view(db, demo, flagged, allow_stale=True)
    assert (
        previous["stale"] is True
        and previous["n"]["participants"] == first["n"]["participants"] + 1
    )
    assert "tables.table-2" in previous["updating"]

    def refreshed() -> dict | None:
        view = results_view(db, demo, ResultFilters(), allow_stale=True)
        return None if view["stale"] else view

    view = wait_until(
        refreshed,
        timeout_s=60,
        what="the background refresh",
        interval_s=0.1,
    )
    assert view["n"]["participants"] == first["n"]["participants"] + 2
    assert view["updating"] == []
    # API clients that do not allow stale numbers always get the current ones.
    factories.enrol(db, demo)
    current = results_view(db, demo, ResultFilters())
    assert current["stale"] is False
    assert current["n"]["participants"] == first["n"]["participants"] + 3
