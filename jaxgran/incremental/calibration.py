"""Calibration of a :class:`~.contact.FrictionalLaw` (``mu`` and the springs) from a
measured stress-strain curve, by the calibration package's Levenberg-Marquardt.

The model is one quasi-static :func:`~.driver.load_path` run: a ``path`` (e.g. isotropic
consolidation, then biaxial compression at constant lateral stress) of which one target,
the *loading* target, is the one along which the curve was measured. Its steps are placed
at the measured strains: the loading target is split into one sub-target per measured
point (the prescribed motions in proportion, the stress/load targets of the split target
interpolated on the same linear ramp the unsplit target follows), so the predicted stress
is read at exactly the measured strain (no interpolation). The abscissa ``strain`` of the
curve is the increment of one strain-controlled entry of the loading target from its start
(periodic cell: ``E_ij``, key ``(i, j)`` of the target's ``strain``; free packing: a
prescribed motion ``(particle, dof)`` over ``gauge_length``), with the sign of the target
(negative compresses, as everywhere in jaxgran).

Residuals (as :mod:`jaxgran.calibrate`): ``e = (y - m(theta)) / s`` for every measured
stress component ``y`` (a linear combination of ``sigma_ij``, e.g. ``sigma_11-sigma_00``)
and its prediction ``m``, ``s`` the given standard deviation, else the RMS of that
component's column. ``theta`` = the logarithms of the fitted parameters (they stay
positive; :func:`jaxgran.calibrate.parameters.make_spec`). The Jacobian comes from the
forward sensitivities of the same run (``load_path(..., sensitivities=fit)``,
:mod:`.sensitivity`: implicit differentiation through every converged increment): one path
a Levenberg-Marquardt iteration (a rejected trial costs one more), no finite differences.
The LM phase, the uncertainty (``Cov[theta] = (J^T J / s2)^-1``), the identifiability flags
and the result type are those of :mod:`jaxgran.calibrate`. A parameter the curve does not
constrain (``mu`` where no contact slides: its derivatives are exactly zero) is reported
poorly determined (singular Fisher matrix, infinite standard error).

The derivatives are exact where the contact statuses are locally constant; at a kink (a
contact exactly at the onset of sliding or opening) the objective is not differentiable
and LM converges at the rate the kinks allow.
"""

from __future__ import annotations

import dataclasses
import math
import re
import time
from collections.abc import Mapping, Sequence

import numpy as np

from ..calibrate.config import Thresholds, count, finite_number
from ..calibrate.parameters import ParameterSpec, make_spec
from ..calibrate.phases import levenberg_marquardt
from ..calibrate.result import CalibrationResult
from ..calibrate.uncertainty import diverged, thresholds_report, uncertainty
from ..conventions import float64
from ..errors import ContactLawError, ConvergenceError, LoadError, OptionError, SingularSystemError
from ..law import contact_geometry
from ..progress import reporter
from .contact import FrictionalLaw
from .driver import load_path
from .paths import CellTarget, ParticleTarget

__all__ = [
    "FIT",
    "PathCalibrationResult",
    "StressStrainCurve",
    "calibrate_path",
    "components",
    "path_residuals",
]

FIT = ("mu", "kn", "ks", "G", "mu_r")
"""The parameters of a :class:`~.contact.FrictionalLaw` a path calibration can fit."""

_TERM = re.compile(r"\s*([+-]?)\s*(?:(\d+(?:\.\d*)?)\s*\*\s*)?sigma_(\d)(\d)\s*")


def components(names: Sequence[str], d: int) -> np.ndarray:
    """(c, d, d) weights ``W`` of the stress components ``names``: ``value = sum W * sigma``.

    A name is ``sigma_ij`` (0-based indices, as :meth:`.outputs.PathResult.table`) or a
    signed sum of them, e.g. ``sigma_11-sigma_00`` (the deviator of a biaxial test) or
    ``0.5*sigma_00+0.5*sigma_11``. OptionError for a name that is neither."""
    out = np.zeros((len(names), d, d))
    for c, name in enumerate(names):
        pos, text = 0, str(name)
        while pos < len(text):
            m = _TERM.match(text, pos)
            if m is None or m.end() == pos or (pos > 0 and not m.group(1)):
                raise OptionError(
                    f"stress component {name!r}: use sigma_ij (i, j in 0..{d - 1}) or a signed "
                    "sum of them such as 'sigma_11-sigma_00'"
                )
            i, j = int(m.group(3)), int(m.group(4))
            if i >= d or j >= d:
                raise OptionError(f"stress component {name!r}: index outside 0..{d - 1}")
            factor = float(m.group(2)) if m.group(2) else 1.0
            out[c, i, j] += -factor if m.group(1) == "-" else factor
            pos = m.end()
        if not text.strip():
            raise OptionError("an empty stress component name")
    return out


