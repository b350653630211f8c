"""Dependence functions: RoSAS factor scores predicted from robot-centered metrics (issue 18).

The paper's future work: functions from the most relevant robot metrics to social
compatibility, so that navigation methods can be compared in simulation when no participants
are at hand. :func:`fit_dependence` fits, for one factor, at the block level (one row per
participant x condition: the factor score and the block's averaged metrics, the ``cells``
export):

* a **mixed model** ``factor ~ metrics + (1 | study/participant)`` on standardised metrics
  (:func:`analysis.pooled.nested_mixed_model_fit`; one study: ``(1 | participant)``), whose
  coefficients with Wald 95% CIs say which metrics matter: a metric matters where its CI
  excludes 0, and the metrics are ranked by the size of the standardised coefficient;
* a **ridge regression** (scikit-learn ``RidgeCV``, its penalty chosen by leave-one-out inside
  the training data) as a regularised second opinion;

and scores both out of sample by leave-one-participant-out and, with two studies or more,
leave-one-study-out cross-validation: R^2 (1 - SSE / SS around the training mean of each
fold, so a model no better than the mean scores <= 0), RMSE, and the calibration line (slope
and intercept of observed on predicted; 1 and 0 when calibrated) with binned points for a plot.

:class:`DependenceModel` is the artefact: coefficients, variance components, settings, skill,
the SHA-256 of the training data and the date; :meth:`DependenceModel.to_json` exports it, and
:meth:`DependenceModel.predict` gives predicted factor scores with 95% prediction intervals.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from typing import Any, Literal

import numpy as np
import pandas as pd
import scipy.stats

from analysis._checks import require_columns
from analysis.mixed import mixed_model_fit
from analysis.pooled import nested_mixed_model_fit

__all__ = ["DependenceModel", "fit_dependence", "ridge_pipeline", "training_data_hash"]

#: Version of the artefact's JSON layout.
ARTEFACT_VERSION = 1
_Z95 = float(scipy.stats.norm.ppf(0.975))
#: Ridge penalties RidgeCV chooses from (on standardised metrics).
_RIDGE_ALPHAS = tuple(float(a) for a in np.logspace(-3, 3, 25))
#: Calibration plot: predictions binned into this many quantile bins.
_CALIBRATION_BINS = 10

Interval = Literal["mean", "new participant"]
CrossValidation = Literal["leave_one_participant_out", "leave_one_study_out"]
#: The cross-validation schemes, in the order the skill lists them.
CROSS_VALIDATION: tuple[CrossValidation, ...] = (
    "leave_one_participant_out",
    "leave_one_study_out",
)


def training_data_hash(frame: pd.DataFrame, columns: Sequence[str]) -> str:
    """SHA-256 of the training rows (the given columns, sorted rows, CSV with 17 digits)."""
    data = frame[list(columns)].sort_values(list(columns)).reset_index(drop=True)
    text = data.to_csv(index=False, float_format="%.17g", lineterminator="\n")
    return hashlib.sha256(text.encode()).hexdigest()


@dataclass(frozen=True)
class _MixedPart:
    intercept: float
    coefficients: dict[str, float]  # per metric, per 1 sd of the metric
    cov_params: list[list[float]]
    var_study: float
    var_participant: float
    var_residual: float


def _fit_mixed(
    x: np.ndarray, y: np.ndarray, study: np.ndarray, participant: np.ndarray
) -> tuple[np.ndarray, np.ndarray, float, float, float]:
    exog = np.column_stack([np.ones(len(y)), x])
    if study.max() >= 1:
        fit = nested_mixed_model_fit(y, exog, study, participant)
        return fit.params, fit.cov_params, fit.var_study, fit.var_participant, fit.var_residual
    one = mixed_model_fit(y, exog, participant)
    return one.params, one.cov_params, 0.0, one.var_participant, one.var_residual


def ridge_pipeline() -> Any:
    """scikit-learn's ``StandardScaler`` then ``RidgeCV`` over :data:`_RIDGE_ALPHAS`."""
    from sklearn.linear_model import RidgeCV  # scikit-learn only where a model is fitted
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    return make_pipeline(StandardScaler(), RidgeCV(alphas=_RIDGE_ALPHAS))


