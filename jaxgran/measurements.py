"""Measurements for calibration: the data classes (the file formats are in
:mod:`jaxgran.io.measurements`).

Three kinds of measurement, one class each, one calibration route each
(:func:`jaxgran.calibrate.calibrate`): :class:`StrainCase` (route a: applied stress, measured
strains), :class:`DisplacementCase` (route b: known loads, measured particle motions) and
:class:`StressStrainCase` (route c: a specimen's stress-strain pair); :class:`Measurements`
holds cases and, when known, their packing. Every case validates itself on construction
(:class:`~jaxgran.errors.LoadError` naming the case and the field). The helpers that turn
labelled mappings and the paper's tables into vectors (:func:`stress_from_mapping`,
:func:`strain_vector`, ...) serve both :meth:`StrainCase.make` and the file reader.

This module reads no file, loads or generates no packing and solves nothing: reading a file
with its packing is :func:`jaxgran.calibrate.read_measurements` (also reachable here under its
earlier name, as :func:`read_measurements`, with :func:`write_measurements`,
:func:`load_packing_file` and :data:`MAX_GENERATED_PARTICLES`).
"""

from __future__ import annotations

import dataclasses
import importlib
from collections.abc import Mapping
from typing import Any, Literal

import numpy as np

from .conventions import float64, rotation_dim, strain_labels, strain_size, stress_labels
from .errors import LoadError
from .stress_vector import PAPER_TABLE1_ROWS, conjugate_factors, stress_label_index, to_conjugate

TABLE1_ROWS = PAPER_TABLE1_ROWS
"""The order in which the paper's Table 1 prints the 2D stress measures (an alias of
:data:`jaxgran.stress_vector.PAPER_TABLE1_ROWS`)."""

__all__ = [
    "Case",
    "DisplacementCase",
    "Measurements",
    "StrainCase",
    "StressStrainCase",
    "TABLE1_ROWS",
    "conjugate_from_paper_table",
    "float_array",
    "int_array",
    "number",
    "per_entry",
    "strain_vector",
    "stress_from_mapping",
    "stress_vector",
]

Route = Literal["strain", "displacement", "stress_strain"]


# --------------------------------------------------------------------------- stress vectors


def conjugate_from_paper_table(values, d: int) -> np.ndarray:
    """The conjugate stress vector (n,) from the paper's values in jaxgran's order
    (:func:`jaxgran.conventions.stress_labels`): ``T_jji`` entries are halved."""
    v = np.asarray(values, dtype=np.float64)
    if v.shape != (strain_size(d),):
        raise LoadError(f"a stress table in {d}D has {strain_size(d)} entries, got shape {v.shape}")
    return v * conjugate_factors(d)


@float64
def stress_vector(stress, d: int, *, what: str = "stress") -> np.ndarray:
    """(n,) conjugate vector from StressMeasures, a conjugate array, or a dict (see module)."""
    n = strain_size(d)
    if hasattr(stress, "sigma") and hasattr(stress, "T") and hasattr(stress, "M"):
        parts = (stress.sigma, stress.T, stress.M)
        return to_conjugate(*(np.asarray(x, dtype=np.float64) for x in parts))
    if isinstance(stress, Mapping):
        return stress_from_mapping(stress, d, what=what)[0]
    v = np.asarray(stress, dtype=np.float64)
    if v.shape != (n,):
        raise LoadError(
            f"{what}: a conjugate stress vector in {d}D has shape ({n},), got {v.shape}"
        )
    return v


