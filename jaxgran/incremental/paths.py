"""Load paths: lists of targets, each reached in a number of increments.

A target changes the control of some unknowns; what it does not name keeps its control and
holds its value (a prescribed motion stops, a load stays). Stresses are tension positive
(compression negative), as everywhere in jaxgran.

Periodic cells (:class:`CellTarget`): each entry ``E_ij = du_i/dX_j`` of the macroscopic
displacement gradient is either *strain-controlled* (``strain[(i, j)]`` an increment of
``E_ij`` over the target) or *stress-controlled* (``stress[(i, j)]`` the absolute
``sigma_ij`` reached at its end; it controls ``E_ji``, its work conjugate:
``V sigma_ji = sum_c f_i l_j = dW/dE_ij``). At the start every entry is strain-controlled
and held (no rotation of the cell, no strain), the fluctuations are free and one particle's
translation is pinned. Builders: :func:`isotropic`, :func:`biaxial` (2D), :func:`triaxial`
(3D) at constant lateral stress, :func:`simple_shear`.

Free packings (:class:`ParticleTarget`): ``motions[(particle, dof)]`` an increment of that
dof (dof 0..d-1 displacement, d.. rotation), ``loads[(particle, dof)]`` the absolute force
or moment at its end. At the start every dof is free and unloaded.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..conventions import dofs_per_particle
from ..errors import LoadError, OptionError
from .system import System

__all__ = [
    "CellTarget",
    "ParticleTarget",
    "Segment",
    "biaxial",
    "isotropic",
    "simple_shear",
    "triaxial",
]


@dataclasses.dataclass(frozen=True)
class CellTarget:
    """A target of a periodic cell (module docstring). ``steps`` increments."""

    strain: dict = dataclasses.field(default_factory=dict)
    stress: dict = dataclasses.field(default_factory=dict)
    steps: int = 10
    name: str = "target"


@dataclasses.dataclass(frozen=True)
class ParticleTarget:
    """A target of a free packing (module docstring). ``steps`` increments."""

    motions: dict = dataclasses.field(default_factory=dict)
    loads: dict = dataclasses.field(default_factory=dict)
    steps: int = 10
    name: str = "target"


@dataclasses.dataclass(frozen=True)
class Segment:
    """A target as arrays over the unknowns ``x`` of a :class:`~.system.System`:
    ``prescribed`` (size,) bool; ``dx`` the increments of prescribed entries; ``load`` the
    absolute end loads of free entries (NaN: hold the current value); ``steps``."""

    prescribed: np.ndarray
    dx: np.ndarray
    load: np.ndarray
    steps: int
    name: str


def _steps(steps) -> int:
    if not isinstance(steps, (int, np.integer)) or steps < 1:
        raise OptionError(f"steps must be a positive integer, got {steps!r}")
    return int(steps)


def isotropic(pressure=None, *, strain=None, d: int = 2, steps: int = 10) -> CellTarget:
    """Isotropic compression to ``pressure`` (sigma_ii = -pressure, stress control) or by a
    strain increment ``strain`` on every E_ii (negative compresses); shears held."""
    if (pressure is None) == (strain is None):
        raise OptionError("isotropic: give exactly one of pressure= or strain=")
    if pressure is not None:
        return CellTarget(stress={(i, i): -float(pressure) for i in range(d)}, steps=steps,
                          name="isotropic")  # fmt: skip
    return CellTarget(strain={(i, i): float(strain) for i in range(d)}, steps=steps,
                      name="isotropic")  # fmt: skip


def biaxial(axial_strain, lateral_stress, *, axis: int = 1, d: int = 2, steps: int = 10):
    """Compression along ``axis`` by the strain increment ``axial_strain`` (negative
    compresses) at constant lateral stress ``lateral_stress`` (sigma, tension positive: a
    confining pressure p is ``-p``); shears held."""
    if not 0 <= axis < d:
        raise OptionError(f"axis must be in 0..{d - 1}, got {axis}")
    lat = {(i, i): float(lateral_stress) for i in range(d) if i != axis}
    return CellTarget(strain={(axis, axis): float(axial_strain)}, stress=lat, steps=steps,
                      name="biaxial" if d == 2 else "triaxial")  # fmt: skip


def triaxial(axial_strain, lateral_stress, *, axis: int = 2, steps: int = 10):
    """:func:`biaxial` in 3D (axisymmetric triaxial compression)."""
    return biaxial(axial_strain, lateral_stress, axis=axis, d=3, steps=steps)


def simple_shear(gamma, *, d: int = 2, pressure=None, steps: int = 10) -> CellTarget:
    """Simple shear ``u_x = gamma y`` (E_01 increment ``gamma``); with ``pressure`` the
    normal stress sigma_11 is held at ``-pressure`` (else E_11 is held)."""
    stress = {} if pressure is None else {(1, 1): -float(pressure)}
    return CellTarget(strain={(0, 1): float(gamma)}, stress=stress, steps=steps,
                      name="simple_shear")  # fmt: skip


def _key(key, d: int, what: str) -> tuple[int, int]:
    try:
        i, j = (int(v) for v in key)
    except (TypeError, ValueError) as exc:
        raise LoadError(f"{what} key {key!r} is not a pair of integers") from exc
    return i, j


def _check_entry(i: int, j: int, d: int, what: str) -> None:
    if not (0 <= i < d and 0 <= j < d):
        raise LoadError(f"{what} entry ({i}, {j}) is outside the {d}x{d} tensor")


def initial_controls(system: System, pinned: int | None):
    """(prescribed, load) at the start of a path (module docstring)."""
    prescribed = np.zeros(system.size, bool)
    if system.periodic:
        prescribed[system.N * system.k :] = True
        prescribed[pinned * system.k : pinned * system.k + system.d] = True
    return prescribed, np.zeros(system.size)


def to_segment(system: System, target, prescribed_prev: np.ndarray) -> Segment:
    """The :class:`Segment` of a target, given the controls in force before it."""
    d, k, nq = system.d, dofs_per_particle(system.d), system.N * system.k
    prescribed = prescribed_prev.copy()
    dx = np.zeros(system.size)
    load = np.full(system.size, np.nan)
    if isinstance(target, CellTarget):
        if not system.periodic:
            raise LoadError("a CellTarget needs a periodic packing; use ParticleTarget")
        for key, v in target.strain.items():
            i, j = _key(key, d, "strain")
            _check_entry(i, j, d, "strain")
            prescribed[nq + i * d + j] = True
            dx[nq + i * d + j] = float(v)
        for key, v in target.stress.items():
            i, j = _key(key, d, "stress")
            _check_entry(i, j, d, "stress")
            idx = nq + j * d + i  # sigma_ij is conjugate to E_ji
            if key in target.strain or (j, i) in target.strain:
                raise LoadError(f"entry {key} is both strain- and stress-controlled")
            prescribed[idx] = False
            load[idx] = system.volume * float(v)
    elif isinstance(target, ParticleTarget):
        for what, table in (("motions", target.motions), ("loads", target.loads)):
            for key, v in table.items():
                p, c = _key(key, d, what)
                if not (0 <= p < system.N and 0 <= c < k):
                    raise LoadError(
                        f"{what} key {key}: particle must be in 0..{system.N - 1} and dof in "
                        f"0..{k - 1}"
                    )
                if what == "motions":
                    prescribed[p * k + c] = True
                    dx[p * k + c] = float(v)
                else:
                    if (p, c) in target.motions:
                        raise LoadError(f"dof {key} is both moved and loaded")
                    prescribed[p * k + c] = False
                    load[p * k + c] = float(v)
    else:
        raise OptionError(
            f"a path is a list of CellTarget or ParticleTarget, got {type(target).__name__}"
        )
    if not np.all(np.isfinite(dx)) or not np.all(np.isfinite(load[~np.isnan(load)])):
        raise LoadError(f"target {target.name!r} has a non-finite value")
    return Segment(prescribed, dx, load, _steps(target.steps), target.name)
