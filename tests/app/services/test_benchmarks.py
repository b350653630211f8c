"""Benchmarks: membership checks and their reasons, the pooled comparison, replications."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pandas as pd
import pytest
from sqlmodel import Session

from analysis.meta import meta_table, paired_contrast_effects, random_effects
from analysis.pooled import pooled_mixed_model_table
from analysis.synthetic import synthetic_study
from app.errors import Conflict, InvalidInput, NotFound
from app.models import Study
from app.models.benchmark import Benchmark, BenchmarkCreate, BenchmarkStudyAdd
from app.models.study import ConditionIn
from app.services import benchmarks as service
from app.services.export_datasets import analysed_frames, cells_frame
from app.services.frame_loader import protocol_sha256
from app.services.frame_writer import write_synthetic_study
from app.services.studies import get_study
from tests import factories

CARTON = ["SNL", "TDP", "CADRL", "MB", "HH"]


def make_benchmark(
    db: Session, conditions: list[str] | None = None, slug: str = "bench"
) -> Benchmark:
    return service.create_benchmark(
        db,
        benchmark_create=BenchmarkCreate(slug=slug, name="Bench", conditions=conditions or CARTON),
        actor=None,
    )


def add(db: Session, benchmark: Benchmark, study: Study, **fields: Any) -> None:
    service.add_study(
        db,
        benchmark=benchmark,
        member_add=BenchmarkStudyAdd(study=study.slug, **fields),
        actor=None,
    )


def study_with(db: Session, codes: list[tuple[str, str]], slug: str | None = None) -> Study:
    """A carton-task study whose conditions are ``(code, kind)``."""
    return factories.make_study(
        db,
        slug=slug,
        conditions=[ConditionIn(code=c, label=c, kind=k) for c, k in codes],  # type: ignore[arg-type]
    )


# --------------------------------------------------------------------------------------------
# Membership: each refusal and its reason
# --------------------------------------------------------------------------------------------


def test_create_refuses_a_taken_slug_and_repeated_conditions(db: Session) -> None:
    make_benchmark(db)
    with pytest.raises(Conflict, match="A benchmark with slug 'bench' exists"):
        make_benchmark(db)
    with pytest.raises(InvalidInput, match=r"repeated: \['MB'\]"):
        make_benchmark(db, ["MB", "SNL", "MB"], slug="other")


def test_a_study_with_other_questionnaires_is_refused_naming_both(db: Session) -> None:
    benchmark = make_benchmark(db)
    first = factories.make_study(db, slug="lab-a")
    add(db, benchmark, first)
    other = factories.make_study(
        db,
        slug="lab-b",
        protocol=factories.carton_protocol(
            instruments=[{"id": "rosas", "version": "1"}, {"id": "godspeed", "version": "1"}]
        ),
    )
    with pytest.raises(Conflict) as refused:
        add(db, benchmark, other)
    assert str(refused.value) == (
        "Study 'lab-b' uses the questionnaires ['godspeed/1', 'rosas/1'], the members of "
        "benchmark 'bench' use ['rosas/1'] (as its first member 'lab-a'): their factor scores "
        "cannot be pooled. Add studies that use the same questionnaire versions, or create a "
        "benchmark for these."
    )
    assert [m.study for m in service.benchmark_public(db, benchmark).members] == ["lab-a"]


def test_a_condition_without_a_benchmark_label_is_refused_until_mapped(db: Session) -> None:
    benchmark = make_benchmark(db, ["SNL", "MB"])
    study = study_with(db, [("SOCIAL", "robot"), ("MB", "robot")], slug="lab-c")
    with pytest.raises(InvalidInput) as refused:
        add(db, benchmark, study)
    assert str(refused.value) == (
        "Condition ['SOCIAL'] of study 'lab-c' is not one of the benchmark's conditions "
        "['SNL', 'MB']: map it in condition_map (e.g. {\"SOCIAL\": \"SNL\"}), or map it to null "
        "to leave it out."
    )
    add(db, benchmark, study, condition_map={"SOCIAL": "SNL"})
    (member,) = service.benchmark_public(db, benchmark).members
    # The stored map names every code: the ones equal to a label map onto themselves.
    assert member.condition_map == {"SOCIAL": "SNL", "MB": "MB"}


def test_a_map_naming_codes_or_labels_that_do_not_exist_is_refused(db: Session) -> None:
    benchmark = make_benchmark(db, ["SNL", "MB"])
    study = study_with(db, [("SNL", "robot"), ("MB", "robot")], slug="lab-d")
    with pytest.raises(InvalidInput) as refused:
        add(db, benchmark, study, condition_map={"CADRL": "SNL"})
    assert str(refused.value) == (
        "condition_map names ['CADRL'], which study 'lab-d' does not have; its conditions are "
        "['SNL', 'MB']."
    )
    with pytest.raises(InvalidInput) as refused:
        add(db, benchmark, study, condition_map={"SNL": "DWA"})
    assert str(refused.value) == (
        "condition_map maps onto ['DWA'], which are not conditions of the benchmark; its "
        "conditions are ['SNL', 'MB']."
    )


def test_two_codes_onto_one_label_or_fewer_than_two_labels_are_refused(db: Session) -> None:
    benchmark = make_benchmark(db, ["SNL", "MB"])
    study = study_with(db, [("SNL", "robot"), ("MB", "robot"), ("X", "robot")], slug="lab-e")
    with pytest.raises(InvalidInput, match=r"Conditions \['MB', 'X'\] of study 'lab-e' would all"):
        add(db, benchmark, study, condition_map={"X": "MB"})
    with pytest.raises(InvalidInput, match="would bring 1 of the benchmark's conditions"):
        add(db, benchmark, study, condition_map={"X": None, "MB": None})
    add(db, benchmark, study, condition_map={"X": None})
    assert service.benchmark_public(db, benchmark).members[0].condition_map["X"] is None


def test_the_same_study_twice_is_refused(db: Session) -> None:
    benchmark = make_benchmark(db)
    study = factories.make_study(db, slug="lab-f")
    add(db, benchmark, study)
    with pytest.raises(Conflict, match="'lab-f' is a member of benchmark 'bench' already"):
        add(db, benchmark, study)


def test_a_replication_of_a_non_member_or_of_itself_is_refused(db: Session) -> None:
    benchmark = make_benchmark(db)
    original = factories.make_study(db, slug="orig")
    replication = factories.make_study(db, slug="repl")
    with pytest.raises(Conflict) as refused:
        add(db, benchmark, replication, replication_of="orig")
    assert str(refused.value) == (
        "replication_of 'orig' is not a member of benchmark 'bench' (members: []); add the "
        "original study first."
    )
    with pytest.raises(InvalidInput, match="cannot be a replication of itself"):
        add(db, benchmark, replication, replication_of="repl")
    add(db, benchmark, original)
    add(db, benchmark, replication, replication_of="orig")
    members = service.benchmark_public(db, benchmark).members
    assert [(m.study, m.replication_of) for m in members] == [("orig", None), ("repl", "orig")]


def test_a_label_behind_a_robot_and_a_human_condition_is_refused(db: Session) -> None:
    benchmark = make_benchmark(db, ["SNL", "HH"])
    add(db, benchmark, study_with(db, [("SNL", "robot"), ("HH", "human")], slug="lab-g"))
    robot_hh = study_with(db, [("SNL", "robot"), ("HH", "robot")], slug="lab-h")
    with pytest.raises(Conflict, match="'HH' of study 'lab-h' is a robot condition, but"):
        add(db, benchmark, robot_hh)


def test_removing_members(db: Session) -> None:
    benchmark = make_benchmark(db)
    original, replication = (factories.make_study(db, slug=s) for s in ("orig", "repl"))
    add(db, benchmark, original)
    add(db, benchmark, replication, replication_of="orig")
    with pytest.raises(Conflict, match=r"Members \['repl'\] are declared replications of 'orig'"):
        service.remove_study(db, benchmark=benchmark, study_slug="orig", actor=None)
    with pytest.raises(NotFound, match="'nobody' is not a member"):
        service.remove_study(db, benchmark=benchmark, study_slug="nobody", actor=None)
    service.remove_study(db, benchmark=benchmark, study_slug="repl", actor=None)
    service.remove_study(db, benchmark=benchmark, study_slug="orig", actor=None)
    assert service.benchmark_public(db, benchmark).members == []


def test_members_show_their_protocol_hash_and_questionnaires(db: Session) -> None:
    benchmark = make_benchmark(db)
    study = factories.make_study(db, slug="lab-i")
    add(db, benchmark, study)
    public = service.benchmark_public(db, benchmark)
    (member,) = public.members
    assert member.protocol_sha256 == protocol_sha256(study) and len(member.protocol_sha256) == 64
    assert member.instruments == public.instruments == ["rosas/1"]
    assert member.conditions == CARTON


# --------------------------------------------------------------------------------------------
# The pooled comparison
# --------------------------------------------------------------------------------------------


@pytest.fixture
def three_labs(db: Session) -> Benchmark:
    """Three synthetic carton studies of 4 participants; the third replicates the first, the
    second leaves out HH; everyone's MB is the benchmark's MOVEBASE."""
    benchmark = make_benchmark(db, ["SNL", "TDP", "CADRL", "MOVEBASE", "HH"])
    for i, slug in enumerate(("lab-a", "lab-b", "lab-c")):
        study = factories.make_study(db, slug=slug)
        write_synthetic_study(db, study=study, generated=synthetic_study(4, seed=40 + i))
        db.commit()
        extra: dict[str, Any] = {"replication_of": "lab-a"} if slug == "lab-c" else {}
        mapping: dict[str, str | None] = {"MB": "MOVEBASE"}
        if slug == "lab-b":
            mapping["HH"] = None
        add(db, benchmark, study, condition_map=mapping, **extra)
    return benchmark


def export_cells(db: Session, slug: str, mapping: dict[str, str | None]) -> pd.DataFrame:
    """The study's `cells` export frame, relabelled by hand."""
    frame = cells_frame(analysed_frames(db, get_study(db, slug)))
    frame["condition"] = frame["condition"].map(lambda c: mapping.get(c, c))
    return frame[frame["condition"].notna()].reset_index(drop=True)


