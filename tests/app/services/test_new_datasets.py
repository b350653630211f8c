"""The derived datasets (cells, wide, quality-flags, trajectories), in the bundle, and old bundles.

Every expectation is computed from the other exports or the statistics by hand here, never by
the code under test.
"""

from __future__ import annotations

import io
import json
import re
import zipfile
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import sqlalchemy as sa
from sqlmodel import Session, col, select

from analysis.rcm import METRICS
from app.models import (
    Answer,
    Participant,
    ParticipantStatus,
    Response,
    RobotSummary,
    Study,
    StudySession,
    Trial,
    TrialStatus,
)
from app.services import bundles as bundle_service, exports as export_service
from app.services.demo import DEMO_SLUG
from app.services.export_datasets import REVIEW_COLUMNS, wide_measures
from app.services.statistics import study_statistics_for
from app.services.studies import get_study
from tests import factories

FACTORS = ["warmth", "competence", "discomfort"]
SCORES = [*FACTORS, *(f"{f}_norm" for f in FACTORS)]
#: A bundle made by the code before these datasets existed (git 57c2347, the demo study;
#: report.html left out, and out of its manifest, to keep the file small).
OLD_BUNDLE = Path(__file__).resolve().parents[2] / "fixtures" / "bundle-before-issue-14.zip"


@pytest.fixture
def database_url(demo_database_url: str) -> str:
    """Every test here reads the demo study: a copy of one loaded once per test process."""
    return demo_database_url


@pytest.fixture
def demo(db: Session) -> Study:
    return get_study(db, DEMO_SLUG)  # 20 synthetic participants written through the models


def read(engine: sa.Engine, study: Study, dataset: str, fmt: str = "csv") -> pd.DataFrame:
    data = b"".join(export_service.export_file(engine, study, dataset, fmt).chunks)
    if fmt == "parquet":
        return pd.read_parquet(io.BytesIO(data))
    return pd.read_csv(io.BytesIO(data))


def withdraw(db: Session, study: Study, code: str) -> None:
    participant = db.exec(
        select(Participant).where(Participant.study_id == study.id, Participant.code == code)
    ).one()
    participant.status = ParticipantStatus.withdrawn
    db.add(participant)
    db.commit()


def abort_a_trial(db: Session, study: Study, code: str) -> Trial:
    """Mark the first completed condition trial of participant ``code`` aborted."""
    trial = db.exec(
        select(Trial)
        .join(StudySession, col(StudySession.id) == Trial.session_id)
        .join(Participant, col(Participant.id) == StudySession.participant_id)
        .where(
            Trial.study_id == study.id,
            Participant.code == code,
            Trial.kind == "condition",
            Trial.status == TrialStatus.completed,
        )
        .order_by(col(Trial.id))
    ).first()
    assert trial is not None
    trial.status = TrialStatus.aborted
    db.add(trial)
    db.commit()
    return trial


