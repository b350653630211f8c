"""The suite's own scheduling: a module sharing a module-scoped fixture runs on one worker.

`make test` runs xdist with ``--dist loadgroup``; tests/conftest.py marks every test that
uses a module-scoped fixture with its module as the group. Collected in a pytest of its own
(``--collect-only``), so that what is checked is what xdist would be given.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
COLLECT_TIMEOUT_S = 120  # a collection of two modules; generous for a busy machine

# Prints each collected test's xdist group ("-" for none), after every other hook has run.
REPORTER = """
import pytest

@pytest.hookimpl(trylast=True)
def pytest_collection_finish(session):
    for item in session.items:
        groups = [mark.args[0] for mark in item.iter_markers("xdist_group")]
        print("GROUP", item.nodeid, groups[0] if groups else "-")
"""


def collected_groups(tmp_path: Path, *modules: str) -> dict[str, str]:
    (tmp_path / "group_reporter.py").write_text(REPORTER)
    completed = subprocess.run(
        [sys.executable, "-m", "pytest", "--collect-only", "-q", "-p", "group_reporter"]
        + ["-p", "no:cacheprovider", *modules],
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(tmp_path)},
        capture_output=True,
        text=True,
        timeout=COLLECT_TIMEOUT_S,
    )
    assert completed.returncode == 0, completed.stdout + completed.stderr
    groups = {}
    for line in completed.stdout.splitlines():
        if line.startswith("GROUP "):
            # the group has no spaces, a parametrized test's id may
            nodeid, group = line.removeprefix("GROUP ").rsplit(" ", 1)
            groups[nodeid] = group
    return groups


def test_a_module_scoped_fixture_keeps_its_module_on_one_worker(tmp_path: Path) -> None:
    shared = "tests/browser/test_accounts.py"  # its tests share one server (module scope)
    alone = "tests/test_layers.py"  # function-scoped fixtures only
    groups = collected_groups(tmp_path, shared, alone)

    of_shared = {group for nodeid, group in groups.items() if nodeid.startswith(shared)}
    of_alone = {group for nodeid, group in groups.items() if nodeid.startswith(alone)}
    assert len([n for n in groups if n.startswith(shared)]) >= 2
    assert of_shared == {shared}
    assert of_alone == {"-"}, "a test with no shared fixture must stay free to go anywhere"
