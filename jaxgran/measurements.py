"""Measurements for calibration: the data model and its file format (JSON and CSV).

Three kinds of measurement, one class each, one calibration route each
(:func:`jaxgran.calibrate.calibrate`): :class:`StrainCase` (route a: applied stress, measured
strains), :class:`DisplacementCase` (route b: known loads, measured particle motions) and
:class:`StressStrainCase` (route c: a specimen's stress-strain pair). The file format -- JSON
(``"format": "jaxgran-measurements", "version": 1``) and CSV, the stress forms, a sample -- is
described in ``docs/measurements.md``; ``jaxgran calibrate --example FILE.json`` writes a
sample file.

Reading: every failure is a :class:`~jaxgran.errors.ParseError` naming the file (and the line,
for CSV): bytes that are not UTF-8 (a BOM is accepted), a folder or other non-regular file,
invalid or too deeply nested JSON, ``NaN``/``Infinity`` or numbers beyond float64, entries of
the wrong type (a string where a number belongs, ``1.5`` where a particle index belongs),
infinite measured values. A generator may be asked for at most
:data:`MAX_GENERATED_PARTICLES` particles.
"""

from __future__ import annotations

import csv
import dataclasses
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np

from .conventions import float64, rotation_dim, strain_labels, strain_size, stress_labels
from .errors import LoadError, ParseError

__all__ = [
    "DisplacementCase",
    "Measurements",
    "StrainCase",
    "StressStrainCase",
    "TABLE1_ROWS",
    "conjugate_from_paper_table",
    "load_packing_file",
    "read_measurements",
    "write_measurements",
]

Route = Literal["strain", "displacement", "stress_strain"]


# --------------------------------------------------------------------------- stress vectors


def _table_factors(d: int) -> np.ndarray:
    """conj = factor * paper value, entry by entry in stress_labels order (0.5 on T_jji)."""
    out = []
    for lab in stress_labels(d):
        name, idx = lab.split("_")
        out.append(0.5 if name == "T" and idx[0] == idx[1] else 1.0)
    return np.asarray(out)


def conjugate_from_paper_table(values, d: int) -> np.ndarray:
    """The conjugate stress vector (n,) from the paper's values in jaxgran's order
    (:func:`jaxgran.conventions.stress_labels`): ``T_jji`` entries are halved."""
    v = np.asarray(values, dtype=np.float64)
    if v.shape != (strain_size(d),):
        raise LoadError(f"a stress table in {d}D has {strain_size(d)} entries, got shape {v.shape}")
    return v * _table_factors(d)


@float64
def _stress_vector(stress, d: int, *, what: str = "stress") -> np.ndarray:
    """(n,) conjugate vector from StressMeasures, a conjugate array, or a dict (see module)."""
    n = strain_size(d)
    if hasattr(stress, "sigma") and hasattr(stress, "T") and hasattr(stress, "M"):
        from .stress import paper_to_conjugate

        return np.asarray(paper_to_conjugate(stress), dtype=np.float64)
    if isinstance(stress, Mapping):
        return _stress_from_mapping(stress, d, what=what)[0]
    v = np.asarray(stress, dtype=np.float64)
    if v.shape != (n,):
        raise LoadError(
            f"{what}: a conjugate stress vector in {d}D has shape ({n},), got {v.shape}"
        )
    return v


