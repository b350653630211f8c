"""The benchmark bundle: a round trip into an empty database, and each refusal with its reason."""

from __future__ import annotations

import io
import json
import zipfile
from pathlib import Path
from typing import Any

import pandas as pd
import pytest
import sqlalchemy as sa
from sqlmodel import Session

from analysis.synthetic import synthetic_study
from app.db import make_engine, upgrade_database
from app.errors import Conflict, InvalidInput, PayloadTooLarge
from app.models.benchmark import Benchmark, BenchmarkCreate, BenchmarkStudyAdd
from app.services import benchmark_bundles as service, benchmarks, bundles
from app.services.frame_writer import write_synthetic_study
from tests import factories
from tests.support.databases import backends, fresh_sqlite_copy, two_databases

#: Two measures keep the comparison quick; the round trip compares every table of it.
MEASURES = ["warmth_norm", "R_extra_r"]


def two_labs(db: Session) -> Benchmark:
    """Two synthetic carton studies of 4 participants; lab-b replicates lab-a, maps MB."""
    benchmark = benchmarks.create_benchmark(
        db,
        benchmark_create=BenchmarkCreate(
            slug="bench", name="Bench", conditions=["SNL", "TDP", "CADRL", "MOVEBASE", "HH"]
        ),
        actor=None,
    )
    for i, slug in enumerate(("lab-a", "lab-b")):
        study = factories.make_study(db, slug=slug)
        write_synthetic_study(db, study=study, generated=synthetic_study(4, seed=60 + i))
        db.commit()
        benchmarks.add_study(
            db,
            benchmark=benchmark,
            member_add=BenchmarkStudyAdd(
                study=slug,
                condition_map={"MB": "MOVEBASE", **({"HH": None} if slug == "lab-b" else {})},
                replication_of="lab-a" if slug == "lab-b" else None,
            ),
            actor=None,
        )
    return benchmark


def bundle_bytes(engine: sa.Engine, benchmark: Benchmark) -> bytes:
    return service.build_benchmark_bundle(engine, benchmark, measures=MEASURES).read()


