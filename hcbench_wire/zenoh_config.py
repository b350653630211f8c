"""Opening and closing a Zenoh session, for the server and robots alike.

Every configuration made here has multicast scouting and gossip off: the session talks to the
endpoints it is given and to nobody else.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Sequence
from typing import Literal

import zenoh

logger = logging.getLogger(__name__)

Mode = Literal["peer", "client", "router"]


def zenoh_config(
    *, mode: Mode = "peer", listen: Sequence[str] = (), connect: Sequence[str] = ()
) -> zenoh.Config:
    """A Zenoh configuration with exactly these endpoints and no discovery."""
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps(mode))
    config.insert_json5("listen/endpoints", json.dumps(list(listen)))
    config.insert_json5("connect/endpoints", json.dumps(list(connect)))
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("scouting/gossip/enabled", "false")
    return config


def open_session(
    *, mode: Mode = "peer", listen: Sequence[str] = (), connect: Sequence[str] = ()
) -> zenoh.Session:
    """Open a session (raises zenoh.ZError, e.g. when a listen port is taken)."""
    return zenoh.open(zenoh_config(mode=mode, listen=listen, connect=connect))


def close_quietly(session: zenoh.Session | None) -> None:
    """Close a session; Zenoh sessions left open can hang the interpreter at exit."""
    if session is None:
        return
    try:
        session.close()
    except Exception:  # closing twice or after a failure must not mask the real error
        logger.debug("closing the Zenoh session failed", exc_info=True)
