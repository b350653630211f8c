"""Exports an analyst reads untouched: one timestamp format, a codebook true to the files,
status columns for the default filters, list columns as native lists and long CSV tables."""

from __future__ import annotations

import hashlib
import io
import json
import re
import shutil
import subprocess
import zipfile
from datetime import UTC, datetime
from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from sqlmodel import Session, select

from app.models import (
    Participant,
    ParticipantStatus,
    RobotSummary,
    SessionStatus,
    Study,
    StudySession,
)
from app.services import bundles as bundle_service, exports as export_service
from app.services.demo import DEMO_SLUG
from app.services.frame_loader import load_study_frames
from app.services.statistics import filter_frames
from app.services.studies import get_study

#: The one timestamp text of CSV and JSON: ISO 8601, microseconds always, offset +00:00.
ISO_US = re.compile(r"^\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d\.\d{6}\+00:00$")

#: Arrow types of the codebook's logical types (Parquet), and what pd.read_parquet gives.
ARROW_FAMILY = {
    "int": pa.types.is_int64,
    "float": pa.types.is_float64,
    "bool": pa.types.is_boolean,
    "str": pa.types.is_string,
    "json": pa.types.is_string,
    "datetime": lambda t: t == pa.timestamp("us", tz="UTC"),
    "list": lambda t: pa.types.is_list(t) and not pa.types.is_struct(t.value_type),
    "records": lambda t: pa.types.is_list(t) and pa.types.is_struct(t.value_type),
}
PANDAS_DTYPES = {
    "int": "Int64",
    "float": "float64",
    "bool": "boolean",
    "datetime": "datetime64[us, UTC]",
}


@pytest.fixture
def database_url(demo_database_url: str) -> str:
    """Every test here reads the demo study: a copy of one loaded once per test process."""
    return demo_database_url


@pytest.fixture
def demo(db: Session) -> Study:
    """The demo study, with robot timestamps on whole seconds and with fractions (the issue's
    ``...:46+00:00`` beside ``...:26.840000+00:00``), an aborted visit and a withdrawn
    participant (whose rows the default filters drop), and one disagreement of each shape."""
    study = get_study(db, DEMO_SLUG)
    summaries = db.exec(
        select(RobotSummary).where(RobotSummary.study_id == study.id).order_by(RobotSummary.id)
    ).all()
    summaries[0].ended_at = datetime(2024, 3, 4, 10, 12, 46, tzinfo=UTC)
    summaries[1].ended_at = datetime(2024, 3, 4, 10, 13, 26, 840000, tzinfo=UTC)
    summaries[0].disagreements = [
        {"field": "duration_s", "reported": 61.0, "computed": 60.5},
        {"field": "people", "reported": ["t9"], "computed": []},
    ]
    visits = db.exec(
        select(StudySession).where(StudySession.study_id == study.id).order_by(StudySession.id)
    ).all()
    visits[0].status = SessionStatus.aborted
    people = db.exec(
        select(Participant).where(Participant.study_id == study.id).order_by(Participant.id)
    ).all()
    people[-1].status = ParticipantStatus.withdrawn
    db.add_all([*summaries[:2], visits[0], people[-1]])
    db.commit()
    return study


def export(db: Session, study: Study, dataset: str, fmt: str) -> bytes:
    return b"".join(export_service.export_file(db.get_bind(), study, dataset, fmt).chunks)


def codebook(db: Session, study: Study) -> dict:  # type: ignore[type-arg]
    return export_service.codebook_document(db, study)


def columns_of(book: dict, dataset: str) -> dict[str, dict]:  # type: ignore[type-arg]
    return {c["column"]: c for c in book["datasets"][dataset]["columns"]}


def read_csv(body: bytes, columns: dict[str, dict]) -> pd.DataFrame:  # type: ignore[type-arg]
    dates = [name for name, c in columns.items() if c["dtype"] == "datetime"]
    return pd.read_csv(io.BytesIO(body), parse_dates=dates)


def test_timestamps_have_one_format_in_csv_and_json(db: Session, demo: Study) -> None:
    book = codebook(db, demo)
    checked = 0
    for dataset in export_service.DATASETS:
        columns = columns_of(book, dataset)
        dates = [n for n, c in columns.items() if c["dtype"] == "datetime"]
        if not dates:
            continue
        csv = pd.read_csv(io.BytesIO(export(db, demo, dataset, "csv")), dtype=str)
        rows = json.loads(export(db, demo, dataset, "json"))
        for name in dates:
            texts = [*csv[name].dropna(), *(r[name] for r in rows if r[name] is not None)]
            odd = [t for t in texts if not ISO_US.match(t)]
            assert not odd, (dataset, name, odd[:3])
            checked += len(texts)
        parsed = read_csv(export(db, demo, dataset, "csv"), columns)
        for name in dates:
            assert str(parsed[name].dtype).startswith("datetime64"), (dataset, name)
            pd.to_datetime(csv[name])  # the pd.to_datetime raised on mixed precision
    assert checked > 1000
    summaries = pd.read_csv(io.BytesIO(export(db, demo, "robot-summaries", "csv")), dtype=str)
    ended = set(summaries["ended_at"])
    assert {"2024-03-04T10:12:46.000000+00:00", "2024-03-04T10:13:26.840000+00:00"} <= ended