def _skill(y: np.ndarray, predicted: np.ndarray, baseline: np.ndarray) -> dict[str, Any]:
    """R^2 against the fold's training mean, RMSE and the calibration line and bins."""
    sse = float(np.sum((y - predicted) ** 2))
    sst = float(np.sum((y - baseline) ** 2))
    slope, intercept = np.polyfit(predicted, y, 1) if np.ptp(predicted) > 0 else (math.nan,) * 2
    order = np.argsort(predicted, kind="stable")
    bins = [
        {
            "predicted": float(np.mean(predicted[part])),
            "observed": float(np.mean(y[part])),
            "n": len(part),
        }
        for part in np.array_split(order, min(_CALIBRATION_BINS, len(y)))
        if len(part)
    ]
    return {
        "r2": 1.0 - sse / sst if sst > 0 else math.nan,
        "rmse": math.sqrt(sse / len(y)),
        "calibration_slope": float(slope),
        "calibration_intercept": float(intercept),
        "calibration_bins": bins,
        "n": len(y),
    }


@dataclass(frozen=True)
class DependenceModel:
    """A fitted dependence function of one factor on robot metrics (a versioned artefact).

    Attributes
    ----------
    factor : str
        The RoSAS factor predicted.
    metrics : list of str
        The robot metrics used, in order.
    metric_means, metric_sds : dict
        Standardisation of each metric in the training data (coefficients are per 1 sd).
    mixed : dict
        Mixed model: intercept, coefficients per sd, their covariance, variance components.
    coefficients : pandas.DataFrame
        Per metric: ``metric``, ``estimate`` (per sd), ``se``, ``ci_low``, ``ci_high``, ``p``,
        ``per_unit`` (per unit of the metric), ``ridge`` (ridge coefficient per population sd),
        ``matters`` (the mixed model's CI excludes 0), ``rank`` (1 = largest |estimate|).
    skill : dict
        Per model (``mixed``, ``ridge``) and scheme (``leave_one_participant_out``,
        ``leave_one_study_out`` when there are >= 2 studies): R^2, RMSE, calibration.
    training : dict
        Rows, participants, studies, the training data's SHA-256, the fit date.
    settings : dict
        Everything needed to refit: formula, ridge penalties, chosen penalty, CV schemes.
    """

    factor: str
    metrics: list[str]
    metric_means: dict[str, float]
    metric_sds: dict[str, float]
    mixed: dict[str, Any]
    coefficients: pd.DataFrame
    skill: dict[str, dict[str, Any]]
    training: dict[str, Any]
    settings: dict[str, Any] = field(default_factory=dict)

    @property
    def label(self) -> str:
        """How a prediction from this model is labelled wherever it is shown."""
        scheme = (
            "leave_one_study_out"
            if "leave_one_study_out" in self.skill["mixed"]
            else ("leave_one_participant_out")
        )
        r2 = self.skill["mixed"][scheme]["r2"]
        return (
            f"predicted from robot metrics (model {self.factor}:"
            f"{self.training['data_sha256'][:12]}, skill R^2 = {r2:.2f}, "
            f"{scheme.replace('_', '-')})"
        )

    def predict(self, metrics: pd.DataFrame, *, interval: Interval = "mean") -> pd.DataFrame:
        """Predicted factor scores with 95% prediction intervals, one row per row of ``metrics``.

        ``interval="mean"`` is the interval of a method's mean score in a new study (the fixed
        effects' uncertainty and the study variance); ``"new participant"`` adds the
        participant and residual variances (one person's rating of one block).
        """
        require_columns(metrics, self.metrics, name="metrics")
        z = np.column_stack(
            [
                (metrics[m].to_numpy(float) - self.metric_means[m]) / self.metric_sds[m]
                for m in self.metrics
            ]
        )
        exog = np.column_stack([np.ones(len(z)), z])
        beta = np.array(
            [self.mixed["intercept"], *(self.mixed["coefficients"][m] for m in self.metrics)]
        )
        cov = np.array(self.mixed["cov_params"])
        estimate = exog @ beta
        var = np.einsum("ij,jk,ik->i", exog, cov, exog) + self.mixed["var_study"]
        if interval == "new participant":
            var = var + self.mixed["var_participant"] + self.mixed["var_residual"]
        elif interval != "mean":
            raise ValueError(f"interval must be 'mean' or 'new participant', got {interval!r}")
        half = _Z95 * np.sqrt(var)
        return pd.DataFrame(
            {
                "predicted": estimate,
                "pi_low": estimate - half,
                "pi_high": estimate + half,
                "interval": interval,
                "label": self.label,
            },
            index=metrics.index,
        )

    def to_json(self) -> str:
        """The artefact as JSON (the coefficients table as records)."""
        document = asdict(self) | {"coefficients": self.coefficients.to_dict(orient="records")}
        document["artefact_version"] = ARTEFACT_VERSION
        return json.dumps(document, indent=2, allow_nan=False, default=_jsonable)

    @classmethod
    def from_json(cls, text: str) -> DependenceModel:
        """The artefact back from :meth:`to_json` (its predictions are the original's)."""
        document = json.loads(text)
        version = document.pop("artefact_version", None)
        if version != ARTEFACT_VERSION:
            raise ValueError(
                f"artefact_version {version!r} is not {ARTEFACT_VERSION}; refit the model"
            )
        document["coefficients"] = pd.DataFrame.from_records(document["coefficients"])
        return cls(**document)


