"""Cell formatting shared by the LaTeX tables and the HTML report, and JSON values of cells.

Both render the same statistics document (:func:`analysis.statistics.study_statistics`), so a
measure is named, and a number or p-value rounded, the same way in both: ``--`` stands for a
missing value.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from datetime import date, datetime
from typing import Any

import numpy as np
import pandas as pd

from analysis.rcm import METRICS

__all__ = [
    "display_name",
    "integer",
    "json_records",
    "json_safe",
    "json_value",
    "number",
    "p_value",
]


def display_name(name: Any) -> str:
    """A column or flag name as a reader expects it; metric names stay as they are.

    Parameters
    ----------
    name : object
        A factor column (``warmth_norm``), a metric (``R_haza``), a flag kind
        (``fast_response``) or None.

    Returns
    -------
    str
        ``_norm`` dropped, underscores as spaces, the first letter capitalised; a metric of
        :data:`analysis.rcm.METRICS` unchanged; ``""`` for None.

    Examples
    --------
    >>> display_name("warmth_norm"), display_name("fast_response"), display_name("R_extra_r")
    ('Warmth', 'Fast response', 'R_extra_r')
    """
    if name is None:
        return ""
    text = str(name)
    if text in METRICS:
        return text
    text = text.removesuffix("_norm").replace("_", " ")
    return text[:1].upper() + text[1:]


def number(value: Any, digits: int = 3) -> str:
    """A number with ``digits`` decimals, or ``--`` for None.

    Parameters
    ----------
    value : float or None
        The number (None where the statistics document has no value).
    digits : int
        Decimals shown.

    Returns
    -------
    str

    Examples
    --------
    >>> number(0.12345), number(27.0, 1), number(None)
    ('0.123', '27.0', '--')
    """
    if value is None:
        return "--"
    return f"{float(value):.{digits}f}"


def p_value(value: Any, *, below: str) -> str:
    """A p-value with three decimals, ``below`` under 0.001, or ``--`` for None.

    Parameters
    ----------
    value : float or None
        The p-value (None where the statistics document has no value).
    below : str
        What the output writes for p < 0.001 in its own markup, e.g. ``"< 0.001"``.

    Returns
    -------
    str

    Examples
    --------
    >>> p_value(0.0312, below="< 0.001"), p_value(0.0004, below="< 0.001")
    ('0.031', '< 0.001')
    >>> p_value(None, below="< 0.001")
    '--'
    """
    if value is None:
        return "--"
    return below if value < 0.001 else number(value)


def integer(value: Any) -> str:
    """A count or degrees of freedom as a whole number, or ``--`` for None.

    Parameters
    ----------
    value : int, float or None
        The value (a float such as ``95.0`` is shown without decimals).

    Returns
    -------
    str

    Examples
    --------
    >>> integer(95.0), integer(None)
    ('95', '--')
    """
    return "--" if value is None else str(int(value))


def json_records(frame: pd.DataFrame) -> list[dict[str, Any]]:
    """A frame's rows as JSON objects (:func:`json_value` of every cell)."""
    keys = [str(key) for key in frame.columns]
    if not keys:
        return [{} for _ in range(len(frame))]
    # Column by column: a float or integer column converts in one NumPy pass instead of one
    # json_value call per cell (the benchmark comparison turns thousands of rows into JSON).
    columns = [_json_column(frame.iloc[:, i]) for i in range(len(keys))]
    return [dict(zip(keys, row, strict=True)) for row in zip(*columns, strict=True)]


def _json_column(column: pd.Series) -> list[Any]:
    """One column's cells as :func:`json_value` would give them."""
    kind = column.dtype.kind if isinstance(column.dtype, np.dtype) else ""
    if kind == "f":
        values = column.to_numpy()
        cells = values.tolist()
        if not np.isfinite(values).all():
            for i in np.flatnonzero(~np.isfinite(values)):
                cells[i] = None
        return cells
    if kind and kind in "iub":
        return column.to_numpy().tolist()
    return [json_value(value) for value in column.tolist()]


def json_value(value: Any) -> Any:
    """A scalar as a JSON value: None for every kind of missing or non-finite number."""
    if value is None or value is pd.NA or value is pd.NaT:
        return None
    if isinstance(value, bool | np.bool_):
        return bool(value)
    if isinstance(value, int | np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        number = float(value)
        return number if math.isfinite(number) else None
    if isinstance(value, pd.Timestamp | datetime | date):
        return value.isoformat()
    if isinstance(value, str):
        return value
    return json_safe(value)


def json_safe(value: Any) -> Any:
    """Nested mappings and sequences as JSON values (:func:`json_value` of every leaf)."""
    if isinstance(value, Mapping):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, list | tuple | np.ndarray):
        return [json_safe(v) for v in value]
    if isinstance(value, str | int | float | bool | np.generic) or value is None:
        return json_value(value)
    if value is pd.NA or value is pd.NaT or isinstance(value, pd.Timestamp | datetime | date):
        return json_value(value)
    return str(value)
