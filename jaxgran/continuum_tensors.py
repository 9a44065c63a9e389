"""The constitutive tensors A, B, C, E, F, H (Chang & Liao 1990, eqns 59-67): the container
:class:`ConstitutiveTensors`, the tensors as blocks of [C] (any contact law,
:func:`tensors_from_matrix`) and the paper's explicit sums (the linear law only,
:func:`explicit_sums`), the independent check of the autodiff route.
:func:`jaxgran.continuum.constitutive_tensors` chooses between them.

The tensors A-H (eqns 59-67), index placement checked against autodiff
----------------------------------------------------------------------
With full-index strains ``eps_kl``, ``eps_klm`` (symmetric in l, m, both orders present in
the sums) and ``kappa_kl = omega_k,l``, the contact deformation is (eqn 28 with the 1/2 of
:mod:`jaxgran.kinematics`)::

    delta_i = eps_ij l_j + 1/2 eps_ijk J_jk + e_ijn X^c_n l_k kappa_jk,   theta_i = kappa_ij l_j

and with ``f = K delta``, ``m = G theta`` inserted in eqns 45, 50, 58::

    sigma_ij = A_ijkl eps_kl     + B_ijklm eps_klm       + C_ijkl kappa_kl          (59)
    T_ijp    = 2 B_lkpij eps_kl  + E_ijpklm eps_klm      + F_ijpkl kappa_kl         (60)
    M_ij     = C_lkji eps_kl     + 1/2 F_lmkji eps_klm   + H_ijkl kappa_kl          (61)

    A_ijkl   = (1/V)  sum_c l_i K_jk l_l                                             (62)
    B_ijklm  = (1/2V) sum_c l_i K_jk J_lm                                            (63)
    C_ijkl   = (1/V)  sum_c l_i K_jm e_mkn X^c_n l_l                                 (64)
    E_ijpklm = (1/2V) sum_c J_ij K_pk J_lm                                           (65)
    F_ijpkl  = (1/V)  sum_c J_ij K_pm e_mkn X^c_n l_l                                (66)
    H_ijkl   = (1/V)  sum_c l_i G_jk l_l + (1/V) sum_c l_i e_jmn X^c_m K_nv e_vku X^c_u l_l  (67)

Corrections to the seed's (OCR'd) eqns 59-67, all verified by the tests against the Hessian:

* eqns 63 and 65 carry a factor 1/2 (the 1/2 on ``J`` in eqn 28; the seed drops it), and
  the last two indices of B and E are those of ``J_lm`` (the seed prints ``J_ml``: the same,
  J is symmetric);
* the seed's eqns 64, 66 and 67 print ``l_i`` at the end; it is ``l_l`` (the index of the
  strain ``kappa_kl``);
* the coupling blocks of eqns 60 and 61 are the transposes of B, C and F *with factors*:
  ``2 B_lkpij`` in eqn 60 and ``C_lkji``, ``1/2 F_lmkji`` in eqn 61 (the seed prints
  ``B_lokil``, ``C_ikjl`` and ``F_mlkil``, garbled). The factors 2 and 1/2 arise because the
  conjugate of ``eps_klm`` is ``T/2`` (``T_ijp = (2/V) dW/d eps_pij``) while those of
  ``eps_kl`` and ``kappa_kl`` are ``sigma_lk = (1/V) dW/d eps_kl`` and ``M_lk = (1/V)
  dW/d kappa_kl``;
* the symmetries ``A_ijkl = A_lkji``, ``E_ijpklm = E_mlkpji`` and ``H_ijkl = H_lkji`` hold as
  printed (the paper's statement after eqn 67).

2D shapes
---------
The rotation index is z only and is kept as a length-1 axis, consistent with ``kappa`` (1, 2)
of :func:`jaxgran.conventions.strain_vector_to_tensors` and ``StressMeasures.M`` (2, 1):
A (2,2,2,2), B (2,2,2,2,2), C (2,2,1,2), E (2,2,2,2,2,2), F (2,2,2,1,2), H (2,1,1,2).
In 3D: A (3,)*4, B (3,)*5, C (3,)*4, E (3,)*6, F (3,)*5, H (3,)*4.
"""

from __future__ import annotations

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from .conventions import (
    float64,
    levi_civita,
    pytree_dataclass,
    rotation_dim,
    strain_size,
    strain_vector_to_tensors,
    tensors_to_strain_vector,
)
from .law import LinearContactLaw, stiffness_tensors
from .packing import Packing
from .stress import StressMeasures, paper_to_conjugate

