"""Stored factor scores: what each response stored when its answers were written or corrected
equals a full recomputation from the raw answers, whatever happened to the study in between;
so do the results page's descriptive figures (Table II, Fig. 3, the counts) built from them."""

from __future__ import annotations

import math
import random
from typing import Any

import pandas as pd
import pytest
from sqlmodel import Session, col, select

from analysis.scoring import factor_scores, one_response_scores
from app.instruments import item_factor_map, load_instrument, reverse_keyed_items
from app.models import (
    ResponseScore,
)
from app.models.questionnaire import CorrectionCreate, ResponseSubmit
from app.services import response_scores
from app.services.frame_loader import load_study_frames
from app.services.quality_reviews import flag_table, review_flag
from app.services.questionnaires import correct_answer, submit_response, tablet_state
from app.services.results import (
    RESULTS_CACHE,
    TRIAL_SIDE_CACHE,
    ResultFilters,
    cached_trial_side,
    compute_results_view,
    descriptive_view,
    results_view,
)
from app.services.statistics import (
    descriptive_statistics_of_frames,
    filter_frames,
    filtered_statistics,
)
from tests import factories
from tests.support import study_changes
from tests.support.waiting import wait_until

#: Stored and recomputed means may differ only by floating-point rounding; counts not at all.
TOLERANCE = 1e-12
OPERATIONS_PER_SEQUENCE = 10
DESCRIPTIVE_KEYS = (
    "conditions",
    "robot_conditions",
    "human_conditions",
    "factors",
    "metrics",
    "n",
    "sample",
    "table_2",
)
FILTERS: tuple[dict[str, Any], ...] = ({}, {"include_aborted": True}, {"include_excluded": True})


def assert_same(stored: Any, recomputed: Any, where: str) -> None:
    """Equal documents: numbers within :data:`TOLERANCE` (NaN equals NaN), the rest exact
    (integers, so every count, compare with ``==``)."""
    if isinstance(recomputed, dict):
        assert isinstance(stored, dict) and stored.keys() == recomputed.keys(), where
        for key in recomputed:
            assert_same(stored[key], recomputed[key], f"{where}.{key}")
    elif isinstance(recomputed, list | tuple):
        assert isinstance(stored, list | tuple) and len(stored) == len(recomputed), where
        for index, (a, b) in enumerate(zip(stored, recomputed, strict=True)):
            assert_same(a, b, f"{where}[{index}]")
    elif isinstance(recomputed, float):
        assert isinstance(stored, float), where
        if math.isnan(recomputed):
            assert math.isnan(stored), where
        else:
            assert stored == pytest.approx(recomputed, rel=0, abs=TOLERANCE), where
    else:
        assert stored == recomputed, where


class StudyUnderChange(study_changes.StudyUnderChange):
    """The changes the tablets, the experimenter and the reviewers make."""

    slug_prefix = "scores"

    def __init__(self, db: Session, rng: random.Random) -> None:
        super().__init__(db, rng)
        self.rosas = [item.id for item in load_instrument("rosas").items]

    def add_someone(self) -> str:
        return self.submit_by_tablet()

    def submit(self, *, on_paper: bool) -> str:
        """A new visit whose first questionnaire arrives from the tablet (or on paper): random
        values, sometimes too fast (a flag a reviewer can exclude), sometimes no total time."""
        visit = factories.visit_awaiting_questionnaire(self.db, self.study)
        due = tablet_state(self.db, study=self.study, visit=visit)["questionnaire"]
        fast = self.rng.random() < 0.4
        answers = [
            {
                "item": item,
                "value": self.rng.randint(1, 9),
                "time_ms": self.rng.randint(50, 300) if fast else self.rng.randint(800, 9000),
            }
            for item in self.rosas
        ]
        total = None if self.rng.random() < 0.5 else sum(a["time_ms"] for a in answers) / 1000
        submission = ResponseSubmit(
            client_id=due["client_id"],
            block_id=due["block_id"],
            instrument="rosas",
            version="1",
            answers=answers,
            total_time_s=total,
        )
        response, created = submit_response(
            self.db,
            study=self.study,
            visit=visit,
            submission=submission,
            entered_by=self.actor if on_paper else None,
        )
        assert created
        return f"{'paper' if on_paper else 'tablet'} response {response.id}"

    def submit_by_tablet(self) -> str:
        return self.submit(on_paper=False)

    def submit_on_paper(self) -> str:
        return self.submit(on_paper=True)

    def exclude_by_review(self) -> str:
        flags = flag_table(self.db, self.study)
        fast = flags[flags["kind"] == "fast_response"]
        if fast.empty:
            return self.submit_by_tablet()
        entity = str(self.rng.choice(list(fast["entity"])))
        review_flag(
            self.db,
            self.study,
            "fast_response",
            entity,
            reason="answered without reading",
            exclude=True,
            actor=self.actor,
        )
        return f"exclude response {entity}"

    def unscored_response(self) -> str:
        """A response written past the services (as an old server did): no stored row, so the
        loader scores it from its answers."""
        visit = factories.visit_awaiting_questionnaire(self.db, self.study)
        block = factories.first_block(self.db, visit)
        values = {item: self.rng.randint(1, 9) for item in self.rosas}
        response = factories.make_response(self.db, self.study, visit, block, values)
        return f"unscored response {response.id}"

    def random_change(self) -> str:
        change = self.rng.choice(
            [
                self.submit_by_tablet,
                self.submit_on_paper,
                self.correct_an_answer,
                self.correct_an_answer,
                self.withdraw,
                self.exclude_by_review,
                self.unscored_response,
            ]
        )
        return change()


