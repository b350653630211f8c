"""Opening and closing a Zenoh session, for the server and robots alike; and the router's
authentication and access control for a set of robots.

Every configuration made here has multicast scouting and gossip off: the session talks to the
endpoints it is given and to nobody else. :class:`ZenohSecurity` adds Zenoh's user-password
authentication and TLS (mTLS) to it; :func:`router_config` writes the router's side: who may
connect, and what each one may do (a robot only its own ``{prefix}/robot/{id}/**`` keys).
"""

from __future__ import annotations

import json
import logging
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import zenoh

from hcbench_wire.keys import RobotKeys

logger = logging.getLogger(__name__)

Mode = Literal["peer", "client", "router"]

SERVER_USERNAME = "hcbench-server"
"""The user the server instances authenticate as (they share it; it may do everything)."""


@dataclass(frozen=True)
class ZenohSecurity:
    """How a session proves who it is and checks whom it talks to (all optional).

    ``username`` and ``password``: Zenoh's user-password authentication (``transport/auth/
    usrpwd``). ``tls_ca``: the CA file that signs the other side's certificate (needed for
    ``tls/`` endpoints). ``tls_cert`` and ``tls_key``: this side's own certificate, needed to
    listen on ``tls/`` and, with ``mtls``, to connect (mutual TLS: both sides show one).
    """

    username: str | None = None
    password: str | None = field(default=None, repr=False)
    tls_ca: str | None = None
    tls_cert: str | None = None
    tls_key: str | None = None
    mtls: bool = False

    def __post_init__(self) -> None:
        if bool(self.username) != bool(self.password):
            raise ValueError(
                "Zenoh user-password authentication needs both a username and a password "
                "(give both, or neither)"
            )
        if self.username and ":" in self.username:
            raise ValueError(f"a Zenoh username cannot contain ':' ({self.username!r})")
        if bool(self.tls_cert) != bool(self.tls_key):
            raise ValueError("a TLS certificate needs its private key (give both, or neither)")
        if self.mtls and not (self.tls_ca and self.tls_cert):
            raise ValueError("mutual TLS needs the CA file and this side's own certificate and key")

    @property
    def enabled(self) -> bool:
        return bool(self.username or self.tls_ca or self.tls_cert)

    def describe(self) -> dict[str, Any]:
        """What /healthz may show: which mechanisms are on, and as whom (never a secret)."""
        return {
            "auth": "usrpwd" if self.username else "none",
            "user": self.username,
            "tls": bool(self.tls_ca or self.tls_cert),
            "mtls": self.mtls,
        }

    def apply(self, config: zenoh.Config, *, listening: bool, connecting: bool) -> None:
        """Insert these settings into ``config`` (a session that listens shows its certificate
        as ``listen_certificate``; one that connects as ``connect_certificate``)."""
        if self.username:
            config.insert_json5("transport/auth/usrpwd/user", json.dumps(self.username))
            config.insert_json5("transport/auth/usrpwd/password", json.dumps(self.password))
        tls: dict[str, Any] = {}
        if self.tls_ca:
            tls["root_ca_certificate"] = self.tls_ca
        if self.tls_cert and listening:
            tls["listen_certificate"], tls["listen_private_key"] = self.tls_cert, self.tls_key
        if self.tls_cert and connecting:
            tls["connect_certificate"], tls["connect_private_key"] = self.tls_cert, self.tls_key
        if self.mtls:
            tls["enable_mtls"] = True
        for name, value in tls.items():
            config.insert_json5(f"transport/link/tls/{name}", json.dumps(value))


NO_SECURITY = ZenohSecurity()


def zenoh_config(
    *,
    mode: Mode = "peer",
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    security: ZenohSecurity = NO_SECURITY,
) -> zenoh.Config:
    """A Zenoh configuration with exactly these endpoints and no discovery."""
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps(mode))
    config.insert_json5("listen/endpoints", json.dumps(list(listen)))
    config.insert_json5("connect/endpoints", json.dumps(list(connect)))
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("scouting/gossip/enabled", "false")
    security.apply(config, listening=bool(listen), connecting=bool(connect))
    return config


def open_session(
    *,
    mode: Mode = "peer",
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    security: ZenohSecurity = NO_SECURITY,
) -> zenoh.Session:
    """Open a session (raises zenoh.ZError, e.g. when a listen port is taken or the router
    refuses the credentials)."""
    return zenoh.open(zenoh_config(mode=mode, listen=listen, connect=connect, security=security))


def close_quietly(session: zenoh.Session | None) -> None:
    """Close a session; Zenoh sessions left open can hang the interpreter at exit."""
    if session is None:
        return
    try:
        session.close()
    except Exception:  # closing twice or after a failure must not mask the real error
        logger.debug("closing the Zenoh session failed", exc_info=True)


# ------------------------------------------------------------------------------- the router

