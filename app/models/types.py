"""Constrained strings with messages a person can act on (not a bare regular expression)."""

from __future__ import annotations

import re
from typing import Annotated

from pydantic import AfterValidator, Field

MAX_ROW_ID = 2**31 - 1
"""Row ids (and other stored integers) are 32-bit on PostgreSQL; larger ones overflow SQLite."""

# Two characters at least: the studies page's form checks the same rule (templates/studies.html).
_SLUG = re.compile(r"^[a-z0-9][a-z0-9-]{0,62}[a-z0-9]$")
_CODE = re.compile(r"^[A-Za-z][A-Za-z0-9_-]{0,15}$")


def check_slug(value: str) -> str:
    if not _SLUG.fullmatch(value):
        raise ValueError(
            "use 2-64 lowercase letters, digits and hyphens, starting and ending with a "
            f"letter or digit (e.g. 'carton-2026'); got {value!r}"
        )
    return value


def check_code(value: str) -> str:
    if not _CODE.fullmatch(value):
        raise ValueError(
            "use 1-16 letters, digits, '_' or '-', starting with a letter (e.g. 'SNL'); "
            f"got {value!r}"
        )
    return value


def refuse_nul(value: str) -> str:
    # PostgreSQL cannot store NUL in text and SQLite would store it silently: refuse it on
    # both, with the same message, before it reaches the database.
    if "\x00" in value:
        raise ValueError("remove the NUL character (\\u0000): texts cannot contain it")
    return value


# The schema states the rule too (json_schema_extra, not Field(pattern=...): the validator
# above gives the readable message, a bare pattern would not).
Slug = Annotated[
    str, AfterValidator(check_slug), Field(json_schema_extra={"pattern": _SLUG.pattern})
]
Code = Annotated[
    str, AfterValidator(check_code), Field(json_schema_extra={"pattern": _CODE.pattern})
]
CODE_PATTERN = _CODE.pattern
# Length first, then NUL: the length rule keeps pydantic's string message ("String should
# have at least 1 character"), which a validator placed before it would turn generic.
Name = Annotated[str, Field(min_length=1, max_length=200), AfterValidator(refuse_nul)]
"""A study's (or protocol's) name: 1-200 characters, no NUL."""
