"""Generators of periodic packings (re-exported by :mod:`jaxgran.periodic`): the lattices
(thin wrappers of :mod:`jaxgran.packings.lattices` with ``periodic=True``, and the
one-particle primitive hexagonal cell), a jittered hexagonal lattice, and soft-sphere
jamming (:func:`jam`, :func:`random_jammed`, :mod:`jaxgran.packings.jam`'s FIRE)."""

from __future__ import annotations

import dataclasses
from concurrent.futures import ThreadPoolExecutor
from typing import Literal

import numpy as np

from .contact_detection import ContactPointRule, _check_cell, detect_periodic_contacts
from .conventions import check_dim, float64
from .errors import ConvergenceError, OptionError, PackingError
from .packings import newton_tail, periodic_fire
from .packings.jam import SoftSpheres, fire
from .packings.lattices import fcc, hexagonal_disks, simple_cubic, square_disks
from .packings.rattlers import remove_rattlers as _remove_rattlers
from .periodic_packing import PeriodicPacking

__all__ = [
    "JamResult",
    "cubic_lattice",
    "hexagonal_lattice",
    "jam",
    "jittered_hexagonal",
    "random_jammed",
    "remove_rattlers",
    "square_lattice",
]


@float64(transformable=False)
def hexagonal_lattice(
    nx: int = 1,
    ny: int = 1,
    radius: float = 0.5,
    *,
    primitive: bool = False,
    gap_tolerance: float | None = None,
) -> PeriodicPacking:
    """Periodic 2D triangular (hexagonal close-packed) lattice of touching equal disks.

    Spacing ``a = 2 radius``. ``primitive=False``: a rectangular cell of ``nx`` by ``ny``
    units of size ``a x a sqrt(3)``, two particles a unit (2 nx ny particles, all
    equivalent). ``primitive=True``: one particle in the oblique primitive cell
    ``[[a, 0], [a/2, a sqrt(3)/2]]`` (its three contacts are with its own images).
    Contacts: the six nearest neighbours (gap tolerance ``1e-6 a`` by default). The
    rectangular cell is :func:`jaxgran.packings.hexagonal_disks` with ``periodic=True``
    (``nx`` by ``2 ny`` rows of disks)."""
    a = 2.0 * radius
    tol = 1e-6 * a if gap_tolerance is None else gap_tolerance
    if primitive:
        cell = np.array([[a, 0.0], [0.5 * a, 0.5 * np.sqrt(3.0) * a]])
        return PeriodicPacking.from_arrays(np.zeros((1, 2)), radius, cell, gap_tolerance=tol)
    _check_counts(nx, ny)
    return hexagonal_disks(int(nx), 2 * int(ny), radius, periodic=True, gap_tolerance=tol)


def _unit_order(nx: int, ny: int) -> np.ndarray:
    """The sites of :func:`hexagonal_lattice` (rows of :func:`jaxgran.packings.hexagonal_disks`)
    in the order of its rectangular units: the ``(i, j)`` corner sites (i slowest), then the
    ``(i, j)`` centred ones -- the order :func:`jittered_hexagonal` draws its perturbations in."""
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    corner = (2 * j * nx + i).ravel()  # row 2j, column i
    centre = ((2 * j + 1) * nx + i).ravel()  # row 2j + 1
    return np.concatenate([corner, centre])


@float64(transformable=False)
def square_lattice(nx: int = 1, ny: int = 1, radius: float = 0.5) -> PeriodicPacking:
    """Periodic 2D square lattice of touching equal disks, spacing ``a = 2 radius``, in an
    ``nx a x ny a`` box (nx ny particles; 4 contacts each, none diagonal).

    A thin wrapper of :func:`jaxgran.packings.square_disks` with ``periodic=True``."""
    _check_counts(nx, ny)
    return square_disks(
        int(nx), int(ny), radius, periodic=True, gap_tolerance=1e-6 * (2.0 * radius)
    )


