"""The reproducibility bundle: one zip with a study's protocol, data, codebook, statistics, report.

Layout (docs/export-codebook.md, "The bundle")::

    manifest.json        schema hcbench.bundle/1, the study, protocol hash, SHA-256 of every file
    protocol.json        the protocol export (GET /api/studies/{slug}/protocol) with its sha256
    data/<dataset>.csv   every export dataset, as GET /export/<dataset>.csv gives it
    codebook.json, codebook.csv
    statistics.json      GET /statistics (default filters)
    report.html          the offline HTML report (plotly inlined)

:func:`import_bundle` recreates a study from a bundle: ``mode="protocol"`` a new study with the
protocol only; ``mode="data"`` with its participants, visits, trials, responses, answers and
robot summaries as well (through :func:`app.services.frame_writer.write_study_frames`), so its
statistics are those of the bundle. Unsafe or damaged bundles are refused before anything is
written: paths outside the bundle, oversized members, members packed like a zip bomb (over
100:1) or unpacking to more than they declare, missing or unreadable members, a file
whose SHA-256 differs from the manifest, a protocol whose hash differs from the one recorded.
"""

from __future__ import annotations

import hashlib
import json
import posixpath
import struct
import tempfile
import zipfile
import zlib
from collections.abc import Iterator
from datetime import UTC, datetime
from typing import IO, Any, Literal

import pandas as pd
import sqlalchemy as sa
from sqlmodel import Session, select

from analysis.frames import LIST_DTYPES
from app import __version__
from app.errors import Conflict, InvalidInput, PayloadTooLarge
from app.models import Study, User
from app.models.types import check_slug
from app.services import exports as export_service
from app.services.frame_loader import protocol_sha256
from app.services.frame_writer import write_study_frames
from app.services.protocols import export_document, validate_protocol
from app.services.statistics import filtered_statistics, render_statistics
from app.services.studies import create_study_with_protocol

__all__ = [
    "BUNDLE_SCHEMA",
    "CheckedBundle",
    "MAX_COMPRESSION_RATIO",
    "MAX_JSON_MEMBER_BYTES",
    "MAX_MEMBERS",
    "MAX_MEMBER_BYTES",
    "MAX_TOTAL_BYTES",
    "build_bundle",
    "import_bundle",
    "iter_file",
]

BUNDLE_SCHEMA = "hcbench.bundle/1"
#: Largest uncompressed member and whole bundle accepted on import (zip bombs stop here).
MAX_MEMBER_BYTES = 512 * 2**20
MAX_TOTAL_BYTES = 2 * 2**30
#: JSON members (manifest, protocol, codebook, statistics) are parsed whole: kept small.
MAX_JSON_MEMBER_BYTES = 16 * 2**20
#: Deflate packs text 3 to 20 times; a member packed over 100 times is a zip bomb.
MAX_COMPRESSION_RATIO = 100
#: Below this a member may be packed as tightly as it likes: it cannot hurt.
RATIO_CHECKED_ABOVE_BYTES = 2**20
#: A bundle has about twenty members; its central directory is read whole before anything.
MAX_MEMBERS = 1000
_READ_CHUNK_BYTES = 2**20
DATA_DIR = "data"
# The datasets a data import needs; the others (allocation, audit, robot-summaries) are for
# reading and are recreated by the import itself.
_DATA_NEEDED = ("participants", "trials", "answers", "responses", "robot-baselines")
# Columns the exports gained after the first bundles (issue 14), which the import does not
# need: bundles made before them import with the columns empty. The datasets added since
# (cells, wide, quality-flags, trajectories, the long list tables) are not read at all.
_ADDED_SINCE_BUNDLE_1 = (
    "participant_status",
    "session_status",
    "excluded_by_review",
    "source",
)

ImportMode = Literal["protocol", "data"]


# --------------------------------------------------------------------------------------------
# Building
# --------------------------------------------------------------------------------------------


#: What :func:`build_bundle` writes with ``data_only=True``: the datasets the import reads
#: and the long tables of their list columns.
DATA_ONLY_DATASETS = (
    "participants",
    "participants-sequence",
    "trials",
    "trials-people",
    "trials-near-speed-samples-mps",
    "answers",
    "responses",
    "robot-baselines",
)