def test_cells_are_a_hand_aggregation_of_the_trials_and_responses_exports(
    db: Session, engine: sa.Engine, demo: Study
) -> None:
    withdraw(db, demo, "SYN-003")  # the default statistics leave them out: so must cells
    aborted = abort_a_trial(db, demo, "SYN-005")  # not analysed
    trials, responses = read(engine, demo, "trials"), read(engine, demo, "responses")
    trials = trials[trials["participant"] != "SYN-003"]
    responses = responses[responses["participant"] != "SYN-003"]
    completed = trials[trials["status"] == "completed"]
    keys = ["participant", "condition"]
    by_trials = completed.groupby(keys)[list(METRICS)].mean()
    by_trials["n_trials"] = completed.groupby(keys).size()
    by_responses = responses.groupby(keys)[SCORES].mean()
    by_responses["n_responses"] = responses.groupby(keys).size()
    expected = by_trials.join(by_responses, how="outer")

    cells = read(engine, demo, "cells")
    assert list(cells.columns) == [
        "participant",
        "condition",
        "condition_kind",
        "n_responses",
        "n_trials",
        *METRICS,
        *SCORES,
    ]
    assert len(cells) == 19 * 5 and "SYN-003" not in set(cells["participant"])
    # In order of participant (enrolment), then of the protocol's conditions.
    assert list(cells["condition"][:5]) == ["SNL", "TDP", "CADRL", "MB", "HH"]
    kinds = dict(zip(cells["condition"], cells["condition_kind"], strict=True))
    assert kinds == {"SNL": "robot", "TDP": "robot", "CADRL": "robot", "MB": "robot", "HH": "human"}
    got = cells.set_index(keys).sort_index()
    pd.testing.assert_frame_equal(
        got[expected.columns], expected.sort_index(), check_dtype=False, rtol=1e-12
    )
    cell = trials[trials["trial_id"] == aborted.id][keys].iloc[0]
    in_cell = (trials["participant"] == cell["participant"]) & (
        trials["condition"] == cell["condition"]
    )
    assert got.loc[tuple(cell), "n_trials"] == in_cell.sum() - 1 >= 1
    assert got.loc[("SYN-001", "HH"), ["R_dist", "R_haza"]].isna().all()

    # The statistics read these cells: Table II is their mean and count per condition.
    statistics = study_statistics_for(db, demo)
    for row in statistics["table_2"]:
        column = cells.loc[cells["condition"] == row["condition"], row["metric"]].dropna()
        assert row["n"] == len(column), row
        if row["n"]:
            assert row["mean"] == pytest.approx(column.mean(), rel=1e-12), row


def test_wide_pivots_the_cells_one_row_per_participant(
    db: Session, engine: sa.Engine, demo: Study
) -> None:
    cells = read(engine, demo, "cells")
    wide = read(engine, demo, "wide")
    participants = read(engine, demo, "participants")
    assert list(wide["participant"]) == list(participants["participant"])  # enrolment order
    conditions = ["SNL", "TDP", "CADRL", "MB", "HH"]
    measures = [f"{m}__{c}" for m in SCORES for c in conditions]
    measures += [f"{m}__{c}" for m in METRICS for c in conditions[:4]] + ["R_extra_h__HH"]
    assert sorted(wide.columns) == sorted(
        ["participant", "age", "gender", "robot_experience", *measures]
    )
    assert "R_haza__HH" not in wide.columns  # no robot in the human-human control
    # Syntactic names: R's read.csv (check.names) and JASP keep them as they are.
    assert all(re.fullmatch(r"[A-Za-z][A-Za-z0-9._]*", c) for c in wide.columns)
    by_participant = wide.set_index("participant")
    for row in cells.itertuples(index=False):
        for measure in [*SCORES, *METRICS]:
            name = f"{measure}__{row.condition}"
            value = getattr(row, measure)
            if name not in wide.columns:
                assert pd.isna(value), (name, value)
                continue
            got = by_participant.loc[row.participant, name]
            assert (pd.isna(got) and pd.isna(value)) or got == pytest.approx(value, rel=1e-12)
    demographics = participants.set_index("participant")[["age", "gender", "robot_experience"]]
    pd.testing.assert_frame_equal(
        by_participant[["age", "gender", "robot_experience"]], demographics, check_dtype=False
    )
    pairs = wide_measures(
        FACTORS, conditions, {c: "robot" for c in conditions[:4]} | {"HH": "human"}
    )
    assert [f"{m}__{c}" for m, c in pairs] == list(wide.columns[4:])


def _straight_run(shift: float) -> dict:  # type: ignore[type-arg]
    times = [0.5 * i for i in range(9)]
    return {
        "duration_s": 4.0,
        "path_length_m": 0.6,
        "people": [
            {"track_id": "p1", "social_time_s": 2.5, "hazard_time_s": 1.0, "min_distance_m": 0.1},
            {"track_id": "walker 2", "social_time_s": 0.0, "hazard_time_s": 0.0},
        ],
        "near_speed_samples_mps": [0.15] * 5,
        "trajectory": {
            "robot": [[t, 0.15 * t + shift, 0.1 / 3, 0.1 * t - 0.05] for t in times],
            "people": {
                "p1": [[0.0, 0.6, 0.1], [4.0, 0.6, 0.1 + 1e-9]],
                "walker 2": [[0.25, -1.5, 2.0 / 3]],
            },
        },
    }


