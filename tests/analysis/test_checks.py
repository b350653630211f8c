"""Tests for analysis._checks: every frame check raises one error type with one message format."""

from __future__ import annotations

import doctest

import pandas as pd
import pytest

import analysis._checks
from analysis import figures, quality, rcm, scoring, stats
from analysis._checks import FrameError, require_columns, require_unique, require_values
from analysis.frames import check_participants


def test_docstring_examples_run():
    result = doctest.testmod(analysis._checks, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.attempted >= 6
    assert result.failed == 0


def test_a_missing_column_names_the_frame_every_missing_column_and_what_it_has():
    frame = pd.DataFrame({"participant": ["P1"], "condition": ["SNL"]})
    with pytest.raises(FrameError) as error:
        require_columns(frame, ["participant", "warmth", "competence", "warmth"], name="scores")
    assert str(error.value) == (
        "scores is missing column(s) ['warmth', 'competence']; it has ['participant', 'condition']"
    )
    require_columns(frame, ["condition"], name="scores")  # no exception


def test_frame_error_is_caught_as_value_error_and_as_key_error():
    # ValueError for the loaders and services; KeyError for code written when stats, figures
    # and quality raised that for a missing column.
    frame = pd.DataFrame({"a": [1]})
    for caught in (ValueError, KeyError):
        with pytest.raises(caught):
            require_columns(frame, ["b"], name="data")


def test_something_else_than_a_frame_is_a_type_error():
    with pytest.raises(TypeError, match="answers must be a pandas DataFrame, got list"):
        require_columns([{"a": 1}], ["a"], name="answers")


def test_empty_values_and_repeats_name_the_first_rows_and_values():
    frame = pd.DataFrame({"trial_id": [1, 2, 2, 3, 3, 4, 4, 5, 5, 6, 6, 7, 7, 1]})
    with pytest.raises(FrameError, match=r"^trials.trial_id must be unique; repeated: "):
        require_unique(frame, "trial_id", name="trials")
    with pytest.raises(FrameError) as error:
        require_unique(frame, "trial_id", name="trials")
    assert str(error.value).endswith("[2, 3, 4, 5, 6] and 2 more")  # order of appearance
    gaps = pd.DataFrame({"id": [None] * 7})
    with pytest.raises(FrameError, match=r"gaps.id is empty in row\(s\) \[0, 1, 2, 3, 4\] and 2"):
        require_values(gaps, ["id"], name="gaps")


@pytest.mark.parametrize(
    ("call", "name"),
    [
        (lambda f: stats.anova_table(f, ["warmth"]), "data"),
        (lambda f: stats.demographics(f), "participants"),
        (lambda f: figures.correlation_heatmap(f), "corr_table"),
        (lambda f: quality.straightlining(f), "answers"),
        (lambda f: rcm.condition_metrics(f), "trial_metrics_df"),
        (lambda f: scoring.pivot_factor_scores(f), "scores"),
        (lambda f: check_participants(f), "participants"),
    ],
)
def test_every_family_reports_a_missing_column_the_same_way(call, name):
    with pytest.raises(
        FrameError, match=rf"^{name} is missing column\(s\) \[.+\]; it has \['x'\]$"
    ):
        call(pd.DataFrame({"x": [1.0]}))
