"""Issue 11: a user's contact law through periodic homogenization.

* CoupledLaw (tests/coupled_law.py) with c = 0 gives LinearContactLaw's answers to 1e-12;
* with c != 0 the exact C equals a dense cell problem assembled here by hand from
  ``jax.hessian`` of ``CoupledLaw.energy`` contact by contact (the kinematics written out
  independently of jaxgran.kinematics), condensed by a numpy Schur complement;
* a Prestressed linear law with the pair forces of a soft-sphere packing equals the older
  route of a negative transverse spring ks = U'(r)/r.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from coupled_law import CoupledLaw

from jaxgran.homogenize import (
    cell_constitutive_matrix,
    effective_stiffness,
    uniform_strain_tensor,
)
from jaxgran.law import ContactGeometry, ContactReference, LinearContactLaw, Prestressed
from jaxgran.moduli import block_tensor
from jaxgran.packings import fcc
from jaxgran.periodic import PeriodicPacking, jittered_hexagonal, random_jammed

KN, KS, G = 1.0, 0.4, 0.1


def rel_err(a, b) -> float:
    """max |a - b| / max |b|: an error relative to the size of what is judged."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return float(np.abs(a - b).max() / np.abs(b).max())


@pytest.fixture(scope="module")
def cell2d():
    return jittered_hexagonal(3, 2, jitter=0.05, polydispersity=0.05, seed=7)


@pytest.fixture(scope="module")
def cell3d():
    lat = fcc(1, 1, 2, radius=0.5, periodic=True)
    rng = np.random.default_rng(5)
    pos = np.asarray(lat.positions) + 0.02 * rng.uniform(-1, 1, (lat.num_particles, 3))
    rad = 0.5 * (1 - 0.03 * rng.uniform(0, 1, lat.num_particles))
    return PeriodicPacking.from_arrays(pos, rad, np.asarray(lat.cell), gap_tolerance=0.1)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("rotations", ["free", "held"])
def test_coupled_law_with_c_zero_is_the_linear_law(dim, rotations, cell2d, cell3d):
    p = cell2d if dim == 2 else cell3d
    mine = effective_stiffness(p, CoupledLaw(KN, KS, G, 0.0), rotations=rotations)
    ref = effective_stiffness(p, LinearContactLaw(KN, KS, G), rotations=rotations)
    assert rel_err(mine.C, ref.C) < 1e-12
    assert rel_err(mine.affine, ref.affine) < 1e-12
    assert rel_err(mine.fluctuation, ref.fluctuation) < 1e-10
    assert mine.stats["ndof"] == ref.stats["ndof"]
    if rotations == "free":
        law, lin = CoupledLaw(KN, KS, G, 0.0), LinearContactLaw(KN, KS, G)
        assert rel_err(uniform_strain_tensor(p, law), uniform_strain_tensor(p, lin)) < 1e-12
        assert rel_err(cell_constitutive_matrix(p, law), cell_constitutive_matrix(p, lin)) < 1e-12