def assert_stored_equal_recomputed(
    db: Session,
    changing: StudyUnderChange,
    where: str,
    filters_to_check: tuple[dict[str, Any], ...] = FILTERS,
) -> None:
    """The responses from stored scores == scored from every answer now; the descriptive
    statistics from them (and the cached trial side) == those of the frames recomputed from
    the raw rows (every answer scored, every summary's lists decoded), under each of
    ``filters_to_check``."""
    study = changing.study
    stored = load_study_frames(db, study, with_answers=False, robot_lists=False, stored_scores=True)
    full = load_study_frames(db, study, robot_lists=True)
    assert stored.responses["response_id"].tolist() == full.responses["response_id"].tolist()
    assert stored.responses["n_items"].tolist() == full.responses["n_items"].tolist()
    pd.testing.assert_frame_equal(
        stored.responses, full.responses, check_exact=False, rtol=0, atol=TOLERANCE, obj=where
    )
    cached = load_study_frames(
        db,
        study,
        with_answers=False,
        robot_lists=False,
        stored_scores=True,
        trial_side=cached_trial_side(db, study),
    )
    for filters in filters_to_check:
        descriptive = descriptive_statistics_of_frames(filter_frames(cached, **filters)[0])
        recomputed = descriptive_statistics_of_frames(filter_frames(full, **filters)[0])
        assert_same(descriptive, recomputed, f"{filters} after {where}")


def assert_descriptives_are_those_of_the_statistics(
    db: Session, changing: StudyUnderChange, where: str
) -> None:
    """The descriptive part equals the same keys of the whole statistics document recomputed
    from the raw rows, and the document from stored numbers equals that one (each whole
    document costs seconds: computed once per sequence)."""
    cached = load_study_frames(
        db,
        changing.study,
        with_answers=False,
        robot_lists=False,
        stored_scores=True,
        trial_side=cached_trial_side(db, changing.study),
    )
    descriptive = descriptive_statistics_of_frames(filter_frames(cached)[0])
    recomputed, _ = filtered_statistics(db, changing.study, from_raw_rows=True)
    for key in DESCRIPTIVE_KEYS:
        assert_same(descriptive[key], recomputed[key], f"{key} after {where}")
    from_stored, _ = filtered_statistics(db, changing.study)
    assert_same(from_stored, recomputed, f"statistics after {where}")


@pytest.mark.parametrize("seed", [11, 12, 13])
def test_stored_scores_and_descriptives_equal_a_full_recomputation(db: Session, seed: int) -> None:
    TRIAL_SIDE_CACHE.clear()
    rng = random.Random(seed)
    changing = StudyUnderChange(db, rng)
    history = ["writing the study in bulk"]
    assert_stored_equal_recomputed(db, changing, history[0])
    for step in range(OPERATIONS_PER_SEQUENCE):
        history.append(changing.random_change())
        # The frames after every change, under one filter in turn (each filter is checked
        # after a third of the changes), and under every filter after the last.
        one_filter = (FILTERS[step % len(FILTERS)],)
        assert_stored_equal_recomputed(db, changing, "; ".join(history), one_filter)
    assert_stored_equal_recomputed(db, changing, "; ".join(history))
    # The stored path was taken for most responses, not the fallback for every one.
    ids = [r.id for r in changing.responses()]
    stored = db.exec(select(ResponseScore).where(col(ResponseScore.response_id).in_(ids))).all()
    assert len(stored) >= len(ids) - OPERATIONS_PER_SEQUENCE
    assert_descriptives_are_those_of_the_statistics(db, changing, "; ".join(history))


