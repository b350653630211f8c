"""Dependence models of a benchmark: fit, store, version, predict for simulation studies."""

from __future__ import annotations

import json
from dataclasses import dataclass

import pandas as pd
import pytest
from sqlmodel import Session

from analysis.dependence import DependenceModel, fit_dependence, training_data_hash
from analysis.synthetic import synthetic_study
from app.errors import Conflict, InvalidInput, NotFound
from app.models import Study
from app.models.benchmark import (
    Benchmark,
    BenchmarkCreate,
    BenchmarkStudyAdd,
    DependenceModelFit,
)
from app.models.participant import ParticipantCreate
from app.models.study import StudyCreate
from app.services import benchmarks, dependence_models as service
from app.services.frame_writer import write_simulation_runs, write_synthetic_study
from app.services.participants import enrol_participant
from app.services.studies import DEFAULT_TEMPLATE, create_study, study_public
from tests import factories

CARTON = ["SNL", "TDP", "CADRL", "MB", "HH"]
# Leave-one-study-out only: leave-one-participant-out is tested in tests/analysis and costs a
# refit per participant.
FAST = {"cross_validation": ["leave_one_study_out"]}


@dataclass
class World:
    benchmark: Benchmark
    lab_a: Study
    lab_b: Study
    simulation: Study


def _simulation(db: Session, slug: str = "sim", seed: int = 5) -> Study:
    study = create_study(
        db,
        study_create=StudyCreate(slug=slug, template=DEFAULT_TEMPLATE, kind="simulation"),
        actor=None,
    )
    generated = synthetic_study(2, seed=seed, n_aborted_trials=0)
    trials = generated.trials
    runs = trials[(trials["condition_kind"] == "robot") & (trials["status"] == "completed")]
    write_simulation_runs(
        db, study=study, runs=runs, robot_baselines=generated.robot_baselines, synthetic=True
    )
    return study


def _add(db: Session, benchmark: Benchmark, study: Study, **fields: object) -> None:
    benchmarks.add_study(
        db,
        benchmark=benchmark,
        member_add=BenchmarkStudyAdd(study=study.slug, **fields),  # type: ignore[arg-type]
        actor=None,
    )


@pytest.fixture
def world(db: Session) -> World:
    labs = []
    for slug, seed in (("lab-a", 1), ("lab-b", 2)):
        study = factories.make_carton_study(db, slug=slug)
        write_synthetic_study(db, study=study, generated=synthetic_study(6, seed=seed))
        labs.append(study)
    simulation = _simulation(db)
    benchmark = benchmarks.create_benchmark(
        db, benchmark_create=BenchmarkCreate(slug="bench", name="B", conditions=CARTON), actor=None
    )
    for study in (*labs, simulation):
        _add(db, benchmark, study)
    return World(benchmark, labs[0], labs[1], simulation)


def test_fit_stores_one_versioned_artefact_per_factor(db: Session, world: World) -> None:
    first = service.fit_dependence_models(
        db, benchmark=world.benchmark, fit=DependenceModelFit(**FAST), actor=None
    )
    assert [r.measure for r in first] == ["warmth_norm", "competence_norm", "discomfort_norm"]
    assert {r.version for r in first} == {1}
    again = service.fit_dependence_models(
        db,
        benchmark=world.benchmark,
        fit=DependenceModelFit(measures=["warmth_norm"], **FAST),
        actor=None,
    )
    other = service.fit_dependence_models(
        db,
        benchmark=world.benchmark,
        fit=DependenceModelFit(name="other", measures=["warmth_norm"], **FAST),
        actor=None,
    )
    assert (again[0].version, other[0].version) == (2, 1)
    listed = service.list_dependence_models(db, world.benchmark)
    assert [r.id for r in listed][:2] == [other[0].id, again[0].id]  # newest first
    stored = service.get_dependence_model(db, first[0].id)  # type: ignore[arg-type]
    model = DependenceModel.from_json(stored.artefact)
    assert model.factor == "warmth_norm" and model.training["studies"] == ["lab-a", "lab-b"]
    assert stored.skill["mixed"]["leave_one_study_out"]["r2"] == pytest.approx(
        model.skill["mixed"]["leave_one_study_out"]["r2"]
    )
    assert service.model_label(stored).startswith(
        "predicted from robot metrics (model rosas-from-metrics v1, skill R^2 "
    ) and service.model_label(stored).endswith(" LOSO)")
    with pytest.raises(NotFound):
        service.get_dependence_model(db, 10_000)


