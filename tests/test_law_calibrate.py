"""Issue 11 item 1 for calibration and sweeps: a user's law (tests/coupled_law.py) flows
through calibrate and the sweeps unchanged.

* (kn, c) of CoupledLaw recovered from the strains (continuum) and the motions (discrete)
  that known values produce;
* with c = 0, calibrating kn, ks, G of CoupledLaw gives LinearContactLaw's result (same
  noisy data, same options) to 1e-12 relative;
* a sweep over c: its c = 0 point equals LinearContactLaw's moduli to 1e-12 relative, and
  every point equals [C] of that law built by hand from the law's autodiff Hessian.
"""

import jax
import numpy as np
import pytest
from coupled_law import CoupledLaw

from jaxgran import LinearContactLaw
from jaxgran.calibrate import ConstitutiveModel, Optimizer, calibrate, perturb, synthetic_cases
from jaxgran.kinematics import contact_deformation_from_strain
from jaxgran.packings import random_disks
from jaxgran.sweep import law_grid, sweep_constitutive, sweep_moduli

KN, KS, G, C = 700.0, 230.0, 35.0, 60.0  # c^2 < kn G: positive definite


@pytest.fixture(scope="module")
def packing():
    return random_disks(30, 0.5, target_coordination=4.8, seed=3).packing


@pytest.fixture(scope="module")
def stresses():
    rng = np.random.default_rng(7)
    return [rng.standard_normal(12) for _ in range(3)]


def _rel(a, b) -> float:
    return abs(a / b - 1.0)


def test_coupling_changes_the_response(packing, stresses):
    """The data made with c != 0 differ from c = 0 (so recovering c is a real test)."""
    a = synthetic_cases(packing, CoupledLaw(KN, KS, G, C), stresses=stresses)
    b = synthetic_cases(packing, CoupledLaw(KN, KS, G, 0.0), stresses=stresses)
    diff = max(np.abs(x.strain - y.strain).max() for x, y in zip(a, b, strict=True))
    scale = max(np.abs(x.strain).max() for x in b)
    assert diff > 1e-2 * scale


def test_recovers_kn_and_c_from_strains_and_motions(packing, stresses):
    rng = np.random.default_rng(8)
    N = packing.num_particles
    f = rng.standard_normal((N, 2))
    loads = [(f - f.mean(axis=0), 0.2 * rng.standard_normal((N, 1)))]
    true = CoupledLaw(KN, KS, G, C)
    cases = synthetic_cases(packing, true, stresses=stresses, loads=loads)
    start = CoupledLaw(300.0, KS, G, 0.0)  # c starts at 0: fitted on a linear scale
    res = calibrate(packing, cases, law=start, fit=("kn", "c"), optimizer=Optimizer(steps=0))
    assert res.converged, res.message
    assert isinstance(res.law, CoupledLaw)
    assert _rel(res.estimates["kn"], KN) <= 1e-8
    assert _rel(res.estimates["c"], C) <= 1e-8
    assert res.routes == ("displacement", "strain")
    # the not-fitted fields keep the template's values
    assert float(res.law.ks) == KS and float(res.law.G) == G
    # the energy shares of the fitted parameters and the rest sum to 1 in every case
    for fr in res.energy_fraction:
        assert abs(sum(fr.values()) - 1.0) <= 1e-12


def test_c_zero_equals_the_linear_law(packing, stresses):
    clean = synthetic_cases(packing, LinearContactLaw(KN, KS, G), stresses=stresses)
    noisy = perturb(clean, 0.01, seed=2)
    init = {"kn": 500.0, "ks": 100.0, "G": 20.0}
    opt = Optimizer(steps=30)
    lin = calibrate(packing, noisy, init=init, optimizer=opt)
    cpl = calibrate(
        packing,
        noisy,
        law=CoupledLaw(1.0, 1.0, 1.0, 0.0),
        fit=("kn", "ks", "G"),
        init=init,
        optimizer=opt,
    )
    assert lin.converged and cpl.converged
    for k in ("kn", "ks", "G"):
        assert _rel(cpl.estimates[k], lin.estimates[k]) <= 1e-12, k
    se_l, se_c = lin.standard_errors, cpl.standard_errors
    assert np.max(np.abs(se_c / se_l - 1.0)) <= 1e-9
    assert float(cpl.law.c) == 0.0


