"""The forward models of calibration: pure-JAX functions of a contact law for one packing.

* :class:`ConstitutiveModel` — ``law -> [C]`` (the continuum method, routes (a) and (c)),
  from :func:`jaxgran.operators.strain_operator`, the law's tangent
  (:func:`jaxgran.operators.tangent`) and :func:`jaxgran.operators.constitutive_from_blocks`
  (or, for a law without carried forces, an equivalent precomputed linear map);
* :class:`DiscreteModel` — ``(law, loads) -> motions`` (the discrete method, route (b)): the
  contact blocks ``D_c^T S_c D_c (+ L^T Kg_c L)`` of :func:`jaxgran.operators.pair_blocks`
  scattered once into the reduced stiffness, solved in a ``jax.lax.custom_linear_solve``
  (implicit differentiation).

Both take any :class:`~jaxgran.law.ContactLaw` (a pytree: jit, grad and vmap over its
parameters, scalars or one value a contact). Shapes: N particles, M contacts, k = d + r dofs
a particle, n = 12 (2D) or 36 (3D).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np
import scipy.sparse as sps

from ..caching import ByKey
from ..caching import digest as _digest
from ..continuum import constitutive_matrix
from ..conventions import dofs_per_particle, float64, rotation_dim
from ..discrete import differentiable_cg
from ..errors import OptionError, SingularSystemError
from ..kinematics import split_dofs
from ..law import (
    ContactLaw,
    LinearContactLaw,
    contact_geometry,
    contact_stiffness,
    geometric_stiffness,
)
from ..operators import (
    branch_operator,
    branch_strain_operator,
    constitutive_from_blocks,
    pair_blocks,
    pair_operator,
    strain_operator,
)
from ..packing import Packing
from ..runtime import warn_if_unconfigured

__all__ = [
    "ConstitutiveModel",
    "DiscreteModel",
    "cached_model",
    "constitutive_matrix_jax",
    "contact_adjacency",
    "reference_particle",
]


def constitutive_matrix_jax(packing: Packing, law: ContactLaw) -> jax.Array:
    """[C] (n, n) by the continuum module's Hessian route
    (:func:`jaxgran.continuum.constitutive_matrix` with ``method="hessian"``: ``(1/V)`` the
    Hessian of :func:`~jaxgran.energy.strain_energy_of_strain` at zero strain), kept under
    this name as the independent reference of :class:`ConstitutiveModel`."""
    return constitutive_matrix(packing, law, method="hessian")


class _Tangent:
    """The law's tangent at one packing with the contact geometry computed once: what
    :func:`jaxgran.operators.tangent` returns, without recomputing the geometry each call."""

    def __init__(self, packing: Packing):
        self.packing = packing
        self.geometry = jax.jit(contact_geometry)(packing)

    def __call__(self, law: ContactLaw):
        """``(S (M, k, k), Kg (M, d, d) or None)``."""
        reference = law.reference(self.packing)
        S = contact_stiffness(law, self.geometry, reference)
        return S, geometric_stiffness(law, self.geometry, reference)


def _entry_pairs(law: ContactLaw, d: int, k: int) -> list[tuple[int, int]]:
    """The (a, b) entries of ``S_c`` that can be nonzero: for the linear law only the K and
    G blocks (eqns 4, 6), for any other law all of them."""
    if isinstance(law, LinearContactLaw):
        return [(a, b) for a in range(k) for b in range(k) if (a < d) == (b < d)]
    return [(a, b) for a in range(k) for b in range(k)]


def _outer(B, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(M, pairs, n, n) the outer products ``B_a (x) B_b`` of the entry pairs (numpy: made
    once, concrete even when first asked for inside a trace)."""
    B = np.asarray(B)
    return B[:, a, :, None] * B[:, b, None, :]


