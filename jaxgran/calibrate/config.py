"""The options of :func:`~jaxgran.calibrate.calibrate`, grouped into configuration objects.

* :class:`Optimizer` — the optimisation phases (optax phase, LM refinement, restarts);
* :class:`Priors` — log-normal priors and the smoothness penalty of per-contact parameters;
* :class:`DiscreteOptions` — route (b)'s linear solver and held particles;
* :class:`Thresholds` — the identifiability flags;
* :class:`Progress` — what reports progress and how often.

Each is a frozen dataclass; its :meth:`check` raises :class:`~jaxgran.errors.OptionError`
naming the bad value. The keywords of earlier versions (``steps=``, ``prior=``,
``solver=``, ``rse_threshold=``, ...) are still accepted by ``calibrate`` and land in these
objects (:func:`from_keywords`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from typing import Any, Literal

import numpy as np

from ..errors import OptionError
from .uncertainty import AMPLIFICATION_THRESHOLD, COND_THRESHOLD, RSE_THRESHOLD

__all__ = [
    "DiscreteOptions",
    "Optimizer",
    "Priors",
    "Progress",
    "Thresholds",
    "from_keywords",
]


def finite_number(x, what: str, *, positive: bool = False) -> float:
    """A finite number (``>= 0``, or ``> 0`` with ``positive``) or OptionError."""
    if isinstance(x, str | bytes | bool):
        raise OptionError(f"{what} must be a number, got {x!r:.60}")
    try:
        v = float(x)
    except (TypeError, ValueError):
        raise OptionError(f"{what} must be a number, got {x!r:.60}") from None
    if not np.isfinite(v) or v < 0 or (positive and v == 0):
        need = "positive" if positive else "non-negative"
        raise OptionError(f"{what} must be a finite {need} number, got {x!r:.60}")
    return v


def finite_values(x, what: str, *, positive: bool | None) -> None:
    """OptionError unless ``x`` holds finite numbers (> 0 with ``positive=True``, >= 0 with
    ``False``, any sign with ``None``)."""
    try:
        a = np.asarray(x)
        if a.dtype.kind not in "iuf":
            raise TypeError
        a = a.astype(np.float64)
    except (TypeError, ValueError):
        raise OptionError(f"{what} must be numbers, got {x!r:.60}") from None
    bad = ~np.isfinite(a)
    if positive is not None:
        bad |= a <= 0 if positive else a < 0
    if bad.any():
        need = {True: " and positive", False: " and non-negative", None: ""}[positive]
        raise OptionError(f"{what} must be finite{need}; got {float(a[bad].ravel()[0])!r}")


def count(x, what: str) -> int:
    """A non-negative integer or OptionError."""
    if isinstance(x, bool) or not isinstance(x, int | np.integer) or x < 0:
        raise OptionError(f"{what} must be a non-negative integer, got {x!r:.60}")
    return int(x)


@dataclasses.dataclass(frozen=True)
class Optimizer:
    """The optimisation phases.

    Fields:
        method: ``"adam"`` (lr 0.05 on theta), ``"lbfgs"`` or any optax
            ``GradientTransformation``.
        steps: its iterations (0 to skip); it stops early when the objective has not fallen
            by 1% for ``patience`` steps (0: never): its job is to reach the basin.
        refine: finish with Levenberg-Marquardt (``max_iter``, relative step ``xtol``) and,
            if LM has not converged (large residuals), Newton's method on the exact Hessian.
        restarts, seed: extra starts from seeded random perturbations (a factor up to 10) of
            the initial values; the best optimum is kept."""

    method: Any = "adam"
    steps: int = 200
    patience: int = 20
    refine: bool = True
    max_iter: int = 60
    xtol: float = 1e-12
    restarts: int = 0
    seed: int = 0

    def check(self) -> None:
        m = self.method
        ok = (
            m in ("adam", "lbfgs")
            if isinstance(m, str)
            else callable(getattr(m, "init", None)) and callable(getattr(m, "update", None))
        )
        if not ok:
            got = repr(m) if isinstance(m, str) else type(m).__name__
            raise OptionError(
                f"optimizer must be 'adam', 'lbfgs' or an optax GradientTransformation, got {got}"
            )
        for v, what in ((self.steps, "steps"), (self.patience, "patience")):
            count(v, what)
        count(self.max_iter, "max_iter")
        count(self.restarts, "restarts")
        finite_number(self.xtol, "xtol", positive=True)

    @property
    def name(self) -> str:
        return self.method if isinstance(self.method, str) else "optax"


@dataclasses.dataclass(frozen=True)
class Priors:
    """Regularisation in theta (logarithms of the parameters).

    Fields:
        prior: ``{name: (median, log_std)}`` log-normal priors (for a per-contact parameter,
            on every contact's value).
        smoothness: weight ``lambda`` (or ``{name: lambda}``) of
            ``lambda / 2 sum_(c, c' share a particle) (theta_c - theta_c')^2`` over the
            contacts of a per-contact parameter."""

    prior: Mapping[str, tuple[float, float]] | None = None
    smoothness: float | Mapping[str, float] = 0.0

    def check(self) -> None:
        for k, pv in dict(self.prior or {}).items():
            if not isinstance(pv, Sequence) or isinstance(pv, str) or len(pv) != 2:
                raise OptionError(f"prior[{k!r}] must be (median, log_std), got {pv!r:.60}")
            finite_number(pv[0], f"prior[{k!r}] median", positive=True)
            finite_number(pv[1], f"prior[{k!r}] log_std", positive=True)
        sm = self.smoothness
        for k, v in sm.items() if isinstance(sm, Mapping) else [("", sm)]:
            finite_number(v, f"smoothness{f'[{k!r}]' if k else ''}")

    def weights(self, names: Sequence[str]) -> dict[str, float]:
        """``{name: lambda}`` of every fitted parameter."""
        sm = self.smoothness
        if isinstance(sm, Mapping):
            return {n: float(sm.get(n, 0.0)) for n in names}
        return {n: float(sm) for n in names}


@dataclasses.dataclass(frozen=True)
class DiscreteOptions:
    """Route (b): ``solver`` (``"auto"``, ``"dense"``, ``"cg"``; see
    :class:`~jaxgran.calibrate.DiscreteModel`) and the particles held fixed
    (``fixed_particles``: ``"centroid"``, the one nearest the origin, or indices)."""

    solver: Literal["auto", "dense", "cg"] = "auto"
    fixed_particles: str | int | Sequence[int] = "centroid"


@dataclasses.dataclass(frozen=True)
class Thresholds:
    """The identifiability flags (see :mod:`jaxgran.calibrate`)."""

    relative_standard_error: float = RSE_THRESHOLD
    error_amplification: float = AMPLIFICATION_THRESHOLD
    condition_number: float = COND_THRESHOLD

    def values(self) -> tuple[float, float, float]:
        return (self.relative_standard_error, self.error_amplification, self.condition_number)


@dataclasses.dataclass(frozen=True)
class Progress:
    """``report``: ``False`` (silent), ``True`` (a line every ``every`` steps on stderr, by
    :class:`jaxgran.progress.LinePrinter`) or a callable receiving ``{"phase", "step",
    "loss", "theta"}`` every step."""

    report: bool | Callable[[dict], None] = False
    every: int = 50


_LEGACY = {
    "steps": ("optimizer", "steps"),
    "patience": ("optimizer", "patience"),
    "refine": ("optimizer", "refine"),
    "max_iter": ("optimizer", "max_iter"),
    "xtol": ("optimizer", "xtol"),
    "restarts": ("optimizer", "restarts"),
    "seed": ("optimizer", "seed"),
    "prior": ("priors", "prior"),
    "smoothness": ("priors", "smoothness"),
    "solver": ("discrete", "solver"),
    "fixed_particles": ("discrete", "fixed_particles"),
    "rse_threshold": ("thresholds", "relative_standard_error"),
    "amplification_threshold": ("thresholds", "error_amplification"),
    "cond_threshold": ("thresholds", "condition_number"),
    "progress_every": ("progress", "every"),
}


def from_keywords(optimizer, priors, discrete, thresholds, progress, legacy: Mapping) -> dict:
    """The five configuration objects from calibrate's arguments: ``optimizer`` may be an
    :class:`Optimizer` or (as before) a method; ``progress`` a :class:`Progress` or a
    report; ``legacy`` the earlier keywords (a TypeError for an unknown one)."""
    objs = {
        "optimizer": optimizer if isinstance(optimizer, Optimizer) else Optimizer(optimizer),
        "priors": priors or Priors(),
        "discrete": discrete or DiscreteOptions(),
        "thresholds": thresholds or Thresholds(),
        "progress": progress if isinstance(progress, Progress) else Progress(progress),
    }
    changes: dict[str, dict] = {}
    for k, v in legacy.items():
        if k not in _LEGACY:
            raise TypeError(f"calibrate() got an unexpected keyword argument {k!r}")
        obj, fld = _LEGACY[k]
        changes.setdefault(obj, {})[fld] = v
    for obj, ch in changes.items():
        objs[obj] = dataclasses.replace(objs[obj], **ch)
    objs["optimizer"].check()
    objs["priors"].check()
    return objs
