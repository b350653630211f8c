"""The wire payloads: what a robot may send, and the reasons it is told when it may not."""

from __future__ import annotations

import json

import pytest

from hcbench_wire.schemas import (
    SUMMARY_SCHEMA,
    WIRE_SCHEMAS,
    ControlMessage,
    MessageRejected,
    UnknownSchema,
    decode_summary,
    decode_telemetry,
    decode_text,
    json_schema,
    wire_schema,
)
from tests.factories import summary_document
from tests.support.bus import ros2_string


def reason_for(document: dict | str, robot_id: str = "robot-1") -> str:
    text = document if isinstance(document, str) else json.dumps(document)
    with pytest.raises(MessageRejected) as caught:
        decode_summary(text, robot_id)
    return caught.value.reason


def test_a_valid_summary_decodes_with_its_fields() -> None:
    document = summary_document(trial_id=7)
    message = decode_summary(json.dumps(document), "robot-1")
    assert str(message.message_id) == document["message_id"]
    assert message.trial_id == 7
    assert message.started_at.utcoffset().total_seconds() == 3600
    assert message.people[0].hazard_time_s == 1.0
    assert message.trajectory is None


@pytest.mark.parametrize(
    ("change", "expected"),
    [
        (
            {"schema": "hcbench.robot-summary/2"},
            "schema: Input should be 'hcbench.robot-summary/1'",
        ),
        ({"duration_s": -3.5}, "duration_s: Input should be greater than or equal to 0 (got -3.5)"),
        ({"path_length_m": -0.1}, "path_length_m: Input should be greater than or equal to 0"),
        ({"collisions": 1.5}, "collisions: Input should be a valid integer"),
        ({"trial_id": 2**31}, "trial_id: Input should be less than or equal to 2147483647"),
        ({"v_max_mps": 0}, "v_max_mps: Input should be greater than 0"),
        ({"message_id": "run-17"}, "message_id: Input should be a valid UUID"),
        ({"started_at": "2026-12-12T10:00:00"}, "started_at: Input should have timezone info"),
        ({"ended_at": "2026-12-12T09:00:00+01:00"}, "is before started_at"),
        ({"colisions": 0}, "colisions: Extra inputs are not permitted"),
        ({"near_speed_samples_mps": [0.1, -0.2]}, "near_speed_samples_mps.1: Input should be"),
        ({"robot_id": "robot-2"}, "robot_id 'robot-2' in the payload differs from the key's"),
        (
            {"people": [{"track_id": "p", "social_time_s": 1.0, "hazard_time_s": 2.0}]},
            "hazard_time_s (2.0) exceeds social_time_s (1.0)",
        ),
        (
            {
                "people": [
                    {"track_id": "p", "social_time_s": 1.0, "hazard_time_s": 0.0},
                    {"track_id": "p", "social_time_s": 2.0, "hazard_time_s": 0.0},
                ]
            },
            "track_id must be unique; repeated: ['p']",
        ),
        (
            {"trajectory": {"robot": [[0, 0, 0, 0], [0, 0.1, 0, 0]]}},
            "trajectory.robot: timestamps must strictly increase; row 1 has t=0.0 after t=0.0",
        ),
        (
            {"trajectory": {"robot": [[0, 0, 0, 0], [1, 0.1, 0]]}},
            "trajectory.robot.1",
        ),
        (
            {"trajectory": {"robot": [[0, 0, 0, 0], [1, 0, 0, 0]], "people": {"p1": []}}},
            "track 'p1' has no samples",
        ),
    ],
)
def test_invalid_summaries_are_refused_with_the_field_and_the_value(
    change: dict, expected: str
) -> None:
    assert expected in reason_for(summary_document(**change))


def test_nan_and_infinite_durations_are_refused() -> None:
    # Python's json writes the non-standard literals NaN and Infinity; they must not pass.
    for literal in ("NaN", "Infinity", "-Infinity"):
        text = json.dumps(summary_document()).replace(
            '"duration_s": 80.0', f'"duration_s": {literal}'
        )
        assert "duration_s: Input should be a finite number" in reason_for(text)


