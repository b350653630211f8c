"""Tests for analysis._format: the cell formatting the LaTeX tables and the HTML report share."""

from __future__ import annotations

import doctest

import analysis._format
from analysis._format import display_name, integer, number


def test_docstring_examples_run():
    result = doctest.testmod(analysis._format, optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.attempted >= 3
    assert result.failed == 0


def test_missing_values_read_as_two_dashes_and_names_as_words():
    assert (number(None), integer(None), display_name(None)) == ("--", "--", "")
    assert number(0.0005) == "0.001" and number(2, 2) == "2.00"
    assert display_name("straightlining") == "Straightlining"
    assert display_name("R_haza") == "R_haza"  # typeset by each output as it needs
