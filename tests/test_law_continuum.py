"""The continuum method for any contact law (issue 11): the coupled test law
(tests/coupled_law.py) through constitutive_matrix, constitutive_tensors and
solve_continuum, against [C] = (1/V) sum_c B_c^T H_c B_c assembled here by hand (H_c the
autodiff Hessian of the law's energy of one contact, B_c the Jacobian of the kinematics);
with c = 0 everything equals LinearContactLaw's; a prestressed law's [C] equals the Hessian
of strain_energy_of_strain (the geometric term included)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from coupled_law import CoupledLaw

from jaxgran.continuum import (
    constitutive_matrix,
    constitutive_tensors,
    solve_continuum,
    stress_vector,
)
from jaxgran.conventions import strain_size
from jaxgran.energy import strain_energy_of_strain
from jaxgran.errors import OptionError
from jaxgran.kinematics import contact_deformation_from_strain
from jaxgran.law import LinearContactLaw, Prestressed, contact_geometry, reference_state
from jaxgran.packing import Packing
from jaxgran.stress import stress_measures

TENSORS = ("A", "B", "C", "E", "F", "H")
KN, KS, G = 1000.0, 100.0, 50.0


def random_packing(seed, d):
    n, side = (60, 4.2) if d == 2 else (90, 3.3)
    pos = np.random.default_rng(seed).uniform(0, side, (n, d))
    return Packing.from_arrays(pos, 0.5, gap_tolerance=0.35)


@pytest.fixture(scope="module")
def packs():
    return {d: random_packing(11, d) for d in (2, 3)}


def coupled(p, c_frac=0.6, per_contact=False):
    """CoupledLaw with c = c_frac sqrt(kn G) (positive definite for |c_frac| < 1);
    per_contact: kn and c vary from contact to contact."""
    kn = KN
    if per_contact:
        kn = KN * (1.0 + 0.5 * np.cos(np.arange(p.num_contacts)))
    return CoupledLaw(kn=kn, ks=KS, G=G, c=c_frac * np.sqrt(kn * G))


def rel(a, b):
    """max |a - b| relative to the largest entry of b."""
    a, b = np.asarray(a), np.asarray(b)
    return np.abs(a - b).max() / np.abs(b).max()


# --------------------------------------------------------------------------- by hand


def _per_contact_law(law, m):
    """The law's parameters as (m,) arrays, for vmapping one contact's energy."""
    return jax.tree_util.tree_map(lambda x: jnp.broadcast_to(jnp.asarray(x, float), (m,)), law)


def _one_contact_energy(law, z, geometry, reference):
    d = geometry.normal.shape[-1]
    return law.energy(z[:d], z[d:], geometry, reference)


@jax.jit
def _hand_C(p, law):
    """(1/V) sum_c B_c^T H_c B_c with B_c (M, k, n) the jacfwd of the kinematics and H_c
    (M, k, k) the hessian of the law's energy of each contact at zero deformation."""
    n, m = strain_size(p.dim), p.contacts.shape[0]
    Bd, Bt = jax.jacfwd(lambda e: contact_deformation_from_strain(p, e))(jnp.zeros(n))
    B = jnp.concatenate([Bd, Bt], axis=1)
    hess = jax.vmap(jax.hessian(_one_contact_energy, argnums=1))
    z0 = jnp.zeros((m, B.shape[1]))
    H = hess(_per_contact_law(law, m), z0, contact_geometry(p), reference_state(p))
    return jnp.einsum("can,cab,cbm->nm", B, H, B) / p.volume


@jax.jit
def _hand_forces(p, law, eps):
    delta, theta = contact_deformation_from_strain(p, eps)
    grad = jax.vmap(jax.grad(lambda lw, dd, tt, g, r: lw.energy(dd, tt, g, r), (1, 2)))
    m = p.contacts.shape[0]
    return grad(_per_contact_law(law, m), delta, theta, contact_geometry(p), reference_state(p))


@jax.jit
def _hessian_of_energy(p, law):
    zero = jnp.zeros(strain_size(p.dim))
    return jax.hessian(lambda e: strain_energy_of_strain(p, law, e))(zero) / p.volume


def by_hand_C(p, law):
    with jax.enable_x64(True):
        return np.asarray(_hand_C(p, law))


def by_hand_forces(p, law, eps):
    """Contact forces and couples of the fields of eps: the gradient of each contact's
    energy at its deformation (eqns 3, 5 for the linear law)."""
    with jax.enable_x64(True):
        f, m = _hand_forces(p, law, jnp.asarray(eps))
    return np.asarray(f), np.asarray(m)


# --------------------------------------------------------------------------- c = 0


@pytest.mark.parametrize("d", [2, 3])
def test_uncoupled_law_equals_the_linear_law(packs, d):
    p = packs[d]
    lin = LinearContactLaw(KN, KS, G)  # 3D: kt = ks, Gn = Gs = Gt = G, as CoupledLaw
    law = CoupledLaw(kn=KN, ks=KS, G=G, c=0.0)
    C_lin = np.asarray(constitutive_matrix(p, lin, method="explicit"))
    for method in ("jacobian", "hessian"):
        assert rel(constitutive_matrix(p, law, method=method), C_lin) <= 1e-12, method
    t_lin = constitutive_tensors(p, lin, "sums")
    t = constitutive_tensors(p, law)
    for k in TENSORS:
        assert rel(getattr(t, k), getattr(t_lin, k)) <= 1e-12, k


