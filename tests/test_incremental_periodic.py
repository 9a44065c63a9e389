"""Incremental loading of periodic cells (issue 13): the first tangent against the periodic
homogenization, the analytic first slip of a hexagonal lattice in simple shear, the linear
limit, loading and unloading, the energy balance and the parameter derivatives (by FD)."""

import numpy as np
import pytest

from jaxgran.homogenize import effective_stiffness
from jaxgran.incremental import (
    CellTarget,
    FrictionalLaw,
    biaxial,
    isotropic,
    load_path,
    simple_shear,
    triaxial,
)
from jaxgran.periodic import cubic_lattice, hexagonal_lattice

KN, KS, G, MU, P = 1.0, 0.5, 0.05, 0.3, 0.01


@pytest.fixture(scope="module")
def hexa():
    return hexagonal_lattice(2, 2)


def _per_contact_law(pk, **kw):
    rng = np.random.default_rng(0)
    M = pk.num_contacts
    return FrictionalLaw(kn=KN * rng.uniform(0.5, 1.5, M), ks=KS * rng.uniform(0.5, 1.5, M),
                         G=G, **kw)  # fmt: skip


def _rel(a, b):
    return np.abs(np.asarray(a) - np.asarray(b)).max() / np.abs(np.asarray(b)).max()


PATHS = {
    "isotropic": [isotropic(P, steps=2)],
    "biaxial": [isotropic(P, steps=1), biaxial(-0.004, -P, steps=3)],
    "simple_shear": [isotropic(P, steps=1), simple_shear(0.004, pressure=P, steps=3)],
}


@pytest.mark.parametrize("name", list(PATHS))
def test_first_tangent_equals_homogenized_C_eff(hexa, name):
    law = _per_contact_law(hexa, mu=MU)
    r = load_path(hexa, law, PATHS[name], tangent_steps=(0, 1))
    Ce = effective_stiffness(hexa, law.linear()).C
    assert _rel(r.C[0], Ce) < 1e-8
    assert _rel(r.C[1], Ce) < 1e-8  # the first increment sticks everywhere
    assert r.moduli(0).bulk == pytest.approx(
        effective_stiffness(hexa, law.linear()).moduli().bulk, rel=1e-10
    )
    assert np.max(r.balance[1:]) < 1e-8


def test_3d_first_tangent_equals_C_eff():
    pk = cubic_lattice(2)
    law = FrictionalLaw(kn=KN, ks=KS, G=G, mu=MU)
    r = load_path(pk, law, [isotropic(P, d=3, steps=1), triaxial(-0.002, -P, steps=1)],
                  tangent_steps=(0,))  # fmt: skip
    assert _rel(r.C[0], effective_stiffness(pk, law.linear()).C) < 1e-8
    assert np.max(r.balance[1:]) < 1e-8


def _gamma_slip():
    """First slip of the hexagonal lattice (R = 1/2, |l| = 1) pre-compressed by P, in simple
    shear E_01 = gamma: the motion is affine with the rotation -gamma/2, so a contact along n
    carries f_n = -F + kn gamma n_x n_y and f_t = ks gamma (1/2 - n_y^2), F = 2 R P / sqrt 3;
    the 60-degree contacts slide first, at ks gamma / 4 = mu (F - kn gamma sqrt(3)/4)."""
    F = P / np.sqrt(3.0)
    return MU * F / (KS / 4.0 + MU * KN * np.sqrt(3.0) / 4.0)


def test_hexagonal_lattice_first_slip_at_analytic_strain(hexa):
    law = FrictionalLaw(kn=KN, ks=KS, G=G, mu=MU)
    g = _gamma_slip()
    path = [isotropic(P, steps=1), simple_shear(g * (1 - 1e-6), steps=1),
            simple_shear(2e-6 * g, steps=1)]  # fmt: skip
    r = load_path(hexa, law, path)
    assert r.sliding_fraction[2] == 0.0
    assert r.sliding_fraction[3] == pytest.approx(1.0 / 3.0, rel=1e-12)
    assert np.max(r.balance[1:]) < 1e-8
    # the isotropic state: sigma = -P I
    np.testing.assert_allclose(r.sigma[1], -P * np.eye(2), rtol=1e-10, atol=1e-12 * P)


