"""One FIRE jammer for soft harmonic disks (2D) and spheres (3D), with a neighbour list.

Shapes: N particles, M listed pairs, d dimensions (2 or 3). numpy/scipy only: an edge of the
library, not part of the differentiable JAX core.

The energy (unit masses) is harmonic in the overlap ``h = sigma - r`` of each pair
(``sigma = r_i + r_j``, ``r`` the distance, the nearest image in a periodic box)::

    E = 1/2 sum_pairs k_ij h^2 (h > 0)  [+ 1/2 k_w sum_walls h_w^2]

with ``k_ij = 1`` (the free generators of :mod:`jaxgran.packings.random`, whose particles
also press on the walls of the box ``[0, L]`` with stiffness ``k_w``) or
``k_ij = eps / sigma^2`` (the periodic jammer :func:`jaxgran.periodic.jam`, for which
``U(r) = eps/2 (1 - r/sigma)^2``). In a periodic box ``exponent=alpha`` gives instead
``U(r) = (eps/alpha)(1 - r/sigma)^alpha`` (jax-md's ``soft_sphere``; alpha = 5/2 Hertzian).

The neighbour list (:func:`neighbour_pairs`, one KD-tree, ``boxsize=L`` in a periodic box)
holds the pairs whose surface gap is below ``skin``; it is rebuilt when some particle has
moved more than half the skin since the last build, so no pair that overlaps is ever
missing. Forces are gathered with ``np.take`` and scattered with a sparse (N, M) incidence
matrix: O(N) time and memory a step. (A jitted JAX force evaluation over the same list, the
scatter as ``segment_sum``, measured 1.2x (1e4 disks) to 1.5x (1e5) faster on 2 busy cores;
it is not used, since it would change the free generators' trajectories at round-off and add
compilations for a small gain: see ``benchmarks/README.md``.)

:func:`fire` is FIRE (Bitzek et al. 2006) with the FIRE 2.0 back-step of Guenole et al.
(2020) and a semi-implicit Euler step.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from ..errors import PackingError

__all__ = ["SoftSpheres", "fire", "neighbour_pairs"]


def _wrapped(x: np.ndarray, L: np.ndarray) -> np.ndarray:
    """Positions moved into ``[0, L)`` (as cKDTree's ``boxsize`` needs)."""
    w = np.mod(x, L)
    w[w >= L] = 0.0  # np.mod of a tiny negative number rounds up to L
    return w


def _min_image(dx: np.ndarray, L: np.ndarray) -> np.ndarray:
    """Separations (M, d) replaced, in place, by their nearest periodic image."""
    dx -= L * np.round(dx / L)
    return dx


def neighbour_pairs(
    x: np.ndarray, rad: np.ndarray, skin: float, box: np.ndarray | None = None
) -> np.ndarray:
    """Pairs (M, 2), ``i < j``, whose surface gap ``r - r_i - r_j`` is below ``skin``.

    x (N, d) centres, rad (N,) radii; ``box`` (d,) the edges of a periodic box (the
    distance is then the nearest image's, and the cut-off ``2 max(rad) + skin`` must be
    below half the smallest edge), or ``None`` for free space. Sorted by ``i`` (stably, in
    the KD-tree's order otherwise). O(N) memory, O(N log N) time."""
    cutoff = 2.0 * float(rad.max()) + skin
    if box is None:
        tree = cKDTree(x)
    else:
        if cutoff >= 0.5 * float(np.min(box)):
            raise PackingError(
                f"the periodic box {np.asarray(box).tolist()} is too small for the neighbour "
                f"list: its cut-off {cutoff:.4g} (largest diameter plus skin) must be below "
                "half the smallest edge"
            )
        tree = cKDTree(_wrapped(x, box), boxsize=box)
    pairs = tree.query_pairs(cutoff, output_type="ndarray").astype(np.intp)
    if rad.max() > rad.min():  # polydisperse: keep pairs within their own reach
        dx = x[pairs[:, 1]] - x[pairs[:, 0]]
        if box is not None:
            _min_image(dx, box)
        gap = np.linalg.norm(dx, axis=1)
        gap -= rad[pairs[:, 0]] + rad[pairs[:, 1]]
        pairs = pairs[gap < skin]
    return pairs[np.argsort(pairs[:, 0], kind="stable")]


class SoftSpheres:
    """The harmonic soft energy of the module doc, over a neighbour list.

    rad (N,) radii, L (d,) the box edges, skin the list's reach beyond contact.
    ``periodic``: a periodic box (no walls); else walls at 0 and L of stiffness
    ``wall_stiffness``. ``energy_scale``: ``None`` for ``k_ij = 1``, else ``eps`` of
    ``k_ij = eps / sigma^2``."""

    def __init__(
        self,
        rad: np.ndarray,
        L: np.ndarray,
        skin: float,
        *,
        periodic: bool = False,
        wall_stiffness: float = 0.0,
        energy_scale: float | None = None,
        exponent: float = 2.0,
    ):
        if exponent != 2.0 and (energy_scale is None or not periodic):
            raise PackingError("an exponent other than 2 needs a periodic box and energy_scale")
        if not exponent > 1.0:
            raise PackingError(f"the exponent must exceed 1, got {exponent}")
        self.exponent = float(exponent)
        self.rad = rad
        self.L = np.asarray(L, dtype=np.float64)
        self.skin = skin
        self.periodic = periodic
        self.wall_stiffness = wall_stiffness
        self.energy_scale = energy_scale
        self.x_ref: np.ndarray | None = None
        self.rebuilds = 0

    def set_radii(self, rad: np.ndarray) -> None:
        self.rad = rad
        self.x_ref = None  # the cutoff changed: rebuild the list

    def _rebuild(self, x: np.ndarray) -> None:
        pairs = neighbour_pairs(x, self.rad, self.skin, self.L if self.periodic else None)
        self.i, self.j = pairs[:, 0].copy(), pairs[:, 1].copy()
        self.sig = self.rad[self.i] + self.rad[self.j]
        self.k = 1.0 if self.energy_scale is None else self.energy_scale / self.sig**2
        if self.periodic:  # the nearest image stays the only one within reach until rebuilt
            dx = x[self.j] - x[self.i]
            self.shift = dx - _min_image(dx.copy(), self.L)
        m = len(pairs)
        cols = np.arange(m)
        self.scatter = sp.csr_matrix(
            (np.r_[np.ones(m), -np.ones(m)], (np.r_[self.j, self.i], np.r_[cols, cols])),
            shape=(len(x), m),
        )
        self.x_ref = x.copy()
        self.rebuilds += 1

    def pair_geometry(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """dx (M, d) from i to j, distances (M,) and overlaps h >= 0 (M,) of the listed
        pairs (rebuilding the list first if some particle moved more than skin / 2)."""
        if self.x_ref is None:
            self._rebuild(x)
        else:
            moved = x - self.x_ref
            if np.einsum("ij,ij->i", moved, moved).max() > (0.5 * self.skin) ** 2:
                self._rebuild(x)
        dx = np.take(x, self.j, axis=0)
        dx -= np.take(x, self.i, axis=0)
        if self.periodic:
            dx -= self.shift
        dist = np.sqrt(np.einsum("ij,ij->i", dx, dx))
        h = self.sig - dist
        np.maximum(h, 0.0, out=h)
        return dx, dist, h

    def forces(self, x: np.ndarray) -> np.ndarray:
        """Forces (N, d) on the particles (minus the gradient of the energy)."""
        dx, dist, h = self.pair_geometry(x)
        # force on j is +k h n (pushed away from i), on i it is -k h n
        if self.exponent == 2.0:
            h *= self.k
        else:  # -U'(r) = eps/sigma (h/sigma)^(alpha-1)
            h /= self.sig
            h **= self.exponent - 1.0
            h *= self.energy_scale / self.sig
        h /= np.maximum(dist, 1e-300)
        dx *= h[:, None]
        F = self.scatter @ dx
        if not self.periodic:
            r = self.rad[:, None]
            wall = np.maximum(r - x, 0.0)
            wall -= np.maximum(x + r - self.L, 0.0)  # the two walls never both overlap
            wall *= self.wall_stiffness
            F += wall
        return F

    def overlaps(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        """The energy and the relative overlaps ``h / sigma`` of the overlapping pairs."""
        _, _, h = self.pair_geometry(x)
        on = h > 0
        if self.exponent == 2.0:
            energy = 0.5 * float(np.einsum("i,i->", h * self.k, h))
        else:
            energy = (
                self.energy_scale / self.exponent * float(np.sum((h / self.sig) ** self.exponent))
            )
        if not self.periodic:
            r = self.rad[:, None]
            lo = np.maximum(r - x, 0.0)
            hi = np.maximum(x + r - self.L, 0.0)
            energy += (
                0.5
                * self.wall_stiffness
                * float(np.einsum("ij,ij->", lo, lo) + np.einsum("ij,ij->", hi, hi))
            )
        return energy, h[on] / self.sig[on]


def fire(
    system,
    x: np.ndarray,
    *,
    ftol: float,
    max_steps: int,
    dt_start: float = 0.05,
    dt_max: float = 0.6,
    norms: str = "ij,ij->i",
) -> tuple[np.ndarray, np.ndarray, int]:
    """FIRE minimization (Bitzek et al. 2006, the back-step of Guenole et al. 2020,
    semi-implicit Euler) of ``system``'s energy (``system.forces(x)``: a
    :class:`SoftSpheres`, or any object with that method) from x (N, d), until every
    particle's force is below ``ftol`` (Euclidean norm) or ``max_steps``. ``norms``: the
    einsum of the squared force of each particle (``"an,an->n"`` for x laid out (d, N)).
    Returns (x, forces (N, d), steps)."""
    n_min, f_inc, f_dec, a0, f_a = 5, 1.1, 0.5, 0.1, 0.99
    x = x.copy()
    v = np.zeros_like(x)
    tmp = np.empty_like(x)
    dt, alpha, n_pos = dt_start, a0, 0
    F = system.forces(x)
    step = 0
    for step in range(1, max_steps + 1):  # noqa: B007 (the count is returned)
        if np.einsum(norms, F, F).max() < ftol * ftol:
            break
        power = float(np.einsum("ij,ij->", F, v))
        if power > 0:
            n_pos += 1
            if n_pos > n_min:
                dt = min(dt * f_inc, dt_max)
                alpha *= f_a
        else:
            n_pos = 0
            np.multiply(v, 0.5 * dt, out=tmp)
            x -= tmp
            v[:] = 0.0
            dt *= f_dec
            alpha = a0
        np.multiply(F, dt, out=tmp)
        v += tmp
        vn = math.sqrt(float(np.einsum("ij,ij->", v, v)))
        fn = math.sqrt(float(np.einsum("ij,ij->", F, F)))
        if fn > 0:
            v *= 1.0 - alpha
            np.multiply(F, alpha * vn / fn, out=tmp)
            v += tmp
        np.multiply(v, dt, out=tmp)
        x += tmp
        F = system.forces(x)
    return x, F, step
