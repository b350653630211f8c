"""Opening a Zenoh session for either side: only the given endpoints, no discovery."""

from __future__ import annotations

import json
from typing import get_args

import pytest

from hcbench_wire.zenoh_config import Mode, close_quietly, open_session, zenoh_config
from tests.support.bus import loopback_endpoint


def test_every_config_has_scouting_off_and_only_the_given_endpoints() -> None:
    config = zenoh_config(mode="client", listen=[], connect=["tcp/127.0.0.1:7447"])
    assert json.loads(config.get_json("scouting/multicast/enabled")) is False
    assert json.loads(config.get_json("scouting/gossip/enabled")) is False
    assert json.loads(config.get_json("mode")) == "client"
    assert json.loads(config.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7447"]
    assert json.loads(config.get_json("listen/endpoints")) == []


@pytest.mark.parametrize("mode", get_args(Mode))
def test_discovery_is_off_in_every_mode(mode: Mode) -> None:
    config = zenoh_config(mode=mode, listen=["tcp/127.0.0.1:7447"])
    assert json.loads(config.get_json("scouting/multicast/enabled")) is False
    assert json.loads(config.get_json("scouting/gossip/enabled")) is False
    assert json.loads(config.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7447"]


def test_a_session_opens_on_its_endpoint_and_closes_quietly_even_twice() -> None:
    endpoint = loopback_endpoint()
    session = open_session(listen=[endpoint])
    try:
        assert not session.is_closed()
    finally:
        close_quietly(session)
    assert session.is_closed()
    close_quietly(session)  # closing again must not raise
    close_quietly(None)
