"""Exact homogenized stiffness of periodic packings: closed forms, bounds, symmetries,
an independent dense computation and (if installed) jax-md's athermal moduli."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxgran.cli.homogenize import format_report
from jaxgran.errors import ContactLawError, OptionError, SingularSystemError
from jaxgran.homogenization import cell
from jaxgran.homogenize import (
    cell_as_packing,
    cell_constitutive_matrix,
    compare_with_continuum,
    effective_stiffness,
    homogenize_report,
    isotropic_tensor,
    mandel,
    moduli,
    polynomial_estimate,
    relax_mean_rotation,
    sweep,
    symmetrize,
    uniform_strain_tensor,
)
from jaxgran.law import LinearContactLaw
from jaxgran.periodic import (
    PeriodicPacking,
    cubic_lattice,
    hexagonal_lattice,
    jittered_hexagonal,
    random_jammed,
    square_lattice,
)

SQ3 = np.sqrt(3.0)


def assert_near(actual, desired, rel, scale=None):
    """``|actual - desired| <= rel * scale`` entrywise, ``scale`` by default the largest
    entry of ``desired`` (or of ``actual``): a tolerance relative to what is judged."""
    actual, desired = np.asarray(actual, dtype=float), np.asarray(desired, dtype=float)
    if scale is None:
        scale = max(np.abs(desired).max(initial=0.0), np.abs(actual).max(initial=0.0))
    assert scale > 0 or np.array_equal(actual, desired)
    np.testing.assert_allclose(actual, desired, rtol=0, atol=rel * scale)


@pytest.fixture(scope="module")
def jammed():
    return random_jammed(64, seed=3)


@pytest.fixture(scope="module")
def jammed3d():
    return random_jammed(32, seed=1, dim=3)


# --------------------------------------------------------------------------- lattices


# 2D triangular lattice, spacing a, one particle per primitive cell of area V0 = sqrt(3)/2 a^2,
# three contacts a particle (directions 0, 60, 120 degrees). The affine field is exact (each
# particle is a centre of inversion, so the affine forces and moments balance) and on
# symmetric strains
#   w = (a^2 / 2 V0) sum_c [kn (n.eps.n)^2 + ks (s.eps.n)^2]
#     = (a^2 / 2 V0) sum_c [(kn - ks)(n.eps.n)^2 + ks |eps n|^2].
# With sum_c n_i n_j = 3/2 d_ij and sum_c n_i n_j n_k n_l = 3/8 (d_ij d_kl + d_ik d_jl + d_il d_jk):
#   w = (1/sqrt3) [3/8 (kn - ks) (tr eps)^2 + (3/4 (kn - ks) + 3/2 ks) eps:eps]
# and, matching w = lambda/2 (tr eps)^2 + mu eps:eps,
#   lambda = sqrt3 (kn - ks) / 4,   mu = sqrt3 (kn + ks) / 4,   K = lambda + mu = sqrt3 kn / 2,
#   nu = (K - mu)/(K + mu) = (kn - ks)/(3 kn + ks)   (1/3 for central springs, lambda = mu).
@pytest.mark.parametrize("primitive", [True, False])
@pytest.mark.parametrize(("ks", "G"), [(0.0, 0.0), (0.3, 0.1)])
def test_hexagonal_lattice_closed_form(primitive, ks, G):
    kn, radius = 2.0, 0.7
    p = hexagonal_lattice(2, 2, radius=radius, primitive=primitive)
    law = LinearContactLaw(kn, ks, G)
    for rot, mr in (("free", False), ("held", False), ("free", True)):
        e = effective_stiffness(p, law, rotations=rot, mean_rotation=mr)
        m = e.moduli()
        assert m.bulk == pytest.approx(SQ3 * kn / 2, rel=1e-12)
        assert m.shear == pytest.approx(SQ3 * (kn + ks) / 4, rel=1e-12)
        assert m.poisson == pytest.approx((kn - ks) / (3 * kn + ks), rel=1e-12)
        assert m.anisotropy < 1e-12
        assert_near(e.symmetric(), isotropic_tensor(SQ3 * kn / 2, SQ3 * (kn + ks) / 4, 2), 1e-12)
        # exact and affine coincide on symmetric strains, and fully unless the mean
        # rotation is free to relax the skew part
        assert_near(e.symmetric(), symmetrize(e.affine), 1e-12)
        if rot == "held" or mr:
            assert_near(e.C, e.affine, 1e-12)
    if ks == 0.0:
        lam_mu = SQ3 * kn / 4
        assert_near(e.symmetric(), isotropic_tensor(2 * lam_mu, lam_mu, 2), 1e-12)


# Square lattice, spacing a, one particle per cell of area a^2, contacts along x and y.
# With delta = E l: the x-contact stretches by a E_xx and slides by a E_yx, so
#   sigma_xx = kn E_xx, sigma_xy = (1/a^2) l_x f_y = ks E_yx:  C_xxxx = kn, C_xyyx = ks, C_xyxy = 0
# with rotations held (stress-index convention sigma_ij = C_ijkl E_kl). On symmetric strains
#   w = 1/2 [kn (eps_xx^2 + eps_yy^2) + 2 ks eps_xy^2]  ->  Csym_xxxx = kn, Csym_xxyy = 0,
#   Csym_xyxy = ks / 2, Zener ratio 2 Csym_xyxy / (Csym_xxxx - Csym_xxyy) = ks / kn.
# With free rotations the common particle rotation relaxes the skew part:
#   C_xyxy = C_xyyx = ks / 2.
def test_square_lattice_closed_form():
    kn, ks = 3.0, 0.6
    p = square_lattice(3, 2, radius=0.4)
    law = LinearContactLaw(kn, ks, 0.2)
    held = effective_stiffness(p, law, rotations="held")
    C = held.C
    assert C[0, 0, 0, 0] == pytest.approx(kn) and C[1, 1, 1, 1] == pytest.approx(kn)
    assert C[0, 1, 1, 0] == pytest.approx(ks) and C[1, 0, 0, 1] == pytest.approx(ks)
    assert abs(C[0, 1, 0, 1]) < 1e-12 and abs(C[0, 0, 1, 1]) < 1e-12
    free = effective_stiffness(p, law)
    assert free.C[0, 1, 0, 1] == pytest.approx(ks / 2) and free.C[0, 1, 1, 0] == pytest.approx(
        ks / 2
    )
    for e in (held, free):
        S = e.symmetric()
        assert S[0, 1, 0, 1] == pytest.approx(ks / 2)
        assert e.moduli().zener == pytest.approx(ks / kn)
        assert_near(mandel(e.C), np.diag([kn, kn, ks]), 1e-12)


# 3D: simple cubic (spacing a, V0 = a^3, contacts along the axes): C_xxxx = kn/a, C_xxyy = 0,
# Csym_xyxy = ks/(2a). fcc with central springs k (cube side a, 4 spheres and 24 contacts a
# cube, |l|^2 = a^2/2): C_ijkl = (4/a^3)(k a^2/2) sum_6 n_i n_j n_k n_l, so
# C11 = 2k/a, C12 = C44 = k/a (the Cauchy relation of central forces).
def test_cubic_lattices_closed_form():
    kn, ks, radius = 2.0, 0.5, 0.5
    sc = cubic_lattice(2, radius=radius, kind="simple")
    a = 2 * radius
    e = effective_stiffness(sc, LinearContactLaw(kn, ks, 0.1))
    M = e.mandel()
    assert_near(M, np.diag([kn / a] * 3 + [ks / a] * 3), 1e-12)
    fcc = cubic_lattice(1, radius=radius, kind="fcc")
    a = 2 * np.sqrt(2) * radius
    for rot in ("held", "free"):  # free with ks = G = 0: the rotations are dropped
        e = effective_stiffness(fcc, LinearContactLaw(kn, 0.0, 0.0), rotations=rot)
        S = e.symmetric()
        assert S[0, 0, 0, 0] == pytest.approx(2 * kn / a, rel=1e-12)
        assert S[0, 0, 1, 1] == pytest.approx(kn / a, rel=1e-12)
        assert S[1, 2, 1, 2] == pytest.approx(kn / a, rel=1e-12)
        assert_near(e.C, e.affine, 1e-12) if rot == "held" else None
    assert e.stats["dropped"] == 4 * 3


# --------------------------------------------------------------------------- random packings


def test_random_packing_relaxes_below_the_affine_bound(jammed):
    p = jammed.packing
    law = LinearContactLaw(1.0, 0.4, 0.05)
    A = uniform_strain_tensor(p, law)
    for rot, mr in (("free", False), ("held", False), ("free", True)):
        e = effective_stiffness(p, law, rotations=rot, mean_rotation=mr)
        assert_near(e.affine, A, 1e-13)  # Born part = eqn 62
        assert_near(e.C, e.affine - e.relaxed, 1e-14)
        # major symmetry C_ijkl = C_lkji (energy Hessian)
        assert_near(e.C, e.C.transpose(3, 2, 1, 0), 1e-13)
        # affine - exact is PSD on all strains the tensor acts on (and clearly non-zero)
        d = 2
        H = np.swapaxes(e.relaxed, 0, 1).reshape(d * d, d * d)
        ev = np.linalg.eigvalsh(0.5 * (H + H.T))
        assert ev.min() > -1e-12 * np.abs(ev).max()
        assert np.linalg.eigvalsh(mandel(e.relaxed)).min() > 1e-3 * np.abs(ev).max()
        m, ma = e.moduli(), moduli(A)
        assert m.bulk < 0.95 * ma.bulk and m.shear < 0.95 * ma.shear
        assert e.stats["residual"] < 1e-12
    free = effective_stiffness(p, law)
    # free rotations: classical elasticity -- the minor symmetries, skew strains cost nothing
    assert_near(free.C, free.C.transpose(1, 0, 2, 3), 1e-13)
    skew = np.array([[0.0, 1.0], [-1.0, 0.0]])
    assert_near(free.stress(skew), 0.0, 1e-13, scale=np.abs(free.C).max())
    # relaxing the mean rotation of the micropolar answer gives the free one
    mp = effective_stiffness(p, law, mean_rotation=True)
    assert_near(relax_mean_rotation(mp.C), free.C, 1e-12)
    # holding the rotations stiffens
    held = effective_stiffness(p, law, rotations="held")
    assert np.linalg.eigvalsh(mandel(held.C) - mandel(free.C)).min() > -1e-12


def test_fluctuation_minimizes_the_energy(jammed):
    """W(E, q*) from the returned fluctuation equals 1/2 V E:C:E, and perturbing q raises W."""
    p = jammed.packing
    law = LinearContactLaw(1.0, 0.4, 0.05)
    e = effective_stiffness(p, law)
    E = np.array([[0.3, -0.2], [0.5, -0.1]])
    q = np.einsum("kl,klpj->pj", E, e.fluctuation)  # (N, 3) [v, phi]
    a, b = np.asarray(p.contacts).T
    l, n = np.asarray(p.branch_vector), np.asarray(p.normals)
    s = np.stack([-n[:, 1], n[:, 0]], 1)
    rac, rbc = np.asarray(p.r_ac), np.asarray(p.r_bc)

    def W(q):
        v, w = q[:, :2], q[:, 2]
        cr = lambda w, r: w[:, None] * np.stack([-r[:, 1], r[:, 0]], 1)  # noqa: E731
        dl = v[b] - v[a] + l @ E.T + cr(w[b], rbc) - cr(w[a], rac)
        th = w[b] - w[a]
        return 0.5 * np.sum(1.0 * (dl * n).sum(1) ** 2 + 0.4 * (dl * s).sum(1) ** 2 + 0.05 * th**2)

    V = float(p.volume)
    assert W(q) / V == pytest.approx(e.energy_density(E), rel=1e-10)
    rng = np.random.default_rng(0)
    for _ in range(3):
        assert W(q + 1e-3 * rng.normal(size=q.shape)) > W(q)


def test_dense_path_agrees_and_differentiates(jammed):
    p = jammed.packing
    law = LinearContactLaw(1.0, 0.4, 0.05)
    for rot, mr in (("held", False), ("free", True)):
        sp_ = effective_stiffness(p, law, rotations=rot, mean_rotation=mr)

        def dense(law, rot=rot, mr=mr):
            e = effective_stiffness(p, law, rotations=rot, mean_rotation=mr, method="dense")
            return e.C, e.fluctuation

        with jax.enable_x64(True):
            C, fl = jax.jit(dense)(law)
        assert_near(np.asarray(C), sp_.C, 1e-12)
        assert_near(np.asarray(fl), sp_.fluctuation, 1e-10)

    def bulk(k):  # k = (kn, ks, G)
        C = effective_stiffness(p, LinearContactLaw(k[0], k[1], k[2]), method="dense").C
        return (C[0, 0, 0, 0] + C[1, 1, 1, 1] + C[0, 0, 1, 1] + C[1, 1, 0, 0]) / 4

    def bulk_sparse(k):
        return effective_stiffness(p, LinearContactLaw(*k)).moduli().bulk

    k0 = np.array([1.0, 0.4, 0.05])
    with jax.enable_x64(True):
        g = np.asarray(jax.jit(jax.grad(bulk))(jnp.asarray(k0)))
    h = 1e-6
    fd = [
        (bulk_sparse(k0 + h * np.eye(3)[i]) - bulk_sparse(k0 - h * np.eye(3)[i])) / (2 * h)
        for i in range(3)
    ]
    np.testing.assert_allclose(g, np.asarray(fd), rtol=1e-6)
    # C is homogeneous of degree 1 in the spring constants (Euler)
    assert float(g @ k0) == pytest.approx(bulk_sparse(k0), rel=1e-10)


def test_per_contact_law_and_3d_random(jammed3d):
    p = jammed3d.packing
    rng = np.random.default_rng(2)
    m = p.num_contacts
    law = LinearContactLaw(rng.uniform(0.5, 1.5, m), rng.uniform(0.1, 0.5, m), 0.05)
    e = effective_stiffness(p, law)
    assert e.C.shape == (3, 3, 3, 3)
    assert_near(e.C, e.C.transpose(3, 2, 1, 0), 1e-12)
    assert_near(e.C, e.C.transpose(1, 0, 2, 3), 1e-12)
    assert np.linalg.eigvalsh(mandel(e.relaxed)).min() > 0
    assert_near(e.affine, uniform_strain_tensor(p, law), 1e-12)
    mp = effective_stiffness(p, law, mean_rotation=True)
    assert_near(relax_mean_rotation(mp.C), e.C, 1e-12)


# --------------------------------------------------------------------------- prestress


def _harmonic_law(p: PeriodicPacking, eps: float = 1.0) -> LinearContactLaw:
    """kn = U''(r), ks = U'(r)/r for U(r) = eps/2 (1 - r/sigma)^2, sigma = r_a + r_b."""
    a, b = np.asarray(p.contacts).T
    r = np.linalg.norm(np.asarray(p.branch_vector), axis=1)
    sig = np.asarray(p.radii)[a] + np.asarray(p.radii)[b]
    return LinearContactLaw(
        eps / sig**2, -(eps / sig) * (1 - r / sig) / r, 0.0, allow_negative=True
    )