@dataclasses.dataclass(frozen=True)
class StressStrainCurve:
    """A measured stress-strain curve: at the strains ``strain`` (n,) (strictly monotone;
    the abscissa of :func:`calibrate_path`) the stress components ``stress`` (n, c) named
    ``components`` (c names, see :func:`components`); ``std`` (n, c) or None their
    standard deviations (None: every component weighted by its RMS); ``lines`` (n,) the file
    lines of the rows (for messages) or None; ``source`` the file or None.

    LoadError naming the row (and file line) and the column of a non-finite value, a
    non-positive std, or a strain that is not strictly monotone."""

    strain: np.ndarray
    stress: np.ndarray
    components: tuple[str, ...]
    std: np.ndarray | None = None
    name: str = "curve"
    lines: tuple[int, ...] | None = None
    source: str | None = None

    def __post_init__(self):
        eps = np.asarray(self.strain, dtype=float).reshape(-1)
        sig = np.asarray(self.stress, dtype=float)
        sig = sig.reshape(-1, 1) if sig.ndim == 1 else sig
        comps = (self.components,) if isinstance(self.components, str) else self.components
        comps = tuple(str(c) for c in comps)
        if sig.ndim != 2 or sig.shape != (len(eps), len(comps)):
            raise LoadError(
                f"curve {self.name!r}: stress has shape {np.shape(self.stress)}, expected "
                f"({len(eps)}, {len(comps)}) (a row a strain, a column a component)"
            )
        if len(eps) == 0:
            raise LoadError(f"curve {self.name!r}: no rows")
        object.__setattr__(self, "strain", eps)
        object.__setattr__(self, "stress", sig)
        object.__setattr__(self, "components", comps)
        self._check_finite(eps[:, None], ("strain",), "strain")
        self._check_finite(sig, comps, "stress")
        if self.std is not None:
            std = np.asarray(self.std, dtype=float)
            std = std.reshape(sig.shape) if std.size == sig.size else std
            try:
                std = np.broadcast_to(std, sig.shape).copy()
            except ValueError:
                raise LoadError(f"curve {self.name!r}: std has shape {std.shape}, the stress "
                                f"{sig.shape}") from None  # fmt: skip
            self._check_finite(std, comps, "std", positive=True)
            object.__setattr__(self, "std", std)
        dif = np.diff(eps)
        if len(eps) > 1 and not (np.all(dif > 0) or np.all(dif < 0)):
            k = int(np.flatnonzero(np.sign(dif) != np.sign(dif[0]) if dif[0] else dif == 0)[0])
            raise LoadError(
                f"curve {self.name!r}: strain is not strictly monotone at {self._row(k + 1)} "
                f"({eps[k]:.6g} then {eps[k + 1]:.6g})"
            )

    def _row(self, k: int) -> str:
        where = f"row {k}"
        if self.lines is not None:
            where += f" (line {self.lines[k]}" + (f" of {self.source})" if self.source else ")")
        return where

    def _check_finite(self, a, cols, what, positive=False):
        bad = ~np.isfinite(a) | ((a <= 0) if positive else False)
        if bad.any():
            k, c = (int(v[0]) for v in np.nonzero(bad))
            need = "finite and positive" if positive else "finite"
            raise LoadError(
                f"curve {self.name!r}: {what} at {self._row(k)}, column {cols[c]!r} must be "
                f"{need}, got {a[k, c]!r}"
            )


@dataclasses.dataclass(frozen=True)
class PathCalibrationResult(CalibrationResult):
    """:class:`~jaxgran.calibrate.CalibrationResult` of :func:`calibrate_path`, plus
    ``path_result`` (the :class:`.outputs.PathResult` at the estimates, sensitivities
    included), ``steps`` (n,) its steps at the measured strains and ``components``."""

    path_result: object = None
    steps: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, int))
    components: tuple[str, ...] = ()


