"""Live events between instances are signed, size-capped and charged to the bus's budget.

Any peer on the Zenoh network can publish on `hcbench/events/**`: only events an instance
signed with the shared key reach the hub and the dashboards' streams.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Iterator
from dataclasses import dataclass, replace

import pytest
import zenoh
from fastapi.testclient import TestClient
from pydantic import ValidationError
from sqlmodel import Session

from app.bus.event_relay import ZenohEventRelay, event_key, open_signed, sign_event
from app.bus.subscriber import BusCounters, ByteBudget, LoadShedder, LoopHandoff
from app.config import Settings
from app.events import Event, LocalEventHub
from app.main import create_app
from hcbench_wire.zenoh_config import close_quietly, open_session
from tests import factories
from tests.support.bus import EventLog, loopback_endpoint
from tests.support.sse import sse_events
from tests.support.waiting import wait_until

KEY = b"k" * 32
FORGED = "trial.running"


def made(kind: str = FORGED, **changes: object) -> Event:
    return replace(Event(type=kind, study="demo", session_id=1, origin="elsewhere"), **changes)


def test_a_signature_binds_the_key_the_key_expression_and_the_body() -> None:
    event = made()
    key_expr = event_key("hcbench", event)
    payload = sign_event(KEY, key_expr, event)
    assert open_signed(KEY, key_expr, payload) is not None
    assert open_signed(b"x" * 32, key_expr, payload) is None  # another key
    assert open_signed(KEY, "hcbench/events/other/trial.running", payload) is None
    assert open_signed(KEY, key_expr, payload.replace(b'"demo"', b'"evil"')) is None
    assert open_signed(KEY, key_expr, json.dumps(event.to_dict()).encode()) is None  # unsigned


def test_the_event_key_defaults_to_one_derived_from_the_secret_key(tmp_path) -> None:  # type: ignore[no-untyped-def]
    def key(**values: str) -> bytes | None:
        return Settings(environment="test", data_dir=tmp_path, **values).resolved_event_key()

    secret = "s" * 40
    assert key(secret_key=secret) == key(secret_key=secret)  # instances sharing it agree
    assert key(secret_key=secret) not in (None, secret.encode())  # derived, not the secret
    assert key(secret_key=secret) != key(secret_key="t" * 40)
    assert key(secret_key=secret, event_key="e" * 32) == b"e" * 32
    assert key() is None  # a secret generated into DATA_DIR is this instance's alone
    with pytest.raises(ValidationError, match="HCBENCH_EVENT_KEY must be at least 32"):
        key(event_key="short")


# --------------------------------------------------------------------------------------------
# The Zenoh callback and the overload logic, with samples made in the test
# --------------------------------------------------------------------------------------------


@dataclass
class Payload:
    data: bytes

    def __len__(self) -> int:
        return len(self.data)

    def to_bytes(self) -> bytes:
        return self.data


@dataclass
class Sample:
    key_expr: str
    payload: Payload


def signed_sample(event: Event, key: bytes = KEY) -> Sample:
    key_expr = event_key("hcbench", event)
    return Sample(key_expr, Payload(sign_event(key, key_expr, event)))


@pytest.fixture
def relay_parts() -> Iterator[tuple[ZenohEventRelay, ByteBudget, BusCounters, EventLog]]:
    hub, counters, budget = LocalEventHub(), BusCounters(), ByteBudget(10_000)
    relay = ZenohEventRelay(
        None,  # type: ignore[arg-type]  # nothing is sent in these tests
        hub,
        "hcbench",
        key=KEY,
        max_bytes=4096,
        budget=budget,
        counters=counters,
        handoff=LoopHandoff(None, hub.publish),
    )
    yield relay, budget, counters, EventLog(hub)
    relay.close()


def test_relayed_events_wait_under_the_shared_budget_and_drive_shedding(relay_parts) -> None:  # type: ignore[no-untyped-def]
    relay, budget, counters, log = relay_parts
    shedder = LoadShedder(budget, LoopHandoff(None, lambda e: None), counters, queue_limit=1)
    gate = threading.Event()
    relay._in.submit(gate.wait)  # hold the worker, so that the events stay queued
    first, second = made(), made()
    relay._incoming(signed_sample(first))
    relay._incoming(signed_sample(second))
    assert budget.queued == 2 and budget.used > 0
    load = shedder.report()
    assert load["queue_depth"] == 2 and load["state"] == "shedding telemetry"
    gate.set()
    wait_until(lambda: budget.queued == 0, what="the worker to take both events")
    assert [e.id for e in log.of_type(FORGED)] == [first.id, second.id]
    assert budget.used == 0 and counters.live_events_relayed == 2
    assert shedder.report()["state"] == "normal"


def test_events_beyond_the_budget_or_the_size_cap_are_dropped_uncopied_and_counted(
    relay_parts,  # type: ignore[no-untyped-def]
) -> None:
    relay, budget, counters, log = relay_parts
    big = Sample("hcbench/events/demo/trial.running", Payload(b"x" * 250_000))
    relay._incoming(big)
    assert counters.live_events_oversize == 1 and budget.queued == 0
    budget.take(budget.limit - 10)  # summaries have spent the budget
    relay._incoming(signed_sample(made()))
    assert counters.live_events_dropped == 1
    shedder = LoadShedder(budget, LoopHandoff(None, lambda e: None), counters, queue_limit=10)
    assert shedder.report()["live_events_dropped"] == 1
    assert log.of_type(FORGED) == []


def test_replayed_stale_local_only_and_unsafe_events_are_refused(relay_parts) -> None:  # type: ignore[no-untyped-def]
    relay, budget, counters, log = relay_parts
    once = made()
    samples = [
        signed_sample(once),
        signed_sample(once),  # the same signed event again: a replay
        signed_sample(made(at="2020-01-01T00:00:00+00:00")),
        signed_sample(made("robot.telemetry", data={"robot_id": "r", "x": 1})),
        signed_sample(made("x\nevent: forged")),
        signed_sample(made(), key=b"w" * 32),
    ]
    for sample in samples:
        relay._incoming(sample)
    wait_until(lambda: counters.live_events_refused == 5, what="five refusals")
    assert [e.id for e in log.events] == [once.id]
    assert budget.used == 0


# --------------------------------------------------------------------------------------------
# Real Zenoh sessions on loopback
# --------------------------------------------------------------------------------------------


@pytest.fixture
def raw_peer(bus_client: TestClient, bus_endpoint: str) -> Iterator[zenoh.Session]:
    """A bare Zenoh peer on the app's network: anyone on the lab's network could be it."""
    session = open_session(connect=[bus_endpoint])
    yield session
    close_quietly(session)


def bus_counters(client: TestClient) -> dict[str, int]:
    return client.get("/healthz").json()["bus"]["counters"]


def test_a_raw_peer_cannot_put_events_on_the_hub_or_a_dashboard_stream(
    bus_client: TestClient, bus_settings: Settings, raw_peer: zenoh.Session, db: Session
) -> None:
    app = bus_client.app
    factories.make_study(db, slug="demo")
    viewer = factories.bearer(factories.make_token(db, factories.make_user(db, "viewer")))
    hub_log = EventLog(app.state.events)  # type: ignore[attr-defined]
    key = bus_settings.resolved_event_key()
    assert key is not None
    plain = json.dumps(made().to_dict())
    with bus_client.stream("GET", "/api/studies/demo/events", headers=viewer) as stream:
        events = sse_events(stream.iter_lines())
        assert next(events)[1] == "snapshot"  # subscribed: anything relayed would show

        def counted(name: str) -> int:
            return bus_counters(bus_client)[f"live_events_{name}"]

        # Until the peers' subscriptions match, puts are lost: send the 250 KB sample until
        # one is dropped (it has its own counter, so probes still in flight count nowhere else).
        wait_until(
            lambda: (
                raw_peer.put("hcbench/events/demo/trial.running", b"x" * 250_000)
                or counted("oversize")
            ),
            timeout_s=15,
            what="a 250 KB event to be dropped",
            interval_s=0.1,
        )
        raw_peer.put("hcbench/events/demo/trial.running", plain)
        wrong = sign_event(b"w" * 32, "hcbench/events/demo/trial.running", made())
        raw_peer.put("hcbench/events/demo/trial.running", wrong)
        # Signed with the real key (a leaked one), but its type would forge an SSE frame.
        raw_peer.put(
            "hcbench/events/demo/x",
            sign_event(key, "hcbench/events/demo/x", made("x\nevent: forged")),
        )
        wait_until(lambda: counted("refused") == 3, what="all three to be refused")
        # A marker through the same hand-off relayed events take: once the stream has it,
        # an accepted forgery would have come before it.
        marker = Event(type="marker", study="demo")
        app.state.robot_bridge.handoff.put(marker)  # type: ignore[attr-defined]
        seen = []
        for _id, kind, _data in events:
            seen.append(kind)
            if kind == "marker":
                break
        assert seen == ["marker"]
    assert [e.type for e in hub_log.events] == ["marker"]
    assert app.state.event_log.since(marker.id) == []  # type: ignore[attr-defined]
    assert bus_counters(bus_client)["live_events_relayed"] == 0


def two_instances(
    first: Settings, bus_endpoint: str, **second: object
) -> tuple[Settings, Settings]:
    return first, first.model_copy(
        update={"zenoh_listen": [loopback_endpoint()], "zenoh_connect": [bus_endpoint], **second}
    )


def test_a_signed_event_from_another_instance_arrives_and_is_counted(
    bus_settings: Settings, bus_endpoint: str
) -> None:
    first, second = two_instances(bus_settings, bus_endpoint)
    first_app, second_app = create_app(first), create_app(second)
    with TestClient(first_app) as _a, TestClient(second_app) as b:
        on_second = EventLog(second_app.state.events)
        wait_until(lambda: second_app.state.robot_bridge.connection.session is not None)

        def arrived() -> bool:
            first_app.state.events.publish(Event(type="probe", study="demo"))
            return bool(on_second.of_type("probe"))

        wait_until(arrived, timeout_s=15, what="a signed event on the second instance")
        bus = b.get("/healthz").json()["bus"]
        assert bus["counters"]["live_events_relayed"] >= len(on_second.of_type("probe")) >= 1
        assert bus["live_events"]["relaying"] is True
        assert bus["live_events"]["received"] >= 1 and bus["counters"]["live_events_refused"] == 0


def test_an_instance_with_another_key_is_refused(bus_settings: Settings, bus_endpoint: str) -> None:
    first, second = two_instances(bus_settings, bus_endpoint, event_key="another-key-" + "x" * 30)
    first_app, second_app = create_app(first), create_app(second)
    with TestClient(first_app) as _a, TestClient(second_app) as b:
        on_second = EventLog(second_app.state.events)

        def refused() -> int:
            first_app.state.events.publish(Event(type="probe", study="demo"))
            return bus_counters(b)["live_events_refused"]

        wait_until(refused, timeout_s=15, what="the other key's events to be refused")
        assert on_second.of_type("probe") == []


def test_without_a_key_relaying_is_off_and_healthz_says_so(
    bus_settings: Settings, tmp_path
) -> None:  # type: ignore[no-untyped-def]
    keyless = bus_settings.model_copy(update={"secret_key": "", "event_key": ""})
    with TestClient(create_app(keyless)) as client:
        live = client.get("/healthz").json()["bus"]["live_events"]
        assert live["relaying"] is False
        assert "HCBENCH_EVENT_KEY" in live["notice"]
