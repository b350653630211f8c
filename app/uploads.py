"""How many uploads the server reads at once: a request over the limit is refused, not queued."""

from __future__ import annotations

import tempfile
import threading
from typing import IO

from starlette.datastructures import UploadFile
from starlette.requests import Request

from app.errors import InvalidInput

__all__ = ["UPLOAD_RETRY_AFTER_S", "UPLOAD_SPOOL_BYTES", "UploadSlots", "spooled_body"]

#: How much of an upload stays in memory; the rest goes to a temporary file (TMPDIR).
UPLOAD_SPOOL_BYTES = 1 << 20

#: What a refused upload is told to wait (Retry-After); an import takes seconds to a minute.
UPLOAD_RETRY_AFTER_S = 30


class UploadSlots:
    """At most ``limit`` uploads held at once; :meth:`try_acquire` never waits."""

    def __init__(self, limit: int) -> None:
        self.limit = limit
        self._held = 0
        self._lock = threading.Lock()

    @property
    def held(self) -> int:
        return self._held

    def try_acquire(self) -> bool:
        with self._lock:
            if self._held >= self.limit:
                return False
            self._held += 1
            return True

    def release(self) -> None:
        with self._lock:
            self._held = max(0, self._held - 1)


async def spooled_body(request: Request, *, when_empty: str) -> IO[bytes]:
    """The raw request body in a temporary file (never more than ``UPLOAD_SPOOL_BYTES`` of it
    in memory), at its start; InvalidInput(``when_empty``) for an empty body.

    BodySizeLimitMiddleware stops a body past the route's limit with 413 while it streams.
    The caller closes the file.
    """
    spool = tempfile.SpooledTemporaryFile(max_size=UPLOAD_SPOOL_BYTES)  # noqa: SIM115 - caller closes
    try:
        async for chunk in request.stream():
            spool.write(chunk)
    except BaseException:
        spool.close()
        raise
    if spool.tell() == 0:
        spool.close()
        raise InvalidInput(when_empty)
    spool.seek(0)
    return spool


async def uploaded_bundle(request: Request) -> IO[bytes]:
    """The zip from a multipart form (field ``bundle``) or the raw request body, on disk.

    Called once the user is known (the dependencies ran) and holds an upload place. The body
    streams into a temporary file (the system's, ``TMPDIR``), never more than
    ``UPLOAD_SPOOL_BYTES`` of it in memory; BodySizeLimitMiddleware stops it at
    HCBENCH_MAX_BUNDLE_BYTES with 413.
    """
    content_type = request.headers.get("content-type", "")
    if content_type.startswith("multipart/form-data"):
        # Starlette spools each file part to disk past 1 MiB; other fields stay small.
        form = await request.form(max_files=1, max_fields=10)
        upload = form.get("bundle")
        if not isinstance(upload, UploadFile):
            await form.close()
            raise InvalidInput(
                "Send the bundle as the form field 'bundle' (curl -F bundle=@demo-bundle.zip), "
                "or as the raw body with Content-Type: application/zip."
            )
        return upload.file
    body = await spooled_body(
        request,
        when_empty=(
            "The request has no body: send the bundle.zip (curl --data-binary @demo-bundle.zip "
            "-H 'Content-Type: application/zip')."
        ),
    )
    return body