def _split_target(path, loading: int, t: np.ndarray, substeps):
    """The path with its loading target split at the fractions ``t`` (n,) in (0, 1] of the
    target (0 allowed: the start), and ``ends`` (n,): the index of the target whose last
    step is each measured point (for t = 0 the target before the loading one; -1: step 0)."""
    target = path[loading]
    moved, held = ("strain", "stress") if isinstance(target, CellTarget) else ("motions", "loads")
    start = _held_values(path[:loading], getattr(target, held), moved, held)
    cuts = np.unique(t[t > 0])
    if cuts[-1] < 1.0 - 1e-12:
        cuts = np.append(cuts, 1.0)  # finish the target as given: later targets start there
    pieces, prev = [], 0.0
    for k, tk in enumerate(cuts):
        n = substeps if substeps else max(1, math.ceil(target.steps * (tk - prev) - 1e-9))
        mv = {key: v * (tk - prev) for key, v in getattr(target, moved).items()}
        hd = {
            key: v if start[key] is None else start[key] + tk * (v - start[key])
            for key, v in getattr(target, held).items()
        }
        pieces.append(
            dataclasses.replace(target, **{moved: mv, held: hd}, steps=n, name=f"{target.name}:{k}")
        )
        prev = tk
    new_path = [*path[:loading], *pieces, *path[loading + 1 :]]
    ends = np.array(
        [loading - 1 if tk == 0 else loading + int(np.searchsorted(cuts, tk)) for tk in t]
    )
    return new_path, ends


def _held_values(before, held: Mapping, moved: str, held_name: str) -> dict:
    """For each stress/load entry of the loading target, its value in force at its start
    (the last earlier target naming it), or None where the target holds it constant anyway.
    OptionError where the entry changes from motion to load control at the loading target
    (its start value would be the internal force, which a split cannot know ahead)."""
    out = {}
    for key, v in held.items():
        # a free packing starts unloaded; a periodic cell's stresses start strain-controlled
        start = 0.0 if held_name == "loads" else "unknown"
        # the entry it controls: stress (i, j) is conjugate to E_ji; a load to its own dof
        own = (key[1], key[0]) if held_name == "stress" else key
        for tg in reversed(before):
            if key in getattr(tg, held_name):
                start = float(getattr(tg, held_name)[key])
                break
            if own in getattr(tg, moved):
                start = "unknown"
                break
        if start == "unknown":
            raise OptionError(
                f"the loading target's {held_name} entry {key} is not set by an earlier target: "
                "its start value is the internal force there, unknown before the run; add a "
                f"target before it that sets {held_name}[{key}] (e.g. isotropic consolidation)"
            )
        out[key] = None if start == float(v) else start
    return out


def _abscissa(target, strain_entry, gauge_length: float):
    """(key, total increment of the abscissa over the loading target)."""
    if isinstance(target, CellTarget):
        table, what, scale = target.strain, "strain", 1.0
    elif isinstance(target, ParticleTarget):
        table, what, scale = target.motions, "motions", 1.0 / gauge_length
    else:
        raise OptionError(f"the loading target is a {type(target).__name__}, not a target")
    if strain_entry is None:
        if len(table) != 1:
            raise OptionError(
                f"the loading target prescribes {len(table)} {what} entries "
                f"({sorted(table)}): name the curve's abscissa with strain_entry="
            )
        strain_entry = next(iter(table))
    key = tuple(int(v) for v in strain_entry)
    if key not in table:
        raise OptionError(f"strain_entry {key} is not among the loading target's {what} "
                          f"entries {sorted(table)}")  # fmt: skip
    total = float(table[key]) * scale
    if total == 0.0:
        raise OptionError(f"the loading target's {what}[{key}] is zero: no curve along it")
    return key, total


def _fractions(curve: StressStrainCurve, total: float) -> np.ndarray:
    """t (n,) = strain / total, LoadError naming the row of a strain outside the target."""
    t = curve.strain / total
    bad = np.flatnonzero((t < -1e-12) | (t > 1.0 + 1e-12))
    if len(bad):
        k = int(bad[0])
        raise LoadError(
            f"curve {curve.name!r}: strain {curve.strain[k]:.6g} at {curve._row(k)} is beyond "
            f"the loading target, which runs from 0 to {total:.6g}"
        )
    if len(t) > 1 and np.diff(t)[0] < 0:
        raise LoadError(
            f"curve {curve.name!r}: strain runs away from the loading target's direction "
            f"(0 to {total:.6g}): {curve._row(0)} {curve.strain[0]:.6g}, then "
            f"{curve.strain[1]:.6g}"
        )
    return np.clip(t, 0.0, 1.0)


