"""The benchmark bundle: one zip with a benchmark, its comparison and every member study's bundle.

Layout (docs/benchmark.md, "The benchmark bundle")::

    manifest.json          schema hcbench.benchmark-bundle/1, SHA-256 of every file
    benchmark.json         slug, name, description, conditions, members (study slug, kind,
                           condition_map, replication_of, protocol_sha256, questionnaires) and
                           the dependence models as stored (artefact text, hashes, skill)
    comparison.json        GET /api/benchmarks/{slug}/comparison (default filters)
    studies/<slug>.zip     each member's study bundle (app.services.bundles.build_bundle)

:func:`import_benchmark_bundle` imports each member study through
:func:`app.services.bundles.import_bundle` (``mode="data"``), then recreates the benchmark with
the same maps and replications through :func:`app.services.benchmarks.add_study`, so every
membership check runs again. The outer zip is checked by the study bundle's own limits (member
count, sizes, compression ratio, paths, SHA-256 of every member); each nested bundle again when
it is imported. Nothing stays behind when any step refuses.
"""

from __future__ import annotations

import hashlib
import json
import tempfile
import zipfile
from collections.abc import Iterator, Sequence
from datetime import UTC, datetime
from typing import IO, Any

import sqlalchemy as sa
from pydantic import ValidationError
from sqlmodel import Session, col, select

from app import __version__
from app.errors import Conflict, DomainError, InvalidInput
from app.models import Study, User
from app.models.benchmark import (
    Benchmark,
    BenchmarkCreate,
    BenchmarkStudyAdd,
    DependenceModelRow,
)
from app.models.session import StudySession, Trial
from app.models.types import check_slug
from app.services import benchmarks as benchmark_service, bundles as bundle_service
from app.services.frame_loader import protocol_sha256
from app.services.studies import get_study

__all__ = [
    "BENCHMARK_BUNDLE_SCHEMA",
    "build_benchmark_bundle",
    "import_benchmark_bundle",
]

BENCHMARK_BUNDLE_SCHEMA = "hcbench.benchmark-bundle/1"
STUDIES_DIR = "studies"


def _json_bytes(document: Any) -> bytes:
    return (json.dumps(document, indent=2, ensure_ascii=False) + "\n").encode()


def benchmark_document(session: Session, benchmark: Benchmark) -> dict[str, Any]:
    """``benchmark.json``: the benchmark, its members as added, its models as stored."""
    public = benchmark_service.benchmark_public(session, benchmark)
    kinds = {
        s.slug: s.kind
        for s in session.exec(
            select(Study).where(col(Study.slug).in_([m.study for m in public.members]))
        )
    }
    models = session.exec(
        select(DependenceModelRow)
        .where(DependenceModelRow.benchmark_id == benchmark.id)
        .order_by(col(DependenceModelRow.id))
    ).all()
    return {
        "schema": BENCHMARK_BUNDLE_SCHEMA,
        "slug": benchmark.slug,
        "name": benchmark.name,
        "description": benchmark.description,
        "conditions": list(benchmark.conditions),
        "members": [
            {
                "study": m.study,
                "name": m.name,
                "kind": kinds[m.study],
                "condition_map": m.condition_map,
                "replication_of": m.replication_of,
                "protocol_sha256": m.protocol_sha256,
                "questionnaires": m.instruments,
                "bundle": f"{STUDIES_DIR}/{m.study}.zip",
            }
            for m in public.members
        ],
        "dependence_models": [
            {
                "name": row.name,
                "version": row.version,
                "measure": row.measure,
                "created_at": row.created_at.isoformat(),
                "training_sha256": row.training_sha256,
                "skill": row.skill,
                "artefact": row.artefact,
            }
            for row in models
        ],
    }