def test_pooled_cells_are_each_members_cells_export_relabelled(
    db: Session, three_labs: Benchmark
) -> None:
    cells, members, left_out = service.pooled_cells(db, three_labs)
    assert left_out == [] and [m["study"] for m in members] == ["lab-a", "lab-b", "lab-c"]
    assert [m["participants"] for m in members] == [4, 4, 4]
    for slug in ("lab-a", "lab-b", "lab-c"):
        mine = cells[cells["study"] == slug].drop(columns=["study", "study_condition"])
        mapping = {"MB": "MOVEBASE", **({"HH": None} if slug == "lab-b" else {})}
        expected = export_cells(db, slug, mapping)
        pd.testing.assert_frame_equal(mine.reset_index(drop=True), expected)
    b = cells[cells["study"] == "lab-b"]
    assert set(b["condition"]) == {"SNL", "TDP", "CADRL", "MOVEBASE"}
    assert set(cells.loc[cells["condition"] == "MOVEBASE", "study_condition"]) == {"MB"}


def test_the_comparison_equals_analysis_pooled_and_meta_on_the_same_cells(
    db: Session, three_labs: Benchmark
) -> None:
    # Four measures keep it quick: two factors, a metric without HH, one with it.
    chosen = ["R_extra_h", "warmth_norm", "discomfort_norm", "R_extra_r"]
    document, cells = service.benchmark_comparison(db, three_labs, measures=chosen)
    assert document["schema"] == service.COMPARISON_SCHEMA and document["synthetic"] is True
    measures = document["measures"]
    # In the document's order (factors, then metrics), whatever the order asked.
    assert measures == ["warmth_norm", "discomfort_norm", "R_extra_r", "R_extra_h"]
    levels = ["SNL", "TDP", "CADRL", "MOVEBASE", "HH"]
    assert document["conditions"] == levels
    direct = pooled_mixed_model_table(cells, measures, conditions=levels)
    for name in ("models", "emmeans", "contrasts"):
        mine = pd.DataFrame(document[name])[list(getattr(direct, name).columns)]
        pd.testing.assert_frame_equal(mine, getattr(direct, name), check_dtype=False)
    expected_meta = meta_table(cells, measures=measures, conditions=levels)
    mine = pd.DataFrame(document["meta"])[list(expected_meta.columns)]
    pd.testing.assert_frame_equal(mine, expected_meta, check_dtype=False, rtol=1e-12)
    # HH is only in two studies: its contrasts pool 2 studies, the others 3.
    hh = pd.DataFrame(document["meta"]).query("b == 'HH' and measure == 'warmth_norm'")
    assert set(hh["studies"]) == {2}
    # The leaderboard: EMMs highest first, with the studies and participants behind each.
    warmth = next(b for b in document["leaderboard"] if b["measure"] == "warmth_norm")
    estimates = [m["estimate"] for m in warmth["methods"]]
    assert estimates == sorted(estimates, reverse=True) and len(estimates) == 5
    by_condition = {m["condition"]: m for m in warmth["methods"]}
    assert (by_condition["HH"]["studies"], by_condition["HH"]["participants"]) == (2, 8)
    assert (by_condition["SNL"]["studies"], by_condition["SNL"]["participants"]) == (3, 12)


