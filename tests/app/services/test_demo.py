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
    # The benchmark beside the demo study has its own test below (it costs seconds).
    study = load_demo_study(db, with_benchmark=False)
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
    assert load_demo_study(db, with_benchmark=True) is None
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


def test_demo_ships_a_benchmark_with_replication_and_predictions(db: Session) -> None:
    """`make run` shows a benchmark with a leaderboard, a replication report and predicted
    scores at once: an imported replication, a simulation study and fitted models."""
    from app.services import benchmarks, dependence_models
    from app.services.demo import (
        BENCHMARK_SLUG,
        REPLICATION_PARTICIPANTS,
        REPLICATION_SLUG,
        SIMULATION_SLUG,
    )

    demo = load_demo_study(db, with_benchmark=True)
    assert demo is not None
    benchmark = benchmarks.get_benchmark(db, BENCHMARK_SLUG)
    public = benchmarks.benchmark_public(db, benchmark)
    assert [(m.study, m.replication_of) for m in public.members] == [
        (DEMO_SLUG, None),
        (REPLICATION_SLUG, DEMO_SLUG),
        (SIMULATION_SLUG, None),
    ]
    replication = db.exec(select(Study).where(Study.slug == REPLICATION_SLUG)).one()
    # Imported through the bundle path: its responses say so, its participants are synthetic.
    sources = set(db.exec(select(Response.source).where(Response.study_id == replication.id)))
    assert sources == {"import"}
    people = db.exec(select(Participant).where(Participant.study_id == replication.id)).all()
    assert len(people) == REPLICATION_PARTICIPANTS and all(p.synthetic for p in people)

    document, _ = benchmarks.benchmark_comparison(db, benchmark, measures=["warmth_norm"])
    assert [m["study"] for m in document["members"]] == [DEMO_SLUG, REPLICATION_SLUG]
    methods = document["leaderboard"][0]["methods"]
    assert {m["condition"] for m in methods} == {"SNL", "TDP", "CADRL", "MB", "HH"}
    assert all(m["studies"] == 2 for m in methods)

    report = benchmarks.replication_report(db, benchmark)
    (pair,) = report["replications"]
    assert (pair["original"], pair["replication"]) == (DEMO_SLUG, REPLICATION_SLUG)
    assert pair["effects"] and sum(pair["summary"].values()) == len(pair["effects"])

    models = dependence_models.list_dependence_models(db, benchmark)
    assert sorted(m.measure for m in models) == [
        "competence_norm",
        "discomfort_norm",
        "warmth_norm",
    ]
    predictions = dependence_models.benchmark_predictions(db, benchmark)
    assert predictions["label"].startswith("predicted from robot metrics (model ")
    rows = predictions["rows"]
    assert {(r["study"], r["condition"]) for r in rows} == {
        (SIMULATION_SLUG, c) for c in ("SNL", "TDP", "CADRL", "MB")
    }
    assert len(rows) == 4 * 3 and all(r["pi_low"] < r["predicted"] < r["pi_high"] for r in rows)
