"""The DEM tangent laws of jaxgran.laws: Hertz-Mindlin, YADE's linear springs, LIGGGHTS'
rolling resistance and the soft-sphere potential, each checked against hand-derived
numbers, autodiff of an independently written energy and finite differences."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jaxgran
from jaxgran import LinearContactLaw, Packing
from jaxgran.errors import ContactLawError, OptionError
from jaxgran.law import contact_geometry, force_and_couple, reference_state
from jaxgran.laws import (
    HertzMindlin,
    RollingResistance,
    SoftSpherePotential,
    YadeLinear,
    effective_shear_modulus,
    effective_young_modulus,
    prestressed,
    state_forces,
    yade_mindlin_shear,
)
from jaxgran.operators import constitutive_from_blocks, strain_operator, tangent


def two_spheres(ra=1.0, rb=0.5, overlap=0.01, d=3, direction=None):
    """Two particles a, b overlapping by ``overlap`` along a (tilted) direction."""
    n = np.array([0.6, 0.64, 0.48][:d] if direction is None else direction, float)
    n /= np.linalg.norm(n)
    pos = np.stack([np.zeros(d), (ra + rb - overlap) * n])
    return Packing.from_arrays(pos, np.array([ra, rb]), np.array([[0, 1]])), n


def overlapping_grid(d, seed=0, n_side=4):
    """A jittered square/cubic grid of spacing 1 with radii ~0.52-0.54: every nearest
    neighbour pair overlaps (a small free packing with overlaps from its geometry)."""
    rng = np.random.default_rng(seed)
    g = np.stack(np.meshgrid(*[np.arange(n_side)] * d, indexing="ij"), -1).reshape(-1, d)
    pos = g + rng.uniform(-0.01, 0.01, g.shape)
    rad = 0.52 + 0.02 * rng.uniform(size=len(g))
    return Packing.from_arrays(pos, rad)


def frame(n):
    nn = np.outer(n, n)
    return nn, np.eye(len(n)) - nn


# --------------------------------------------------------------------------- constants


def test_effective_constants_hand_values():
    # glass-like (70 GPa, 0.3) against steel-like (200 GPa, 0.25)
    Es = effective_young_modulus(70e9, 0.3, 200e9, 0.25)
    Gs = effective_shear_modulus(70e9, 0.3, 200e9, 0.25)
    assert Es == pytest.approx(1.0 / (0.91 / 70e9 + 0.9375 / 200e9), rel=1e-14)
    assert Gs == pytest.approx(1.0 / (4.42 / 70e9 + 4.375 / 200e9), rel=1e-14)
    # one material: E* = E / (2 (1 - nu^2)), G* = G / (2 (2 - nu)) with G = E / (2 (1 + nu))
    assert effective_young_modulus(1.0, 0.25, 1.0, 0.25) == pytest.approx(1 / 1.875, rel=1e-14)
    G = 1.0 / 2.5
    assert effective_shear_modulus(1.0, 0.25, 1.0, 0.25) == pytest.approx(G / 3.5, rel=1e-14)
    pk, _ = two_spheres(1.0, 0.5)
    assert float(contact_geometry(pk).reduced_radius[0]) == pytest.approx(1.0 / 3.0, rel=1e-14)


# --------------------------------------------------------------------------- Hertz-Mindlin


@pytest.mark.parametrize("d", [2, 3])
def test_hertz_tangent_equals_closed_form(d):
    pk, n = two_spheres(1.0, 0.5, overlap=0.02, d=d)
    law = HertzMindlin.from_materials(pk, np.array([70e9, 200e9]), np.array([0.3, 0.25]))
    S, Kg = tangent(law, pk)
    assert Kg is None
    Es = 1.0 / (0.91 / 70e9 + 0.9375 / 200e9)
    Gs = 1.0 / (4.42 / 70e9 + 4.375 / 200e9)
    root = np.sqrt(0.02 / 3.0)
    kn, kt = 2.0 * Es * root, 8.0 * Gs * root
    nn, tt = frame(n)
    K = S[0, :d, :d]
    np.testing.assert_allclose(K, kn * nn + kt * tt, rtol=0, atol=1e-13 * kn)
    np.testing.assert_allclose(S[0, d:, :], 0.0, atol=1e-13 * kn)  # no rotation springs
    got = law.tangent_constants(pk)
    np.testing.assert_allclose([got[0][0], got[1][0]], [kn, kt], rtol=1e-13)


def test_hertz_normal_tangent_is_the_autodiff_and_fd_of_hertz():
    """k_n = d2/ddelta2 of 8/15 E* sqrt(R*) delta^(5/2) (autodiff of an energy written here)
    and the central difference of the law's own force along n."""
    delta0 = 0.013
    pk, n = two_spheres(0.7, 0.4, overlap=delta0)
    law = HertzMindlin.from_materials(pk, 5e7, 0.22)
    Es, Rs = 5e7 / (2 * (1 - 0.22**2)), 0.7 * 0.4 / 1.1

    def hertz_energy(delta):
        return 8.0 / 15.0 * Es * jnp.sqrt(Rs) * delta**2.5

    with jax.enable_x64(True):
        kn_ad = float(jax.grad(jax.grad(hertz_energy))(delta0))
        Fn = float(jax.grad(hertz_energy)(delta0))
    S, _ = tangent(law, pk)
    kn = float(n @ S[0, :3, :3] @ n)
    assert kn == pytest.approx(kn_ad, rel=1e-13)
    # the force at the reference is the Hertz force, compressive (tension positive)
    f, _ = state_forces(law, pk)
    np.testing.assert_allclose(f[0], -Fn * n, rtol=1e-13)
    assert Fn == pytest.approx(4.0 / 3.0 * Es * np.sqrt(Rs) * delta0**1.5, rel=1e-13)
    # central difference of the law's force over a stretch h along n
    g, ref = contact_geometry(pk), reference_state(pk)
    h = 1e-4 * delta0
    fp = force_and_couple(law, h * n[None], np.zeros((1, 3)), g, ref)[0][0] @ n
    fm = force_and_couple(law, -h * n[None], np.zeros((1, 3)), g, ref)[0][0] @ n
    fd = (fp - fm) / (2 * h)
    # truncation ~ kn (h/delta0)^2 / 24 < 1e-9 relative; round-off ~ 1e-16 |F| / h ~ 1e-12
    assert fd == pytest.approx(kn, rel=1e-8)