def test_a_hand_built_frame(db: Session) -> None:
    """Two studies, three participants each, conditions A and B: the paired differences are
    1, 2, 3 (study s) and 2, 2, 5 (study t) by construction."""
    rows = []
    for study, diffs in (("s", [1.0, 2.0, 3.0]), ("t", [2.0, 2.0, 5.0])):
        for i, d in enumerate(diffs):
            base = 10.0 + i
            rows += [
                {"study": study, "participant": f"P{i}", "condition": "A", "y": base + d},
                {"study": study, "participant": f"P{i}", "condition": "B", "y": base},
            ]
    cells = pd.DataFrame(rows)
    document = service.comparison_of_cells(cells, conditions=["A", "B"], measures=["y"])
    effects = {e["study"]: e for e in document["study_effects"]}
    # By hand: s: mean 2, var 1/3; t: mean 3, var 3/3 = 1.
    assert effects["s"]["effect"] == pytest.approx(2.0) and effects["s"][
        "variance"
    ] == pytest.approx(1 / 3)
    assert effects["t"]["effect"] == pytest.approx(3.0) and effects["t"][
        "variance"
    ] == pytest.approx(1.0)
    (pooled,) = document["meta"]
    # Fixed-effect weights 3 and 1; Q = 3 (2 - 2.25)^2 + (3 - 2.25)^2 = 0.75 < df, so tau^2 = 0
    # and the estimate is the inverse-variance mean 2.25 with se sqrt(1/4).
    assert pooled["tau2"] == 0.0 and pooled["estimate"] == pytest.approx(2.25)
    assert pooled["se"] == pytest.approx(0.5) and pooled["q"] == pytest.approx(0.75)
    assert [effects["s"]["weight"], effects["t"]["weight"]] == pytest.approx([75.0, 25.0])
    fit = random_effects([2.0, 3.0], [1 / 3, 1.0])
    assert pooled["estimate"] == fit.estimate and pooled["i2"] == fit.i2
    direct = pooled_mixed_model_table(cells, ["y"], conditions=["A", "B"])
    (contrast,) = document["contrasts"]
    assert contrast["estimate"] == direct.contrasts["estimate"].iloc[0]
    # Balanced and complete: the pooled A - B contrast is the mean difference, 2.5.
    assert contrast["estimate"] == pytest.approx(2.5)
    assert document["leaderboard"][0]["methods"][0]["condition"] == "A"


