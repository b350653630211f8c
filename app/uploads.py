"""How many uploads the server reads at once: a request over the limit is refused, not queued."""

from __future__ import annotations

import threading

__all__ = ["UPLOAD_RETRY_AFTER_S", "UploadSlots"]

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