def _dense_pair_potential_mandel(pos, rad, L, eps=1.0):
    """Independent check: Mandel matrix of (1/V) d2U/deps2 with the non-affine correction,
    from jax.hessian of the total harmonic energy over all overlapping pairs (minimum image)
    with respect to the displacements and the symmetric strain (Mandel coordinates)."""
    n, d = pos.shape
    dx0 = pos[None, :, :] - pos[:, None, :]
    dx0 -= L * np.round(dx0 / L)
    sig = rad[:, None] + rad[None, :]
    r0 = np.linalg.norm(dx0, axis=-1)
    i, j = np.nonzero(np.triu((r0 < sig) & ~np.eye(n, dtype=bool), 1))
    dxp, sg = jnp.asarray(dx0[i, j]), jnp.asarray(sig[i, j])
    pairs = [(0, 0), (1, 1), (0, 1)] if d == 2 else [(0, 0), (1, 1), (2, 2), (1, 2), (0, 2), (0, 1)]
    ne = len(pairs)

    def U(x):
        v = x[: n * d].reshape(n, d)
        e = x[n * d :]
        E = jnp.zeros((d, d))
        for k, (a, b) in enumerate(pairs):
            f = 1.0 if a == b else 1.0 / np.sqrt(2.0)
            E = E.at[a, b].add(f * e[k])
            if a != b:
                E = E.at[b, a].add(f * e[k])
        dx = dxp @ (jnp.eye(d) + E).T + v[j] - v[i]
        r = jnp.linalg.norm(dx, axis=1)
        return jnp.sum(0.5 * eps * (1 - r / sg) ** 2)

    with jax.enable_x64(True):
        H = np.asarray(jax.jit(jax.hessian(U))(jnp.zeros(n * d + ne)))
    Hvv, Hve, Hee = H[: n * d, : n * d], H[: n * d, n * d :], H[n * d :, n * d :]
    return (Hee - Hve.T @ np.linalg.pinv(Hvv, rcond=1e-10, hermitian=True) @ Hve) / L**d