def build_benchmark_bundle(
    engine: sa.Engine, benchmark: Benchmark, *, measures: Sequence[str] | None = None
) -> IO[bytes]:
    """The benchmark bundle as a temporary file (rewound); ``measures`` limits comparison.json.

    Each member's study bundle is built whole (data, codebook, statistics, report), spooled to
    disk past 64 MiB, and copied in as a stored member (a zip does not compress twice).
    """
    out = tempfile.SpooledTemporaryFile(max_size=64 * 2**20)  # noqa: SIM115 - returned open
    files: dict[str, dict[str, Any]] = {}
    with zipfile.ZipFile(out, "w", compression=zipfile.ZIP_DEFLATED) as archive:

        def add(name: str, chunks: Iterator[bytes], *, stored: bool = False) -> None:
            digest, size = hashlib.sha256(), 0
            info = zipfile.ZipInfo(name, date_time=datetime.now(UTC).timetuple()[:6])
            info.compress_type = zipfile.ZIP_STORED if stored else zipfile.ZIP_DEFLATED
            with archive.open(info, "w", force_zip64=True) as member:
                for chunk in chunks:
                    digest.update(chunk)
                    size += len(chunk)
                    member.write(chunk)
            files[name] = {"sha256": digest.hexdigest(), "bytes": size}

        with Session(engine, expire_on_commit=False) as session:
            document = benchmark_document(session, benchmark)
            add("benchmark.json", iter([_json_bytes(document)]))
            comparison, _cells = benchmark_service.benchmark_comparison(
                session, benchmark, measures=measures
            )
            add("comparison.json", iter([_json_bytes(comparison)]))
            for member in document["members"]:
                study = get_study(session, member["study"])
                nested = bundle_service.build_bundle(engine, study)
                add(member["bundle"], bundle_service.iter_file(nested), stored=True)
        manifest = {
            "schema": BENCHMARK_BUNDLE_SCHEMA,
            "benchmark": {"slug": benchmark.slug, "name": benchmark.name},
            "created_at": datetime.now(UTC).isoformat(),
            "hcbench_version": __version__,
            "files": files,
        }
        archive.writestr("manifest.json", _json_bytes(manifest))
    out.seek(0)
    return out


# --------------------------------------------------------------------------------------------
# Importing
# --------------------------------------------------------------------------------------------


def _nested(bundle: Any, name: str) -> IO[bytes]:
    """A member study bundle copied out (its SHA-256 checked against the manifest), rewound."""
    file = tempfile.SpooledTemporaryFile(max_size=64 * 2**20)  # noqa: SIM115 - returned open
    digest = hashlib.sha256()
    for chunk in bundle.chunks(name):
        digest.update(chunk)
        file.write(chunk)
    bundle._check_hash(name, digest.hexdigest())
    file.seek(0)
    return file


def _checked_document(bundle: Any) -> dict[str, Any]:
    document = bundle.json("benchmark.json")
    members = document.get("members") if isinstance(document, dict) else None
    if (
        not isinstance(document, dict)
        or document.get("schema") != BENCHMARK_BUNDLE_SCHEMA
        or not isinstance(members, list)
        or not all(isinstance(m, dict) and isinstance(m.get("study"), str) for m in members)
    ):
        raise InvalidInput(
            f"benchmark.json is not an {BENCHMARK_BUNDLE_SCHEMA} document; use a bundle made "
            "by GET /api/benchmarks/{slug}/bundle.zip, unchanged."
        )
    return document