def _by_hand(p: PeriodicPacking, law, free: bool) -> np.ndarray:
    """C (d, d, d, d) of the cell problem assembled by hand: per contact, the Hessian of
    ``law.energy`` over ``[u_a, w_a, u_b, w_b, vec E]`` with ``delta = u_b + w_b x r_bc -
    u_a - w_a x r_ac + E l`` and ``theta = w_b - w_a``; dense K, Xi, born; particle 0's
    translation pinned; ``C = block_tensor(born - Xi^T K^-1 Xi) / V``."""
    n, d = p.num_particles, p.dim
    r = 1 if d == 2 else 3
    k = d + r
    con = np.asarray(p.contacts)
    l, rac, rbc = (np.asarray(x) for x in (p.branch_vector, p.r_ac, p.r_bc))
    rad = np.asarray(p.radii)

    def cross(w, x):
        return w[0] * jnp.array([-x[1], x[0]]) if d == 2 else jnp.cross(w, x)

    def energy(z, lc, ra, rb, g):
        ua, wa, ub, wb = z[:d], z[d:k], z[k : k + d], z[k + d : 2 * k]
        E = z[2 * k :].reshape(d, d)
        delta = ub + cross(wb, rb) - ua - cross(wa, ra) + E @ lc
        return law.energy(delta, wb - wa, g, ContactReference(overlap=0.0))

    with jax.enable_x64(True):
        geometry = ContactGeometry(
            normal=jnp.asarray(l / np.linalg.norm(l, axis=1, keepdims=True)),
            branch=jnp.asarray(l),
            r_ac=jnp.asarray(rac),
            r_bc=jnp.asarray(rbc),
            radius_a=jnp.asarray(rad[con[:, 0]]),
            radius_b=jnp.asarray(rad[con[:, 1]]),
            contact_point=jnp.asarray(np.asarray(p.contact_points)),
        )
        z0 = jnp.zeros((len(con), 2 * k + d * d))
        blocks = np.asarray(jax.vmap(jax.hessian(energy))(z0, l, rac, rbc, geometry))
    size = n * k + d * d
    H = np.zeros((size, size))
    for c, (a, b) in enumerate(con):  # a loop over contacts: the by-hand scatter
        idx = np.concatenate([a * k + np.arange(k), b * k + np.arange(k), n * k + np.arange(d * d)])
        H[np.ix_(idx, idx)] += blocks[c]
    dofs = np.arange(n * k).reshape(n, k)
    q = dofs[1:].ravel() if free else dofs[1:, :d].ravel()  # pin particle 0
    if free:
        q = np.concatenate([dofs[0, d:], q])
    e = n * k + np.arange(d * d)
    K, Xi, born = H[np.ix_(q, q)], H[np.ix_(q, e)], H[np.ix_(e, e)]
    relaxed = Xi.T @ np.linalg.solve(K, Xi)
    return block_tensor(born - relaxed, d) / float(p.volume)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("rotations", ["free", "held"])
def test_coupled_law_matches_the_dense_cell_problem_by_hand(dim, rotations, cell2d, cell3d):
    p = cell2d if dim == 2 else cell3d
    law = CoupledLaw(KN, KS, G, 0.2)  # c^2 < kn G: positive definite
    e = effective_stiffness(p, law, rotations=rotations)
    ref = _by_hand(p, law, rotations == "free")
    assert rel_err(e.C, ref) < 1e-10
    lin = effective_stiffness(p, LinearContactLaw(KN, KS, G), rotations=rotations)
    if rotations == "free":  # the coupling matters (held rotations: theta = 0, it does not)
        assert rel_err(e.C, lin.C) > 1e-6  # 3D: 7e-5 (the twist couples weakly), 2D more
    else:
        assert rel_err(e.C, lin.C) < 1e-12


@pytest.fixture(scope="module")
def soft_disks():
    return random_jammed(24, seed=2).packing


def _pair_potential(p: PeriodicPacking, eps: float = 1.0):
    """U'' and U'(r) of U(r) = eps/2 (1 - r/sigma)^2, sigma = r_a + r_b, and r (M,)."""
    a, b = np.asarray(p.contacts).T
    r = np.linalg.norm(np.asarray(p.branch_vector), axis=1)
    sig = np.asarray(p.radii)[a] + np.asarray(p.radii)[b]
    return eps / sig**2, -(eps / sig) * (1 - r / sig), r


def test_prestressed_law_equals_the_negative_transverse_spring(soft_disks):
    p = soft_disks
    d2U, dU, r = _pair_potential(p)
    assert (dU < 0).all()  # every contact compressed
    n = np.asarray(p.normals)
    pre = Prestressed(LinearContactLaw(d2U, 0.0, 0.0), force=dU[:, None] * n)
    old = LinearContactLaw(d2U, dU / r, 0.0, allow_negative=True)
    e_pre = effective_stiffness(p, pre, rotations="held")
    e_old = effective_stiffness(p, old, rotations="held")
    assert rel_err(e_pre.C, e_old.C) < 1e-10
    assert rel_err(e_pre.affine, e_old.affine) < 1e-10
    # the prestress matters: without the carried forces the answer differs
    e0 = effective_stiffness(p, LinearContactLaw(d2U, 0.0, 0.0), rotations="held")
    assert rel_err(e0.C, e_old.C) > 1e-3
