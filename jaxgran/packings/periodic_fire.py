"""FIRE for soft harmonic disks/spheres in an orthogonal periodic box, the fast route of
:func:`jaxgran.periodic.jam` (``method="fast"``).

Shapes: N particles, M listed pairs, d dimensions (2 or 3). numpy/scipy, and numba where it
imports (:mod:`.fire_kernels`; an edge of the library, like :mod:`jaxgran.packings.jam`, whose FIRE and energy it repeats).

The energy is that of :class:`jaxgran.packings.jam.SoftSpheres` with ``periodic=True``::

    E = 1/2 sum_pairs k_ij h^2 (h = sigma - r > 0),  k_ij = eps / sigma^2

(``U(r) = eps/2 (1 - r/sigma)^2``, the nearest image). What differs is the layout, not the
mathematics: positions are held component by component, (d, N) contiguous; a step gathers
with ``np.take`` and scatters with ``np.bincount`` (no sparse incidence matrix), and a
rebuild of the neighbour list (one cKDTree with ``boxsize``) neither sorts the pairs nor
builds a matrix. With numba importable (the ``fast`` extra) the step is one compiled pass
over the pairs (:mod:`jaxgran.packings.fire_kernels`), the numpy step's forces bit for bit;
:func:`spatial_order` gives the cell order ``jam`` relaxes the particles
in (neighbours close in memory). ``benchmarks/jamming.py`` measures it beside the original.
The step order of :func:`fire` is :func:`jaxgran.packings.jam.fire`'s; the sums differ at
round-off, so the packing a seed gives differs from the original route's (equally relaxed).
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np
from scipy.spatial import cKDTree

from ..errors import OptionError, PackingError
from . import fire_kernels
from .jam import fire as jam_fire

__all__ = ["PeriodicHarmonic", "fire", "spatial_order"]


def spatial_order(x: np.ndarray, L: np.ndarray, cell: float) -> np.ndarray:
    """A permutation (N,) of the particles at x (N, d) in the periodic box of edges L (d,)
    that sorts them by square cells of edge about ``cell`` (row-major, the last axis
    fastest; within a cell by index: deterministic). Neighbours then sit close in memory,
    so a step's gathers and bincount scatters hit the cache (1.2x a force step at 1e5
    disks, ``benchmarks/README.md``, jamming)."""
    nc = np.maximum((np.asarray(L, dtype=np.float64) // float(cell)).astype(np.intp), 1)
    w = np.mod(np.asarray(x, dtype=np.float64), L)
    idx = np.minimum((w / (L / nc)).astype(np.intp), nc - 1)
    return np.argsort(np.ravel_multi_index(tuple(idx.T), tuple(nc)), kind="stable")


class PeriodicHarmonic:
    """The periodic harmonic energy over a neighbour list held by components.

    rad (N,) radii, L (d,) box edges, skin the list's reach beyond contact (the list is
    rebuilt when some particle moved more than skin / 2 since the last build), eps the
    energy scale. ``kernel``: the force step, ``"numba"`` (the compiled pass of
    :mod:`.fire_kernels`; needs numba and d = 2 or 3), ``"numpy"`` (gathers and bincount) or
    ``"auto"`` (numba where it imports and d is 2 or 3, else numpy); the two give the same
    forces bit for bit. Counts ``evaluations`` (force evaluations) and ``rebuilds``."""

    def __init__(
        self, rad: np.ndarray, L: np.ndarray, skin: float, eps: float, kernel: str = "auto"
    ):
        self.rad = np.ascontiguousarray(rad, dtype=np.float64)
        self.L = np.asarray(L, dtype=np.float64)
        self.skin = float(skin)
        self.eps = float(eps)
        self.cutoff = 2.0 * float(self.rad.max()) + self.skin
        if not self.cutoff < 0.5 * float(self.L.min()):
            raise PackingError(
                f"the periodic box {self.L.tolist()} is too small for the neighbour list: its "
                f"cut-off {self.cutoff:.4g} (largest diameter plus skin) must be below half "
                "the smallest edge"
            )
        self.n = len(self.rad)
        self.kernel = _kernel(kernel, len(self.L))
        self.X_ref: np.ndarray | None = None
        self.rebuilds = 0
        self.evaluations = 0

    def _rebuild(self, X: np.ndarray) -> None:
        """The pairs with a surface gap below the skin, at positions X (d, N)."""
        L = self.L[:, None]
        W = np.mod(X, L)
        W[W >= L] = 0.0
        tree = cKDTree(W.T, boxsize=self.L)
        pairs = tree.query_pairs(self.cutoff, output_type="ndarray")
        i, j = pairs[:, 0].astype(np.intp), pairs[:, 1].astype(np.intp)
        if self.kernel == "numba":  # the same shifts and choice, compiled
            shift, keep = fire_kernels.listed_pairs(X, i, j, self.L, self.rad, self.skin)
        else:
            D = np.take(X, j, axis=1) - np.take(X, i, axis=1)
            shift = L * np.round(D / L)  # the image each pair is seen through until rebuilt
            D -= shift
            sig = self.rad[i] + self.rad[j]
            keep = np.sqrt(np.einsum("an,an->n", D, D)) - sig < self.skin
        self.i, self.j = np.ascontiguousarray(i[keep]), np.ascontiguousarray(j[keep])
        self.shift = np.ascontiguousarray(shift[:, keep])
        self.sig = self.rad[self.i] + self.rad[self.j]
        self.k = self.eps / self.sig**2
        self.X_ref = X.copy()
        self.rebuilds += 1

    def _check_list(self, X: np.ndarray) -> None:
        """Rebuild the list if some particle moved more than skin / 2 since the last build."""
        if self.X_ref is None:
            self._rebuild(X)
        else:
            moved = X - self.X_ref
            if np.einsum("an,an->n", moved, moved).max() > (0.5 * self.skin) ** 2:
                self._rebuild(X)

    def _geometry(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Separations (d, M) from i to j, distances (M,), overlaps h >= 0 (M,)."""
        self._check_list(X)
        D = np.take(X, self.j, axis=1)
        D -= np.take(X, self.i, axis=1)
        D -= self.shift
        dist = np.sqrt(np.einsum("an,an->n", D, D))
        h = self.sig - dist
        np.maximum(h, 0.0, out=h)
        return D, dist, h

    def _pair_forces(self, X: np.ndarray, lo: int, hi: int) -> np.ndarray:
        """Forces (d, N) of the listed pairs lo:hi alone, at positions X (d, N)."""
        if self.kernel == "numba":
            args = (self.i, self.j, self.shift, self.sig, self.k)
            return fire_kernels.pair_forces(X, *args, lo, hi)[0]
        i, j = self.i[lo:hi], self.j[lo:hi]
        D = np.take(X, j, axis=1)
        D -= np.take(X, i, axis=1)
        D -= self.shift[:, lo:hi]
        dist = np.sqrt(np.einsum("an,an->n", D, D))
        h = self.sig[lo:hi] - dist
        np.maximum(h, 0.0, out=h)
        h *= self.k[lo:hi]
        h /= np.maximum(dist, 1e-300)  # (k h / r): the force on j is +k h n
        F = np.empty_like(X)
        for a in range(X.shape[0]):
            fa = D[a] * h
            F[a] = np.bincount(j, fa, self.n) - np.bincount(i, fa, self.n)
        return F

    def forces(self, X: np.ndarray, workers: ThreadPoolExecutor | None = None) -> np.ndarray:
        """Forces (d, N), minus the gradient of the energy, at positions X (d, N).

        With ``workers`` (a pool of two threads; numpy's gathers, ufuncs and bincount
        release the GIL) the pair list is cut in two contiguous halves, each half's forces
        found on its own thread, and the two summed in that order: deterministic, equal
        to the one-thread forces to round-off (the sums are grouped differently)."""
        self.evaluations += 1
        self._check_list(X)
        m = len(self.i)
        if workers is None:
            return self._pair_forces(X, 0, m)
        half = workers.submit(self._pair_forces, X, m // 2, m)
        F = self._pair_forces(X, 0, m // 2)
        F += half.result()
        return F

    def energy(self, X: np.ndarray) -> float:
        """The energy at positions X (d, N)."""
        if self.kernel == "numba":
            self._check_list(X)
            args = (self.i, self.j, self.shift, self.sig, self.k)
            h = fire_kernels.pair_forces(X, *args, overlaps=True)[1]
        else:
            _, _, h = self._geometry(X)
        return 0.5 * float(np.einsum("m,m->", h * self.k, h))


_KERNELS = ("auto", "numba", "numpy")


def _kernel(kernel: str, d: int) -> str:
    """The force step ``kernel`` resolves to (``"numba"`` or ``"numpy"``) in d dimensions."""
    if kernel not in _KERNELS:
        raise OptionError(
            f"PeriodicHarmonic's kernel must be one of {', '.join(map(repr, _KERNELS))}, "
            f"got {kernel!r}"
        )
    if kernel == "numba" and not fire_kernels.available():
        raise OptionError(
            "PeriodicHarmonic's kernel='numba' needs numba (pip install 'jaxgran[fast]'); "
            "kernel='auto' or 'numpy' work without it"
        )
    if kernel == "numba" and d not in (2, 3):
        raise OptionError(f"PeriodicHarmonic's kernel='numba' needs d = 2 or 3, got d = {d}")
    if kernel == "auto":
        return "numba" if fire_kernels.available() and d in (2, 3) else "numpy"
    return kernel


def fire(
    system: PeriodicHarmonic,
    X: np.ndarray,
    *,
    ftol: float,
    max_steps: int,
    dt_start: float = 0.05,
    dt_max: float = 0.6,
    workers: ThreadPoolExecutor | None = None,
) -> tuple[np.ndarray, np.ndarray, int]:
    """FIRE (Bitzek et al. 2006, the FIRE 2.0 back-step of Guenole et al. 2020,
    semi-implicit Euler), as :func:`jaxgran.packings.jam.fire`, on X (d, N) until every
    particle's force is below ``ftol`` (Euclidean norm) or ``max_steps``; ``workers`` as
    :meth:`PeriodicHarmonic.forces`.
    Returns (X, forces (d, N), steps)."""
    return jam_fire(
        _WithWorkers(system, workers), X, ftol=ftol, max_steps=max_steps,
        dt_start=dt_start, dt_max=dt_max, norms="an,an->n",
    )  # fmt: skip


class _WithWorkers:
    """``system.forces`` with the thread pool bound (the interface :func:`.jam.fire` calls)."""

    def __init__(self, system: PeriodicHarmonic, workers: ThreadPoolExecutor | None):
        self.system, self.workers = system, workers

    def forces(self, X: np.ndarray) -> np.ndarray:
        return self.system.forces(X, self.workers)