def test_one_response_scores_equal_factor_scores_of_its_answers() -> None:
    # By hand: RoSAS is 1..9; reverse keying maps 9 -> 1; a skipped item is left out.
    items = {"a": "warmth", "b": "warmth", "c": "discomfort", "d": "discomfort"}
    scores = one_response_scores(
        {"a": 9, "b": 6, "c": 9, "d": None}, items, 1, 9, reverse_items=["c"]
    )
    assert scores == {
        "warmth": 7.5,
        "discomfort": 1.0,
        "warmth_norm": 0.8125,
        "discomfort_norm": 0.0,
    }
    assert one_response_scores({"a": 3}, items, 1, 9)["discomfort"] is None
    # Against the pandas scorer the statistics use, on random responses of every instrument.
    rng = random.Random(5)
    for instrument_id in ("rosas", "godspeed"):
        instrument = load_instrument(instrument_id)
        factors = item_factor_map(instrument)
        reverse = reverse_keyed_items(instrument)
        low, high = instrument.scale.min, instrument.scale.max
        for _ in range(20):
            values = {i: rng.choice([None, *range(low, high + 1)]) for i in factors}
            answered = [(i, v) for i, v in values.items() if v is not None]
            if not answered:
                continue
            frame = pd.DataFrame(
                {
                    "response_id": 1,
                    "item": [i for i, _ in answered],
                    "value": [float(v) for _, v in answered],
                }
            )
            expected = factor_scores(
                frame, factors, scale_min=low, scale_max=high, reverse_items=reverse
            )
            got = one_response_scores(values, factors, low, high, reverse_items=reverse)
            for row in expected.itertuples():
                for column, value in (
                    (row.factor, row.score),
                    (f"{row.factor}_norm", row.score_norm),
                ):
                    if math.isnan(value):
                        assert got[column] is None
                    else:
                        assert got[column] == value  # integers: the same sums, exactly


def test_a_correction_rescores_and_a_stale_row_is_not_read(db: Session) -> None:
    changing = StudyUnderChange(db, random.Random(3))
    response = changing.responses()[0]
    before = db.get(ResponseScore, response.id)
    assert before is not None and before.corrections_through == 0
    changing.rng = random.Random(4)
    correct_answer(
        db,
        study=changing.study,
        response=response,
        correction=CorrectionCreate(item=response.item_order[0], value=1, reason="typo"),
        actor=changing.actor,
    )
    db.expire_all()
    after = db.get(ResponseScore, response.id)
    assert after is not None and after.corrections_through > 0
    # A row that missed a correction (written by an older server) is not trusted.
    after.corrections_through = 0
    after.scores = {"warmth": 99.0}
    db.add(after)
    db.commit()
    frame, unscored = response_scores.stored_scores(db, changing.study.id, ["warmth"])
    assert response.id in unscored and response.id not in set(frame["response_id"])
    assert_stored_equal_recomputed(db, changing, "a stale row")


def test_the_first_view_after_a_change_has_fresh_descriptives_and_updating_inference(
    db: Session,
) -> None:
    changing = StudyUnderChange(db, random.Random(8))
    RESULTS_CACHE.clear()
    first = results_view(db, changing.study, ResultFilters(), allow_stale=True)
    assert first["stale"] is False and first["updating"] == []
    changing.submit_by_tablet()
    view = results_view(db, changing.study, ResultFilters(), allow_stale=True)
    # At once: the counts, Table II, the sample and Fig. 3 of the new data...
    assert view["stale"] is True
    assert view["n"]["responses"] == first["n"]["responses"] + 1
    assert (
        "tables.table-2" not in view["updating"] and "figures.factor_means" not in view["updating"]
    )
    # ...the tests, models and reliability from before, marked as updating.
    assert {"tables.rm-anova", "tables.alpha", "tables.mixed-models", "quality_counts"} <= set(
        view["updating"]
    )
    assert view["tables"]["rm-anova"] == first["tables"]["rm-anova"]
    assert view["inference_generated_at"] == first["generated_at"]

    def refreshed() -> dict[str, Any] | None:
        again = results_view(db, changing.study, ResultFilters(), allow_stale=True)
        return None if again["stale"] else again

    done = wait_until(refreshed, timeout_s=60, what="the background refresh", interval_s=0.1)
    assert done["updating"] == []
    # The fresh parts equal those of the view computed from scratch on the same data.
    RESULTS_CACHE.clear()
    TRIAL_SIDE_CACHE.clear()
    scratch = compute_results_view(db, changing.study, ResultFilters())
    assert view["n"] == scratch["n"] == done["n"]
    for section in ("table-2", "sample"):
        assert view["tables"][section] == scratch["tables"][section]
    for name in ("factor_means", "metric_means"):
        assert_same(view["figures"][name], scratch["figures"][name], name)
    assert descriptive_view(db, changing.study, ResultFilters())["n"] == scratch["n"]
