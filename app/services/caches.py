"""In-process caches of what is computed from a study's data, and the data's version.

A value is kept under a key that ends with the version of the data it was computed from
(:func:`study_data_version`), so a change makes a new key rather than a stale answer; the
oldest keys fall out (LRU). Each app instance keeps its own.
"""

from __future__ import annotations

import logging
import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable
from typing import Any

import sqlalchemy as sa
from sqlmodel import Session, select

from app.models import AuditEvent, Participant, Response, RobotSummary, StudySession, Trial

logger = logging.getLogger(__name__)


def database_of(session: Session) -> str:
    """Which database the session reads (no password): part of every key, since one process
    may serve (or test) several."""
    return session.get_bind().url.render_as_string(hide_password=True)


def study_data_version(session: Session, study_id: int) -> tuple[Any, ...]:
    """The version of one study's data: what a change to another study, or a sign-in, leaves
    alone (unlike :func:`app.services.results.data_version`, the whole database's).

    Every change a service makes to a study writes an audit event naming it, in the same
    transaction; bulk writes (demo data, bundle imports) add rows whose newest ids per study
    move as well. Each is a ``max(id)`` over the table's study index.
    """
    tables = (AuditEvent, Participant, StudySession, Trial, Response, RobotSummary)
    newest = [
        sa.select(sa.func.max(table.id)).where(table.study_id == study_id).scalar_subquery()
        for table in tables
    ]
    return tuple(session.exec(select(*newest)).one())


class ResultsCache:
    """A small in-process LRU cache of computed views (and quality counts), one computation
    per key at a time.

    Concurrent requests for the same key wait for the first one's result instead of
    computing it again; each app instance keeps its own (the key holds the data version, so
    instances never serve each other's stale numbers).
    """

    def __init__(self, size: int = 16) -> None:
        self.size = size
        self._views: OrderedDict[Hashable, Any] = OrderedDict()
        self._locks: dict[Hashable, threading.Lock] = {}
        self._newest: dict[Hashable, Hashable] = {}  # key without its version -> newest key
        self._refreshing: dict[Hashable, threading.Event] = {}
        self._guard = threading.Lock()
        self.hits = self.misses = 0

    def has(self, key: tuple[Hashable, ...]) -> bool:
        with self._guard:
            return key in self._views

    def newest(self, base: tuple[Hashable, ...]) -> Any | None:
        """The most recently stored value whose key starts with ``base`` (any version)."""
        with self._guard:
            return self._views.get(self._newest.get(base))

    def refresh_in_background(
        self, key: tuple[Hashable, ...], compute: Callable[[], Any]
    ) -> threading.Event:
        """Compute ``key`` in a thread of its own, unless that is already under way; the
        event is set when it is done."""
        with self._guard:
            if key in self._refreshing:
                return self._refreshing[key]
            done = self._refreshing[key] = threading.Event()

        def run() -> None:
            try:
                self.get(key, compute)
            except Exception:
                logger.exception("could not refresh the results view in the background")
            finally:
                with self._guard:
                    self._refreshing.pop(key, None)
                done.set()

        threading.Thread(target=run, name="results-refresh", daemon=True).start()
        return done

    def get(self, key: Hashable, compute: Callable[[], Any]) -> Any:
        with self._guard:
            lock = self._locks.setdefault(key, threading.Lock())
        with lock:
            with self._guard:
                if key in self._views:
                    self._views.move_to_end(key)
                    self.hits += 1
                    return self._views[key]
            view = compute()
            with self._guard:
                self.misses += 1
                self._views[key] = view
                if isinstance(key, tuple):
                    self._newest[key[:-1]] = key
                while len(self._views) > self.size:
                    old, _ = self._views.popitem(last=False)
                    self._locks.pop(old, None)
            return view

    def clear(self) -> None:
        with self._guard:
            self._views.clear()
            self._locks.clear()
            self._newest.clear()