def test_hertz_tangential_stiffness_is_mindlin_and_yade_agrees_for_one_material():
    pk, n = two_spheres(1.0, 1.0, overlap=0.004)
    law = HertzMindlin.from_materials(pk, 1e9, 0.3)
    S, _ = tangent(law, pk)
    _, tt = frame(n)
    kt = float(np.trace(tt @ S[0, :3, :3]) / 2)
    G = 1e9 / 2.6
    assert kt == pytest.approx(4.0 * G / 1.7 * np.sqrt(0.5 * 0.004), rel=1e-13)
    yade = yade_mindlin_shear(1e9, 0.3, 1e9, 0.3, 0.5, 0.004)
    assert kt == pytest.approx(float(yade), rel=1e-13)


def test_hertz_non_overlapping_contact_has_no_stiffness_and_finite_derivatives():
    pk = Packing.from_arrays(np.array([[0.0, 0.0], [1.0, 0.0]]), 0.5, np.array([[0, 1]]))
    law = HertzMindlin.from_materials(pk, 1.0, 0.2)
    S, _ = tangent(law, pk)  # touching: delta0 = 0
    assert np.all(S == 0.0)
    gk = jax.grad(lambda E: jnp.sum(tangent(law.replace(young_a=E, young_b=E), pk)[0]))
    with jax.enable_x64(True):
        assert np.isfinite(float(gk(1.0)))


def test_per_particle_and_per_material_values():
    pos = np.array([[0.0, 0.0], [0.98, 0.0], [1.96, 0.02]])
    pk = Packing.from_arrays(pos, np.array([0.5, 0.5, 0.5]))
    assert pk.num_contacts == 2
    E, nu = np.array([1e6, 3e6, 1e6]), np.array([0.2, 0.3, 0.2])
    law = HertzMindlin.from_materials(pk, E, nu)
    by_mat = HertzMindlin.from_materials(pk, [1e6, 3e6], [0.2, 0.3], material=np.array([0, 1, 0]))
    S, _ = tangent(law, pk)
    np.testing.assert_array_equal(S, tangent(by_mat, pk)[0])
    # each contact equals the two-particle law of its own pair of materials
    for c, (a, b) in enumerate(np.asarray(pk.contacts)):
        two = Packing.from_arrays(pos[[a, b]], 0.5, np.array([[0, 1]]))
        one = HertzMindlin.from_materials(two, E[[a, b]], nu[[a, b]])
        np.testing.assert_allclose(S[c], tangent(one, two)[0][0], rtol=1e-13, atol=1e-13 * S.max())
    with pytest.raises(ContactLawError, match="one value a particle"):
        HertzMindlin.from_materials(pk, np.ones(2), 0.2)
    with pytest.raises(ContactLawError, match="nu must be in"):
        HertzMindlin.from_materials(pk, 1.0, 0.7)
    with pytest.raises(ContactLawError, match="E must be in"):
        HertzMindlin.from_materials(pk, np.array([1.0, -1.0, 1.0]), 0.2)
    with pytest.raises(ContactLawError, match="one value a material"):
        HertzMindlin.from_materials(pk, [1.0], 0.2, material=np.array([0, 1, 0]))