@float64(transformable=False)
def cubic_lattice(
    n: int = 1, radius: float = 0.5, *, kind: Literal["simple", "fcc"] = "simple"
) -> PeriodicPacking:
    """Periodic 3D lattice of touching equal spheres in an ``n x n x n`` block of cubic cells.

    ``kind="simple"``: spacing ``a = 2 radius``, one sphere a cube, 6 neighbours (a thin
    wrapper of :func:`jaxgran.packings.simple_cubic` with ``periodic=True``).
    ``kind="fcc"``: cube side ``a = 2 sqrt(2) radius``, four spheres a cube, 12 neighbours
    (a thin wrapper of :func:`jaxgran.packings.fcc` with ``periodic=True``)."""
    _check_counts(n, n)
    if kind == "simple":
        n = int(n)
        return simple_cubic(n, n, n, radius, periodic=True, gap_tolerance=1e-6 * radius)
    if kind != "fcc":
        raise PackingError(f"unknown cubic lattice kind {kind!r}: use 'simple' or 'fcc'")
    n = int(n)
    return fcc(n, n, n, radius, periodic=True, gap_tolerance=1e-6 * radius)


def _check_counts(*counts: int) -> None:
    for c in counts:
        if int(c) != c or c < 1:
            raise PackingError(f"lattice repeat counts must be positive integers, got {c}")


@float64(transformable=False)
def jittered_hexagonal(
    nx: int,
    ny: int,
    radius: float = 0.5,
    *,
    jitter: float = 0.0,
    polydispersity: float = 0.0,
    gap_tolerance: float | None = None,
    seed: int = 0,
) -> PeriodicPacking:
    """A hexagonal lattice (rectangular cell, 2 nx ny disks) with random perturbations.

    Each center moves by a uniform random vector of length up to ``jitter * a``
    (``a = 2 radius``); each radius is scaled by a uniform factor in
    ``[1 - polydispersity, 1]`` (so no new overlaps appear). Contacts: pairs whose gap is at
    most ``gap_tolerance`` (default ``2 jitter a + polydispersity a + 1e-6 a``, which keeps
    the six lattice neighbours of every disk when the perturbations are small).
    Deterministic by ``seed``."""
    lat = hexagonal_lattice(nx, ny, radius)
    rng = np.random.default_rng(seed)
    a = 2.0 * radius
    pos = np.asarray(lat.positions)[_unit_order(int(nx), int(ny))]
    ang = rng.uniform(0.0, 2.0 * np.pi, len(pos))
    rr = jitter * a * np.sqrt(rng.uniform(0.0, 1.0, len(pos)))
    pos = pos + rr[:, None] * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    rad = radius * (1.0 - polydispersity * rng.uniform(0.0, 1.0, len(pos)))
    tol = (2.0 * jitter + polydispersity + 1e-6) * a if gap_tolerance is None else gap_tolerance
    return PeriodicPacking.from_arrays(pos, rad, np.asarray(lat.cell), gap_tolerance=tol)


_JAM_SKIN = 0.8
_JAM_METHODS = ("fire", "fast", "newton")


@dataclasses.dataclass(frozen=True)
class JamResult:
    """What :func:`jam` and :func:`random_jammed` return.

    packing: the relaxed periodic packing (contacts: overlapping pairs, rattlers' contacts
    removed if asked); energy: final harmonic energy; max_force: largest residual force
    component; steps: FIRE steps taken; rattlers: particles left without contacts;
    pressure: ``-(1/(d V)) sum_c l . f`` with the soft-sphere forces (positive in compression);
    energy_scale: the ``eps`` of the harmonic potential ``U(r) = eps/2 (1 - r/sigma)^2``;
    newton_iterations: Newton steps of ``method="newton"``'s tail (0 for the others)."""

    packing: PeriodicPacking
    energy: float
    max_force: float
    steps: int
    rattlers: np.ndarray
    pressure: float
    energy_scale: float
    newton_iterations: int = 0

    def describe(self) -> str:
        p = self.packing
        return (
            f"{p.num_particles} particles, {p.num_contacts} contacts (z = "
            f"{p.coordination_number():.3f}), phi = {p.packing_fraction():.4f}, "
            f"{len(self.rattlers)} rattlers, pressure {self.pressure:.3g}, energy "
            f"{self.energy:.3g}, max force {self.max_force:.2g} after {self.steps} FIRE steps"
            + (f" and {self.newton_iterations} Newton steps" if self.newton_iterations else "")
        )


