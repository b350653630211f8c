"""Constrained strings with messages a person can act on (not a bare regular expression)."""

from __future__ import annotations

import re
from typing import Annotated

from pydantic import AfterValidator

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


Slug = Annotated[str, AfterValidator(check_slug)]
Code = Annotated[str, AfterValidator(check_code)]
