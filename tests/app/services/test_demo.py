"""The demo study: synthetic participants written through the models, read back by the loader."""

from __future__ import annotations

import pytest
from sqlmodel import Session, select

from analysis.statistics import study_statistics
from analysis.synthetic import HH_TARGETS, PAPER_TABLE_II, synthetic_study
from app.errors import Conflict
from app.models import Participant, Response, RobotSummary, Study
from app.services.demo import DEMO_PARTICIPANTS, DEMO_SEED, DEMO_SLUG, load_demo_study
from app.services.frame_loader import load_study_frames
from app.services.frame_writer import SYNTHETIC_ROBOT_ID, write_study_frames
from app.services.statistics import study_statistics_for


@pytest.fixture
def demo(db: Session) -> Study:
    study = load_demo_study(db)
    assert study is not None
    return study


def test_demo_means_are_the_papers_table_ii(db: Session, demo: Study) -> None:
    result = study_statistics_for(db, demo)
    means = {(r["metric"], r["condition"]): r["mean"] for r in result["table_2"]}
    # Reference: Okunevich et al., Table II (per-method means of the normalised RoSAS factors
    # and the robot-centered metrics), as analysis.synthetic.PAPER_TABLE_II transcribes it; HH
    # has no column there, HH_TARGETS are documented in docs/statistics.md.
    targets = {**PAPER_TABLE_II, "HH": HH_TARGETS}
    checked = 0
    for condition, columns in targets.items():
        for column, target in columns.items():
            assert means[(column, condition)] == pytest.approx(target, abs=0.03), (
                condition,
                column,
            )
            checked += 1
    assert checked == 4 * 9 + 4
    assert result["n"]["participants"] == DEMO_PARTICIPANTS and result["synthetic"] is True


def test_demo_read_back_gives_the_generators_statistics(db: Session, demo: Study) -> None:
    """What the writer stores, the loader returns: every table equals the one computed on the
    generator's own frames (trial ids differ, so the quality flags are compared by kind)."""
    reference = synthetic_study(DEMO_PARTICIPANTS, seed=DEMO_SEED)
    expected = study_statistics(
        reference.answers,
        reference.responses,
        reference.trials,
        reference.participants,
        instrument_factors=reference.instrument_factors,
        condition_order=["SNL", "TDP", "CADRL", "MB", "HH"],
    )
    got = study_statistics_for(db, demo)
    for key, value in expected.items():
        if key != "quality":
            assert got[key] == value, key
    assert got["quality"]["counts"] == expected["quality"]["counts"]


def test_demo_is_marked_synthetic_everywhere(db: Session, demo: Study) -> None:
    participants = db.exec(select(Participant).where(Participant.study_id == demo.id)).all()
    assert len(participants) == 20 and all(p.synthetic for p in participants)
    assert all(p.code.startswith("SYN-") for p in participants)
    sources = set(db.exec(select(Response.source).where(Response.study_id == demo.id)))
    assert sources == {"synthetic"}
    robots = set(db.exec(select(RobotSummary.robot_id).where(RobotSummary.study_id == demo.id)))
    assert robots == {SYNTHETIC_ROBOT_ID}
    frames = load_study_frames(db, demo)
    assert frames.synthetic and all(f.attrs["synthetic"] for f in frames.frames().values())
    assert demo.slug == DEMO_SLUG and demo.frozen_at is not None


def test_demo_is_loaded_once(db: Session, demo: Study) -> None:
    assert load_demo_study(db) is None
    count = len(db.exec(select(Participant).where(Participant.study_id == demo.id)).all())
    assert count == 20


def test_the_writer_refuses_a_study_with_participants_and_unknown_codes(
    db: Session, demo: Study
) -> None:
    data = synthetic_study(2, seed=1)
    frames = dict(
        answers=data.answers,
        trials=data.trials,
        participants=data.participants,
        robot_baselines=data.robot_baselines,
    )
    with pytest.raises(Conflict, match="already has participants"):
        write_study_frames(db, study=demo, **frames)
    from app.errors import InvalidInput
    from tests import factories

    other = factories.make_carton_study(db)
    renamed = data.trials.assign(condition=data.trials["condition"].replace({"SNL": "XYZ"}))
    with pytest.raises(InvalidInput, match=r"conditions \['XYZ'\]"):
        write_study_frames(db, study=other, **{**frames, "trials": renamed})