@float64
def stress_from_mapping(m: Mapping, d: int, *, what: str, missing: float = 0.0):
    """(values (n,), std (n,) | None, weight (n,) | None) from a JSON stress mapping."""
    n = strain_size(d)
    labels = stress_labels(d)
    factors = conjugate_factors(d)
    m = dict(m)
    scale = number(m.pop("scale", 1.0), f"{what}.scale")
    std = m.pop("std", None)
    weight = m.pop("weight", None)
    if "conjugate" in m:
        vals = _vector(m.pop("conjugate"), n, what=f"{what}.conjugate")
        conj_factor = np.ones(n)
    elif "paper" in m:
        vals = _vector(m.pop("paper"), n, what=f"{what}.paper") * factors
        conj_factor = factors
    elif "table1" in m:
        if d != 2:
            raise LoadError(f"{what}: 'table1' (the paper's printed order) is 2D only")
        printed = _vector(m.pop("table1"), n, what=f"{what}.table1")
        order = [TABLE1_ROWS.index(lab) for lab in labels]
        vals = printed[order] * factors
        conj_factor = factors
    elif "sigma" in m:
        try:
            vals = to_conjugate(
                *(np.asarray(m.pop(k), dtype=np.float64) for k in ("sigma", "T", "M"))
            )
        except (KeyError, ValueError, TypeError, IndexError) as exc:
            raise LoadError(f"{what}: sigma, T and M tensors expected: {exc}") from exc
        conj_factor = factors
    else:
        vals = np.full(n, missing)
        for k in list(m):
            i = stress_label_index(k, d)
            if i is not None:
                vals[i] = number(m.pop(k), f"{what}.{k}") * factors[i]
        conj_factor = factors
    if m:
        raise LoadError(f"{what}: unknown key(s) {sorted(m)}; stress labels are {list(labels)}")

    def per_entry(x, name):
        if x is None:
            return None
        if isinstance(x, Mapping):
            arr = np.full(n, np.nan)
            for k, v in x.items():
                if k not in labels:
                    raise LoadError(f"{what}.{name}: unknown stress label {k!r}")
                arr[labels.index(k)] = number(v, f"{what}.{name}.{k}")
        else:
            arr = np.broadcast_to(_as_floats(x, f"{what}.{name}"), (n,)).copy()
        return arr

    std_a = per_entry(std, "std")
    if std_a is not None:
        std_a = std_a * conj_factor * scale
    return vals * scale, std_a, per_entry(weight, "weight")


