"""A study's statistics are computed once per filters and version of its data: the JSON, the
report and the results page of the same data share them; any change of the data, or other
filters, computes them again; each caller gets a document of its own."""

from __future__ import annotations

from sqlmodel import Session

from app.services.results import ResultFilters, compute_results_view
from app.services.statistics import (
    STATISTICS_CACHE,
    filtered_statistics,
    study_report,
    study_statistics_for,
)
from tests import factories


def test_the_statistics_are_computed_once_per_version_of_the_study(db: Session) -> None:
    data = factories.make_small_study(db)
    computed = STATISTICS_CACHE.misses  # the cache counts over the whole test process
    first = study_statistics_for(db, data.study)
    study_report(db, data.study, "latex")
    compute_results_view(db, data.study, ResultFilters())  # the results page's filters
    assert STATISTICS_CACHE.misses == computed + 1
    again = study_statistics_for(db, data.study)
    assert again == first and again is not first
    again["n"]["participants"] = -1  # the caller's own copy: the next one is untouched
    assert study_statistics_for(db, data.study)["n"] == first["n"]
    assert STATISTICS_CACHE.misses == computed + 1

    study_statistics_for(db, data.study, scenario="perpendicular")  # other filters
    assert STATISTICS_CACHE.misses == computed + 2
    other = factories.make_study(db)
    factories.enrol(db, other)  # another study's change keeps this one's
    study_statistics_for(db, data.study)
    assert STATISTICS_CACHE.misses == computed + 2

    factories.enrol(db, data.study)  # this study's data changed
    changed = study_statistics_for(db, data.study)
    assert STATISTICS_CACHE.misses == computed + 3
    assert changed["n"]["participants"] == first["n"]["participants"] + 1

    # The full recomputation from raw rows is never served from the cache.
    filtered_statistics(db, data.study, from_raw_rows=True)
    assert STATISTICS_CACHE.misses == computed + 3
