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