# --------------------------------------------------------------------------- YADE


def test_yade_constants_hand_values():
    """Two spheres of two CohFrictMat materials: E 1e8 / 2e8, R 0.01 / 0.02, poisson (ks/kn)
    0.3 / 0.2, alphaKr 0.5 / 1.0, alphaKtw 0.2 / 0.2."""
    pk, n = two_spheres(0.01, 0.02, overlap=1e-4)
    law = YadeLinear.from_materials(
        pk, np.array([1e8, 2e8]), np.array([0.3, 0.2]), np.array([0.5, 1.0]), 0.2
    )
    kn = 2 * 1e6 * 4e6 / 5e6  # 2 Ea Da Eb Db / (Ea Da + Eb Db) = 1.6e6
    ks = 2 * 3e5 * 8e5 / 1.1e6  # the same with Ea Da Va, Eb Db Vb
    akr = 2 * 0.5 * 1.0 / 1.5  # harmonic mean of alphaKr
    kr, ktw = 0.01 * 0.02 * ks * akr, 0.01 * 0.02 * ks * 0.2
    S, _ = tangent(law, pk)
    nn, tt = frame(n)
    np.testing.assert_allclose(S[0, :3, :3], kn * nn + ks * tt, atol=1e-13 * kn)
    np.testing.assert_allclose(S[0, 3:, 3:], kr * tt + ktw * nn, atol=1e-13 * kr)
    np.testing.assert_allclose(S[0, :3, 3:], 0.0, atol=1e-13 * kn)
    # the reference force is YADE's kn * penetration, compressive
    f, _ = state_forces(law, pk)
    np.testing.assert_allclose(f[0], -kn * 1e-4 * n, rtol=1e-12)
    # one material: kn = 2 E Da Db / (Da + Db), ks = poisson kn; alpha 0 on one side: no
    # moment spring
    one = YadeLinear.from_materials(pk, 1e8, 0.25, np.array([0.0, 1.0]))
    kn1, ks1, kr1, _ = (np.asarray(v).item() for v in one.constants(contact_geometry(pk)))
    assert kn1 == pytest.approx(2 * 1e8 * 0.01 * 0.02 / 0.03, rel=1e-14)
    assert ks1 == pytest.approx(0.25 * kn1, rel=1e-14)
    assert kr1 == 0.0


def test_yade_2d_rolling_spring():
    pk, n = two_spheres(0.5, 0.5, overlap=0.01, d=2)
    law = YadeLinear.from_materials(pk, 10.0, 0.5, alphaKr=2.0)
    S, _ = tangent(law, pk)
    # kn = E R (one material), ks = 0.5 kn, kr = R^2 ks alphaKr
    assert S[0, 2, 2] == pytest.approx(0.25 * 2.5 * 2.0, rel=1e-14)
    assert n @ S[0, :2, :2] @ n == pytest.approx(5.0, rel=1e-14)


# --------------------------------------------------------------------------- LIGGGHTS


@pytest.mark.parametrize("model", ["epsd", "epsd2"])
def test_liggghts_rolling_stiffness_hand_values(model):
    """E 1e7, nu 0.25, radii 0.5, overlap 0.01: R* = 0.25, sqrt(R* delta) = 0.05,
    kn (secant) = 4/3 E* 0.05, kt = 8 G* 0.05; mu_r 0.1."""
    pk, n = two_spheres(0.5, 0.5, overlap=0.01)
    law = RollingResistance.from_materials(pk, 1e7, 0.25, 0.1, model=model)
    Es, Gs = 1e7 / 1.875, 1e7 / 8.75
    kr = 2.25 * (4 / 3 * Es * 0.05) * 0.1**2 * 0.25**2 if model == "epsd" else 8 * Gs * 0.05 / 16
    if model == "epsd":
        assert kr == pytest.approx(500.0, rel=1e-14)
    assert float(law.rolling_constants(pk)[0]) == pytest.approx(kr, rel=1e-13)
    S, _ = tangent(law, pk)
    _, tt = frame(n)
    np.testing.assert_allclose(S[0, 3:, 3:], kr * tt, atol=1e-12 * kr)  # no torsion term
    # the stretch block is the Hertz-Mindlin law's
    np.testing.assert_allclose(S[0, :3, :3], tangent(law.law, pk)[0][0, :3, :3], rtol=1e-14)


