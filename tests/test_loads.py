"""Loads for prescribed stress measures (eqns 43, 48, 56): Table 1 of the paper reproduced
exactly with moments, equilibrium, feasibility with forces only, and traction loadings."""

import numpy as np
import pytest

from jaxgran.conventions import levi_civita, stress_labels
from jaxgran.errors import LoadError
from jaxgran.loads import (
    PAPER_TABLE1_ROWS,
    boundary_particles,
    linear_traction_loads,
    loads_for_stress,
    stress_from_table,
    uniform_stress_loads,
)
from jaxgran.packing import Packing
from jaxgran.paper import paper_tables
from jaxgran.stress import StressMeasures, paper_to_conjugate


def hex_lattice(R=4):
    ij = np.array([(i, j) for i in range(-R, R + 1) for j in range(-R, R + 1)])
    ij = ij[np.max(np.abs(np.c_[ij, ij.sum(1)]), axis=1) <= R]
    pos = ij[:, :1] * np.array([1.0, 0.0]) + ij[:, 1:] * np.array([0.5, np.sqrt(3) / 2])
    return Packing.from_arrays(pos, 0.5, gap_tolerance=1e-9)


@pytest.fixture(scope="module")
def pack2():
    rng = np.random.default_rng(11)
    return Packing.from_arrays(rng.uniform(0, 7.0, (180, 2)), 0.25, gap_tolerance=0.15)


@pytest.fixture(scope="module")
def pack3():
    rng = np.random.default_rng(12)
    return Packing.from_arrays(rng.uniform(0, 4.0, (220, 3)), 0.5, gap_tolerance=0.1)


def _check_equilibrium(loads, p):
    """Net force and moment about the origin recomputed from the loads: zero relative to the
    loads' own scale (sum |f| and sum |f| times the packing's size), and as reported."""
    f, m = np.asarray(loads.forces), np.asarray(loads.moments)
    X = np.asarray(p.X)
    F = np.abs(f).sum()
    size = np.abs(X).max()
    mom = X[:, 0] * f[:, 1] - X[:, 1] * f[:, 0] if p.dim == 2 else np.cross(X, f)
    net_f = f.sum(axis=0)
    net_m = (m.reshape(len(X), -1) + mom.reshape(len(X), -1)).sum(axis=0)
    assert np.abs(net_f).max() <= 1e-12 * F
    assert np.abs(net_m).max() <= 1e-12 * F * size
    np.testing.assert_allclose(loads.net_force, net_f, rtol=0, atol=1e-12 * F)
    np.testing.assert_allclose(np.ravel(loads.net_moment), net_m, rtol=0, atol=1e-12 * F * size)


def test_stress_from_table_orders():
    t1 = paper_tables()["table1_applied_stress"]
    assert tuple(t1["rows"]) == PAPER_TABLE1_ROWS
    vals = np.asarray(t1["case_I"])
    sm = stress_from_table(vals, 2, labels=PAPER_TABLE1_ROWS)
    tab = sm.table()
    for lab, v in zip(PAPER_TABLE1_ROWS, vals, strict=True):
        assert tab[lab] == v
    # in the printed order the paper's values obey the forces-only identities for M
    assert tab["M_xz"] == pytest.approx(tab["T_xxy"] - tab["T_xyx"], abs=1e-12)
    assert tab["M_yz"] == pytest.approx(tab["T_xyy"] - tab["T_yyx"], abs=1e-12)
    # default order: jaxgran's conjugate order (stress_labels); a mapping works too
    again = stress_from_table(np.asarray([tab[k] for k in stress_labels(2)]), 2)
    assert again.max_abs_difference(sm) == 0.0
    assert stress_from_table(tab, 2).max_abs_difference(sm) == 0.0
    assert float(sm.T[1, 0, 0]) == tab["T_xyx"]  # T_yxx = T_xyx
    with pytest.raises(LoadError, match="lacks"):
        stress_from_table({"sigma_xx": 1.0}, 2)
    with pytest.raises(LoadError, match="contradicts"):
        stress_from_table({**tab, "T_yxx": 5.0}, 2)


@pytest.mark.parametrize("case", ["I", "II"])
def test_table1_reproduced_with_moments(pack2, case):
    t1 = paper_tables()["table1_applied_stress"]
    target = stress_from_table(np.asarray(t1[f"case_{case}"]), 2, labels=PAPER_TABLE1_ROWS)
    loads = loads_for_stress(pack2, target, moments=True)
    assert loads.residual <= 1e-10
    assert loads.achieved.max_abs_difference(target) <= 1e-10
    _check_equilibrium(loads, pack2)
    off = np.setdiff1d(np.arange(pack2.num_particles), loads.particles)
    assert np.abs(np.asarray(loads.forces)[off]).max() == 0.0
    assert np.array_equal(loads.particles, boundary_particles(pack2))
    # the net moment of the forces, V (sigma_xy - sigma_yx), is balanced by the moments
    m = np.asarray(loads.moments).sum()
    s = np.asarray(target.sigma)
    assert m == pytest.approx(-float(pack2.volume) * (s[0, 1] - s[1, 0]), rel=1e-9)