def test_trajectories_round_trip_the_stored_samples(db: Session, engine: sa.Engine) -> None:
    study = factories.make_carton_study(db)
    runs = []
    for robot, shift in (("robot-1", 0.0), ("robot-2", 1.0)):
        trial = factories.make_trial(db, study, status=TrialStatus.running, robot_id=robot)
        document = _straight_run(shift)
        factories.attach_summary(db, trial, **document)
        runs.append((trial.id, document["trajectory"]))
    other = factories.make_trial(db, study, status=TrialStatus.running, robot_id="robot-3")
    factories.attach_summary(db, other)  # no trajectory: no rows
    factories.store_summary(db, robot_id="robot-9", **_straight_run(5.0))  # of no study
    ids = db.exec(
        select(RobotSummary.id, RobotSummary.trial_id)  # type: ignore[arg-type]
        .where(col(RobotSummary.trial_id).in_([trial_id for trial_id, _ in runs]))
        .order_by(RobotSummary.id)
    ).all()

    expected = []
    for (summary_id, trial_id), (_, trajectory) in zip(ids[:2], runs, strict=True):
        for t, x, y, theta in trajectory["robot"]:
            expected.append((summary_id, trial_id, "robot", "robot", t, x, y, theta))
        for track, rows in trajectory["people"].items():
            for t, x, y in rows:
                expected.append((summary_id, trial_id, "person", track, t, x, y, None))
    columns = ["summary_id", "trial_id", "track_kind", "track", "t", "x", "y", "theta"]
    want = pd.DataFrame(expected, columns=columns)
    for fmt in ("csv", "parquet", "json"):
        if fmt == "json":
            body = b"".join(export_service.export_file(engine, study, "trajectories", fmt).chunks)
            got = pd.DataFrame(json.loads(body))
        else:
            got = read(engine, study, "trajectories", fmt)
        assert list(got.columns) == columns, fmt
        assert len(got) == len(want) == 2 * (9 + 2 + 1), fmt
        pd.testing.assert_frame_equal(
            got.astype(object).where(got.notna(), None),
            want.astype(object).where(want.notna(), None),
            check_dtype=False,
            obj=fmt,
        )
        if fmt == "json":  # the JSON encoding keeps 10 significant digits (pandas' default)
            continue
        # Every float as the robot sent it, to the last bit.
        assert np.array_equal(got["x"].to_numpy(float), want["x"].to_numpy(float)), fmt
        assert np.array_equal(got["y"].to_numpy(float), want["y"].to_numpy(float)), fmt


