"""The result of a calibration: estimates, uncertainty, identifiability, history."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..law import ContactLaw

__all__ = ["RAN_AWAY", "CalibrationResult"]

RAN_AWAY = 1e3
"""A relative standard error above this (100000 %) marks an estimate as diverged."""


def _cell(x, width: int, spec: str) -> str:
    """``x`` in ``spec``, right-aligned in ``width``; a value too wide for it (huge, inf,
    nan) in a short scientific form instead, so that table columns never run together."""
    x = float(x)
    if not math.isfinite(x):
        text = "nan" if math.isnan(x) else ("inf" if x > 0 else "-inf")
    else:
        text = format(x, spec)
        if len(text) > width - 1:
            pct = spec.endswith("%")
            v = 100 * x if pct else x
            text = f"{v:.2e}" + ("%" if pct else "")
            if len(text) > width - 1:
                text = f"{v:.0e}" + ("%" if pct else "")
    return text.rjust(width)


@dataclasses.dataclass(frozen=True)
class CalibrationResult:
    """The estimates, their uncertainty, identifiability and the optimisation's history.

    Fields (p = number of scalar parameters: one a constant, M for a per-contact one):
        estimates: ``{name: value}`` (float, or (M,) array for a per-contact constant).
        law: the calibrated contact law (fixed parameters included): a
            :class:`~jaxgran.LinearContactLaw`, or the kind given as ``law=``.
        parameter_names: (p,) names of the flat parameters (``"kn"``, ``"kn[17]"``, ...).
        values: (p,) flat estimates. standard_errors, relative_standard_errors: (p,).
        covariance: (p, p) of the constants; log_covariance: (p, p) of the fitted
            parameters theta (their logarithms, or themselves for one on a linear scale).
        correlation: (p, p).
        fisher: (p, p) information matrix in theta; fisher_condition_number.
        fisher_eigenvalues: (p,) ascending; smallest_eigenvector: (p,).
        error_amplification: (p,) (see the module docstring).
        poorly_determined: names flagged; reasons: ``{name: why}``.
        residual_variance: s2 (1 when every datum has a std); chi2: sum of squared weighted
            data residuals; dof: data count less the effective number of parameters
            (``tr((F_data + F_prior)^+ F_data)``, the rank of J without prior or smoothness)
            less the projected rigid modes.
        thresholds: the identifiability thresholds used.
        residuals: (n,) weighted data residuals at the optimum; predictions: (n,).
        energy_fraction: per case ``{constant: share of the strain energy}``.
        loss_history: (steps,) objective ``1/2 sum e^2`` (+ prior) per step; phases:
            ``[(phase name, first step)]``.
        converged: the refinement met its tolerance and no estimate diverged; iterations
            (LM plus Newton); message.
        diverged: names of the estimates that ran off (not finite, or more than
            :data:`DIVERGENCE_DECADES` decades from their start): not determined by the data
            (also in ``poorly_determined`` and ``reasons``).
        cases: the case names; routes: the routes used.
        seconds: wall time.
    """

    estimates: dict
    law: ContactLaw
    parameter_names: tuple[str, ...]
    values: np.ndarray
    standard_errors: np.ndarray
    relative_standard_errors: np.ndarray
    covariance: np.ndarray
    log_covariance: np.ndarray
    correlation: np.ndarray
    fisher: np.ndarray
    fisher_condition_number: float
    fisher_eigenvalues: np.ndarray
    smallest_eigenvector: np.ndarray
    error_amplification: np.ndarray
    poorly_determined: tuple[str, ...]
    reasons: dict
    residual_variance: float
    chi2: float
    dof: float
    residuals: np.ndarray
    predictions: np.ndarray
    energy_fraction: list
    loss_history: np.ndarray
    phases: list
    converged: bool
    iterations: int
    message: str
    cases: tuple[str, ...]
    routes: tuple[str, ...]
    seconds: float
    thresholds: dict = dataclasses.field(default_factory=dict)
    diverged: tuple[str, ...] = ()

    def standard_error(self, name: str):
        """Standard error of a constant (float, or (M,) for a per-contact one)."""
        return self._by_name(self.standard_errors, name)

    def relative_standard_error(self, name: str):
        return self._by_name(self.relative_standard_errors, name)

    def _by_name(self, arr, name):
        if name in self.parameter_names:
            return float(arr[self.parameter_names.index(name)])
        sel = [i for i, n in enumerate(self.parameter_names) if n.startswith(name + "[")]
        if not sel:
            raise KeyError(name)
        return np.asarray(arr)[sel]

    def interval(self, name: str, k: float = 2.0):
        """``(low, high)`` = estimate -/+ k standard errors."""
        v = self.estimates[name]
        se = self.standard_error(name)
        return v - k * se, v + k * se

    def summary(self) -> str:
        """A text table of estimates, standard errors and flags."""
        lines = [
            f"calibration: routes {', '.join(self.routes)}; cases {', '.join(self.cases)}",
            f"{'constant':>12s}{'estimate':>14s}{'std error':>12s}{'rel. SE':>10s}"
            f"{'err. amp.':>11s}  flag",
        ]
        show = range(len(self.parameter_names))
        if len(self.parameter_names) > 24:
            show = list(range(12)) + list(
                range(len(self.parameter_names) - 6, len(self.parameter_names))
            )
        ran_away = []
        for i in show:
            n = self.parameter_names[i]
            flags = ["poorly determined"] if n in self.poorly_determined else []
            rse = float(self.relative_standard_errors[i])
            if not (np.isfinite(self.values[i]) and np.isfinite(rse)) or abs(rse) > RAN_AWAY:
                flags.append("diverged")
                ran_away.append(n)
            lines.append(
                f"{n:>12s}{_cell(self.values[i], 14, '.6g')}"
                f"{_cell(self.standard_errors[i], 12, '.3g')}"
                f"{_cell(rse, 10, '.2%')}"
                f"{_cell(self.error_amplification[i], 11, '.3g')}  {', '.join(flags)}"
            )
        lines.append(
            f"Fisher condition number {self.fisher_condition_number:.3g}; residual variance "
            f"{self.residual_variance:.3g} (dof {self.dof:.4g}); chi2 {self.chi2:.4g}"
        )
        for case, fr in zip(self.cases, self.energy_fraction, strict=True):
            share = ", ".join(
                f"{k} {v:.2%}" for k, v in fr.items() if abs(v) > 5e-5 or k != "fixed constants"
            )
            lines.append(f"energy share, {case}: {share}")
        items = list(self.reasons.items())
        for n, why in items[:10]:
            lines.append(f"  {n}: {why}")
        if len(items) > 10:
            lines.append(f"  ... and {len(items) - 10} more flagged")
        if ran_away:
            it = "it" if len(ran_away) == 1 else "them"
            lines.append(
                f"warning: {', '.join(ran_away)} diverged (relative standard error above "
                f"{RAN_AWAY:.0%} or not finite): the data do not determine {it}; fix {it} "
                "(--fixed), give a prior (--prior) or add measurements"
            )
        lines.append(
            f"{self.message} ({self.iterations} refinement iterations, {self.seconds:.2f} s)"
        )
        return "\n".join(lines)

    def to_dict(self) -> dict:
        """JSON-ready dictionary."""

        def f(x):
            a = np.asarray(x, dtype=float)
            return a.tolist() if a.ndim else float(a)

        return {
            "estimates": {k: f(v) for k, v in self.estimates.items()},
            "parameter_names": list(self.parameter_names),
            "values": f(self.values),
            "standard_errors": f(self.standard_errors),
            "relative_standard_errors": f(self.relative_standard_errors),
            "error_amplification": f(self.error_amplification),
            "correlation": f(self.correlation),
            "covariance": f(self.covariance),
            "fisher_condition_number": float(self.fisher_condition_number),
            "fisher_eigenvalues": f(self.fisher_eigenvalues),
            "smallest_eigenvector": f(self.smallest_eigenvector),
            "poorly_determined": list(self.poorly_determined),
            "reasons": dict(self.reasons),
            "thresholds": dict(self.thresholds),
            "residual_variance": float(self.residual_variance),
            "chi2": float(self.chi2),
            "dof": float(self.dof),
            "energy_fraction": dict(zip(self.cases, self.energy_fraction, strict=True)),
            "loss_history": f(self.loss_history),
            "phases": [list(p) for p in self.phases],
            "converged": bool(self.converged),
            "diverged": list(self.diverged),
            "iterations": int(self.iterations),
            "message": self.message,
            "cases": list(self.cases),
            "routes": list(self.routes),
            "seconds": float(self.seconds),
        }