@pytest.mark.parametrize("dim", [2, 3])
def test_prestressed_soft_spheres_match_the_pair_potential_hessian(dim, jammed, jammed3d):
    res = jammed if dim == 2 else jammed3d
    p = res.packing
    e = effective_stiffness(p, _harmonic_law(p), rotations="held")
    L = float(np.asarray(p.cell)[0, 0])
    ref = _dense_pair_potential_mandel(np.asarray(p.positions), np.asarray(p.radii), L)
    np.testing.assert_allclose(e.mandel(), ref, atol=1e-9 * np.abs(ref).max())
    # and the prestress matters: with ks = 0 the answer differs
    law0 = LinearContactLaw(_harmonic_law(p).kn, 0.0, 0.0)
    e0 = effective_stiffness(p, law0, rotations="held")
    assert np.abs(e0.mandel() - ref).max() > 1e-3 * np.abs(ref).max()


@pytest.mark.slow  # importing jax_md (and flax) alone takes ~10 s
@pytest.mark.parametrize("dim", [2, 3])
def test_prestressed_soft_spheres_match_jax_md(dim, jammed, jammed3d):
    # optional: pip install ".[validation]"; the dense pair-potential check above always runs
    pytest.importorskip("jax_md", reason="jax-md not installed (extra 'validation')")
    from jax_md import elasticity, energy, space

    res = jammed if dim == 2 else jammed3d
    p = res.packing
    e = effective_stiffness(p, _harmonic_law(p), rotations="held")
    L = float(np.asarray(p.cell)[0, 0])
    with jax.enable_x64(True):
        disp, _ = space.periodic(L)
        efn = energy.soft_sphere_pair(
            disp, sigma=jnp.asarray(2 * np.asarray(p.radii)), epsilon=1.0, alpha=2.0
        )
        C = np.asarray(
            jax.jit(elasticity.athermal_moduli(efn, cg_tol=1e-10))(jnp.asarray(p.positions), L)
        )
        iso = elasticity.extract_isotropic_moduli(jnp.asarray(C))
    np.testing.assert_allclose(e.symmetric(), C, atol=1e-8 * np.abs(C).max())
    m = e.moduli()
    assert m.bulk == pytest.approx(float(iso["B"]), rel=1e-7)
    assert m.shear == pytest.approx(float(iso["G"]), rel=1e-7)
    assert m.poisson == pytest.approx(float(iso["nu"]), rel=1e-7)
    # the agreement is not that of two affine (Born) estimates: the relaxation is large
    relax = np.abs(np.asarray(e.relaxed)).max()
    assert relax > 0.05 * np.abs(np.asarray(e.affine)).max()