def _spec(law: FrictionalLaw, fit, d: int, M: int) -> ParameterSpec:
    fit = (fit,) if isinstance(fit, str) else tuple(fit)
    if not fit:
        raise OptionError(f"fit= names no parameter; use any of {FIT}")
    for p in fit:
        if p not in FIT:
            raise OptionError(f"unknown parameter {p!r} in fit=; use any of {FIT}")
        v = np.asarray(getattr(law, p), dtype=float)
        if v.ndim != 0:
            raise OptionError(f"fit= needs a scalar {p}; the law has one value a contact")
        if not (np.isfinite(v) and v > 0):
            raise OptionError(
                f"fitted parameter {p} starts at {float(v)!r}: it is fitted as a logarithm "
                "and needs a finite positive start (give the law a value or init=)"
            )
    return make_spec(fit, None, None, d, M, law)


@dataclasses.dataclass(frozen=True)
class _CurveProblem:
    """What :func:`jaxgran.calibrate.uncertainty.uncertainty` reads of a problem."""

    y: np.ndarray
    sigma: np.ndarray
    scale_vec: np.ndarray
    absolute: bool
    rigid_removed: int = 0


class _PathEvaluator:
    """The Evaluator face (``full``, ``residual``) that :func:`levenberg_marquardt` uses,
    one :func:`load_path` run with sensitivities an evaluation (cached: an accepted step
    reuses its run). A trial whose path fails to converge has infinite residuals (LM
    rejects it and damps more)."""

    def __init__(self, run, spec: ParameterSpec, law, W, ends, problem: _CurveProblem):
        self.run, self.spec, self.law, self.W, self.ends = run, spec, law, W, ends
        self.problem = problem
        self._cache = None
        self.runs = 0

    def law_at(self, theta) -> FrictionalLaw:
        return self.law.replace(**self.spec.natural(theta))

    def full(self, theta):
        theta = np.asarray(theta, dtype=np.float64)
        if self._cache is not None and np.array_equal(self._cache[0], theta):
            return self._cache[1]
        res = self.run(self.law_at(theta))
        self.runs += 1
        # the recorded steps at the measured points (increment cuts may add steps)
        self.steps = _step_indices(res, self.ends)
        sig = res.sigma[self.steps]  # (n, d, d)
        pred = np.einsum("cij,kij->kc", self.W, sig).reshape(-1)
        g = self.spec.derivative(theta)  # dp / dtheta
        cols = [
            np.einsum("cij,kij->kc", self.W, res.dsigma[p][self.steps]).reshape(-1) * g[i]
            for i, p in enumerate(self.spec.names)
        ]
        pb = self.problem
        r = (pb.y - pred) / pb.sigma
        J = -np.stack(cols, axis=1) / pb.sigma[:, None]
        out = (r, J, (pred, res))
        self._cache = (theta.copy(), out)
        return out

    def residual(self, theta):
        try:
            return self.full(theta)[0]
        except (ConvergenceError, SingularSystemError, ContactLawError):
            return np.full(len(self.problem.y), np.inf)


class _Steps:
    """The ``printer`` of :func:`levenberg_marquardt`, forwarding to ``progress=``."""

    def __init__(self, rep):
        self.rep = rep

    def __call__(self, phase, step, total, loss, theta, force=False):
        if not force:
            self.rep.advance(1, f"LM iteration {step}: objective {loss:.6e}")


def _energy_shares(law: FrictionalLaw, res, normals, names) -> dict:
    """Shares of the stored energy at the end of the path in the fitted springs."""
    st = res.final_state
    f, m = np.asarray(st.f), np.asarray(st.m)
    fn = np.einsum("ci,ci->c", f, normals)
    ft = f - fn[:, None] * normals
    parts = {"kn": np.sum(fn**2) / (2 * float(law.kn))}
    parts["ks"] = np.sum(ft**2) / (2 * float(law.ks)) if float(law.ks) > 0 else 0.0
    parts["G"] = np.sum(m**2) / (2 * float(law.G)) if float(law.G) > 0 else 0.0
    tot = float(sum(parts.values()))
    return {k: float(v / tot) for k, v in parts.items() if k in names} if tot > 0 else {}


