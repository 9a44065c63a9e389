"""The strain-energy functional: the single source of truth (Chang & Liao 1990, eqns 3-6).

``W = sum_c w_c(delta^c, theta^c) + sum_c w^g_c(dl^c)``: the contact law's energy
(:meth:`jaxgran.law.ContactLaw.energy`; for the linear law
``1/2 (delta.K.delta + theta.G.theta)``) plus, when the law's reference carries forces, the
geometric (prestress) energy of the branch vectors turning
(:meth:`jaxgran.law.ContactLaw.geometric_energy`, ``dl = u_b - u_a``). Contact forces and
couples, the stiffness matrix, [C] and the tensors A-H are all derived from it by automatic
differentiation (their linear forms through :mod:`jaxgran.operators`). Shapes: N particles,
M contacts, d, r.

Every public function here is transformable (``jax.jit``, ``jax.grad``, ``jax.vmap``, with x64
on for the transformation) and returns float64: NumPy arrays when called on concrete arrays,
JAX arrays under a transformation (the rule of :mod:`jaxgran.conventions`, "Float64, JAX
transformations and return types").
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .conventions import float64
from .kinematics import (
    contact_deformation,
    contact_deformation_from_strain,
    evaluate_fields,
    fields_from_strain,
    pair_deformation,
)
from .law import ContactLaw, contact_geometry, force_and_couple, per_contact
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


def _law_energy(packing, law: ContactLaw, delta, theta, dl):
    """Total energy of deformations delta (M, d), theta (M, r) and branch changes dl (M, d)."""
    geometry = contact_geometry(packing)
    reference = law.reference(packing)
    W = jnp.sum(law.energies(delta, theta, geometry, reference))
    if reference.force is None:
        return W
    m = delta.shape[0]
    wg = jax.vmap(lambda lw, x, g, ref: lw.geometric_energy(x, g, ref))(
        per_contact(law, m), dl, geometry, per_contact(reference, m)
    )
    return W + jnp.sum(wg)


def _branch_change(packing, u):
    u = jnp.asarray(u)
    return u[packing.contacts[:, 1]] - u[packing.contacts[:, 0]]


@float64
def strain_energy(packing: Packing, law: ContactLaw, u: jax.Array, omega: jax.Array):
    """Total strain energy W (scalar) of particle motions u (N, d), omega (N, r)."""
    delta, theta = contact_deformation(packing, u, omega)
    return _law_energy(packing, law, delta, theta, _branch_change(packing, u))


@float64
def energy_split(packing: Packing, law: ContactLaw, u: jax.Array, omega: jax.Array):
    """``(W_stretch, W_rotation)``: the energy in the stretch and in the rotation springs
    (Table 3 of the paper): the law's energy with theta = 0 and with delta = 0 (for a law
    that couples the two, the coupling energy is in neither)."""
    delta, theta = contact_deformation(packing, u, omega)
    geometry = contact_geometry(packing)
    reference = law.reference(packing)
    ws = law.energies(delta, jnp.zeros_like(theta), geometry, reference)
    wr = law.energies(jnp.zeros_like(delta), theta, geometry, reference)
    return jnp.sum(ws), jnp.sum(wr)


@float64
def strain_energy_of_strain(packing: Packing, law: ContactLaw, eps: jax.Array):
    """W of the polynomial fields whose strain vector is ``eps`` (n,) (eqns 21, 28)."""
    delta, theta = contact_deformation_from_strain(packing, eps)
    u, _ = evaluate_fields(fields_from_strain(eps, packing.dim), packing.X)
    return _law_energy(packing, law, delta, theta, _branch_change(packing, u))


@float64
def contact_forces(packing: Packing, law: ContactLaw, u: jax.Array, omega: jax.Array):
    """Contact forces f^c (M, d) and couples m^c (M, r) acting on particle a (eqns 3, 5).

    Derived as the gradient of the law's contact energy with respect to (delta, theta)
    (the force turning with a prestressed branch is a second-order term, not included)."""
    delta, theta = contact_deformation(packing, u, omega)
    return force_and_couple(law, delta, theta, contact_geometry(packing), law.reference(packing))