# --------------------------------------------------------------------------- moduli


def test_moduli_of_isotropic_and_cubic_tensors():
    for d in (2, 3):
        C = isotropic_tensor(2.0, 0.7, d)
        m = moduli(C)
        assert (m.bulk, m.shear, m.zener) == pytest.approx((2.0, 0.7, 1.0))
        assert m.anisotropy == pytest.approx(0.0, abs=1e-14)
        nu = (2 - 0.7) / 2.7 if d == 2 else (6 - 1.4) / (2 * 6.7)
        assert m.poisson == pytest.approx(nu)
        lam = 2.0 - 2 * 0.7 / d
        assert m.longitudinal == pytest.approx(lam + 1.4)
        ev = np.linalg.eigvalsh(mandel(C))
        np.testing.assert_allclose(ev, sorted([d * 2.0] + [1.4] * (len(ev) - 1)))
    # 3D Voigt averages: G_V = (C11 + C22 + C33 - C12 - C13 - C23 + 3 (C44 + C55 + C66)) / 15
    C = np.zeros((3, 3, 3, 3))
    c11, c12, c44 = 5.0, 2.0, 1.0
    for i in range(3):
        for j in range(3):
            C[i, i, j, j] = c11 if i == j else c12
            if i != j:
                C[i, j, i, j] = C[i, j, j, i] = c44
    m = moduli(C)
    assert m.bulk == pytest.approx((c11 + 2 * c12) / 3)
    assert m.shear == pytest.approx((3 * c11 - 3 * c12 + 9 * c44) / 15)
    assert m.zener == pytest.approx(2 * c44 / (c11 - c12))
    assert m.anisotropy > 0.05


