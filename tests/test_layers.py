"""The layers import only downwards: read from the source (``ast``), so no import is missed.

- ``app/services`` holds the logic: it never sees HTTP (FastAPI, Starlette, the routes and
  their dependencies), the robot bus or the application factory. Callers pass what a service
  needs (a session, an engine, a publisher).
- ``analysis`` is a library for analysts: no web framework, no database layer, no server.

Every import counts, including those inside functions and under ``TYPE_CHECKING``.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

HTTP = ("fastapi", "starlette", "app.routes", "app.deps", "app.middleware", "app.templating")
SERVICES_MUST_NOT_IMPORT = (*HTTP, "app.bus", "app.main")
ANALYSIS_MUST_NOT_IMPORT = ("fastapi", "starlette", "sqlmodel", "sqlalchemy", "app")


def module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imported_names(
    source: str, module: str, *, is_package: bool = False
) -> Iterator[tuple[int, str]]:
    """(line, dotted name) of everything ``module`` imports; relative imports resolved.

    ``from app import routes`` names both ``app`` and ``app.routes``: the imported name may be
    a module.
    """
    package = module if is_package else module.rpartition(".")[0]
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                base = ".".join([*anchor, node.module] if node.module else anchor)
            else:
                base = node.module or ""
            yield node.lineno, base
            for alias in node.names:
                yield node.lineno, f"{base}.{alias.name}"


def is_within(name: str, forbidden: tuple[str, ...]) -> bool:
    return any(name == f or name.startswith(f + ".") for f in forbidden)


def violations(directory: str, forbidden: tuple[str, ...]) -> list[str]:
    files = sorted((ROOT / directory).rglob("*.py"))
    assert files, f"no Python files under {directory}/: the walk found nothing to check"
    found = []
    for path in files:
        names = imported_names(
            path.read_text(), module_name(path), is_package=path.name == "__init__.py"
        )
        for line, name in names:
            if is_within(name, forbidden):
                found.append(f"{path.relative_to(ROOT)}:{line} imports {name}")
    return sorted(set(found))


def test_services_know_nothing_of_http_the_bus_or_the_app_factory() -> None:
    assert violations("app/services", SERVICES_MUST_NOT_IMPORT) == []


def test_analysis_imports_no_web_framework_database_layer_or_server() -> None:
    assert violations("analysis", ANALYSIS_MUST_NOT_IMPORT) == []


@pytest.mark.parametrize(
    ("source", "module", "expected"),
    [
        ("from starlette.requests import Request", "app.services.x", "starlette.requests"),
        ("def f():\n    import fastapi\n", "app.services.x", "fastapi"),
        ("from app import routes", "app.services.x", "app.routes"),
        ("from ..routes import sse", "app.services.x", "app.routes.sse"),
        ("from .. import main", "app.services.x", "app.main"),
        ("from app.bus.publisher import x", "app.services.x", "app.bus.publisher"),
    ],
)
def test_the_walk_sees_every_form_of_import(source: str, module: str, expected: str) -> None:
    names = [name for _line, name in imported_names(source, module)]
    assert expected in names
    assert is_within(expected, SERVICES_MUST_NOT_IMPORT)


def test_a_name_that_only_shares_a_prefix_is_not_forbidden() -> None:
    assert not is_within("application", ANALYSIS_MUST_NOT_IMPORT)
    assert not is_within("sqlalchemy_utils", ("sqlalchemy",))
    assert is_within("app.models", ANALYSIS_MUST_NOT_IMPORT)
