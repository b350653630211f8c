"""Property tests of the Zenoh payload parser: any bytes in, a stored summary or a dead letter
out (on both databases), never an exception escaping into Zenoh's or the writer's thread."""

from __future__ import annotations

import json
import uuid
from typing import Any

import zenoh
from hypothesis import HealthCheck, example, given, settings, strategies as st
from sqlmodel import Session, func, select

from app.bus.subscriber import (
    BusCounters,
    LoopHandoff,
    Presence,
    RawMessage,
    TelemetryRelay,
    decode_summary_message,
)
from app.models import RobotDeadLetter, RobotSummary
from app.services.robot_summaries import IncomingSummary, RejectedMessage, store_incoming
from hcbench_wire.clock import utcnow
from hcbench_wire.keys import RobotKeys
from tests import factories
from tests.support.bus import ros2_string

KEYS = RobotKeys("hcbench")
NUL_IN_TEXT = json.dumps(
    factories.summary_document(
        people=[{"track_id": "p\x00", "social_time_s": 1.0, "hazard_time_s": 0.0}]
    )
).encode()
MAX_BYTES = 64 * 1024
EXAMPLES = 150

json_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(min_value=-(2**70), max_value=2**70)
    | st.floats(allow_nan=False)
    | st.text(max_size=40),
    lambda children: (
        st.lists(children, max_size=5) | st.dictionaries(st.text(max_size=12), children, max_size=5)
    ),
    max_leaves=20,
)


@st.composite
def mutated_summaries(draw: st.DrawFn) -> bytes:
    """A valid summary with some fields replaced by any JSON, removed or added."""
    document: dict[str, Any] = factories.summary_document(message_id=str(uuid.uuid4()))
    for name in draw(st.lists(st.sampled_from(sorted(document)), max_size=4, unique=True)):
        action = draw(st.sampled_from(["replace", "remove"]))
        if action == "remove":
            document.pop(name)
        else:
            document[name] = draw(json_values)
    if draw(st.booleans()):
        document[draw(st.text(max_size=10))] = draw(json_values)
    text = json.dumps(document, allow_nan=True)
    return ros2_string(text) if draw(st.booleans()) else text.encode()


payloads = st.one_of(
    st.binary(max_size=2000),
    mutated_summaries(),
    json_values.map(lambda v: json.dumps(v).encode()),
    st.integers(1, 5000).map(lambda depth: b"[" * depth + b"]" * depth),
    st.integers(1, 5000).map(
        lambda depth: b'{"message_id": "x", "a": ' + b"[" * depth + b"]" * depth + b"}"
    ),
    st.text(max_size=200).map(lambda t: ('{"message_id": ' + json.dumps(t) + "}").encode()),
)
keys = st.one_of(
    st.just("hcbench/robot/robot-1/summary"),
    st.text(max_size=80).map(lambda t: f"hcbench/robot/{t}/summary"),
)


@settings(
    max_examples=EXAMPLES * 2,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
@given(payload=payloads, key=keys)
# Found by this test: deep nesting raised RecursionError out of the writer thread, and a NUL
# character made PostgreSQL refuse the dead letter (both stopped the writer for good).
@example(payload=b"[" * 5000 + b"]" * 5000, key="hcbench/robot/robot-1/summary")
@example(payload=NUL_IN_TEXT, key="hcbench/robot/robot-1/summary")
@example(payload=b'{"message_id": "\\u0000"}', key="hcbench/robot/\x00/summary")
def test_any_summary_payload_is_stored_or_dead_lettered(
    db: Session, payload: bytes, key: str
) -> None:
    item = RawMessage(key, payload, len(payload), utcnow())
    decoded = decode_summary_message(KEYS, item, MAX_BYTES)
    assert isinstance(decoded, IncomingSummary | RejectedMessage)
    summaries_before = db.exec(select(func.count()).select_from(RobotSummary)).one()
    letters_before = db.exec(select(func.count()).select_from(RobotDeadLetter)).one()
    if isinstance(decoded, IncomingSummary):
        (outcome,) = store_incoming(db, summaries=[decoded])
    else:
        assert decoded.reason
        (outcome,) = store_incoming(db, rejected=[decoded])
    db.commit()
    summaries = db.exec(select(func.count()).select_from(RobotSummary)).one()
    letters = db.exec(select(func.count()).select_from(RobotDeadLetter)).one()
    if outcome.outcome == "stored":
        assert (summaries, letters) == (summaries_before + 1, letters_before)
    elif outcome.outcome == "rejected":
        assert (summaries, letters) == (summaries_before, letters_before + 1)
    else:
        assert outcome.outcome == "duplicate"


@settings(max_examples=EXAMPLES, deadline=None)
@given(payload=payloads)
@example(payload=b"[" * 5000 + b"]" * 5000)
def test_any_telemetry_payload_is_relayed_or_refused_never_raised(payload: bytes) -> None:
    counters = BusCounters()
    relayed: list[Any] = []
    letters: list[RejectedMessage] = []
    relay = TelemetryRelay(
        keys=KEYS,
        counters=counters,
        presence=Presence(10.0),
        handoff=LoopHandoff(None, relayed.append),
        dead_letters=letters.append,
        events_per_robot_hz=0.0,
    )
    relay._relay("hcbench/robot/robot-1/telemetry", zenoh.ZBytes(payload))
    assert counters.telemetry_relayed + counters.telemetry_rejected == 1
    assert len(relayed) == counters.telemetry_relayed
    assert len(letters) == counters.telemetry_rejected