def test_mu_infinite_no_opening_every_path_equals_linear(hexa):
    law = _per_contact_law(hexa, mu=np.inf, no_tension=0.0)
    C = effective_stiffness(hexa, law.linear()).C
    path = [isotropic(P, steps=2), biaxial(-0.01, -P, steps=2), simple_shear(0.02, steps=2),
            CellTarget(strain={(0, 0): 0.03}, stress={(1, 1): 0.5 * P}, steps=2)]  # fmt: skip
    r = load_path(hexa, law, path)
    lin = np.einsum("ijkl,skl->sij", C, r.E)
    assert _rel(r.sigma, lin) < 1e-10
    assert np.max(r.balance[1:]) < 1e-8
    assert np.all(r.dissipation == 0.0)


def test_loading_then_unloading_is_elastic_until_a_contact_slides(hexa):
    law = FrictionalLaw(kn=KN, ks=KS, G=G, mu=MU)
    g = _gamma_slip()
    path = [isotropic(P, steps=1), simple_shear(0.5 * g, steps=2), simple_shear(-0.5 * g, steps=2)]
    r = load_path(hexa, law, path)
    assert _rel(r.sigma[-1], r.sigma[1]) < 1e-10  # back to the isotropic state
    assert np.all(r.dissipation == 0.0) and np.all(r.sliding_fraction == 0.0)
    # past the first slip, the first unloading increment is elastic: the stick slope
    h = 0.05 * g
    path = [isotropic(P, steps=1), simple_shear(h, steps=1), simple_shear(2 * g - h, steps=4),
            simple_shear(-h, steps=1)]  # fmt: skip
    r = load_path(hexa, law, path)
    assert r.sliding_fraction[-2] > 0 and r.sliding_fraction[-1] == 0.0
    slope0 = (r.sigma[2, 0, 1] - r.sigma[1, 0, 1]) / h
    slope_un = (r.sigma[-1, 0, 1] - r.sigma[-2, 0, 1]) / -h
    assert abs(slope_un - slope0) <= 1e-8 * abs(slope0)
    assert r.dissipation[-1] == pytest.approx(r.dissipation[-2], rel=1e-12)
    assert r.dissipation[-2] > 0
    assert np.max(r.balance[1:]) < 1e-8


def _path_for_gradients():
    g = _gamma_slip()
    return [isotropic(P, steps=1), simple_shear(1.6 * g, pressure=P, steps=4)]


def test_gradients_match_finite_differences(hexa):
    law = FrictionalLaw(kn=KN, ks=KS, G=G, mu=MU, mu_r=0.2)
    names = ("mu", "kn", "ks", "G", "mu_r")
    r = load_path(hexa, law, _path_for_gradients(), sensitivities=names)
    assert r.sliding_fraction[-1] > 0
    scale = np.abs(r.sigma).max()
    for p in names:
        v = getattr(law, p)
        h = 1e-6 * v
        sp = load_path(hexa, law.replace(**{p: v + h}), _path_for_gradients(), tangent_steps=())
        sm = load_path(hexa, law.replace(**{p: v - h}), _path_for_gradients(), tangent_steps=())
        fd = (sp.sigma - sm.sigma) / (2 * h)
        got = r.dsigma[p]
        assert np.abs(got - fd).max() <= 1e-5 * max(np.abs(fd).max(), scale / v), p
    assert np.abs(r.dsigma["mu"][-1]).max() > 1e-3 * scale / MU  # friction matters here
    k, peak = r.peak_sensitivity(0, 1)
    assert k == int(np.argmax(np.abs(r.sigma[:, 0, 1])))
    assert peak["mu"] == r.dsigma["mu"][k, 0, 1]