def _as_floats(x, what: str) -> np.ndarray:
    """Floats from an array or from (nested) lists of numbers and nulls (NaN); a string or
    another object where a number belongs is a LoadError."""
    if isinstance(x, np.ndarray | np.number | int | float) and not isinstance(x, bool):
        try:
            return np.asarray(x, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise LoadError(f"{what}: not numbers: {exc}") from None
    return float_array(x, what)


def _vector(x, n: int, *, what: str) -> np.ndarray:
    arr = _as_floats(x, what)
    if arr.shape != (n,):
        raise LoadError(f"{what}: expected {n} numbers, got shape {arr.shape}")
    return arr


def strain_vector(x, d: int, *, what: str, fill=np.nan) -> np.ndarray:
    """(n,) strain vector from an array (NaN = unmeasured) or a ``{label: value}`` mapping."""
    n = strain_size(d)
    labels = strain_labels(d)
    if isinstance(x, Mapping):
        out = np.full(n, fill)
        for k, v in x.items():
            if k not in labels:
                raise LoadError(f"{what}: unknown strain label {k!r}; labels are {list(labels)}")
            out[labels.index(k)] = np.nan if v is None else number(v, f"{what}.{k}")
        return out
    return _vector(x if not isinstance(x, np.ndarray) else x.astype(float), n, what=what)


def per_entry(x, shape: tuple[int, ...], *, what: str, labels=None) -> np.ndarray | None:
    if x is None:
        return None
    if isinstance(x, Mapping):
        if labels is None:
            raise LoadError(f"{what}: a mapping is not accepted here")
        arr = np.full(shape, np.nan)
        for k, v in x.items():
            if k not in labels:
                raise LoadError(f"{what}: unknown label {k!r}")
            arr[labels.index(k)] = number(v, f"{what}.{k}")
        return arr
    try:
        arr = np.broadcast_to(_as_floats(x, what), shape).copy()
    except ValueError as exc:
        raise LoadError(f"{what}: cannot broadcast shape {np.shape(x)} to {shape}") from exc
    return arr


def _check_no_inf(arr, what: str) -> None:
    """Measured values, stds and weights are finite numbers or NaN (not measured)."""
    if arr is None:
        return
    bad = np.isinf(np.asarray(arr, dtype=np.float64))
    if bad.any():
        raise LoadError(
            f"{what} must be finite (NaN marks a value not measured); entries "
            f"{np.flatnonzero(bad)[:10].tolist()} are infinite"
        )


def _check_positive(arr: np.ndarray | None, what: str) -> None:
    if arr is None:
        return
    _check_no_inf(arr, what)
    bad = np.isfinite(arr) & (arr <= 0)
    if bad.any():
        raise LoadError(
            f"{what} must be positive; entries {np.flatnonzero(bad)[:10].tolist()} are not"
        )


# --------------------------------------------------------------------------- cases


@dataclasses.dataclass(frozen=True)
class StrainCase:
    """Route (a): applied stress measures and measured strain measures of one loading case.

    Fields (n = 12 in 2D, 36 in 3D):
        stress: (n,) applied conjugate stress vector (built from StressMeasures, a conjugate
            vector or a labelled mapping by :meth:`make`).
        strain: (n,) measured strain vector; ``NaN`` marks a component not measured.
        std: (n,) standard deviations, or ``None`` (then the calibration estimates one
            residual variance from the fit).
        weight: (n,) relative weights (used when ``std`` is ``None``), or ``None`` (1).
        name: a label for reports.
    """

    stress: np.ndarray
    strain: np.ndarray
    std: np.ndarray | None = None
    weight: np.ndarray | None = None
    name: str = ""
    route: Route = dataclasses.field(default="strain", init=False)

    @classmethod
    def make(cls, stress, strain, *, d: int | None = None, std=None, weight=None, name: str = ""):
        """Build a case from StressMeasures / conjugate vectors / labelled mappings.

        ``strain`` may be an (n,) array (NaN unmeasured) or ``{"eps_xx": value, ...}``;
        ``std`` and ``weight`` scalars, (n,) arrays or labelled mappings."""
        if d is None:
            d = _infer_dim(stress, strain)
        labels = strain_labels(d)
        n = strain_size(d)
        return cls(
            stress=stress_vector(stress, d, what=f"case {name!r} stress"),
            strain=strain_vector(strain, d, what=f"case {name!r} strain"),
            std=per_entry(std, (n,), what=f"case {name!r} std", labels=labels),
            weight=per_entry(weight, (n,), what=f"case {name!r} weight", labels=labels),
            name=name,
        )

    def __post_init__(self):
        n = np.shape(self.stress)[0] if np.ndim(self.stress) == 1 else -1
        if n not in (12, 36):
            raise LoadError(f"case {self.name!r}: stress must be a (12,) or (36,) vector")
        for fld in ("strain", "std", "weight"):
            v = getattr(self, fld)
            if v is not None and np.shape(v) != (n,):
                raise LoadError(
                    f"case {self.name!r}: {fld} must have shape ({n},), got {np.shape(v)}"
                )
        if not np.all(np.isfinite(self.stress)):
            raise LoadError(f"case {self.name!r}: the applied stress must be finite")
        _check_no_inf(self.strain, f"case {self.name!r}: the measured strain")
        if not np.isfinite(self.strain).any():
            raise LoadError(f"case {self.name!r}: no strain component is measured")
        _check_positive(self.std, f"case {self.name!r}: std")
        _check_positive(self.weight, f"case {self.name!r}: weight")

    @property
    def dim(self) -> int:
        return 2 if len(self.stress) == 12 else 3


@dataclasses.dataclass(frozen=True)
class DisplacementCase:
    """Route (b): known loads and measured motions of some particles.

    Fields (N particles, P observed):
        forces: (N, d) forces on the particles; moments: (N, r) moments.
        particles: (P,) indices of the observed particles.
        u: (P, d) measured displacements (``NaN`` = not measured) or ``None``.
        omega: (P, r) measured rotations (``NaN`` = not measured) or ``None``.
        std_u, std_omega: standard deviations (scalars or arrays like u, omega) or ``None``.
        weight_u, weight_omega: relative weights (used without stds) or ``None``.
        frame: ``"reference"`` — the measured motions are relative to the reference particle
            that the model holds fixed (the particle nearest the packing's origin, as
            :func:`jaxgran.solve_discrete` with ``fixed="centroid"``); ``"free"`` — they
            are in an arbitrary frame (markers): the rigid-body part of the mismatch
            (d + r modes: translations and rotation(s)) is projected out.
        name: a label for reports.
    """

    forces: np.ndarray
    moments: np.ndarray
    particles: np.ndarray
    u: np.ndarray | None = None
    omega: np.ndarray | None = None
    std_u: Any = None
    std_omega: Any = None
    weight_u: Any = None
    weight_omega: Any = None
    frame: Literal["reference", "free"] = "reference"
    name: str = ""
    route: Route = dataclasses.field(default="displacement", init=False)

    def __post_init__(self):
        f = np.asarray(self.forces, dtype=np.float64)
        m = np.asarray(self.moments, dtype=np.float64)
        if f.ndim != 2 or f.shape[1] not in (2, 3):
            raise LoadError(f"case {self.name!r}: forces must have shape (N, d), got {f.shape}")
        N, d = f.shape
        r = rotation_dim(d)
        if m.shape != (N, r):
            raise LoadError(
                f"case {self.name!r}: moments must have shape ({N}, {r}), got {m.shape}"
            )
        p = np.asarray(self.particles)
        if p.ndim != 1 or not np.issubdtype(p.dtype, np.integer):
            raise LoadError(f"case {self.name!r}: particles must be a 1-D integer array")
        if p.size and (p.min() < 0 or p.max() >= N):
            raise LoadError(f"case {self.name!r}: observed particle index out of range 0..{N - 1}")
        if len(np.unique(p)) != len(p):
            raise LoadError(f"case {self.name!r}: an observed particle is listed twice")
        if self.u is None and self.omega is None:
            raise LoadError(f"case {self.name!r}: neither u nor omega is measured")
        for fld in ("u", "omega"):
            _check_no_inf(getattr(self, fld), f"case {self.name!r}: the measured {fld}")
        for fld, k in (("u", d), ("omega", r)):
            v = getattr(self, fld)
            if v is not None and np.shape(v) != (len(p), k):
                raise LoadError(
                    f"case {self.name!r}: {fld} must have shape ({len(p)}, {k}), got {np.shape(v)}"
                )
        if self.frame not in ("reference", "free"):
            raise LoadError(f"case {self.name!r}: frame must be 'reference' or 'free'")
        if not (np.all(np.isfinite(f)) and np.all(np.isfinite(m))):
            raise LoadError(f"case {self.name!r}: loads must be finite")
        for fld in ("std_u", "std_omega", "weight_u", "weight_omega"):
            v = getattr(self, fld)
            if v is not None:
                _check_positive(np.atleast_1d(np.asarray(v, float)), f"case {self.name!r}: {fld}")

    @property
    def dim(self) -> int:
        return int(np.shape(self.forces)[1])


@dataclasses.dataclass(frozen=True)
class StressStrainCase:
    """Route (c): a macroscopic stress-strain pair of a specimen.

    Fields:
        strain: (n,) the imposed (exactly known) strain vector; for ``block="A"`` only its
            micro-strain part (the first d*d entries) is used, and a (d*d,) vector is
            accepted.
        stress: measured conjugate stresses, (n,) for ``"full"`` or (d*d,) for ``"A"``;
            ``NaN`` = not measured.
        std, weight: like ``stress``, or ``None``.
        block: ``"full"`` — ``{sigma} = [C] {eps}``; ``"A"`` — the uniform-strain block,
            ``sigma_ji = A_ijkl eps_kl`` (higher-order strains zero, only the stretch stress
            measured). The A block does not involve the rotation springs at all, so G is
            not determined by it.
        name: a label for reports.
    """

    strain: np.ndarray
    stress: np.ndarray
    std: np.ndarray | None = None
    weight: np.ndarray | None = None
    block: Literal["full", "A"] = "full"
    name: str = ""
    route: Route = dataclasses.field(default="stress_strain", init=False)

    def __post_init__(self):
        if self.block not in ("full", "A"):
            raise LoadError(f"case {self.name!r}: block must be 'full' or 'A', got {self.block!r}")
        s = np.asarray(self.stress, dtype=np.float64)
        if s.ndim != 1 or s.shape[0] not in ((4, 9) if self.block == "A" else (12, 36)):
            raise LoadError(
                f"case {self.name!r}: stress has shape {s.shape}; block {self.block!r} needs "
                + ("(4,) or (9,)" if self.block == "A" else "(12,) or (36,)")
            )
        e = np.asarray(self.strain, dtype=np.float64)
        d = self.dim
        if e.shape not in ((strain_size(d),), (d * d,)) or (
            self.block == "full" and e.shape != (strain_size(d),)
        ):
            raise LoadError(f"case {self.name!r}: strain has shape {e.shape}")
        if not np.all(np.isfinite(e)):
            raise LoadError(f"case {self.name!r}: the imposed strain must be finite")
        _check_no_inf(s, f"case {self.name!r}: the measured stress")
        if not np.isfinite(s).any():
            raise LoadError(f"case {self.name!r}: no stress component is measured")
        for fld in ("std", "weight"):
            v = getattr(self, fld)
            if v is not None and np.shape(v) != s.shape:
                raise LoadError(f"case {self.name!r}: {fld} must have shape {s.shape}")
        _check_positive(self.std, f"case {self.name!r}: std")
        _check_positive(self.weight, f"case {self.name!r}: weight")

    @property
    def dim(self) -> int:
        k = len(self.stress)
        return 2 if k in (4, 12) else 3


Case = StrainCase | DisplacementCase | StressStrainCase


def _infer_dim(*xs) -> int:
    for x in xs:
        if hasattr(x, "sigma"):
            return int(np.shape(x.sigma)[0])
        if isinstance(x, Mapping):
            keys = [k for k in x if isinstance(k, str)]
            if any("z" in k.split("_")[-1] and not k.startswith(("M_", "kappa_z")) for k in keys):
                return 3
            continue
        n = np.shape(x)[0] if np.ndim(x) == 1 else 0
        if n in (12, 36):
            return 2 if n == 12 else 3
    return 2


@dataclasses.dataclass(frozen=True)
class Measurements:
    """A set of measured cases and, when the file names one, the packing.

    Fields:
        cases: the cases (StrainCase, DisplacementCase, StressStrainCase), in file order.
        packing: the :class:`~jaxgran.Packing` or ``None`` (then the caller supplies it).
        packing_source: how the packing was given (the JSON's ``"packing"`` entry).
        description: free text.
        path: the file read, if any.
    """

    cases: tuple
    packing: Any = None
    packing_source: dict | None = None
    description: str = ""
    path: str | None = None

    @property
    def routes(self) -> tuple[str, ...]:
        return tuple(sorted({c.route for c in self.cases}))


# --------------------------------------------------------------------------- numbers


def number(x, what: str) -> float:
    """A finite number (not a string, not a bool) or LoadError."""
    if isinstance(x, bool) or not isinstance(x, int | float | np.number) or not np.isfinite(x):
        raise LoadError(f"{what} must be a finite number, got {x!r:.60}")
    return float(x)


def float_array(x, what: str) -> np.ndarray:
    """A float array from nested lists of numbers (null -> NaN); LoadError otherwise."""
    try:
        obj = np.array(x, dtype=object)
    except (ValueError, TypeError, RecursionError):
        raise LoadError(f"{what} is not a rectangular array of numbers") from None
    flat = obj.reshape(-1)
    for v in flat:
        if v is not None and (isinstance(v, bool) or not isinstance(v, int | float | np.number)):
            raise LoadError(f"{what} must hold numbers, got {v!r:.40}")
    return np.array([np.nan if v is None else float(v) for v in flat]).reshape(obj.shape)


def int_array(x, what: str) -> np.ndarray:
    """An int64 array of whole numbers (1.5 and 1e30 are refused, not truncated)."""
    a = float_array(x, what)
    bad = ~np.isfinite(a) | (a != np.round(a)) | (np.abs(a) >= 2.0**63)
    if bad.any():
        raise LoadError(f"{what} must hold integers, got {float(a[bad].ravel()[0])!r}")
    return a.astype(np.int64)


# the earlier names of what moved to the file layer and to calibration (resolved on first
# use: those modules build on this one)
_MOVED = {
    "read_measurements": "jaxgran.calibrate.files",
    "load_packing_file": "jaxgran.calibrate.files",
    "MAX_GENERATED_PARTICLES": "jaxgran.calibrate.files",
    "write_measurements": "jaxgran.io.measurements",
}
_stress_from_mapping = stress_from_mapping  # earlier private names
_stress_vector = stress_vector


def __getattr__(name: str):
    if name in _MOVED:
        return getattr(importlib.import_module(_MOVED[name]), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
