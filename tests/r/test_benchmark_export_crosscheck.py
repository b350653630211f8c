"""A benchmark's exported comparison against lme4, emmeans and metafor (issue 18, Correctness).

Three synthetic carton studies (5, 4 and 6 participants) are stored in a real database
(SQLite file; also PostgreSQL when HCBENCH_TEST_POSTGRES_URL is set) and made the members of a
benchmark through the API, as in ``tests/app/services/test_benchmarks.py::three_labs``: MB maps
onto the benchmark's MOVEBASE, lab-b leaves out HH (so HH's contrasts pool 2 studies). The
synthetic generator hits each condition's mean exactly in every study, which would make every
tau^2 and the study variance 0; so each lab gets its own level of every factor and its own TDP
effect (on warmth and R_extra_r), and heterogeneity has something to estimate.

The comparison document (``?format=json``, REML and DL) and the pooled cells
(``?format=csv&table=cells``) are fetched through the API; R reads only the CSV
(``tests/r/scripts/pooled.R``, ``meta.R``, the measures and the benchmark's condition order as
options) and fits ``lmer(y ~ condition + (1 | study/participant))`` (variance components,
log-likelihoods, the ML likelihood-ratio test, emmeans EMMs and Holm contrasts) and, per
measure and contrast, ``metafor::rma`` of the per-study paired differences (tau^2, I^2, H^2, Q,
the pooled effect, its se, CI and prediction interval). Every number must agree to 1e-6.

Reference: R 4.2.2 with lme4 1.1-31, emmeans 1.8.4, metafor 3.8-1 (Debian bookworm,
r-cran-lme4, r-cran-emmeans, r-cran-metafor).
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlmodel import Session

from analysis.synthetic import DEFAULT_TARGETS, synthetic_study
from app.services.frame_writer import write_synthetic_study
from tests import factories
from tests.r.conftest import Rscript

TOLERANCE = 1e-6
CONDITIONS = ["SNL", "TDP", "CADRL", "MOVEBASE", "HH"]
#: Two RoSAS factors, a metric with a lab-specific TDP effect and one without; metrics have no
#: value in the human condition HH, so their models have 4 levels and their HH contrasts none.
MEASURES = ["warmth_norm", "discomfort_norm", "R_extra_r", "R_dist"]
#: lab -> (participants, seed, shift of every factor, extra shift of TDP's warmth, of its R_extra_r)
LABS = {
    "lab-a": (5, 40, 0.0, 0.0, 0.0),
    "lab-b": (4, 41, 0.09, 0.14, 0.07),
    "lab-c": (6, 42, -0.07, -0.1, -0.05),
}
FACTORS = ("warmth_norm", "competence_norm", "discomfort_norm")
MODEL_FIELDS = (
    "var_participant", "var_study", "var_residual", "loglik_reml",
    "lrt_chi2", "lrt_p", "loglik_ml_full", "loglik_ml_null",
)  # fmt: skip
META_FIELDS = (
    "estimate", "se", "tau2", "i2", "h2", "q", "q_p", "ci_low", "ci_high", "pi_low", "pi_high",
)  # fmt: skip


def _targets(level: float, tdp_warmth: float, tdp_extra_r: float) -> dict[str, dict[str, float]]:
    """The paper's condition means moved by one lab's level and its TDP effect."""
    targets = {c: dict(values) for c, values in DEFAULT_TARGETS.items()}
    for values in targets.values():
        for factor in FACTORS:
            values[factor] += level
    targets["TDP"]["warmth_norm"] += tdp_warmth
    targets["TDP"]["R_extra_r"] += tdp_extra_r
    return targets


def _benchmark(client: TestClient, db: Session, headers: Mapping[str, str]) -> None:
    body = {"slug": "bench", "name": "Carton methods", "conditions": CONDITIONS}
    assert client.post("/api/benchmarks", json=body, headers=headers).status_code == 201
    for slug, (n, seed, level, tdp_warmth, tdp_extra_r) in LABS.items():
        study = factories.make_study(db, slug=slug)
        generated = synthetic_study(n, seed=seed, targets=_targets(level, tdp_warmth, tdp_extra_r))
        write_synthetic_study(db, study=study, generated=generated)
        db.commit()
        mapping = {"MB": "MOVEBASE", **({"HH": None} if slug == "lab-b" else {})}
        added = client.post(
            "/api/benchmarks/bench/studies",
            json={"study": slug, "condition_map": mapping},
            headers=headers,
        )
        assert added.status_code == 201, added.text


def _close(got: Any, expected: Any, *where: object) -> None:
    assert got == pytest.approx(expected, rel=TOLERANCE, abs=TOLERANCE), where


@pytest.mark.slow
def test_the_exported_benchmark_comparison_matches_lme4_emmeans_and_metafor(
    rscript: Rscript,
    client: TestClient,
    db: Session,
    experimenter_headers: dict[str, str],
    viewer_headers: dict[str, str],
    tmp_path: Path,
) -> None:
    _benchmark(client, db, experimenter_headers)
    url = "/api/benchmarks/bench/comparison"
    params = {"measures": ",".join(MEASURES)}
    documents = {}
    for method in ("REML", "DL"):
        got = client.get(url, params={**params, "method": method}, headers=viewer_headers)
        assert got.status_code == 200, got.text
        documents[method] = got.json()
    exported = client.get(
        url, params={**params, "format": "csv", "table": "cells"}, headers=viewer_headers
    )
    assert exported.status_code == 200 and exported.headers["content-type"].startswith("text/csv")
    (tmp_path / "cells.csv").write_text(exported.text)
    document = documents["REML"]
    assert document["measures"] == MEASURES and document["conditions"] == CONDITIONS
    assert document["notes"] == []
    options = (f"--measures={','.join(MEASURES)}", f"--levels={','.join(CONDITIONS)}")
    diffs: dict[str, float] = {}

    def compare(kind: str, got: Any, expected: Any, *where: object) -> None:
        _close(got, expected, kind, *where)
        diffs[kind] = max(diffs.get(kind, 0.0), abs(got - expected))

    # lme4 + emmeans: the mixed model of each measure.
    r_models = {fit["measure"]: fit for fit in rscript.run("pooled.R", tmp_path, *options)}
    assert list(r_models) == MEASURES
    models = {m["measure"]: m for m in document["models"]}
    assert list(models) == MEASURES
    for measure, fit in r_models.items():
        ours = models[measure]
        for name in MODEL_FIELDS:
            compare("model", ours[name], fit[name], measure, name)
        assert ours["lrt_df"] == fit["lrt_df"] == (4 if measure.endswith("_norm") else 3)
        emms = {e["condition"]: e for e in document["emmeans"] if e["measure"] == measure}
        assert sorted(emms) == sorted(e["condition"] for e in fit["emmeans"])
        for emm in fit["emmeans"]:
            for name in ("estimate", "se", "ci_low", "ci_high"):
                compare("emmeans", emms[emm["condition"]][name], emm[name], measure, name)
        contrasts = {(c["a"], c["b"]): c for c in document["contrasts"] if c["measure"] == measure}
        assert sorted(contrasts) == sorted((c["a"], c["b"]) for c in fit["contrasts"])
        for contrast in fit["contrasts"]:
            ours_c = contrasts[(contrast["a"], contrast["b"])]
            for name in ("estimate", "se", "z", "p", "p_holm"):
                compare("contrasts", ours_c[name], contrast[name], measure, contrast["a"], name)

    # metafor: the random-effects meta-analysis of every contrast, REML and DL.
    r_meta = rscript.run("meta.R", tmp_path, *options)
    for method, doc in documents.items():
        expected = {(f["measure"], f["a"], f["b"]): f for f in r_meta if f["method"] == method}
        meta = {(m["measure"], m["a"], m["b"]): m for m in doc["meta"]}
        # 4 + 3 + 3 + 3 contrasts per factor (10), 6 per metric (no HH)
        assert sorted(meta) == sorted(expected) and len(meta) == 2 * 10 + 2 * 6
        for key, fit in expected.items():
            ours = meta[key]
            assert ours["studies"] == fit["studies"] == (2 if "HH" in key else 3), key
            for name in META_FIELDS:
                compare(f"meta {method}", ours[name], fit[name], *key, name)

    # The labs were made to differ: the comparison sees it (else the check above is vacuous).
    assert models["warmth_norm"]["var_study"] > 1e-3
    reml = {(m["measure"], m["a"], m["b"]): m for m in document["meta"]}
    assert reml[("warmth_norm", "SNL", "TDP")]["tau2"] > 1e-3
    assert reml[("R_extra_r", "SNL", "TDP")]["i2"] > 10
    print("max |hcbench - R|:", {k: f"{v:.2e}" for k, v in diffs.items()})