# --------------------------------------------------------------------------- continuum, sweep


def test_compare_and_polynomial_estimate(jammed):
    p = jammed.packing
    law = LinearContactLaw(1.0, 0.4, 0.05)
    cmp_ = compare_with_continuum(p, law)
    assert cmp_["ratio_uniform_strain"]["bulk"] > 1.05
    assert cmp_["ratio_uniform_strain"]["shear"] > 1.05
    # the condensed polynomial fields relax a little, but stay far above the exact answer
    assert 1.0 < cmp_["ratio_polynomial"]["shear"] <= cmp_["ratio_uniform_strain"]["shear"]
    assert cmp_["distance_uniform_strain"] > 0.05
    A = relax_mean_rotation(uniform_strain_tensor(p, law))
    Cp = polynomial_estimate(p, law)
    assert np.linalg.eigvalsh(mandel(A) - mandel(Cp)).min() > -1e-12
    # a lattice: every estimate is exact
    lat = hexagonal_lattice(4, 4)
    c = compare_with_continuum(lat, law, polynomial=False)
    assert c["ratio_uniform_strain"]["shear"] == pytest.approx(1.0, abs=1e-12)


def test_cell_matrix_equals_the_continuum_module(jammed):
    from jaxgran import continuum

    p = jammed.packing
    rng = np.random.default_rng(4)
    law = LinearContactLaw(rng.uniform(0.5, 1.5, p.num_contacts), 0.3, 0.07)
    mine = cell_constitutive_matrix(p, law)
    theirs = np.asarray(continuum.constitutive_matrix(cell_as_packing(p), law))
    assert mine.shape == (12, 12)
    np.testing.assert_allclose(mine, theirs, atol=1e-12 * np.abs(theirs).max())
    # its first-order block is eqn 62's A (energy order: rows eps_ij row-major)
    A = uniform_strain_tensor(p, law)
    assert_near(mine[:4, :4], np.swapaxes(A, 0, 1).reshape(4, 4), 1e-12)


