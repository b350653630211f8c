"""GET /api/studies/{slug}/export/...: every dataset in every format, headers, the codebook."""

from __future__ import annotations

import io

import pandas as pd
import pyarrow.parquet as pq
import pytest
from fastapi.testclient import TestClient
from sqlmodel import Session

from analysis.synthetic import PAPER_TABLE_II
from app.models import AnswerCorrection, Study
from app.services import exports as export_service
from app.services.demo import DEMO_SLUG
from app.services.frame_loader import study_instrument_set
from app.services.studies import get_study
from tests import factories


@pytest.fixture
def database_url(demo_database_url: str) -> str:
    """Every test here reads the demo study: a copy of one loaded once per test process."""
    return demo_database_url


@pytest.fixture
def demo(db: Session) -> Study:
    return get_study(db, DEMO_SLUG)  # 20 synthetic participants written through the models


def read(response, fmt: str) -> pd.DataFrame:  # type: ignore[no-untyped-def]
    body = io.BytesIO(response.content)
    if fmt == "csv":
        return pd.read_csv(body)
    if fmt == "json":
        return pd.read_json(body)
    return pd.read_parquet(body)


def test_analyst_walk_through_trials_csv_into_pandas(
    client: TestClient, demo: Study, viewer_headers: dict[str, str]
) -> None:
    response = client.get("/api/studies/demo/export/trials.csv", headers=viewer_headers)
    assert response.status_code == 200 and response.headers["content-type"].startswith("text/csv")
    completed = pd.read_csv(io.StringIO(response.text)).query("status == 'completed'")
    means = completed.groupby("condition").mean(numeric_only=True)
    # Reference: the paper's Table II (analysis.synthetic.PAPER_TABLE_II); the demo's trials
    # are calibrated to it, per trial for the metrics (one trial per scenario and block).
    for condition, targets in PAPER_TABLE_II.items():
        for metric in ("R_haza", "R_dist", "R_dec", "R_extra_r"):
            assert means.loc[condition, metric] == pytest.approx(targets[metric], abs=0.03)


@pytest.mark.parametrize("dataset", list(export_service.DATASETS))
def test_every_dataset_in_every_format_has_the_documented_columns(
    client: TestClient, db: Session, demo: Study, viewer_headers: dict[str, str], dataset: str
) -> None:
    specs = export_service.dataset_columns(
        dataset, study_instrument_set(db, demo).factors, export_service.condition_kinds(db, demo)
    )
    # CSV has no list columns: each is a long dataset of its own (test_export_shape.py).
    columns = {fmt: [spec.name for spec in specs] for fmt in export_service.FORMATS}
    columns["csv"] = [spec.name for spec in export_service.csv_columns(specs)]
    sha = client.get("/api/studies/demo/protocol", headers=viewer_headers).json()["sha256"]
    shapes = set()
    for fmt in export_service.FORMATS:
        response = client.get(f"/api/studies/demo/export/{dataset}.{fmt}", headers=viewer_headers)
        assert response.status_code == 200, response.text
        assert response.headers["x-protocol-sha256"] == sha
        assert response.headers["x-hcbench-synthetic"] == "true"
        assert f'filename="demo-{dataset}.{fmt}"' in response.headers["content-disposition"]
        frame = read(response, fmt)
        if not frame.empty:
            assert list(frame.columns) == columns[fmt], fmt
        shapes.add(len(frame))
    assert len(shapes) == 1  # the same rows whatever the format
    if dataset in ("answers", "participants", "trials"):
        assert shapes != {0}


def test_parquet_carries_its_metadata_and_types(
    client: TestClient, demo: Study, viewer_headers: dict[str, str]
) -> None:
    response = client.get("/api/studies/demo/export/answers.parquet", headers=viewer_headers)
    parquet = pq.ParquetFile(io.BytesIO(response.content))
    metadata = parquet.schema_arrow.metadata
    assert metadata[b"hcbench.protocol_sha256"] == response.headers["x-protocol-sha256"].encode()
    assert metadata[b"hcbench.dataset"] == b"answers" and metadata[b"hcbench.synthetic"] == b"true"
    types = {field.name: str(field.type) for field in parquet.schema_arrow}
    assert types["value"] == "double" and types["submitted_at"] == "timestamp[us, tz=UTC]"
    assert parquet.metadata.num_rows == 20 * 5 * 18


def test_streamed_batches_make_one_file(db: Session, demo: Study) -> None:
    specs = export_service.dataset_columns("answers", ["warmth", "competence", "discomfort"])
    small = export_service.iter_dataset_frames(db, demo, "answers", batch_rows=100)
    chunks = list(export_service.encode_csv(small, specs))
    assert len(chunks) > 10 and sum(c.count(b"response_id") for c in chunks) == 1
    whole = list(
        export_service.encode_csv(export_service.iter_dataset_frames(db, demo, "answers"), specs)
    )
    assert b"".join(chunks) == b"".join(whole)