def test_artefact_hash_is_the_training_frames_hash(db: Session, world: World) -> None:
    """The stored hash is analysis.dependence's hash of the measured members' cells, and the
    artefact is what fit_dependence gives on those cells (independently of the server)."""
    (row,) = service.fit_dependence_models(
        db,
        benchmark=world.benchmark,
        fit=DependenceModelFit(measures=["competence_norm"], **FAST),
        actor=None,
    )
    cells = service.training_cells(db, world.benchmark)
    assert set(cells["study"]) == {"lab-a", "lab-b"}  # the simulation is not training data
    columns = ["study", "participant", "competence_norm", *service.DEFAULT_METRICS]
    expected = training_data_hash(cells.dropna(subset=columns), columns)
    assert row.training_sha256 == expected
    assert json.loads(row.artefact)["training"]["data_sha256"] == expected
    direct = fit_dependence(
        cells, "competence_norm", service.DEFAULT_METRICS, cross_validation=["leave_one_study_out"]
    )
    stored = service.dependence_model_of(row)
    assert stored.mixed["coefficients"] == pytest.approx(direct.mixed["coefficients"])


def test_predictions_are_the_models_predict_on_the_runs_metrics(db: Session, world: World) -> None:
    rows = service.fit_dependence_models(
        db, benchmark=world.benchmark, fit=DependenceModelFit(**FAST), actor=None
    )
    document = service.benchmark_predictions(db, world.benchmark)
    assert document["model"] is None and len(document["models"]) == 3
    assert document["label"].startswith("predicted from robot metrics (model rosas-from-metrics")
    runs = service.simulation_runs(db, world.simulation)
    # 2 invented pedestrians x 2 scenarios per robot condition; R_extra_h needs a participant.
    assert runs.groupby("condition").size().to_dict() == {
        c: 4 for c in ("CADRL", "MB", "SNL", "TDP")
    }
    assert runs["R_extra_h"].isna().all() and runs["R_extra_r"].notna().all()
    by_id = {r.id: service.dependence_model_of(r) for r in rows}
    assert len(document["rows"]) == 4 * 3
    for row in document["rows"]:
        model = by_id[row["model_id"]]
        mine = runs[runs["condition"] == row["condition"]]
        means = mine[model.metrics].mean().to_frame().T
        expected = model.predict(means, interval="mean").iloc[0]
        assert row["study"] == "sim" and row["measure"] == model.factor
        assert row["runs"] == 4
        assert (row["predicted"], row["pi_low"], row["pi_high"]) == pytest.approx(
            (expected["predicted"], expected["pi_low"], expected["pi_high"]), rel=1e-12
        )
        assert row["pi_low"] < row["predicted"] < row["pi_high"]
    one = service.benchmark_predictions(db, world.benchmark, model_id=rows[0].id)
    assert one["model"]["id"] == rows[0].id and {r["measure"] for r in one["rows"]} == {
        "warmth_norm"
    }
    assert one["label"] == service.model_label(rows[0])


def test_no_model_gives_no_rows(db: Session, world: World) -> None:
    document = service.benchmark_predictions(db, world.benchmark)
    assert document["rows"] == [] and document["model"] is None


def test_the_simulation_study_is_not_in_the_measured_comparison(db: Session, world: World) -> None:
    document, cells = benchmarks.benchmark_comparison(db, world.benchmark, measures=["warmth_norm"])
    assert [m["study"] for m in document["members"]] == ["lab-a", "lab-b"]
    assert document["left_out"] == [{"study": "sim", "reason": benchmarks.SIMULATION_LEFT_OUT}]
    assert set(cells["study"]) == {"lab-a", "lab-b"}
    board = document["leaderboard"][0]["methods"]
    assert all(m["studies"] <= 2 for m in board)


