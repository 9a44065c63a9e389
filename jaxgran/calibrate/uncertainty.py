"""Uncertainty and identifiability at the optimum (see :mod:`jaxgran.calibrate`).

With ``J = de/dtheta`` the Jacobian of the weighted data residuals (theta the logarithms of
the parameters, or the parameters themselves on a linear scale):

* ``Cov[theta] = (J^T J / s2 + P)^-1`` (Gauss-Newton; ``P`` the prior's and smoothness's
  curvature), ``s2 = 1`` when every datum has a std, else ``RSS / dof``;
  ``Cov[p] = g Cov[theta] g`` with ``g = dp/dtheta``; standard errors, relative standard
  errors and correlations;
* the Fisher condition number, the error amplification and the flags of poorly determined
  parameters.
"""

from __future__ import annotations

import math

import numpy as np

from .parameters import ParameterSpec
from .problem import Problem

__all__ = [
    "AMPLIFICATION_THRESHOLD",
    "COND_THRESHOLD",
    "DIVERGENCE_DECADES",
    "LOADING",
    "thresholds_report",
    "RSE_THRESHOLD",
    "diverged",
    "scaled_pinv",
    "uncertainty",
]

RSE_THRESHOLD = 0.1
"""A constant whose relative standard error exceeds this is flagged poorly determined."""
AMPLIFICATION_THRESHOLD = 10.0
"""A constant whose error amplification exceeds this is flagged poorly determined."""
COND_THRESHOLD = 1e3
"""Above this Fisher condition number (log parameters; information along the best- over the
worst-determined direction, about the squared ratio of their sensitivities), the constants
on which the smallest eigenvector loads are flagged."""
LOADING = 0.5
"""The squared eigenvector component that counts as "loads on"."""


def thresholds_report(thresholds) -> dict:
    """The flags' thresholds as a calibration result reports them (a :class:`.config.Thresholds`
    and the eigenvector loading)."""
    return {
        "relative_standard_error": thresholds.relative_standard_error,
        "error_amplification": thresholds.error_amplification,
        "fisher_condition_number": thresholds.condition_number,
        "eigenvector_loading": LOADING,
    }


DIVERGENCE_DECADES = 10.0
"""An estimate that ends more than this many decades from its starting value has run off
(the data do not bound it): it is reported in ``CalibrationResult.diverged``, flagged as
poorly determined, and the result is not ``converged``."""


def scaled_pinv(F: np.ndarray, rtol: float = 1e-10) -> tuple[np.ndarray, np.ndarray]:
    """Pseudo-inverse of a symmetric PSD matrix after Jacobi scaling (robust to parameters
    of very different information), and the mask of parameters in its null space (no
    information on them: infinite variance)."""
    F = 0.5 * (F + F.T)
    p = F.shape[0]
    dg = np.diag(F).copy()
    # no information at all: a diagonal entry below 1e10 tiny of the largest (exactly zero
    # but for round-off), relative to the largest; any units of the residuals work
    top = float(dg.max(initial=0.0))
    info = dg > np.finfo(float).tiny * 1e10 * top if top > 0 else np.zeros(p, bool)
    inv = np.zeros_like(F)
    infinite = ~info
    if info.any():
        sc = 1.0 / np.sqrt(dg[info])
        Fs = F[np.ix_(info, info)] * sc[:, None] * sc[None, :]
        w, V = np.linalg.eigh(Fs)
        null = w <= rtol * max(float(w.max()), 1e-300)
        winv = np.where(null, 0.0, 1.0 / np.where(null, 1.0, w))
        sub = (V * winv) @ V.T * sc[:, None] * sc[None, :]
        inv[np.ix_(info, info)] = sub
        if null.any():
            loads_null = (np.abs(V[:, null]) > 1e-6).any(axis=1)  # of unit eigenvectors
            idx = np.flatnonzero(info)
            infinite[idx[loads_null]] = True
    assert inv.shape == (p, p)
    return inv, infinite


def _flags(names, infinite, amp, rse, cond, vmin, thr) -> dict[str, str]:
    """``{name: why}`` of the parameters the data determine poorly."""
    rse_thr, amp_thr, cond_thr = thr
    reasons: dict[str, str] = {}
    for i, n in enumerate(names):
        why = []
        if infinite[i]:
            why.append("the data carry no information on it (singular Fisher matrix)")
        elif not np.isfinite(amp[i]):
            why.append("the data alone do not determine it (only the prior or smoothness does)")
        else:
            if rse[i] > rse_thr:
                why.append(f"relative standard error {rse[i]:.3g} > {rse_thr:g}")
            if amp[i] > amp_thr:
                why.append(
                    f"error amplification {amp[i]:.3g} > {amp_thr:g} (a 1% data error can "
                    f"give ~{amp[i]:.3g}% error)"
                )
            if cond > cond_thr and vmin[i] ** 2 > LOADING:
                why.append(
                    f"Fisher condition number {cond:.3g} > {cond_thr:g} and the smallest "
                    f"eigenvector loads on it ({vmin[i] ** 2:.2f})"
                )
        if why:
            reasons[n] = "; ".join(why)
    return reasons


