"""Tributary-weighted loads and the bidisperse generator option (used by the paper's
example): exact targets, equilibrium, the weighted least-norm optimality condition, the
forces-only reading of Table 1, and the radii of a two-size mixture."""

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from jaxgran.errors import PackingError
from jaxgran.loads import (
    boundary_particles,
    stress_from_table,
    tributary_lengths,
    tributary_loads_for_stress,
)
from jaxgran.loads_stress import _load_matrix
from jaxgran.packings import hexagonal_disks, random_disks
from jaxgran.paper import paper_tables
from jaxgran.stress import paper_to_conjugate


@pytest.fixture(scope="module")
def packing():
    return random_disks(60, 0.5, target_coordination=4.5, seed=1, polydispersity=0.2).packing


def _table1(case):
    t1 = paper_tables()["table1_applied_stress"]
    return stress_from_table(dict(zip(t1["rows"], t1[f"case_{case}"], strict=True)), 2)


def test_tributary_lengths_sum_to_the_hull_perimeter():
    p = hexagonal_disks(5, 4, 1.0)
    w = tributary_lengths(p)
    assert len(w) == len(boundary_particles(p))
    perimeter = ConvexHull(np.asarray(p.positions)).area  # 2D: "area" is the perimeter
    assert w.sum() == pytest.approx(perimeter, rel=1e-12)
    assert np.all(w >= 0)


@pytest.mark.parametrize("case", ["I", "II"])
def test_tributary_loads_are_exact_equilibrated_and_weighted_least_norm(packing, case):
    target = _table1(case)
    loads = tributary_loads_for_stress(packing, target, moments=True)
    scale = float(np.abs(paper_to_conjugate(target)).max())
    assert loads.residual < 1e-9 * scale
    F, Mo = np.asarray(loads.forces), np.asarray(loads.moments)
    assert np.abs(loads.net_force).max() < 1e-9 * np.abs(F).sum()
    X = np.asarray(packing.X)
    arm = np.abs(X[:, 0] * F[:, 1] - X[:, 1] * F[:, 0]).sum() + np.abs(Mo).sum()
    assert np.abs(loads.net_moment).max() < 1e-9 * arm
    # optimality of min sum |z_a|^2 / w_a subject to A z = b: z / w lies in the row space of A
    parts = loads.particles
    L = float(np.mean(np.asarray(packing.radii)))
    w = tributary_lengths(packing, parts)
    w = w + 1e-2 * w.mean()
    z = np.concatenate([F[parts].ravel(), Mo[parts].ravel() / L])
    A = _load_matrix(packing, parts, L, True)
    wz = z / np.concatenate([np.repeat(w, 2), w])
    lam = np.linalg.lstsq(A.T, wz, rcond=None)[0]
    assert np.linalg.norm(A.T @ lam - wz) < 1e-8 * np.linalg.norm(wz)


@pytest.mark.parametrize("case", ["I", "II"])
def test_forces_only_reach_table1_with_the_net_moment_of_its_asymmetric_sigma(packing, case):
    target = _table1(case)
    loads = tributary_loads_for_stress(packing, target, moment_equilibrium=False)
    assert np.abs(np.asarray(loads.moments)).max() == 0.0
    assert loads.residual < 1e-9 * float(np.abs(paper_to_conjugate(target)).max())
    sig = np.asarray(target.sigma)
    net = float(packing.volume) * (sig[0, 1] - sig[1, 0])
    assert loads.net_moment[0] == pytest.approx(net, rel=1e-9)
    assert np.abs(loads.net_force).max() < 1e-9 * np.abs(np.asarray(loads.forces)).sum()


def test_bidisperse_radii():
    q = 1.4
    gen = random_disks(
        40, 0.5, target_coordination=4.0, seed=2, size_ratio=q, remove_rattlers=False
    )
    r = np.asarray(gen.packing.radii)
    small = 0.5 * 2.0 / (1.0 + q)
    assert np.sort(np.unique(np.round(r / small, 12))).tolist() == [1.0, q]
    assert np.sum(np.isclose(r, small)) == 20
    assert r.mean() == pytest.approx(0.5, rel=1e-12)
    for bad in (1.0, 0.5, float("nan"), "x"):
        with pytest.raises(PackingError, match="size_ratio"):
            random_disks(10, 0.5, size_ratio=bad)