# --------------------------------------------------------------------------- c != 0


@pytest.mark.parametrize("d", [2, 3])
def test_coupled_C_is_the_hand_assembled_hessian(packs, d):
    p = packs[d]
    law = coupled(p)
    C_hand = by_hand_C(p, law)
    # the coupling matters: [C] differs from c = 0 by much more than round-off
    assert rel(by_hand_C(p, law.replace(c=0.0 * law.c)), C_hand) > 1e-3
    for method in ("jacobian", "hessian"):
        C = np.asarray(constitutive_matrix(p, law, method=method))
        assert rel(C, C_hand) <= 1e-12, method
        assert np.abs(C - C.T).max() <= 1e-14 * np.abs(C).max()
        w = np.linalg.eigvalsh(C)
        assert w.min() >= -1e-12 * np.abs(w).max()  # positive semidefinite
    # the conjugate stress vector is [C] eps
    eps = np.random.default_rng(5).normal(size=strain_size(d))
    assert rel(stress_vector(p, law, eps), C_hand @ eps) <= 1e-12


def test_coupled_C_per_contact_parameters_and_chunks(packs):
    # the chunked sum (full chunks by lax.scan plus the rest) slices per-contact parameters
    # with their contacts
    p = packs[2]
    law = coupled(p, c_frac=-0.7, per_contact=True)
    C_hand = by_hand_C(p, law)
    assert p.num_contacts % 7 != 0
    for method, chunk in (("jacobian", 7), ("hessian", 7)):
        C = constitutive_matrix(p, law, method=method, chunk=chunk)
        assert rel(C, C_hand) <= 1e-12, (method, chunk)


@pytest.mark.parametrize("d", [2, 3])
def test_coupled_tensors_are_the_blocks_of_C(packs, d):
    p = packs[d]
    law = coupled(p)
    t = constitutive_tensors(p, law)
    # [C] rebuilt from A-H through eqns 59-61 is the hand-assembled [C]
    assert rel(t.matrix(), by_hand_C(p, law)) <= 1e-12
    # and eqns 59-61 give the stress measures (eqns 45, 50, 58) of the contact forces
    rng = np.random.default_rng(d)
    for _ in range(2):
        eps = rng.normal(size=strain_size(d))
        sm = stress_measures(p, *by_hand_forces(p, law, eps))
        got = t.stress(eps)
        for name in ("sigma", "T", "M"):
            assert rel(getattr(got, name), getattr(sm, name)) <= 1e-12, name


@pytest.mark.parametrize("d", [2, 3])
def test_solve_continuum_with_the_coupled_law(packs, d):
    p = packs[d]
    law = coupled(p)
    eps0 = np.random.default_rng(3).normal(size=strain_size(d))
    # the paper's stress measures of the contact forces of the fields of eps0
    sm = stress_measures(p, *by_hand_forces(p, law, eps0))
    sol = solve_continuum(p, law, sm)
    assert float(sol.residual) <= 1e-12
    # the strain is recovered, judged in the energy norm of the hand-assembled [C]
    C = by_hand_C(p, law)
    de = np.asarray(sol.strain) - eps0
    assert np.sqrt(de @ C @ de) <= 1e-9 * np.sqrt(eps0 @ C @ eps0)
    W = 0.5 * float(p.volume) * eps0 @ C @ eps0
    assert float(sol.energy) == pytest.approx(W, rel=1e-9)


def test_explicit_sums_only_for_the_linear_law(packs):
    p = packs[2]
    law = coupled(p)
    with pytest.raises(OptionError, match="'jacobian' or 'hessian'"):
        constitutive_matrix(p, law, method="explicit")
    for method in ("sums", "explicit"):
        with pytest.raises(OptionError, match="'hessian'"):
            constitutive_tensors(p, law, method)
    pre = Prestressed(LinearContactLaw(KN, KS, G), force=np.zeros((p.num_contacts, 2)))
    with pytest.raises(OptionError, match="CoupledLaw|Prestressed"):
        constitutive_matrix(p, pre, method="explicit")


# --------------------------------------------------------------------------- prestress


@pytest.mark.parametrize(("d", "base"), [(2, "coupled"), (3, "linear")])
def test_prestressed_C_is_the_hessian_of_the_strain_energy(packs, d, base):
    p = packs[d]
    m = p.num_contacts
    rng = np.random.default_rng(17 + d)
    n = np.asarray(p.normals)
    length = np.linalg.norm(np.asarray(p.branch_vector), axis=1)
    # compressive normal forces (a few % of kn |l|) and some tangential force
    fn = -0.05 * KN * length * rng.uniform(0.5, 1.5, m)
    force = fn[:, None] * n + 0.01 * KN * length[:, None] * rng.normal(size=(m, d))
    inner = LinearContactLaw(KN, KS, G) if base == "linear" else coupled(p)
    law = Prestressed(inner, force=force)
    with jax.enable_x64(True):
        C_ref = np.asarray(_hessian_of_energy(p, law))  # jax.hessian of W(eps), by hand
    assert rel(constitutive_matrix(p, inner), C_ref) > 1e-3  # the geometric term matters
    # 2D: the chunked sum slices the carried forces with their contacts
    for method, chunk in [("jacobian", 1024)] + ([("jacobian", 7)] if d == 2 else []):
        C = constitutive_matrix(p, law, method=method, chunk=chunk)
        assert rel(C, C_ref) <= 1e-12, (method, chunk)
