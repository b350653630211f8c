"""Telemetry validated straight into the event's JSON-ready data: the relay's fast path.

:func:`hcbench_wire.schemas.decode_telemetry` builds a :class:`TelemetryMessage` (five pydantic
models per message), which the relay would then dump back into a dict for the event.
:class:`TelemetryDecoder` validates with the same contract, compiled from the model's own core
schema with every model node turned into a typed dict, so the constraints (pattern, lengths,
bounds, the timestamp check, unknown fields refused, no NaN) are pydantic's, not a second copy
of them. The one value that is not JSON as validated, the timestamp, is serialized by
pydantic's serializer of its own schema as soon as it is validated, so the validator's output
is already what ``model_dump(mode="json")`` gives: no second pass over the message.

A payload the fast path refuses goes through :func:`decode_telemetry` again, so the reason a
robot team reads (and the dead letter) is the one the contract's model gives.
"""

from __future__ import annotations

import copy
from typing import Any

from pydantic import BaseModel, ValidationError
from pydantic_core import SchemaSerializer, SchemaValidator, core_schema

from hcbench_wire.schemas import TelemetryMessage, decode_telemetry

NUL_ESCAPE = "\\u0000"
"""What any JSON-escaped NUL contains: only text containing it needs the exact (slow) check."""
JSON_NATIVE = frozenset(
    {"str", "int", "float", "bool", "none", "literal", "list", "nullable", "default"}
    | {"typed-dict", "typed-dict-field"}
)
"""Core schema nodes whose validated value is already what JSON mode serializes it as."""
SERIALIZED_ON_VALIDATION = frozenset({"datetime"})
"""Nodes whose value is replaced by its JSON form (pydantic's serializer) once validated."""


def _as_typed_dict(schema: Any) -> Any:
    """A copy of a core schema with each model replaced by the typed dict of its fields.

    Only plain models qualify: one with a model validator or a custom ``__init__`` runs code
    on its instance, which a dict cannot stand in for (ValueError then).
    """
    if isinstance(schema, list):
        return [_as_typed_dict(item) for item in schema]
    if not isinstance(schema, dict):
        return schema
    if schema.get("type") != "model":
        return {key: _as_typed_dict(value) for key, value in schema.items()}
    model: type[BaseModel] = schema["cls"]
    inner = schema["schema"]
    if (
        inner.get("type") != "model-fields"
        or schema.get("custom_init")
        or schema.get("post_init")
        or model.__pydantic_decorators__.model_validators
        or inner.get("computed_fields")
    ):
        raise ValueError(f"{model.__name__} is not a plain model; it cannot be a typed dict")
    config = schema.get("config", {})
    fields = {
        name: core_schema.typed_dict_field(
            _as_typed_dict(field["schema"]),
            required=field["schema"].get("type") != "default",
            validation_alias=field.get("validation_alias"),
            serialization_alias=field.get("serialization_alias"),
        )
        for name, field in inner["fields"].items()
    }
    return core_schema.typed_dict_schema(
        fields,
        extra_behavior=config.get("extra_fields_behavior", "ignore"),
        config=copy.copy(config),
    )


def _json_ready(schema: dict[str, Any]) -> dict[str, Any]:
    """A copy of a typed-dict core schema whose validated value is its JSON form.

    A datetime (with the function-after validators that check it) is validated as before,
    then serialized by a :class:`SchemaSerializer` of that very node, in JSON mode. Any node
    outside :data:`JSON_NATIVE` and :data:`SERIALIZED_ON_VALIDATION` raises ValueError: the
    fast path would otherwise give something other than ``model_dump(mode="json")``.
    """
    kind = schema["type"]
    inner = schema.get("schema")
    if kind in SERIALIZED_ON_VALIDATION or (
        kind == "function-after"
        and isinstance(inner, dict)
        and inner["type"] in SERIALIZED_ON_VALIDATION
    ):
        to_json = SchemaSerializer(schema).to_python
        return core_schema.no_info_after_validator_function(
            lambda value: to_json(value, mode="json"), schema
        )
    if kind not in JSON_NATIVE:
        raise ValueError(f"a {kind!r} schema is not validated into JSON-ready data")
    ready = dict(schema)
    if kind == "typed-dict":
        ready["fields"] = {name: _json_ready(f) for name, f in schema["fields"].items()}
    elif kind == "list" and "items_schema" in schema:
        ready["items_schema"] = _json_ready(schema["items_schema"])
    elif isinstance(inner, dict):
        ready["schema"] = _json_ready(inner)
    return ready


class TelemetryDecoder:
    """Validates telemetry payloads against the contract straight into the event's data."""

    def __init__(self, model: type[BaseModel] = TelemetryMessage) -> None:
        self._model = model
        self._validator = SchemaValidator(
            _json_ready(_as_typed_dict(model.__pydantic_core_schema__))
        )

    def fast_event_data(self, text: str, robot_id: str) -> dict[str, Any] | None:
        """The message's event data (``model_dump(mode="json", exclude={"schema_"})`` of the
        valid message from the key's robot), or None when the fast path does not take it."""
        if NUL_ESCAPE in text:
            return None
        try:
            data = self._validator.validate_json(text)
        except ValidationError:
            return None
        if data["robot_id"] != robot_id:
            return None
        del data["schema_"]
        return data

    def event_data(self, text: str, robot_id: str) -> dict[str, Any]:
        """The event data of the valid message from the key's robot, or MessageRejected with
        the contract's reason (the model's decoder says why the fast path refused it)."""
        data = self.fast_event_data(text, robot_id)
        if data is None:
            # Should the model take what the fast path refused, the model is the contract.
            message = decode_telemetry(text, robot_id)
            data = message.model_dump(mode="json", exclude={"schema_"})
        return data