__all__ = ["ConstitutiveTensors", "explicit_sums", "tensors_from_matrix"]


# --------------------------------------------------------------------------- the container


@pytree_dataclass
class ConstitutiveTensors:
    """The constitutive tensors of eqns 59-67 (full indices; see the module docstring).

    Fields (2D shapes first, 3D in brackets):
        A: (2,2,2,2) [(3,)*4] ``A_ijkl``; B: (2,)*5 [(3,)*5] ``B_ijklm``;
        C: (2,2,1,2) [(3,)*4] ``C_ijkl``; E: (2,)*6 [(3,)*6] ``E_ijpklm``;
        F: (2,2,2,1,2) [(3,)*5] ``F_ijpkl``; H: (2,1,1,2) [(3,)*4] ``H_ijkl``.
    """

    A: jax.Array
    B: jax.Array
    C: jax.Array
    E: jax.Array
    F: jax.Array
    H: jax.Array

    @property
    def dim(self) -> int:
        return int(self.A.shape[0])

    @property
    def B_prime(self) -> jax.Array:
        """``B'_ijpkl = 2 B_lkpij``: ``dT_ijp / d eps_kl`` (eqn 60). Shape (d, d, d, d, d)."""
        return 2.0 * jnp.einsum("lkpij->ijpkl", self.B)

    @property
    def C_prime(self) -> jax.Array:
        """``C'_ijkl = C_lkji``: ``dM_ij / d eps_kl`` (eqn 61). Shape (d, r, d, d)."""
        return jnp.einsum("lkji->ijkl", self.C)

    @property
    def F_prime(self) -> jax.Array:
        """``F'_ijklm = 1/2 F_lmkji``: ``dM_ij / d eps_klm`` (eqn 61). Shape (d, r, d, d, d)."""
        return 0.5 * jnp.einsum("lmkji->ijklm", self.F)

    @float64
    def stress(self, eps) -> StressMeasures:
        """sigma, T, M of eqns 59-61 at the strain vector ``eps`` (n,)."""
        return _tensor_stress(self, jnp.asarray(eps, jnp.float64))

    def _stress(self, eps) -> StressMeasures:
        d = self.dim
        e2, e3, k = strain_vector_to_tensors(eps, d)
        sigma = (
            jnp.einsum("ijkl,kl->ij", self.A, e2)
            + jnp.einsum("ijklm,klm->ij", self.B, e3)
            + jnp.einsum("ijkl,kl->ij", self.C, k)
        )
        T = (
            jnp.einsum("ijpkl,kl->ijp", self.B_prime, e2)
            + jnp.einsum("ijpklm,klm->ijp", self.E, e3)
            + jnp.einsum("ijpkl,kl->ijp", self.F, k)
        )
        M = (
            jnp.einsum("ijkl,kl->ij", self.C_prime, e2)
            + jnp.einsum("ijklm,klm->ij", self.F_prime, e3)
            + jnp.einsum("ijkl,kl->ij", self.H, k)
        )
        return StressMeasures(sigma=sigma, T=T, M=M)

    @float64
    def matrix(self) -> jax.Array:
        """[C] (n, n) rebuilt from the tensors: ``paper_to_conjugate(stress(eps))`` is linear
        in ``eps`` and its Jacobian is [C]."""
        return _tensor_matrix(self)

    def max_abs_difference(self, other: ConstitutiveTensors) -> float:
        return float(
            max(
                jnp.max(jnp.abs(getattr(self, k) - getattr(other, k)))
                for k in ("A", "B", "C", "E", "F", "H")
            )
        )


@jax.jit
def _tensor_stress(t: ConstitutiveTensors, eps: jax.Array) -> StressMeasures:
    return t._stress(eps)


@jax.jit
def _tensor_matrix(t: ConstitutiveTensors) -> jax.Array:
    n = strain_size(t.dim)
    return jax.jacfwd(lambda e: paper_to_conjugate(t._stress(e)))(jnp.zeros(n, t.A.dtype))


def _full_index_sizes(d: int) -> tuple[int, int, int]:
    r = rotation_dim(d)
    return d * d, d * d * d, r * d


# --------------------------------------------------------------------------- from [C]


