"""hcbench's statistics against R, the analysts' own tool, on the exported CSVs only.

A synthetic study with the awkward parts of real data (an aborted visit, a withdrawn
participant, a missing cell, a trial without robot summary, a block without questionnaire) is
written into the database, exported as CSV through the export code, and analysed twice: by
hcbench (the statistics service, the numbers GET /statistics answers) and by the R scripts of
tests/r/scripts (afex, lme4, emmeans; reading nothing but trials.csv, responses.csv and
participants.csv). Every number must agree to 1e-6, absolute and relative.

Reference: R 4.2.2 with afex 1.2-1, lme4 1.1-31, emmeans 1.8.4 (Debian bookworm).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import sqlalchemy as sa
from sqlmodel import Session

from analysis.statistics import study_statistics
from analysis.synthetic import synthetic_study
from app.models.study import StudyCreate
from app.services import exports
from app.services.frame_loader import load_study_frames
from app.services.frame_writer import write_study_frames
from app.services.statistics import filter_frames, study_statistics_for
from app.services.studies import DEFAULT_TEMPLATE, create_study
from tests.r.conftest import Rscript

TOLERANCE = 1e-6
PARTICIPANTS = 24
SEED = 11


def _close(got: Any, expected: Any) -> bool:
    """``got`` (R) equals ``expected`` (hcbench) to 1e-6, absolute and relative."""
    if got is None or expected is None:
        return got is None and expected is None
    if isinstance(expected, str | bool):
        return got == expected
    got, expected = float(got), float(expected)
    if math.isnan(got) or math.isnan(expected):
        return math.isnan(got) and math.isnan(expected)
    diff = abs(got - expected)
    return diff <= TOLERANCE and diff <= TOLERANCE * abs(expected) + 1e-12


def _differences(
    where: str, r_row: Mapping[str, Any], hcbench_row: Mapping[str, Any], keys: Iterable[str]
) -> list[str]:
    return [
        f"{where} {key}: R {r_row.get(key)!r}, hcbench {hcbench_row.get(key)!r}"
        for key in keys
        if not _close(r_row.get(key), hcbench_row.get(key))
    ]


@dataclass(frozen=True)
class Exported:
    directory: Path  # trials.csv, responses.csv, participants.csv
    statistics: dict[str, Any]  # what GET /statistics answers (default filters)
    table_3_trial: list[dict[str, Any]]  # Table III of the same frames at unit="trial"


@pytest.fixture
def exported(db: Session, engine: sa.Engine, tmp_path: Path) -> Exported:
    """The study's trials, responses and participants CSVs, and hcbench's statistics of it."""
    generated = synthetic_study(PARTICIPANTS, seed=SEED)
    trials, participants = generated.trials.copy(), generated.participants.copy()
    answers, responses = generated.answers.copy(), generated.responses.copy()
    codes = sorted(participants["participant"])
    # An aborted visit and a withdrawn participant: the default filters leave both out.
    trials["session_status"] = np.where(trials["participant"] == codes[0], "aborted", "completed")
    participants.loc[participants["participant"] == codes[1], "status"] = "withdrawn"
    # A missing cell for the metrics: both SNL trials of one participant aborted.
    trials.loc[(trials["participant"] == codes[2]) & (trials["condition"] == "SNL"), "status"] = (
        "aborted"
    )
    # A completed robot trial whose robot never sent a summary (its metrics missing).
    robot = (trials["condition_kind"] == "robot") & (trials["status"] == "completed")
    trials.loc[trials.index[robot & (trials["participant"] == codes[3])][0], "robot_duration_s"] = (
        np.nan
    )
    # A block without questionnaire: a missing cell for the factors.
    answers, responses = (
        frame[~((frame["participant"] == codes[4]) & (frame["condition"] == "TDP"))]
        for frame in (answers, responses)
    )
    study = create_study(
        db,
        study_create=StudyCreate(slug="rcheck", name="R cross-check", template=DEFAULT_TEMPLATE),
        actor=None,
    )
    write_study_frames(
        db,
        study=study,
        answers=answers,
        trials=trials,
        participants=participants,
        robot_baselines=generated.robot_baselines,
        responses=responses,
        synthetic=True,
        source="synthetic",
    )
    export_dir = tmp_path / "export"
    export_dir.mkdir()
    for dataset in ("trials", "responses", "participants"):
        file = exports.export_file(engine, study, dataset, "csv")
        (export_dir / f"{dataset}.csv").write_bytes(b"".join(file.chunks))
    statistics = study_statistics_for(db, study)
    # The awkward parts reached the statistics (else the cross-check would test less).
    assert statistics["filters"]["removed"]["withdrawn_participants"] == [codes[1]]
    assert len(statistics["filters"]["removed"]["aborted_sessions"]) == 1
    frames, _ = filter_frames(load_study_frames(db, study))
    at_trials = study_statistics(
        frames.answers,
        frames.responses,
        frames.trials,
        frames.participants,
        instrument_factors=frames.instrument_factors,
        table_3_unit="trial",
    )
    return Exported(export_dir, statistics, at_trials["table_3"])


def _rm_anova_problems(rscript: Rscript, exported: Exported) -> list[str]:
    """afex::aov_ez (GG) against ``rm_anova``."""
    r_rows = rscript.run("rm_anova.R", exported.directory)["rm_anova"]
    ours = {row["metric"]: row for row in exported.statistics["rm_anova"]}
    assert [row["metric"] for row in r_rows] == list(ours)
    problems = []
    for r_row in r_rows:
        row = ours[r_row["metric"]]
        assert row["note"] is None, row  # every measure of this study is testable
        problems += _differences(
            r_row["metric"],
            r_row,
            row,
            ("n_subjects", "F", "df1", "df2", "p", "p_gg", "eps_gg", "np2"),
        )
    # The missing cells dropped one participant (complete cases) from both families.
    analysed = PARTICIPANTS - 2
    assert {row["n_subjects"] for row in r_rows} == {analysed - 1}
    return problems


def _table_3_problems(rscript: Rscript, exported: Exported) -> list[str]:
    """cor.test and lm-based rm_corr against ``table_3`` at both units."""
    r_rows = rscript.run("table3.R", exported.directory)["table_3"]
    # The default unit (block) as GET /statistics answers it, and the trial level on request.
    assert exported.statistics["table_3_unit"] == "block"
    problems = []
    units = (("block", exported.statistics["table_3"]), ("trial", exported.table_3_trial))
    for unit, table in units:
        r_of = {(row["x"], row["y"]): row for row in r_rows if row["unit"] == unit}
        assert [(row["x"], row["y"]) for row in table] == list(r_of)
        for row in table:
            assert row["unit"] == unit and row["note"] is None, row
            problems += _differences(
                f"{row['x']} ~ {row['y']} ({unit})",
                r_of[(row["x"], row["y"])],
                row,
                ("n", "pearson_r", "pearson_p", "spearman_rho", "spearman_p")
                + ("rm_r", "rm_p", "rm_dof"),
            )
    return problems


def _mixed_model_problems(rscript: Rscript, exported: Exported) -> list[str]:
    """lme4 (LRT of ML fits) and emmeans (REML fit) against ``mixed_models``."""
    r_rows = rscript.run("mixed.R", exported.directory)["mixed_models"]
    ours = {row["measure"]: row for row in exported.statistics["mixed_models"]}
    assert [row["measure"] for row in r_rows] == list(ours)
    problems = []
    for r_row in r_rows:
        measure = r_row["measure"]
        row = ours[measure]
        assert row["converged"] is True, row
        problems += _differences(
            measure,
            r_row,
            row,
            (
                "group",
                "unit",
                "lme4_formula",
                "lme4_null_formula",
                "n_obs",
                "n_participants",
                "lrt_chi2",
                "lrt_df",
                "lrt_p",
                "loglik_ml_full",
                "loglik_ml_null",
                "var_participant",
                "var_residual",
            ),
        )
        # lme4's isSingular of the REML fit, where hcbench says "singular fit" in the note.
        if r_row["singular"] != ("singular fit" in (row["note"] or "")):
            problems.append(f"{measure} singular: R {r_row['singular']}, note {row['note']!r}")
        r_means = {m["condition"]: m for m in r_row["emmeans"]}
        assert sorted(r_means) == sorted(m["condition"] for m in row["emmeans"]), measure
        for emm in row["emmeans"]:
            problems += _differences(
                f"{measure} EMM {emm['condition']}",
                r_means[emm["condition"]],
                emm,
                ("estimate", "se", "ci_low", "ci_high"),
            )
        # emmeans orders the levels alphabetically, hcbench by the study: a pair may come
        # reversed, with the sign of its estimate and z.
        r_pairs = {(c["a"], c["b"]): c for c in r_row["contrasts"]}
        assert len(r_pairs) == len(row["contrasts"]), measure
        for contrast in row["contrasts"]:
            pair = (contrast["a"], contrast["b"])
            r_contrast = dict(r_pairs.get(pair) or r_pairs[pair[::-1]])
            if pair not in r_pairs:
                r_contrast["estimate"], r_contrast["z"] = -r_contrast["estimate"], -r_contrast["z"]
            problems += _differences(
                f"{measure} {pair[0]} - {pair[1]}",
                r_contrast,
                contrast,
                ("estimate", "se", "z", "p", "p_holm"),
            )
    return problems


def test_statistics_equal_r(rscript: Rscript, exported: Exported) -> None:
    """Every number of the three families within 1e-6 of R's (one study build per backend)."""
    problems = {
        "rm-ANOVA (rm_anova.R)": _rm_anova_problems(rscript, exported),
        "Table III (table3.R)": _table_3_problems(rscript, exported),
        "mixed models (mixed.R)": _mixed_model_problems(rscript, exported),
    }
    report = [f"{family}: {line}" for family, lines in problems.items() for line in lines]
    assert not report, f"{len(report)} numbers differ from R beyond {TOLERANCE}:\n" + "\n".join(
        report
    )


def test_the_tolerance_is_absolute_and_relative() -> None:
    assert _close(42.0 * (1 + 0.9e-6), 42.0) is False  # relatively close, 3.8e-5 apart
    assert _close(1.5e-18 * (1 + 2e-6), 1.5e-18) is True  # 1e-12 floor for tiny p-values
    assert _close(0.3 + 0.9e-6, 0.3) is False and _close(0.3 + 2e-7, 0.3) is True
    assert _close(None, None) and not _close(None, 0.0) and not _close(0.0, None)
    assert _close("a ~ b", "a ~ b") and not _close("a ~ b", "a ~ c")
