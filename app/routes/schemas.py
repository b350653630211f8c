"""The JSON Schemas of the robot wire contract (public: robot teams validate against them)."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter

from app.errors import ERROR_RESPONSES, NotFound
from hcbench_wire.schemas import UnknownSchema, wire_schema, wire_schema_index

router = APIRouter(prefix="/api/schemas", tags=["wire schemas"], responses=ERROR_RESPONSES)


@router.get("/", summary="The payloads of the robot wire contract")
def list_schemas() -> dict[str, dict[str, str]]:
    return wire_schema_index()


@router.get("/{name}", summary="The JSON Schema of one payload (see docs/robot-integration.md)")
def get_schema(name: str) -> dict[str, Any]:
    try:
        return wire_schema(name)
    except UnknownSchema as exc:  # the wire package knows no HTTP; this is its 404
        raise NotFound(str(exc)) from None