def _C_by_hand(packing, law) -> np.ndarray:
    """(1/V) sum_c B_c^T H_c B_c with H_c the autodiff Hessian of the law's energy and B_c
    the Jacobian of kinematics.contact_deformation_from_strain (no operator layer)."""
    from jaxgran.law import contact_geometry

    def f(e):
        dl, th = contact_deformation_from_strain(packing, e)
        return jax.numpy.concatenate([dl, th], axis=1)

    B = np.asarray(jax.jacfwd(f)(jax.numpy.zeros(12)))
    g = contact_geometry(packing)
    ref = law.reference(packing)

    def w(z, gi, ri):
        return law.energy(z[:2], z[2:], gi, ri)

    z0 = jax.numpy.zeros((len(B), 3))
    H = np.asarray(jax.jit(jax.vmap(jax.hessian(w)))(z0, g, ref))
    C = np.einsum("can,cab,cbm->nm", B, H, B) / float(packing.volume)
    return 0.5 * (C + C.T)


def test_sweep_over_c(packing):
    grid = law_grid(law=CoupledLaw(KN, KS, G, 0.0), c=[0.0, 20.0, C])
    assert grid.shape == (3,) and list(grid.axes) == ["c"]
    mod = sweep_moduli(packing, grid)
    ref = sweep_moduli(packing, law_grid(kn=KN, ks=KS, G=G))
    names = [k for k, v in ref.items() if k not in ("parameters", "defined", "C")]
    for k in names:
        a, b = np.asarray(mod[k][0]), np.asarray(ref[k][0])
        assert np.max(np.abs(a - b)) <= 1e-12 * np.max(np.abs(b)), k
    C0 = np.asarray(ref["C"][0])
    assert np.max(np.abs(mod["C"][0] - C0)) <= 1e-12 * np.max(np.abs(C0))
    np.testing.assert_array_equal(mod["parameters"]["c"], [0.0, 20.0, C])
    # every point of the sweep equals [C] built by hand; the coupling changes [C]
    Cs = sweep_constitutive(packing, grid)
    for i, c in enumerate([0.0, 20.0, C]):
        Ch = _C_by_hand(packing, CoupledLaw(KN, KS, G, c))
        assert np.max(np.abs(Cs[i] - Ch)) <= 1e-12 * np.max(np.abs(Ch))
    assert np.max(np.abs(Cs[2] - Cs[0])) > 1e-3 * np.max(np.abs(Cs[0]))
    # the same as one model evaluated law by law
    model = ConstitutiveModel(packing)
    one = np.asarray(model(CoupledLaw(KN, KS, G, C)))
    assert np.max(np.abs(Cs[2] - one)) <= 1e-12 * np.max(np.abs(one))


def test_configuration_objects_equal_the_earlier_keywords(packing, stresses):
    from jaxgran.calibrate import Priors, Thresholds

    cases = perturb(synthetic_cases(packing, LinearContactLaw(KN, KS, G), stresses=stresses), 0.01)
    old = calibrate(
        packing, cases, steps=5, xtol=1e-10, prior={"G": (30.0, 0.5)}, rse_threshold=0.2
    )
    new = calibrate(
        packing,
        cases,
        optimizer=Optimizer(steps=5, xtol=1e-10),
        priors=Priors(prior={"G": (30.0, 0.5)}),
        thresholds=Thresholds(relative_standard_error=0.2),
    )
    assert old.estimates == new.estimates
    assert old.thresholds == new.thresholds and old.thresholds["relative_standard_error"] == 0.2
    np.testing.assert_array_equal(old.loss_history, new.loss_history)
    with pytest.raises(TypeError, match="stepz"):
        calibrate(packing, cases, stepz=3)