def _curve_problem(curve: StressStrainCurve) -> _CurveProblem:
    y = curve.stress.reshape(-1)
    col_rms = np.sqrt(np.mean(curve.stress**2, axis=0))
    for c, v in enumerate(col_rms):
        if not v > 0:
            raise LoadError(f"curve {curve.name!r}: column {curve.components[c]!r} is all zero")
    scale = np.broadcast_to(col_rms, curve.stress.shape).reshape(-1).copy()
    absolute = curve.std is not None
    sigma = curve.std.reshape(-1) if absolute else scale
    return _CurveProblem(y, np.asarray(sigma, float), scale, absolute)


def _result(ev: _PathEvaluator, theta0, theta, lm, history, thresholds, curve, t0):
    conv, iters, msg = lm
    r, J, (_, res) = ev.full(theta)
    report = uncertainty(ev.problem, ev.spec, r, J, theta, len(r), thresholds.values())
    ran_off = diverged(ev.spec, np.asarray(theta0), np.asarray(theta))
    if ran_off:  # as jaxgran.calibrate: flagged first, with why
        conv = False
        msg = f"diverged ({', '.join(ran_off)} not determined by the data); {msg}"
        old = dict(report["reasons"])
        report["reasons"] = {**{n: "; ".join(filter(None, (w, old.pop(n, ""))))
                                for n, w in ran_off.items()}, **old}  # fmt: skip
        report["poorly_determined"] = tuple(dict.fromkeys([*ran_off,
                                                           *report["poorly_determined"]]))  # fmt: skip
    est = ev.spec.natural(theta)
    law = ev.law_at(theta)
    shares = _energy_shares(law, res, ev.normals, ev.spec.names)
    shares["fixed constants"] = 1.0 - sum(shares.values()) if shares else float("nan")
    return PathCalibrationResult(
        estimates=est,
        law=law,
        loss_history=np.asarray(history),
        phases=[("lm", 0)],
        converged=conv,
        iterations=iters,
        message=f"{msg}; {ev.runs} load paths",
        cases=(curve.name,),
        routes=("load_path",),
        energy_fraction=[shares],
        seconds=time.perf_counter() - t0,
        thresholds=thresholds_report(thresholds),
        diverged=tuple(ran_off),
        path_result=res,
        steps=ev.steps,
        components=curve.components,
        **report,
    )


def _step_indices(res, ends: np.ndarray) -> np.ndarray:
    seg = np.asarray(res.series["segment"]).astype(int)
    last = {int(s): int(np.flatnonzero(seg == s)[-1]) for s in np.unique(seg)}
    out = [last[int(e)] for e in ends]  # segment -1: step 0, the reference
    return np.asarray(out, dtype=int)


_PATH_OPTIONS = ("force", "couple", "state", "gaps", "tol", "maxiter", "max_cuts")


def _setup(packing, law, path, curve, fit, init, loading, strain_entry, gauge_length, substeps,
           path_options):  # fmt: skip
    """The evaluator (its first run done) and theta0 of a path calibration."""
    if not isinstance(law, FrictionalLaw):
        raise ContactLawError(f"calibrate_path needs a FrictionalLaw, got {type(law).__name__}")
    if not isinstance(curve, StressStrainCurve):
        raise OptionError(f"curve must be a StressStrainCurve, got {type(curve).__name__}")
    bad = sorted(set(path_options) - set(_PATH_OPTIONS))
    if bad:
        raise OptionError(f"unknown option(s) {bad}; load_path options are {_PATH_OPTIONS}")
    if substeps is not None and (count(substeps, "substeps") == 0):
        raise OptionError("substeps must be a positive integer")
    finite_number(gauge_length, "gauge_length", positive=True)
    path = list(path)
    if not path:
        raise OptionError("the path has no target")
    if not -len(path) <= loading < len(path):
        raise OptionError(f"loading={loading} is not a target index of a {len(path)}-target path")
    loading %= len(path)
    W = components(curve.components, packing.dim)
    fit = (fit,) if isinstance(fit, str) else tuple(fit)
    for k, v in dict(init or {}).items():
        if k not in fit:
            raise OptionError(f"init names {k!r}, which is not fitted (fit={fit})")
        law = law.replace(**{k: finite_number(v, f"init[{k!r}]", positive=True)})
    spec = _spec(law, fit, packing.dim, packing.num_contacts)
    _, total = _abscissa(path[loading], strain_entry, gauge_length)
    split, ends = _split_target(path, loading, _fractions(curve, total), substeps)

    def run(lw):
        return load_path(packing, lw, split, sensitivities=spec.names, tangent_steps=(),
                         **path_options)  # fmt: skip

    theta0 = spec.to_theta({n: float(getattr(law, n)) for n in spec.names})
    ev = _PathEvaluator(run, spec, law, W, ends, _curve_problem(curve))
    ev.normals = np.asarray(contact_geometry(packing).normal)
    ev.full(theta0)  # the start must run (its errors are the caller's)
    return ev, theta0


