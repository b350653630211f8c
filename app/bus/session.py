"""The server's Zenoh session: retrying until it opens, and what /healthz says about it.

The configuration itself (multicast scouting and gossip off, only the given endpoints) is the
wire package's :mod:`hcbench_wire.zenoh_config`, shared with robots.
"""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable, Sequence
from typing import Any

import zenoh

from app.config import Settings
from hcbench_wire.clock import utcnow
from hcbench_wire.zenoh_config import (
    NO_SECURITY,
    Mode,
    ZenohSecurity,
    close_quietly,
    open_session,
)

logger = logging.getLogger(__name__)


def security_from_settings(settings: Settings) -> ZenohSecurity:
    """The server's Zenoh credentials from its ``HCBENCH_ZENOH_*`` settings (empty: off)."""
    return ZenohSecurity(
        username=settings.zenoh_username or None,
        password=settings.zenoh_password or None,
        tls_ca=settings.zenoh_tls_ca or None,
        tls_cert=settings.zenoh_tls_cert or None,
        tls_key=settings.zenoh_tls_key or None,
        mtls=settings.zenoh_tls_mtls,
    )


class BusConnection:
    """Keeps trying to open the Zenoh session until it opens or :meth:`stop` is called.

    ``on_open(session)`` declares what the app needs (subscribers, queryables); if it raises,
    the session is closed and opening is retried. The wait between attempts doubles from
    ``retry_initial_s`` up to ``retry_max_s``.
    """

    def __init__(
        self,
        *,
        mode: Mode,
        listen: Sequence[str],
        connect: Sequence[str],
        on_open: Callable[[zenoh.Session], None],
        security: ZenohSecurity = NO_SECURITY,
        retry_initial_s: float = 0.5,
        retry_max_s: float = 30.0,
    ) -> None:
        self.mode, self.listen, self.connect = mode, list(listen), list(connect)
        self._on_open = on_open
        self.security = security
        self._retry_initial_s = retry_initial_s
        self._retry_max_s = retry_max_s
        self._session: zenoh.Session | None = None
        self._stopping = threading.Event()
        self._first_attempt = threading.Event()
        self._thread: threading.Thread | None = None
        self.state = "starting"
        self.error: str | None = None
        self.attempts = 0
        self.opened_at: str | None = None

    @property
    def session(self) -> zenoh.Session | None:
        """The open session, or None while it is not (yet) open."""
        return self._session

    def start(self, wait_s: float = 5.0) -> None:
        """Start trying in the background; return after the first attempt (or ``wait_s``)."""
        self._thread = threading.Thread(target=self._run, name="hcbench-bus-open", daemon=True)
        self._thread.start()
        self._first_attempt.wait(wait_s)

    def _run(self) -> None:
        delay = self._retry_initial_s
        while not self._stopping.is_set():
            self.attempts += 1
            session = None
            try:
                session = open_session(
                    mode=self.mode,
                    listen=self.listen,
                    connect=self.connect,
                    security=self.security,
                )
                self._on_open(session)
            except Exception as exc:
                close_quietly(session)
                self.state, self.error = "retrying", f"{exc.__class__.__name__}: {exc}"
                logger.warning(
                    "Zenoh session did not open (attempt %d, next in %.1f s): %s",
                    self.attempts,
                    delay,
                    exc,
                )
                self._first_attempt.set()
                self._stopping.wait(delay)
                delay = min(delay * 2, self._retry_max_s)
                continue
            self._session = session
            self.state, self.error, self.opened_at = "open", None, utcnow().isoformat()
            logger.info("Zenoh session open (%s, listen %s, connect %s)", *self._endpoints())
            self._first_attempt.set()
            return

    def _endpoints(self) -> tuple[str, list[str], list[str]]:
        return self.mode, self.listen, self.connect

    def stop(self) -> None:
        """Stop retrying and close the session."""
        self._stopping.set()
        if self._thread is not None:
            self._thread.join(timeout=10)
        session, self._session = self._session, None
        close_quietly(session)
        self.state = "stopped"

    def health(self) -> dict[str, Any]:
        """What /healthz shows: open or not, why not, and who is connected."""
        report: dict[str, Any] = {
            "state": self.state,
            "mode": self.mode,
            "listen": self.listen,
            "connect": self.connect,
            "attempts": self.attempts,
            "security": self.security.describe(),
        }
        session = self._session
        if session is None:
            report["ok"] = False
            report["error"] = self.error or "the Zenoh session is not open yet"
            if self.error and self.security.enabled and self.connect:
                # A router refusing credentials or a certificate looks like "unable to connect".
                report["error"] += (
                    "; check HCBENCH_ZENOH_USERNAME/PASSWORD and the TLS files against the "
                    "router's configuration"
                )
            return report
        info = session.info
        routers, peers = len(info.routers_zid()), len(info.peers_zid())
        report.update(opened_at=self.opened_at, routers=routers, peers=peers)
        # A client reaches robots only through a router: without one it is cut off.
        report["ok"] = self.mode != "client" or routers > 0
        if not report["ok"]:
            report["error"] = f"client mode and no router reachable at {self.connect}"
        return report