def test_sweep_matches_closed_form_and_direct_solves():
    lat = hexagonal_lattice(2, 2)
    s = sweep(lat, [0.0, 0.5, 1.0], [0.0, 0.2], kn=2.0)
    assert s["bulk"].shape == (3, 2)
    np.testing.assert_allclose(s["bulk"], SQ3, rtol=1e-12)
    np.testing.assert_allclose(
        s["shear"][:, 0], SQ3 * 2 * (1 + np.array([0, 0.5, 1])) / 4, rtol=1e-12
    )
    jit = jittered_hexagonal(3, 3, jitter=0.06, seed=4)
    s = sweep(jit, [0.2, 0.8], [0.05], rotations="held")
    for i, r in enumerate([0.2, 0.8]):
        m = effective_stiffness(jit, LinearContactLaw(1.0, r, 0.05), rotations="held").moduli()
        assert s["shear"][i, 0] == pytest.approx(m.shear, rel=1e-12)
        assert s["shear_affine"][i, 0] > s["shear"][i, 0]


# --------------------------------------------------------------------------- report, errors


def test_report_is_json_ready_and_formats(jammed):
    rep = homogenize_report(jammed.packing, LinearContactLaw(1.0, 0.4, 0.05))
    text = json.dumps(rep)
    assert "uniform_strain" in text
    assert np.asarray(rep["C"]).shape == (2, 2, 2, 2)
    out = format_report(rep)
    for word in ("bulk", "shear", "poisson", "Mandel", "uniform_strain / exact", "unknowns"):
        assert word in out
    rep3 = homogenize_report(
        hexagonal_lattice(primitive=True),
        LinearContactLaw([1.0, 2.0, 3.0], 0.1, 0.0),
        polynomial=False,
    )
    assert "kn=[1..3]" in format_report(rep3)


