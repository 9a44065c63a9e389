"""Moduli of jammed periodic soft-sphere packings, ``U(r) = (eps/alpha)(1 - r/sigma)^alpha``
for alpha = 2 and 5/2, with prestress and rotations held: jaxgran (the law
:class:`jaxgran.laws.SoftSpherePotential` with its carried forces, through
:func:`jaxgran.homogenize.effective_stiffness`) against an independent dense computation,
the Schur complement of ``jax.hessian`` of the total pair energy over the affine cell
strain and the particle positions; and jax-md's ``athermal_moduli`` when installed."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxgran.homogenize import effective_stiffness
from jaxgran.law import LinearContactLaw
from jaxgran.laws import SoftSpherePotential, prestressed
from jaxgran.operators import tangent
from jaxgran.packings.jam import SoftSpheres, fire
from jaxgran.periodic import (
    PeriodicPacking,
    detect_periodic_contacts,
    random_jammed,
    remove_rattlers,
)

CASES = [(2, 2.0), (2, 2.5), (3, 2.5)]


def jammed_state(dim: int, alpha: float, seed: int = 3):
    """A jammed periodic packing of U = (1/alpha)(1 - r/sigma)^alpha: jaxgran's FIRE
    jammer for alpha = 2, then (alpha != 2) relaxed again by FIRE in that potential."""
    n = 64 if dim == 2 else 32
    p = random_jammed(n, dim=dim, seed=seed).packing
    x, rad = np.asarray(p.positions), np.asarray(p.radii)
    cell = np.asarray(p.cell)
    L = np.diag(cell)
    if alpha != 2.0:
        system = SoftSpheres(rad, L, 0.2, periodic=True, energy_scale=1.0, exponent=alpha)
        x, F, _ = fire(system, x, ftol=1e-13, max_steps=100000)
        assert np.linalg.norm(F, axis=1).max() < 1e-13
        x = np.mod(x, L)
    con, img = detect_periodic_contacts(x, rad, cell, 0.0)
    l = x[con[:, 1]] + img @ cell - x[con[:, 0]]
    over = np.linalg.norm(l, axis=1) < rad[con[:, 0]] + rad[con[:, 1]]
    pk = PeriodicPacking.from_arrays(x, rad, cell, con[over], img[over], wrap=False)
    return remove_rattlers(pk), int(over.sum())


def dense_moduli(x, rad, L, alpha):
    """(1/V) (W_EE - W_Ev W_vv^-1 W_vE) (d, d, d, d) over E[a, b] = du_a/dX_b, from
    jax.hessian of sum_pairs U(|(I + E) l + v_j - v_i|) over every overlapping pair (nearest
    image), particles without a pair dropped and one particle pinned."""
    n, d = x.shape
    dx0 = x[None, :, :] - x[:, None, :]
    dx0 -= L * np.round(dx0 / L)
    sig = rad[:, None] + rad[None, :]
    r0 = np.linalg.norm(dx0, axis=-1)
    i, j = np.nonzero(np.triu((r0 < sig) & ~np.eye(n, dtype=bool), 1))
    l, sg = jnp.asarray(dx0[i, j]), jnp.asarray(sig[i, j])

    def W(z):
        E = z[: d * d].reshape(d, d)
        v = z[d * d :].reshape(n, d)
        r = jnp.linalg.norm(l @ (jnp.eye(d) + E).T + v[j] - v[i], axis=1)
        return jnp.sum((1.0 - r / sg) ** alpha / alpha)

    with jax.enable_x64(True):
        H = np.asarray(jax.jit(jax.hessian(W))(jnp.zeros(d * d + n * d)))
    used = np.zeros(n, bool)
    used[i], used[j] = True, True
    free = np.repeat(used, d)
    free[np.nonzero(used)[0][0] * d + np.arange(d)] = False  # pin one particle
    q = d * d + np.nonzero(free)[0]
    Hee, Hev, Hvv = H[: d * d, : d * d], H[: d * d, q], H[np.ix_(q, q)]
    C = (Hee - Hev @ np.linalg.solve(Hvv, Hev.T)) / np.prod(L)
    return C.reshape(d, d, d, d), int(used.sum())


def law_as_linear(law, pk):
    """kn = n.S.n and ks from the geometric stiffness (U'/r)(I - nn) of the law's tangent:
    homogenize's LinearContactLaw form of a prestressed central law (rotations held)."""
    S, Kg = tangent(law, pk)
    d = pk.dim
    n = np.asarray(pk.normals)
    kn = np.einsum("ci,cij,cj->c", n, S[:, :d, :d], n)
    ks = np.trace(Kg, axis1=1, axis2=2) / (d - 1)
    return LinearContactLaw(kn, ks, 0.0, allow_negative=True), S, Kg


@pytest.fixture(scope="module", params=CASES, ids=[f"{d}d-alpha{a}" for d, a in CASES])
def state(request):
    d, alpha = request.param
    pk, pairs = jammed_state(d, alpha)
    law = prestressed(SoftSpherePotential(1.0, alpha), pk)
    return d, alpha, pk, pairs, law


def test_law_tangent_is_the_pair_potential_derivatives(state):
    d, alpha, pk, _, law = state
    lin, S, Kg = law_as_linear(law, pk)
    a, b = np.asarray(pk.contacts).T
    sig = np.asarray(pk.radii)[a] + np.asarray(pk.radii)[b]
    r = np.linalg.norm(np.asarray(pk.branch_vector), axis=1)
    h = 1.0 - r / sig
    U2 = (alpha - 1.0) / sig**2 * h ** (alpha - 2.0)  # U''(r), hand-derived
    U1 = -(h ** (alpha - 1.0)) / sig  # U'(r) < 0 (repulsive)
    np.testing.assert_allclose(lin.kn, U2, rtol=1e-12)
    np.testing.assert_allclose(lin.ks, U1 / r, rtol=1e-12)
    np.testing.assert_allclose(np.einsum("cd,cd->c", law.force, pk.normals), U1, rtol=1e-12)


def test_moduli_equal_the_dense_hessian(state):
    d, alpha, pk, pairs, law = state
    C_ref, used = dense_moduli(
        np.asarray(pk.positions), np.asarray(pk.radii), np.diag(np.asarray(pk.cell)), alpha
    )
    assert pairs == pk.num_contacts  # the rattlers removed carried no contact
    lin, _, _ = law_as_linear(law, pk)
    e = effective_stiffness(pk, lin, rotations="held")
    C = np.asarray(e.C)
    ref = np.swapaxes(C_ref, 0, 1)  # jaxgran's C_ijkl = (1/V) d2W / dE_ji dE_kl
    scale = np.abs(ref).max()
    assert np.abs(C - ref).max() <= 1e-8 * scale
    # the prestress and the relaxation both matter at this size
    assert np.abs(np.asarray(e.relaxed)).max() > 0.05 * scale
    e0 = effective_stiffness(pk, LinearContactLaw(lin.kn, 0.0, 0.0), rotations="held")
    assert np.abs(np.asarray(e0.C) - ref).max() > 1e-4 * scale


def test_prestressed_law_in_homogenize_equals_the_dense_hessian(state):
    """The law itself (Prestressed(SoftSpherePotential)) in homogenize, once it takes any
    ContactLaw (issue 11)."""
    d, alpha, pk, _, law = state
    C_ref, _ = dense_moduli(
        np.asarray(pk.positions), np.asarray(pk.radii), np.diag(np.asarray(pk.cell)), alpha
    )
    ref = np.swapaxes(C_ref, 0, 1)
    scale = np.abs(ref).max()
    e_law = effective_stiffness(pk, law, rotations="held")
    assert np.abs(np.asarray(e_law.C) - ref).max() <= 1e-8 * scale


@pytest.mark.slow  # importing jax_md (and flax) alone takes ~10 s
def test_moduli_equal_jax_md(state):
    # optional: pip install ".[validation]"; the dense check above always runs
    pytest.importorskip("jax_md", reason="jax-md not installed (extra 'validation')")
    from jax_md import elasticity, energy, space

    d, alpha, pk, _, law = state
    lin, _, _ = law_as_linear(law, pk)
    e = effective_stiffness(pk, lin, rotations="held")
    L = float(np.asarray(pk.cell)[0, 0])
    with jax.enable_x64(True):
        disp, _ = space.periodic(L)
        efn = energy.soft_sphere_pair(
            disp, sigma=jnp.asarray(2 * np.asarray(pk.radii)), epsilon=1.0, alpha=alpha
        )
        C = np.asarray(
            jax.jit(elasticity.athermal_moduli(efn, cg_tol=1e-10))(jnp.asarray(pk.positions), L)
        )
    np.testing.assert_allclose(e.symmetric(), C, atol=1e-8 * np.abs(C).max())
