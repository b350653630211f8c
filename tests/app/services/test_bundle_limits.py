"""Zip bombs and lying zips are refused before (or while) unpacking, in little memory."""

from __future__ import annotations

import io
import os
import struct
import tracemalloc
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import IO

import pytest
from sqlmodel import Session

from app.errors import DomainError, InvalidInput, PayloadTooLarge
from app.services import bundles as bundle_service

MiB = 2**20


def _bomb(path: Path, member: str, unpacked_bytes: int) -> Path:
    """A zip whose ``member`` is ``unpacked_bytes`` of spaces (about 1000:1), written streaming."""
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        archive.writestr("manifest.json", b'{"schema": "hcbench.bundle/1", "files": {}}')
        with archive.open(member, "w", force_zip64=True) as out:
            for _ in range(unpacked_bytes // MiB):
                out.write(b" " * MiB)
    return path


@pytest.fixture(scope="module")
def protocol_bomb(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _bomb(tmp_path_factory.mktemp("bomb") / "bomb.zip", "protocol.json", 200 * MiB)


def _refusal(db: Session, data: IO[bytes]) -> tuple[DomainError, int]:
    """The error import_bundle raises on ``data``, and the peak of traced memory meanwhile."""
    tracemalloc.start()
    try:
        with pytest.raises(DomainError) as refused:
            bundle_service.import_bundle(db, data, mode="protocol", actor=None)
        return refused.value, tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_a_protocol_bomb_is_refused_unopened(db: Session, protocol_bomb: Path) -> None:
    assert protocol_bomb.stat().st_size < 1 * MiB  # 200 MiB of spaces packed into ~200 KiB
    with protocol_bomb.open("rb") as data:
        error, peak = _refusal(db, data)
    assert isinstance(error, InvalidInput)
    assert "protocol.json" in error.detail and "zip bomb" in error.detail
    assert f"{bundle_service.MAX_COMPRESSION_RATIO}:1" in error.detail
    assert peak < 4 * MiB, f"peak {peak / MiB:.1f} MiB"


def _patch_sizes(data: bytes, member: str, **sizes: int) -> bytes:
    """``data`` with ``member``'s sizes rewritten in its local header and the central directory."""
    patched = bytearray(data)
    name = member.encode()
    # Central directory entry: signature, then sizes at offsets 20 (packed) and 24 (unpacked).
    at = patched.find(b"PK\x01\x02")
    while at != -1:
        name_length = struct.unpack_from("<H", patched, at + 28)[0]
        if patched[at + 46 : at + 46 + name_length] == name:
            if "unpacked" in sizes:
                struct.pack_into("<I", patched, at + 24, sizes["unpacked"])
            local = struct.unpack_from("<I", patched, at + 42)[0]
            if "unpacked" in sizes:
                struct.pack_into("<I", patched, local + 22, sizes["unpacked"])
        at = patched.find(b"PK\x01\x02", at + 4)
    return bytes(patched)


def test_a_member_that_unpacks_past_its_declared_size_is_refused(db: Session) -> None:
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        archive.writestr("manifest.json", b'{"schema": "hcbench.bundle/1", "files": {}}')
        archive.writestr("protocol.json", b" " * (8 * MiB) + b"{}")
    lying = _patch_sizes(out.getvalue(), "protocol.json", unpacked=1000)
    with zipfile.ZipFile(io.BytesIO(lying)) as check:  # the header now says 1000 bytes
        assert check.getinfo("protocol.json").file_size == 1000
    error, peak = _refusal(db, io.BytesIO(lying))
    assert isinstance(error, InvalidInput) and "protocol.json" in error.detail
    assert peak < 4 * MiB, f"peak {peak / MiB:.1f} MiB"


def _zip(members: dict[str, bytes], compression: int = zipfile.ZIP_DEFLATED) -> io.BytesIO:
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w", compression=compression) as archive:
        for name, content in members.items():
            archive.writestr(name, content)
    out.seek(0)
    return out


Case = Callable[[], io.BytesIO]


@pytest.mark.parametrize(
    ("make", "error_type", "words"),
    [
        pytest.param(
            lambda: _zip({f"m{i}.txt": b"" for i in range(bundle_service.MAX_MEMBERS + 1)}),
            InvalidInput,
            [f"{bundle_service.MAX_MEMBERS + 1} members", f"limit of {bundle_service.MAX_MEMBERS}"],
            id="too many members",
        ),
        pytest.param(
            lambda: _zip({"protocol.json": os.urandom(2 * MiB)}, zipfile.ZIP_STORED),
            PayloadTooLarge,
            ["protocol.json", f"limit of {MiB} for it"],
            id="json member over its own limit",
        ),
    ],
)
def test_declared_sizes_and_counts_are_checked_first(
    db: Session,
    monkeypatch: pytest.MonkeyPatch,
    make: Case,
    error_type: type[DomainError],
    words: list[str],
) -> None:
    monkeypatch.setattr(bundle_service, "MAX_JSON_MEMBER_BYTES", MiB)
    error, _peak = _refusal(db, make())
    assert isinstance(error, error_type), error
    for word in words:
        assert word in error.detail, error.detail


def test_a_real_bundle_stays_within_the_limits(db: Session) -> None:
    """The bundles hcbench makes pass these checks: ratio, JSON sizes, member count."""
    from app.services.demo import load_demo_study

    study = load_demo_study(db)
    assert study is not None
    engine = db.get_bind()
    bundle = bundle_service.build_bundle(engine, study)  # type: ignore[arg-type]
    with zipfile.ZipFile(bundle) as archive:
        for info in archive.infolist():
            limit = bundle_service.member_limit(info.filename)
            assert info.file_size <= limit
            assert (
                info.file_size / max(info.compress_size, 1) < bundle_service.MAX_COMPRESSION_RATIO
            )
    bundle.seek(0)
    copy = bundle_service.import_bundle(db, bundle, mode="protocol", slug="copy", actor=None)
    assert copy.slug == "copy"