class ConstitutiveModel:
    """``law -> [C]`` for one packing, with the strain operator ``B_c`` computed once.

    ``model(law)`` is pure JAX (jit/vmap/grad over the law's parameters, scalars or (M,)).
    [C] is ``(1/V) sum_c B_c^T S_c B_c`` (:func:`jaxgran.operators.constitutive_from_blocks`,
    plus the geometric term of a law whose reference carries forces). It is linear in the
    entries of ``S_c``: when the outer products ``B_a (x) B_b`` of the entries that can be
    nonzero fit in ``basis_entries`` numbers they are computed once (linear laws use only
    the K and G blocks, any other law all entries), and each law
    costs one matrix-vector product — under ``vmap`` one matrix-matrix product. Both are
    exact (tested against :func:`constitutive_matrix_jax`)."""

    @float64
    def __init__(self, packing: Packing, *, basis_entries: float = 2.5e7):
        self.packing = packing
        self.B = jax.jit(strain_operator)(packing)
        self._tangent = _Tangent(packing)
        self.volume = packing.volume
        self.basis_entries = basis_entries
        self._basis: dict = {}
        self._Q(LinearContactLaw())  # made here, outside any trace (a device array)

    def _Q(self, law: ContactLaw):
        """``(pair_a, pair_b, Q)`` of the law's kind, or None when too large."""
        M, k, n = self.B.shape
        kind = isinstance(law, LinearContactLaw)
        if kind not in self._basis:
            pairs = _entry_pairs(law, self.packing.dim, k)
            if M * len(pairs) * n * n > self.basis_entries:
                self._basis[kind] = None
            else:
                a = np.asarray([p[0] for p in pairs])
                b = np.asarray([p[1] for p in pairs])
                Q = _outer(self.B, a, b).reshape(M * len(pairs), n * n)
                # another law's basis may first be asked for inside a trace: kept in numpy
                self._basis[kind] = (a, b, jax.device_put(Q) if kind else Q)
        return self._basis[kind]

    def tangent(self, law: ContactLaw):
        """``(S, Kg)`` of the law at this packing (as :func:`jaxgran.operators.tangent`)."""
        return self._tangent(law)

    def __call__(self, law: ContactLaw) -> jax.Array:
        S, Kg = self.tangent(law)
        basis = self._Q(law)
        if Kg is not None or basis is None:
            Bl = None if Kg is None else branch_strain_operator(self.packing)
            return constitutive_from_blocks(self.B, S, self.volume, Bl, Kg)
        a, b, Q = basis
        n = self.B.shape[2]
        C = (S[:, a, b].reshape(-1) @ Q).reshape(n, n) / self.volume
        return 0.5 * (C + C.T)


def reference_particle(packing: Packing) -> int:
    """The particle nearest the packing's origin among those with contacts (the one
    ``fixed="centroid"`` holds, as in :func:`jaxgran.solve_discrete`)."""
    X = np.asarray(packing.X)
    r2 = np.einsum("ij,ij->i", X, X)
    r2 = np.where(packing.contacts_per_particle() > 0, r2, np.inf)
    return int(np.argmin(r2))


def _held_particles(packing: Packing, fixed) -> np.ndarray:
    N = packing.num_particles
    if isinstance(fixed, str):
        if fixed != "centroid":
            raise OptionError(f"fixed must be 'centroid' or particle indices, got {fixed!r}")
        return np.array([reference_particle(packing)])
    fixed_p = np.atleast_1d(np.asarray(fixed, dtype=np.int64))
    if fixed_p.size == 0 or fixed_p.min() < 0 or fixed_p.max() >= N:
        raise OptionError(f"fixed particles must be in 0..{N - 1}, got {fixed_p.tolist()}")
    return fixed_p


