"""The strain-energy functional: the single source of truth (Chang & Liao 1990, eqns 3-6).

``W = 1/2 sum_c (delta^c . K^c . delta^c + theta^c . G^c . theta^c)``. Contact forces and
couples, the stiffness matrix, [C] and the tensors A-H are all derived from it by automatic
differentiation. Shapes: N particles, M contacts, d, r.

Every public function here is transformable (``jax.jit``, ``jax.grad``, ``jax.vmap``, with x64
on for the transformation) and returns float64: NumPy arrays when called on concrete arrays,
JAX arrays under a transformation (the rule of :mod:`jaxgran.conventions`, "Float64, JAX
transformations and return types").
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .conventions import float64
from .kinematics import contact_deformation, contact_deformation_from_strain, pair_deformation
from .law import LinearContactLaw, stiffness_tensors
from .packing import Packing

__all__ = [
    "contact_energy",
    "contact_forces",
    "energy_split",
    "pair_energy",
    "strain_energy",
    "strain_energy_of_strain",
]


@float64
def contact_energy(delta, theta, K, G):
    """Energy stored at each contact: ``1/2 delta.K.delta + 1/2 theta.G.theta``.

    delta (..., d), theta (..., r), K (..., d, d), G (..., r, r). Returns (...,)."""
    return 0.5 * jnp.einsum("...i,...ij,...j->...", delta, K, delta) + 0.5 * jnp.einsum(
        "...i,...ij,...j->...", theta, G, theta
    )


def _stretch_and_rotation(delta, theta, K, G):
    ws = 0.5 * jnp.einsum("...i,...ij,...j->...", delta, K, delta)
    wr = 0.5 * jnp.einsum("...i,...ij,...j->...", theta, G, theta)
    return ws, wr


@float64
def pair_energy(q_pair, r_ac, r_bc, K, G):
    """Energy of one contact as a function of its two particles' dofs.

    q_pair: (2 (d + r),) = [u_a, omega_a, u_b, omega_b]; r_ac, r_bc (d,); K (d, d); G (r, r).
    Its Hessian is the contact's (2(d+r))^2 block of the global stiffness matrix."""
    d = r_ac.shape[-1]
    k = q_pair.shape[-1] // 2
    qa, qb = q_pair[:k], q_pair[k:]
    delta, theta = pair_deformation(qa[:d], qa[d:], qb[:d], qb[d:], r_ac, r_bc)
    return contact_energy(delta, theta, K, G)


@float64
def strain_energy(packing: Packing, law: LinearContactLaw, u: jax.Array, omega: jax.Array):
    """Total strain energy W (scalar) of particle motions u (N, d), omega (N, r)."""
    K, G = stiffness_tensors(law, packing.normals)
    delta, theta = contact_deformation(packing, u, omega)
    return jnp.sum(contact_energy(delta, theta, K, G))


@float64
def energy_split(packing: Packing, law: LinearContactLaw, u: jax.Array, omega: jax.Array):
    """``(W_stretch, W_rotation)``: the energy in the stretch and in the rotation springs
    (Table 3 of the paper)."""
    K, G = stiffness_tensors(law, packing.normals)
    delta, theta = contact_deformation(packing, u, omega)
    ws, wr = _stretch_and_rotation(delta, theta, K, G)
    return jnp.sum(ws), jnp.sum(wr)


@float64
def strain_energy_of_strain(packing: Packing, law: LinearContactLaw, eps: jax.Array):
    """W of the polynomial fields whose strain vector is ``eps`` (n,) (eqns 21, 28)."""
    K, G = stiffness_tensors(law, packing.normals)
    delta, theta = contact_deformation_from_strain(packing, eps)
    return jnp.sum(contact_energy(delta, theta, K, G))


@float64
def contact_forces(packing: Packing, law: LinearContactLaw, u: jax.Array, omega: jax.Array):
    """Contact forces f^c (M, d) and couples m^c (M, r) acting on particle a (eqns 3, 5).

    Derived as the gradient of the contact energy with respect to (delta, theta)."""
    K, G = stiffness_tensors(law, packing.normals)
    delta, theta = contact_deformation(packing, u, omega)
    f, m = jax.vmap(jax.grad(contact_energy, argnums=(0, 1)))(delta, theta, K, G)
    return f, m
