"""Fixtures shared by the tests of the statistics document and of its renderings."""

from __future__ import annotations

from typing import Any

import pytest

from analysis.synthetic import SyntheticStudy, synthetic_study
from tests.analysis.factories import statistics_of


@pytest.fixture(scope="session")
def study() -> SyntheticStudy:
    """20 synthetic participants with the planted problems (an aborted trial, a fast reply)."""
    return synthetic_study(20, seed=4)


@pytest.fixture(scope="session")
def result(study: SyntheticStudy) -> dict[str, Any]:
    """The statistics document of ``study``; tests read it and never change it."""
    return statistics_of(study)
