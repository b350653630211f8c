"""Checks of the frames the analysis functions read: one error type, one message format.

Every function of :mod:`analysis` that reads named columns of a frame checks them here first,
so a bad frame is reported the same way everywhere: the frame by its parameter name, then what
is wrong with it.
"""

from __future__ import annotations

from collections.abc import Hashable, Iterable

import pandas as pd

__all__ = ["FrameError", "require_columns", "require_unique", "require_values"]

# How many offending rows or values a message lists before it says "and N more".
_SHOWN = 5


class FrameError(ValueError, KeyError):
    """A frame lacks a column, a value or the uniqueness a function needs.

    A :class:`ValueError` (the input is wrong), and also a :class:`KeyError`: the statistics,
    figure and quality functions raised KeyError for a missing column before the checks were
    shared, and handlers written for that still catch it.
    """

    # KeyError's __str__ would print the message in quotes.
    __str__ = BaseException.__str__


def require_columns(frame: pd.DataFrame, columns: Iterable[Hashable], *, name: str) -> None:
    """Check that ``frame`` is a DataFrame with every column of ``columns``.

    Parameters
    ----------
    frame : pandas.DataFrame
        The frame to check.
    columns : iterable of hashable
        Column names it must have (repeats are ignored).
    name : str
        What the caller calls the frame (usually the parameter name), for the message.

    Raises
    ------
    TypeError
        If ``frame`` is not a DataFrame.
    FrameError
        Naming the frame, every missing column and the columns it has.

    Examples
    --------
    >>> import pandas as pd
    >>> require_columns(pd.DataFrame({"a": [1]}), ["a", "b", "c"], name="scores")
    Traceback (most recent call last):
    ...
    analysis._checks.FrameError: scores is missing column(s) ['b', 'c']; it has ['a']
    """
    if not isinstance(frame, pd.DataFrame):
        raise TypeError(f"{name} must be a pandas DataFrame, got {type(frame).__name__}")
    missing = [c for c in dict.fromkeys(columns) if c not in frame.columns]
    if missing:
        raise FrameError(f"{name} is missing column(s) {missing}; it has {list(frame.columns)}")


def require_values(frame: pd.DataFrame, columns: Iterable[Hashable], *, name: str) -> None:
    """Check that no row of ``frame`` leaves a column of ``columns`` empty (NaN or None).

    Parameters
    ----------
    frame : pandas.DataFrame
        The frame to check, with every column of ``columns`` (see :func:`require_columns`).
    columns : iterable of hashable
        Columns that must have a value in every row, checked in this order.
    name : str
        What the caller calls the frame, for the message.

    Raises
    ------
    FrameError
        Naming the first column with empty cells and the first rows (index labels) affected.

    Examples
    --------
    >>> import pandas as pd
    >>> require_values(pd.DataFrame({"id": [1, None]}), ["id"], name="trials")
    Traceback (most recent call last):
    ...
    analysis._checks.FrameError: trials.id is empty in row(s) [1]
    """
    for column in columns:
        empty = frame[column].isna()
        if empty.any():
            rows = frame.index[empty].tolist()
            raise FrameError(f"{name}.{column} is empty in row(s) {_some(rows)}")


def require_unique(frame: pd.DataFrame, column: Hashable, *, name: str) -> None:
    """Check that ``column`` of ``frame`` holds no value twice.

    Parameters
    ----------
    frame : pandas.DataFrame
        The frame to check, with ``column``.
    column : hashable
        The column that identifies a row (e.g. ``trial_id``).
    name : str
        What the caller calls the frame, for the message.

    Raises
    ------
    FrameError
        Naming the column and the first repeated values, in order of appearance.

    Examples
    --------
    >>> import pandas as pd
    >>> require_unique(pd.DataFrame({"trial_id": [1, 2, 1, 1]}), "trial_id", name="trials")
    Traceback (most recent call last):
    ...
    analysis._checks.FrameError: trials.trial_id must be unique; repeated: [1]
    """
    values = frame[column]
    repeated = list(dict.fromkeys(values[values.duplicated()]))
    if repeated:
        raise FrameError(f"{name}.{column} must be unique; repeated: {_some(repeated)}")


def _some(values: list[object]) -> str:
    more = f" and {len(values) - _SHOWN} more" if len(values) > _SHOWN else ""
    return f"{values[:_SHOWN]}{more}"