@partial(jax.jit, static_argnames=("d",))
def tensors_from_matrix(Cmat: jax.Array, d: int) -> ConstitutiveTensors:
    """Blocks of the Hessian of ``W~(eps_kl, eps_klm, kappa_kl) = W({eps}(full))`` (/V),
    rescaled: ``sigma_ij = (1/V) dW/d eps_ji``, ``T_ijp = (2/V) dW/d eps_pij``,
    ``M_ij = (1/V) dW/d kappa_ji``. ``Cmat`` is [C]; the chain rule through the linear map
    full tensors -> {eps} (:func:`jaxgran.conventions.tensors_to_strain_vector`, whose
    Jacobian is taken by autodiff) gives the full-index Hessian ``Q^T [C] Q``."""
    r = rotation_dim(d)
    n2, n3, nk = _full_index_sizes(d)

    def to_vec(t):
        return tensors_to_strain_vector(
            t[:n2].reshape(d, d), t[n2 : n2 + n3].reshape(d, d, d), t[n2 + n3 :].reshape(r, d), d
        )

    Q = jax.jacfwd(to_vec)(jnp.zeros(n2 + n3 + nk))  # (n, n_full)
    Hf = Q.T @ Cmat @ Q  # (1/V) d2W / d full d full
    s2, s3, sk = slice(0, n2), slice(n2, n2 + n3), slice(n2 + n3, None)
    dd, ddd, rd = (d, d), (d, d, d), (r, d)

    def blk(a, b, sa, sb):
        return Hf[a, b].reshape(*sa, *sb)

    # sigma_ij <- row eps_ji; T_ijp <- 2 x row eps_pij; M_ij <- row kappa_ji
    A = jnp.einsum("jikl->ijkl", blk(s2, s2, dd, dd))
    B = jnp.einsum("jiklm->ijklm", blk(s2, s3, dd, ddd))
    C = jnp.einsum("jikl->ijkl", blk(s2, sk, dd, rd))
    E = 2.0 * jnp.einsum("pijklm->ijpklm", blk(s3, s3, ddd, ddd))
    F = 2.0 * jnp.einsum("pijkl->ijpkl", blk(s3, sk, ddd, rd))
    H = jnp.einsum("jikl->ijkl", blk(sk, sk, rd, rd))
    return ConstitutiveTensors(A=A, B=B, C=C, E=E, F=F, H=H)


# --------------------------------------------------------------------------- explicit sums


def _levi_blocks(d: int):
    """``e_mkn`` (trans, rot, trans) and ``e_jmn`` (rot, trans, trans) as arrays."""
    e = levi_civita()
    t = np.arange(d)
    rot = np.array([2]) if d == 2 else np.arange(3)
    return jnp.asarray(e[np.ix_(t, rot, t)]), jnp.asarray(e[np.ix_(rot, t, t)])


def explicit_sums(packing: Packing, law: LinearContactLaw) -> tuple:
    """The explicit sums of eqns 62-67 over the packing's contacts, without the 1/V:
    ``(A, B, C, E, F, H)`` times V (shapes of :class:`ConstitutiveTensors`). Closed sums
    exist for the linear law only (``f = K delta``, ``m = G theta``); summed by chunks of
    contacts in :func:`jaxgran.continuum.constitutive_tensors`."""
    d = packing.dim
    l = packing.branch_vector
    J = packing.fabric_J
    Xc = packing.contact_X
    K, G = stiffness_tensors(law, packing.normals)
    e_tr_t, e_r_tt = _levi_blocks(d)
    A = jnp.einsum("ci,cjk,cl->ijkl", l, K, l)
    B = 0.5 * jnp.einsum("ci,cjk,clm->ijklm", l, K, J)
    KeX = jnp.einsum("cjm,mkn,cn->cjk", K, e_tr_t, Xc)  # K_jm e_mkn X^c_n
    C = jnp.einsum("ci,cjk,cl->ijkl", l, KeX, l)
    E = 0.5 * jnp.einsum("cij,cpk,clm->ijpklm", J, K, J)
    F = jnp.einsum("cij,cpk,cl->ijpkl", J, KeX, l)
    eXKeX = jnp.einsum("jmn,cm,cnk->cjk", e_r_tt, Xc, KeX)  # e_jmn X_m K_nv e_vku X_u
    H = jnp.einsum("ci,cjk,cl->ijkl", l, G + eXKeX, l)
    return A, B, C, E, F, H
