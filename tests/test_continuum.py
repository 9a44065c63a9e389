"""The microstructural continuum method: [C] as the Hessian of W, the tensors A-H (Hessian
blocks against the explicit sums of eqns 62-67), their symmetries and frame invariance, the
affine moduli of a hexagonal lattice, and solve_continuum against the discrete method."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxgran.continuum import (
    constitutive_matrix,
    constitutive_tensors,
    solve_continuum,
    stress_vector,
)
from jaxgran.conventions import rotation_dim, strain_size
from jaxgran.energy import contact_forces, strain_energy
from jaxgran.errors import SingularSystemError
from jaxgran.kinematics import evaluate_fields, fields_from_strain
from jaxgran.law import LinearContactLaw
from jaxgran.packing import Packing
from jaxgran.stress import paper_to_conjugate, stress_from_loads, stress_measures

TENSORS = ("A", "B", "C", "E", "F", "H")

# jitted helpers: eager JAX compiles every small op; one compile per shape is much faster


@jax.jit
def of_fields(p, law, eps, w0, a):
    """Energy, stress measures of the contact forces and the loads that hold the fields."""
    u, w = evaluate_fields(fields_from_strain(eps, p.dim, omega_mean=w0, a=a), p.X)
    W, (F, Mo) = jax.value_and_grad(lambda uu, ww: strain_energy(p, law, uu, ww), argnums=(0, 1))(
        u, w
    )
    return W, stress_measures(p, *contact_forces(p, law, u, w)), u, F, Mo


def fields_quantities(p, law, eps, w0=None, a=None):
    d = p.dim
    w0 = jnp.zeros(rotation_dim(d)) if w0 is None else jnp.asarray(w0)
    a = jnp.zeros(d) if a is None else jnp.asarray(a)
    return of_fields(p, law, jnp.asarray(eps), w0, a)


def random_packing(rng, d, n=None):
    n = n or (70 if d == 2 else 110)
    side = 4.5 if d == 2 else 3.6
    pos = rng.uniform(0, side, (n, d))
    return Packing.from_arrays(pos, 0.5, gap_tolerance=0.35)


def law_for(d):
    if d == 2:
        return LinearContactLaw(1000.0, 100.0, 100.0)
    return LinearContactLaw(1000.0, 100.0, 50.0, kt=100.0, Gn=20.0, Gs=50.0, Gt=50.0)


def hex_lattice(R=4, radius=0.5, spacing=1.0):
    """A hexagon-shaped patch of a triangular lattice (all bond directions equally often)."""
    ij = np.array([(i, j) for i in range(-R, R + 1) for j in range(-R, R + 1)])
    keep = np.max(np.abs(np.c_[ij, ij.sum(1)]), axis=1) <= R
    ij = ij[keep]
    a1, a2 = np.array([1.0, 0.0]), np.array([0.5, np.sqrt(3) / 2])
    pos = spacing * (ij[:, :1] * a1 + ij[:, 1:] * a2)
    return Packing.from_arrays(pos, radius, gap_tolerance=1e-9)


@pytest.fixture(scope="module")
def packs():
    rng = np.random.default_rng(7)
    return {d: random_packing(rng, d) for d in (2, 3)}


@pytest.mark.parametrize("d", [2, 3])
def test_quadratic_form_is_the_energy_of_the_fields(packs, rng, d):
    p, law = packs[d], law_for(d)
    C = np.asarray(constitutive_matrix(p, law))
    for _ in range(3):
        eps = rng.normal(size=strain_size(d))
        w0, a = rng.normal(size=rotation_dim(d)), rng.normal(size=d)
        W = float(fields_quantities(p, law, eps, w0, a)[0])
        assert 0.5 * float(p.volume) * eps @ C @ eps == pytest.approx(W, rel=1e-12)
    # the conjugate stress vector is [C] eps
    np.testing.assert_allclose(
        stress_vector(p, law, eps), C @ eps, rtol=0, atol=1e-12 * (np.abs(C) @ np.abs(eps)).max()
    )


def test_matrix_methods_and_chunking_agree(packs):
    # the code paths are dimension-agnostic; 3D is covered through the tensors (sums vs [C])
    p, law = packs[2], law_for(2)
    C = np.asarray(constitutive_matrix(p, law))
    scale = np.abs(C).max()
    for kw in ({"method": "hessian"}, {"method": "explicit"}, {"chunk": 7}):
        np.testing.assert_allclose(constitutive_matrix(p, law, **kw), C, rtol=0, atol=1e-13 * scale)
    # per-contact constants are chunked with their contacts: [C] is additive over contacts
    m = p.num_contacts
    kn = np.where(np.arange(m) % 3 == 0, 1000.0, 0.0)
    C1 = constitutive_matrix(p, LinearContactLaw(kn, 0.0, 0.0), chunk=7)
    C2 = constitutive_matrix(p, LinearContactLaw(1000.0 - kn, 0.0, 0.0), chunk=7)
    Cn = constitutive_matrix(p, LinearContactLaw(1000.0, 0.0, 0.0))
    np.testing.assert_allclose(C1 + C2, Cn, rtol=0, atol=1e-13 * np.abs(Cn).max())
    assert np.abs(np.asarray(C1) - np.asarray(Cn) / 3).max() > 1e-3 * np.abs(Cn).max()


@pytest.mark.parametrize("d", [2, 3])
def test_C_symmetric_positive_definite(packs, d):
    p, law = packs[d], law_for(d)
    assert p.rattlers().size < p.num_particles  # connected enough to be stiff
    C = np.asarray(constitutive_matrix(p, law))
    assert np.abs(C - C.T).max() <= 1e-14 * np.abs(C).max()
    # Jacobi-scaled (the blocks carry different length units)
    s = 1 / np.sqrt(np.diag(C))
    w = np.linalg.eigvalsh(s[:, None] * C * s[None, :])
    assert w.min() >= -1e-10 * w.max()
    assert w.min() > 1e-6 * w.max()  # positive definite


def test_C_positive_semidefinite_without_tangential_springs():
    p = hex_lattice(5)
    C = np.asarray(constitutive_matrix(p, LinearContactLaw(1.0, 0.0, 0.0)))
    w = np.linalg.eigvalsh(C)
    assert w.min() >= -1e-10 * w.max()
    assert np.sum(np.abs(w) <= 1e-10 * w.max()) >= 1  # singular: the net spin costs nothing


@pytest.mark.parametrize("d", [2, 3])
def test_tensors_hessian_equal_sums(packs, d):
    p, law = packs[d], law_for(d)
    th = constitutive_tensors(p, law, "hessian")
    ts = constitutive_tensors(p, law, "sums")
    r = rotation_dim(d)
    shapes = {
        "A": (d,) * 4,
        "B": (d,) * 5,
        "C": (d, d, r, d),
        "E": (d,) * 6,
        "F": (d, d, d, r, d),
        "H": (d, r, r, d),
    }
    for k in TENSORS:
        a, b = np.asarray(getattr(th, k)), np.asarray(getattr(ts, k))
        assert a.shape == b.shape == shapes[k], k
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-13 * np.abs(b).max(), err_msg=k)
    # and the tensors rebuild [C]
    C = np.asarray(constitutive_matrix(p, law))
    np.testing.assert_allclose(ts.matrix(), C, rtol=0, atol=1e-13 * np.abs(C).max())


@pytest.mark.parametrize("d", [2, 3])
def test_tensor_symmetries(packs, d):
    t = constitutive_tensors(packs[d], law_for(d), "sums")
    A, E, H = (np.asarray(x) for x in (t.A, t.E, t.H))
    np.testing.assert_allclose(A, np.einsum("ijkl->lkji", A), atol=1e-12 * np.abs(A).max())
    np.testing.assert_allclose(E, np.einsum("ijpklm->mlkpji", E), atol=1e-12 * np.abs(E).max())
    np.testing.assert_allclose(H, np.einsum("ijkl->lkji", H), atol=1e-12 * np.abs(H).max())
    # B and E symmetric in the last two indices (J is symmetric), E also in its first two
    B = np.asarray(t.B)
    np.testing.assert_allclose(B, np.swapaxes(B, 3, 4), atol=1e-12 * np.abs(B).max())
    np.testing.assert_allclose(E, np.swapaxes(E, 0, 1), atol=1e-12 * np.abs(E).max())


@pytest.mark.parametrize("d", [2, 3])
def test_tensors_reproduce_the_stress_of_contact_forces(packs, rng, d):
    p, law = packs[d], law_for(d)
    t = constitutive_tensors(p, law)
    for _ in range(3):
        eps = rng.normal(size=strain_size(d))
        sm = fields_quantities(p, law, eps)[1]
        got = t.stress(eps)
        for name in ("sigma", "T", "M"):
            a, b = np.asarray(getattr(got, name)), np.asarray(getattr(sm, name))
            np.testing.assert_allclose(a, b, rtol=0, atol=1e-12 * np.abs(b).max(), err_msg=name)


def _isotropic_fit(S):
    d = S.shape[0]
    I = np.eye(d)
    b1 = np.einsum("ij,kl->ijkl", I, I)
    b2 = np.einsum("ik,jl->ijkl", I, I) + np.einsum("il,jk->ijkl", I, I)
    coef = np.linalg.lstsq(np.c_[b1.ravel(), b2.ravel()], S.ravel(), rcond=None)[0]
    return coef, S - coef[0] * b1 - coef[1] * b2


def _sym_part(A):
    return 0.25 * (A + A.transpose(1, 0, 2, 3) + A.transpose(0, 1, 3, 2) + A.transpose(1, 0, 3, 2))


@pytest.mark.parametrize("ks", [0.0, 0.3])
def test_hex_lattice_A_is_isotropic(ks):
    p = hex_lattice(5)
    assert p.num_particles == 91 and p.num_contacts == 240
    A = np.asarray(constitutive_tensors(p, LinearContactLaw(1.0, ks, 0.2)).A)
    (lam, mu), rest = _isotropic_fit(_sym_part(A))
    assert np.abs(rest).max() <= 1e-12 * np.abs(A).max()
    # A_ijkl = (|l|^2 / V) sum n_i (kn n_j n_k + ks s_j s_k) n_l over 240 unit bonds
    V = float(p.volume)
    assert lam == pytest.approx(240 * (1 - ks) / 8 / V, rel=1e-12)
    assert mu == pytest.approx(240 * (1 + ks) / 8 / V, rel=1e-12)


def test_hex_lattice_central_springs_poisson_ratio_one_third():
    p = hex_lattice(5)
    A = _sym_part(np.asarray(constitutive_tensors(p, LinearContactLaw(1.0, 0.0, 0.0)).A))
    # Voigt stiffness [sigma_xx, sigma_yy, sigma_xy] = D [eps_xx, eps_yy, 2 eps_xy]
    v = [(0, 0), (1, 1), (0, 1)]
    D = np.array([[A[i, j, k, l] for (k, l) in v] for (i, j) in v])
    S = np.linalg.inv(D)
    assert -S[0, 1] / S[0, 0] == pytest.approx(1 / 3, rel=1e-12)
    assert -S[1, 0] / S[1, 1] == pytest.approx(1 / 3, rel=1e-12)


def _rotation(d, rng):
    if d == 2:
        a = 0.7
        return np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    return q * np.sign(np.linalg.det(q))


@pytest.mark.parametrize("d", [2, 3])
def test_tensors_are_frame_invariant(packs, rng, d):
    p, law = packs[d], law_for(d)
    Q = _rotation(d, rng)
    pr = p.replace(
        positions=jnp.asarray(np.asarray(p.positions) @ Q.T),
        contact_points=jnp.asarray(np.asarray(p.contact_points) @ Q.T),
        origin=jnp.asarray(Q @ np.asarray(p.origin)),
    )
    t, tr = constitutive_tensors(p, law, "sums"), constitutive_tensors(pr, law, "hessian")
    Rr = np.eye(1) if d == 2 else Q  # the rotation index (z in 2D) and the others
    kinds = {"A": "tttt", "B": "ttttt", "C": "ttrt", "E": "tttttt", "F": "tttrt", "H": "trrt"}
    for k, kind in kinds.items():
        x = np.asarray(getattr(t, k))
        for ax, c in enumerate(kind):
            x = np.moveaxis(np.tensordot(Q if c == "t" else Rr, x, axes=(1, ax)), 0, ax)
        y = np.asarray(getattr(tr, k))
        np.testing.assert_allclose(y, x, rtol=0, atol=1e-12 * np.abs(x).max(), err_msg=k)


@pytest.mark.parametrize("d", [2, 3])
def test_solve_continuum_residual_and_round_trip(packs, rng, d):
    p, law = packs[d], law_for(d)
    eps = rng.normal(size=strain_size(d))
    W, sm, u, _, _ = fields_quantities(p, law, eps)
    sol = solve_continuum(p, law, sm)
    C = np.asarray(sol.C)
    sig = np.asarray(paper_to_conjugate(sm))
    assert np.abs(C @ np.asarray(sol.strain) - sig).max() <= 1e-12 * np.abs(sig).max()
    assert float(sol.residual) <= 1e-12
    np.testing.assert_allclose(sol.strain, eps, rtol=0, atol=1e-9 * np.abs(eps).max())
    assert float(sol.energy) == pytest.approx(float(W), rel=1e-10)
    # the same with the conjugate vector; the fields at the centers; relative to a particle
    sol2 = solve_continuum(p, law, sig, C=sol.C)
    np.testing.assert_allclose(sol2.strain, sol.strain, atol=1e-14 * np.abs(eps).max())
    np.testing.assert_allclose(sol.u, u, atol=1e-9 * np.abs(u).max())
    ur, wr = sol.fields_relative_to(5)
    # zero by construction: judged relative to the fields themselves
    assert np.abs(ur[5]).max() < 1e-12 * np.abs(ur).max()
    assert np.abs(wr[5]).max() < 1e-12 * np.abs(wr).max()
    from jaxgran.kinematics import strain_from_fields

    rel = jax.jit(strain_from_fields)(sol.fields_holding(5))
    np.testing.assert_allclose(rel, sol.strain, atol=1e-12 * np.abs(sol.strain).max())
    # a rigid motion apart: same contact deformations, same energy
    assert float(jax.jit(strain_energy)(p, law, ur, wr)) == pytest.approx(
        float(sol.energy), rel=1e-10
    )


def test_singular_C_names_the_undetermined_strains():
    p = hex_lattice(5)
    law = LinearContactLaw(1.0, 0.0, 0.0)
    with pytest.raises(SingularSystemError) as exc:
        solve_continuum(p, law, np.zeros(12))
    msg = str(exc.value)
    assert "singular" in msg and "eps_xy" in msg and "eps_yx" in msg and "kappa_z" in msg
    assert exc.value.kind == "mechanism"
    # least-norm strains on request, for a stress in the range of C: C eps = sigma, and eps
    # has no component along the null space (the strains the stress does not determine)
    C = np.asarray(constitutive_matrix(p, law))
    lam, V = np.linalg.eigh(C)
    null = V[:, lam <= 1e-10 * lam.max()]
    assert 0 < null.shape[1] < 12
    eps0 = np.random.default_rng(3).normal(size=12)
    sigma = C @ eps0
    sol = solve_continuum(p, law, sigma, allow_singular=True)
    eps = np.asarray(sol.strain)
    assert np.linalg.norm(C @ eps - sigma) <= 1e-10 * np.linalg.norm(sigma)
    assert np.linalg.norm(null.T @ eps) <= 1e-10 * np.linalg.norm(eps)
    # and so it is eps0 less its null-space part
    expect = eps0 - null @ (null.T @ eps0)
    assert np.linalg.norm(eps - expect) <= 1e-10 * np.linalg.norm(expect)


def _affine_loads(p, law, eps):
    _, _, _, F, Mo = fields_quantities(p, law, eps)
    return np.asarray(F), np.asarray(Mo)


def test_hex_lattice_discrete_fit_equals_continuum_under_uniform_strain_loading():
    from jaxgran import discrete
    from jaxgran.fit import fit_polynomial_fields

    p = hex_lattice(5)
    law = LinearContactLaw(1000.0, 100.0, 100.0)
    eps = np.zeros(12)
    eps[[0, 1, 2, 3]] = [-2e-4, 1e-4, 1e-4, 3e-4]  # symmetric micro-strain, no net spin
    F, Mo = _affine_loads(p, law, eps)
    interior = np.setdiff1d(np.arange(p.num_particles), np.flatnonzero(np.abs(F).sum(1) > 1e-12))
    assert len(interior) == 61  # the lattice is centrosymmetric: only the rim (30) is loaded
    sol = discrete.solve_discrete(p, law, forces=F, moments=Mo)
    fit = fit_polynomial_fields(p, sol.u, sol.omega)
    cont = solve_continuum(p, law, stress_from_loads(p, jnp.asarray(F), jnp.asarray(Mo)))
    np.testing.assert_allclose(cont.strain, eps, rtol=0, atol=1e-8 * np.abs(eps).max())
    np.testing.assert_allclose(fit.strain, eps, rtol=0, atol=1e-8 * np.abs(eps).max())
    assert np.asarray(fit.R)[:2] == pytest.approx([1.0, 1.0], abs=1e-10)
    ref = int(np.argmin(np.einsum("ij,ij->i", p.X, p.X)))
    u_c, w_c = cont.fields_relative_to(ref)
    np.testing.assert_allclose(u_c, sol.u, rtol=0, atol=1e-10 * np.abs(sol.u).max())


def test_hex_lattice_discrete_fit_approaches_continuum_with_size_under_tractions():
    """Uniform-stress tractions on the rim of a hexagonal patch: the discrete solution has a
    boundary layer the continuum does not, so the fitted strains differ from the continuum's
    by an error that must shrink as the patch grows (side 5 to 10: 91 to 331 disks)."""
    from jaxgran import discrete
    from jaxgran.fit import fit_polynomial_fields
    from jaxgran.loads import uniform_stress_loads

    law = LinearContactLaw(1000.0, 100.0, 100.0)
    sigma = np.array([[-1.0, 0.4], [0.4, -2.0]])
    err = []
    for R in (5, 10):
        p = hex_lattice(R)
        loads = uniform_stress_loads(p, sigma)
        sol = discrete.solve_discrete(p, law, forces=loads.forces, moments=loads.moments)
        fit = fit_polynomial_fields(p, sol.u, sol.omega)
        cont = solve_continuum(p, law, loads.achieved)
        e_c, e_d = np.asarray(cont.strain)[:4], np.asarray(fit.strain)[:4]
        err.append(np.abs(e_d - e_c).max() / np.abs(e_c).max())
        assert np.asarray(fit.R)[:2].min() > 0.98
    # a boundary layer of fixed width: the error falls at least like R^-1/2 (0.0142 -> 0.0088)
    assert err[1] < 0.8 * err[0] and err[0] < 0.05, err
