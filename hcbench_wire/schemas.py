"""The payloads of the wire contract, as pydantic models: the one source of their JSON Schemas.

Robot-side code imports this module too, so it depends on pydantic only (never on ``app``).

Messages the server receives (summary, telemetry) refuse unknown fields, so that a misspelt
field is reported instead of silently ignored; a robot's own data goes under ``extra``.
Messages the server sends (control, assignment, ack) may gain fields within the same schema
version; robots must ignore fields they do not know.
"""

from __future__ import annotations

import json
import re
import uuid
from datetime import UTC, datetime
from typing import Annotated, Any, Literal, TypeVar

from pydantic import (
    AfterValidator,
    AwareDatetime,
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from hcbench_wire.keys import ROBOT_ID_PATTERN

SUMMARY_SCHEMA = "hcbench.robot-summary/1"
TELEMETRY_SCHEMA = "hcbench.robot-telemetry/1"
CONTROL_SCHEMA = "hcbench.control/1"
ASSIGNMENT_SCHEMA = "hcbench.assignment/1"
ACK_SCHEMA = "hcbench.ack/1"

MAX_ID = 2**31 - 1
"""Database ids are 32-bit on PostgreSQL: a larger trial_id could never name a trial."""

# Slack allowed when checking hazard_time_s <= social_time_s, for rounding on the robot.
HAZARD_TOLERANCE_S = 1e-6

MIN_YEAR, MAX_YEAR = 2000, 2100
"""Timestamps must fall in these years once converted to UTC (the database columns hold UTC)."""
MAX_MAGNITUDE = 1e12
"""Largest magnitude of a figure or trajectory value: finite, and squares or sums of a run's
samples stay finite, so nothing recomputed from them overflows before it is stored."""


def _within_years(value: datetime) -> datetime:
    try:
        year = value.astimezone(UTC).year
    except OverflowError:  # e.g. 0001-01-01T00:00:00+14:00: before year 1 in UTC
        year = None
    if year is None or not MIN_YEAR <= year <= MAX_YEAR:
        raise ValueError(
            f"timestamp must fall in the years {MIN_YEAR}-{MAX_YEAR} once converted to UTC; "
            "check the robot's clock (set it with NTP) and the UTC offset"
        )
    return value


RobotId = Annotated[str, Field(pattern=ROBOT_ID_PATTERN, examples=["robot-1"])]
TrackId = Annotated[str, Field(min_length=1, max_length=64)]
Timestamp = Annotated[
    AwareDatetime,
    AfterValidator(_within_years),
    Field(description=f"ISO 8601 with a UTC offset, in the years {MIN_YEAR}-{MAX_YEAR} (UTC)"),
]
NonNegative = Annotated[float, Field(ge=0, le=MAX_MAGNITUDE)]
Finite = Annotated[float, Field(ge=-MAX_MAGNITUDE, le=MAX_MAGNITUDE)]
Point = tuple[float, float]
M = TypeVar("M", bound=BaseModel)


class _Inbound(BaseModel):
    """A message the server receives: strict, finite numbers, no unknown fields."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, populate_by_name=True)


class _Outbound(BaseModel):
    """A message the server sends: robots ignore fields they do not know."""

    model_config = ConfigDict(extra="ignore", allow_inf_nan=False, populate_by_name=True)


# --------------------------------------------------------------------------------------------
# robot -> server: summary
# --------------------------------------------------------------------------------------------


class PersonReport(_Inbound):
    """How long the robot was near one tracked person during the run."""

    track_id: TrackId
    social_time_s: NonNegative = Field(description="seconds closer than D_social (T_social)")
    hazard_time_s: NonNegative = Field(description="seconds closer than D_safe (T_hazard)")
    min_distance_m: NonNegative | None = Field(
        default=None, description="closest robot-person distance; null if never observed"
    )

    @model_validator(mode="after")
    def _hazard_within_social(self) -> PersonReport:
        if self.hazard_time_s > self.social_time_s + HAZARD_TOLERANCE_S:
            raise ValueError(
                f"person {self.track_id!r}: hazard_time_s ({self.hazard_time_s}) exceeds "
                f"social_time_s ({self.social_time_s}); time within D_safe is part of the "
                "time within D_social"
            )
        return self


RobotSample = tuple[Finite, Finite, Finite, Finite]
PersonSample = tuple[Finite, Finite, Finite]


def _check_increasing(rows: list[Any], what: str = "") -> None:
    for index in range(1, len(rows)):
        if rows[index][0] <= rows[index - 1][0]:
            raise ValueError(
                f"{what}timestamps must strictly increase; row {index} has "
                f"t={rows[index][0]} after t={rows[index - 1][0]}"
            )


class Trajectory(_Inbound):
    """The run as sampled: the robot's poses and each tracked person's positions."""

    robot: list[RobotSample] = Field(
        min_length=2,
        description="[t, x, y, theta] rows: seconds (strictly increasing), metres, radians",
    )
    people: dict[TrackId, list[PersonSample]] = Field(
        default_factory=dict,
        description="per track id, [t, x, y] rows on the robot's clock and map frame",
    )

    @field_validator("robot")
    @classmethod
    def _robot_time_increases(cls, rows: list[RobotSample]) -> list[RobotSample]:
        _check_increasing(rows)
        return rows

    @field_validator("people")
    @classmethod
    def _people_time_increases(
        cls, people: dict[str, list[PersonSample]]
    ) -> dict[str, list[PersonSample]]:
        for track_id, rows in people.items():
            if not rows:
                raise ValueError(f"track {track_id!r} has no samples")
            _check_increasing(rows, f"track {track_id!r}: ")
        return people


class RobotSummaryMessage(_Inbound):
    """`hcbench.robot-summary/1`: what the robot did in one run, sent once the run is over."""

    model_config = ConfigDict(
        title=SUMMARY_SCHEMA, extra="forbid", allow_inf_nan=False, populate_by_name=True
    )

    schema_: Literal["hcbench.robot-summary/1"] = Field(alias="schema")
    message_id: uuid.UUID = Field(description="a fresh UUID per run; resending it is harmless")
    robot_id: RobotId = Field(description="must equal the {robot_id} of the key")
    trial_id: int | None = Field(
        ge=1,
        le=MAX_ID,
        description="the trial_id of the control start; null: the trial running now",
    )
    started_at: Timestamp
    ended_at: Timestamp
    duration_s: NonNegative = Field(description="T: the robot's time to finish its task")
    path_length_m: NonNegative = Field(description="D: the length of the robot's path")
    collisions: int = Field(ge=0, le=1_000_000)
    v_max_mps: float = Field(
        gt=0, le=MAX_MAGNITUDE, description="the robot's configured maximum speed"
    )
    people: list[PersonReport] = Field(max_length=1000)
    near_speed_samples_mps: list[NonNegative] = Field(
        description="the robot's speed samples taken while within D_social of a person"
    )
    trajectory: Trajectory | None = Field(
        default=None,
        description="when present, the server recomputes the figures from it",
    )
    extra: dict[str, Any] = Field(
        default_factory=dict, description="anything robot-specific; stored, not interpreted"
    )

    @model_validator(mode="after")
    def _consistent(self) -> RobotSummaryMessage:
        if self.ended_at < self.started_at:
            raise ValueError(
                f"ended_at ({self.ended_at.isoformat()}) is before started_at "
                f"({self.started_at.isoformat()})"
            )
        track_ids = [person.track_id for person in self.people]
        repeated = sorted({t for t in track_ids if track_ids.count(t) > 1})
        if repeated:
            raise ValueError(f"people: track_id must be unique; repeated: {repeated}")
        return self


# --------------------------------------------------------------------------------------------
# robot -> server: telemetry
# --------------------------------------------------------------------------------------------


class Pose(_Inbound):
    x: float
    y: float
    theta: float = Field(description="heading in radians")


class Velocity(_Inbound):
    linear_mps: float
    angular_radps: float = 0.0


class TrackedPerson(_Inbound):
    track_id: TrackId
    x: float
    y: float


class TelemetryMessage(_Inbound):
    """`hcbench.robot-telemetry/1`: where the robot is now, up to 20 times a second."""

    model_config = ConfigDict(
        title=TELEMETRY_SCHEMA, extra="forbid", allow_inf_nan=False, populate_by_name=True
    )

    schema_: Literal["hcbench.robot-telemetry/1"] = Field(alias="schema")
    robot_id: RobotId
    stamp: Timestamp
    seq: int | None = Field(default=None, ge=0, description="optional message counter")
    trial_id: int | None = Field(default=None, ge=1, le=MAX_ID)
    pose: Pose
    velocity: Velocity
    people: list[TrackedPerson] = Field(default_factory=list, max_length=100)


# --------------------------------------------------------------------------------------------
# server -> robot: control, assignment, ack
# --------------------------------------------------------------------------------------------


class Room(_Outbound):
    width_m: float
    length_m: float


class TaskProtocol(_Outbound):
    """The protocol parameters a robot obeys in a trial."""

    v_max_mps: float
    a_max_mps2: float
    d_safe_m: float
    d_social_m: float
    robot_round_trips: int
    room: Room
    waypoints: dict[str, Point] = Field(description="HS, H1, H2, RS, R1, R2: [x, y] in metres")


class TrialOrder(_Outbound):
    """Which trial to run, and how."""

    trial_id: int
    study: str
    condition: str | None
    scenario: str
    kind: Literal["human_baseline", "condition", "robot_baseline"]
    protocol: TaskProtocol


class ControlMessage(TrialOrder):
    """`hcbench.control/1`: start, stop or abort a trial."""

    model_config = ConfigDict(title=CONTROL_SCHEMA, extra="ignore", populate_by_name=True)

    schema_: Literal["hcbench.control/1"] = Field(default=CONTROL_SCHEMA, alias="schema")
    command: Literal["start", "stop", "abort"]
    sent_at: AwareDatetime


class AssignedTrial(TrialOrder):
    started_at: AwareDatetime | None


class AssignmentMessage(_Outbound):
    """`hcbench.assignment/1`: the queryable's answer; `trial` is null when nothing runs."""

    model_config = ConfigDict(title=ASSIGNMENT_SCHEMA, extra="ignore", populate_by_name=True)

    schema_: Literal["hcbench.assignment/1"] = Field(default=ASSIGNMENT_SCHEMA, alias="schema")
    robot_id: str
    trial: AssignedTrial | None


class AckMessage(_Outbound):
    """`hcbench.ack/1`: what the server did with a summary, once it is safely stored."""

    model_config = ConfigDict(title=ACK_SCHEMA, extra="ignore", populate_by_name=True)

    schema_: Literal["hcbench.ack/1"] = Field(default=ACK_SCHEMA, alias="schema")
    message_id: str | None = Field(description="null when the message had no readable id")
    robot_id: str
    outcome: Literal["stored", "duplicate", "rejected"]
    status: Literal["assigned", "unassigned"] | None = Field(
        description="where the stored summary went; null when rejected"
    )
    summary_id: int | None
    trial_id: int | None
    reason: str | None = Field(description="why rejected, or why left unassigned")


WIRE_SCHEMAS: dict[str, type[BaseModel]] = {
    "robot-summary": RobotSummaryMessage,
    "robot-telemetry": TelemetryMessage,
    "control": ControlMessage,
    "assignment": AssignmentMessage,
    "ack": AckMessage,
}
"""Name in `/api/schemas/{name}` -> model."""


def json_schema(name: str) -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of one payload; KeyError for an unknown name."""
    model = WIRE_SCHEMAS[name]
    schema = model.model_json_schema(by_alias=True)
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "$id": f"/api/schemas/{name}",
        **schema,
    }


# --------------------------------------------------------------------------------------------
# Decoding with reasons a robot team can act on
# --------------------------------------------------------------------------------------------


class MessageRejected(ValueError):
    """A payload that is not a valid message; ``reason`` says why, ``message_id`` if readable."""

    def __init__(self, reason: str, message_id: str | None = None) -> None:
        super().__init__(reason)
        self.reason = reason
        self.message_id = message_id


def describe_errors(exc: ValidationError, limit: int = 8) -> str:
    """One phrase per problem, naming the field and the offending value."""
    problems = []
    for error in exc.errors()[:limit]:
        if error["type"] == "json_invalid":
            problems.append(
                "payload is not JSON: " + str(error["msg"]).removeprefix("Invalid JSON: ")
            )
            continue
        where = ".".join(str(part) for part in error["loc"]) or "payload"
        message = str(error["msg"]).removeprefix("Value error, ")
        value = error.get("input")
        if isinstance(value, int | float | str | None):
            shown = repr(value) if not isinstance(value, str) or len(value) <= 60 else "..."
            message += f" (got {shown})"
        problems.append(f"{where}: {message}")
    more = f" (and {exc.error_count() - limit} more)" if exc.error_count() > limit else ""
    return "; ".join(problems) + more


_MESSAGE_ID = re.compile(rb'"message_id"\s*:\s*"([^"\\]{1,64})"')


def message_id_of(raw: bytes | str) -> str | None:
    """The message_id a payload carries, even when it is no valid message (for the ack).

    Parsed as JSON when possible; otherwise (cut, too large, broken) looked for in the text.
    """
    data = raw.encode() if isinstance(raw, str) else raw
    try:
        document = json.loads(data)
    except (ValueError, RecursionError):  # deeply nested JSON exhausts the stdlib parser
        match = _MESSAGE_ID.search(data[: 64 * 1024])
        return match.group(1).decode("utf-8", "replace") if match else None
    value = document.get("message_id") if isinstance(document, dict) else None
    return value if isinstance(value, str) and len(value) <= 64 else None


def check_size(size: int, max_bytes: int, hint: str = "") -> None:
    """MessageRejected when a payload is over the limit."""
    if size > max_bytes:
        raise MessageRejected(
            f"payload too large: {size} bytes (the limit is {max_bytes})"
            + (f"; {hint}" if hint else "")
        )


_CDR_HEADERS = {b"\x00\x00\x00\x00": "big", b"\x00\x01\x00\x00": "little"}


def unwrap_ros2_string(raw: bytes) -> bytes:
    """The text of a CDR-serialized ``std_msgs/msg/String``, as zenoh-bridge-ros2dds sends it.

    A ROS 2 robot publishing the JSON document in a String on the topic named like the key
    reaches hcbench through the bridge. JSON never starts with a NUL byte, so the two cannot
    be confused. MessageRejected when the bytes are CDR but not one string.
    """
    order = _CDR_HEADERS.get(raw[:4])
    if order is None or len(raw) < 9:
        raise MessageRejected(
            "payload starts with a NUL byte but is not a CDR std_msgs/msg/String; send UTF-8 JSON"
        )
    length = int.from_bytes(raw[4:8], order)  # the string's bytes plus its final NUL
    end = 8 + length
    if length < 1 or end > len(raw) or raw[end - 1] != 0 or raw[end:].strip(b"\x00"):
        raise MessageRejected(
            "payload is CDR but not a single std_msgs/msg/String; send UTF-8 JSON"
        )
    return raw[8 : end - 1]


def decode_text(raw: bytes) -> str:
    """The payload as text (unwrapping a ROS 2 String), or MessageRejected if not UTF-8."""
    if raw[:1] == b"\x00":
        raw = unwrap_ros2_string(raw)
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise MessageRejected(f"payload is not UTF-8 text (bad byte at {exc.start})") from None


# \u0000 in a JSON string (an odd number of backslashes before "u0000"): a NUL character.
_NUL_ESCAPE = re.compile(r"(?<!\\)(?:\\\\)*\\u0000")


def _decode(model: type[M], text: str, robot_id: str) -> M:
    if _NUL_ESCAPE.search(text):
        raise MessageRejected(
            "a text field contains a NUL character (\\u0000), which the database cannot "
            "store; remove it",
            message_id_of(text),
        )
    try:
        message = model.model_validate_json(text)
    except ValidationError as exc:
        raise MessageRejected(describe_errors(exc), message_id_of(text)) from None
    claimed = getattr(message, "robot_id", robot_id)
    if claimed != robot_id:
        raise MessageRejected(
            f"robot_id {claimed!r} in the payload differs from the key's robot {robot_id!r}; "
            "publish on the key of the robot named in the payload",
            str(getattr(message, "message_id", "")) or None,
        )
    return message


def decode_summary(text: str, robot_id: str) -> RobotSummaryMessage:
    """A validated summary from the key's robot, or MessageRejected."""
    return _decode(RobotSummaryMessage, text, robot_id)


def decode_telemetry(text: str, robot_id: str) -> TelemetryMessage:
    """A validated telemetry message from the key's robot, or MessageRejected."""
    return _decode(TelemetryMessage, text, robot_id)


class UnknownSchema(LookupError):
    """No payload of that name; the message names the ones there are."""


def wire_schema(name: str) -> dict[str, Any]:
    """The JSON Schema of one payload, or UnknownSchema naming the ones there are."""
    if name not in WIRE_SCHEMAS:
        raise UnknownSchema(f"No wire schema {name!r}; available: {sorted(WIRE_SCHEMAS)}.")
    return json_schema(name)


def wire_schema_index() -> dict[str, dict[str, str]]:
    """name -> the schema's title (its `schema` value) and where to fetch it."""
    return {
        name: {"title": str(model.model_config.get("title")), "url": f"/api/schemas/{name}"}
        for name, model in WIRE_SCHEMAS.items()
    }