def remove_rattlers(packing: PeriodicPacking, min_contacts: int | None = None) -> PeriodicPacking:
    """Drop, repeatedly, the contacts of particles with fewer than ``min_contacts``
    (default d + 1, the frictionless stability minimum) contacts. The particles stay.

    A thin wrapper of :func:`jaxgran.packings.rattlers.remove_rattlers` (which returns
    ``(packing, info)`` for free and periodic packings alike) returning the packing alone."""
    return _remove_rattlers(packing, min_contacts)[0]


@float64(transformable=False)
def jam(
    positions,
    radii,
    box,
    *,
    energy_scale: float = 1.0,
    drop_rattlers: bool = True,
    contact_point_rule: ContactPointRule = "gap_middle",
    max_steps: int = 50000,
    force_tolerance: float = 1e-12,
    method: str = "fire",
) -> JamResult:
    """Relax soft harmonic particles ``U(r) = eps/2 (1 - r/sigma)^2`` (``sigma = r_a + r_b``,
    ``r < sigma``) in an orthogonal periodic box by FIRE, from the given positions.

    positions (N, d), radii (N,), box (d,) lengths or a diagonal (d, d) cell. The contacts
    of the result are the overlapping pairs; with ``drop_rattlers`` the contacts of
    particles with fewer than d + 1 of them are dropped, repeatedly. The jammer is
    :mod:`jaxgran.packings.jam`'s (FIRE over a KD-tree neighbour list, O(N) a step; timings
    in ``benchmarks/README.md``). The nearest image is the only one: every edge must
    exceed twice the largest diameter. Raises :class:`ConvergenceError` if some particle's
    force (its Euclidean norm) stays above ``force_tolerance`` after ``max_steps`` (times
    eps/sigma).
    The contact points default to the middle of each overlap (``"gap_middle"``), which keeps
    the moment arms of the two particles equal (``"center_line"`` puts the point at
    ``r_a`` from a, off-centre when particles overlap).

    ``method``: ``"fire"`` (default) :func:`jaxgran.packings.jam.fire` on its
    :class:`~jaxgran.packings.jam.SoftSpheres`; ``"fast"`` the same FIRE and energy laid out
    by components (:mod:`jaxgran.packings.periodic_fire`: ``np.bincount`` scatter, lighter
    list rebuilds, the particles sorted by cells of four mean radii during the relaxation
    and numbered back after; from 5e4 particles the force step's pair list in two halves on
    two threads, deterministic; the force step and the list's image shifts compiled by
    numba when it is installed, ``pip install jaxgran[fast]``, with the numpy step's results
    bit for bit), faster at large N (``benchmarks/README.md``, jamming) but,
    since its sums differ at round-off, reaching a different (equally relaxed) minimum
    from the same start. ``"newton"``: ``"fast"``'s FIRE until every force is below
    ``1e-6 eps / sigma`` (sigma the mean diameter), then a Newton tail on the sparse
    Hessian (:func:`jaxgran.packings.newton_tail.fire_newton`: Levenberg-Marquardt shift,
    energy line search, rattlers' contacts Gauss-Newton, FIRE again where it stalls), which
    replaces FIRE's slow linear tail (about half its steps at 1e5 disks); the same criterion
    ``force_tolerance`` ends it."""
    _check_method(method)
    pos = np.asarray(positions, dtype=np.float64)
    if pos.ndim != 2:
        raise PackingError(f"positions must have shape (N, d), got {pos.shape}")
    rad = np.asarray(radii, dtype=np.float64)
    if rad.ndim == 0:
        rad = np.full(len(pos), float(rad))
    if rad.shape != (len(pos),) or np.any(rad <= 0):
        raise PackingError(
            f"radii must be positive with shape ({len(pos)},), got shape {rad.shape}"
        )
    cell = _check_cell(box, pos.shape[1])
    if np.count_nonzero(cell - np.diag(np.diag(cell))):
        raise PackingError("jam() needs an orthogonal box (a diagonal cell)")
    L = np.diag(cell)
    skin = min(_JAM_SKIN * float(rad.mean()), 0.49 * float(L.min()) - 2.0 * float(rad.max()))
    if not skin > 0:
        raise PackingError(
            f"the box {L.tolist()} is too small for jam(): every edge must exceed twice the "
            f"largest diameter ({4.0 * float(rad.max()):.4g})"
        )
    x, f, steps, e_final, newton = _relax(
        method, pos, rad, L, skin, energy_scale, force_tolerance, max_steps
    )
    x = np.mod(x, L)
    x[x >= L] = 0.0
    fmax = float(np.abs(f).max())
    fnorm = float(np.linalg.norm(f, axis=1).max())
    if not fnorm < force_tolerance:
        raise ConvergenceError(
            f"FIRE did not relax the packing: largest force {fnorm:.3g} >= "
            f"{force_tolerance:.3g} after {int(steps)} steps",
            iterations=int(steps),
            residual=fnorm,
        )
    con, img = _overlapping(x, rad, cell)
    pk = PeriodicPacking.from_arrays(
        x, rad, cell, con, img, contact_point_rule=contact_point_rule, wrap=False
    )
    if drop_rattlers:
        pk = remove_rattlers(pk)
    return JamResult(
        packing=pk,
        energy=float(e_final),
        max_force=fmax,
        steps=int(steps),
        rattlers=pk.rattlers(),
        pressure=_pressure(pk, x, rad, cell, energy_scale),
        energy_scale=energy_scale,
        newton_iterations=newton,
    )