def assert_documents_close(a: Any, b: Any, path: str = "") -> None:
    """Equal documents, numbers to 1e-12 (relative)."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and set(a) == set(b), path
        for key in a:
            assert_documents_close(a[key], b[key], f"{path}.{key}")
    elif isinstance(a, list):
        assert isinstance(b, list) and len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_documents_close(x, y, f"{path}[{i}]")
    elif isinstance(a, float) and isinstance(b, float):
        assert b == pytest.approx(a, rel=1e-12, abs=1e-12), path
    else:
        assert a == b, path


@pytest.mark.parametrize("backend", backends())
def test_a_round_trip_into_an_empty_database(backend: str, tmp_path: Path) -> None:
    with two_databases(backend, tmp_path, "bb") as (first, second):
        upgrade_database(first)
        upgrade_database(second)
        source, target = make_engine(first), make_engine(second)
        try:
            with Session(source, expire_on_commit=False) as db:
                benchmark = two_labs(db)
                original = benchmarks.benchmark_public(db, benchmark)
                comparison, _ = benchmarks.benchmark_comparison(db, benchmark, measures=MEASURES)
            data = bundle_bytes(source, benchmark)
            with zipfile.ZipFile(io.BytesIO(data)) as archive:
                assert set(archive.namelist()) == {
                    "manifest.json",
                    "benchmark.json",
                    "comparison.json",
                    "studies/lab-a.zip",
                    "studies/lab-b.zip",
                }
                stored = json.loads(archive.read("benchmark.json"))
                assert_documents_close(comparison, json.loads(archive.read("comparison.json")))
            assert stored["schema"] == service.BENCHMARK_BUNDLE_SCHEMA
            assert [m["replication_of"] for m in stored["members"]] == [None, "lab-a"]
            with Session(target, expire_on_commit=False) as db:
                imported = service.import_benchmark_bundle(db, io.BytesIO(data), actor=None)
                copy = benchmarks.benchmark_public(db, imported)
                again, _ = benchmarks.benchmark_comparison(db, imported, measures=MEASURES)
            keep = ("study", "protocol_sha256", "instruments", "conditions", "condition_map")
            keep += ("replication_of",)
            assert [m.model_dump(include=set(keep)) for m in copy.members] == [
                m.model_dump(include=set(keep)) for m in original.members
            ]
            assert (copy.slug, copy.conditions) == (original.slug, original.conditions)
            assert_documents_close(comparison, again)
            # The members' numbers themselves, not only the document built on them.
            pd.testing.assert_frame_equal(
                pd.DataFrame(again["emmeans"]), pd.DataFrame(comparison["emmeans"]), rtol=1e-12
            )
        finally:
            source.dispose()
            target.dispose()


@pytest.fixture(scope="module")
def exported(sqlite_template: Path, tmp_path_factory: pytest.TempPathFactory) -> bytes:
    """The bundle of :func:`two_labs`, made once for the module in a database of its own
    (building it costs seconds: each member's bundle carries its statistics); each test
    imports it into its own database."""
    url = fresh_sqlite_copy(sqlite_template, tmp_path_factory.mktemp("exported"))
    engine = make_engine(url)
    try:
        with Session(engine, expire_on_commit=False) as db:
            benchmark = two_labs(db)
        return bundle_bytes(engine, benchmark)
    finally:
        engine.dispose()


def test_taken_slugs_are_refused_until_a_prefix_and_slug_are_given(
    db: Session, exported: bytes
) -> None:
    service.import_benchmark_bundle(db, io.BytesIO(exported), actor=None)  # bench, lab-a, lab-b
    with pytest.raises(Conflict, match="A benchmark with slug 'bench' exists"):
        service.import_benchmark_bundle(db, io.BytesIO(exported), actor=None)
    with pytest.raises(Conflict) as refused:
        service.import_benchmark_bundle(db, io.BytesIO(exported), slug="bench-2", actor=None)
    assert "Studies ['lab-a', 'lab-b'] exist already" in refused.value.detail
    assert "?prefix=" in refused.value.detail
    copy = service.import_benchmark_bundle(
        db, io.BytesIO(exported), slug="bench-2", prefix="x-", actor=None
    )
    members = benchmarks.benchmark_public(db, copy).members
    assert [(m.study, m.replication_of) for m in members] == [
        ("x-lab-a", None),
        ("x-lab-b", "x-lab-a"),
    ]


def _rewritten(data: bytes, name: str, content: bytes) -> bytes:
    """``data`` with member ``name`` replaced and its SHA-256 in the manifest updated."""
    import hashlib

    out = io.BytesIO()
    with zipfile.ZipFile(io.BytesIO(data)) as source, zipfile.ZipFile(out, "w") as target:
        manifest = json.loads(source.read("manifest.json"))
        manifest["files"][name]["sha256"] = hashlib.sha256(content).hexdigest()
        for info in source.infolist():
            if info.filename == "manifest.json":
                target.writestr(info, json.dumps(manifest))
            else:
                target.writestr(info, content if info.filename == name else source.read(info))
    return out.getvalue()


def test_a_protocol_hash_mismatch_is_refused_and_nothing_stays(
    db: Session, exported: bytes
) -> None:
    with zipfile.ZipFile(io.BytesIO(exported)) as archive:
        document = json.loads(archive.read("benchmark.json"))
    document["members"][1]["protocol_sha256"] = "0" * 64
    altered = _rewritten(exported, "benchmark.json", json.dumps(document).encode())
    before = db.exec(sa.text("SELECT count(*) FROM studies")).one()[0]  # type: ignore[call-overload]
    with pytest.raises(InvalidInput) as refused:
        service.import_benchmark_bundle(db, io.BytesIO(altered), slug="b2", prefix="y-", actor=None)
    assert "Member 'lab-b'" in refused.value.detail and "0" * 64 in refused.value.detail
    assert db.exec(sa.text("SELECT count(*) FROM studies")).one()[0] == before  # type: ignore[call-overload]
    # An altered member without its manifest hash updated is refused by the hash check.
    with zipfile.ZipFile(io.BytesIO(exported)) as archive:
        tampered = io.BytesIO()
        with zipfile.ZipFile(tampered, "w") as out:
            for info in archive.infolist():
                body = archive.read(info)
                out.writestr(info, body + b" " if info.filename == "benchmark.json" else body)
    with pytest.raises(InvalidInput, match="does not match its SHA-256"):
        service.import_benchmark_bundle(db, io.BytesIO(tampered.getvalue()), actor=None)


def test_a_refused_membership_surfaces_with_its_reason(db: Session, exported: bytes) -> None:
    with zipfile.ZipFile(io.BytesIO(exported)) as archive:
        document = json.loads(archive.read("benchmark.json"))
    document["members"][1]["condition_map"] = {"MB": "DWA"}
    altered = _rewritten(exported, "benchmark.json", json.dumps(document).encode())
    with pytest.raises(InvalidInput) as refused:
        service.import_benchmark_bundle(db, io.BytesIO(altered), slug="b3", prefix="z-", actor=None)
    assert refused.value.detail.startswith(
        "Member 'lab-b' cannot join the imported benchmark: condition_map maps onto ['DWA']"
    )
    assert db.exec(sa.text("SELECT count(*) FROM studies WHERE slug LIKE 'z-%'")).one()[0] == 0  # type: ignore[call-overload]
    assert db.exec(sa.text("SELECT count(*) FROM benchmarks WHERE slug = 'b3'")).one()[0] == 0  # type: ignore[call-overload]


def test_a_study_bundle_or_other_zip_is_not_a_benchmark_bundle(
    db: Session, exported: bytes
) -> None:
    with zipfile.ZipFile(io.BytesIO(exported)) as archive:
        study_bundle = archive.read("studies/lab-a.zip")
    with pytest.raises(InvalidInput, match="not an hcbench.benchmark-bundle/1 manifest"):
        service.import_benchmark_bundle(db, io.BytesIO(study_bundle), actor=None)
    with pytest.raises(InvalidInput, match="not a zip file"):
        service.import_benchmark_bundle(db, io.BytesIO(b"not a zip"), actor=None)


def test_the_study_bundle_limits_hold(db: Session, monkeypatch: pytest.MonkeyPatch) -> None:
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        archive.writestr("manifest.json", b'{"schema": "hcbench.benchmark-bundle/1", "files": {}}')
        archive.writestr("studies/bomb.zip", b" " * (4 * 2**20))
    with pytest.raises(InvalidInput, match="zip bomb"):
        service.import_benchmark_bundle(db, io.BytesIO(out.getvalue()), actor=None)
    monkeypatch.setattr(bundles, "MAX_MEMBER_BYTES", 2**20)
    stored = io.BytesIO()
    with zipfile.ZipFile(stored, "w") as archive:
        archive.writestr("manifest.json", b'{"schema": "hcbench.benchmark-bundle/1", "files": {}}')
        archive.writestr("studies/big.zip", b"x" * (2 * 2**20))
    with pytest.raises(PayloadTooLarge, match="studies/big.zip"):
        service.import_benchmark_bundle(db, io.BytesIO(stored.getvalue()), actor=None)
