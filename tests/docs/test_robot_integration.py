"""docs/robot-integration.md: every example payload is valid, and says what the server computes."""

from __future__ import annotations

import importlib
import re

import pytest

from analysis.rcm import summarize_trajectory
from app.config import PROJECT_ROOT
from app.services.robot_summaries import compare_figures
from hcbench_wire.schemas import WIRE_SCHEMAS, decode_summary

DOC = (PROJECT_ROOT / "docs" / "robot-integration.md").read_text()
EXAMPLES = re.findall(r"<!-- example: ([\w-]+) -->\n```json\n(.*?)\n```", DOC, re.DOTALL)


def test_the_page_has_an_example_of_every_payload() -> None:
    assert {name for name, _ in EXAMPLES} == set(WIRE_SCHEMAS)


@pytest.mark.parametrize(("name", "text"), EXAMPLES, ids=[name for name, _ in EXAMPLES])
def test_every_example_is_a_valid_payload(name: str, text: str) -> None:
    if name == "robot-summary":
        decode_summary(text, "robot-1")
    else:
        WIRE_SCHEMAS[name].model_validate_json(text)


def test_the_trajectory_example_agrees_with_what_the_server_recomputes() -> None:
    (text,) = [t for name, t in EXAMPLES if name == "robot-summary" and "trajectory" in t]
    message = decode_summary(text, "robot-1")
    assert message.trajectory is not None
    computed = summarize_trajectory(
        message.trajectory.robot, message.trajectory.people, d_safe=0.2, d_social=0.4
    )
    assert compare_figures(message, computed) == []


def test_every_key_and_setting_named_exists() -> None:
    from app.config import Settings
    from hcbench_robot.cli import PASSWORD_ENV

    for setting in set(re.findall(r"HCBENCH_([A-Z_]+)", DOC)) - {PASSWORD_ENV[len("HCBENCH_") :]}:
        assert setting.lower() in Settings.model_fields, setting  # the robot's own is not one


def test_every_file_and_python_name_named_exists() -> None:
    paths = set(re.findall(r"`((?:app|analysis|hcbench_wire|hcbench_robot|tests)/[\w/.]*)`", DOC))
    assert "hcbench_wire/schemas.py" in paths
    for path in paths:
        assert (PROJECT_ROOT / path).exists(), path
    names = set(re.findall(r"`(hcbench_(?:wire|robot)(?:\.\w+)*)`", DOC))
    assert "hcbench_robot.client.RobotClient" in names
    for name in names:
        module, _, attribute = name.rpartition(".")
        try:
            importlib.import_module(name)
        except ModuleNotFoundError:
            assert hasattr(importlib.import_module(module), attribute), name