def _check_method(method) -> None:
    if method not in _JAM_METHODS:
        raise OptionError(
            f"jam's method must be one of {', '.join(map(repr, _JAM_METHODS))}, got {method!r}"
        )


def _overlapping(x, rad, cell) -> tuple[np.ndarray, np.ndarray]:
    """Contacts (M, 2) and images (M, d) of the overlapping pairs."""
    con, img = detect_periodic_contacts(x, rad, cell, 0.0)
    l = x[con[:, 1]] + img @ cell - x[con[:, 0]]
    over = np.linalg.norm(l, axis=1) - rad[con[:, 0]] - rad[con[:, 1]] < 0
    return con[over], img[over]


#: from this many particles the fast route splits the force step over two threads: on the
#: quiet 2-core machine 7.39 -> 5.08 ms a step at 1e5 disks (x1.46), 0.65 -> 0.70 ms at 1e4
_THREADS_MIN = 50_000


#: ``method="newton"`` hands FIRE's state to the Newton tail once every force is below this
#: (times eps / mean diameter): ``benchmarks/README.md``, jamming
_NEWTON_SWITCH = 1e-6


def _relax(method, pos, rad, L, skin, energy_scale, force_tolerance, max_steps):
    """FIRE by ``method`` from pos (N, d): final positions (N, d), forces (N, d), FIRE
    steps, the final energy and the Newton tail's iterations."""
    if method in ("fast", "newton"):  # particles sorted by cells, numbered back after
        order = periodic_fire.spatial_order(pos, L, 4.0 * float(rad.mean()))
        system = periodic_fire.PeriodicHarmonic(rad[order], L, skin, float(energy_scale))
        newton = 0
        with ThreadPoolExecutor(1) as pool:  # the other half of the pairs on a second core
            workers = pool if len(pos) >= _THREADS_MIN else None
            X0, ftol, steps = pos[order].T.copy(), float(force_tolerance), int(max_steps)
            if method == "fast":
                X, F, steps = periodic_fire.fire(
                    system, X0, ftol=ftol, max_steps=steps, workers=workers
                )
            else:
                switch = _NEWTON_SWITCH * float(energy_scale) / (2.0 * float(rad.mean()))
                X, F, steps, stats = newton_tail.fire_newton(
                    system, X0, ftol=ftol, switch=switch, max_steps=steps, workers=workers
                )
                newton = stats.iterations
        x, f = np.empty_like(pos), np.empty_like(pos)
        x[order], f[order] = X.T, F.T
        return x, f, steps, system.energy(X), newton
    system = SoftSpheres(rad, L, skin, periodic=True, energy_scale=float(energy_scale))
    x, f, steps = fire(system, pos, ftol=float(force_tolerance), max_steps=int(max_steps))
    return x, f, steps, system.overlaps(x)[0], 0


