"""The boundary of a packing for its loads: the convex hull of the particle centres, the
particles on it (:func:`boundary_particles`), the hull's surface cut into pieces and its
volume moments, and each loaded particle's tributary length (area in 3D,
:func:`tributary_lengths`). Used by :mod:`jaxgran.loads_stress` and
:mod:`jaxgran.loads_traction`; numpy and scipy (``ConvexHull``, ``cKDTree``).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import ConvexHull, QhullError, cKDTree

from .errors import LoadError, OptionError
from .packing import Packing, roundoff

__all__ = ["boundary_particles", "tributary_lengths"]


# --------------------------------------------------------------------------- the hull


def _hull(points: np.ndarray) -> ConvexHull:
    try:
        return ConvexHull(points)
    except (QhullError, ValueError) as exc:
        raise LoadError(
            f"cannot take the convex hull of the {len(points)} particle centers (fewer than "
            "d + 1, or all on a line/plane): no boundary to load"
        ) from exc


def _distance_to_hull(points: np.ndarray, hull: ConvexHull, block: int = 4096) -> np.ndarray:
    """Distance of points inside the hull to its boundary (negative outside)."""
    eq = hull.equations  # n . x + o <= 0 inside, n outward unit
    out = np.empty(len(points))
    for s in range(0, len(points), block):  # blocks of particles, for memory
        p = points[s : s + block]
        out[s : s + block] = np.min(-(p @ eq[:, :-1].T + eq[:, -1]), axis=1)
    return out


def boundary_particles(packing: Packing, *, width: float | None = None) -> np.ndarray:
    """Indices (sorted) of the particles whose centers lie within ``width`` of the boundary
    of the convex hull of all centers (2D and 3D).

    ``width`` defaults to 1.5 x the largest radius: the outer layer of particles (hull
    vertices, and particles set back from the hull by up to three quarters of a diameter),
    without the next layer of a dense packing (a hexagonal lattice's second row sits
    ``sqrt(3)/2`` diameters in, and 1.5 radii is 0.75 diameters)."""
    pos = np.asarray(packing.positions)
    if width is None:
        width = 1.5 * float(np.max(np.asarray(packing.radii)))
    if not np.isfinite(width) or width < 0:
        raise OptionError(f"width must be a non-negative length, got {width}")
    hull = _hull(pos)
    dist = _distance_to_hull(pos, hull)
    # slack for the round-off of the hull distances: relative to the coordinates (4096 ulps)
    slack = roundoff(float(np.abs(pos).max()), ulps=4096)
    return np.flatnonzero(dist <= width + slack)


def _check_particles(packing: Packing, particles) -> np.ndarray:
    N = packing.num_particles
    if particles is None:
        return boundary_particles(packing)
    p = np.asarray(particles)
    if p.dtype == bool:
        if p.shape != (N,):
            raise LoadError(f"a particle mask must have shape ({N},), got {p.shape}")
        p = np.flatnonzero(p)
    p = np.asarray(p, dtype=np.int64).ravel()
    bad = p[(p < 0) | (p >= N)]
    if len(bad):
        raise LoadError(f"particle(s) {bad[:20].tolist()} out of range 0..{N - 1}")
    if len(np.unique(p)) != len(p):
        raise LoadError("particles are listed more than once")
    if len(p) == 0:
        raise LoadError("no particles to load")
    return np.sort(p)


def _hull_moments(hull: ConvexHull, points: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Volume, ``int X dV`` (d,) and ``int X X^T dV`` (d, d) of the hull (simplex fan)."""
    d = points.shape[1]
    c = points[hull.vertices].mean(axis=0)
    V = points[hull.simplices]  # (F, d, d)
    verts = np.concatenate([V, np.broadcast_to(c, (len(V), 1, d))], axis=1)  # (F, d+1, d)
    vol = np.abs(np.linalg.det(V - c)) / (2.0 if d == 2 else 6.0)
    s = verts.sum(axis=1)
    first = (vol[:, None] * s / (d + 1)).sum(axis=0)
    outer = np.einsum("fvi,fvj->fij", verts, verts) + np.einsum("fi,fj->fij", s, s)
    second = (vol[:, None, None] * outer / ((d + 1) * (d + 2))).sum(axis=0)
    return float(vol.sum()), first, second


def _surface_samples(hull: ConvexHull, points: np.ndarray, h: float):
    """Points on the hull surface and their outward area vectors (subsegments in 2D,
    sub-triangles in 3D of size about ``h``)."""
    d = points.shape[1]
    normals = hull.equations[:, :d]
    P = points[hull.simplices]  # (F, d, d)
    if d == 2:
        length = np.linalg.norm(P[:, 1] - P[:, 0], axis=1)
        k = np.maximum(1, np.ceil(length / h).astype(int))
        f = np.repeat(np.arange(len(P)), k)
        start = np.repeat(np.cumsum(k) - k, k)
        i = np.arange(len(f)) - start
        t = (i + 0.5) / k[f]
        x = P[f, 0] + t[:, None] * (P[f, 1] - P[f, 0])
        a = normals[f] * (length[f] / k[f])[:, None]
        return x, a
    e1, e2 = P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]
    area = 0.5 * np.linalg.norm(np.cross(e1, e2), axis=1)
    edge = np.max(
        np.stack(
            [
                np.linalg.norm(e1, axis=1),
                np.linalg.norm(e2, axis=1),
                np.linalg.norm(P[:, 2] - P[:, 1], axis=1),
            ]
        ),
        axis=0,
    )
    k = np.maximum(1, np.ceil(edge / h).astype(int))
    xs, as_ = [], []
    for kk in np.unique(k):  # a few distinct subdivision levels, not a loop over facets
        sel = np.flatnonzero(k == kk)
        up = [((i + 1 / 3) / kk, (j + 1 / 3) / kk) for i in range(kk) for j in range(kk - i)]
        down = [((i + 2 / 3) / kk, (j + 2 / 3) / kk) for i in range(kk) for j in range(kk - i - 1)]
        bary = np.asarray(up + down)  # (kk^2, 2)
        x = (
            P[sel, None, 0]
            + bary[None, :, 0, None] * e1[sel, None]
            + bary[None, :, 1, None] * e2[sel, None]
        )
        a = np.broadcast_to((normals[sel] * (area[sel] / kk**2)[:, None])[:, None], x.shape)
        xs.append(x.reshape(-1, 3))
        as_.append(a.reshape(-1, 3))
    return np.concatenate(xs), np.concatenate(as_)


# --------------------------------------------------------------------------- tributary


def tributary_lengths(packing: Packing, particles=None, *, spacing: float | None = None):
    """(Nb,) tributary length (2D; area in 3D) of each loaded particle: the pieces of the
    hull of the centers (size ``spacing``, default half the mean radius) nearest to it.
    Their sum is the hull's perimeter (surface area)."""
    parts = _check_particles(packing, particles)
    pos = np.asarray(packing.positions)
    h = 0.5 * float(np.mean(np.asarray(packing.radii))) if spacing is None else float(spacing)
    if not np.isfinite(h) or h <= 0:
        raise OptionError(f"spacing must be a positive length, got {spacing}")
    xs, avec = _surface_samples(_hull(pos), pos, h)
    owner = cKDTree(pos[parts]).query(xs)[1]
    return np.bincount(owner, weights=np.linalg.norm(avec, axis=1), minlength=len(parts))
