"""Reviews of data-quality flags: what they refuse, what they audit, and what the filters keep.

The demo study has one fast questionnaire (SYN-018's TDP block, 0.44 s per item): excluding it
must give exactly the statistics of the same frames with that response deleted by hand, and
the numbers a reader can check with pingouin and a mean.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pandas as pd
import pingouin as pg
import pytest
from sqlmodel import Session, col, select

from analysis import frames as tidy
from app.errors import InvalidInput, NotFound
from app.models import AuditEvent, QualityFlagReview, Response, Role, Study, User
from app.services import quality_reviews
from app.services.demo import DEMO_SLUG
from app.services.exports import iter_dataset_frames
from app.services.frame_loader import load_study_frames
from app.services.statistics import statistics_of_frames, study_statistics_for
from app.services.studies import get_study
from app.services.study_filters import filter_frames
from tests import factories


@pytest.fixture
def database_url(demo_database_url: str) -> str:
    """Every test here reads the demo study: a copy of one loaded once per test process."""
    return demo_database_url


@pytest.fixture
def demo(db: Session) -> Study:
    return get_study(db, DEMO_SLUG)  # 20 synthetic participants written through the models


@pytest.fixture
def reviewer(db: Session) -> User:
    return factories.make_user(db, Role.experimenter)


def _fast_flag(db: Session, study: Study) -> quality_reviews.QualityFlag:
    flags = quality_reviews.flags_with_reviews(db, study)
    return next(f for f in flags if f.kind == "fast_response")


def _without_response(frames: Any, response_id: int) -> Any:
    """The frames as if the response (and its answers) had never been stored."""
    responses = frames.responses[frames.responses["response_id"] != response_id]
    return dataclasses.replace(
        frames,
        answers=frames.answers[frames.answers["response_id"] != response_id],
        responses=responses,
        trials=tidy.trials_with_scores(frames.trials, responses, factors=frames.factors),
    )


def test_an_exclusion_changes_what_filter_frames_keeps(
    db: Session, demo: Study, reviewer: User
) -> None:
    flag = _fast_flag(db, demo)
    response_id = int(flag.entity)
    before, _ = filter_frames(load_study_frames(db, demo))
    assert response_id in set(before.responses["response_id"])

    # Acknowledged without exclusion: nothing leaves the analysis.
    quality_reviews.review_flag(db, demo, flag.kind, flag.entity, "seen", False, reviewer)
    kept, account = filter_frames(load_study_frames(db, demo))
    assert response_id in set(kept.responses["response_id"])
    assert account["removed"]["excluded_by_review"]["n"] == 0

    # Excluded: the response and its answers go, its block's trials lose their scores.
    quality_reviews.review_flag(
        db, demo, flag.kind, flag.entity, "tapped through, said so", True, reviewer
    )
    frames = load_study_frames(db, demo)
    after, account = filter_frames(frames)
    assert response_id not in set(after.responses["response_id"])
    assert response_id not in set(after.answers["response_id"])
    assert len(after.responses) == len(before.responses) - 1
    block = before.responses.loc[before.responses["response_id"] == response_id].iloc[0]
    trials = after.trials[
        (after.trials["participant"] == block["participant"])
        & (after.trials["block_index"] == block["block_index"])
    ]
    assert len(trials) and trials["warmth_norm"].isna().all()
    excluded = account["removed"]["excluded_by_review"]
    assert excluded["n"] == 1 and excluded["responses"] == [response_id]
    assert excluded["reasons"] == [
        {"response_id": response_id, "kind": "fast_response", "reason": "tapped through, said so"}
    ]
    # The exclusion holds whatever exclude_flagged says; include_excluded brings it back.
    assert response_id not in set(
        filter_frames(frames, exclude_flagged=False)[0].responses["response_id"]
    )
    back, account = filter_frames(frames, include_excluded=True)
    assert response_id in set(back.responses["response_id"])
    assert account["removed"]["excluded_by_review"]["n"] == 0
    assert account["removed"]["excluded_by_review"]["reasons"]  # the decision still shows

    # Withdrawn: back in the analysis.
    quality_reviews.withdraw_review(db, demo, flag.kind, flag.entity, reviewer)
    again, _ = filter_frames(load_study_frames(db, demo))
    assert response_id in set(again.responses["response_id"])


def test_statistics_with_an_excluded_response_equal_those_without_it(
    db: Session, demo: Study, reviewer: User
) -> None:
    flag = _fast_flag(db, demo)
    response_id = int(flag.entity)
    everything, _ = filter_frames(load_study_frames(db, demo))
    quality_reviews.review_flag(db, demo, flag.kind, flag.entity, "tapped through", True, reviewer)

    reviewed = study_statistics_for(db, demo)
    deleted = statistics_of_frames(_without_response(everything, response_id))
    for key in ("n", "reliability", "table_1", "rm_anova", "table_2", "table_3", "mixed_models"):
        assert reviewed[key] == deleted[key], key
    assert reviewed["n"]["responses"] == everything.responses.shape[0] - 1
    assert reviewed["filters"]["removed"]["excluded_by_review"]["reviews"] == (
        f"/api/studies/{demo.slug}/quality-flags"
    )

    # Cronbach's alpha of warmth over the 99 remaining responses: pingouin 0.5+
    # cronbach_alpha on the response x item matrix (listwise), as docs/statistics.md defines it.
    answers = everything.answers[
        (everything.answers["response_id"] != response_id)
        & (everything.answers["factor"] == "warmth")
    ]
    matrix = answers.pivot(index="response_id", columns="item", values="value").dropna()
    expected_alpha, _ = pg.cronbach_alpha(data=matrix)
    warmth = next(a for a in reviewed["reliability"]["alpha"] if a["factor"] == "warmth")
    assert warmth["n_responses"] == 99
    assert warmth["alpha"] == pytest.approx(expected_alpha, abs=1e-12)

    # Table II: the TDP warmth mean by hand, over the 19 participants whose TDP block is left.
    rest = everything.responses[
        (everything.responses["response_id"] != response_id)
        & (everything.responses["condition"] == flag.condition)
    ]
    by_hand = rest.groupby("participant")["warmth_norm"].mean()
    row = next(
        r
        for r in reviewed["table_2"]
        if r["metric"] == "warmth_norm" and r["condition"] == flag.condition
    )
    assert row["n"] == 19 == len(by_hand)
    assert row["mean"] == pytest.approx(float(np.mean(by_hand)), abs=1e-12)


def test_a_review_is_audited_with_before_and_after_and_replaced(
    db: Session, demo: Study, reviewer: User
) -> None:
    flag = _fast_flag(db, demo)
    quality_reviews.review_flag(db, demo, flag.kind, flag.entity, "first look", False, reviewer)
    quality_reviews.review_flag(db, demo, flag.kind, flag.entity, "  excluded  ", True, reviewer)
    rows = quality_reviews.reviews_of_study(db, demo)
    assert [(r.reason, r.exclude) for r in rows] == [("excluded", True)]
    events = list(
        db.exec(
            select(AuditEvent)
            .where(AuditEvent.entity_type == "quality_flag")
            .order_by(col(AuditEvent.id))
        )
    )
    assert [e.action for e in events] == ["quality_flag.review", "quality_flag.review"]
    assert events[0].before is None and events[0].after["reason"] == "first look"
    assert events[1].before["reason"] == "first look" and events[1].after["exclude"] is True
    assert events[1].entity_id == f"fast_response/{flag.entity}"
    assert events[1].actor == f"user:{reviewer.username}"

    listed = _fast_flag(db, demo)
    assert listed.review is not None and listed.review.reviewed_by == reviewer.username
    assert listed.review.exclude is True

    quality_reviews.withdraw_review(db, demo, flag.kind, flag.entity, reviewer)
    assert quality_reviews.reviews_of_study(db, demo) == []
    last = db.exec(select(AuditEvent).order_by(col(AuditEvent.id).desc())).first()
    assert last is not None and last.action == "quality_flag.withdraw"
    assert last.before is not None and last.before["reason"] == "excluded" and last.after is None


def test_refusals_say_what_to_do(db: Session, demo: Study, reviewer: User) -> None:
    flag = _fast_flag(db, demo)
    trial_flag = next(
        f for f in quality_reviews.flags_with_reviews(db, demo) if f.kind == "aborted_trial"
    )
    with pytest.raises(InvalidInput, match="Unknown flag kind 'careless'"):
        quality_reviews.review_flag(db, demo, "careless", flag.entity, "x", False, reviewer)
    with pytest.raises(InvalidInput, match="Give a reason"):
        quality_reviews.review_flag(db, demo, flag.kind, flag.entity, "   ", False, reviewer)
    with pytest.raises(InvalidInput, match="under 2000"):
        quality_reviews.review_flag(db, demo, flag.kind, flag.entity, "x" * 2001, False, reviewer)
    with pytest.raises(InvalidInput, match="only questionnaire responses"):
        quality_reviews.review_flag(
            db, demo, trial_flag.kind, trial_flag.entity, "robot stopped", True, reviewer
        )
    with pytest.raises(NotFound, match="raise no straightlining flag for '88'"):
        quality_reviews.review_flag(db, demo, "straightlining", "88", "x", True, reviewer)
    with pytest.raises(NotFound, match="no review to withdraw"):
        quality_reviews.withdraw_review(db, demo, flag.kind, flag.entity, reviewer)
    assert db.exec(select(QualityFlagReview)).all() == []

    # A trial flag is acknowledged (not excluded): it is stored, the trial stays.
    quality_reviews.review_flag(
        db, demo, trial_flag.kind, trial_flag.entity, "robot e-stop", False, reviewer
    )
    assert [r.kind for r in quality_reviews.reviews_of_study(db, demo)] == ["aborted_trial"]


def test_a_review_of_a_flag_the_data_no_longer_raise_is_listed_and_still_excludes(
    db: Session, demo: Study, reviewer: User
) -> None:
    flag = _fast_flag(db, demo)
    quality_reviews.review_flag(db, demo, flag.kind, flag.entity, "tapped through", True, reviewer)
    response = db.get(Response, int(flag.entity))
    assert response is not None
    response.total_time_s = 120.0  # the recorded time corrected: no longer too fast
    db.add(response)
    db.commit()
    listed = [f for f in quality_reviews.flags_with_reviews(db, demo) if f.entity == flag.entity]
    assert [(f.kind, f.current, f.reason) for f in listed] == [("fast_response", False, None)]
    # The analyst's decision stands until withdrawn.
    kept, _ = filter_frames(load_study_frames(db, demo))
    assert int(flag.entity) not in set(kept.responses["response_id"])
    # It can no longer be re-reviewed, only withdrawn.
    with pytest.raises(NotFound):
        quality_reviews.review_flag(db, demo, flag.kind, flag.entity, "again", True, reviewer)
    quality_reviews.withdraw_review(db, demo, flag.kind, flag.entity, reviewer)


def test_the_exports_carry_the_review(db: Session, demo: Study, reviewer: User) -> None:
    flag = _fast_flag(db, demo)
    quality_reviews.review_flag(db, demo, flag.kind, flag.entity, "tapped through", True, reviewer)
    flags = pd.concat(list(iter_dataset_frames(db, demo, "quality-flags")))
    row = flags[(flags["kind"] == flag.kind) & (flags["entity"] == flag.entity)].iloc[0]
    assert bool(row["reviewed"]) and bool(row["excluded"])
    assert row["review_reason"] == "tapped through"
    assert row["reviewed_by"] == reviewer.username
    assert pd.notna(row["reviewed_at"])
    others = flags[flags["entity"] != flag.entity]
    assert not others["reviewed"].any() and others["review_reason"].isna().all()

    responses = pd.concat(list(iter_dataset_frames(db, demo, "responses")))
    excluded = responses.loc[responses["excluded_by_review"].astype(bool), "response_id"]
    assert list(excluded) == [int(flag.entity)]
    # Cells leave the excluded response out, as the statistics do.
    cells = pd.concat(list(iter_dataset_frames(db, demo, "cells")))
    cell = cells[
        (cells["participant"] == flag.participant) & (cells["condition"] == flag.condition)
    ]
    assert list(cell["n_responses"]) == [0]