def test_the_codebook_is_true_to_every_column_of_every_format(db: Session, demo: Study) -> None:
    book = codebook(db, demo)
    assert set(book["datasets"]) == set(export_service.DATASETS)
    for dataset in export_service.DATASETS:
        _check_dataset_against_codebook(db, demo, book, dataset)


def _check_dataset_against_codebook(db: Session, demo: Study, book: dict, dataset: str) -> None:  # type: ignore[type-arg]
    columns = columns_of(book, dataset)
    names = list(columns)

    # Parquet: the codebook's types, and what pandas makes of them untouched.
    parquet = export(db, demo, dataset, "parquet")
    schema = pq.read_schema(io.BytesIO(parquet))
    assert schema.names == names
    frame = pd.read_parquet(io.BytesIO(parquet))
    for name, column in columns.items():
        arrow = schema.field(name).type
        assert str(arrow) == column["parquet_type"], (name, arrow)
        assert ARROW_FAMILY[column["dtype"]](arrow), (name, column["dtype"], arrow)
        if column["dtype"] in PANDAS_DTYPES:
            assert str(frame[name].dtype) == PANDAS_DTYPES[column["dtype"]], name

    # CSV: every non-list column, each parsable as the codebook says.
    csv = read_csv(export(db, demo, dataset, "csv"), columns)
    in_csv = [n for n, c in columns.items() if c["csv_dataset"] == dataset]
    assert list(csv.columns) == in_csv
    assert len(csv) == len(frame) == len(json.loads(export(db, demo, dataset, "json")))
    for name in in_csv:
        values, dtype = csv[name], columns[name]["dtype"]
        present = values.dropna()
        if present.empty:
            continue  # an empty column (or dataset): read_csv cannot tell its type
        if dtype == "int":
            numbers = pd.to_numeric(values)
            assert (numbers.dropna() % 1 == 0).all(), name
            assert numbers.astype("Int64").equals(frame[name]), name
        elif dtype == "float":
            assert pd.api.types.is_numeric_dtype(values), name
        elif dtype == "bool":
            assert set(present) <= {True, False}, name
            assert values.astype("boolean").equals(frame[name]), name
        elif dtype == "datetime":
            assert values.equals(frame[name]), name
        elif dtype == "json":
            [json.loads(v) for v in present]

    # Coded columns: every value has its label; scales stay in their range.
    for name in in_csv:
        column, present = columns[name], csv[name].dropna()
        if column["coding"] == "codes":
            texts = {str(int(v)) if isinstance(v, float) else str(v) for v in present}
            assert texts <= set(column["value_labels"]), (name, texts - set(column["value_labels"]))
        elif column["coding"] == "scale":
            low, high = (float(v) for v in column["allowed_values"].split(".."))
            assert present.between(low, high).all(), name
            assert column["value_labels"], name

    # List columns: native lists in Parquet and JSON, a long table of their own in CSV.
    for name, column in columns.items():
        if column["dtype"] not in ("list", "records"):
            continue
        long_name = column["csv_dataset"]
        nested = book["datasets"][long_name]["nested_in"]
        assert (nested["dataset"], nested["column"]) == (dataset, name)
        long_columns = list(columns_of(book, long_name))
        assert long_columns == [
            *nested["key"],
            "position",
            *(f["column"] for f in column["fields"]),
        ]


def test_list_columns_are_native_lists_and_long_tables(db: Session, demo: Study) -> None:
    rows = json.loads(export(db, demo, "robot-summaries", "json"))
    parquet = pd.read_parquet(io.BytesIO(export(db, demo, "robot-summaries", "parquet")))
    first = rows[0]
    assert first["disagreements"] == [
        {"field": "duration_s", "reported": 61.0, "computed": 60.5, "detail": None},
        {
            "field": "people",
            "reported": None,
            "computed": None,
            "detail": '{"reported": ["t9"], "computed": []}',
        },
    ]
    assert [dict(d) for d in parquet.loc[0, "disagreements"]] == first["disagreements"]
    people = [p for r in rows for p in r["people"]]
    assert people and set(people[0]) == {
        "track_id",
        "social_time_s",
        "hazard_time_s",
        "min_distance_m",
    }
    long = pd.read_csv(io.BytesIO(export(db, demo, "robot-summaries-people", "csv")))
    assert len(long) == len(people)
    for row in rows[:10]:
        mine = long[long["summary_id"] == row["summary_id"]].sort_values("position")
        assert mine.drop(columns=["summary_id", "position"]).to_dict("records") == row["people"]
    speeds = pd.read_csv(io.BytesIO(export(db, demo, "trials-near-speed-samples-mps", "csv")))
    trials = json.loads(export(db, demo, "trials", "json"))
    assert len(speeds) == sum(len(t["near_speed_samples_mps"] or []) for t in trials) > 0
    sequences = pd.read_csv(io.BytesIO(export(db, demo, "participants-sequence", "csv")))
    assert sequences.groupby("participant").size().eq(5).all()
    for fmt in ("csv",):
        header = export(db, demo, "trials", fmt).split(b"\n", 1)[0].decode().split(",")
        assert "people" not in header and "near_speed_samples_mps" not in header