def test_a_study_without_spread_is_left_out_of_that_contrast() -> None:
    rows = []
    for study, diffs in (("s", [1.0, 2.0, 3.0]), ("t", [2.0, 2.0, 5.0]), ("u", [1.0, 1.0, 1.0])):
        for i, d in enumerate(diffs):
            rows += [
                {"study": study, "participant": f"P{i}", "condition": "A", "y": 5.0 + d},
                {"study": study, "participant": f"P{i}", "condition": "B", "y": 5.0},
            ]
    document = service.comparison_of_cells(
        pd.DataFrame(rows), conditions=["A", "B"], measures=["y"]
    )
    (pooled,) = document["meta"]
    assert pooled["studies"] == 2 and pooled["left_out_studies"] == ["u"]
    assert pooled["estimate"] == pytest.approx(2.25)


def test_filters_by_studies_and_scenario(db: Session, three_labs: Benchmark) -> None:
    with pytest.raises(InvalidInput, match=r"No measure \['speed'\] in the pooled cells"):
        service.benchmark_comparison(db, three_labs, measures=["speed"])
    document, cells = service.benchmark_comparison(db, three_labs, studies=["lab-a"])
    assert document["models"] == [] and "at least 2 member studies" in document["notes"][0]
    with pytest.raises(InvalidInput, match=r"studies \['lab-x'\] are not members"):
        service.benchmark_comparison(db, three_labs, studies=["lab-x"])
    with pytest.raises(InvalidInput, match="No member study of benchmark 'bench' has scenario"):
        service.benchmark_comparison(db, three_labs, scenario="nowhere")
    document, cells = service.benchmark_comparison(
        db, three_labs, scenario="coinciding", studies=["lab-a", "lab-b"], measures=["R_dist"]
    )
    assert set(cells["study"]) == {"lab-a", "lab-b"}
    assert document["filters"] == {
        "scenario": "coinciding",
        "studies": ["lab-a", "lab-b"],
        "measures": ["R_dist"],
    }
    assert [m["measure"] for m in document["models"]] == ["R_dist"]
    assert {m["n_studies"] for m in document["models"]} == {2}
    # One robot trial per block and scenario: a block's metrics are its coinciding trial's.
    assert set(cells["n_trials"]) <= {0, 1}