def test_refusals(db: Session, world: World) -> None:
    only_simulation = benchmarks.create_benchmark(
        db,
        benchmark_create=BenchmarkCreate(slug="sim-only", name="S", conditions=CARTON),
        actor=None,
    )
    _add(db, only_simulation, world.simulation)
    with pytest.raises(InvalidInput, match="no measured member study"):
        service.fit_dependence_models(
            db, benchmark=only_simulation, fit=DependenceModelFit(**FAST), actor=None
        )
    with pytest.raises(InvalidInput, match=r"No measure \['trust_norm'\]"):
        service.fit_dependence_models(
            db,
            benchmark=world.benchmark,
            fit=DependenceModelFit(measures=["trust_norm"], **FAST),
            actor=None,
        )
    with pytest.raises(InvalidInput, match="No robot metric"):
        service.fit_dependence_models(
            db,
            benchmark=world.benchmark,
            fit=DependenceModelFit(metrics=["R_fast"], **FAST),
            actor=None,
        )
    # One measured study: leave-one-study-out has nothing to hold out, and analysis's
    # reason reaches the caller.
    single = benchmarks.create_benchmark(
        db, benchmark_create=BenchmarkCreate(slug="one", name="One", conditions=CARTON), actor=None
    )
    _add(db, single, world.lab_a)
    with pytest.raises(InvalidInput, match="leave-one-study-out needs >= 2 studies"):
        service.fit_dependence_models(
            db, benchmark=single, fit=DependenceModelFit(**FAST), actor=None
        )
    # A simulation study replicates nothing and is replicated by nothing.
    other = benchmarks.create_benchmark(
        db, benchmark_create=BenchmarkCreate(slug="other", name="O", conditions=CARTON), actor=None
    )
    _add(db, other, world.lab_a)
    with pytest.raises(InvalidInput, match="simulation study"):
        _add(db, other, world.simulation, replication_of="lab-a")
    _add(db, other, world.simulation)
    with pytest.raises(InvalidInput, match="simulation study"):
        _add(db, other, world.lab_b, replication_of="sim")
    # Runs without participants go into a simulation study only.
    generated = synthetic_study(1, seed=3)
    with pytest.raises(InvalidInput, match="participants study"):
        write_simulation_runs(
            db, study=world.lab_a, runs=generated.trials, robot_baselines=generated.robot_baselines
        )
    human = generated.trials[generated.trials["condition"] == "HH"]
    with pytest.raises(InvalidInput, match=r"human conditions \['HH'\]"):
        write_simulation_runs(
            db,
            study=_simulation(db, slug="sim-2", seed=9),
            runs=human,
            robot_baselines=generated.robot_baselines.iloc[:0],
        )


def test_simulation_runs_are_no_participants_trials(db: Session, world: World) -> None:
    """The runs have no visit: the study's frames (and so its statistics) have no trials."""
    from app.services.frame_loader import load_study_frames

    frames = load_study_frames(db, world.simulation, with_answers=False)
    assert len(frames.participants) == 0 and len(frames.trials) == 0
    assert len(frames.robot_baselines) > 0
    assert isinstance(service.simulation_runs(db, world.lab_a), pd.DataFrame)
    assert len(service.simulation_runs(db, world.lab_a)) == 0


def test_a_simulation_study_enrols_nobody_and_says_its_kind(db: Session) -> None:
    study = _simulation(db, slug="sim-kind")
    with pytest.raises(Conflict, match="is a simulation study: it has robot runs only"):
        enrol_participant(
            db, study=study, participant_create=ParticipantCreate(consent_given=True), actor=None
        )
    assert study_public(db, study).kind == "simulation"
    assert study_public(db, factories.make_carton_study(db, slug="measured")).kind == (
        "participants"
    )
