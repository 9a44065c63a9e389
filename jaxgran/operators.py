"""The operator layer: the linear maps between motions, strains and contact deformations,
and the sums that build stiffnesses from contact stiffnesses. Written once; the discrete
solve, the continuum method, calibration, sweeps and periodic homogenization use them.

For a contact c with stiffness ``S_c`` (k, k), k = d + r (:func:`jaxgran.law.contact_stiffness`)
and geometric stiffness ``Kg_c`` (d, d) (:func:`jaxgran.law.geometric_stiffness`):

* ``D_c`` (k, 2k), :func:`pair_operator`: ``z_c = (delta, theta) = D_c q_pair`` with
  ``q_pair = [u_a, omega_a, u_b, omega_b]`` (eqns 1-2);
* ``L`` (d, 2k), :func:`branch_operator`: ``dl = u_b - u_a``, the change of the branch vector;
* ``B_c`` (k, n), :func:`strain_operator`: ``z_c = B_c {eps}`` (eqns 21, 28);
* ``B^l_c`` (d, n), :func:`branch_strain_operator`: ``dl`` of the polynomial fields of
  ``{eps}`` (zero mean rotation), evaluated at the two centres;
* the contact block of the discrete stiffness (:func:`pair_blocks`)
  ``K_c = D_c^T S_c D_c + L^T Kg_c L`` (2k, 2k), assembled by :mod:`jaxgran.discrete.assembly`;
* ``[C] = (1/V) sum_c (B_c^T S_c B_c + B^l_c^T Kg_c B^l_c)`` (:func:`constitutive_from_blocks`),
  the one place [C] is summed (eqn 70 and its autodiff form);
* for a periodic cell under a macroscopic displacement gradient ``E`` (d, d):
  ``B^E_c`` (k, d^2), :func:`cell_strain_operator`, ``z_c = B^E_c vec(E)`` (``delta = E l``
  through the image, ``theta = 0``), and ``L^E_c`` (d, d^2), :func:`cell_branch_operator`,
  ``dl = E l``; the cell problem's contact blocks over ``[q_a, q_b, vec E]``
  (:func:`cell_blocks`) are ``[D_c B^E_c]^T S_c [D_c B^E_c] + [L L^E_c]^T Kg_c [L L^E_c]``.

Shapes: M contacts, d, r, k = d + r, n the strain-vector size (12 in 2D, 36 in 3D). Every
public function here is transformable (jit, grad, vmap) and returns float64 (the rule of
:mod:`jaxgran.conventions`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from .conventions import float64, rotation_dim, strain_size
from .kinematics import (
    contact_deformation_from_strain,
    evaluate_fields,
    fields_from_strain,
    pair_deformation,
)
from .law import ContactLaw, contact_geometry, contact_stiffness, geometric_stiffness

__all__ = [
    "branch_operator",
    "branch_strain_operator",
    "cell_blocks",
    "cell_branch_operator",
    "cell_strain_operator",
    "constitutive_from_blocks",
    "pair_blocks",
    "pair_operator",
    "strain_operator",
    "tangent",
]


@float64
def tangent(law: ContactLaw, packing):
    """The law's stiffness at the packing's reference state: ``(S, Kg)`` with S (M, k, k)
    and Kg (M, d, d) or ``None`` (no carried forces). Works for free and periodic packings."""
    geometry = contact_geometry(packing)
    reference = law.reference(packing)
    return contact_stiffness(law, geometry, reference), geometric_stiffness(
        law, geometry, reference
    )


@float64
def pair_operator(r_ac: jax.Array, r_bc: jax.Array) -> jax.Array:
    """``D_c`` (M, k, 2k): the Jacobian of (delta, theta) over [u_a, w_a, u_b, w_b]
    (eqns 1-2); r_ac, r_bc (M, d)."""
    d = r_ac.shape[-1]
    k = d + rotation_dim(d)

    def z(q, ra, rb):
        delta, theta = pair_deformation(q[:d], q[d:k], q[k : k + d], q[k + d :], ra, rb)
        return jnp.concatenate([delta, theta])

    q0 = jnp.zeros(2 * k, r_ac.dtype)
    return jax.vmap(jax.jacfwd(z), in_axes=(None, 0, 0))(q0, r_ac, r_bc)


def branch_operator(d: int, dtype=jnp.float64) -> jax.Array:
    """``L`` (d, 2k): ``dl = u_b - u_a`` from [u_a, w_a, u_b, w_b]."""
    r = rotation_dim(d)
    eye = jnp.eye(d, dtype=dtype)
    zero = jnp.zeros((d, r), dtype)
    return jnp.concatenate([-eye, zero, eye, zero], axis=1)


@float64
def pair_blocks(D: jax.Array, S: jax.Array, Kg: jax.Array | None = None) -> jax.Array:
    """Contact blocks ``D^T S D (+ L^T Kg L)`` (M, 2k, 2k) of the discrete stiffness
    (D (M, k, 2k), S (M, k, k), Kg (M, d, d) or None). The contraction is written as 2k
    broadcast products that XLA fuses into one pass over the contacts: as a batched
    ``einsum`` it ran as M tiny matrix products, 1.1-1.3x slower at 1e6 disks and 1e5
    spheres on a CPU (``benchmarks/README.md``, issue 15)."""
    k = S.shape[-1]
    SD = sum(S[:, :, b, None] * D[:, None, b, :] for b in range(k))  # (M, k, 2k)
    blocks = sum(D[:, a, :, None] * SD[:, a, None, :] for a in range(k))
    if Kg is not None:
        L = branch_operator(D.shape[1] - rotation_dim_from_k(D.shape[1]), D.dtype)
        blocks = blocks + jnp.einsum("ai,cab,bj->cij", L, Kg, L)
    return blocks


def rotation_dim_from_k(k: int) -> int:
    """r from k = d + r (3 -> 1, 6 -> 3)."""
    return {3: 1, 6: 3}[k]


@float64
def strain_operator(packing) -> jax.Array:
    """``B_c`` (M, k, n): (delta, theta) of every contact from ``{eps}`` (eqns 21, 28)."""
    n = strain_size(packing.dim)
    zero = jnp.zeros(n, jnp.asarray(packing.positions).dtype)
    Bd, Bt = jax.jacfwd(lambda e: contact_deformation_from_strain(packing, e))(zero)
    return jnp.concatenate([Bd, Bt], axis=1)


@float64
def branch_strain_operator(packing) -> jax.Array:
    """``B^l_c`` (M, d, n): the change of each branch vector under the polynomial fields of
    ``{eps}`` with zero mean rotation (:func:`jaxgran.kinematics.fields_from_strain`)."""
    d = packing.dim
    X = packing.X
    a, b = packing.contacts[:, 0], packing.contacts[:, 1]

    def dl(eps):
        u, _ = evaluate_fields(fields_from_strain(eps, d), X)
        return u[b] - u[a]

    zero = jnp.zeros(strain_size(d), X.dtype)
    return jax.jacfwd(dl)(zero)


@float64
def constitutive_from_blocks(
    B: jax.Array,
    S: jax.Array,
    volume,
    Bl: jax.Array | None = None,
    Kg: jax.Array | None = None,
) -> jax.Array:
    """``[C] = (1/V) sum_c (B_c^T S_c B_c + B^l_c^T Kg_c B^l_c)`` (n, n), symmetrized.

    B (M, k, n), S (M, k, k); Bl (M, d, n) and Kg (M, d, d) optional (prestress)."""
    C = jnp.einsum("can,cab,cbm->nm", B, S, B)
    if Kg is not None:
        C = C + jnp.einsum("can,cab,cbm->nm", Bl, Kg, Bl)
    C = C / volume
    return 0.5 * (C + C.T)


# --------------------------------------------------------------------------- periodic cells


@float64
def cell_branch_operator(branch: jax.Array) -> jax.Array:
    """``L^E_c`` (M, d, d^2): ``dl = E l`` of each branch vector ``l`` (M, d) (through the
    periodic image) under a displacement gradient ``E`` (d, d), ``vec E`` row-major
    (``E_pq`` at ``p d + q``): ``L^E[c, i, p d + q] = delta_ip l_q``."""
    m, d = branch.shape
    eye = jnp.eye(d, dtype=branch.dtype)
    return jnp.einsum("ip,cq->cipq", eye, branch).reshape(m, d, d * d)


@float64
def cell_strain_operator(branch: jax.Array) -> jax.Array:
    """``B^E_c`` (M, k, d^2): the contact deformation ``z_c = (delta, theta)`` that a
    displacement gradient ``E`` gives the contact through its image, ``delta = E l``,
    ``theta = 0`` (the periodic image shift moves with the cell); branch (M, d)."""
    m, d = branch.shape
    LE = cell_branch_operator(branch)
    return jnp.concatenate([LE, jnp.zeros((m, rotation_dim(d), d * d), LE.dtype)], axis=1)


@float64
def cell_blocks(
    D: jax.Array,
    branch: jax.Array,
    S: jax.Array,
    Kg: jax.Array | None = None,
    *,
    rotations: bool = True,
) -> jax.Array:
    """The cell problem's contact blocks (M, 2k' + d^2, 2k' + d^2) over
    ``[q_a, q_b, vec E]``: ``[D B^E]^T S [D B^E] (+ [L L^E]^T Kg [L L^E])``, the Hessian of
    the contact energy at the reference with ``delta = D q + E l`` and ``dl = u_b - u_a + E l``.

    D (M, k, 2k) (:func:`pair_operator`), branch (M, d), S (M, k, k), Kg (M, d, d) or None.
    ``rotations=False`` holds the particle rotations (their columns are dropped: k' = d);
    else k' = k."""
    m, d = branch.shape
    k = D.shape[1]
    if rotations:
        cols = jnp.arange(2 * k)
    else:
        cols = jnp.concatenate([jnp.arange(d), k + jnp.arange(d)])
    Dq = D[:, :, cols]
    full = jnp.concatenate([Dq, cell_strain_operator(branch)], axis=2)
    H = jnp.einsum("cai,cab,cbj->cij", full, S, full)
    if Kg is not None:
        L = branch_operator(d, D.dtype)[:, cols]
        Lfull = jnp.concatenate(
            [jnp.broadcast_to(L, (m, *L.shape)), cell_branch_operator(branch)], axis=2
        )
        H = H + jnp.einsum("cai,cab,cbj->cij", Lfull, Kg, Lfull)
    return 0.5 * (H + jnp.swapaxes(H, 1, 2))
