"""Methods compared across studies: a mixed model with participants nested in studies (issue 18).

:func:`pooled_mixed_model_table` fits, for every measure of the cells pooled from several
studies, :math:`y = X\\beta + u_{study} + u_{participant(study)} + e` with the condition as the
fixed effect, and reports the likelihood-ratio test of the condition, the estimated marginal
means with 95% CIs and the Holm-adjusted pairwise contrasts, in the three frames of
:class:`analysis.mixed.MixedModels`. The model is ``lme4::lmer(y ~ condition +
(1 | study/participant))``; :func:`nested_mixed_model_fit` computes it directly from sums per
participant and per study (two Woodbury steps), so a pooled benchmark of thousands of
participants fits in milliseconds. ``tests/r`` checks it against lme4 to 1e-6.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd
import scipy.optimize
import scipy.stats

from analysis._checks import require_columns
from analysis.mixed import MixedModels, holm

__all__ = ["NestedFit", "nested_mixed_model_fit", "pooled_mixed_model_table"]

_Z95 = float(scipy.stats.norm.ppf(0.975))
#: Starting points of theta (sd of the random effect / sd of the residual), per component.
_START = (0.0, 0.1, 0.3, 1.0, 3.0)
#: Where a start of 0 in a component begins instead (see :func:`_fit`).
_START_FLOOR = 0.01
#: Upper bound of theta: a study or participant 1,000 times more variable than the residual
#: is reported as not converged.
_THETA_MAX = 1e3


@dataclass(frozen=True)
class NestedFit:
    """A fitted model with a study intercept and a participant-within-study intercept.

    Attributes
    ----------
    params, cov_params : numpy.ndarray
        Fixed effects and their covariance (lme4's ``fixef`` and ``vcov``).
    llf : float
        (RE)ML log-likelihood with every constant, as lme4's ``logLik``.
    var_study, var_participant, var_residual : float
        The variance components.
    reml, converged : bool
    """

    params: np.ndarray
    cov_params: np.ndarray
    llf: float
    var_study: float
    var_participant: float
    var_residual: float
    reml: bool
    converged: bool


@dataclass(frozen=True)
class _Sums:
    """The data's sums that the criterion needs, grouped so that one evaluation is O(studies).

    Participants of the same size share ``c = 1 / (1 + a n)``, so the participant-level sums
    are kept per size (``k``) and the study-level ones per study and size (``s, k``): an
    evaluation then costs a few products of arrays of studies x sizes (one size in a balanced
    design), whatever the number of participants.
    """

    n: int
    xtx: np.ndarray
    xty: np.ndarray
    yty: float
    sizes: np.ndarray  # (k,) the distinct participant sizes
    count: np.ndarray  # (k,) participants of each size
    sxx: np.ndarray  # (k, p, p) sum over participants of that size of (X_j'1)(X_j'1)'
    sxy: np.ndarray  # (k, p) ... of (X_j'1)(1'y_j)
    syy: np.ndarray  # (k,) ... of (1'y_j)^2
    study_n: np.ndarray  # (s, k) observations of the study's participants of that size
    study_x: np.ndarray  # (s, k, p) ... their X'1
    study_y: np.ndarray  # (s, k) ... their 1'y
    study_count: np.ndarray  # (s, k) participants of the study of that size

    @classmethod
    def of(
        cls, y: np.ndarray, exog: np.ndarray, study: np.ndarray, participant: np.ndarray
    ) -> _Sums:
        n_participants = int(participant.max()) + 1
        n_studies = int(study.max()) + 1
        p = exog.shape[1]
        sx = np.zeros((n_participants, p))
        np.add.at(sx, participant, exog)
        sy = np.bincount(participant, weights=y, minlength=n_participants)
        size = np.bincount(participant, minlength=n_participants)
        study_of = np.zeros(n_participants, dtype=int)
        study_of[participant] = study
        sizes, size_of = np.unique(size, return_inverse=True)
        k = len(sizes)
        sxx = np.zeros((k, p, p))
        np.add.at(sxx, size_of, sx[:, :, None] * sx[:, None, :])
        cell = study_of * k + size_of  # the participant's (study, size)
        study_x = np.zeros((n_studies * k, p))
        np.add.at(study_x, cell, sx)
        return cls(
            n=len(y),
            xtx=exog.T @ exog,
            xty=exog.T @ y,
            yty=float(y @ y),
            sizes=sizes.astype(float),
            count=np.bincount(size_of, minlength=k).astype(float),
            sxx=sxx,
            sxy=np.stack(
                [np.bincount(size_of, weights=sx[:, i] * sy, minlength=k) for i in range(p)], axis=1
            ),
            syy=np.bincount(size_of, weights=sy**2, minlength=k),
            study_n=np.bincount(cell, weights=size, minlength=n_studies * k).reshape(n_studies, k),
            study_x=study_x.reshape(n_studies, k, p),
            study_y=np.bincount(cell, weights=sy, minlength=n_studies * k).reshape(n_studies, k),
            study_count=np.bincount(cell, minlength=n_studies * k)
            .reshape(n_studies, k)
            .astype(float),
        )

    def columns(self, keep: list[int]) -> _Sums:
        return dataclasses.replace(
            self,
            xtx=self.xtx[np.ix_(keep, keep)],
            xty=self.xty[keep],
            sxx=self.sxx[:, keep][:, :, keep],
            sxy=self.sxy[:, keep],
            study_x=self.study_x[:, :, keep],
        )

    def solve(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, float]:
        """X'V^-1X, X'V^-1y, y'V^-1y - b'beta and log|V| (V over sigma^2) at theta.

        Within a participant, (I + a 11')^-1 = I - a c 11' with c = 1/(1 + a n); within a study,
        (A + b 11')^-1 = A^-1 - b A^-1 1 1'A^-1 / (1 + b 1'A^-1 1), and A^-1 1 = c 1 per
        participant, so every term is a sum over participants and studies.
        """
        a, b = float(theta[0]) ** 2, float(theta[1]) ** 2
        c = 1.0 / (1.0 + a * self.sizes)
        ac = a * c
        m = self.xtx - np.tensordot(ac, self.sxx, axes=1)
        v = self.xty - ac @ self.sxy
        yy = self.yty - float(ac @ self.syy)
        per_study_m = self.study_n @ c
        p_s = np.tensordot(self.study_x, c, axes=([1], [0]))
        q_s = self.study_y @ c
        f = b / (1.0 + b * per_study_m)
        m = m - (p_s.T * f) @ p_s
        v = v - (f * q_s) @ p_s
        yy = yy - float(f @ q_s**2)
        beta = np.linalg.solve(m, v)
        resid = yy - float(v @ beta)
        logdet = float(self.count @ np.log1p(a * self.sizes) + np.sum(np.log1p(b * per_study_m)))
        return m, beta, resid, logdet

    def criterion(self, theta: np.ndarray, reml: bool) -> tuple[float, np.ndarray]:
        """The profiled (RE)ML criterion (minus the log-likelihood) and its gradient in theta.

        With V = I + a Z1 Z1' + b Z2 Z2' (a, b = theta**2), e the GLS residual and r = e'V^-1 e,
        ``dr/da = -sum_j (1_j'V^-1 e)^2``, ``dlog|V|/da = tr(V^-1 Z1 Z1')`` and ``dlog|M|/da =
        -tr(M^-1 sum_j G_j G_j')`` with ``G_j = X'V^-1 1_j`` (participant j), alike in b over
        the studies. Per participant, ``1_j'V^-1 u = c_j (U_j - n_j f_s Q_s)`` (``U_j = 1_j'u``,
        ``Q_s = sum_j c_j U_j``) and per study ``1_s'V^-1 u = Q_s / (1 + b m_s)``, so that the
        gradient, as the criterion, is a sum over the (study, size) groups: an exact gradient
        for a quasi-Newton descent without the noise of finite differences.
        """
        a, b = float(theta[0]) ** 2, float(theta[1]) ** 2
        n_k = self.sizes
        c = 1.0 / (1.0 + a * n_k)
        ac = a * c
        m = self.xtx - np.tensordot(ac, self.sxx, axes=1)
        v = self.xty - ac @ self.sxy
        yy = self.yty - float(ac @ self.syy)
        m_s = self.study_n @ c
        p_s = np.tensordot(self.study_x, c, axes=([1], [0]))
        q_s = self.study_y @ c
        g = 1.0 / (1.0 + b * m_s)
        f = b * g
        m = m - (p_s.T * f) @ p_s
        v = v - (f * q_s) @ p_s
        yy = yy - float(f @ q_s**2)
        try:
            m_inv = np.linalg.inv(m)
        except np.linalg.LinAlgError:
            return math.inf, np.zeros(2)
        beta = m_inv @ v
        resid = yy - float(v @ beta)
        if not resid > 0:
            return math.inf, np.zeros(2)
        dof = self.n - len(v) if reml else self.n
        logdet = float(self.count @ np.log1p(a * n_k) + np.sum(np.log1p(b * m_s)))
        value = dof * (1.0 + math.log(2.0 * math.pi * resid / dof)) + logdet
        # Residual sums: per size over all studies (U_j^2), per (study, size) and per study.
        uu_k = self.syy - 2.0 * (self.sxy @ beta) + np.einsum("kij,i,j->k", self.sxx, beta, beta)
        u_sk = self.study_y - self.study_x @ beta
        e_s = u_sk @ c  # Q_s of the residual
        c2 = c * c
        w_sk = self.study_count * (c2 * n_k * n_k)  # sum over the group of c_j^2 n_j^2
        r_a = -(
            float(c2 @ uu_k)
            - 2.0 * float((f * e_s) @ (u_sk @ (c2 * n_k)))
            + float((f * f * e_s * e_s) @ w_sk.sum(axis=1))
        )
        r_b = -float(np.sum((g * e_s) ** 2))
        tr_a = float(self.count @ (c * n_k)) - float(f @ w_sk.sum(axis=1))
        tr_b = float(np.sum(m_s * g))
        d_a = dof * r_a / resid + tr_a
        d_b = dof * r_b / resid + tr_b
        if reml:
            value += float(np.linalg.slogdet(m)[1])
            cross = np.tensordot(self.study_x, c2 * n_k, axes=([1], [0])) * f[:, None]  # (s, p)
            gg = (
                np.tensordot(c2, self.sxx, axes=1)
                - cross.T @ p_s
                - p_s.T @ cross
                + (p_s.T * (f * f * w_sk.sum(axis=1))) @ p_s
            )
            d_a -= float(np.sum(m_inv * gg))
            gp = p_s * g[:, None]
            d_b -= float(np.sum((gp @ m_inv) * gp))
        grad = np.array([theta[0] * d_a, theta[1] * d_b], dtype=float)  # 0.5 * 2 theta * d/da
        return 0.5 * value, grad


def _negative_llf(s: _Sums, theta: np.ndarray, reml: bool) -> float:
    dof = s.n - len(s.xty) if reml else s.n
    m, _, resid, logdet = s.solve(theta)
    if not resid > 0:
        return math.inf
    value = dof * (1.0 + math.log(2.0 * math.pi * resid / dof)) + logdet
    if reml:
        value += float(np.linalg.slogdet(m)[1])
    return 0.5 * value


def _fit(s: _Sums, *, reml: bool, start: np.ndarray | None = None) -> NestedFit:
    starts = [np.array(t) for t in itertools.product(_START, _START)]
    if start is not None:
        # A warm start (the REML optimum for the ML fit, the full model's for the null): the
        # grid still decides, so a warm start far off costs nothing.
        starts.append(np.asarray(start, dtype=float))
    best = min(starts, key=lambda t: _negative_llf(s, t, reml))
    # The gradient in theta is 2 theta times that in theta**2, so 0 in a component is a
    # stationary point the descent would never leave: start just inside.
    best = np.maximum(best, _START_FLOOR)
    # The exact gradient takes the descent to the criterion's rounding in a few dozen
    # evaluations (with finite differences, L-BFGS-B then needed a long Nelder-Mead polish).
    # TNC rather than L-BFGS-B: SciPy's L-BFGS-B spends milliseconds per iteration in BLAS
    # calls on its small matrices (threads waking up on a busy machine), ten times the
    # criterion's own cost here.
    found = scipy.optimize.minimize(
        s.criterion,
        best,
        args=(reml,),
        jac=True,
        method="TNC",
        bounds=[(0.0, _THETA_MAX)] * 2,
        options={"ftol": 0.0, "xtol": 1e-12, "gtol": 1e-10, "maxfun": 2000},
    )
    theta = np.clip(found.x, 0.0, _THETA_MAX)
    # A component whose optimum is the boundary: the descent may stop a hair inside it.
    for i in range(2):
        at_zero = theta.copy()
        at_zero[i] = 0.0
        if s.criterion(at_zero, reml)[0] <= s.criterion(theta, reml)[0]:
            theta = at_zero
    value, grad = s.criterion(theta, reml)
    # The descent may stop on a step that cannot improve at the rounding of the criterion:
    # that is the optimum when the gradient is nil to that rounding.
    stationary = bool(found.success) or float(np.max(np.abs(grad))) <= 1e-6 * max(1.0, abs(value))
    m, beta, resid, _ = s.solve(theta)
    dof = s.n - len(s.xty) if reml else s.n
    sigma2 = resid / dof
    return NestedFit(
        params=beta,
        cov_params=sigma2 * np.linalg.inv(m),
        llf=-value,
        var_study=float(theta[1]) ** 2 * sigma2,
        var_participant=float(theta[0]) ** 2 * sigma2,
        var_residual=sigma2,
        reml=reml,
        converged=stationary and bool(np.all(theta < _THETA_MAX * 0.999)),
    )


def _theta(fit: NestedFit) -> np.ndarray:
    """The fit's theta (sd of the participant, of the study, over the residual's)."""
    return np.sqrt(np.array([fit.var_participant, fit.var_study]) / fit.var_residual)


def nested_mixed_model_fit(
    y: np.ndarray,
    exog: np.ndarray,
    study: np.ndarray,
    participant: np.ndarray,
    *,
    reml: bool = True,
) -> NestedFit:
    """Fit :math:`y = X\\beta + u_{s} + u_{j(s)} + e`: a study and a participant intercept.

    Parameters
    ----------
    y : numpy.ndarray
        Response, shape ``(n,)``, no NaN.
    exog : numpy.ndarray
        Fixed-effects design, shape ``(n, p)``, full column rank.
    study : numpy.ndarray
        Integer study codes ``0..S-1``.
    participant : numpy.ndarray
        Integer participant codes ``0..J-1``, unique across studies (each participant belongs
        to one study).
    reml : bool
        Maximise the REML criterion (default) or the likelihood.

    Returns
    -------
    NestedFit

    Notes
    -----
    The profiled (RE)ML criterion in :math:`\\theta = (\\sigma_{participant}, \\sigma_{study}) /
    \\sigma` is minimised within :math:`[0, 10^3]^2` from the best of a 5 x 5 grid of starts
    by a truncated-Newton descent (SciPy's TNC) on its exact gradient (:meth:`_Sums.criterion`);
    a component is set to 0 where that is no worse (lme4's singular fit).
    """
    y = np.asarray(y, dtype=float)
    exog = np.asarray(exog, dtype=float)
    study = np.asarray(study)
    participant = np.asarray(participant)
    return _fit(_Sums.of(y, exog, study, participant), reml=reml)


def pooled_mixed_model_table(
    data: pd.DataFrame,
    dvs: Sequence[str] | str,
    *,
    within: str = "condition",
    subject: str = "participant",
    study: str = "study",
    conditions: Sequence[str] | None = None,
) -> MixedModels:
    """Pooled mixed model of each measure over studies: condition fixed, study and participant.

    Parameters
    ----------
    data : pandas.DataFrame
        Long frame, one row per observation (a cell of the ``cells`` export of each study),
        with the study's name in ``study``. Participant labels may repeat across studies: they
        are nested (``P01`` of lab A is not ``P01`` of lab B).
    dvs : sequence of str
        Numeric measure columns, one model each.
    conditions : sequence of str, optional
        The condition levels (the first is the reference of the fixed effects); by default
        sorted.

    Returns
    -------
    analysis.mixed.MixedModels
        ``models`` (measure, n_obs, n_participants, n_studies, lme4 formula, likelihood-ratio
        test of the condition from ML fits, variance components from the REML fit, converged),
        ``emmeans`` (per condition: REML estimate, se, asymptotic 95% CI, as emmeans with
        ``lmer.df = "asymptotic"``) and ``contrasts`` (every pair a - b: estimate, se, z, p,
        Holm within the measure).
    """
    dvs = [dvs] if isinstance(dvs, str) else list(dvs)
    require_columns(data, [within, subject, study, *dvs], name="data")
    levels = list(conditions) if conditions is not None else sorted(data[within].dropna().unique())
    models, emms, contrasts = [], [], []
    for dv in dvs:
        rows = data.dropna(subset=[dv, within, subject, study])
        rows = rows[rows[within].isin(levels)]
        present = [c for c in levels if (rows[within] == c).any()]
        if len(present) < 2 or rows[study].nunique() < 2:
            continue
        study_codes, _ = pd.factorize(rows[study], sort=True)
        participant_codes, _ = pd.factorize(
            pd.MultiIndex.from_arrays([rows[study], rows[subject]]), sort=True
        )
        condition_codes = pd.Categorical(rows[within], categories=present).codes
        exog = np.column_stack(
            [np.ones(len(rows))]
            + [(condition_codes == i).astype(float) for i in range(1, len(present))]
        )
        y = rows[dv].to_numpy(dtype=float)
        sums = _Sums.of(y, exog, study_codes, participant_codes)
        fit = _fit(sums, reml=True)
        full_ml = _fit(sums, reml=False, start=_theta(fit))
        null_ml = _fit(sums.columns([0]), reml=False, start=_theta(full_ml))
        chi2 = max(0.0, 2.0 * (full_ml.llf - null_ml.llf))
        df = len(present) - 1
        models.append(
            {
                "measure": dv,
                "n_obs": len(rows),
                "n_participants": int(participant_codes.max()) + 1,
                "n_studies": int(study_codes.max()) + 1,
                "lme4_formula": f"{dv} ~ {within} + (1 | {study}/{subject})",
                "lrt_chi2": chi2,
                "lrt_df": df,
                "lrt_p": float(scipy.stats.chi2.sf(chi2, df)),
                "loglik_ml_full": full_ml.llf,
                "loglik_ml_null": null_ml.llf,
                "loglik_reml": fit.llf,
                "var_study": fit.var_study,
                "var_participant": fit.var_participant,
                "var_residual": fit.var_residual,
                "converged": fit.converged and full_ml.converged and null_ml.converged,
            }
        )
        weights = np.zeros((len(present), len(present)))
        weights[:, 0] = 1.0
        weights[np.arange(1, len(present)), np.arange(1, len(present))] = 1.0
        means = weights @ fit.params
        ses = np.sqrt(np.einsum("ij,jk,ik->i", weights, fit.cov_params, weights))
        for level, mean, se in zip(present, means, ses, strict=True):
            emms.append(
                {
                    "measure": dv,
                    "condition": level,
                    "estimate": float(mean),
                    "se": float(se),
                    "ci_low": float(mean - _Z95 * se),
                    "ci_high": float(mean + _Z95 * se),
                }
            )
        pairs = list(itertools.combinations(range(len(present)), 2))
        diffs = np.array([weights[i] - weights[j] for i, j in pairs])
        estimates = diffs @ fit.params
        ses = np.sqrt(np.einsum("ij,jk,ik->i", diffs, fit.cov_params, diffs))
        z = estimates / ses
        p = 2.0 * scipy.stats.norm.sf(np.abs(z))
        for (i, j), est, se, zi, pi, ph in zip(pairs, estimates, ses, z, p, holm(p), strict=True):
            contrasts.append(
                {
                    "measure": dv,
                    "a": present[i],
                    "b": present[j],
                    "estimate": float(est),
                    "se": float(se),
                    "z": float(zi),
                    "p": float(pi),
                    "p_holm": float(ph),
                }
            )
    return MixedModels(
        models=pd.DataFrame(models),
        emmeans=pd.DataFrame(emms),
        contrasts=pd.DataFrame(contrasts),
    )