_EVERYTHING = [
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "declare_queryable",
    "reply",
    "liveliness_token",
    "liveliness_query",
    "declare_liveliness_subscriber",
]


def robot_access_control(
    robot_ids: Iterable[str],
    *,
    prefix: str = "hcbench",
    server_usernames: Sequence[str] = (SERVER_USERNAME,),
) -> dict[str, Any]:
    """The router's ``access_control`` section: default deny; the server users may do
    everything under ``prefix``; each robot user (named like its robot id) only its own keys.

    A robot may, on ``{prefix}/robot/{id}/**`` only: put (summary, telemetry), subscribe (ack,
    control), query (assignment) and declare its liveliness token; it receives puts (acks,
    control) and replies there only. It also learns of the server's summary and telemetry
    subscribers and assignment queryable (``{prefix}/robot/*/...``): without those
    declarations a client's publisher has no match and sends nothing. Anything else a robot
    sends (another robot's keys, ``{prefix}/events/**``, wildcards over other robots) is
    dropped by the router, which the robot does not hear about.
    """
    keys = RobotKeys(prefix)
    ids = list(dict.fromkeys(robot_ids))
    for robot_id in ids:
        keys.key(robot_id, "summary")  # refuses an id that cannot be a key chunk
        if robot_id in server_usernames:
            raise ValueError(f"robot id {robot_id!r} is the server's username; pick another")
    rules: list[dict[str, Any]] = [
        {
            "id": "server",
            "permission": "allow",
            "flows": ["ingress", "egress"],
            "messages": _EVERYTHING,
            "key_exprs": [f"{prefix}/**"],
        },
        {
            "id": "robots-see-server-subscribers",
            "permission": "allow",
            "flows": ["egress"],
            "messages": ["declare_subscriber"],
            "key_exprs": [keys.every("summary"), keys.every("telemetry")],
        },
        {
            "id": "robots-see-server-queryable",
            "permission": "allow",
            "flows": ["egress"],
            "messages": ["declare_queryable"],
            "key_exprs": [keys.every("assignment")],
        },
    ]
    subjects: list[dict[str, Any]] = [{"id": "server", "usernames": list(server_usernames)}]
    policies: list[dict[str, Any]] = [{"rules": ["server"], "subjects": ["server"]}]
    for robot_id in ids:
        own = f"{prefix}/robot/{robot_id}/**"
        rules += [
            {
                "id": f"robot:{robot_id}:sends",
                "permission": "allow",
                "flows": ["ingress"],
                "messages": ["put", "declare_subscriber", "query", "liveliness_token"],
                "key_exprs": [own],
            },
            {
                "id": f"robot:{robot_id}:receives",
                "permission": "allow",
                "flows": ["egress"],
                "messages": ["put", "reply"],
                "key_exprs": [own],
            },
        ]
        subjects.append({"id": f"robot:{robot_id}", "usernames": [robot_id]})
        policies.append(
            {
                "rules": [
                    f"robot:{robot_id}:sends",
                    f"robot:{robot_id}:receives",
                    "robots-see-server-subscribers",
                    "robots-see-server-queryable",
                ],
                "subjects": [f"robot:{robot_id}"],
            }
        )
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def usrpwd_dictionary(passwords: dict[str, str]) -> str:
    """The router's user-password dictionary file: one ``user:password`` a line."""
    lines = []
    for user, password in passwords.items():
        if not user or ":" in user or "\n" in user or "\n" in password or not password:
            raise ValueError(f"user {user!r}: no ':' or newline in a name, and a password")
        lines.append(f"{user}:{password}")
    return "\n".join(lines) + "\n"


@dataclass(frozen=True)
class RouterTls:
    """The router's TLS files (paths as the router sees them)."""

    ca: str
    cert: str
    key: str
    mtls: bool = False


def router_config(
    *,
    robot_ids: Iterable[str],
    dictionary_file: str,
    listen: Sequence[str] = ("tcp/0.0.0.0:7447",),
    prefix: str = "hcbench",
    tls: RouterTls | None = None,
    server_usernames: Sequence[str] = (SERVER_USERNAME,),
) -> dict[str, Any]:
    """A zenohd configuration (as a dict; write it with ``json.dumps``): router mode on
    ``listen``, no discovery, user-password authentication against ``dictionary_file`` and
    :func:`robot_access_control`."""
    config: dict[str, Any] = {
        "mode": "router",
        "listen": {"endpoints": list(listen)},
        "connect": {"endpoints": []},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"auth": {"usrpwd": {"dictionary_file": dictionary_file}}},
        "access_control": robot_access_control(
            robot_ids, prefix=prefix, server_usernames=server_usernames
        ),
    }
    if tls is not None:
        config["transport"]["link"] = {
            "tls": {
                "root_ca_certificate": tls.ca,
                "listen_certificate": tls.cert,
                "listen_private_key": tls.key,
                "enable_mtls": tls.mtls,
            }
        }
    return config