def test_quality_flags_are_the_statistics_flags_with_what_exclude_flagged_drops(
    db: Session, engine: sa.Engine, demo: Study
) -> None:
    # A straight-lined questionnaire, a fast one, an aborted trial, and a withdrawn
    # participant's aborted trial (no flag of the default statistics, so none here either).
    first, second = db.exec(
        select(Response.id).where(Response.study_id == demo.id).order_by(col(Response.id))
    ).all()[:2]
    for answer in db.exec(select(Answer).where(Answer.response_id == first)).all():
        answer.value = 4
        db.add(answer)
    fast = db.get(Response, second)
    assert fast is not None
    fast.total_time_s = 3.0  # 18 items in 3 s
    db.add(fast)
    db.commit()
    abort_a_trial(db, demo, "SYN-005")
    abort_a_trial(db, demo, "SYN-010")
    withdraw(db, demo, "SYN-010")

    flags = read(engine, demo, "quality-flags")
    statistics = study_statistics_for(db, demo)
    expected = pd.DataFrame(statistics["quality"]["flags"])
    assert len(expected) >= 2
    assert set(expected["kind"]) >= {"straightlining", "fast_response", "aborted_trial"}
    assert "SYN-010" not in set(expected["participant"].dropna())
    assert list(flags.columns) == [
        "kind",
        "entity_type",
        "entity",
        "participant",
        "condition",
        "block_index",
        "reason",
        "dropped_by_exclude_flagged",
        *REVIEW_COLUMNS,
    ]
    assert not flags["reviewed"].any()  # nobody reviewed a flag of the demo
    got = flags[list(expected.columns)].astype(object).where(flags.notna(), None)
    want = expected.astype(object).where(expected.notna(), None)
    got["entity"] = got["entity"].astype(str)
    pd.testing.assert_frame_equal(got, want, check_dtype=False)
    types = {"straightlining": "response", "fast_response": "response", "aborted_trial": "trial"}
    for kind, entity_type in types.items():
        assert set(flags.loc[flags["kind"] == kind, "entity_type"]) <= {entity_type}
    assert str(first) in set(flags.loc[flags["kind"] == "straightlining", "entity"].astype(str))
    assert str(second) in set(flags.loc[flags["kind"] == "fast_response", "entity"].astype(str))

    dropped = flags.loc[flags["dropped_by_exclude_flagged"], "entity"].astype(int)
    removed = study_statistics_for(db, demo, exclude_flagged=True)["filters"]["removed"]
    assert sorted(set(dropped)) == removed["flagged_responses"]
    assert not flags.loc[
        ~flags["kind"].isin(["straightlining", "fast_response"]), "dropped_by_exclude_flagged"
    ].any()


def _members(data: bytes) -> dict[str, bytes]:
    with zipfile.ZipFile(io.BytesIO(data)) as archive:
        return {name: archive.read(name) for name in archive.namelist()}


def test_the_bundle_carries_the_new_datasets_and_imports(
    db: Session, engine: sa.Engine, demo: Study
) -> None:
    files = _members(bundle_service.build_bundle(engine, demo).read())
    manifest = json.loads(files["manifest.json"])
    for dataset in ("cells", "wide", "quality-flags", "trajectories"):
        name = f"data/{dataset}.csv"
        assert name in files and name in manifest["files"], name
        export = b"".join(export_service.export_file(engine, demo, dataset, "csv").chunks)
        assert files[name] == export, name
    codebook = json.loads(files["codebook.json"])
    assert {"cells", "wide", "quality-flags", "trajectories"} <= set(codebook["datasets"])
    wide_columns = [c["column"] for c in codebook["datasets"]["wide"]["columns"]]
    assert wide_columns == list(read(engine, demo, "wide").columns)

    copy = bundle_service.import_bundle(
        db,
        io.BytesIO(bundle_service.build_bundle(engine, demo).read()),
        mode="data",
        slug="copy",
        actor=None,
    )
    original, imported = read(engine, demo, "cells"), read(engine, copy, "cells")
    pd.testing.assert_frame_equal(imported, original)


def test_a_bundle_made_before_the_new_datasets_still_imports(
    db: Session, engine: sa.Engine
) -> None:
    data = OLD_BUNDLE.read_bytes()
    files = _members(data)
    assert "data/cells.csv" not in files and "data/trajectories.csv" not in files
    study = bundle_service.import_bundle(
        db, io.BytesIO(data), mode="data", slug="old-demo", actor=None
    )
    old_statistics = json.loads(files["statistics.json"])
    statistics = study_statistics_for(db, study)
    assert statistics["n"] == old_statistics["n"]
    assert statistics["table_2"] == old_statistics["table_2"]
    cells = read(engine, study, "cells")
    assert len(cells) == 100 and cells["n_responses"].eq(1).all()
    protocol_only = bundle_service.import_bundle(
        db, io.BytesIO(data), mode="protocol", slug="old-protocol", actor=None
    )
    assert read(engine, protocol_only, "cells").empty