def test_status_columns_reproduce_the_default_filters_from_the_files(
    db: Session, demo: Study
) -> None:
    kept, _ = filter_frames(load_study_frames(db, demo))
    for dataset, frame, key in (
        ("responses", kept.responses, "response_id"),
        ("answers", kept.answers, "response_id"),
        ("trials", kept.trials, "trial_id"),
    ):
        exported = pd.read_csv(io.BytesIO(export(db, demo, dataset, "csv")))
        default = exported.query(
            "session_status != 'aborted' and participant_status != 'withdrawn'"
        )
        assert len(default) < len(exported), dataset  # the fixture aborted and withdrew some
        assert sorted(default[key]) == sorted(frame[key]), dataset


def _old_style(body: bytes, dataset: str, db: Session, study: Study) -> bytes:
    """A CSV as bundles made before list columns moved to long tables: lists as JSON text."""
    frame = pd.read_csv(io.BytesIO(body), dtype=str, keep_default_na=False)
    rows = json.loads(export(db, study, dataset, "json"))
    specs = export_service.dataset_columns(dataset, ["warmth", "competence", "discomfort"])
    out = {}
    for spec in specs:
        if spec.dtype in ("list", "records"):
            out[spec.name] = [json.dumps(r[spec.name]) for r in rows]
        else:
            out[spec.name] = frame[spec.name]
    return pd.DataFrame(out).to_csv(index=False).encode()


def test_a_bundle_made_before_long_tables_still_imports(db: Session, demo: Study) -> None:
    data = bundle_service.build_bundle(db.get_bind(), demo).read()
    with zipfile.ZipFile(io.BytesIO(data)) as archive:
        files = {name: archive.read(name) for name in archive.namelist()}
    manifest = json.loads(files["manifest.json"])
    for name in [n for n in files if n.startswith("data/")]:
        dataset = Path(name).stem
        if export_service.DATASETS.get(dataset) is None:
            continue
        if export_service.DATASETS[dataset].nested_in is not None:
            del files[name], manifest["files"][name]
        elif dataset in ("trials", "participants", "allocation", "robot-summaries"):
            files[name] = _old_style(files[name], dataset, db, demo)
            manifest["files"][name] = {
                "sha256": hashlib.sha256(files[name]).hexdigest(),
                "bytes": len(files[name]),
            }
    files["manifest.json"] = json.dumps(manifest).encode()
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w") as archive:
        for name, content in files.items():
            archive.writestr(name, content)
    new = bundle_service.import_bundle(
        db, io.BytesIO(out.getvalue()), mode="data", slug="old-bundle", actor=None
    )
    again = load_study_frames(db, new)
    before = load_study_frames(db, demo)

    def people(frames: object) -> list[int]:
        return frames.trials["people"].map(lambda p: len(p or [])).tolist()  # type: ignore[attr-defined]

    assert people(again) == people(before) and sum(people(before)) > 0
    assert again.participants["sequence"].tolist() == before.participants["sequence"].tolist()


def test_every_csv_reads_in_r_untouched(db: Session, demo: Study, tmp_path: Path) -> None:
    rscript = shutil.which("Rscript")
    if rscript is None:
        pytest.skip("Rscript is not installed (apt-get install r-base-core); R's read.csv untested")
    expected = {}
    for dataset in export_service.DATASETS:
        body = export(db, demo, dataset, "csv")
        (tmp_path / f"{dataset}.csv").write_bytes(body)
        frame = pd.read_csv(io.BytesIO(body))
        expected[dataset] = (len(frame), len(frame.columns))
    script = (
        "for (f in list.files(commandArgs(TRUE)[1], pattern = '[.]csv$', full.names = TRUE)) {"
        " d <- read.csv(f); cat(sub('[.]csv$', '', basename(f)), nrow(d), ncol(d), '\\n') }"
    )
    result = subprocess.run(
        [rscript, "-e", script, str(tmp_path)], capture_output=True, text=True, timeout=120
    )
    assert result.returncode == 0, result.stderr
    seen = {}
    for line in result.stdout.splitlines():
        name, rows, cols = line.split()
        seen[name] = (int(rows), int(cols))
    assert seen == expected
