"""analysis.meta's per-study paired effects against a pandas pivot and groupby (gaps included)."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from analysis.meta import meta_table, paired_contrast_effects, paired_contrasts


def _cells() -> pd.DataFrame:
    # Repeated blocks (cells averaged per participant x condition), missing values, a
    # participant without one condition, a study with a single complete pair (left out) and
    # participant labels shared by different studies (nested, not crossed).
    rng = np.random.default_rng(11)
    rows = []
    for s, n in (("lab-b", 6), ("lab-a", 5), ("lab-c", 2)):
        for p in range(n):
            for c in ("X", "Y", "Z"):
                if s == "lab-c" and p == 1 and c == "Y":
                    continue
                for _ in range(2):
                    rows.append(
                        {
                            "study": s,
                            "participant": f"P{p}",
                            "condition": c,
                            "v": rng.normal(),
                            "w": rng.normal(),
                        }
                    )
    cells = pd.DataFrame(rows)
    cells.loc[[3, 17, 40], "v"] = np.nan
    return cells


def _by_pandas(cells: pd.DataFrame, value: str, a: str, b: str) -> pd.DataFrame:
    """The reference: a pivot of the cell means, then mean and var per study (pandas)."""
    wide = cells.pivot_table(
        index=["study", "participant"], columns="condition", values=value, aggfunc="mean"
    ).dropna(subset=[a, b])
    diff = (wide[a] - wide[b]).groupby(level="study")
    out = pd.DataFrame(
        {"n": diff.size(), "effect": diff.mean(), "variance": diff.var() / diff.size()}
    )
    return out[out["n"] >= 2]


@pytest.mark.parametrize(("a", "b"), [("X", "Y"), ("Z", "X"), ("Y", "Z")])
def test_paired_effects_are_the_pivots(a: str, b: str) -> None:
    cells = _cells()
    got = paired_contrast_effects(cells, value="v", a=a, b=b)
    ref = _by_pandas(cells, "v", a, b)
    assert list(got["study"]) == list(ref.index)
    # lab-c has one complete pair when Y is in the contrast (its P1 has no Y): left out.
    assert ("lab-c" in list(got["study"])) == ("Y" not in (a, b))
    assert list(got["n"]) == list(ref["n"])
    assert got["effect"].to_numpy() == pytest.approx(ref["effect"].to_numpy(), rel=1e-12)
    assert got["variance"].to_numpy() == pytest.approx(ref["variance"].to_numpy(), rel=1e-12)
    assert got["se"].to_numpy() == pytest.approx(np.sqrt(ref["variance"].to_numpy()), rel=1e-12)


def test_meta_table_uses_the_same_per_study_effects() -> None:
    cells = _cells()
    table = meta_table(cells, measures=["v", "w"], method="DL")
    for row in table.itertuples():
        per_study = paired_contrast_effects(cells, value=row.measure, a=row.a, b=row.b)
        assert row.studies == len(per_study)
        assert row.participants == int(per_study["n"].sum())


def test_a_condition_nobody_has_gives_no_effects() -> None:
    got = paired_contrast_effects(_cells(), value="v", a="X", b="nowhere")
    assert got.empty and list(got.columns) == [
        "study",
        "n",
        "effect",
        "variance",
        "se",
        "ci_low",
        "ci_high",
    ]


def test_every_pair_keyed_once_is_each_pair_on_its_own() -> None:
    # paired_contrasts keys the measure once for all pairs (the benchmark comparison's path);
    # each frame must be the pandas pivot's numbers for that pair, as paired_contrast_effects.
    cells = _cells()
    pairs = [("X", "Y"), ("Z", "X"), ("Y", "Z"), ("X", "absent")]
    by_pair = paired_contrasts(cells, value="v", pairs=pairs)
    assert list(by_pair) == pairs
    assert by_pair[("X", "absent")].empty
    for a, b in pairs[:3]:
        ref = _by_pandas(cells, "v", a, b)
        got = by_pair[(a, b)]
        assert list(got["study"]) == list(ref.index)
        assert got["effect"].to_numpy() == pytest.approx(ref["effect"].to_numpy(), rel=1e-12)
        assert got["variance"].to_numpy() == pytest.approx(ref["variance"].to_numpy(), rel=1e-12)
        alone = paired_contrast_effects(cells, value="v", a=a, b=b)
        pd.testing.assert_frame_equal(got.reset_index(drop=True), alone.reset_index(drop=True))
