"""Discrete -> continuum with size: a periodic cell tiled into finite n x n packings
(n = 8 to 64), solved by the discrete method under affine displacements of the boundary
particles, stores an energy density that converges to the periodic packing's exact
homogenized one, 1/2 E:C:E (jaxgran.homogenize), with the error of a boundary layer, ~1/n."""

import numpy as np
import pytest

from jaxgran.discrete import solve_discrete
from jaxgran.homogenize import effective_stiffness
from jaxgran.law import LinearContactLaw
from jaxgran.packing import Packing
from jaxgran.periodic import PeriodicPacking, jittered_hexagonal


def tile(cell: PeriodicPacking, n: int):
    """The n x n finite packing of copies of the cell, with every contact of the periodic
    packing whose two particles are both inside (same contact points, translated), and a
    mask of the particles in the outer ring of cells."""
    P, L = np.asarray(cell.positions), np.asarray(cell.cell)
    con, img, cp = (
        np.asarray(cell.contacts),
        np.asarray(cell.image),
        np.asarray(cell.contact_points),
    )
    k = len(P)
    I, J = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    T = np.stack([I.ravel(), J.ravel()], 1)  # tile of each copy

    def index(t, i):
        return (t[:, 0] * n + t[:, 1]) * k + i

    A, B, CP = [], [], []
    for c, (a, b) in enumerate(con):
        tb = T + img[c]
        inside = np.all((tb >= 0) & (tb < n), axis=1)
        A.append(index(T[inside], a))
        B.append(index(tb[inside], b))
        CP.append(cp[c] + T[inside] @ L)
    A, B, CP = np.concatenate(A), np.concatenate(B), np.concatenate(CP)
    pairs = np.stack([np.minimum(A, B), np.maximum(A, B)], 1)  # a < b: the same contact
    pos = (P[None] + (T @ L)[:, None]).reshape(-1, 2)
    p = Packing.from_arrays(
        pos,
        np.tile(np.asarray(cell.radii), n * n),
        pairs,
        contact_points=CP,
        volume=n * n * abs(np.linalg.det(L)),
        origin=pos.mean(axis=0),
    )
    ring = np.any((T == 0) | (T == n - 1), axis=1)
    return p, np.repeat(ring, k)


@pytest.mark.slow  # ~6 s on 2 idle cores: four sizes, up to 8192 disks
def test_finite_packings_converge_to_the_homogenized_energy():
    cell = jittered_hexagonal(1, 1, jitter=0.15, seed=3)  # 2 disks: a non-affine cell
    law = LinearContactLaw(1000.0, 30.0, 10.0)
    hom = effective_stiffness(cell, law)
    E = np.array([[-1e-3, 0.0], [0.0, -3.3e-4]])  # near the strain the relaxation softens most
    w_hom = hom.energy_density(E)
    w_aff = 0.5 * float(np.einsum("ji,ijkl,kl->", E, np.asarray(hom.affine), E))
    gap = w_aff / w_hom - 1.0  # what the non-affine relaxation changes
    assert gap > 0.02
    err = {}
    for n in (8, 16, 32, 64):
        p, ring = tile(cell, n)
        assert p.num_particles == 2 * n * n
        prescribed = np.full((p.num_particles, 3), np.nan)
        prescribed[ring, :2] = np.asarray(p.X)[ring] @ E.T  # u = E X, rotations free
        sol = solve_discrete(p, law, prescribed=prescribed, fixed=None)
        err[n] = float(sol.energy_total) / float(p.volume) / w_hom - 1.0
    # the error halves with each doubling (a boundary layer: missing contacts at the rim
    # and the rim held affine) ...
    for n in (8, 16, 32):
        assert abs(err[2 * n]) < 0.55 * abs(err[n]), err
    # ... and extrapolates to zero: the limit 2 w(64) - w(32) is the homogenized energy,
    # within 5 % of what the relaxation changes (the affine estimate would miss by all of it)
    assert abs(2 * err[64] - err[32]) < 0.05 * gap, (err, gap)