def build_bundle(engine: sa.Engine, study: Study, *, data_only: bool = False) -> IO[bytes]:
    """The bundle as a temporary file (rewound), datasets written one batch at a time.

    ``data_only`` writes only the protocol and :data:`DATA_ONLY_DATASETS` (no codebook,
    statistics or report; the manifest says ``"data_only": true``): what an import needs,
    at a fraction of the cost (the demo's replication is made so).
    """
    out = tempfile.SpooledTemporaryFile(max_size=64 * 2**20)  # noqa: SIM115 - returned open
    files: dict[str, dict[str, Any]] = {}
    with zipfile.ZipFile(out, "w", compression=zipfile.ZIP_DEFLATED) as archive:

        def add(name: str, chunks: Iterator[bytes]) -> None:
            digest, size = hashlib.sha256(), 0
            with archive.open(name, "w", force_zip64=True) as member:
                for chunk in chunks:
                    digest.update(chunk)
                    size += len(chunk)
                    member.write(chunk)
            files[name] = {"sha256": digest.hexdigest(), "bytes": size}

        with Session(engine) as session:
            document = export_document(study)
            add("protocol.json", iter([_json_bytes(document)]))
            for dataset in DATA_ONLY_DATASETS if data_only else export_service.DATASETS:
                file = export_service.export_file(engine, study, dataset, "csv")
                add(f"{DATA_DIR}/{dataset}.csv", file.chunks)
            if not data_only:
                book = export_service.codebook_document(session, study)
                add("codebook.json", iter([_json_bytes(book)]))
                add("codebook.csv", iter([export_service.codebook_csv(book).encode()]))
                statistics, filtered = filtered_statistics(session, study)
                add("statistics.json", iter([_json_bytes(statistics)]))
                page = render_statistics(
                    statistics, "html", title=study.name, trials=filtered.trials
                )
                add("report.html", iter([page.encode()]))
            manifest = {
                "schema": BUNDLE_SCHEMA,
                "study": {"slug": study.slug, "name": study.name, "version": study.version},
                "protocol_sha256": protocol_sha256(study),
                "synthetic": export_service.study_is_synthetic(session, study),
                "created_at": datetime.now(UTC).isoformat(),
                "hcbench_version": __version__,
                **({"data_only": True} if data_only else {}),
                "files": files,
            }
        archive.writestr("manifest.json", _json_bytes(manifest))
    out.seek(0)
    return out


def _json_bytes(document: Any) -> bytes:
    return (json.dumps(document, indent=2, ensure_ascii=False) + "\n").encode()


def iter_file(file: IO[bytes], chunk_bytes: int = 1 << 20) -> Iterator[bytes]:
    """A file's bytes in chunks, closing it at the end."""
    try:
        while chunk := file.read(chunk_bytes):
            yield chunk
    finally:
        file.close()


# --------------------------------------------------------------------------------------------
# Importing
# --------------------------------------------------------------------------------------------


def _safe_name(name: str) -> bool:
    if not name or name.startswith(("/", "\\")) or "\\" in name or ":" in name:
        return False
    parts = name.split("/")
    return ".." not in parts and posixpath.normpath(name) == name.rstrip("/")


def member_limit(name: str) -> int:
    """The most bytes a member may unpack to: JSON is parsed whole, so it gets less."""
    if name.endswith(".json"):
        return min(MAX_JSON_MEMBER_BYTES, MAX_MEMBER_BYTES)
    return MAX_MEMBER_BYTES


def _check_directory(data: IO[bytes]) -> None:
    """Refuse a zip whose central directory alone would be large, before parsing it."""
    end = zipfile._EndRecData(data)  # type: ignore[attr-defined]  # stdlib, stable since 2.x
    data.seek(0)
    if end is None:
        return  # ZipFile says "not a zip file" next
    entries, directory_bytes = end[zipfile._ECD_ENTRIES_TOTAL], end[zipfile._ECD_SIZE]  # type: ignore[attr-defined]
    if entries > MAX_MEMBERS or directory_bytes > MAX_MEMBERS * 1024:
        raise InvalidInput(
            f"The bundle lists {entries} members ({directory_bytes} bytes of directory), over "
            f"the limit of {MAX_MEMBERS}: it is not a bundle made by hcbench; refused."
        )


def _check_sizes(infos: list[zipfile.ZipInfo]) -> None:
    """Declared sizes within the limits, and no member packed like a zip bomb."""
    total = 0
    for info in infos:
        ratio = info.file_size / max(info.compress_size, 1)
        if info.file_size > RATIO_CHECKED_ABOVE_BYTES and ratio > MAX_COMPRESSION_RATIO:
            raise InvalidInput(
                f"Bundle member {info.filename} packs {info.file_size} bytes into "
                f"{info.compress_size} (a ratio of {ratio:.0f}:1, over the limit of "
                f"{MAX_COMPRESSION_RATIO}:1): refused as a zip bomb. Send a bundle made by "
                "hcbench, unchanged."
            )
        limit = member_limit(info.filename)
        if info.file_size > limit:
            raise PayloadTooLarge(
                f"Bundle member {info.filename} unpacks to {info.file_size} bytes, over the "
                f"limit of {limit} for it; refused."
            )
        if info.compress_type == zipfile.ZIP_STORED and info.compress_size != info.file_size:
            raise InvalidInput(
                f"Bundle member {info.filename} is stored uncompressed but declares "
                f"{info.compress_size} bytes packed and {info.file_size} unpacked: the bundle "
                "is damaged. Export it again."
            )
        total += info.file_size
    if total > MAX_TOTAL_BYTES:
        raise PayloadTooLarge(
            f"The bundle unpacks to {total} bytes, over the limit of {MAX_TOTAL_BYTES}."
        )