def test_csv_and_latex(db: Session, three_labs: Benchmark) -> None:
    document, cells = service.benchmark_comparison(db, three_labs, measures=["competence_norm"])
    meta_csv = service.render_comparison(document, cells, "csv", table="meta")
    assert meta_csv.splitlines()[0].startswith("measure,a,b,studies,participants,k,method")
    assert len(meta_csv.splitlines()) == len(document["meta"]) + 1
    cells_csv = service.render_comparison(document, cells, "csv")
    assert len(cells_csv.splitlines()) == len(cells) + 1
    latex = service.render_comparison(document, cells, "latex")
    assert r"\label{tab:benchmark-pooled}" in latex and r"\label{tab:benchmark-meta}" in latex
    assert "MOVEBASE" in latex and "Synthetic data." in latex


# --------------------------------------------------------------------------------------------
# Replications
# --------------------------------------------------------------------------------------------


Z = 1.959963984540054  # scipy.stats.norm.ppf(0.975)


@pytest.mark.parametrize(
    ("original", "replication", "criteria", "verdict"),
    [
        # Same sign, CI above 0, |0.5 - 0.4| = 0.1 <= 1.96 sqrt(0.02) = 0.277.
        ((0.5, 0.1), (0.4, 0.1, (0.2, 0.6)), (True, True, True), "replicated"),
        # Same sign and inside, but the replication's CI covers 0.
        ((0.5, 0.1), (0.3, 0.2, (-0.1, 0.7)), (True, False, True), "inconclusive"),
        # Opposite signs within sampling error.
        ((0.1, 0.1), (-0.05, 0.1, (-0.25, 0.15)), (False, False, True), "inconclusive"),
        # Same sign, CI excludes 0, but |1.0 - 0.3| = 0.7 > 0.277: the studies disagree.
        ((1.0, 0.1), (0.3, 0.1, (0.1, 0.5)), (True, True, False), "inconsistent"),
        # Opposite and significant: outside too.
        ((0.5, 0.1), (-0.5, 0.1, (-0.7, -0.3)), (False, True, False), "inconsistent"),
    ],
)
def test_replication_verdicts(
    original: tuple[float, float],
    replication: tuple[float, float, tuple[float, float]],
    criteria: tuple[bool, bool, bool],
    verdict: str,
) -> None:
    result = service.replication_verdict(*original, *replication)
    assert (result["same_sign"], result["ci_excludes_zero"], result["original_in_pi"]) == criteria
    assert result["verdict"] == verdict
    half = Z * math.sqrt(original[1] ** 2 + replication[1] ** 2)
    assert result["pi_low"] == pytest.approx(replication[0] - half)
    assert result["pi_high"] == pytest.approx(replication[0] + half)


def paired_cells(study: str, diffs: list[float]) -> pd.DataFrame:
    rows = []
    for i, d in enumerate(diffs):
        rows += [
            {"study": study, "participant": f"P{i}", "condition": "A", "y": 3.0 + d},
            {"study": study, "participant": f"P{i}", "condition": "B", "y": 3.0},
        ]
    return pd.DataFrame(rows)


