"""analysis._format.json_records: column-wise conversion equal to json_value of every cell."""

from __future__ import annotations

import numpy as np
import pandas as pd

from analysis._format import json_records, json_value


def _cell_by_cell(frame: pd.DataFrame) -> list[dict]:
    # The reference: pandas' own records, then json_value of each cell (what json_records did
    # before it converted whole columns).
    return [
        {str(key): json_value(value) for key, value in row.items()}
        for row in frame.to_dict("records")
    ]


MIXED = pd.DataFrame(
    {
        "float": [1.5, np.nan, np.inf],
        "int": [1, 2, 3],
        "text": ["x", None, np.nan],
        "flag": [True, False, True],
        "nullable": pd.array([1, None, 3], dtype="Int64"),
        "when": pd.to_datetime(["2020-01-01", None, "2021-01-01"]),
        "objects": [np.float64(1.5), np.int64(2), (1, 2)],
        "category": pd.Categorical(["a", "b", "a"]),
        "single": np.array([1.5, np.nan, -np.inf], dtype=np.float32),
        7: [0.25, 0.5, 0.75],
    }
)


def test_every_dtype_converts_as_cell_by_cell():
    records = json_records(MIXED)
    assert records == _cell_by_cell(MIXED)
    # Types too: a float stays a float, an integer an int, missing and non-finite are None.
    assert [type(v) for v in records[0].values()] == [
        type(v) for v in _cell_by_cell(MIXED)[0].values()
    ]
    assert records[1]["float"] is None and records[2]["float"] is None
    assert records[2]["single"] is None and records[1]["nullable"] is None
    assert records[0]["7"] == 0.25


def test_empty_frames_and_frames_without_columns():
    assert json_records(MIXED.iloc[:0]) == []
    assert json_records(pd.DataFrame(index=[0, 1])) == [{}, {}]


def test_a_large_float_frame_matches_to_the_bit():
    rng = np.random.default_rng(18)
    values = rng.normal(size=(500, 4))
    values[rng.random(values.shape) < 0.1] = np.nan
    frame = pd.DataFrame(values, columns=list("abcd"))
    frame["n"] = rng.integers(0, 100, size=500)
    assert json_records(frame) == _cell_by_cell(frame)