def _pressure(pk: PeriodicPacking, x, rad, cell, energy_scale: float) -> float:
    """``-(1/(d V)) sum_c l . f`` from the pair forces of the contacts kept (rattlers carry
    ~no force), positive in compression."""
    a, b = np.asarray(pk.contacts).T
    l = x[b] + np.asarray(pk.image) @ cell - x[a]
    r = np.linalg.norm(l, axis=1)
    sig = rad[a] + rad[b]
    fmag = energy_scale / sig * (1.0 - r / sig)  # repulsive magnitude -U'(r)
    V = float(np.abs(np.linalg.det(cell)))
    return float(np.sum(fmag * r) / (pk.dim * V))


@float64(transformable=False)
def random_jammed(
    n: int,
    packing_fraction: float | None = None,
    *,
    dim: int = 2,
    size_ratio: float = 1.4,
    radius: float = 0.5,
    energy_scale: float = 1.0,
    seed: int = 0,
    max_steps: int = 50000,
    force_tolerance: float = 1e-12,
    contact_point_rule: ContactPointRule = "gap_middle",
    method: str = "fire",
) -> JamResult:
    """A random jammed periodic packing of soft harmonic disks/spheres, by seed.

    A 50:50 bidisperse mixture (radii ``radius`` and ``size_ratio * radius``) is placed
    uniformly at random in a square/cubic box sized for ``packing_fraction`` (default 0.88
    in 2D, 0.70 in 3D: above jamming, phi_J ~ 0.84 / 0.64) and relaxed by FIRE (:func:`jam`);
    rattlers' contacts are removed. ``method``: :func:`jam`'s (``"fire"``, ``"fast"`` or
    ``"newton"``)."""
    check_dim(dim)
    if n < 2:
        raise PackingError(f"random_jammed needs at least 2 particles, got {n}")
    phi = (0.88 if dim == 2 else 0.70) if packing_fraction is None else float(packing_fraction)
    if not 0.0 < phi < 1.5:
        raise PackingError(f"packing_fraction must be in (0, 1.5), got {phi}")
    rng = np.random.default_rng(seed)
    rad = np.where(np.arange(n) < n // 2, radius, size_ratio * radius).astype(np.float64)
    solid = np.sum(np.pi * rad**2) if dim == 2 else np.sum(4.0 / 3.0 * np.pi * rad**3)
    L = (solid / phi) ** (1.0 / dim)
    pos = rng.uniform(0.0, L, (n, dim))
    return jam(
        pos,
        rad,
        np.full(dim, L),
        energy_scale=energy_scale,
        contact_point_rule=contact_point_rule,
        max_steps=max_steps,
        force_tolerance=force_tolerance,
        method=method,
    )