def test_rolling_resistance_options_and_pair_table():
    pk, _ = two_spheres(0.5, 0.5, overlap=0.01)
    with pytest.raises(OptionError, match="epsd"):
        RollingResistance.from_materials(pk, 1e7, 0.25, 0.1, model="cdt")
    with pytest.raises(ContactLawError, match="liggghts_constants"):
        RollingResistance(LinearContactLaw(1.0, 1.0, 0.0), 0.1)
    table = np.array([[0.1, 0.3], [0.3, 0.2]])
    law = RollingResistance.from_materials(
        pk, 1e7, 0.25, model="epsd", material=np.array([0, 1]), mu_r_pairs=table
    )
    ref = RollingResistance.from_materials(pk, 1e7, 0.25, 0.3, model="epsd")
    np.testing.assert_allclose(law.rolling_constants(pk), ref.rolling_constants(pk), rtol=1e-14)
    # on YADE's linear springs the rolling spring scales their constants
    y = RollingResistance(YadeLinear.from_materials(pk, 10.0, 0.5), 0.2, "epsd")
    assert float(y.rolling_constants(pk)[0]) == pytest.approx(2.25 * 5.0 * 0.04 * 0.0625)


# --------------------------------------------------------------------------- soft spheres


@pytest.mark.parametrize("alpha", [2.0, 2.5])
def test_soft_sphere_plus_prestress_is_the_pair_hessian(alpha):
    """U'' nn from the law, (U'/r)(I - nn) from the carried force: together the Hessian of
    U(|l + dl|) over dl, by jax.hessian of a potential written here."""
    pk, n = two_spheres(0.5, 0.7, overlap=0.05)
    law = prestressed(SoftSpherePotential(3.0, alpha), pk)
    S, Kg = tangent(law, pk)
    l = np.asarray(pk.branch_vector[0])
    sig = 1.2

    def U(dl):
        r = jnp.linalg.norm(l + dl)
        return 3.0 / alpha * (1.0 - r / sig) ** alpha

    with jax.enable_x64(True):
        H = np.asarray(jax.hessian(U)(jnp.zeros(3)))
        dU = float(
            jax.grad(lambda r: 3.0 / alpha * (1.0 - r / sig) ** alpha)(float(np.linalg.norm(l)))
        )
    np.testing.assert_allclose(S[0, :3, :3] + Kg[0], H, atol=1e-12 * np.abs(H).max())
    np.testing.assert_allclose(law.force[0], dU * n, rtol=1e-12)  # f . n = U'(r) < 0


# --------------------------------------------------------------------------- pytrees, gradients


def test_laws_are_pytrees_and_jit():
    pk = overlapping_grid(3, n_side=3)
    laws = [
        HertzMindlin.from_materials(pk, 1e6, 0.3, rolling=0.1),
        YadeLinear.from_materials(pk, 1e6, 0.3, 0.1, 0.1),
        RollingResistance.from_materials(pk, 1e6, 0.3, 0.1, model="epsd"),
        prestressed(HertzMindlin.from_materials(pk, 1e6, 0.3), pk),
        SoftSpherePotential(1.0, 2.5),
    ]
    g, ref = contact_geometry(pk), reference_state(pk)
    for law in laws:
        leaves, tree = jax.tree_util.tree_flatten(law)
        again = jax.tree_util.tree_unflatten(tree, leaves)
        assert type(again) is type(law)
        with jax.enable_x64(True):
            S = jax.jit(lambda lw, g, r: lw.stiffness(g, r))(law, g, law.reference(pk))
        S0 = law.stiffness(g, law.reference(pk))
        assert np.abs(S - S0).max() <= 1e-13 * np.abs(S0).max()
    assert ref.force is None


def _fd(f, x, h):
    return (f(x + h) - f(x - h)) / (2 * h)