def test_forces_only_feasible_target(pack2, rng):
    sig = rng.normal(size=(2, 2))
    sig = sig + sig.T
    T = rng.normal(size=(2, 2, 2))
    T = T + T.transpose(1, 0, 2)
    M = (T[:, 0, 1] - T[:, 1, 0])[:, None]  # M_iz = T_ixy - T_iyx
    target = StressMeasures(sigma=sig, T=T, M=M)
    loads = loads_for_stress(pack2, target)
    assert loads.residual <= 1e-10 * np.abs(T).max()
    assert np.abs(np.asarray(loads.moments)).max() == 0.0
    _check_equilibrium(loads, pack2)
    # the conjugate vector gives the same loads
    again = loads_for_stress(pack2, np.asarray(paper_to_conjugate(target)))
    np.testing.assert_allclose(again.forces, loads.forces, atol=1e-12 * np.abs(loads.forces).max())


def test_forces_only_infeasible_target_says_why(pack2):
    t1 = paper_tables()["table1_applied_stress"]
    target = stress_from_table(np.asarray(t1["case_I"]), 2, labels=PAPER_TABLE1_ROWS)
    with pytest.raises(LoadError, match="sigma_xy == sigma_yx") as exc:
        loads_for_stress(pack2, target)
    assert "moments=True" in str(exc.value)
    tab = target.table()
    tab["sigma_yx"] = tab["sigma_xy"]
    tab["M_yz"] += 0.5
    with pytest.raises(LoadError, match="M_yz == T_xyy - T_yyx"):
        loads_for_stress(pack2, tab)


def test_too_few_particles_is_diagnosed(pack2):
    with pytest.raises(LoadError, match=r"span only \d+ of the 15"):
        loads_for_stress(pack2, np.ones(12), particles=[0, 1, 2], moments=True)


def test_3d_loads_for_stress(pack3, rng):
    vec = rng.normal(size=36)
    loads = loads_for_stress(pack3, vec, moments=True)
    assert loads.residual <= 1e-10 * np.abs(vec).max()
    np.testing.assert_allclose(
        paper_to_conjugate(loads.achieved), vec, atol=1e-10 * np.abs(vec).max()
    )
    _check_equilibrium(loads, pack3)
    with pytest.raises(LoadError, match="sigma_xy == sigma_yx"):
        loads_for_stress(pack3, vec)
    # forces only: symmetric sigma and M_ij = e_jkl T_ikl
    sig = rng.normal(size=(3, 3))
    T = rng.normal(size=(3, 3, 3))
    T = T + T.transpose(1, 0, 2)
    target = StressMeasures(sigma=sig + sig.T, T=T, M=np.einsum("jkl,ikl->ij", levi_civita(), T))
    fl = loads_for_stress(pack3, target)
    assert fl.residual <= 1e-10 * np.abs(T).max()
    _check_equilibrium(fl, pack3)


def test_boundary_particles_of_a_hex_lattice():
    p = hex_lattice(4)
    b = boundary_particles(p)
    assert len(b) == 24  # the rim of a hexagon of side 4
    r = np.linalg.norm(np.asarray(p.X)[b], axis=1)
    assert r.min() == pytest.approx(2 * np.sqrt(3), rel=1e-12)  # mid-edge, sqrt(3)/2 * 4
    assert len(boundary_particles(p, width=0.9)) == 24 + 18  # the second ring too


@pytest.mark.parametrize("d", [2, 3])
def test_uniform_stress_loads(pack2, pack3, rng, d):
    p = pack2 if d == 2 else pack3
    sig = rng.normal(size=(d, d))
    sig = sig + sig.T
    loads = uniform_stress_loads(p, sig)
    np.testing.assert_allclose(loads.achieved.sigma, sig, rtol=0, atol=1e-12 * np.abs(sig).max())
    assert loads.residual <= 1e-12
    _check_equilibrium(loads, p)
    # tractions: every loaded particle is pushed along sigma . n_out (outward for tension)
    X = np.asarray(p.X)[loads.particles]
    iso = uniform_stress_loads(p, np.eye(d))
    fi = np.asarray(iso.forces)[iso.particles]
    loaded = np.linalg.norm(fi, axis=1) > 1e-3 * np.linalg.norm(fi, axis=1).max()
    assert loaded.mean() > 0.8  # most boundary particles get a tributary area
    assert np.all(np.einsum("ai,ai->a", fi, X)[loaded] > 0)  # outward under tension
    # the stress of the loads (eqn 43), recomputed: sigma_ji = (1/V) sum X_j f_i
    s_loads = np.einsum("aj,ai->ji", np.asarray(p.X), np.asarray(loads.forces)) / float(p.volume)
    assert np.abs(s_loads - sig).max() <= 1e-12 * np.abs(sig).max()
    assert np.all(np.abs(np.asarray(loads.moments)) == 0.0)  # forces alone
    with pytest.raises(LoadError, match="symmetric"):
        uniform_stress_loads(p, sig + np.diag(np.ones(d - 1), 1))


def test_linear_traction_bending_gives_polar_stress(pack2):
    c = 0.8
    g = np.zeros((2, 2, 2))
    g[0, 0, 1] = c  # sigma_xx = c y: bending
    loads = linear_traction_loads(pack2, g)
    a = loads.achieved.table()
    assert loads.residual <= 1e-12
    _check_equilibrium(loads, pack2)
    assert a["M_xz"] == pytest.approx(a["T_xxy"] - a["T_xyx"], abs=1e-12)
    assert a["T_xyx"] > 0 and a["M_xz"] < 0
    # T_xyx = c <y^2> over the hull of the centers (V = hull area here)
    assert a["T_xyx"] == pytest.approx(float(loads.target.T[0, 1, 0]), abs=1e-12)
    with pytest.raises(LoadError, match="div sigma"):
        g2 = np.zeros((2, 2, 2))
        g2[0, 0, 0] = 1.0  # sigma_xx = x: not in equilibrium
        linear_traction_loads(pack2, g2)
