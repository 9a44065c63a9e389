"""Stress measures (section 3.3): from contact forces (eqns 45, 50, 58) and from external
loads (eqns 43, 48, 56) agree on solved states; they are the energy conjugates of the
strain vector; hand-worked values."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxgran.conventions import strain_size
from jaxgran.discrete import solve_discrete
from jaxgran.energy import strain_energy_of_strain
from jaxgran.kinematics import contact_deformation_from_strain
from jaxgran.law import LinearContactLaw, stiffness_tensors
from jaxgran.packing import Packing
from jaxgran.stress import (
    conjugate_to_paper,
    paper_to_conjugate,
    stress_from_loads,
    stress_measures,
)


def hex_patch(nx=4, ny=3, jitter=0.02, seed=0) -> Packing:
    j, i = np.meshgrid(np.arange(ny), np.arange(nx), indexing="ij")
    pos = np.stack([(i + 0.5 * (j % 2)).ravel(), (j * np.sqrt(3) / 2).ravel()], 1)
    pos = pos + np.random.default_rng(seed).uniform(-jitter, jitter, pos.shape)
    return Packing.from_arrays(pos, 0.5, gap_tolerance=0.1)


def cubic_cluster(n=(3, 2, 2), jitter=0.02, seed=1) -> Packing:
    g = np.stack(np.meshgrid(*[np.arange(m) for m in n], indexing="ij"), -1).reshape(-1, 3)
    pos = g + np.random.default_rng(seed).uniform(-jitter, jitter, g.shape)
    return Packing.from_arrays(pos.astype(float), 0.5, gap_tolerance=0.1)


def law_for(p: Packing, seed=0) -> LinearContactLaw:
    rng = np.random.default_rng(seed)
    M = p.num_contacts
    extra = {"Gn": rng.uniform(1, 3, M)} if p.dim == 3 else {}
    return LinearContactLaw(
        rng.uniform(800, 1200, M), rng.uniform(50, 150, M), rng.uniform(5, 15, M), **extra
    )


def assert_same_stress(a, b, tol=1e-10):
    floor = 1e-13 * max(float(np.abs(np.asarray(getattr(b, n))).max()) for n in ("sigma", "T", "M"))
    for name in ("sigma", "T", "M"):
        x, y = np.asarray(getattr(a, name)), np.asarray(getattr(b, name))
        assert x.shape == y.shape
        assert np.abs(x - y).max() <= tol * np.abs(y).max() + floor, name


@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("balanced", [True, False])
def test_contact_stress_equals_load_stress_on_solved_states(d, balanced):
    p = hex_patch() if d == 2 else cubic_cluster()
    rng = np.random.default_rng(5)
    N, r = p.num_particles, 1 if d == 2 else 3
    f = rng.normal(size=(N, d))
    m = 0.2 * rng.normal(size=(N, r))
    if balanced:  # zero net force and zero net moment about the origin
        f -= f.mean(axis=0)
        X = np.asarray(p.X)
        mom = (X[:, 0] * f[:, 1] - X[:, 1] * f[:, 0])[:, None] if d == 2 else np.cross(X, f)
        m -= (m + mom).sum(axis=0) / N
    # unbalanced loads are carried by the reactions of two held particles
    fixed = "centroid" if balanced else [0, N - 1]
    sol = solve_discrete(p, law_for(p), forces=f, moments=m, fixed=fixed)
    assert sol.residual < 1e-10
    assert sol.load_imbalance.balanced == balanced
    a, b = sol.stress_measures(), sol.stress_from_loads()
    assert_same_stress(a, b)
    assert np.abs(np.asarray(a.sigma)).max() > 1e-3  # not trivially zero
    assert np.abs(np.asarray(a.T)).max() > 1e-3 and np.abs(np.asarray(a.M)).max() > 1e-3
    # the applied loads alone give a different stress when reactions are not zero
    if not balanced:
        c = stress_from_loads(p, jnp.asarray(f), jnp.asarray(m))
        assert np.abs(np.asarray(c.sigma) - np.asarray(b.sigma)).max() > 1e-6


def test_prescribed_motion_stress_balance_3d():
    p = cubic_cluster()
    N = p.num_particles
    presc = {(N - 1, "u_x"): 0.01, (N - 1, "omega_z"): 0.02}
    sol = solve_discrete(p, law_for(p), prescribed=presc, fixed=[0])
    assert_same_stress(sol.stress_measures(), sol.stress_from_loads())


@pytest.mark.parametrize("d", [2, 3])
def test_stress_measures_are_energy_conjugates_of_the_strain_vector(d):
    # {sigma} = (1/V) dW/d{eps} with the contact forces f = K delta({eps}), m = G theta
    p = hex_patch() if d == 2 else cubic_cluster()
    law = law_for(p)
    eps = jnp.asarray(np.random.default_rng(2).normal(size=strain_size(d)) * 1e-3)
    with jax.enable_x64(True):
        grad = jax.grad(lambda e: strain_energy_of_strain(p, law, e))(eps) / p.volume
        K, G = stiffness_tensors(law, p.normals)
        delta, theta = contact_deformation_from_strain(p, eps)
        f = jnp.einsum("cij,cj->ci", K, delta)
        m = jnp.einsum("cij,cj->ci", G, theta)
        conj = paper_to_conjugate(stress_measures(p, f, m))
    assert np.asarray(conj) == pytest.approx(np.asarray(grad), rel=1e-12, abs=1e-15)


@pytest.mark.parametrize("d", [2, 3])
def test_conjugate_vector_round_trip(d):
    v = jnp.asarray(np.random.default_rng(0).normal(size=strain_size(d)))
    with jax.enable_x64(True):
        back = paper_to_conjugate(conjugate_to_paper(v, d))
    assert np.asarray(back) == pytest.approx(np.asarray(v), rel=1e-15)


def test_two_disks_pushed_sideways_by_hand():
    # a fixed at (0,0), b at (1,0), radius 0.5, V = 1, origin = mean of the centers (0.5, 0):
    # X^a = (-0.5, 0), X^b = (0.5, 0), X^c = (0, 0), l = (1, 0). A force P along y on b
    # gives f^c = (0, P) and m^c = P/2 (see test_discrete). Then, from the contact:
    #   sigma_xy = l_x f_y / V = P; T = J f / V = 0 since J = X^b X^b - X^a X^a = 0;
    #   M_xz = l_x (m + X^c x f) / V = P / 2.
    # From the loads: P on b, and on a the reaction -P with the moment -P:
    #   sigma_xy = (-0.5)(-P) + (0.5)(P) = P; M_xz = -0.5 (-P + (-0.5)(-P)) + 0.5 (0.5 P) = P/2.
    P = 2.0
    p = Packing.from_arrays([[0.0, 0.0], [1.0, 0.0]], 0.5, volume=1.0)
    sol = solve_discrete(p, LinearContactLaw(1000.0, 100.0, 10.0), forces={1: [0, P]}, fixed=[0])
    expect_sigma = np.array([[0.0, P], [0.0, 0.0]])
    expect_M = np.array([[P / 2], [0.0]])
    for s in (sol.stress_measures(), sol.stress_from_loads()):
        assert np.asarray(s.sigma) == pytest.approx(expect_sigma, abs=1e-14)
        assert np.asarray(s.T) == pytest.approx(np.zeros((2, 2, 2)), abs=1e-14)
        assert np.asarray(s.M) == pytest.approx(expect_M, abs=1e-14)
