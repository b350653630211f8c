"""Opening a Zenoh session for either side: only the given endpoints, no discovery; its
credentials; and the router's access control."""

from __future__ import annotations

import json
from typing import get_args

import pytest
import zenoh

from hcbench_wire.zenoh_config import (
    SERVER_USERNAME,
    Mode,
    RouterTls,
    ZenohSecurity,
    close_quietly,
    open_session,
    robot_access_control,
    router_config,
    usrpwd_dictionary,
    zenoh_config,
)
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


# ------------------------------------------------------------------------------ security


def test_without_security_no_credentials_or_tls_are_set() -> None:
    config = zenoh_config(mode="client", connect=["tcp/127.0.0.1:7447"])
    assert json.loads(config.get_json("transport/auth/usrpwd/user")) is None
    assert json.loads(config.get_json("transport/link/tls/root_ca_certificate")) is None


def test_security_sets_usrpwd_and_the_tls_files_for_the_side_that_connects() -> None:
    security = ZenohSecurity(
        username="robot-1",
        password="s3cret",
        tls_ca="/pki/ca.pem",
        tls_cert="/pki/robot-1.pem",
        tls_key="/pki/robot-1.key",
        mtls=True,
    )
    config = zenoh_config(mode="client", connect=["tls/router:7447"], security=security)
    assert json.loads(config.get_json("transport/auth/usrpwd/user")) == "robot-1"
    assert json.loads(config.get_json("transport/auth/usrpwd/password")) == "s3cret"
    tls = json.loads(config.get_json("transport/link/tls"))
    assert tls["root_ca_certificate"] == "/pki/ca.pem"
    assert (tls["connect_certificate"], tls["connect_private_key"]) == (
        "/pki/robot-1.pem",
        "/pki/robot-1.key",
    )
    assert tls["listen_certificate"] is None and tls["enable_mtls"] is True


def test_a_listening_session_shows_its_certificate_as_the_listen_certificate() -> None:
    security = ZenohSecurity(tls_ca="/ca.pem", tls_cert="/router.pem", tls_key="/router.key")
    config = zenoh_config(mode="router", listen=["tls/0.0.0.0:7447"], security=security)
    tls = json.loads(config.get_json("transport/link/tls"))
    assert (tls["listen_certificate"], tls["listen_private_key"]) == ("/router.pem", "/router.key")
    assert tls["connect_certificate"] is None


def test_security_is_described_without_its_password() -> None:
    security = ZenohSecurity(username="hcbench-server", password="s3cret", tls_ca="/ca.pem")
    assert security.describe() == {
        "auth": "usrpwd",
        "user": "hcbench-server",
        "tls": True,
        "mtls": False,
    }
    assert "s3cret" not in repr(security) and "s3cret" not in json.dumps(security.describe())
    assert ZenohSecurity().describe()["auth"] == "none" and not ZenohSecurity().enabled


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"username": "robot-1"}, "needs both a username and a password"),
        ({"password": "s3cret"}, "needs both a username and a password"),
        ({"username": "a:b", "password": "x"}, "cannot contain ':'"),
        ({"tls_cert": "/c.pem"}, "needs its private key"),
        ({"tls_ca": "/ca.pem", "mtls": True}, "mutual TLS needs"),
    ],
)
def test_incomplete_security_is_refused_with_what_is_missing(fields: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        ZenohSecurity(**fields)


# ------------------------------------------------------------------------------ the router


def _policy_rules(acl: dict, username: str) -> list[dict]:
    (subject,) = [s["id"] for s in acl["subjects"] if username in s["usernames"]]
    names = [r for p in acl["policies"] if subject in p["subjects"] for r in p["rules"]]
    return [rule for rule in acl["rules"] if rule["id"] in names]


def test_the_access_control_denies_by_default_and_confines_each_robot_to_its_keys() -> None:
    acl = robot_access_control(["robot-1", "robot-2"], prefix="lab")
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    (server,) = _policy_rules(acl, SERVER_USERNAME)
    assert server["key_exprs"] == ["lab/**"] and set(server["flows"]) == {"ingress", "egress"}
    robot_1 = _policy_rules(acl, "robot-1")
    sends = [r for r in robot_1 if "ingress" in r["flows"]]
    assert [r["key_exprs"] for r in sends] == [["lab/robot/robot-1/**"]]
    assert set(sends[0]["messages"]) == {"put", "declare_subscriber", "query", "liveliness_token"}
    keys = {k for r in robot_1 for k in r["key_exprs"]}
    assert not any("robot-2" in k for k in keys)
    # What a robot receives beyond its own keys: only the server's declarations.
    foreign = [r for r in robot_1 if r["key_exprs"] != ["lab/robot/robot-1/**"]]
    assert all(r["flows"] == ["egress"] for r in foreign)
    assert {m for r in foreign for m in r["messages"]} == {
        "declare_subscriber",
        "declare_queryable",
    }
    assert all(r["permission"] == "allow" for r in acl["rules"])


def test_a_robot_id_that_is_not_a_key_chunk_or_is_the_server_is_refused() -> None:
    with pytest.raises(ValueError, match="must be 1-64 letters"):
        robot_access_control(["robot/*"])
    with pytest.raises(ValueError, match="the server's username"):
        robot_access_control([SERVER_USERNAME])


def test_the_usrpwd_dictionary_has_one_user_a_line() -> None:
    assert usrpwd_dictionary({"a": "x1", "b": "y2"}) == "a:x1\nb:y2\n"
    with pytest.raises(ValueError):
        usrpwd_dictionary({"a:b": "x"})
    with pytest.raises(ValueError):
        usrpwd_dictionary({"a": ""})


def test_the_router_config_is_one_zenoh_accepts() -> None:
    config = router_config(
        robot_ids=["robot-1"],
        dictionary_file="/etc/hcbench-zenoh/usrpwd.txt",
        listen=["tls/0.0.0.0:7447"],
        tls=RouterTls(ca="/c/ca.pem", cert="/c/router.pem", key="/c/router.key", mtls=True),
    )
    parsed = zenoh.Config.from_json5(json.dumps(config))  # raises on a field Zenoh lacks
    assert json.loads(parsed.get_json("mode")) == "router"
    assert json.loads(parsed.get_json("scouting/multicast/enabled")) is False
    assert json.loads(parsed.get_json("access_control/enabled")) is True
    assert json.loads(parsed.get_json("transport/link/tls/enable_mtls")) is True
    assert (
        json.loads(parsed.get_json("transport/auth/usrpwd/dictionary_file"))
        == "/etc/hcbench-zenoh/usrpwd.txt"
    )
