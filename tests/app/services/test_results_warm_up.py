"""`hcbench serve` computes the results of the studies changed last as it starts; a study's
view is kept until that study's data change (a sign-in or another study's answers keep it)."""

from __future__ import annotations

import sqlalchemy as sa
from sqlmodel import Session

from app.services.results import RESULTS_CACHE, ResultFilters, results_view, warm_results_views
from app.services.studies import archive_study
from app.services.users import authenticate
from tests import factories


def test_the_studies_changed_last_are_computed_then_served_from_the_cache(
    engine: sa.Engine, db: Session
) -> None:
    RESULTS_CACHE.clear()
    older = factories.make_study(db)
    factories.enrol(db, older, 2)
    newer = factories.make_study(db)
    factories.enrol(db, newer, 2)
    factories.make_study(db)  # no participants: nothing to show, not computed
    archived = factories.make_study(db)
    factories.enrol(db, archived)
    archive_study(db, study=archived, actor=None)  # changed last, but archived

    computed = RESULTS_CACHE.misses  # the cache counts over the whole test process
    assert warm_results_views(engine, studies=0) == []
    assert RESULTS_CACHE.misses == computed
    assert warm_results_views(engine, studies=1) == [newer.slug]
    assert RESULTS_CACHE.misses == computed + 1
    assert warm_results_views(engine, studies=4) == [newer.slug, older.slug]
    assert RESULTS_CACHE.misses == computed + 2  # the newer study's was kept, not computed

    # What the first experimenter to open the page gets: the view computed at start-up.
    misses, hits = RESULTS_CACHE.misses, RESULTS_CACHE.hits
    view = results_view(db, older, ResultFilters())
    assert (RESULTS_CACHE.misses, RESULTS_CACHE.hits) == (misses, hits + 1)
    assert view["study"] == older.slug and view["n"]["participants"] == 2

    factories.enrol(db, older)  # now the older study is the one changed last
    assert warm_results_views(engine, studies=1) == [older.slug]
    assert results_view(db, older, ResultFilters())["n"]["participants"] == 3


def test_a_sign_in_or_another_studys_change_keeps_the_view(db: Session) -> None:
    shown = factories.make_study(db)
    factories.enrol(db, shown, 2)
    other = factories.make_study(db)
    factories.enrol(db, other)
    user = factories.make_user(db)
    RESULTS_CACHE.clear()
    computed = RESULTS_CACHE.misses  # the cache counts over the whole test process
    results_view(db, shown, ResultFilters())
    assert RESULTS_CACHE.misses == computed + 1

    authenticate(db, username=user.username, password=factories.DEFAULT_PASSWORD)
    factories.enrol(db, other)  # an audit event and a participant, of another study
    assert results_view(db, shown, ResultFilters())["n"]["participants"] == 2
    assert RESULTS_CACHE.misses == computed + 1

    factories.enrol(db, shown)  # this study's data changed: computed afresh
    assert results_view(db, shown, ResultFilters())["n"]["participants"] == 3
    assert RESULTS_CACHE.misses == computed + 2