def test_two_interpenetrating_clusters_are_pinned_apart():
    lat = jittered_hexagonal(2, 2, jitter=0.05, seed=3)
    pos, cell = np.asarray(lat.positions), np.asarray(lat.cell)
    con, img = np.asarray(lat.contacts), np.asarray(lat.image)
    n = lat.num_particles
    two = PeriodicPacking.from_arrays(
        np.concatenate([pos, pos + [0.31, 0.17]]),
        0.5,
        cell,
        contacts=np.concatenate([con, con + n]),
        image=np.concatenate([img, img]),
        wrap=False,
    )
    law = LinearContactLaw(1.0, 0.3, 0.1)
    one = effective_stiffness(lat, law)
    both = effective_stiffness(two, law)
    assert both.stats["clusters"] == 2 and both.stats["pinned"] == [0, n]
    assert_near(both.C, 2 * one.C, 1e-12)


def test_errors():
    lat = hexagonal_lattice(2, 2)
    law = LinearContactLaw(1.0, 0.2, 0.1)
    with pytest.raises(OptionError, match="mean_rotation"):
        effective_stiffness(lat, law, rotations="held", mean_rotation=True)
    with pytest.raises(OptionError, match="rotations"):
        effective_stiffness(lat, law, rotations="fixed")
    with pytest.raises(ContactLawError, match="per-contact"):
        effective_stiffness(lat, LinearContactLaw(np.ones(5), 0.1, 0.1))
    # a square lattice with central springs only: rows slide freely -> a mechanism
    with pytest.raises(SingularSystemError):
        effective_stiffness(square_lattice(3, 3), LinearContactLaw(1.0, 0.0, 0.0), rotations="held")


