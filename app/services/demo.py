"""The demo a new user sees on first start: the carton task with 20 synthetic participants.

Besides the demo study it ships a benchmark (:data:`BENCHMARK_SLUG`) grouping the demo study,
a second study imported from a bundle as another lab would send it, declared a replication
of the demo study (:data:`REPLICATION_SLUG`), and a simulation study with robot runs only
(:data:`SIMULATION_SLUG`); one dependence model per RoSAS factor is fitted on the two measured
studies, so the benchmark shows a leaderboard, a replication report and predicted scores at
once. Everything is synthetic and marked so.
"""

from __future__ import annotations

import io
import tempfile
from pathlib import Path

from sqlmodel import Session, select

from analysis.synthetic import synthetic_study
from app.db import make_engine, upgrade_database
from app.models import Participant, Study
from app.models.benchmark import Benchmark, BenchmarkCreate, BenchmarkStudyAdd, DependenceModelFit
from app.models.study import StudyCreate
from app.services.frame_writer import write_simulation_runs, write_synthetic_study
from app.services.studies import DEFAULT_TEMPLATE, create_study

DEMO_SLUG = "demo"
DEMO_NAME = "Demo: carton task (paper replication)"
DEMO_DESCRIPTION = (
    "SYNTHETIC DATA: 20 invented participants whose condition means are calibrated to the "
    "reference paper's Table II and whose metric-factor correlations to its Table III "
    "(analysis.synthetic). Use it to see what the results look like; enrol real participants "
    "in a study of your own."
)
DEMO_PARTICIPANTS = 20
DEMO_SEED = 7

BENCHMARK_SLUG = "carton-task"
REPLICATION_SLUG = "demo-replication"
REPLICATION_PARTICIPANTS = 12
REPLICATION_SEED = 11
SIMULATION_SLUG = "demo-simulation"
#: Simulated runs per robot condition and scenario (one per invented pedestrian).
SIMULATION_RUNS = 4
SIMULATION_SEED = 23
DEPENDENCE_MODEL_NAME = "rosas-from-metrics"


def load_demo_study(session: Session, *, with_benchmark: bool = False) -> Study | None:
    """Create the demo study and fill it with synthetic data; None if it had data already.

    A demo study that exists without participants (made before demo data existed) is filled.
    ``with_benchmark`` also loads :func:`load_demo_benchmark` (what `hcbench setup` and
    `hcbench demo` ship; seconds of CPU a caller that needs only the study does not spend).
    """
    study = session.exec(select(Study).where(Study.slug == DEMO_SLUG)).first()
    if study is None:
        study = create_study(
            session,
            study_create=StudyCreate(
                slug=DEMO_SLUG,
                name=DEMO_NAME,
                description=DEMO_DESCRIPTION,
                template=DEFAULT_TEMPLATE,
            ),
            actor=None,
        )
    elif session.exec(select(Participant).where(Participant.study_id == study.id)).first():
        return None
    write_synthetic_study(
        session, study=study, generated=synthetic_study(DEMO_PARTICIPANTS, seed=DEMO_SEED)
    )
    if with_benchmark:
        load_demo_benchmark(session, study)
    return study


def _replication_bundle() -> bytes:
    """A bundle of a synthetic replication, made in a scratch database as another lab would."""
    from app.services.bundles import build_bundle

    with tempfile.TemporaryDirectory(prefix="hcbench-demo-") as folder:
        url = f"sqlite:///{Path(folder) / 'lab-b.sqlite'}"
        upgrade_database(url)  # the other lab's database: the schema only through migrations
        engine = make_engine(url)
        try:
            with Session(engine) as scratch:
                study = create_study(
                    scratch,
                    study_create=StudyCreate(
                        slug=REPLICATION_SLUG,
                        name="Demo replication: carton task, a second (synthetic) lab",
                        description="SYNTHETIC DATA: a replication of the demo study by an "
                        "invented second lab, imported from its bundle.",
                        template=DEFAULT_TEMPLATE,
                    ),
                    actor=None,
                )
                generated = synthetic_study(REPLICATION_PARTICIPANTS, seed=REPLICATION_SEED)
                write_synthetic_study(scratch, study=study, generated=generated)
                with build_bundle(engine, study, data_only=True) as bundle:
                    return bundle.read()
        finally:
            engine.dispose()


def _simulation_study(session: Session) -> Study:
    """A simulation study: robot runs among invented pedestrians, no participants."""
    study = create_study(
        session,
        study_create=StudyCreate(
            slug=SIMULATION_SLUG,
            name="Demo simulation: carton task, robot runs only",
            description="SYNTHETIC DATA: simulated robot runs per method and scenario, no "
            "participants; its factor scores are predicted from robot metrics.",
            template=DEFAULT_TEMPLATE,
            kind="simulation",
        ),
        actor=None,
    )
    generated = synthetic_study(SIMULATION_RUNS, seed=SIMULATION_SEED, n_aborted_trials=0)
    trials = generated.trials
    runs = trials[
        (trials["condition_kind"] == "robot")
        & (trials["status"] == "completed")
        & trials["robot_duration_s"].notna()
    ]
    write_simulation_runs(
        session,
        study=study,
        runs=runs,
        robot_baselines=generated.robot_baselines,
        synthetic=True,
    )
    return study


def load_demo_benchmark(session: Session, demo: Study) -> Benchmark | None:
    """The replication, the simulation study, the benchmark and its dependence models.

    None if the benchmark exists already.
    """
    from app.services import benchmarks, dependence_models
    from app.services.bundles import import_bundle

    if session.exec(select(Benchmark).where(Benchmark.slug == BENCHMARK_SLUG)).first():
        return None
    replication = import_bundle(session, io.BytesIO(_replication_bundle()), mode="data", actor=None)
    simulation = _simulation_study(session)
    benchmark = benchmarks.create_benchmark(
        session,
        benchmark_create=BenchmarkCreate(
            slug=BENCHMARK_SLUG,
            name="Carton task: social navigation methods (demo)",
            description="SYNTHETIC DATA: the demo study, its imported replication and a "
            "simulation study.",
            conditions=["SNL", "TDP", "CADRL", "MB", "HH"],
        ),
        actor=None,
    )
    for study, original in ((demo, None), (replication, demo), (simulation, None)):
        benchmarks.add_study(
            session,
            benchmark=benchmark,
            member_add=BenchmarkStudyAdd(
                study=study.slug, replication_of=original.slug if original else None
            ),
            actor=None,
        )
    dependence_models.fit_dependence_models(
        session,
        benchmark=benchmark,
        # Leave-one-study-out only: leave-one-participant-out refits per participant,
        # seconds the first start should not spend (POST .../dependence-models refits both).
        fit=DependenceModelFit(
            name=DEPENDENCE_MODEL_NAME, cross_validation=["leave_one_study_out"]
        ),
        actor=None,
    )
    return benchmark


def database_is_empty(session: Session) -> bool:
    return session.exec(select(Study)).first() is None