def _residual_variance(problem: Problem, Fd, Fp, chi2: float, n_data: int) -> tuple:
    """``(s2, dof)``: dof = n - tr((Fd + Fp)^+ Fd) - (rigid modes projected out)."""
    tiny = np.finfo(float).tiny
    wa, Va = np.linalg.eigh(0.5 * (Fd + Fp + (Fd + Fp).T))
    keep = wa > 1e-12 * max(float(wa.max()), tiny)
    p_eff = float(np.trace(((Va[:, keep] / wa[keep]) @ Va[:, keep].T) @ Fd))
    dof = n_data - p_eff - problem.rigid_removed
    if problem.absolute:
        return 1.0, dof
    # residuals are divided by sigma (dimensionless): the floor is 1e-40 of the noise
    return (max(chi2 / dof, 1e-40) if dof > 0.5 else float("nan")), dof


def uncertainty(
    problem: Problem, spec: ParameterSpec, r_all, J_all, theta, n_data: int, thresholds
) -> dict:
    """The uncertainty fields of :class:`~jaxgran.calibrate.CalibrationResult`;
    ``thresholds`` = (relative standard error, error amplification, condition number)."""
    J, r = J_all[:n_data], r_all[:n_data]
    Jp = J_all[n_data:]
    tiny = np.finfo(float).tiny
    Fd, Fp = J.T @ J, Jp.T @ Jp
    chi2 = float(r @ r)
    s2, dof = _residual_variance(problem, Fd, Fp, chi2, n_data)
    F = Fd / s2 + Fp
    w, V = np.linalg.eigh(0.5 * (F + F.T))
    cond = float(w[-1] / w[0]) if w[0] > 0 else float("inf")
    log_cov, infinite = scaled_pinv(F)
    vals = np.concatenate([np.atleast_1d(v) for v in spec.natural(theta).values()])
    g = spec.derivative(theta)  # dp / dtheta
    cov = log_cov * g[:, None] * g[None, :]
    se = np.sqrt(np.maximum(np.diag(cov), 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.abs(g) / np.abs(vals)  # 1 for a logarithm (delta method: SE(p)/p = SE(log p))
    rse = np.sqrt(np.maximum(np.diag(log_cov), 0.0)) * rel
    se = np.where(infinite, np.inf, se)
    rse = np.where(infinite, np.inf, rse)
    sd = np.sqrt(np.maximum(np.diag(log_cov), tiny))
    corr = log_cov / sd[:, None] / sd[None, :]
    # error amplification: predictions relative to each case's data RMS, no noise needed
    Jr = J * (problem.sigma / problem.scale_vec)[:, None]
    Fr_inv, nullr = scaled_pinv(Jr.T @ Jr)
    amp = np.where(nullr, np.inf, np.sqrt(n_data * np.maximum(np.diag(Fr_inv), 0.0)) * rel)
    amp = np.where(np.isnan(amp), np.inf, amp)
    names = spec.flat_names()
    reasons = _flags(names, infinite, amp, rse, cond, V[:, 0], thresholds)
    return {
        "parameter_names": tuple(names),
        "values": vals,
        "standard_errors": se,
        "relative_standard_errors": rse,
        "covariance": cov,
        "log_covariance": log_cov,
        "correlation": corr,
        "fisher": F,
        "fisher_condition_number": cond,
        "fisher_eigenvalues": w,
        "smallest_eigenvector": V[:, 0],
        "error_amplification": amp,
        "poorly_determined": tuple(reasons),
        "reasons": reasons,
        "residual_variance": float(s2),
        "chi2": chi2,
        "dof": float(dof),
        "residuals": r,
        "predictions": np.asarray(problem.y) - r * problem.sigma,
    }


def diverged(spec: ParameterSpec, theta0: np.ndarray, theta: np.ndarray) -> dict:
    """``{flat name: why}`` for estimates that are not finite or ran off from the start
    (more than :data:`DIVERGENCE_DECADES` decades, for a parameter fitted as a logarithm)."""
    out = {}
    logs = spec.log_mask()
    for name, t0, t, lg in zip(spec.flat_names(), theta0, theta, logs, strict=True):
        if not np.isfinite(t):
            out[name] = "the estimate is not finite: the calibration diverged"
            continue
        decades = abs(t - t0) / math.log(10.0)
        if lg and decades > DIVERGENCE_DECADES:
            out[name] = (
                f"diverged: ran to {math.exp(t):.3g}, {decades:.0f} decades from its start "
                f"{math.exp(t0):.3g}; these data do not determine it"
            )
    return out