# Issue 10, item 1: a one-particle hexagonal cell with central springs only has K = 0
# exactly; the rotation row's strain coupling is round-off (-1.3e-16, and its value depends
# on the CPU's fused multiply-adds). The zero-stiffness test must judge it against the
# cell's own stiffness scale, not an absolute threshold.
@pytest.mark.parametrize("roundoff", [0.0, -1.33e-16, 3e-15])
def test_zero_stiffness_cell_with_roundoff_coupling(roundoff):
    from jaxgran.homogenize import _assemble, _reduce

    kn, radius = 2.0, 0.7
    p = hexagonal_lattice(1, 1, radius=radius, primitive=True)
    law = LinearContactLaw(kn, 0.0, 0.0)
    with jax.enable_x64(True):
        sys_ = _assemble(p, law, True)
    assert abs(sys_.K).max() == 0.0
    sys_.Xi[2] = 0.0
    sys_.Xi[2, 1:3] = roundoff  # the rotation row's coupling to E_xy, E_yx
    keep, pinned, B, ncomp, dropped = _reduce(sys_, p, True, False)
    assert not keep.any() and dropped == 3
    e = effective_stiffness(p, law)
    assert e.moduli().bulk == pytest.approx(SQ3 * kn / 2, rel=1e-12)


def test_zero_stiffness_dof_loaded_by_the_strain_is_reported():
    # the guard still fires: a dof without stiffness whose coupling is not round-off
    from jaxgran.homogenize import _assemble, _reduce

    p = hexagonal_lattice(1, 1, radius=0.7, primitive=True)
    with jax.enable_x64(True):
        sys_ = _assemble(p, LinearContactLaw(2.0, 0.0, 0.0), True)
    sys_.Xi[2, 1] = 1e-6 * np.abs(sys_.born).max() / 1.4  # 1e-6 of the coupling scale
    with pytest.raises(SingularSystemError, match=r"particles \[0\]") as info:
        _reduce(sys_, p, True, False)
    assert info.value.particles == (0,)


@pytest.mark.parametrize("unit", [1e-9, 1.0, 1e9])
def test_zero_stiffness_threshold_is_unit_free(unit):
    # the same cell in units scaled by 1e-9 and 1e9 (lengths, and springs consistently:
    # kn ~ force / length is unchanged in a unit system where force scales like length)
    p = hexagonal_lattice(2, 2, radius=0.7 * unit, primitive=False)
    law = LinearContactLaw(2.0, 0.3, 0.1 * unit**2)
    e = effective_stiffness(p, law)
    assert e.moduli().bulk == pytest.approx(SQ3 * 2.0 / 2, rel=1e-12)
    assert e.moduli().shear == pytest.approx(SQ3 * 2.3 / 4, rel=1e-12)


@pytest.mark.parametrize("units", [(1, 2), (3, 2)])
def test_held_rotations_assemble_on_the_translation_pattern(units):
    # the held-rotation K scattered on its own (d-dof) pattern equals the translation rows
    # and columns of the free-rotation K (in a 1-unit-wide cell every particle also touches
    # its own image)
    p = jittered_hexagonal(*units, jitter=0.05, seed=1)
    law = LinearContactLaw(1.0, 0.3, 0.1)
    free, held = cell.assemble_cell(p, law, True), cell.assemble_cell(p, law, False)
    n, d = p.num_particles, p.dim
    t = (np.arange(n)[:, None] * (d + 1) + np.arange(d)).ravel()
    Kt = free.K.toarray()[np.ix_(t, t)]
    scale = abs(Kt).max()
    assert scale > 0 and held.K.shape == (n * d, n * d) and held.K.has_sorted_indices
    assert abs(held.K.toarray() - Kt).max() <= 1e-14 * scale
    assert abs(held.Xi - free.Xi[t]).max() <= 1e-14 * abs(free.Xi).max()
    assert abs(held.born - free.born).max() <= 1e-14 * abs(free.born).max()