class CheckedBundle:
    """The checked members of an uploaded zip: names are safe, sizes bounded, hashes right.

    Sizes are checked twice: the declared ones (and their compression ratio) before any
    member is unpacked, and the bytes actually unpacked while reading, which may not exceed
    the declared size nor the member's limit (declared sizes can lie).
    """

    def __init__(self, data: IO[bytes], *, schema: str = BUNDLE_SCHEMA) -> None:
        # ``schema``: a benchmark bundle (app.services.benchmark_bundles) is checked the same way.
        try:
            _check_directory(data)
            self.archive = zipfile.ZipFile(data)
        except (zipfile.BadZipFile, OSError, ValueError, struct.error):
            raise InvalidInput(
                "The upload is not a zip file: send the bundle.zip made by "
                "GET /api/studies/{slug}/export/bundle.zip, unchanged."
            ) from None
        infos = self.archive.infolist()
        names = [i.filename for i in infos]
        unsafe = [n for n in names if not _safe_name(n)]
        if unsafe:
            raise InvalidInput(
                f"The bundle has member paths that point outside it: {unsafe[:3]}; refused. "
                "Use a bundle made by hcbench."
            )
        if len(set(names)) != len(names):
            raise InvalidInput("The bundle names a member twice; refused.")
        _check_sizes(infos)
        self.infos = {info.filename: info for info in infos}
        self.names = set(names)
        self.manifest = self.json("manifest.json", checked=False)
        if self.manifest.get("schema") != schema or not isinstance(
            self.manifest.get("files"), dict
        ):
            raise InvalidInput(
                f"manifest.json is not an {schema} manifest; use a bundle made by hcbench."
            )

    def chunks(self, name: str) -> Iterator[bytes]:
        """The member's bytes as they unpack, stopped at its declared size and its limit."""
        if name not in self.names:
            raise InvalidInput(f"The bundle has no {name}; it is incomplete. Export it again.")
        declared = self.infos[name].file_size
        cap = min(declared, member_limit(name))
        unpacked = 0
        try:
            with self.archive.open(name) as member:
                while chunk := member.read(_READ_CHUNK_BYTES):
                    unpacked += len(chunk)
                    if unpacked > cap:
                        raise InvalidInput(
                            f"Bundle member {name} unpacks to more than "
                            + (
                                f"its declared {declared} bytes: the bundle was altered; refused."
                                if unpacked > declared
                                else f"the limit of {cap} bytes for it; refused."
                            )
                        )
                    yield chunk
        except (zipfile.BadZipFile, OSError, ValueError, EOFError, zlib.error) as exc:
            raise InvalidInput(
                f"Bundle member {name} is damaged ({exc}); export it again."
            ) from None

    def read(self, name: str, *, checked: bool = True) -> bytes:
        data = b"".join(self.chunks(name))
        if checked:
            self._check_hash(name, hashlib.sha256(data).hexdigest())
        return data

    def _check_hash(self, name: str, actual: str) -> None:
        expected = (self.manifest["files"].get(name) or {}).get("sha256")
        if expected is None:
            raise InvalidInput(f"manifest.json does not list {name}; the bundle was altered.")
        if actual != expected:
            raise InvalidInput(
                f"{name} does not match its SHA-256 in manifest.json: the bundle was altered "
                "or damaged. Export it again."
            )

    def json(self, name: str, *, checked: bool = True) -> Any:
        try:
            return json.loads(self.read(name, checked=checked))
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise InvalidInput(f"Bundle member {name} is not valid JSON ({exc}).") from None

    def frame(self, dataset: str, factors: list[str]) -> pd.DataFrame:
        name = f"{DATA_DIR}/{dataset}.csv"
        # Checked in one streaming pass, then parsed from the archive: never held as bytes.
        digest = hashlib.sha256()
        for chunk in self.chunks(name):
            digest.update(chunk)
        self._check_hash(name, digest.hexdigest())
        try:
            with self.archive.open(name) as member:
                frame = pd.read_csv(member, keep_default_na=True)
        except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
            raise InvalidInput(f"Bundle member {name} is not a readable CSV ({exc}).") from None
        specs = export_service.dataset_columns(dataset, factors)
        for spec in specs:
            # A list column comes from its long member; bundles made before have it as JSON text.
            long_name = export_service.list_dataset_name(dataset, spec.name)
            if (
                spec.dtype in LIST_DTYPES
                and spec.name not in frame.columns
                and f"{DATA_DIR}/{long_name}.csv" in self.manifest.get("files", {})
            ):
                key = list(export_service.dataset_key(export_service.DATASETS[dataset]))
                long = self.frame(long_name, [])
                frame[spec.name] = export_service.nest_list_column(frame, long, key, spec)
        for spec in specs:
            if spec.name in _ADDED_SINCE_BUNDLE_1 and spec.name not in frame.columns:
                frame[spec.name] = None  # a bundle made before the column existed
        missing = [s.name for s in specs if s.name not in frame.columns]
        if missing:
            raise InvalidInput(f"{name} lacks the columns {missing[:5]}; export it again.")
        return _typed(frame, specs, name)


