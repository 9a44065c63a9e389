"""The energy functional: forces derived from it equal the hand formulas and finite differences."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxgran.conventions import rotation_dim
from jaxgran.energy import contact_forces, energy_split, strain_energy
from jaxgran.kinematics import contact_deformation
from jaxgran.law import LinearContactLaw, stiffness_tensors
from jaxgran.packing import Packing


@pytest.mark.parametrize("d", [2, 3])
def test_forces_are_K_delta_and_energy_splits(rng, d):
    p = Packing.from_arrays(rng.uniform(0, 3, (20, d)), 0.5, gap_tolerance=0.4)
    law = LinearContactLaw(1000.0, 100.0, 10.0)
    u = jnp.asarray(rng.normal(size=(20, d)) * 1e-3)
    w = jnp.asarray(rng.normal(size=(20, rotation_dim(d))) * 1e-3)
    f, m = contact_forces(p, law, u, w)
    K, G = stiffness_tensors(law, p.normals)
    delta, theta = contact_deformation(p, u, w)
    np.testing.assert_allclose(f, np.einsum("cij,cj->ci", K, delta), rtol=1e-12)
    np.testing.assert_allclose(m, np.einsum("cij,cj->ci", G, theta), rtol=1e-12)
    ws, wr = energy_split(p, law, u, w)
    W = strain_energy(p, law, u, w)
    assert float(ws + wr) == pytest.approx(float(W), rel=1e-13)
    # W = 1/2 sum (f.delta + m.theta)
    assert float(W) == pytest.approx(
        0.5 * float(jnp.sum(f * delta) + jnp.sum(m * theta)), rel=1e-12
    )


def test_force_on_particle_a_is_minus_gradient(rng):
    """The internal force on particle a is -dW/du_a = sum of f^c over its contacts (a side)
    minus over contacts where it is b: check against a central finite difference."""
    p = Packing.from_arrays(rng.uniform(0, 3, (15, 2)), 0.5, gap_tolerance=0.4)
    law = LinearContactLaw(1000.0, 100.0, 10.0)
    u = jnp.asarray(rng.normal(size=(15, 2)) * 1e-3)
    w = jnp.asarray(rng.normal(size=(15, 1)) * 1e-3)
    f, _ = contact_forces(p, law, u, w)
    c = np.asarray(p.contacts)
    internal = np.zeros((15, 2))
    np.add.at(internal, c[:, 0], np.asarray(f))
    np.add.at(internal, c[:, 1], -np.asarray(f))
    h = 1e-6
    fd = np.zeros((15, 2))
    for a in range(15):
        for i in range(2):
            e = jnp.zeros((15, 2)).at[a, i].set(h)
            fd[a, i] = -(strain_energy(p, law, u + e, w) - strain_energy(p, law, u - e, w)) / (
                2 * h
            )
    np.testing.assert_allclose(internal, fd, rtol=1e-6, atol=1e-8)


def test_tension_positive():
    p = Packing.from_arrays([[0.0, 0.0], [2.0, 0.0]], 1.0)
    f, _ = contact_forces(
        p,
        LinearContactLaw(1000.0, 100.0, 1.0),
        jnp.array([[0.0, 0.0], [1e-3, 0.0]]),
        jnp.zeros((2, 1)),
    )
    assert float(f[0, 0]) == pytest.approx(1.0)  # b moves away: tension, pulls a toward b (+x)


def test_energy_is_jittable_and_differentiable_in_constants(rng):
    p = Packing.from_arrays(rng.uniform(0, 3, (20, 2)), 0.5, gap_tolerance=0.4)
    u = jnp.asarray(rng.normal(size=(20, 2)))
    w = jnp.asarray(rng.normal(size=(20, 1)))

    def W(kn):
        return strain_energy(p, LinearContactLaw(kn, 100.0, 10.0), u, w)

    g = jax.jit(jax.grad(W))(1000.0)
    # W is linear in kn: dW/dkn = (W(2) - W(1)) / 1
    assert float(g) == pytest.approx(float(W(2.0) - W(1.0)), rel=1e-10)


@pytest.mark.parametrize("d", [2, 3])
def test_energy_of_the_solved_state_is_half_the_work_of_the_applied_loads(d):
    """Clapeyron's theorem without the reactions: the supports (held particles, u = omega = 0)
    do no work, so W(u, omega) from the energy functional equals 1/2 (F.u + M.omega) of the
    applied loads alone. Unbalanced loads on a packing held at two particles: the reactions
    are large, which a check built on F + R would absorb."""
    from jaxgran.discrete import solve_discrete

    # the jittered patches of tests/test_discrete.py, with per-contact constants: the same
    # shapes, so the solve's compiled code is shared
    if d == 2:
        j, i = np.meshgrid(np.arange(3), np.arange(4), indexing="ij")
        pos = np.stack([(i + 0.5 * (j % 2)).ravel(), (j * np.sqrt(3) / 2).ravel()], 1)
        pos = pos + np.random.default_rng(0).uniform(-0.02, 0.02, pos.shape)
    else:
        pos = np.stack(np.meshgrid(*[np.arange(m) for m in (3, 2, 2)], indexing="ij"), -1)
        pos = pos.reshape(-1, 3) + np.random.default_rng(1).uniform(-0.02, 0.02, (12, 3))
    p = Packing.from_arrays(pos, 0.5, gap_tolerance=0.1)
    rng = np.random.default_rng(11)
    M = p.num_contacts
    kn, ks, G = rng.uniform(800, 1200, M), rng.uniform(50, 150, M), rng.uniform(5, 15, M)
    law = LinearContactLaw(kn, ks, G) if d == 2 else LinearContactLaw(kn, ks, G, Gn=G / 3)
    N, r = p.num_particles, rotation_dim(d)
    F = rng.normal(size=(N, d))  # not self-equilibrated
    Mo = rng.normal(size=(N, r)) * 0.3
    held = [0, N - 1]
    sol = solve_discrete(p, law, forces=F, moments=Mo, fixed=held, solver="direct")
    assert np.abs(sol.reactions).max() > 0.1 * np.abs(F).max()  # the supports carry load
    assert np.abs(sol.u[held]).max() == 0.0 and np.abs(sol.omega[held]).max() == 0.0
    with jax.enable_x64(True):  # a pure function: float64 whatever the global setting
        W = float(strain_energy(p, law, jnp.asarray(sol.u), jnp.asarray(sol.omega)))
    work = 0.5 * (np.sum(F * sol.u) + np.sum(Mo * sol.omega))
    assert W == pytest.approx(work, rel=1e-10)