class DiscreteModel:
    """The discrete method for one packing, as pure JAX functions of the contact law.

    The dofs of the ``fixed`` particles (default: the one nearest the origin) are held at
    zero; the other ``n_free`` dofs are unknown. Shapes: N particles, k = d + r dofs a
    particle, ``q`` (N k,) the flat dof vector of :mod:`jaxgran.conventions`.

    The contact blocks are :func:`jaxgran.operators.pair_blocks` of the law's tangent; the
    dense reduced stiffness (:meth:`stiffness`), its diagonal and the matrix-free product
    (:meth:`matvec`) all scatter those blocks through one map ``contact_free_dofs`` (M, 2k).

    Args:
        packing: the packing.
        fixed: ``"centroid"`` or particle index / indices whose dofs are all held.
        solver: ``"dense"`` (Cholesky of the assembled reduced stiffness), ``"cg"``
            (:func:`jaxgran.discrete.differentiable_cg`: Jacobi-preconditioned conjugate
            gradients on the matrix-free product) or ``"auto"`` (dense up to 4000 free dofs).
        tol, maxiter: CG tolerance (relative residual) and iteration cap.
    """

    @float64
    def __init__(
        self,
        packing: Packing,
        *,
        fixed: str | int | Sequence[int] = "centroid",
        solver: Literal["auto", "dense", "cg"] = "auto",
        tol: float = 1e-12,
        maxiter: int | None = None,
    ):
        self.packing = packing
        d = packing.dim
        self.d, self.r, self.k = d, rotation_dim(d), dofs_per_particle(d)
        N = self.N = packing.num_particles
        self.fixed_particles = _held_particles(packing, fixed)
        held = np.zeros(N * self.k, bool)
        for j in range(self.k):
            held[self.fixed_particles * self.k + j] = True
        self.free = np.flatnonzero(~held)
        self.n_free = len(self.free)
        full_to_free = np.full(N * self.k, self.n_free, dtype=np.int64)  # held -> dropped
        full_to_free[self.free] = np.arange(self.n_free)
        con = np.asarray(packing.contacts)
        dof = np.concatenate(
            [con[:, 0:1] * self.k + np.arange(self.k), con[:, 1:2] * self.k + np.arange(self.k)],
            axis=1,
        )  # (M, 2k)
        self.contact_free_dofs = full_to_free[dof]
        self.D = jax.jit(pair_operator)(packing.r_ac, packing.r_bc)
        self.L = branch_operator(d)
        self.tangent = _Tangent(packing)
        if solver == "auto":
            solver = "dense" if self.n_free <= 4000 else "cg"
        if solver not in ("dense", "cg"):
            raise OptionError(f"solver must be 'auto', 'dense' or 'cg', got {solver!r}")
        self.solver = solver
        if solver == "dense":  # batched dense solves: jaxlib's CPU hang (jaxgran.runtime)
            warn_if_unconfigured("jaxgran.calibrate.DiscreteModel(solver='dense')")
        self.tol = tol
        self.maxiter = maxiter
        self._stiffness_jit = jax.jit(self.stiffness)

    # -- pieces
    def contact_blocks(self, law: ContactLaw) -> jax.Array:
        """(M, 2k, 2k) per-contact stiffness blocks ``D^T S D (+ L^T Kg L)``
        (:func:`jaxgran.operators.pair_blocks`; dof order ``[u_a, omega_a, u_b, omega_b]``)."""
        S, Kg = self.tangent(law)
        return pair_blocks(self.D, S, Kg)

    def _scatter(self, values: jax.Array, idx) -> jax.Array:
        """Sum per-contact dof values (M, 2k) into the free dofs (n_free,)."""
        out = jnp.zeros(self.n_free + 1, values.dtype).at[idx].add(values)
        return out[: self.n_free]

    def stiffness(self, law: ContactLaw) -> jax.Array:
        """(n_free, n_free) dense reduced stiffness (held dofs removed)."""
        blocks = self.contact_blocks(law)
        idx = jnp.asarray(self.contact_free_dofs)
        Kf = jnp.zeros((self.n_free, self.n_free), dtype=blocks.dtype)
        return Kf.at[idx[:, :, None], idx[:, None, :]].add(blocks, mode="drop")

    def diagonal(self, law: ContactLaw) -> jax.Array:
        """(n_free,) diagonal of the reduced stiffness (the CG preconditioner)."""
        diag = jnp.diagonal(self.contact_blocks(law), axis1=1, axis2=2)
        return self._scatter(diag, jnp.asarray(self.contact_free_dofs))

    def to_full(self, x_free: jax.Array) -> jax.Array:
        """(..., N k) flat dofs from free dofs (held dofs zero)."""
        shape = x_free.shape[:-1] + (self.N * self.k,)
        return jnp.zeros(shape, dtype=x_free.dtype).at[..., jnp.asarray(self.free)].set(x_free)

    def contact_motions(self, x_free: jax.Array) -> jax.Array:
        """(..., M, 2k) the pair dofs of every contact (held dofs read 0)."""
        zero = jnp.zeros(x_free.shape[:-1] + (1,), x_free.dtype)
        return jnp.concatenate([x_free, zero], axis=-1)[..., jnp.asarray(self.contact_free_dofs)]

    def matvec(self, law: ContactLaw, x_free: jax.Array) -> jax.Array:
        """``K_ff x`` matrix-free, contact by contact (vectorised): ``sum_c K_c x_c`` with the
        factors of the blocks, ``D^T (S (D x_c)) + L^T (Kg (L x_c))`` (fewer operations than
        forming the blocks)."""
        S, Kg = self.tangent(law)
        xc = self.contact_motions(x_free)
        z = jnp.einsum("cai,ci->ca", self.D, xc)
        g = jnp.einsum("cai,ca->ci", self.D, jnp.einsum("cab,cb->ca", S, z))
        if Kg is not None:
            dl = jnp.einsum("ai,ci->ca", self.L, xc)
            g = g + jnp.einsum("ai,ca->ci", self.L, jnp.einsum("cab,cb->ca", Kg, dl))
        return self._scatter(g, jnp.asarray(self.contact_free_dofs))

    def factor(self, law: ContactLaw):
        """The Cholesky factor of the reduced stiffness (``solver="dense"``; else ``None``),
        outside differentiation (derivatives come from the implicit function theorem)."""
        if self.solver != "dense":
            return None
        return jax.scipy.linalg.cho_factor(jax.lax.stop_gradient(self.stiffness(law)))

    def solve(self, law: ContactLaw, F_free: jax.Array, factor=None) -> jax.Array:
        """Free dofs (n_free,) of ``K_ff q = F_free``, implicitly differentiable in ``law``
        and ``F_free`` (``jax.lax.custom_linear_solve``, symmetric: the tangent and adjoint
        solves reuse the factor, and ``dK q`` is a matrix-free product). Pass ``factor``
        (:meth:`factor`) to share one factorisation between several right-hand sides."""

        def matvec(x):
            return self.matvec(law, x)

        if self.solver == "dense":
            c = self.factor(law) if factor is None else factor

            def inner(_mv, b):
                return jax.scipy.linalg.cho_solve(c, b)

            return jax.lax.custom_linear_solve(matvec, F_free, inner, symmetric=True)
        dinv = 1.0 / jax.lax.stop_gradient(self.diagonal(law))
        return differentiable_cg(
            matvec,
            F_free,
            tol=self.tol,
            maxiter=self.maxiter or 10 * self.n_free,
            preconditioner=dinv,
        )

    def free_loads(self, forces, moments) -> np.ndarray:
        """(n_free,) the load vector restricted to the free dofs (held dofs take reactions);
        numpy, for set-up."""
        q = np.concatenate([np.asarray(forces, float), np.asarray(moments, float)], axis=1)
        return q.reshape(-1)[self.free]

    def solve_motions(self, law: ContactLaw, forces, moments) -> tuple[jax.Array, jax.Array]:
        """u (N, d), omega (N, r) under forces (N, d) and moments (N, r)."""
        q = jnp.concatenate([jnp.asarray(forces), jnp.asarray(moments)], axis=1).reshape(-1)
        x = self.solve(law, q[jnp.asarray(self.free)])
        return split_dofs(self.to_full(x), self.d)

    def check(self, law: ContactLaw) -> None:
        """Raise :class:`SingularSystemError` if the reduced stiffness is not positive
        definite for ``law`` (rattlers, unsupported clusters, mechanisms)."""
        Kf = np.asarray(self._stiffness_jit(law))
        diag = np.diag(Kf)
        bad = np.flatnonzero(diag <= 1e-14 * max(float(diag.max(initial=0.0)), 1e-300))
        if len(bad):
            parts = np.unique(self.free[bad] // self.k)
            raise SingularSystemError(
                f"{len(parts)} particle(s) have a dof with no stiffness: {parts[:20].tolist()}",
                particles=parts,
                kind="rattler",
            )
        try:
            np.linalg.cholesky(Kf)
        except np.linalg.LinAlgError as exc:
            w, v = np.linalg.eigh(Kf)
            parts = np.unique(self.free[np.abs(v[:, 0]) > 0.1 * np.abs(v[:, 0]).max()] // self.k)
            raise SingularSystemError(
                f"the reduced stiffness is not positive definite (smallest eigenvalue "
                f"{w[0]:.3g}); a mechanism involves particles {parts[:20].tolist()}",
                particles=parts,
                kind="mechanism",
            ) from exc


def contact_adjacency(packing: Packing) -> np.ndarray:
    """(E, 2) pairs ``i < j`` of contacts that share a particle (vectorised, scipy.sparse)."""
    con = np.asarray(packing.contacts)
    M, N = len(con), packing.num_particles
    if M == 0:
        return np.zeros((0, 2), np.int64)
    rows = np.repeat(np.arange(M), 2)
    B = sps.csr_matrix((np.ones(2 * M), (rows, con.ravel())), shape=(M, N))
    A = sps.triu(B @ B.T, k=1).tocoo()
    return np.stack([A.row, A.col], axis=1).astype(np.int64)


def fingerprint(packing: Packing) -> str:
    """A content key of a packing's arrays (for caches)."""
    return _digest(
        packing.positions,
        packing.radii,
        packing.contacts,
        packing.contact_points,
        packing.volume,
        packing.origin,
    )


def cached_model(kind: type, packing: Packing, **kwargs):
    """A :class:`ConstitutiveModel` or :class:`DiscreteModel` of ``packing``, reused while the
    packing's arrays are the same (so its compiled functions are reused too)."""
    return _model(kind, ByKey(packing, fingerprint(packing)), tuple(sorted(kwargs.items())))


@functools.lru_cache(maxsize=32)
def _model(kind: type, packing: ByKey, kwargs: tuple):
    return kind(packing.value, **dict(kwargs))
