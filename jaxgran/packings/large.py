"""Large random contact networks for scaling studies (1e6 disks, 1e5 spheres in seconds).

These are **not** jammed packings: no force balance, no overlap relaxation. They are
perturbed lattices (triangular in 2D, FCC in 3D) with random vacancies, a random
polydispersity of the radii and a random jitter of the centers; the contacts are the pairs
that :func:`jaxgran.packing.detect_contacts` finds with a gap tolerance chosen so that the
mean coordination number is close to a target (about 5 in 2D, 6 in 3D by default). What
they give is a random contact network of the right size, sparsity and disorder for
benchmarking assembly and linear solvers (use :mod:`jaxgran.packings.random` for jammed
packings of modest size).

Everything is vectorized numpy/scipy (cKDTree) and deterministic given ``seed``. Only the
largest connected cluster of the contact network is kept (particles with no contacts and
small islands are dropped), so the packing may have slightly fewer than ``n`` particles.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from ..errors import OptionError
from ..packing import Packing, detect_contacts

__all__ = ["large_random_disks", "large_random_spheres"]


def _hex_sites(n_sites: int, spacing: float) -> tuple[np.ndarray, float]:
    """(>= n_sites, 2) triangular-lattice sites in a near-square patch and its area."""
    ny = max(2, int(math.ceil(math.sqrt(n_sites * math.sqrt(3.0) / 2.0))))
    nx = max(2, int(math.ceil(n_sites / ny)))
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="xy")
    x = spacing * (i + 0.5 * (j % 2))
    y = spacing * (math.sqrt(3.0) / 2.0) * j
    pos = np.stack([x.ravel(), y.ravel()], 1).astype(np.float64)
    return pos, nx * spacing * ny * spacing * math.sqrt(3.0) / 2.0


def _fcc_sites(n_sites: int, spacing: float) -> tuple[np.ndarray, float]:
    """(>= n_sites, 3) FCC sites (nearest-neighbor distance ``spacing``) in a near-cube."""
    m = max(1, int(math.ceil((n_sites / 4.0) ** (1.0 / 3.0))))
    g = np.arange(2 * m)
    ijk = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    ijk = ijk[ijk.sum(axis=1) % 2 == 0]
    h = spacing / math.sqrt(2.0)  # a / 2, a = sqrt(2) spacing
    return ijk.astype(np.float64) * h, (2 * m * h) ** 3


def _gap_for_coordination(pos: np.ndarray, radii: np.ndarray, z: float) -> float:
    """The gap tolerance at which ``detect_contacts`` gives mean coordination ~ ``z``."""
    N = len(radii)
    tree = cKDTree(pos)
    pairs = tree.query_pairs(2.0 * float(radii.max()) * 1.6, output_type="ndarray")
    dist = np.linalg.norm(pos[pairs[:, 1]] - pos[pairs[:, 0]], axis=1)
    gap = np.sort(dist - radii[pairs[:, 0]] - radii[pairs[:, 1]])
    m = int(round(0.5 * z * N))
    if m >= len(gap):
        return float(gap[-1])
    return float(0.5 * (gap[m - 1] + gap[m])) if m > 0 else float(gap[0]) - 1.0


def _largest_cluster(N: int, contacts: np.ndarray) -> np.ndarray:
    """(N,) bool: the particles of the largest connected cluster of the contact graph."""
    g = csr_matrix((np.ones(len(contacts), np.int8), (contacts[:, 0], contacts[:, 1])), (N, N))
    _, lab = connected_components(g, directed=False)
    return lab == np.argmax(np.bincount(lab))


def _build(
    sites: np.ndarray,
    area: float,
    n: int,
    radius: float,
    seed: int,
    polydispersity: float,
    jitter: float,
    coordination: float,
) -> Packing:
    rng = np.random.default_rng(seed)
    if n > len(sites):
        raise ValueError(f"internal: {len(sites)} sites for {n} particles")
    keep = np.sort(rng.choice(len(sites), size=n, replace=False))  # random vacancies
    pos = sites[keep]
    d = pos.shape[1]
    radii = radius * (1.0 + polydispersity * rng.uniform(-1.0, 1.0, n))
    pos = pos + jitter * radius * rng.uniform(-1.0, 1.0, (n, d))
    tol = _gap_for_coordination(pos, radii, coordination)
    con = detect_contacts(pos, radii, tol)
    keep = _largest_cluster(n, con)
    if not keep.all():
        new = np.cumsum(keep) - 1
        con = new[con[keep[con[:, 0]] & keep[con[:, 1]]]]
        pos, radii = pos[keep], radii[keep]
    return Packing.from_arrays(pos, radii, con, volume=area)


def large_random_disks(
    n: int,
    radius: float = 1.0,
    *,
    seed: int = 0,
    vacancy: float = 0.05,
    polydispersity: float = 0.1,
    jitter: float = 0.1,
    coordination: float = 5.0,
) -> Packing:
    """A random contact network of about ``n`` disks (2D), for scaling studies.

    A triangular lattice of spacing ``2 radius`` with a fraction ``vacancy`` of its sites
    left empty at random, radii ``radius (1 + polydispersity U(-1, 1))``, centers moved by
    ``jitter radius U(-1, 1)`` per axis; contacts by :func:`jaxgran.packing.detect_contacts`
    with the gap tolerance that gives mean coordination ``coordination`` (at most ~5.7 with
    5% vacancies). Not jammed (see the module docstring). Largest cluster only, so N <= n.
    About 5 s for n = 1e6.
    """
    if n < 2:
        raise OptionError(f"n must be at least 2, got {n}")
    sites, area_s = _hex_sites(int(math.ceil(n / (1.0 - vacancy))), 2.0 * radius)
    area = area_s * n / len(sites)
    return _build(sites, area, n, radius, seed, polydispersity, jitter, coordination)


def large_random_spheres(
    n: int,
    radius: float = 1.0,
    *,
    seed: int = 0,
    vacancy: float = 0.05,
    polydispersity: float = 0.1,
    jitter: float = 0.1,
    coordination: float = 6.0,
) -> Packing:
    """A random contact network of about ``n`` spheres (3D), for scaling studies.

    As :func:`large_random_disks` on an FCC lattice (nearest-neighbor distance
    ``2 radius``, coordination up to 12); default target coordination 6. Not jammed.
    """
    if n < 2:
        raise OptionError(f"n must be at least 2, got {n}")
    sites, vol_s = _fcc_sites(int(math.ceil(n / (1.0 - vacancy))), 2.0 * radius)
    vol = vol_s * n / len(sites)
    return _build(sites, vol, n, radius, seed, polydispersity, jitter, coordination)