@float64(transformable=False)
def path_residuals(packing, law: FrictionalLaw, path, curve: StressStrainCurve, *,
                   fit: Sequence[str] = ("mu", "kn"), loading: int = -1, strain_entry=None,
                   gauge_length: float = 1.0, substeps: int | None = None,
                   **path_options):  # fmt: skip
    """``(e (n c,), J (n c, p))`` at ``law``: the weighted residuals of :func:`calibrate_path`
    (rows in row-major order of ``curve.stress``) and their Jacobian over ``theta = log``
    of the ``fit`` parameters, from the forward sensitivities of one :func:`load_path` run:
    what each Levenberg-Marquardt iteration of :func:`calibrate_path` computes. Arguments as
    :func:`calibrate_path`."""
    ev, theta0 = _setup(packing, law, path, curve, fit, None, loading, strain_entry,
                        gauge_length, substeps, path_options)  # fmt: skip
    r, J, _ = ev.full(theta0)
    return r, J


@float64(transformable=False)
def calibrate_path(
    packing,
    law: FrictionalLaw,
    path,
    curve: StressStrainCurve,
    *,
    fit: Sequence[str] = ("mu", "kn"),
    init: Mapping | None = None,
    loading: int = -1,
    strain_entry=None,
    gauge_length: float = 1.0,
    substeps: int | None = None,
    max_iter: int = 30,
    xtol: float = 1e-10,
    thresholds: Thresholds | None = None,
    progress=None,
    **path_options,
) -> PathCalibrationResult:
    """Fit ``fit`` (any of :data:`FIT`) of ``law`` to the measured ``curve`` along ``path``
    (module docstring).

    Args:
        packing: :class:`~jaxgran.Packing` or :class:`~jaxgran.periodic.PeriodicPacking`.
        law: :class:`~.contact.FrictionalLaw`: the start (fitted fields, unless ``init``
            gives them) and the values of the others (scalars where fitted).
        path: list of :class:`.paths.CellTarget` / :class:`.paths.ParticleTarget`.
        curve: :class:`StressStrainCurve` (e.g. from :func:`jaxgran.io.curves.read_curve`).
        fit: names of the fitted parameters (fitted as logarithms: they stay positive).
        init: ``{name: starting value}`` (overrides the law's).
        loading: index in ``path`` of the target along which the curve was measured.
        strain_entry: the abscissa: key of the loading target's ``strain`` (periodic) or
            ``motions`` (free; divided by ``gauge_length``); default its only entry.
        substeps: increments between measured points (default: the loading target's
            ``steps`` in proportion, at least 1).
        max_iter, xtol: the LM phase's (:func:`jaxgran.calibrate.phases.levenberg_marquardt`)
            iteration limit and relative step tolerance in theta.
        thresholds: :class:`~jaxgran.calibrate.Thresholds` of the identifiability flags.
        progress: ``progress=`` (:mod:`jaxgran.progress`): one step an LM iteration.
        **path_options: passed to every :func:`.driver.load_path` run (``force``,
            ``couple``, ``state``, ``gaps``, ``tol``, ``maxiter``, ``max_cuts``).

    Returns :class:`PathCalibrationResult`. Raises OptionError (a bad option, an unknown
    parameter), LoadError (a curve row beyond the path or against its direction, naming
    the row), ConvergenceError (the path fails at the start)."""
    t0 = time.perf_counter()
    count(max_iter, "max_iter")
    finite_number(xtol, "xtol", positive=True)
    ev, theta0 = _setup(packing, law, path, curve, fit, init, loading, strain_entry,
                        gauge_length, substeps, path_options)  # fmt: skip
    rep = reporter(progress, "calibrate_path", max_iter, unit="iteration")
    history: list[float] = []
    theta, conv, iters, msg = levenberg_marquardt(
        ev, theta0, max_iter=max_iter, xtol=xtol, printer=_Steps(rep), history=history
    )
    rep.close()
    return _result(ev, theta0, theta, (conv, iters, msg), history, thresholds or Thresholds(),
                   curve, t0)  # fmt: skip