def test_gradients_over_material_parameters():
    """jax.grad through from_materials over E, nu, alphaKr and mu_r equals a central FD
    (relative step 1e-5: truncation ~1e-10, round-off ~1e-11)."""
    pk = overlapping_grid(2, n_side=3)
    B = strain_operator(pk)
    V = pk.volume

    def C00(law):
        S, _ = tangent(law, pk)
        return constitutive_from_blocks(B, S, V)[0, 0] + constitutive_from_blocks(B, S, V)[-1, -1]

    cases = {
        "E": (lambda E: C00(HertzMindlin.from_materials(pk, E, 0.3, rolling=0.01)), 2e6),
        "nu": (lambda v: C00(HertzMindlin.from_materials(pk, 2e6, v)), 0.3),
        "alphaKr": (lambda a: C00(YadeLinear.from_materials(pk, 2e6, 0.4, a)), 0.3),
        "mu_r": (
            lambda m: C00(RollingResistance.from_materials(pk, 2e6, 0.3, m, model="epsd")),
            0.2,
        ),
    }
    with jax.enable_x64(True):
        for name, (f, x) in cases.items():
            f = jax.jit(f)
            g = float(jax.jit(jax.grad(f))(x))
            fd = float(_fd(f, x, 1e-5 * x))
            assert abs(g) > 0, name
            assert g == pytest.approx(fd, rel=1e-7), name
    # homogeneity: [C] of Hertz-Mindlin is linear in E at fixed nu, so dC/dE = C/E
    with jax.enable_x64(True):
        f = jax.jit(lambda E: C00(HertzMindlin.from_materials(pk, E, 0.3)))
        assert float(jax.grad(f)(2e6)) == pytest.approx(float(f(2e6)) / 2e6, rel=1e-12)


# --------------------------------------------------------------------------- upper methods


def _linear_equivalent(law, pk):
    """The LinearContactLaw with the same per-contact S_c (no prestress, no coupling)."""
    S, _ = tangent(law, pk)
    d = pk.dim
    n = np.asarray(pk.normals)
    kn = np.einsum("ci,cij,cj->c", n, S[:, :d, :d], n)
    ks = (np.trace(S[:, :d, :d], axis1=1, axis2=2) - kn) / (d - 1)
    if d == 2:
        return LinearContactLaw(kn, ks, S[:, 2, 2], allow_negative=True)
    Gn = np.einsum("ci,cij,cj->c", n, S[:, 3:, 3:], n)
    Gr = (np.trace(S[:, 3:, 3:], axis1=1, axis2=2) - Gn) / 2
    return LinearContactLaw(kn, ks, Gn=Gn, Gs=Gr, Gt=Gr, allow_negative=True)


def _dem_laws(pk):
    return {
        "hertz": HertzMindlin.from_materials(pk, 1e6, 0.3, rolling=0.02, twisting=0.01),
        "yade": YadeLinear.from_materials(pk, 1e6, 0.3, 0.2, 0.1),
        "epsd2": RollingResistance.from_materials(pk, 1e6, 0.3, model="epsd2"),
    }


@pytest.mark.parametrize("d", [2, 3])
def test_constitutive_matrix_of_the_dem_laws(d):
    """[C] through the operator layer equals constitutive_matrix of the linear law with the
    same contact stiffnesses; and constitutive_matrix on the law itself
    (any ContactLaw, issue 11)."""
    pk = overlapping_grid(d, n_side=4 if d == 2 else 3)
    B = strain_operator(pk)
    direct = {}
    for name, law in _dem_laws(pk).items():
        lin = _linear_equivalent(law, pk)
        S, Kg = tangent(law, pk)
        np.testing.assert_allclose(tangent(lin, pk)[0], S, atol=1e-13 * np.abs(S).max())
        C = constitutive_from_blocks(B, S, pk.volume)
        C_lin = jaxgran.constitutive_matrix(pk, lin)
        assert np.abs(C - C_lin).max() <= 1e-12 * np.abs(C).max(), name
        direct[name] = (jaxgran.constitutive_matrix(pk, law), C)
    for name, (C_direct, C) in direct.items():
        assert np.abs(C_direct - C).max() <= 1e-12 * np.abs(C).max(), name
    assert len(direct) == 3


def test_solve_discrete_with_a_dem_law():
    pk = overlapping_grid(2, n_side=4)
    law = HertzMindlin.from_materials(pk, 1e6, 0.3, rolling=0.01)
    lin = _linear_equivalent(law, pk)
    F = np.zeros((pk.num_particles, 2))
    F[0], F[-1] = [-1.0, -0.5], [1.0, 0.5]
    ref = jaxgran.solve_discrete(pk, lin, forces=F, warn_imbalance=False)
    scale = np.abs(ref.u).max()
    assert scale > 0
    sol = jaxgran.solve_discrete(pk, law, forces=F, warn_imbalance=False)
    assert np.abs(sol.u - ref.u).max() <= 1e-9 * scale