def _jsonable(value: object) -> object:
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"not JSON: {type(value).__name__}")


def _cross_validate(
    x: np.ndarray, y: np.ndarray, study: np.ndarray, participant: np.ndarray, groups: np.ndarray
) -> dict[str, dict[str, Any]]:
    mixed = np.empty(len(y))
    ridge = np.empty(len(y))
    baseline = np.empty(len(y))
    for held_out in np.unique(groups):
        test = groups == held_out
        train = ~test
        _, s_train = np.unique(study[train], return_inverse=True)
        _, p_train = np.unique(participant[train], return_inverse=True)
        # The mixed model's predictions do not depend on the metrics' scaling (no penalty);
        # the ridge pipeline standardises on the training rows of the fold only.
        params, *_ = _fit_mixed(x[train], y[train], s_train, p_train)
        mixed[test] = params[0] + x[test] @ params[1:]
        ridge[test] = ridge_pipeline().fit(x[train], y[train]).predict(x[test])
        baseline[test] = y[train].mean()
    return {
        "mixed": _skill(y, mixed, baseline),
        "ridge": _skill(y, ridge, baseline),
    }


def fit_dependence(
    cells: pd.DataFrame,
    factor: str,
    metrics: Sequence[str],
    *,
    participant: str = "participant",
    study: str = "study",
    fitted_at: datetime | None = None,
    cross_validation: Sequence[CrossValidation] = CROSS_VALIDATION,
) -> DependenceModel:
    """Fit the dependence function of ``factor`` on ``metrics`` at the block level.

    Parameters
    ----------
    cells : pandas.DataFrame
        One row per participant x condition (x study): the factor score and the block's
        averaged robot metrics. Rows missing the factor or a metric are left out. Without a
        ``study`` column the rows are one study.
    factor : str
        The factor column (e.g. ``warmth``).
    metrics : sequence of str
        Metric columns (e.g. ``analysis.rcm.METRICS``); a metric without spread is refused.
    fitted_at : datetime, optional
        The artefact's date (default now, UTC).
    cross_validation : sequence of str
        The schemes scored (default both; leave-one-study-out only with >= 2 studies).
        Leave-one-participant-out refits the mixed model once per participant, which costs
        most of the time; the demo scores leave-one-study-out only.

    Returns
    -------
    DependenceModel
    """
    metrics = list(metrics)
    data = cells.copy()
    if study not in data.columns:
        data[study] = "this study"
    require_columns(data, [factor, participant, study, *metrics], name="cells")
    data = data.dropna(subset=[factor, participant, study, *metrics])
    if data[participant].nunique() < 3:
        raise ValueError(
            f"a dependence function needs blocks of at least 3 participants; got "
            f"{data[participant].nunique()} with {factor} and every metric"
        )
    flat = [m for m in metrics if not data[m].std(ddof=1) > 0]
    if flat:
        raise ValueError(f"metrics without spread in the data cannot predict anything: {flat}")
    y = data[factor].to_numpy(float)
    x = data[metrics].to_numpy(float)
    study_codes, study_names = pd.factorize(data[study], sort=True)
    participant_codes, _ = pd.factorize(
        pd.MultiIndex.from_arrays([data[study], data[participant]]), sort=True
    )
    means, sds = x.mean(axis=0), x.std(axis=0, ddof=1)
    z = (x - means) / sds
    params, cov, var_study, var_participant, var_residual = _fit_mixed(
        z, y, study_codes, participant_codes
    )
    ridge = ridge_pipeline().fit(x, y)[-1]
    se = np.sqrt(np.diag(cov))[1:]
    estimate = params[1:]
    magnitude_rank = scipy.stats.rankdata(-np.abs(estimate), method="min").astype(int)
    coefficients = pd.DataFrame(
        {
            "metric": metrics,
            "estimate": estimate,
            "se": se,
            "ci_low": estimate - _Z95 * se,
            "ci_high": estimate + _Z95 * se,
            "p": 2.0 * scipy.stats.norm.sf(np.abs(estimate / se)),
            "per_unit": estimate / sds,
            "ridge": ridge.coef_,
            "matters": (estimate - _Z95 * se > 0) | (estimate + _Z95 * se < 0),
            "rank": magnitude_rank,
        }
    )
    skill = {"mixed": {}, "ridge": {}}
    unknown = sorted(set(cross_validation) - set(CROSS_VALIDATION))
    if unknown:
        raise ValueError(f"cross_validation must be among {list(CROSS_VALIDATION)}: {unknown}")
    schemes = {}
    if "leave_one_participant_out" in cross_validation:
        schemes["leave_one_participant_out"] = participant_codes
    if "leave_one_study_out" in cross_validation and len(study_names) >= 2:
        schemes["leave_one_study_out"] = study_codes
    if not schemes:
        raise ValueError(
            "no cross-validation scheme applies: leave-one-study-out needs >= 2 studies"
        )
    for scheme, groups in schemes.items():
        scores = _cross_validate(x, y, study_codes, participant_codes, groups)
        for model, score in scores.items():
            skill[model][scheme] = score
    fitted_at = fitted_at or datetime.now(UTC)
    hashed = [study, participant, factor, *metrics]
    return DependenceModel(
        factor=factor,
        metrics=metrics,
        metric_means=dict(zip(metrics, map(float, means), strict=True)),
        metric_sds=dict(zip(metrics, map(float, sds), strict=True)),
        mixed=asdict(
            _MixedPart(
                intercept=float(params[0]),
                coefficients=dict(zip(metrics, map(float, estimate), strict=True)),
                cov_params=cov.tolist(),
                var_study=float(var_study),
                var_participant=float(var_participant),
                var_residual=float(var_residual),
            )
        ),
        coefficients=coefficients,
        skill=skill,
        training={
            "rows": len(data),
            "participants": int(participant_codes.max()) + 1,
            "studies": [str(s) for s in study_names],
            "data_sha256": training_data_hash(data, hashed),
            "data_columns": hashed,
            "fitted_at": fitted_at.isoformat(timespec="seconds"),
        },
        settings={
            "unit": "block (participant x condition), metrics averaged over the block's trials",
            "lme4_formula": f"{factor} ~ {' + '.join(f'scale({m})' for m in metrics)} + "
            + (f"(1 | {study}/{participant})" if len(study_names) >= 2 else f"(1 | {participant})"),
            "ridge_alphas": list(_RIDGE_ALPHAS),
            "ridge_alpha_chosen": float(ridge.alpha_),
            "cross_validation": list(schemes),
            "ridge_standardised_within_fold": True,
        },
    )