def _typed(frame: pd.DataFrame, specs: list[Any], name: str) -> pd.DataFrame:
    out = frame.copy()
    for spec in specs:
        values = out[spec.name]
        try:
            if spec.dtype in (*LIST_DTYPES, "json"):
                out[spec.name] = [
                    json.loads(v) if isinstance(v, str) else v if isinstance(v, list) else None
                    for v in values
                ]
            elif spec.dtype == "datetime":
                out[spec.name] = pd.to_datetime(values, utc=True, format="ISO8601")
            elif spec.dtype == "bool":
                out[spec.name] = values.map(
                    lambda v: (
                        v
                        if isinstance(v, bool)
                        else {"True": True, "False": False, "true": True, "false": False}.get(v)
                    )
                )
            elif spec.dtype == "int":
                out[spec.name] = pd.to_numeric(values).astype("Int64")
            elif spec.dtype == "float":
                out[spec.name] = pd.to_numeric(values).astype(float)
            else:
                out[spec.name] = values.astype(object).where(values.notna(), None)
        except (ValueError, TypeError) as exc:
            raise InvalidInput(f"{name}: column {spec.name} cannot be read ({exc}).") from None
    return out


def import_bundle(
    session: Session,
    data: IO[bytes],
    *,
    mode: ImportMode,
    slug: str | None = None,
    actor: User | None,
) -> Study:
    """Create a study from a bundle (``protocol``: the protocol only; ``data``: with its data).

    Raises
    ------
    InvalidInput
        The upload is not a bundle, has unsafe paths, misses or damages a member, or a hash
        does not match; the data do not fit the protocol. A member is packed like a zip bomb
        (over MAX_COMPRESSION_RATIO), or unpacks to more than it declares.
    PayloadTooLarge
        A member declares more than its limit (MAX_JSON_MEMBER_BYTES for JSON, else
        MAX_MEMBER_BYTES), or the whole more than MAX_TOTAL_BYTES.
    Conflict
        A study with the slug exists.
    """
    bundle = CheckedBundle(data)
    document = bundle.json("protocol.json")
    protocol = validate_protocol(document.get("protocol") if isinstance(document, dict) else None)
    recorded = document.get("sha256")
    if protocol.sha256() != recorded or bundle.manifest.get("protocol_sha256") != recorded:
        raise InvalidInput(
            f"The protocol's SHA-256 is {protocol.sha256()}, but the bundle records {recorded}: "
            "the protocol was changed after export. Export the bundle again."
        )
    target = slug or str((bundle.manifest.get("study") or {}).get("slug") or "")
    try:
        check_slug(target)
    except ValueError as exc:
        raise InvalidInput(f"slug: {exc}") from None
    if session.exec(select(Study).where(Study.slug == target)).first() is not None:
        raise Conflict(
            f"A study with slug {target!r} exists already; import with ?slug=another-slug."
        )
    frames: dict[str, pd.DataFrame] = {}
    if mode == "data":
        factors = [
            f
            for instrument in protocol.instruments
            for f in _instrument_factors(instrument.id, instrument.version)
        ]
        frames = {name: bundle.frame(name, factors) for name in _DATA_NEEDED}
    study = create_study_with_protocol(session, slug=target, protocol=protocol, actor=actor)
    if mode == "data":
        participants = frames["participants"]
        try:
            write_study_frames(
                session,
                study=study,
                answers=frames["answers"],
                trials=frames["trials"],
                participants=participants,
                robot_baselines=frames["robot-baselines"],
                responses=frames["responses"],
                synthetic=bool(participants["synthetic"].fillna(False).astype(bool).any()),
                source="import",
                actor=actor,
            )
        except Exception:
            # Nothing half-imported stays behind: the new study goes with its rows.
            session.rollback()
            session.delete(session.get(Study, study.id))
            session.commit()
            raise
    return study


def _instrument_factors(instrument_id: str, version: str | None) -> list[str]:
    from app.instruments import item_factor_map, load_instrument

    return list(dict.fromkeys(item_factor_map(load_instrument(instrument_id, version)).values()))