def import_benchmark_bundle(
    session: Session,
    data: IO[bytes],
    *,
    prefix: str = "",
    slug: str | None = None,
    actor: User | None,
) -> Benchmark:
    """Import every member study, then recreate the benchmark with its maps and replications.

    ``prefix`` is put before every member study's slug (``lab-b-`` makes ``carton`` into
    ``lab-b-carton``); ``slug`` names the new benchmark (default: the bundle's). A taken slug is
    refused, never merged: the bundle's studies are imported whole, as new studies.

    Raises
    ------
    InvalidInput
        Not a benchmark bundle; a member bundle damaged or altered; a member's protocol hash
        differs from the one benchmark.json records; a membership check refuses (the reason
        is kept); a limit of :mod:`app.services.bundles` is exceeded.
    PayloadTooLarge
        A member over the study bundle's size limits.
    Conflict
        A study or the benchmark slug exists (import with ``prefix`` / ``slug``).
    """
    bundle = bundle_service.CheckedBundle(data, schema=BENCHMARK_BUNDLE_SCHEMA)
    document = _checked_document(bundle)
    target = slug or str(document.get("slug") or "")
    members = document["members"]
    new_slug = {m["study"]: f"{prefix}{m['study']}" for m in members}
    for name in [target, *new_slug.values()]:
        try:
            check_slug(name)
        except ValueError as exc:
            raise InvalidInput(f"slug {name!r}: {exc}") from None
    if session.exec(select(Benchmark).where(Benchmark.slug == target)).first() is not None:
        raise Conflict(
            f"A benchmark with slug {target!r} exists already; import with ?slug=another-slug."
        )
    taken = sorted(
        session.exec(select(Study.slug).where(col(Study.slug).in_(list(new_slug.values()))))
    )
    if taken:
        raise Conflict(
            f"Studies {taken} exist already: the bundle's member studies are imported as new "
            "studies, never merged; import with ?prefix= (e.g. ?prefix=lab-b-) to name them "
            "apart."
        )
    # Every member's recorded hash is checked against its nested bundle before anything is
    # written, so a mismatch leaves the database as it was.
    nested: dict[str, IO[bytes]] = {}
    created: list[int] = []
    benchmark: Benchmark | None = None
    try:
        for member in members:
            name = f"{STUDIES_DIR}/{member['study']}.zip"
            file = nested[member["study"]] = _nested(bundle, name)
            inner = bundle_service.CheckedBundle(file)
            recorded = inner.manifest.get("protocol_sha256")
            if recorded != member.get("protocol_sha256"):
                raise InvalidInput(
                    f"Member {member['study']!r}: benchmark.json records protocol SHA-256 "
                    f"{member.get('protocol_sha256')}, its study bundle {recorded}: the bundle "
                    "was altered. Export it again."
                )
            file.seek(0)
        for member in members:
            study = bundle_service.import_bundle(
                session,
                nested[member["study"]],
                mode="data",
                slug=new_slug[member["study"]],
                actor=actor,
            )
            created.append(study.id)  # type: ignore[arg-type]
            if protocol_sha256(study) != member["protocol_sha256"]:
                raise InvalidInput(
                    f"Member {member['study']!r} imported with protocol SHA-256 "
                    f"{protocol_sha256(study)}, but the bundle records "
                    f"{member['protocol_sha256']}; refused."
                )
        try:
            created_benchmark = BenchmarkCreate(
                slug=target,
                name=document.get("name") or target,
                description=document.get("description") or "",
                conditions=document.get("conditions") or [],
            )
        except ValidationError as exc:
            raise InvalidInput(f"benchmark.json: {exc}") from None
        benchmark = benchmark_service.create_benchmark(
            session, benchmark_create=created_benchmark, actor=actor
        )
        for member in members:
            original = member.get("replication_of")
            try:
                benchmark_service.add_study(
                    session,
                    benchmark=benchmark,
                    member_add=BenchmarkStudyAdd(
                        study=new_slug[member["study"]],
                        condition_map={
                            code: label
                            for code, label in (member.get("condition_map") or {}).items()
                        },
                        replication_of=new_slug.get(original) if original else None,
                    ),
                    actor=actor,
                )
            except (Conflict, InvalidInput, ValidationError) as exc:
                reason = exc.detail if isinstance(exc, DomainError) else str(exc)
                raise (Conflict if isinstance(exc, Conflict) else InvalidInput)(
                    f"Member {member['study']!r} cannot join the imported benchmark: {reason}"
                ) from None
        for model in document.get("dependence_models") or []:
            session.add(_model_row(model, benchmark, actor))
        session.commit()
    except Exception:
        session.rollback()
        if benchmark is not None and benchmark.id is not None:
            stale = session.get(Benchmark, benchmark.id)
            if stale is not None:
                session.delete(stale)
        if created:
            # Trials and sessions first: they name the study's conditions without a cascade;
            # everything else goes with the study by the database's ON DELETE CASCADE.
            for table in (Trial, StudySession, Study):
                key = Study.id if table is Study else table.study_id  # type: ignore[attr-defined]
                session.execute(sa.delete(table).where(col(key).in_(created)))
        session.commit()
        raise
    finally:
        for file in nested.values():
            file.close()
    return benchmark


def _model_row(model: Any, benchmark: Benchmark, actor: User | None) -> DependenceModelRow:
    """A dependence model as the bundle stored it (artefact text unchanged: its hash holds)."""
    try:
        return DependenceModelRow(
            benchmark_id=benchmark.id,  # type: ignore[arg-type]
            name=str(model["name"]),
            version=int(model["version"]),
            measure=str(model["measure"]),
            created_at=datetime.fromisoformat(model["created_at"]),
            created_by_id=actor.id if actor else None,
            artefact=str(model["artefact"]),
            training_sha256=str(model["training_sha256"]),
            skill=dict(model.get("skill") or {}),
        )
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise InvalidInput(
            f"benchmark.json has a dependence model it cannot be read from ({exc!r}); export "
            "the bundle again."
        ) from None
