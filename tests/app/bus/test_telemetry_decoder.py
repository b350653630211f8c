"""The relay's fast telemetry path takes exactly what the contract's model takes, gives the
same event data, and a refused message the model's reason."""

from __future__ import annotations

import json
from typing import Any

import pytest
from hypothesis import example, given, settings, strategies as st

from app.bus.telemetry_decoder import TelemetryDecoder, _as_typed_dict
from hcbench_wire.schemas import MessageRejected, RobotSummaryMessage, decode_telemetry

DECODER = TelemetryDecoder()
ROBOT = "robot-1"


def telemetry(**changes: Any) -> dict[str, Any]:
    document: dict[str, Any] = {
        "schema": "hcbench.robot-telemetry/1",
        "robot_id": ROBOT,
        "stamp": "2026-12-17T04:00:00.123456+01:00",
        "seq": 7,
        "pose": {"x": 1.0, "y": 2.0, "theta": 0.5},
        "velocity": {"linear_mps": 0.3, "angular_radps": 0.0},
        "people": [{"track_id": "p1", "x": 1.4, "y": 2.1}],
    }
    document.update(changes)
    return document


def model_outcome(text: str) -> dict[str, Any] | str:
    """The reference: the contract's pydantic model (its data, or its reason for refusing)."""
    try:
        return decode_telemetry(text, ROBOT).model_dump(mode="json", exclude={"schema_"})
    except MessageRejected as exc:
        return exc.reason


def fast_outcome(text: str) -> dict[str, Any] | str:
    try:
        return DECODER.event_data(text, ROBOT)
    except MessageRejected as exc:
        return exc.reason


json_values = st.recursive(
    st.none()
    | st.booleans()
    | st.integers(min_value=-(2**40), max_value=2**40)
    | st.floats()
    | st.text(max_size=70)
    | st.sampled_from(
        [
            "2026-12-17T04:00:00Z",
            "2026-12-17T04:00:00",  # no offset
            "1999-12-31T23:59:59Z",  # before 2000
            "2100-12-31T23:30:00-01:00",  # 2101 in UTC
            "robot-1",
            "",
            "x" * 65,
        ]
    ),
    lambda children: (
        st.lists(children, max_size=4)
        | st.dictionaries(st.sampled_from(["x", "y", "theta", "track_id", "other"]), children)
    ),
    max_leaves=12,
)
PATHS = [
    ("schema",),
    ("robot_id",),
    ("stamp",),
    ("seq",),
    ("trial_id",),
    ("pose",),
    ("pose", "x"),
    ("pose", "theta"),
    ("velocity",),
    ("velocity", "linear_mps"),
    ("velocity", "angular_radps"),
    ("people",),
    ("extra_field",),
]


@st.composite
def mutated_telemetry(draw: st.DrawFn) -> str:
    """A valid message with fields (nested ones too) replaced by any JSON, or removed."""
    document = telemetry()
    for path in draw(st.lists(st.sampled_from(PATHS), max_size=3, unique=True)):
        parent = document
        for part in path[:-1]:
            parent = parent[part] if isinstance(parent.get(part), dict) else {}
        if draw(st.booleans()):
            parent.pop(path[-1], None)
        else:
            parent[path[-1]] = draw(json_values)
    if draw(st.booleans()):
        people = draw(
            st.lists(json_values | st.just({"track_id": "p", "x": 1, "y": 2}), max_size=3)
        )
        document["people"] = people
    return json.dumps(document)  # NaN and Infinity come out as JSON5 tokens: refused


@settings(max_examples=400, deadline=None)
@given(text=mutated_telemetry())
@example(text=json.dumps(telemetry(robot_id="robot-2")))  # another robot's key
@example(text=json.dumps(telemetry(people=[{"track_id": "p\x00", "x": 1, "y": 1}])))
@example(text=json.dumps(telemetry(pose={"x": 1, "y": 2, "theta": 3})))  # ints as floats
@example(text=json.dumps({k: v for k, v in telemetry().items() if k != "people"}))
@example(text=json.dumps(telemetry(people=[{"track_id": "p", "x": 1, "y": 2}] * 101)))
@example(text="[" * 5000 + "]" * 5000)
@example(text="not json")
def test_the_fast_path_takes_and_gives_what_the_model_does(text: str) -> None:
    reference = model_outcome(text)
    assert fast_outcome(text) == reference
    fast = DECODER.fast_event_data(text, ROBOT)
    if isinstance(reference, str):
        assert fast is None, f"the fast path took what the model refuses ({reference})"
    elif "\\u0000" not in text:
        # Not only the same outcome: the model is never needed for a valid message.
        assert fast is not None and fast == reference


def test_a_refused_message_gets_the_models_reason() -> None:
    reason = fast_outcome(json.dumps(telemetry(seq=-1, extra=1)))
    assert "seq: Input should be greater than or equal to 0" in reason
    assert "extra: Extra inputs are not permitted" in reason


def test_a_model_with_validators_of_its_own_is_not_turned_into_a_dict() -> None:
    # The summary checks hazard <= social time on its instance: a dict cannot stand in for it.
    with pytest.raises(ValueError, match="not a plain model"):
        _as_typed_dict(RobotSummaryMessage.__pydantic_core_schema__)