@float64
def _stress_from_mapping(m: Mapping, d: int, *, what: str, missing: float = 0.0):
    """(values (n,), std (n,) | None, weight (n,) | None) from a JSON stress mapping."""
    n = strain_size(d)
    labels = stress_labels(d)
    factors = _table_factors(d)
    m = dict(m)
    scale = _number(m.pop("scale", 1.0), f"{what}.scale")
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
        from .stress import StressMeasures, paper_to_conjugate

        try:
            sm = StressMeasures(
                sigma=np.asarray(m.pop("sigma"), dtype=np.float64),
                T=np.asarray(m.pop("T"), dtype=np.float64),
                M=np.asarray(m.pop("M"), dtype=np.float64),
            )
            vals = np.asarray(paper_to_conjugate(sm), dtype=np.float64)
        except (KeyError, ValueError, TypeError, IndexError) as exc:
            raise LoadError(f"{what}: sigma, T and M tensors expected: {exc}") from exc
        conj_factor = factors
    else:
        vals = np.full(n, missing)
        for k in list(m):
            i = _stress_label_index(k, labels)
            if i is not None:
                vals[i] = _number(m.pop(k), f"{what}.{k}") * factors[i]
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
                arr[labels.index(k)] = _number(v, f"{what}.{name}.{k}")
        else:
            arr = np.broadcast_to(_as_floats(x, f"{what}.{name}"), (n,)).copy()
        return arr

    std_a = per_entry(std, "std")
    if std_a is not None:
        std_a = std_a * conj_factor * scale
    return vals * scale, std_a, per_entry(weight, "weight")


TABLE1_ROWS = (
    "sigma_xx", "sigma_yx", "sigma_xy", "sigma_yy", "M_xz", "M_yz",
    "T_xxx", "T_xyx", "T_yyx", "T_xxy", "T_xyy", "T_yyy",
)  # fmt: skip
"""The order in which the paper's Table 1 prints the 2D stress measures."""


def _stress_label_index(label: str, labels: Sequence[str]) -> int | None:
    """Position of a paper stress label in ``labels``; ``T_ijk`` also matches ``T_jik``."""
    if label in labels:
        return labels.index(label)
    name, _, idx = label.partition("_")
    if name == "T" and len(idx) == 3:
        alt = f"T_{idx[1]}{idx[0]}{idx[2]}"
        if alt in labels:
            return labels.index(alt)
    return None


