"""Kinematics: eqns 1-2 by hand, and the strain map (eqns 21, 28 as resolved) against the
discrete kinematics applied to the polynomial fields at the particle centers."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxgran.conventions import cross, moment, rotation_dim, strain_size
from jaxgran.kinematics import (
    PolynomialFields,
    contact_deformation,
    contact_deformation_from_strain,
    evaluate_fields,
    fields_from_strain,
    strain_from_fields,
)
from jaxgran.packing import Packing


def random_packing(rng, d, n=25):
    pos = rng.uniform(0, 3.0, (n, d))
    return Packing.from_arrays(pos, 0.5, gap_tolerance=0.4)


def test_cross_products_2d_match_3d():
    w = np.array([0.7])
    r = np.array([0.3, -1.2])
    f = np.array([2.0, 0.5])
    w3, r3, f3 = np.array([0, 0, 0.7]), np.append(r, 0), np.append(f, 0)
    np.testing.assert_allclose(cross(jnp.asarray(w), jnp.asarray(r)), np.cross(w3, r3)[:2])
    np.testing.assert_allclose(moment(jnp.asarray(r), jnp.asarray(f)), np.cross(r3, f3)[2:])


def test_two_disk_deformation_by_hand():
    # disks of radius 1 at (0,0) and (2,0); contact point (1,0); r_ac = (1,0), r_bc = (-1,0).
    p = Packing.from_arrays([[0.0, 0.0], [2.0, 0.0]], 1.0)
    u = jnp.array([[0.1, 0.2], [0.4, -0.3]])
    w = jnp.array([[0.05], [-0.02]])
    delta, theta = contact_deformation(p, u, w)
    # delta = (u_b + w_b x r_bc) - (u_a + w_a x r_ac); w x r = w (-r_y, r_x)
    expect = np.array([0.4 - 0.1, (-0.3 + (-0.02) * (-1.0)) - (0.2 + 0.05 * 1.0)])
    np.testing.assert_allclose(delta[0], expect, atol=1e-14 * np.abs(expect).max())
    np.testing.assert_allclose(theta[0], [-0.07], rtol=1e-13, atol=0)


@pytest.mark.parametrize("d", [2, 3])
def test_strain_map_equals_discrete_kinematics_of_fields(rng, d):
    p = random_packing(rng, d)
    assert p.num_contacts > 20
    eps = jnp.asarray(rng.normal(size=strain_size(d)))
    # any rigid motion on top of the fields changes nothing
    fields = fields_from_strain(
        eps, d, omega_mean=rng.normal(size=rotation_dim(d)), a=rng.normal(size=d)
    )
    u, w = evaluate_fields(fields, p.X)
    d1, t1 = contact_deformation(p, u, w)
    d2, t2 = contact_deformation_from_strain(p, eps)
    np.testing.assert_allclose(d2, d1, rtol=1e-12, atol=1e-12 * np.abs(d1).max())
    np.testing.assert_allclose(t2, t1, rtol=1e-12, atol=1e-12 * np.abs(t1).max())


@pytest.mark.parametrize("d", [2, 3])
def test_strain_map_has_one_half_on_J(rng, d):
    """A pure second-gradient field u_i = 1/2 c_ijk X_j X_k gives delta = 1/2 c J (not c J)."""
    p = random_packing(rng, d)
    c = rng.normal(size=(d, d, d))
    c = 0.5 * (c + c.transpose(0, 2, 1))
    r = rotation_dim(d)
    f = PolynomialFields(
        a=jnp.zeros(d),
        grad_u=jnp.zeros((d, d)),
        hess_u=jnp.asarray(c),
        omega_mean=jnp.zeros(r),
        grad_omega=jnp.zeros((r, d)),
    )
    u, w = evaluate_fields(f, p.X)
    delta, _ = contact_deformation(p, u, w)
    expect = 0.5 * np.einsum("ijk,cjk->ci", c, p.fabric_J)
    np.testing.assert_allclose(delta, expect, atol=1e-12 * np.abs(expect).max())


@pytest.mark.parametrize("d", [2, 3])
def test_fields_strain_round_trip(rng, d):
    eps = jnp.asarray(rng.normal(size=strain_size(d)))
    f = fields_from_strain(eps, d, omega_mean=rng.normal(size=rotation_dim(d)))
    np.testing.assert_allclose(strain_from_fields(f), eps, atol=1e-13 * np.abs(eps).max())


def test_micro_strain_of_rigid_rotation_is_zero():
    # u = psi x X (rigid rotation), omega = psi: eps_ij = u_i,j + e_ijm omega_m = 0 (eqn 32)
    psi = 0.3
    f = PolynomialFields(
        a=jnp.zeros(2),
        grad_u=jnp.array([[0.0, -psi], [psi, 0.0]]),
        hess_u=jnp.zeros((2, 2, 2)),
        omega_mean=jnp.array([psi]),
        grad_omega=jnp.zeros((1, 2)),
    )
    np.testing.assert_allclose(strain_from_fields(f), np.zeros(12), atol=1e-15 * psi)  # of psi


def test_jit_and_vmap_of_kinematics(rng):
    p = random_packing(rng, 2)
    eps = jnp.asarray(rng.normal(size=(4, 12)))
    fn = jax.jit(jax.vmap(lambda e: contact_deformation_from_strain(p, e)[0]))
    out = fn(eps)
    assert out.shape == (4, p.num_contacts, 2)
    expect = np.asarray(contact_deformation_from_strain(p, eps[2])[0])
    np.testing.assert_allclose(out[2], expect, atol=1e-12 * np.abs(expect).max())
