"""The microstructural continuum method (Chang & Liao 1990, sections 3.4 and 4.2).

Shapes: N particles, M contacts, d dimensions (2 or 3), r rotation components (1 in 2D, 3 in
3D), n = 12 (2D) or 36 (3D) entries of the strain vector ``{eps}`` (order in
:mod:`jaxgran.conventions`).

The constitutive matrix (eqn 68)
--------------------------------
``[C] = (1/V) d2W/d{eps}2`` is the Hessian of the strain energy
:func:`jaxgran.energy.strain_energy_of_strain` of the polynomial fields. W is quadratic in
``{eps}``, so the Hessian is exact and ``{sigma} = [C]{eps}`` is the energy-conjugate stress
vector ``(1/V) dW/d{eps}`` (:func:`stress_vector`), related to the paper's sigma, T, M by
:func:`jaxgran.stress.paper_to_conjugate`. It is computed contact by contact: per contact the
Jacobian ``B_c = d(delta, theta)/d{eps}`` of the kinematics (eqns 21, 28; ``jax.jacfwd`` of
:func:`jaxgran.kinematics.contact_deformation_from_strain`) and the Hessian ``H_c`` of the
contact energy (``jax.hessian`` of :func:`jaxgran.energy.contact_energy`, i.e. ``K^c`` and
``G^c``), then ``[C] = (1/V) sum_c B_c^T H_c B_c``, summed in chunks of contacts (cache-sized,
``lax.scan``). The alternative ``method="hessian"`` (the Hessian of the total energy,
``jax.hessian``, by chunks) gives the same matrix to round-off; see
``benchmarks/continuum_tensors.py`` for their timings.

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
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np

from .conventions import (
    float64,
    levi_civita,
    pytree_dataclass,
    rotation_dim,
    strain_labels,
    strain_size,
    strain_vector_to_tensors,
    tensors_to_strain_vector,
)
from .energy import contact_energy, strain_energy_of_strain
from .errors import JaxgranError, LoadError, OptionError, SingularSystemError
from .kinematics import PolynomialFields, contact_deformation_from_strain, evaluate_fields
from .kinematics import fields_from_strain as _fields_from_strain
from .law import LinearContactLaw, stiffness_tensors
from .packing import Packing
from .stress import StressMeasures, paper_to_conjugate

__all__ = [
    "ConstitutiveTensors",
    "ContinuumSolution",
    "constitutive_matrix",
    "constitutive_tensors",
    "continuum_energy",
    "solve_continuum",
    "stress_vector",
]

MatrixMethod = Literal["jacobian", "hessian"]
TensorMethod = Literal["hessian", "sums"]

DEFAULT_CHUNK = 1024
"""Contacts per chunk of the per-contact sums (cache-sized; see the benchmark)."""


# --------------------------------------------------------------------------- chunked sums


def _law_leaves(law: LinearContactLaw, m: int, dtype) -> tuple[list, jax.tree_util.PyTreeDef]:
    leaves, treedef = jax.tree_util.tree_flatten(law)
    return [jnp.broadcast_to(jnp.asarray(v, dtype), (m,)) for v in leaves], treedef


def _sum_over_contacts(fn, packing: Packing, law: LinearContactLaw, chunk: int):
    """``sum`` of ``fn(packing_c, law_c)`` over chunks of ``chunk`` contacts (a pytree of
    arrays each chunk). The last chunk is padded with copies of contact 0 whose spring
    constants are zero, so they add nothing. Traceable (used inside jit)."""
    m = packing.contacts.shape[0]
    dtype = packing.positions.dtype
    leaves, law_def = _law_leaves(law, m, dtype)
    pk_leaves, pk_def = jax.tree_util.tree_flatten(packing)
    names = ("positions", "radii", "contacts", "contact_points", "volume", "origin")
    if len(pk_leaves) != len(names):  # the Packing pytree layout this relies on
        raise RuntimeError("Packing pytree layout changed; update continuum._sum_over_contacts")
    if m <= chunk:
        return fn(packing, jax.tree_util.tree_unflatten(law_def, leaves))
    nch = -(-m // chunk)
    pad = nch * chunk - m

    def padded(x, fill):
        tail = jnp.broadcast_to(fill, (pad, *x.shape[1:])).astype(x.dtype)
        return jnp.concatenate([x, tail]).reshape(nch, chunk, *x.shape[1:])

    con = padded(packing.contacts, packing.contacts[:1])
    cp = padded(packing.contact_points, packing.contact_points[:1])
    lv = [padded(v, jnp.zeros((), dtype)) for v in leaves]

    def chunk_packing(c, x):
        vals = dict(zip(names, pk_leaves, strict=True))
        vals["contacts"], vals["contact_points"] = c, x
        return jax.tree_util.tree_unflatten(pk_def, [vals[k] for k in names])

    def body(acc, xs):
        c, x, lvs = xs
        out = fn(chunk_packing(c, x), jax.tree_util.tree_unflatten(law_def, lvs))
        return jax.tree_util.tree_map(jnp.add, acc, out), None

    first = fn(
        chunk_packing(con[0], cp[0]), jax.tree_util.tree_unflatten(law_def, [v[0] for v in lv])
    )
    rest = (con[1:], cp[1:], [v[1:] for v in lv])
    acc, _ = jax.lax.scan(body, first, rest)
    return acc


# --------------------------------------------------------------------------- [C]


def _C_jacobian(packing: Packing, law: LinearContactLaw) -> jax.Array:
    """Unnormalized sum_c B_c^T H_c B_c of one chunk (n, n)."""
    d = packing.dim
    r = rotation_dim(d)
    n = strain_size(d)
    zero = jnp.zeros(n, packing.positions.dtype)
    Bd, Bt = jax.jacfwd(lambda e: contact_deformation_from_strain(packing, e))(zero)
    B = jnp.concatenate([Bd, Bt], axis=1)  # (m, d + r, n)
    K, G = stiffness_tensors(law, packing.normals)

    def energy(z, K, G):
        return contact_energy(z[:d], z[d:], K, G)

    Hc = jax.vmap(jax.hessian(energy))(jnp.zeros((B.shape[0], d + r), B.dtype), K, G)
    HB = jnp.einsum("cab,cbn->can", Hc, B)
    return jnp.einsum("can,cam->nm", B, HB)


def _C_hessian(packing: Packing, law: LinearContactLaw) -> jax.Array:
    n = strain_size(packing.dim)
    zero = jnp.zeros(n, packing.positions.dtype)
    return jax.hessian(lambda e: strain_energy_of_strain(packing, law, e))(zero)


@partial(jax.jit, static_argnames=("method", "chunk"))
def _constitutive_matrix(packing, law, method: str, chunk: int):
    fn = _C_jacobian if method == "jacobian" else _C_hessian
    C = _sum_over_contacts(fn, packing, law, chunk) / packing.volume
    return 0.5 * (C + C.T)


def _check_inputs(packing: Packing, law: LinearContactLaw) -> None:
    if not isinstance(packing, Packing):
        raise TypeError(f"packing must be a Packing, got {type(packing).__name__}")
    if not isinstance(law, LinearContactLaw):
        raise TypeError(f"law must be a LinearContactLaw, got {type(law).__name__}")
    law.check_size(packing.num_contacts)


@float64
def constitutive_matrix(
    packing: Packing,
    law: LinearContactLaw,
    *,
    method: MatrixMethod = "jacobian",
    chunk: int = DEFAULT_CHUNK,
) -> jax.Array:
    """The constitutive matrix ``[C] = (1/V) d2W/d{eps}2`` (n, n) of eqn 68.

    Args:
        packing: the packing (M contacts). law: the contact law (scalar or (M,) constants).
        method: ``"jacobian"`` (default): ``(1/V) sum_c B_c^T H_c B_c`` with ``B_c`` the
            autodiff Jacobian of the contact kinematics (eqns 21, 28) and ``H_c`` the autodiff
            Hessian of the contact energy; ``"hessian"``: ``jax.hessian`` of
            :func:`jaxgran.energy.strain_energy_of_strain`. Both sum over chunks of
            ``chunk`` contacts and agree to round-off.
        chunk: contacts per chunk (memory and cache; the result does not depend on it).

    Returns a symmetric (n, n) float64 array (n = 12 in 2D, 36 in 3D), rows and columns in
    the order of :func:`jaxgran.conventions.strain_labels`; positive semidefinite for
    non-negative spring constants. Jit-compiled, and traceable: it works inside
    ``jax.grad``, ``jax.jit`` and ``jax.vmap`` over the law's constants (and the packing's
    positions and contact points), e.g. ``jax.grad(lambda kn: constitutive_matrix(p,
    LinearContactLaw(kn, ks, G))[0, 0])``.
    """
    _check_inputs(packing, law)
    if method not in ("jacobian", "hessian"):
        raise OptionError(f"method must be 'jacobian' or 'hessian', got {method!r}")
    n = strain_size(packing.dim)
    if packing.num_contacts == 0:
        return jnp.zeros((n, n))
    return _constitutive_matrix(packing, law, method, int(max(1, chunk)))


@float64
def stress_vector(packing: Packing, law: LinearContactLaw, eps) -> jax.Array:
    """The energy-conjugate stress vector ``{sigma} = (1/V) dW/d{eps}`` (n,) at strains ``eps``.

    Entry by entry it is ``conj(eps_ij) = sigma_ji``, ``conj(eps_ijk) = T_jki`` (j != k) or
    ``T_jji / 2`` (j == k), ``conj(kappa_ij) = M_ji`` of the paper's stress measures (eqns 45,
    50, 58) of the contact forces of the fields: see :func:`jaxgran.stress.paper_to_conjugate`
    and :func:`jaxgran.stress.conjugate_to_paper`. Equal to ``constitutive_matrix @ eps``."""
    _check_inputs(packing, law)
    return _stress_vector(packing, law, jnp.asarray(eps, jnp.float64))


@jax.jit
def _stress_vector(packing, law, eps):
    return jax.grad(lambda e: strain_energy_of_strain(packing, law, e))(eps) / packing.volume


_evaluate_fields = jax.jit(evaluate_fields)


@float64
def continuum_energy(C: jax.Array, eps, volume) -> jax.Array:
    """``W = 1/2 V {eps}.[C].{eps}`` (scalar)."""
    eps = jnp.asarray(eps, jnp.float64)
    return 0.5 * jnp.asarray(volume) * eps @ jnp.asarray(C) @ eps


# --------------------------------------------------------------------------- tensors A-H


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


@partial(jax.jit, static_argnames=("d",))
def _tensors_from_matrix(Cmat: jax.Array, d: int) -> ConstitutiveTensors:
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


def _levi_blocks(d: int):
    """``e_mkn`` (trans, rot, trans) and ``e_jmn`` (rot, trans, trans) as arrays."""
    e = levi_civita()
    t = np.arange(d)
    rot = np.array([2]) if d == 2 else np.arange(3)
    return jnp.asarray(e[np.ix_(t, rot, t)]), jnp.asarray(e[np.ix_(rot, t, t)])


def _sums_chunk(packing: Packing, law: LinearContactLaw) -> tuple:
    """The explicit sums of eqns 62-67 for one chunk (without the 1/V)."""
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


@partial(jax.jit, static_argnames=("chunk",))
def _tensors_sums(packing, law, chunk: int) -> ConstitutiveTensors:
    out = _sum_over_contacts(_sums_chunk, packing, law, chunk)
    return ConstitutiveTensors(*(x / packing.volume for x in out))


@float64
def constitutive_tensors(
    packing: Packing,
    law: LinearContactLaw,
    method: TensorMethod = "hessian",
    *,
    chunk: int = DEFAULT_CHUNK,
) -> ConstitutiveTensors:
    """The full-index constitutive tensors A, B, C, E, F, H (eqns 59-67; module docstring).

    Args:
        method: ``"hessian"`` (default): blocks of the autodiff Hessian of W with respect to
            the full-index strains (from :func:`constitutive_matrix` and the chain rule through
            the linear map full tensors -> ``{eps}``), rescaled to the paper's stress measures;
            ``"sums"``: the explicit sums of eqns 62-67 (with the corrections of the module
            docstring). The two agree to round-off.
        chunk: contacts per chunk of the sums.
    """
    _check_inputs(packing, law)
    d = packing.dim
    if method == "hessian":
        return _tensors_from_matrix(constitutive_matrix(packing, law, chunk=chunk), d=d)
    if method == "sums":
        if packing.num_contacts == 0:
            return _tensors_from_matrix(jnp.zeros((strain_size(d),) * 2), d=d)
        return _tensors_sums(packing, law, int(max(1, chunk)))
    raise OptionError(f"method must be 'hessian' or 'sums', got {method!r}")


# --------------------------------------------------------------------------- solution


def _echelon(vecs: list[np.ndarray]) -> list[np.ndarray]:
    """A reduced row-echelon basis of span(vecs): each vector leads with +1 at its own label
    (the first labels it can), which reads as "these strains are free". The vectors must be
    dimensionless (every component in the same units): each is scaled to a largest entry of 1
    and the pivot and zeroing thresholds are relative to that."""
    if not vecs:
        return []
    A = np.array(vecs, dtype=np.float64)
    A = A / np.abs(A).max(axis=1, keepdims=True)
    out_rows, col = 0, 0
    k, n = A.shape
    while out_rows < k and col < n:  # thresholds relative to the rows' largest entry (1)
        piv = out_rows + int(np.argmax(np.abs(A[out_rows:, col])))
        if abs(A[piv, col]) < 1e-8:
            col += 1
            continue
        A[[out_rows, piv]] = A[[piv, out_rows]]
        A[out_rows] /= A[out_rows, col]
        for r_ in range(k):
            if r_ != out_rows:
                A[r_] -= A[r_, col] * A[out_rows]
        out_rows += 1
        col += 1
    A[np.abs(A) < 1e-10] = 0.0
    return [row for row in A[:out_rows]]


def _null_space_report(C: np.ndarray, d: int, rtol: float) -> tuple[list[str], int]:
    """Undetermined strain combinations of a (near) singular [C], in words."""
    labels = strain_labels(d)
    diag = np.abs(np.diag(C))
    # [C] is a sum of per-contact PSD terms, so a diagonal entry has no cancellation: it is
    # 0 exactly (no spring works on that strain) or a true stiffness; 1e-300 of the largest
    # only tells the exact zeros. Small directions are judged by the eigenvalues of Cs,
    # relative to the largest (rtol); a zero row's round-off couplings are scaled by 0
    scale = np.where(
        diag > 1e-300 * max(diag.max(), 1e-300), 1.0 / np.sqrt(np.maximum(diag, 1e-300)), 0.0
    )
    Cs = scale[:, None] * C * scale[None, :]
    w, v = np.linalg.eigh(Cs)
    zero_diag = np.flatnonzero(scale == 0.0)
    big = max(np.abs(w).max(), 1e-300)
    null = [k for k in range(len(w)) if abs(w[k]) <= rtol * big]
    # the echelon form and the choice of terms are made in the dimensionless strains of Cs
    # (any units); a zero row of [C] is its own null vector, e_i in either
    back = np.where(scale == 0.0, 1.0, scale)  # dimensionless -> strain units
    vecs = [np.where(scale == 0.0, 0.0, v[:, k]) for k in null]
    for i in zero_diag:
        e = np.zeros(len(labels))
        e[i] = 1.0
        vecs.append(e)
    words = []
    seen = set()
    for row in _echelon([x for x in vecs if np.any(x)]):
        lead = int(np.flatnonzero(row)[0])
        vec = row * back / back[lead]  # strain units, still +1 at the leading label
        big = np.abs(row) > 1e-3 * np.abs(row).max()  # relative to the row (dimensionless)
        terms = [f"{vec[i]:+.3g} {labels[i]}" for i in range(len(vec)) if big[i]]
        text = " ".join(terms)
        if text not in seen:
            seen.add(text)
            words.append(text)
    rank = len(labels) - len(null)  # zero rows of [C] are zero rows of Cs: among `null`
    return words, rank


def _check_nonsingular(C: np.ndarray, d: int, rtol: float) -> None:
    labels = strain_labels(d)
    if not np.all(np.isfinite(C)):
        raise JaxgranError("[C] has NaN or infinite entries: check the packing geometry and law")
    words, rank = _null_space_report(C, d, rtol)
    if words:
        raise SingularSystemError(
            f"the constitutive matrix [C] is singular (rank {rank} of {len(labels)}): the "
            "stresses cannot determine the strain combination(s) "
            + "; ".join(f"[{w}]" for w in words[:6])
            + (f" and {len(words) - 6} more" if len(words) > 6 else "")
            + ". These strains cost no energy (e.g. no tangential or rotation springs, too few "
            "contacts, or contacts all along a line); pass allow_singular=True for the "
            "least-norm strains",
            kind="mechanism",
        )


@pytree_dataclass
class ContinuumSolution:
    """The microstructural continuum solution of ``[C]{eps} = {sigma}`` (eqn 68).

    Fields:
        packing: the packing it was solved for.
        C: (n, n) the constitutive matrix.
        stress: (n,) the conjugate stress vector solved for.
        strain: (n,) the strain vector ``{eps}`` (order of
            :func:`jaxgran.conventions.strain_labels`).
        fields: :class:`~jaxgran.kinematics.PolynomialFields` with ``a = 0`` and
            ``omega_mean = 0`` (eqns 19-20 relative to the origin, i.e. ``u_i,j = eps_ij``).
        u: (N, d) and omega: (N, r) the fields at the particle centers.
        energy: () ``1/2 V {eps}.[C].{eps}``.
        residual: () ``max |[C]{eps} - {sigma}| / max |{sigma}|``.
    """

    packing: Packing
    C: jax.Array
    stress: jax.Array
    strain: jax.Array
    fields: PolynomialFields
    u: jax.Array
    omega: jax.Array
    energy: jax.Array
    residual: jax.Array

    @float64
    def fields_holding(self, particle: int) -> PolynomialFields:
        """The polynomial fields of the same strains plus the rigid motion that holds
        ``particle`` fixed (``u = 0`` and ``omega = 0`` at its center), as the discrete
        method's ``fixed="centroid"`` does (values at the centers: :meth:`fields_relative_to`).

        A rigid motion is ``u -> u + a + phi x X``, ``omega -> omega + phi``: subtracting only
        ``u(X_p)`` and ``omega(X_p)`` would change ``eps_ij`` (its skew part, eqn 32) by
        ``e_ijm omega_m(X_p)``; the rigid motion keeps every strain."""
        n = self.packing.num_particles
        if not 0 <= int(particle) < n:
            raise IndexError(f"particle {particle} out of range 0..{n - 1}")
        Xp = jnp.asarray(self.packing.X)[int(particle)]
        return _relative_fields(self.strain, self.fields.grad_omega, Xp)

    @float64
    def fields_relative_to(self, particle: int) -> tuple[jax.Array, jax.Array]:
        """u (N, d) and omega (N, r) at the particle centers relative to ``particle``
        (see :meth:`fields_holding`): compare with the discrete solution that
        fixes that particle."""
        return _evaluate_fields(self.fields_holding(particle), self.packing.X)


def _as_conjugate(stress, d: int) -> jax.Array:
    if isinstance(stress, StressMeasures):
        if stress.dim != d:
            raise LoadError(f"stress measures are {stress.dim}D, the packing is {d}D")
        vec = _paper_to_conjugate(stress)
    else:
        try:
            vec = jnp.asarray(stress, jnp.float64)
        except (TypeError, ValueError) as exc:
            raise LoadError(f"stress must be numbers: {exc}") from None
        n = strain_size(d)
        if vec.shape != (n,):
            raise LoadError(
                f"stress must be a StressMeasures or a conjugate stress vector of shape ({n},), "
                f"got shape {vec.shape}"
            )
    bad = np.flatnonzero(~np.isfinite(np.asarray(vec)))
    if len(bad):
        labels = strain_labels(d)
        raise LoadError(
            "the stress has NaN or infinite entries, conjugate to "
            + ", ".join(labels[i] for i in bad[:12])
        )
    return vec


# how far from symmetric a user's [C] may be, relative to its largest entry
_SYMMETRY_RTOL = 1e-8


def _check_user_C(C, d: int) -> np.ndarray:
    """A user's [C]: (n, n), finite, symmetric and positive semi-definite, each judged
    relative to the matrix's own scale (its largest entry; its largest Jacobi-scaled
    eigenvalue); OptionError naming what is wrong."""
    n = strain_size(d)
    try:
        Cn = np.asarray(C, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise OptionError(f"C must be a numeric ({n}, {n}) matrix: {exc}") from None
    if Cn.shape != (n, n):
        raise OptionError(f"C must have shape ({n}, {n}) for a {d}D packing, got {Cn.shape}")
    if not np.isfinite(Cn).all():
        raise OptionError("C has NaN or infinite entries")
    big = np.abs(Cn).max()
    if big == 0:
        raise OptionError("C is zero")
    asym = np.abs(Cn - Cn.T).max()
    if asym > _SYMMETRY_RTOL * big:
        i, j = np.unravel_index(np.argmax(np.abs(Cn - Cn.T)), Cn.shape)
        labels = strain_labels(d)
        raise OptionError(
            f"C is not symmetric: |C[{labels[i]}, {labels[j]}] - C[{labels[j]}, {labels[i]}]| = "
            f"{asym:.3g}, {asym / big:.2g} of its largest entry (a stiffness matrix is the "
            "Hessian of an energy)"
        )
    diag = np.diag(Cn)
    if (diag < -_SYMMETRY_RTOL * big).any():
        k = int(np.argmin(diag))
        raise OptionError(
            f"C is indefinite: its diagonal entry for {strain_labels(d)[k]} is {diag[k]:.3g} < 0"
        )
    s = np.where(diag > 0, 1.0 / np.sqrt(np.where(diag > 0, diag, 1.0)), 1.0)
    w = np.linalg.eigvalsh(0.5 * (Cn + Cn.T) * s[:, None] * s[None, :])
    if w[0] < -_SYMMETRY_RTOL * max(w[-1], 0.0) or w[-1] <= 0:
        raise OptionError(
            f"C is indefinite: its (Jacobi-scaled) eigenvalues range from {w[0]:.3g} to "
            f"{w[-1]:.3g}; a stiffness matrix is positive semi-definite"
        )
    return Cn


def _check_rtol(rtol) -> float:
    try:
        r = float(rtol)
    except (TypeError, ValueError):
        raise OptionError(f"rtol must be a number in (0, 1), got {rtol!r}") from None
    if not 0.0 < r < 1.0:
        raise OptionError(f"rtol must be a number in (0, 1), got {rtol!r}")
    return r


@float64(transformable=False, use_instead="jaxgran.constitutive_matrix and jnp.linalg.solve")
def solve_continuum(
    packing: Packing,
    law: LinearContactLaw,
    stress: StressMeasures | jax.Array,
    *,
    C: jax.Array | None = None,
    allow_singular: bool = False,
    rtol: float = 1e-10,
) -> ContinuumSolution:
    """Solve ``[C]{eps} = {sigma}`` (eqn 68) for the strains and the continuum fields.

    Args:
        packing, law: the packing and contact law ([C] by :func:`constitutive_matrix`).
        stress: the paper's stress measures (:class:`~jaxgran.stress.StressMeasures`,
            converted by :func:`~jaxgran.stress.paper_to_conjugate`) or the conjugate stress
            vector (n,).
        C: a precomputed [C] to reuse; it must be (n, n), finite, symmetric and positive
            semi-definite (each relative to its own scale), else OptionError.
        allow_singular: if [C] is singular, return the least-norm strains instead of
            raising.
        rtol: eigenvalues of the Jacobi-scaled [C] below ``rtol`` x the largest count as zero
            (a number in (0, 1), else OptionError).

    Raises:
        LoadError: the stress has the wrong shape or NaN / infinite entries.
        SingularSystemError: [C] is singular (``kind="mechanism"``); the message names the
            undetermined strain combinations (null-space vectors, by label).

    The fields are ``u_i = eps_ij X_j + 1/2 u_i,jk X_j X_k`` and ``omega_i = kappa_ij X_j``
    (eqns 19-20 with ``a = 0``, ``omega_mean = 0``): relative to the origin (the centroid).
    Use :meth:`ContinuumSolution.fields_relative_to` for the fields relative to a particle.
    """
    _check_inputs(packing, law)
    d = packing.dim
    rtol = _check_rtol(rtol)
    sig = _as_conjugate(stress, d)
    Cm = constitutive_matrix(packing, law) if C is None else jnp.asarray(_check_user_C(C, d))
    Cn = np.asarray(Cm)
    if allow_singular:
        eps = jnp.asarray(np.linalg.lstsq(Cn, np.asarray(sig), rcond=rtol)[0])
    else:
        _check_nonsingular(Cn, d, rtol)
        eps = _solve_scaled(Cm, sig)
    fields, u, omega, energy, res = _solution_parts(Cm, sig, eps, packing.X, packing.volume)
    return ContinuumSolution(
        packing=packing,
        C=Cm,
        stress=sig,
        strain=eps,
        fields=fields,
        u=u,
        omega=omega,
        energy=energy,
        residual=res,
    )


@jax.jit
def _solve_scaled(Cm, sig):
    # Jacobi scaling: the blocks carry different length units
    dg = jnp.abs(jnp.diag(Cm))
    s = jnp.where(dg > 0, 1.0 / jnp.sqrt(jnp.where(dg > 0, dg, 1.0)), 1.0)
    return s * jnp.linalg.solve(s[:, None] * Cm * s[None, :], s * sig)


@jax.jit
def _solution_parts(Cm, sig, eps, X, volume):
    d = X.shape[1]
    res = jnp.max(jnp.abs(Cm @ eps - sig)) / jnp.maximum(jnp.max(jnp.abs(sig)), 1e-300)
    fields = _fields_from_strain(eps, d)
    u, omega = evaluate_fields(fields, X)
    return fields, u, omega, 0.5 * volume * eps @ Cm @ eps, res


@jax.jit
def _relative_fields(eps, kappa, Xp):
    d = Xp.shape[0]
    w = -(kappa @ Xp)  # omega(X_p) = 0
    f0 = _fields_from_strain(eps, d, omega_mean=w)
    u_p, _ = evaluate_fields(f0, Xp[None, :])
    return _fields_from_strain(eps, d, omega_mean=w, a=-u_p[0])


_paper_to_conjugate = jax.jit(paper_to_conjugate)