def test_replication_effects_on_constructed_studies() -> None:
    original = paired_cells("o", [1.0, 2.0, 3.0, 2.0])  # mean 2, sd sqrt(2/3)
    same = paired_cells("r", [1.5, 2.5, 2.0, 2.0])  # mean 2, sd sqrt(1/6)
    (row,) = service.replication_effects(original, same, conditions=["A", "B"], measures=["y"])
    assert row["original"]["estimate"] == pytest.approx(2.0)
    assert row["original"]["se"] == pytest.approx(math.sqrt(2 / 3 / 4))
    assert row["replication"]["se"] == pytest.approx(math.sqrt(1 / 6 / 4))
    assert row["verdict"] == "replicated"
    opposite = paired_cells("r", [-1.5, -2.5, -2.0, -2.0])
    (row,) = service.replication_effects(original, opposite, conditions=["A", "B"], measures=["y"])
    assert (row["same_sign"], row["ci_excludes_zero"], row["original_in_pi"]) == (
        False,
        True,
        False,
    )
    assert row["verdict"] == "inconsistent"
    # The study's own interval is the paired t interval of paired_contrast_effects.
    expected = paired_contrast_effects(opposite, value="y", a="A", b="B").iloc[0]
    assert row["replication"]["ci_low"] == expected["ci_low"]


def test_the_replication_report_of_a_benchmark(db: Session, three_labs: Benchmark) -> None:
    report = service.replication_report(db, three_labs)
    assert report["schema"] == service.REPLICATION_SCHEMA
    (pair,) = report["replications"]
    assert (pair["original"], pair["replication"]) == ("lab-a", "lab-c")
    cells, _, _ = service.pooled_cells(db, three_labs)
    measures = [c for c in cells.columns if c.endswith("_norm")]
    expected = service.replication_effects(
        cells[cells["study"] == "lab-a"],
        cells[cells["study"] == "lab-c"],
        conditions=three_labs.conditions,
        measures=measures,
    )
    mine = [e for e in pair["effects"] if e["measure"] in measures]
    assert mine == expected and len(mine) == 3 * 10
    assert sum(pair["summary"].values()) == len(pair["effects"])
    assert all(np.isfinite(e["pi_low"]) for e in pair["effects"])


def test_the_docstring_examples() -> None:
    import doctest

    result = doctest.testmod(service)
    assert result.attempted >= 2 and result.failed == 0


def test_a_change_to_one_member_re_reads_that_member_only(
    db: Session, three_labs: Benchmark
) -> None:
    """The member cells and the comparison are kept per version of each member's data: a
    correction in lab-b re-reads lab-b alone, and the comparison after it equals one computed
    with nothing kept; a withdrawal in lab-a does the same for lab-a."""
    from sqlmodel import select

    from app.models import Answer, Participant, Response
    from app.models.questionnaire import CorrectionCreate
    from app.services.participants import withdraw_participant
    from app.services.questionnaires import correct_answer

    def fresh() -> dict[str, Any]:
        service.MEMBER_CELLS_CACHE.clear()
        service.COMPARISON_CACHE.clear()
        return service.benchmark_comparison(db, three_labs, measures=chosen)[0]

    def reads(change: Any) -> tuple[int, dict[str, Any]]:
        before = service.MEMBER_CELLS_CACHE.misses
        change()
        document = service.benchmark_comparison(db, three_labs, measures=chosen)[0]
        return service.MEMBER_CELLS_CACHE.misses - before, document

    chosen = ["warmth_norm", "R_dist"]
    first = fresh()
    misses, again = reads(lambda: None)
    assert misses == 0 and again is first  # nothing changed: the kept document itself

    actor = factories.make_user(db)
    lab_b = get_study(db, "lab-b")
    response = db.exec(select(Response).where(Response.study_id == lab_b.id)).first()
    assert response is not None

    happy = db.exec(
        select(Answer).where(Answer.response_id == response.id, Answer.item == "happy")
    ).one()

    def correct() -> None:
        correct_answer(
            db,
            study=lab_b,
            response=response,
            correction=CorrectionCreate(
                item="happy", value=1 if happy.value != 1 else 9, reason="typo"
            ),
            actor=actor,
        )
        db.commit()

    misses, corrected = reads(correct)
    assert misses == 1
    assert corrected != first  # warmth of that participant changed
    assert corrected == fresh()

    lab_a = get_study(db, "lab-a")
    participant = db.exec(select(Participant).where(Participant.study_id == lab_a.id)).first()
    assert participant is not None

    def withdraw() -> None:
        withdraw_participant(db, study=lab_a, participant=participant, reason="t", actor=actor)
        db.commit()

    misses, withdrawn = reads(withdraw)
    assert misses == 1 and withdrawn["members"][0]["participants"] == 3
    assert withdrawn == fresh()