def _as_floats(x, what: str) -> np.ndarray:
    """Floats from an array or from (nested) lists of numbers and nulls (NaN); a string or
    another object where a number belongs is a LoadError."""
    if isinstance(x, np.ndarray | np.number | int | float) and not isinstance(x, bool):
        try:
            return np.asarray(x, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise LoadError(f"{what}: not numbers: {exc}") from None
    return _float_array(x, what)


def _vector(x, n: int, *, what: str) -> np.ndarray:
    arr = _as_floats(x, what)
    if arr.shape != (n,):
        raise LoadError(f"{what}: expected {n} numbers, got shape {arr.shape}")
    return arr


def _strain_vector(x, d: int, *, what: str, fill=np.nan) -> np.ndarray:
    """(n,) strain vector from an array (NaN = unmeasured) or a ``{label: value}`` mapping."""
    n = strain_size(d)
    labels = strain_labels(d)
    if isinstance(x, Mapping):
        out = np.full(n, fill)
        for k, v in x.items():
            if k not in labels:
                raise LoadError(f"{what}: unknown strain label {k!r}; labels are {list(labels)}")
            out[labels.index(k)] = np.nan if v is None else _number(v, f"{what}.{k}")
        return out
    return _vector(x if not isinstance(x, np.ndarray) else x.astype(float), n, what=what)


def _per_entry(x, shape: tuple[int, ...], *, what: str, labels=None) -> np.ndarray | None:
    if x is None:
        return None
    if isinstance(x, Mapping):
        if labels is None:
            raise LoadError(f"{what}: a mapping is not accepted here")
        arr = np.full(shape, np.nan)
        for k, v in x.items():
            if k not in labels:
                raise LoadError(f"{what}: unknown label {k!r}")
            arr[labels.index(k)] = _number(v, f"{what}.{k}")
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
            stress=_stress_vector(stress, d, what=f"case {name!r} stress"),
            strain=_strain_vector(strain, d, what=f"case {name!r} strain"),
            std=_per_entry(std, (n,), what=f"case {name!r} std", labels=labels),
            weight=_per_entry(weight, (n,), what=f"case {name!r} weight", labels=labels),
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


# --------------------------------------------------------------------------- packing spec


def load_packing_file(path: str | Path):
    """Read a packing file with :mod:`jaxgran.io` (``load_any`` if present, else the native
    ``.npz``/``.json`` reader)."""
    try:
        from .io import load_any
    except ImportError:
        from .io.native import load_packing as load_any
    return load_any(str(path))


MAX_GENERATED_PARTICLES = 20_000
"""The most particles a measurement file may ask a generator for (``"generate"``): a larger
``n`` is refused before anything is generated (a few bytes must not exhaust memory)."""


def _spec_int(spec: dict, key: str, path, line) -> int:
    v = spec.pop(key, None)
    if v is None:
        raise ParseError(f"packing generator: {key!r} is missing", path=path, line=line)
    if isinstance(v, bool) or not isinstance(v, int | float) or v != int(v) or v < 1:
        raise ParseError(
            f"packing generator: {key!r} must be a positive integer, got {v!r}",
            path=path,
            line=line,
        )
    return int(v)


def _spec_number(spec: dict, key: str, path, line) -> float:
    v = spec.pop(key, None)
    if isinstance(v, bool) or not isinstance(v, int | float) or not np.isfinite(v) or v <= 0:
        raise ParseError(
            f"packing generator: {key!r} must be a positive number, got {v!r}",
            path=path,
            line=line,
        )
    return float(v)


def _generated_packing(spec: dict, path, line) -> Any:
    from . import packings as gen_mod
    from .errors import JaxgranError

    kind = spec.pop("generate")
    fn = getattr(gen_mod, kind, None) if isinstance(kind, str) and kind.isidentifier() else None
    if fn is None or kind.startswith("_") or not callable(fn):
        raise ParseError(f"unknown packing generator {kind!r}", path=path, line=line)
    n = _spec_int(spec, "n", path, line)
    if n > MAX_GENERATED_PARTICLES:
        raise ParseError(
            f"packing generator: n = {n} particles asked; a measurement file may generate at "
            f"most {MAX_GENERATED_PARTICLES} (jaxgran.measurements.MAX_GENERATED_PARTICLES)",
            path=path,
            line=line,
        )
    radius = _spec_number(spec, "radius", path, line)
    try:
        return fn(n, radius, **spec).packing
    except (JaxgranError, TypeError, ValueError, AttributeError, ArithmeticError) as exc:
        raise ParseError(f"generator {kind!r}: {exc}", path=path, line=line) from exc


def _packing_from_spec(spec: Mapping, base: Path, path, line: int | None = None) -> Any:
    if not isinstance(spec, Mapping):
        raise ParseError(
            f"'packing' must be an object ('file', 'generate' or 'positions'), got {spec!r:.60}",
            path=path,
            line=line,
        )
    spec = dict(spec)
    if "file" in spec:
        if not isinstance(spec["file"], str) or not spec["file"]:
            raise ParseError(
                f"packing file must be a path, got {spec['file']!r}", path=path, line=line
            )
        f = Path(spec["file"])
        if not f.is_absolute():
            f = base / f
        return load_packing_file(f)
    if "generate" in spec:
        return _generated_packing(spec, path, line)
    if "positions" in spec:
        from .errors import JaxgranError
        from .packing import Packing

        try:
            contacts = spec.get("contacts")
            return Packing.from_arrays(
                _float_array(spec["positions"], "packing.positions"),
                _float_array(spec.get("radii"), "packing.radii"),
                None if contacts is None else _int_array(contacts, "packing.contacts"),
                volume=spec.get("volume"),
                origin=spec.get("origin"),
                gap_tolerance=_number(spec.get("gap_tolerance", 0.0), "packing.gap_tolerance"),
            )
        except (JaxgranError, TypeError, ValueError) as exc:
            raise ParseError(f"packing: {exc}", path=path, line=line) from exc
    raise ParseError("packing: give 'file', 'generate' or 'positions'", path=path, line=line)


def _number(x, what: str) -> float:
    """A finite number (not a string, not a bool) or LoadError."""
    if isinstance(x, bool) or not isinstance(x, int | float | np.number) or not np.isfinite(x):
        raise LoadError(f"{what} must be a finite number, got {x!r:.60}")
    return float(x)


def _float_array(x, what: str) -> np.ndarray:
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


def _int_array(x, what: str) -> np.ndarray:
    """An int64 array of whole numbers (1.5 and 1e30 are refused, not truncated)."""
    a = _float_array(x, what)
    bad = ~np.isfinite(a) | (a != np.round(a)) | (np.abs(a) >= 2.0**63)
    if bad.any():
        raise LoadError(f"{what} must hold integers, got {float(a[bad].ravel()[0])!r}")
    return a.astype(np.int64)


# --------------------------------------------------------------------------- JSON


def _case_from_json(c: Mapping, i: int, packing, d: int, path) -> Case:
    if not isinstance(c, Mapping):
        raise ParseError(f"case {i} must be an object, got {c!r:.60}", path=path)
    name = str(c.get("name", f"case {i}"))
    route = c.get("route")
    if route is None:
        route = "displacement" if "observed" in c else "stress_strain" if "block" in c else "strain"
    where = f"case {name!r}"
    try:
        if route == "strain":
            st = c["strain"]
            scale = _number(st.get("scale", 1.0), f"{where} strain.scale")
            strain = _strain_vector(st["values"], d, what=f"{where} strain") * scale
            std = _per_entry(
                st.get("std"), (strain_size(d),), what=f"{where} std", labels=strain_labels(d)
            )
            weight = _per_entry(
                st.get("weight"), (strain_size(d),), what=f"{where} weight", labels=strain_labels(d)
            )
            stress = _stress_from_mapping(c["stress"], d, what=f"{where} stress")[0]
            return StrainCase(
                stress=stress,
                strain=strain,
                std=None if std is None else std * scale,
                weight=weight,
                name=name,
            )
        if route == "stress_strain":
            block = c.get("block", "full")
            st = c["strain"]
            scale = _number(st.get("scale", 1.0), f"{where} strain.scale")
            strain = _strain_vector(st["values"], d, what=f"{where} strain", fill=0.0) * scale
            vals, std, weight = _stress_from_mapping(
                c["stress"], d, what=f"{where} stress", missing=np.nan
            )
            if block == "A":
                k = d * d
                vals, std, weight = (None if a is None else a[:k] for a in (vals, std, weight))
                strain = strain[:k]
            return StressStrainCase(
                strain=strain, stress=vals, std=std, weight=weight, block=block, name=name
            )
        if route == "displacement":
            if packing is None:
                raise ParseError(f"{where}: a displacement case needs the packing", path=path)
            N = packing.num_particles
            r = rotation_dim(d)
            loads = c.get("loads", {})
            if "stress" in loads:
                from .loads import loads_for_stress

                target = _stress_from_mapping(loads["stress"], d, what=f"{where} loads.stress")[0]
                lf = loads_for_stress(packing, target, moments=True, vector="conjugate")
                forces, moments = np.asarray(lf.forces), np.asarray(lf.moments)
            else:
                forces = _sparse_rows(loads.get("forces", []), N, d, what=f"{where} loads.forces")
                moments = _sparse_rows(
                    loads.get("moments", []), N, r, what=f"{where} loads.moments"
                )
            ob = c["observed"]
            if not isinstance(ob, Mapping):
                raise LoadError(f"{where}: 'observed' must be an object")
            parts = (
                _int_array(ob["particles"], f"{where} observed.particles")
                if "particles" in ob
                else np.arange(N)
            )
            if parts.ndim != 1:
                raise LoadError(f"{where}: observed.particles must be a list of integers")
            scale = _number(ob.get("scale", 1.0), f"{where} observed.scale")

            def arr(key, k):
                v = ob.get(key)
                if v is None:
                    return None
                a = _float_array(v, f"{where} observed.{key}")
                if a.shape != (len(parts), k):
                    raise ParseError(
                        f"{where}: observed.{key} must have shape ({len(parts)}, {k})", path=path
                    )
                return a * scale

            def sc(key):
                v = ob.get(key)
                return None if v is None else _float_array(v, f"{where} observed.{key}") * scale

            return DisplacementCase(
                forces=forces,
                moments=moments,
                particles=parts,
                u=arr("u", d),
                omega=arr("omega", r),
                std_u=sc("std_u"),
                std_omega=sc("std_omega"),
                weight_u=ob.get("weight_u"),
                weight_omega=ob.get("weight_omega"),
                frame=c.get("frame", "reference"),
                name=name,
            )
    except LoadError as exc:
        raise ParseError(str(exc), path=path) from exc
    except KeyError as exc:
        raise ParseError(f"{where}: missing entry {exc}", path=path) from exc
    except (TypeError, ValueError, AttributeError) as exc:
        raise ParseError(f"{where}: malformed entry: {exc}", path=path) from exc
    raise ParseError(f"{where}: unknown route {route!r:.40}", path=path)


def _sparse_rows(rows, N: int, k: int, *, what: str) -> np.ndarray:
    out = np.zeros((N, k))
    for j, row in enumerate(rows):
        if not isinstance(row, list | tuple) or len(row) != k + 1:
            raise LoadError(f"{what}: row {j} must be [particle, {k} components], got {row!r:.60}")
        p = int(_int_array([row[0]], f"{what}: row {j}: the particle")[0])
        if not 0 <= p < N:
            raise LoadError(f"{what}: row {j}: particle {p} out of range 0..{N - 1}")
        vals = _float_array(list(row[1:]), f"{what}: row {j}")
        if not np.isfinite(vals).all():
            raise LoadError(f"{what}: row {j}: loads must be finite numbers")
        out[p] += vals
    return out


def _read_json(path: Path, packing) -> Measurements:
    from .io._common import read_json

    doc = read_json(path)
    if (
        not isinstance(doc, dict)
        or doc.get("format", "jaxgran-measurements") != "jaxgran-measurements"
    ):
        raise ParseError('not a jaxgran-measurements file ("format" key)', path=path)
    version = doc.get("version", 1)
    if isinstance(version, bool) or version != 1:
        raise ParseError(f"unsupported version {version!r:.40} (this reader reads 1)", path=path)
    source = doc.get("packing")
    if packing is None and source is not None:
        packing = _packing_from_spec(source, path.parent, path)
    cases_doc = doc.get("cases")
    if not isinstance(cases_doc, list):
        raise ParseError(f"'cases' must be a list of cases, got {cases_doc!r:.40}", path=path)
    if not cases_doc:
        raise ParseError("no cases", path=path)
    for i, c in enumerate(cases_doc):
        if not isinstance(c, Mapping):
            raise ParseError(f"case {i} must be an object, got {c!r:.60}", path=path)
    d = packing.dim if packing is not None else _json_dim(cases_doc)
    cases = tuple(_case_from_json(c, i, packing, d, path) for i, c in enumerate(cases_doc))
    return Measurements(
        cases=cases,
        packing=packing,
        packing_source=source,
        description=str(doc.get("description", "")),
        path=str(path),
    )


def _json_dim(cases) -> int:
    for c in cases:
        for key in ("stress", "strain"):
            v = c.get(key, {})
            for sub in ("table", "conjugate", "values"):
                x = v.get(sub) if isinstance(v, Mapping) else None
                if isinstance(x, list) and len(x) in (12, 36):
                    return 2 if len(x) == 12 else 3
                if isinstance(x, Mapping) and any(
                    k.endswith("z") and k.startswith("eps") for k in x
                ):
                    return 3
    return 2


# --------------------------------------------------------------------------- CSV

_CSV_HEADER = ["case", "route", "quantity", "particle", "component", "value", "std"]


def _read_csv(path: Path, packing) -> Measurements:
    from .io._common import read_text

    lines = read_text(path).split("\n")  # physical lines (str.splitlines also splits at \x85)
    source, source_line = None, None
    body = []
    for lineno, line in enumerate(lines, start=1):
        s = line.strip()
        if s.startswith("#"):
            key, _, rest = s[1:].partition(":")
            key = key.strip().lower()
            if key == "packing":
                source, source_line = {"file": rest.strip()}, lineno
            elif key == "generate":
                toks = rest.split()
                if not toks:
                    raise ParseError("'# generate:' needs a generator name", path=path, line=lineno)
                source, source_line = {"generate": toks[0]}, lineno
                for t in toks[1:]:
                    k, _, v = t.partition("=")
                    try:
                        source[k] = json.loads(v)
                    except json.JSONDecodeError:
                        source[k] = v
            continue
        if s:
            body.append((lineno, line))
    if not body:
        raise ParseError("empty CSV", path=path)
    header = [h.strip() for h in next(csv.reader([body[0][1]]))]
    if header[: len(_CSV_HEADER) - 1] != _CSV_HEADER[:-1]:
        raise ParseError(f"CSV header must be {','.join(_CSV_HEADER)}", path=path, line=body[0][0])
    if packing is None and source is not None:
        packing = _packing_from_spec(source, path.parent, path, source_line)
    groups: dict[str, dict] = {}
    order: list[str] = []
    for lineno, line in body[1:]:
        row = [x.strip() for x in next(csv.reader([line]))]
        row += [""] * (len(_CSV_HEADER) - len(row))
        case, route, qty, part, comp, val, std = row[:7]
        value, sd, pi = _csv_numbers(val, std, part, path, lineno)
        if case not in groups:
            groups[case] = {"route": route, "rows": []}
            order.append(case)
        elif groups[case]["route"] != route:
            raise ParseError(f"case {case!r} has two routes", path=path, line=lineno)
        groups[case]["rows"].append((lineno, qty, pi, comp, value, sd))
    d = (
        packing.dim
        if packing is not None
        else (
            3
            if any(
                r[3].endswith("z") or r[3] == "z"
                for g in groups.values()
                for r in g["rows"]
                if r[1] != "stress"
            )
            else 2
        )
    )
    cases = tuple(_case_from_csv(name, groups[name], packing, d, path) for name in order)
    return Measurements(cases=cases, packing=packing, packing_source=source, path=str(path))


def _csv_numbers(val: str, std: str, part: str, path, lineno: int):
    """(value, std or None, particle or None) of a CSV row; ParseError naming the line for a
    token that is not a finite number (NaN and infinities included) or not an integer."""
    try:
        value = float(val)
        sd = float(std) if std else None
        pi = int(part) if part else None
    except ValueError as exc:
        raise ParseError(f"bad number: {exc}", path=path, line=lineno) from exc
    if not np.isfinite(value) or (sd is not None and not np.isfinite(sd)):
        raise ParseError(
            f"value {val!r} and std {std!r} must be finite numbers (leave a missing std empty, "
            "and leave out a quantity that was not measured)",
            path=path,
            line=lineno,
        )
    return value, sd, pi


def _case_from_csv(name: str, g: dict, packing, d: int, path) -> Case:
    route, _, option = g["route"].partition(":")
    n = strain_size(d)
    slabels, elabels = stress_labels(d), strain_labels(d)
    factors = _table_factors(d)
    r = rotation_dim(d)
    ax = "xyz"
    if route in ("strain", "stress_strain"):
        stress = np.full(n, np.nan)
        stress_std = np.full(n, np.nan)
        strain = np.full(n, np.nan)
        strain_std = np.full(n, np.nan)
        for lineno, qty, _, comp, value, sd in g["rows"]:
            if qty == "stress":
                i = _stress_label_index(comp, slabels)
                if i is None:
                    raise ParseError(f"unknown stress label {comp!r}", path=path, line=lineno)
                stress[i] = value * factors[i]
                stress_std[i] = np.nan if sd is None else sd * factors[i]
            elif qty == "strain":
                if comp not in elabels:
                    raise ParseError(f"unknown strain label {comp!r}", path=path, line=lineno)
                i = elabels.index(comp)
                strain[i] = value
                strain_std[i] = np.nan if sd is None else sd
            else:
                raise ParseError(
                    f"quantity {qty!r} does not belong to route {route!r}", path=path, line=lineno
                )
        try:
            if route == "strain":
                std = strain_std if np.isfinite(strain_std[np.isfinite(strain)]).all() else None
                return StrainCase(
                    stress=np.nan_to_num(stress, nan=0.0), strain=strain, std=std, name=name
                )
            block = option or "full"
            std = stress_std if np.isfinite(stress_std[np.isfinite(stress)]).all() else None
            strain = np.nan_to_num(strain, nan=0.0)
            if block == "A":
                return StressStrainCase(
                    strain=strain[: d * d],
                    stress=stress[: d * d],
                    std=None if std is None else std[: d * d],
                    block="A",
                    name=name,
                )
            return StressStrainCase(strain=strain, stress=stress, std=std, block="full", name=name)
        except LoadError as exc:
            raise ParseError(str(exc), path=path) from exc
    if route == "displacement":
        if packing is None:
            raise ParseError(f"case {name!r}: a displacement case needs the packing", path=path)
        N = packing.num_particles
        forces, moments = np.zeros((N, d)), np.zeros((N, r))
        obs: dict[int, dict] = {}
        for lineno, qty, pi, comp, value, sd in g["rows"]:
            if pi is None or not 0 <= pi < N:
                raise ParseError(
                    f"particle index {pi} out of range 0..{N - 1}", path=path, line=lineno
                )
            if comp not in ax[:d] and not (qty in ("moment", "omega") and comp in ax):
                raise ParseError(f"bad component {comp!r}", path=path, line=lineno)
            k = ax.index(comp)
            if qty in ("moment", "omega"):
                k = 0 if d == 2 else k
            if qty == "force":
                forces[pi, k] += value
            elif qty == "moment":
                moments[pi, k] += value
            elif qty in ("u", "omega"):
                o = obs.setdefault(
                    pi,
                    {
                        "u": np.full(d, np.nan),
                        "omega": np.full(r, np.nan),
                        "su": np.full(d, np.nan),
                        "sw": np.full(r, np.nan),
                    },
                )
                o[qty][k] = value
                o["su" if qty == "u" else "sw"][k] = np.nan if sd is None else sd
            else:
                raise ParseError(
                    f"quantity {qty!r} does not belong to route displacement",
                    path=path,
                    line=lineno,
                )
        parts = np.asarray(sorted(obs), dtype=np.int64)
        u = np.stack([obs[p]["u"] for p in parts]) if len(parts) else np.zeros((0, d))
        w = np.stack([obs[p]["omega"] for p in parts]) if len(parts) else np.zeros((0, r))
        su = np.stack([obs[p]["su"] for p in parts]) if len(parts) else None
        sw = np.stack([obs[p]["sw"] for p in parts]) if len(parts) else None
        has_w = np.isfinite(w).any()
        std_u = su if su is not None and np.isfinite(su[np.isfinite(u)]).all() else None
        std_w = sw if sw is not None and has_w and np.isfinite(sw[np.isfinite(w)]).all() else None
        try:
            return DisplacementCase(
                forces=forces,
                moments=moments,
                particles=parts,
                u=u if np.isfinite(u).any() else None,
                omega=w if has_w else None,
                std_u=std_u,
                std_omega=std_w,
                frame="free" if option == "free" else "reference",
                name=name,
            )
        except LoadError as exc:
            raise ParseError(str(exc), path=path) from exc
    raise ParseError(f"case {name!r}: unknown route {g['route']!r}", path=path)


# --------------------------------------------------------------------------- public


@float64
def read_measurements(path: str | Path, *, packing=None) -> Measurements:
    """Read a measurement file (``.json`` or ``.csv``; see the module docstring).

    ``packing`` overrides the packing the file names (and is needed when it names none
    and a case is a displacement case). Raises :class:`jaxgran.errors.ParseError` naming the
    file (and line, for CSV) on malformed input."""
    path = Path(path)
    if path.suffix.lower() == ".csv":
        return _read_csv(path, packing)
    return _read_json(path, packing)


def _nan_list(a) -> list:
    a = np.asarray(a, dtype=np.float64)
    return (
        [None if not np.isfinite(x) else float(x) for x in a.ravel()]
        if a.ndim <= 1
        else [_nan_list(row) for row in a]
    )


def write_measurements(
    cases: Sequence[Case],
    path: str | Path,
    *,
    packing_source: dict | None = None,
    description: str = "",
    overwrite: bool = False,
) -> Path:
    """Write cases as a JSON measurement file that :func:`read_measurements` reads back.

    ``packing_source`` is the ``"packing"`` entry (e.g. ``{"file": "packing.npz"}`` or a
    generator spec). Refuses to replace an existing file unless ``overwrite``."""
    from .errors import OutputExistsError

    path = Path(path)
    if path.exists() and not overwrite:
        raise OutputExistsError(f"{path} exists; pass overwrite=True to replace it")
    docs = []
    for c in cases:
        if isinstance(c, StrainCase):
            e = {"values": _nan_list(c.strain)}
            if c.std is not None:
                e["std"] = _nan_list(c.std)
            if c.weight is not None:
                e["weight"] = _nan_list(c.weight)
            docs.append(
                {
                    "name": c.name,
                    "route": "strain",
                    "stress": {"conjugate": _nan_list(c.stress)},
                    "strain": e,
                }
            )
        elif isinstance(c, StressStrainCase):
            k = len(c.stress)
            strain = np.zeros(12 if k in (4, 12) else 36)
            strain[: len(c.strain)] = c.strain
            s: dict = {
                "conjugate": _nan_list(np.concatenate([c.stress, np.full(len(strain) - k, np.nan)]))
            }
            for fld in ("std", "weight"):
                v = getattr(c, fld)
                if v is not None:
                    s[fld] = _nan_list(np.concatenate([v, np.full(len(strain) - k, np.nan)]))
            docs.append(
                {
                    "name": c.name,
                    "route": "stress_strain",
                    "block": c.block,
                    "strain": {"values": _nan_list(strain)},
                    "stress": s,
                }
            )
        elif isinstance(c, DisplacementCase):
            f = np.asarray(c.forces)
            m = np.asarray(c.moments)
            nzf = np.flatnonzero(np.abs(f).sum(1))
            nzm = np.flatnonzero(np.abs(m).sum(1))
            ob: dict = {"particles": np.asarray(c.particles).tolist()}
            for key in ("u", "omega"):
                if getattr(c, key) is not None:
                    ob[key] = _nan_list(getattr(c, key))
            for key in ("std_u", "std_omega", "weight_u", "weight_omega"):
                v = getattr(c, key)
                if v is not None:
                    ob[key] = np.asarray(v, float).tolist()
            docs.append(
                {
                    "name": c.name,
                    "route": "displacement",
                    "frame": c.frame,
                    "loads": {
                        "forces": [[int(i), *map(float, f[i])] for i in nzf],
                        "moments": [[int(i), *map(float, m[i])] for i in nzm],
                    },
                    "observed": ob,
                }
            )
        else:
            raise LoadError(f"cannot write {type(c).__name__}")
    doc = {"format": "jaxgran-measurements", "version": 1, "description": description}
    if packing_source is not None:
        doc["packing"] = packing_source
    doc["cases"] = docs
    text = json.dumps(doc, indent=1)
    try:
        from .io.atomic import atomic_write

        atomic_write(path, text, overwrite=True)
    except ImportError:
        _atomic_write_text(path, text)
    return path


def _atomic_write_text(path: Path, text: str) -> None:
    import os
    import tempfile

    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        with os.fdopen(fd, "w") as fh:
            fh.write(text)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
