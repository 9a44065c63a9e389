"""Contact kinematics: deformations from particle motions (eqns 1-2) and from the strain
measures of the polynomial fields (eqns 19-28). Shapes: N particles, M contacts, d, r.

Resolved from the seed text (OCR index typos), by deriving from the fields:
with ``u_i = a_i + u_i,j X_j + 1/2 u_i,jk X_j X_k`` and ``omega_i = w_i + omega_i,j X_j``
inserted in eqn 2,

    delta_i = eps_ij l_j + 1/2 eps_ijk J_jk + e_ijn X^c_n l_k kappa_jk        (eqn 28)

with ``eps_ij = u_i,j + e_ijm w_m`` (eqn 26) and
``eps_ijk = u_i,jk + e_ijm omega_m,k + e_ikm omega_m,j`` (eqn 27 in symmetric form; the
seed prints ``u_l,jk + 2 e_ijm omega_m,k``, which is the same when contracted with the
symmetric ``J_jk``), and ``theta_i = kappa_ij l_j`` (eqn 21). The seed's eqn 28 drops the
1/2 on ``J_jk``; :func:`tests.test_kinematics` checks this map against eqn 2 applied to the
fields at the particle centers.

Every public function here is transformable (``jax.jit``, ``jax.grad``, ``jax.vmap``, with x64
on for the transformation) and returns float64: NumPy arrays when called on concrete arrays,
JAX arrays under a transformation (the rule of :mod:`jaxgran.conventions`, "Float64, JAX
transformations and return types").
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .conventions import (
    cross,
    float64,
    levi_civita,
    levi_civita_rotation,
    pytree_dataclass,
    rotation_dim,
    strain_vector_to_tensors,
    tensors_to_strain_vector,
)
from .packing import Packing

__all__ = [
    "PolynomialFields",
    "contact_deformation",
    "contact_deformation_from_strain",
    "evaluate_fields",
    "fields_from_strain",
    "pair_deformation",
    "strain_from_fields",
]


@float64
def pair_deformation(u_a, w_a, u_b, w_b, r_ac, r_bc):
    """Eqns 1-2 for one contact (or broadcast over contacts).

    u_a, u_b: (..., d); w_a, w_b: (..., r); r_ac, r_bc: (..., d).
    Returns ``delta`` (..., d) and ``theta`` (..., r)."""
    delta = (u_b + cross(w_b, r_bc)) - (u_a + cross(w_a, r_ac))
    theta = w_b - w_a
    return delta, theta


@float64
def contact_deformation(packing: Packing, u: jax.Array, omega: jax.Array):
    """Contact deformations of every contact from particle motions (eqns 1-2).

    u: (N, d) displacements; omega: (N, r) rotations. Returns delta (M, d), theta (M, r)."""
    u, omega = jnp.asarray(u), jnp.asarray(omega)  # NumPy inputs, indexed by traced contacts
    a, b = packing.contacts[:, 0], packing.contacts[:, 1]
    return pair_deformation(u[a], omega[a], u[b], omega[b], packing.r_ac, packing.r_bc)


@float64
def contact_deformation_from_strain(packing: Packing, eps: jax.Array):
    """Contact deformations from the strain vector ``{eps}`` (eqns 21, 28 as resolved above).

    eps: (n,) strain vector (12 in 2D, 36 in 3D). Returns delta (M, d), theta (M, r)."""
    d = packing.dim
    eps2, eps3, kappa = strain_vector_to_tensors(eps, d)
    l = packing.branch_vector
    J = packing.fabric_J
    Xc = packing.contact_X
    delta = l @ eps2.T + 0.5 * jnp.einsum("ijk,cjk->ci", eps3, J)
    theta = l @ kappa.T
    if d == 2:
        # e_ijz X^c_n ... in 2D: the rotation term is kappa_z. l  times (omega x X^c) pattern:
        # e_ijn X^c_n l_k kappa_jk with j = z: (theta_z) * (-X^c_y, X^c_x) = theta x X^c
        delta = delta + cross(theta, Xc)
    else:
        e = jnp.asarray(levi_civita())
        delta = delta + jnp.einsum("ijn,cn,ck,jk->ci", e, Xc, l, kappa)
    return delta, theta


@pytree_dataclass
class PolynomialFields:
    """Coefficients of the continuum fields (eqns 19-20), a pytree.

    a: (d,) mean-displacement coefficient; grad_u: (d, d) ``u_i,j``; hess_u: (d, d, d)
    ``u_i,jk`` (symmetric in j, k); omega_mean: (r,) mean rotation; grad_omega: (r, d)
    ``omega_i,j``."""

    a: jax.Array
    grad_u: jax.Array
    hess_u: jax.Array
    omega_mean: jax.Array
    grad_omega: jax.Array


@float64
def evaluate_fields(fields: PolynomialFields, X: jax.Array):
    """u and omega of the fields at points X (P, d) measured from the origin (eqns 19-20).

    Returns u (P, d) and omega (P, r)."""
    u = fields.a + X @ fields.grad_u.T + 0.5 * jnp.einsum("ijk,pj,pk->pi", fields.hess_u, X, X)
    omega = fields.omega_mean + X @ fields.grad_omega.T
    return u, omega


@float64
def strain_from_fields(fields: PolynomialFields) -> jax.Array:
    """The strain vector ``{eps}`` of polynomial fields (eqns 26-27, symmetric form)."""
    d = fields.grad_u.shape[0]
    e = jnp.asarray(levi_civita_rotation(d))  # e_ijm (2D: m = z only)
    eps2 = fields.grad_u + jnp.einsum("ijm,m->ij", e, fields.omega_mean)
    t = jnp.einsum("ijm,mk->ijk", e, fields.grad_omega)
    eps3 = fields.hess_u + t + jnp.swapaxes(t, 1, 2)
    return tensors_to_strain_vector(eps2, eps3, fields.grad_omega, d)


@float64
def fields_from_strain(eps: jax.Array, d: int, omega_mean=None, a=None) -> PolynomialFields:
    """Polynomial fields whose strain measures are ``eps`` (inverse of eqns 26-27).

    The strains fix the fields up to a rigid motion: ``a`` (default 0) and the mean rotation
    ``omega_mean`` (default 0, when ``u_i,j = eps_ij``) choose it."""
    r = rotation_dim(d)
    eps2, eps3, kappa = strain_vector_to_tensors(eps, d)
    w = jnp.zeros(r, dtype=eps.dtype) if omega_mean is None else jnp.asarray(omega_mean)
    a = jnp.zeros(d, dtype=eps.dtype) if a is None else jnp.asarray(a)
    e = jnp.asarray(levi_civita_rotation(d))
    grad_u = eps2 - jnp.einsum("ijm,m->ij", e, w)
    t = jnp.einsum("ijm,mk->ijk", e, kappa)
    hess_u = eps3 - t - jnp.swapaxes(t, 1, 2)
    return PolynomialFields(a=a, grad_u=grad_u, hess_u=hess_u, omega_mean=w, grad_omega=kappa)


def split_dofs(q: jax.Array, d: int):
    """Split a global dof vector (N (d + r),) or array (N, d + r) into u (N, d), omega (N, r)."""
    r = rotation_dim(d)
    q = q.reshape(-1, d + r)
    return q[:, :d], q[:, d:]


def join_dofs(u: jax.Array, omega: jax.Array) -> jax.Array:
    """Inverse of :func:`split_dofs`: the flat (N (d + r),) vector."""
    return jnp.concatenate([u, omega], axis=1).reshape(-1)


_ = np  # numpy is used by callers of this module's constants