def test_text_that_is_not_json_or_not_an_object_is_refused() -> None:
    assert reason_for("not json").startswith("payload is not JSON: ")
    assert reason_for("[1, 2]") == "payload: Input should be an object"
    with pytest.raises(MessageRejected, match="not UTF-8 text"):
        decode_text(b"\xff\xfe summary")


def test_a_rejection_carries_the_message_id_when_it_is_readable() -> None:
    document = summary_document(duration_s=-1)
    with pytest.raises(MessageRejected) as caught:
        decode_summary(json.dumps(document), "robot-1")
    assert caught.value.message_id == document["message_id"]


def test_telemetry_decodes_and_refuses_a_foreign_robot() -> None:
    document = {
        "schema": "hcbench.robot-telemetry/1",
        "robot_id": "robot-1",
        "stamp": "2026-12-12T10:00:00.100+00:00",
        "seq": 3,
        "pose": {"x": 1.0, "y": 2.0, "theta": 0.5},
        "velocity": {"linear_mps": 0.3},
        "people": [{"track_id": "p1", "x": 1.5, "y": 2.0}],
    }
    message = decode_telemetry(json.dumps(document), "robot-1")
    assert message.pose.theta == 0.5 and message.velocity.angular_radps == 0.0
    with pytest.raises(MessageRejected, match="differs from the key's robot"):
        decode_telemetry(json.dumps(document), "robot-9")


def test_every_payload_has_a_json_schema_naming_its_schema_version() -> None:
    for name, model in WIRE_SCHEMAS.items():
        schema = json_schema(name)
        assert schema["$schema"].endswith("2020-12/schema")
        assert schema["$id"] == f"/api/schemas/{name}"
        assert schema["title"] == model.model_config["title"]
        assert "schema" in schema["properties"]
    summary = json_schema("robot-summary")
    assert summary["title"] == SUMMARY_SCHEMA
    assert {"message_id", "robot_id", "trial_id", "duration_s"} <= set(summary["required"])
    assert summary["additionalProperties"] is False


def test_an_unknown_schema_name_lists_the_ones_there_are() -> None:
    assert wire_schema("ack") == json_schema("ack")
    with pytest.raises(UnknownSchema) as caught:
        wire_schema("robot-diary")
    # The server's 404 repeats this message word for word.
    assert str(caught.value) == (
        "No wire schema 'robot-diary'; available: "
        "['ack', 'assignment', 'control', 'robot-summary', 'robot-telemetry']."
    )


def test_robots_ignore_unknown_fields_in_what_the_server_sends() -> None:
    control = {
        "schema": "hcbench.control/1",
        "command": "start",
        "trial_id": 1,
        "study": "s",
        "condition": "SNL",
        "scenario": "coinciding",
        "kind": "condition",
        "sent_at": "2026-12-12T10:00:00+00:00",
        "added_later": True,
        "protocol": {
            "v_max_mps": 0.3,
            "a_max_mps2": 0.3,
            "d_safe_m": 0.2,
            "d_social_m": 0.4,
            "robot_round_trips": 4,
            "room": {"width_m": 2.5, "length_m": 4.0},
            "waypoints": {"R1": [1, 1], "R2": [1, 2]},
        },
    }
    assert ControlMessage.model_validate(control).command == "start"


def test_a_ros2_string_from_the_dds_bridge_is_unwrapped() -> None:
    document = json.dumps(summary_document())
    for order in ("little", "big"):
        assert decode_text(ros2_string(document, order)) == document
    assert decode_summary(decode_text(ros2_string(document)), "robot-1").duration_s == 80.0


@pytest.mark.parametrize(
    "payload",
    [
        b"\x00\x01\x00\x00\xff\x00\x00\x00{}\x00",  # length beyond the payload
        b"\x00\x01\x00\x00\x03\x00\x00\x00{}x",  # no final NUL
        b"\x00\x01\x00\x00\x03\x00\x00\x00{}\x00more",  # something after the string
        b"\x00\x07\x00\x00\x03\x00\x00\x00{}\x00",  # not a CDR encapsulation
    ],
)
def test_other_cdr_or_nul_prefixed_bytes_are_refused(payload: bytes) -> None:
    with pytest.raises(MessageRejected, match="send UTF-8 JSON"):
        decode_text(payload)