def test_answers_export_the_corrected_value(
    client: TestClient, db: Session, viewer_headers: dict[str, str]
) -> None:
    data = factories.make_small_study(db)
    from sqlmodel import select

    from app.models import Answer

    happy = db.exec(
        select(Answer).where(Answer.response_id == data.response_id, Answer.item == "happy")
    ).one()
    db.add(AnswerCorrection(answer_id=happy.id, old_value=5, new_value=8, reason="typed 5"))
    db.commit()
    frame = read(
        client.get(f"/api/studies/{data.study.slug}/export/answers.json", headers=viewer_headers),
        "json",
    )
    row = frame.loc[frame["item"] == "happy"].iloc[0]
    assert row["value"] == 8 and bool(row["corrected"]) is True
    assert frame["corrected"].sum() == 1


def test_codebook_covers_every_column_and_item(
    client: TestClient, db: Session, demo: Study, viewer_headers: dict[str, str]
) -> None:
    book = client.get("/api/studies/demo/export/codebook.json", headers=viewer_headers).json()
    factors = study_instrument_set(db, demo).factors
    kinds = export_service.condition_kinds(db, demo)
    for name in export_service.DATASETS:
        documented = [c["column"] for c in book["datasets"][name]["columns"]]
        expected = [s.name for s in export_service.dataset_columns(name, factors, kinds)]
        assert documented == expected, name
    trials = {c["column"]: c for c in book["datasets"]["trials"]["columns"]}
    assert trials["warmth_norm"]["instrument"] == "rosas/1"
    assert trials["warmth_norm"]["factor"] == "warmth"
    assert trials["condition"]["allowed_values"] == "SNL, TDP, CADRL, MB, HH"
    happy = next(i for i in book["items"] if i["item"] == "happy")
    assert (happy["factor"], happy["wording"], happy["scale_max"]) == ("warmth", "Happy", 9)
    assert len(book["items"]) == 18
    table = pd.read_csv(
        io.StringIO(
            client.get("/api/studies/demo/export/codebook.csv", headers=viewer_headers).text
        )
    )
    items = table[table["item"].notna()]
    assert len(items) == 18 and set(items["instrument"]) == {"rosas/1"}
    assert set(table["dataset"]) == set(export_service.DATASETS)


def test_export_errors_say_what_to_do(
    client: TestClient, demo: Study, viewer_headers: dict[str, str]
) -> None:
    assert client.get("/api/studies/demo/export/trials.csv").status_code == 401
    unknown = client.get("/api/studies/demo/export/people.csv", headers=viewer_headers)
    assert unknown.status_code == 404 and "trials.csv" in unknown.json()["detail"]
    bad = client.get("/api/studies/demo/export/trials.xlsx", headers=viewer_headers)
    assert bad.status_code == 400 and "csv or json or parquet" in bad.json()["detail"]
    assert (
        client.get("/api/studies/nope/export/trials.csv", headers=viewer_headers).status_code == 404
    )


@pytest.mark.parametrize("fmt", export_service.FORMATS)
def test_answers_in_many_batches_have_every_row_exactly_once(
    db: Session, demo: Study, monkeypatch: pytest.MonkeyPatch, fmt: str
) -> None:
    from sqlmodel import select

    from app.models import Answer, Response

    engine = db.get_bind()
    whole = b"".join(export_service.export_file(engine, demo, "answers", fmt).chunks)
    monkeypatch.setattr(export_service, "ANSWER_TABLE_ROWS", 50)  # 18 answers per response
    chunks = list(export_service.export_file(engine, demo, "answers", fmt).chunks)
    assert len(chunks) > 10
    body = b"".join(chunks)
    if fmt == "parquet":
        assert pd.read_parquet(io.BytesIO(body)).equals(pd.read_parquet(io.BytesIO(whole)))
    else:
        assert body == whole  # byte for byte, the header once
    readers = {"csv": pd.read_csv, "json": pd.read_json, "parquet": pd.read_parquet}
    frame = readers[fmt](io.BytesIO(body))
    stored = db.exec(
        select(Answer.response_id, Answer.item)
        .join(Response, Response.id == Answer.response_id)
        .where(Response.study_id == demo.id)
    ).all()
    exported = list(zip(frame["response_id"], frame["item"], strict=True))
    assert len(exported) == len(stored) == 20 * 5 * 18
    assert sorted(exported) == sorted((int(r), i) for r, i in stored)


def test_an_abandoned_answers_export_leaves_the_database_usable(
    db: Session, demo: Study, monkeypatch: pytest.MonkeyPatch
) -> None:
    engine = db.get_bind()
    monkeypatch.setattr(export_service, "ANSWER_TABLE_ROWS", 50)
    chunks = export_service.export_file(engine, demo, "answers", "csv").chunks
    next(chunks), next(chunks)
    chunks.close()  # a client that went away mid-download: the cursor must be closed with it
    small = factories.make_small_study(db)
    lines = b"".join(export_service.export_file(engine, small.study, "answers", "csv").chunks)
    assert lines.count(b"\n") == 1 + 18
