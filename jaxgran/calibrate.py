"""Calibration: spring constants from measurements, by gradient-based optimisation.

The forward models are jaxgran's own differentiable mechanics, one a route
(:mod:`jaxgran.measurements` holds the data classes and the file format):

* (a) :class:`~jaxgran.measurements.StrainCase` — measured strain measures under applied
  stress measures (Table 2-like data). The continuum method:
  ``{eps} = [C](law)^-1 {sigma}`` with ``[C] = (1/V) d2W/d{eps}2``, the Hessian of
  :func:`jaxgran.energy.strain_energy_of_strain` (eqn 68), evaluated as
  ``(1/V) sum_c B_c^T S_c B_c`` with ``B_c`` the autodiff Jacobian of
  :func:`jaxgran.kinematics.contact_deformation_from_strain` and ``S_c = blockdiag(K_c, G_c)``
  from :func:`jaxgran.law.stiffness_tensors` (:class:`ConstitutiveModel`; equal to the
  Hessian and to :func:`jaxgran.continuum.constitutive_matrix` to round-off, tested).
* (b) :class:`~jaxgran.measurements.DisplacementCase` — measured motions of all or some
  particles under known loads. The discrete method (eqns 7-10) with the particle nearest the
  packing's origin held fixed: ``K_ff(law) q_f = F_f``. The solve is a
  ``jax.lax.custom_linear_solve`` whose ``matvec`` is the matrix-free product
  ``sum_c D_c^T S_c D_c q_c`` (``D_c`` the autodiff Jacobian of
  :func:`jaxgran.kinematics.pair_deformation`), i.e. ``K q = dW/dq`` of the quadratic
  :func:`jaxgran.energy.strain_energy` (tested against its ``jax.hessian``), and whose inner
  ``solve`` is a dense Cholesky factorisation (``solver="dense"``, the default up to 4000 free
  dofs: robust for the small and medium packings of calibration, one factor shared by every
  load case, tangent and adjoint solve) or :func:`jaxgran.discrete.differentiable_cg`'s
  Jacobi-preconditioned CG (``solver="cg"``, its own ``custom_linear_solve``, matrix-free
  throughout, for large packings). Derivatives come from the implicit
  function theorem — ``dq = K^-1 (dF - dK q)``, one more solve with the same matrix, ``dK q``
  a matrix-free Hessian-vector product — never by unrolling the solver, and never forming a
  dense ``dK`` (so a Jacobian over one ``kn`` a contact stays cheap).
* (c) :class:`~jaxgran.measurements.StressStrainCase` — a specimen's macroscopic
  stress-strain pairs: ``{sigma} = [C] {eps}`` (``block="full"``) or the uniform-strain block
  ``sigma = A eps`` (``block="A"``; A holds no rotation spring, so G is not determined).

Parameters are the logarithms of the constants (so they stay positive): scalars, or one
value a contact (``per_contact=("kn",)``) with a log-normal ``prior`` and/or a
``smoothness`` penalty over neighbouring contacts (contacts sharing a particle). The
objective is ``1/2 sum e_i^2`` over weighted residuals ``e_i = (y_i - m_i) / s_i`` (``s_i``
the given standard deviation, else the RMS of the case's data over ``sqrt(weight_i)``), plus
the prior and smoothness terms. An optax optimiser (Adam by default) runs ``steps`` steps and
a Levenberg-Marquardt refinement converges to round-off (the tests demand 1e-6 relative on
noise-free data; LM reaches ~1e-12). Where the residuals stay large (model error, e.g. the
continuum method fitted to discrete data) Gauss-Newton converges only linearly; if LM has not
converged in ``max_iter`` iterations, Newton's method on the exact Hessian of the objective
finishes the job.

Uncertainty and identifiability (at the optimum, in :class:`CalibrationResult`)
----------------------------------------------------------------------------------
With ``J = de/dlog(p)`` the Jacobian of the weighted data residuals:

* covariance ``Cov[log p] = (J^T J / s2 + P)^-1`` (Gauss-Newton; ``P`` the prior's and
  smoothness's curvature), ``s2 = 1`` when every datum has a std, else the residual variance
  ``RSS / dof`` with ``dof = n - tr((J^T J + P)^+ J^T J) - (rigid modes projected out)``
  (the trace is the number of parameters without prior or smoothness); ``Cov[p] =
  diag(p) Cov[log p] diag(p)``; standard errors, relative standard errors and correlations;
* ``fisher_condition_number``: the condition number of ``J^T J / s2 + P`` in log parameters
  (unit free);
* ``error_amplification[k]``: the largest relative error of ``p_k`` that a data error of
  RMS size 1 relative to each case's data RMS can cause, to first order:
  ``sqrt(n) sqrt(diag((Jr^T Jr)^-1))`` with ``Jr`` the Jacobian of the predictions over each
  case's data RMS (n data). It needs no noise and no stds: it is 1 for a constant that scales
  the whole response alone, and about ``1 / (its share of the energy)`` for a constant that
  acts on a small part of it (G under loading case I of the paper, where the rotation
  springs store under 1% of the energy). Independent random noise of relative size ``eta``
  gives a relative standard error of about ``eta * amplification / sqrt(n)``;
* ``energy_fraction``: for each case, the share of the strain energy stored in the springs of
  each constant (``p_k dW/dp_k / W``; they sum to 1 for the calibrated plus fixed constants).

A constant is flagged **poorly determined** (``poorly_determined``, with ``reasons``) when

1. its relative standard error exceeds ``rse_threshold`` (default 0.1), or
2. its error amplification exceeds ``amplification_threshold`` (default 10: a 1% error in
   the data, in the worst pattern, e.g. model error, could give a 10% error), or
3. the Fisher matrix is ill-conditioned (condition number above ``cond_threshold``,
   default 1e3) and the eigenvector of its smallest eigenvalue loads on the constant
   (squared component above 0.5), or the Fisher matrix is singular in a direction that
   involves it (the data carry no information on it: infinite standard error).

Everything is deterministic: no random numbers unless ``restarts > 0`` (seeded).
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
import sys
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np
import optax
import scipy.sparse as sps

from .caching import ByKey, Unkeyed
from .caching import digest as _digest
from .conventions import dofs_per_particle, float64, rotation_dim, strain_labels, strain_size
from .energy import strain_energy_of_strain
from .errors import ConvergenceError, LoadError, OptionError, SingularSystemError
from .kinematics import contact_deformation_from_strain, pair_deformation, split_dofs
from .law import LinearContactLaw, stiffness_tensors
from .measurements import (
    DisplacementCase,
    Measurements,
    StrainCase,
    StressStrainCase,
    read_measurements,
)
from .packing import Packing
from .runtime import warn_if_unconfigured

__all__ = [
    "AMPLIFICATION_THRESHOLD",
    "COND_THRESHOLD",
    "CalibrationResult",
    "ConstitutiveModel",
    "DiscreteModel",
    "RSE_THRESHOLD",
    "cached_model",
    "calibrate",
    "constitutive_from_operator",
    "constitutive_matrix_jax",
    "contact_adjacency",
    "motion_operator",
    "perturb",
    "reference_particle",
    "spring_matrices",
    "strain_operator",
    "synthetic_cases",
]

RSE_THRESHOLD = 0.1
"""A constant whose relative standard error exceeds this is flagged poorly determined."""
AMPLIFICATION_THRESHOLD = 10.0
"""A constant whose error amplification exceeds this is flagged poorly determined."""
COND_THRESHOLD = 1e3
"""Above this Fisher condition number (log parameters; information along the best- over the
worst-determined direction, about the squared ratio of their sensitivities), the constants
on which the smallest eigenvector loads are flagged."""
_LOADING = 0.5  # squared eigenvector component that counts as "loads on"

_2D_NAMES = ("kn", "ks", "G")
_3D_NAMES = ("kn", "ks", "kt", "G", "Gn", "Gs", "Gt")


# --------------------------------------------------------------------------- forward models


def constitutive_matrix_jax(packing: Packing, law: LinearContactLaw) -> jax.Array:
    """[C] (n, n) = (1/V) Hessian of :func:`~jaxgran.energy.strain_energy_of_strain` at 0.

    Pure JAX (jit/vmap/grad over ``law`` and ``packing``); W is quadratic, so the Hessian at
    zero strain is exact. n = 12 (2D) or 36 (3D). The reference route;
    :func:`constitutive_from_operator` is the same matrix, cheaper to trace and evaluate."""
    n = strain_size(packing.dim)
    zero = jnp.zeros(n, dtype=packing.positions.dtype)
    H = jax.hessian(lambda e: strain_energy_of_strain(packing, law, e))(zero)
    return 0.5 * (H + H.T) / packing.volume


def strain_operator(packing: Packing) -> jax.Array:
    """(M, d + r, n): ``[delta^c; theta^c] = B^c {eps}``, the Jacobian of
    :func:`~jaxgran.kinematics.contact_deformation_from_strain` (eqns 21, 28; it is linear)."""
    n = strain_size(packing.dim)

    def f(e):
        delta, theta = contact_deformation_from_strain(packing, e)
        return jnp.concatenate([delta, theta], axis=1)

    return jax.jacfwd(f)(jnp.zeros(n, dtype=packing.positions.dtype))


def motion_operator(packing: Packing) -> jax.Array:
    """(M, d + r, 2k): ``[delta^c; theta^c] = D^c [u_a, omega_a, u_b, omega_b]``, the
    Jacobian of :func:`~jaxgran.kinematics.pair_deformation` (eqns 1-2) for every contact."""
    d = packing.dim
    k = dofs_per_particle(d)

    def f(q, r_ac, r_bc):
        delta, theta = pair_deformation(q[:d], q[d:k], q[k : k + d], q[k + d :], r_ac, r_bc)
        return jnp.concatenate([delta, theta])

    q0 = jnp.zeros(2 * k, dtype=packing.positions.dtype)
    return jax.vmap(jax.jacfwd(f), in_axes=(None, 0, 0))(q0, packing.r_ac, packing.r_bc)


def spring_matrices(law: LinearContactLaw, normals: jax.Array) -> jax.Array:
    """(M, d + r, d + r): ``blockdiag(K^c, G^c)`` of every contact (eqns 4, 6), so that the
    contact energy is ``1/2 [delta; theta] . S^c . [delta; theta]``."""
    K, G = stiffness_tensors(law, normals)
    m, d, r = K.shape[0], K.shape[1], G.shape[1]
    top = jnp.concatenate([K, jnp.zeros((m, d, r), K.dtype)], axis=2)
    bot = jnp.concatenate([jnp.zeros((m, r, d), K.dtype), G], axis=2)
    return jnp.concatenate([top, bot], axis=1)


def constitutive_from_operator(B: jax.Array, S: jax.Array, volume) -> jax.Array:
    """[C] = (1/V) sum_c B^c^T S^c B^c from :func:`strain_operator` B (M, d+r, n) and
    :func:`spring_matrices` S (M, d+r, d+r): the Hessian of the quadratic W(eps), exactly."""
    return jnp.einsum("cai,cab,cbj->ij", B, S, B) / volume


class ConstitutiveModel:
    """``law -> [C]`` for one packing, with the strain operator computed once.

    ``model(law)`` is pure JAX (jit/vmap/grad over the law's constants, scalars or (M,)).

    [C] is linear in the entries of the spring matrices ``S^c``:
    ``[C] = (1/V) sum_c sum_ab S^c_ab B^c_a (x) B^c_b``. When the outer products ``B^c_a (x)
    B^c_b`` (only the (a, b) where ``S`` can be nonzero: the K and G blocks) fit in
    ``basis_entries`` numbers they are computed once, and each law costs one matrix-vector
    product — under ``vmap`` over many laws one matrix-matrix product. Otherwise (large or
    3D packings) each law is the contraction ``sum_c B^T S B``. Both are exact.
    """

    @float64
    def __init__(self, packing: Packing, *, basis_entries: float = 2.5e7):
        self.packing = packing
        self.B = jax.jit(strain_operator)(packing)
        self.normals = packing.normals
        self.volume = packing.volume
        M, k, n = self.B.shape
        d = packing.dim
        pairs = [(a, b) for a in range(k) for b in range(k) if (a < d) == (b < d)]
        self.pair_a = np.asarray([a for a, _ in pairs])
        self.pair_b = np.asarray([b for _, b in pairs])
        self.Q = None
        if M * len(pairs) * n * n <= basis_entries:
            a, b = self.pair_a, self.pair_b
            Q = jax.jit(lambda B: jnp.einsum("cpi,cpj->cpij", B[:, a, :], B[:, b, :]))(self.B)
            self.Q = Q.reshape(M * len(pairs), n * n)

    def __call__(self, law: LinearContactLaw) -> jax.Array:
        S = spring_matrices(law, self.normals)
        if self.Q is None:
            return constitutive_from_operator(self.B, S, self.volume)
        n = self.B.shape[2]
        s = S[:, self.pair_a, self.pair_b].reshape(-1)
        return (s @ self.Q).reshape(n, n) / self.volume


def reference_particle(packing: Packing) -> int:
    """The particle nearest the packing's origin among those with contacts (the one
    ``fixed="centroid"`` holds, as in :func:`jaxgran.solve_discrete`)."""
    X = np.asarray(packing.X)
    r2 = np.einsum("ij,ij->i", X, X)
    r2 = np.where(packing.contacts_per_particle() > 0, r2, np.inf)
    return int(np.argmin(r2))


class DiscreteModel:
    """The discrete method for one packing, as pure JAX functions of the contact law.

    The dofs of the ``fixed`` particles (default: the one nearest the origin) are held at
    zero; the other ``n_free`` dofs are unknown. Shapes: N particles, k = d + r dofs a
    particle, ``q`` (N k,) the flat dof vector of :mod:`jaxgran.conventions`.

    Args:
        packing: the packing.
        fixed: ``"centroid"`` or particle index / indices whose dofs are all held.
        solver: ``"dense"`` (Cholesky of the assembled reduced stiffness), ``"cg"``
            (:func:`jaxgran.discrete.differentiable_cg`: Jacobi-preconditioned conjugate gradients
            on the matrix-free product) or ``"auto"`` (dense up to 4000 free dofs).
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
        N = packing.num_particles
        self.N = N
        if isinstance(fixed, str):
            if fixed != "centroid":
                raise OptionError(f"fixed must be 'centroid' or particle indices, got {fixed!r}")
            fixed_p = np.array([reference_particle(packing)])
        else:
            fixed_p = np.atleast_1d(np.asarray(fixed, dtype=np.int64))
            if fixed_p.size == 0 or fixed_p.min() < 0 or fixed_p.max() >= N:
                raise OptionError(f"fixed particles must be in 0..{N - 1}, got {fixed_p.tolist()}")
        self.fixed_particles = fixed_p
        held = np.zeros(N * self.k, bool)
        for j in range(self.k):
            held[fixed_p * self.k + j] = True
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
        self.D = jax.jit(motion_operator)(packing)
        self.normals = packing.normals
        if solver == "auto":
            solver = "dense" if self.n_free <= 4000 else "cg"
        if solver not in ("dense", "cg"):
            raise OptionError(f"solver must be 'auto', 'dense' or 'cg', got {solver!r}")
        self.solver = solver
        if solver == "dense":  # batched dense solves: jaxlib's CPU hang (jaxgran.runtime)
            warn_if_unconfigured("jaxgran.calibrate.DiscreteModel(solver='dense')")
        self.tol = tol
        self.maxiter = maxiter
        self._jit: dict = {}

    # -- pieces
    def contact_blocks(self, law: LinearContactLaw) -> jax.Array:
        """(M, 2k, 2k) per-contact stiffness blocks ``D^T S D`` (the Hessian of
        :func:`~jaxgran.energy.pair_energy`; dof order ``[u_a, omega_a, u_b, omega_b]``)."""
        S = spring_matrices(law, self.normals)
        return jnp.einsum("cai,cab,cbj->cij", self.D, S, self.D)

    def stiffness(self, law: LinearContactLaw) -> jax.Array:
        """(n_free, n_free) dense reduced stiffness (held dofs removed)."""
        B = self.contact_blocks(law)
        idx = jnp.asarray(self.contact_free_dofs)
        Kf = jnp.zeros((self.n_free, self.n_free), dtype=B.dtype)
        return Kf.at[idx[:, :, None], idx[:, None, :]].add(B, mode="drop")

    def diagonal(self, law: LinearContactLaw) -> jax.Array:
        """(n_free,) diagonal of the reduced stiffness (the CG preconditioner)."""
        B = self.contact_blocks(law)
        diag = jnp.diagonal(B, axis1=1, axis2=2)
        out = jnp.zeros(self.n_free, dtype=B.dtype)
        return out.at[jnp.asarray(self.contact_free_dofs)].add(diag, mode="drop")

    def to_full(self, x_free: jax.Array) -> jax.Array:
        """(..., N k) flat dofs from free dofs (held dofs zero)."""
        shape = x_free.shape[:-1] + (self.N * self.k,)
        return jnp.zeros(shape, dtype=x_free.dtype).at[..., jnp.asarray(self.free)].set(x_free)

    def matvec(self, law: LinearContactLaw, x_free: jax.Array) -> jax.Array:
        """``K_ff x`` matrix-free, contact by contact (vectorised): ``sum_c D^T S D x_c``."""
        idx = jnp.asarray(self.contact_free_dofs)
        xe = jnp.concatenate([x_free, jnp.zeros(1, x_free.dtype)])  # held dofs read 0
        xc = xe[idx]  # (M, 2k)
        S = spring_matrices(law, self.normals)
        f = jnp.einsum("cab,cb->ca", S, jnp.einsum("cai,ci->ca", self.D, xc))
        g = jnp.einsum("cai,ca->ci", self.D, f)
        return jnp.zeros(self.n_free + 1, x_free.dtype).at[idx].add(g)[: self.n_free]

    def factor(self, law: LinearContactLaw):
        """The Cholesky factor of the reduced stiffness (``solver="dense"``; else ``None``),
        outside differentiation (derivatives come from the implicit function theorem)."""
        if self.solver != "dense":
            return None
        return jax.scipy.linalg.cho_factor(jax.lax.stop_gradient(self.stiffness(law)))

    def solve(self, law: LinearContactLaw, F_free: jax.Array, factor=None) -> jax.Array:
        """Free dofs (n_free,) of ``K_ff q = F_free``, implicitly differentiable in ``law``
        and ``F_free`` (``jax.lax.custom_linear_solve``, symmetric: the tangent and adjoint
        solves reuse the factor, and ``dK q`` is a matrix-free product). Pass ``factor``
        (:meth:`factor`) to share one factorisation between several right-hand sides."""
        matvec = lambda x: self.matvec(law, x)
        if self.solver == "dense":
            c = self.factor(law) if factor is None else factor

            def inner(_mv, b):
                return jax.scipy.linalg.cho_solve(c, b)

            return jax.lax.custom_linear_solve(matvec, F_free, inner, symmetric=True)
        # CG: jaxgran.discrete.differentiable_cg (Jacobi-preconditioned CG inside its own
        # custom_linear_solve: the same implicit differentiation, matrix-free throughout)
        from .discrete import differentiable_cg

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

    def solve_motions(self, law: LinearContactLaw, forces, moments) -> tuple[jax.Array, jax.Array]:
        """u (N, d), omega (N, r) under forces (N, d) and moments (N, r)."""
        q = jnp.concatenate([jnp.asarray(forces), jnp.asarray(moments)], axis=1).reshape(-1)
        x = self.solve(law, q[jnp.asarray(self.free)])
        return split_dofs(self.to_full(x), self.d)

    def check(self, law: LinearContactLaw) -> None:
        """Raise :class:`SingularSystemError` if the reduced stiffness is not positive
        definite for ``law`` (rattlers, unsupported clusters, mechanisms)."""
        if "stiffness" not in self._jit:
            self._jit["stiffness"] = jax.jit(self.stiffness)
        Kf = np.asarray(self._jit["stiffness"](law))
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


# --------------------------------------------------------------------------- parameters


@dataclasses.dataclass(frozen=True)
class _Spec:
    names: tuple[str, ...]
    sizes: tuple[int, ...]
    fixed: dict
    d: int

    @property
    def offsets(self) -> list[int]:
        return [0, *np.cumsum(self.sizes).tolist()]

    @property
    def size(self) -> int:
        return int(sum(self.sizes))

    def flat_names(self) -> list[str]:
        out = []
        for n, s in zip(self.names, self.sizes, strict=True):
            out += [n] if s == 1 else [f"{n}[{i}]" for i in range(s)]
        return out

    def slices(self) -> dict[str, slice]:
        o = self.offsets
        return {n: slice(o[i], o[i + 1]) for i, n in enumerate(self.names)}

    def values(self, theta) -> dict:
        out = {}
        for (n, sl), s in zip(self.slices().items(), self.sizes, strict=True):
            v = jnp.exp(theta[sl])
            out[n] = v[0] if s == 1 else v
        return out

    def law(self, theta, fixed: Mapping | None = None) -> LinearContactLaw:
        """The law at log-parameters ``theta``; ``fixed`` (default: the spec's) holds the
        values of the constants not calibrated (an argument, so that they are data)."""
        vals = dict(self.fixed if fixed is None else fixed)
        vals.update(self.values(theta))
        return _law_from(vals, self.d)


def _law_from(vals: Mapping, d: int) -> LinearContactLaw:
    """A law from named constants; in 3D ``ks`` also sets ``kt`` and ``G`` sets ``Gn, Gs, Gt``
    unless they are named themselves."""
    if d == 2:
        return LinearContactLaw(vals["kn"], vals["ks"], vals["G"])
    G = vals.get("G")
    return LinearContactLaw(
        vals["kn"],
        vals["ks"],
        G if G is not None else 0.0,
        kt=vals.get("kt", vals["ks"]),
        Gn=vals.get("Gn", G),
        Gs=vals.get("Gs", G),
        Gt=vals.get("Gt", G),
    )


def _make_spec(params, per_contact, fixed, d: int, M: int) -> _Spec:
    allowed = _2D_NAMES if d == 2 else _3D_NAMES
    params = tuple(params)
    for n in params:
        if n not in allowed:
            raise OptionError(f"unknown constant {n!r}; in {d}D calibrate any of {allowed}")
    if len(set(params)) != len(params):
        raise OptionError(f"a constant is listed twice in params={params}")
    per_contact = tuple(per_contact or ())
    for n in per_contact:
        if n not in params:
            raise OptionError(f"per_contact names {n!r}, which is not calibrated (params={params})")
    fixed_d: dict = {}
    if isinstance(fixed, LinearContactLaw):
        src = {"kn": fixed.kn, "ks": fixed.ks, "G": fixed.Gt}
        if d == 3:  # a calibrated ks (G) ties kt (Gn, Gs, Gt) unless those are named
            if "ks" not in params:
                src["kt"] = fixed.kt
            if "G" not in params:
                src.update(Gn=fixed.Gn, Gs=fixed.Gs, Gt=fixed.Gt)
        fixed_d = {k: v for k, v in src.items() if k not in params}
    elif fixed:
        fixed_d = {k: v for k, v in dict(fixed).items() if k not in params}
        for k in fixed_d:
            if k not in allowed:
                raise OptionError(f"unknown fixed constant {k!r}; allowed {allowed}")
    need = ("kn", "ks", "G")
    missing = [n for n in need if n not in params and n not in fixed_d]
    if d == 3 and "G" in missing and all(g in params or g in fixed_d for g in ("Gn", "Gs", "Gt")):
        missing.remove("G")
    if missing:
        raise OptionError(f"constant(s) {missing} are neither calibrated nor given in fixed=")
    sizes = tuple(M if n in per_contact else 1 for n in params)
    fixed_j = {k: jnp.asarray(v, dtype=jnp.float64) for k, v in fixed_d.items()}
    return _Spec(names=params, sizes=sizes, fixed=fixed_j, d=d)


# --------------------------------------------------------------------------- problem


@dataclasses.dataclass
class _Segment:
    name: str
    route: str
    start: int
    stop: int
    scale: float  # RMS of the case's data
    absolute: bool  # every datum has a std
    Q: np.ndarray | None = None  # orthonormal rigid modes (weighted), free frame


class _Problem:
    """All cases stacked into one residual vector (numpy set-up, pure-JAX evaluation)."""

    def __init__(self, packing: Packing, cases: Sequence, *, fixed, solver):
        self.packing = packing
        d = packing.dim
        self.d, self.n = d, strain_size(d)
        self.cases = list(cases)
        y, s, expo, segs = [], [], [], []
        pos = 0
        self.a_stress, self.a_idx = [], []
        self.c_strain, self.c_idx, self.c_full = [], [], []
        self.b_loads, self.b_idx = [], []
        self.model = None
        self.cmodel = cached_model(ConstitutiveModel, packing)
        for i, c in enumerate(self.cases):
            name = c.name or f"case {i}"
            if c.dim != d:
                raise LoadError(f"case {name!r} is {c.dim}D but the packing is {d}D")
            if isinstance(c, StrainCase):
                obs = np.flatnonzero(np.isfinite(c.strain))
                vals, std, weight = c.strain[obs], _sel(c.std, obs), _sel(c.weight, obs)
                self.a_stress.append(np.asarray(c.stress, float))
                self.a_idx.append(len(self.a_idx) * self.n + obs)
                e = -1.0
            elif isinstance(c, StressStrainCase):
                obs = np.flatnonzero(np.isfinite(c.stress))
                vals, std, weight = c.stress[obs], _sel(c.std, obs), _sel(c.weight, obs)
                full = c.block == "full"
                eps = np.zeros(self.n)
                eps[: len(c.strain)] = c.strain
                if not full:
                    eps[d * d :] = 0.0
                self.c_strain.append(eps)
                self.c_full.append(full)
                self.c_idx.append(len(self.c_idx) * self.n + obs)
                e = 1.0
            elif isinstance(c, DisplacementCase):
                if c.forces.shape[0] != packing.num_particles:
                    raise LoadError(
                        f"case {name!r}: loads for {c.forces.shape[0]} particles, the packing "
                        f"has {packing.num_particles}"
                    )
                if self.model is None:
                    fx = (
                        fixed
                        if isinstance(fixed, str | int)
                        else tuple(np.atleast_1d(fixed).tolist())
                    )
                    self.model = cached_model(DiscreteModel, packing, fixed=fx, solver=solver)
                vals, std, weight, idx, Rm = self._displacement_obs(c)
                self.b_loads.append(self.model.free_loads(c.forces, c.moments))
                self.b_idx.append(len(self.b_idx) * packing.num_particles * self.model.k + idx)
                obs = idx
                e = -1.0
            else:
                raise LoadError(f"case {i}: not a measurement case: {type(c).__name__}")
            if len(vals) == 0:
                raise LoadError(f"case {name!r}: nothing measured")
            scale = float(np.sqrt(np.mean(vals**2)))
            if not scale > 0:
                raise LoadError(f"case {name!r}: every measured value is zero")
            absolute = std is not None and bool(np.all(np.isfinite(std)))
            if absolute:
                sig = np.asarray(std, float)
            else:
                wt = np.ones(len(vals)) if weight is None else np.nan_to_num(weight, nan=1.0)
                sig = scale / np.sqrt(wt)
            seg = _Segment(name, c.route, pos, pos + len(vals), scale, absolute)
            if isinstance(c, DisplacementCase) and c.frame == "free":
                L = Rm / sig[:, None]
                U, sv, _ = np.linalg.svd(L, full_matrices=False)
                seg.Q = U[:, sv > 1e-10 * sv.max()]
            segs.append(seg)
            y.append(vals)
            s.append(sig)
            expo.append(np.full(len(vals), e))
            pos += len(vals)
        self.y = np.concatenate(y)
        self.sigma = np.concatenate(s)
        self.exponent = np.concatenate(expo)
        self.segments = segs
        self.rigid_removed = sum(0 if g.Q is None else g.Q.shape[1] for g in segs)
        self.absolute = all(g.absolute for g in segs)
        self.scale_vec = np.concatenate([np.full(g.stop - g.start, g.scale) for g in segs])
        self.order = (
            [i for i, c in enumerate(self.cases) if isinstance(c, StrainCase)]
            + [i for i, c in enumerate(self.cases) if isinstance(c, StressStrainCase)]
            + [i for i, c in enumerate(self.cases) if isinstance(c, DisplacementCase)]
        )
        # predictions are computed route by route; permute them into case order
        route_pos = np.concatenate([np.arange(segs[i].start, segs[i].stop) for i in self.order])
        self.perm = np.empty_like(route_pos)
        self.perm[route_pos] = np.arange(len(route_pos))

    def _displacement_obs(self, c: DisplacementCase):
        d, r, k = self.d, self.model.r, self.model.k
        P = len(c.particles)
        X = np.asarray(self.packing.X)[np.asarray(c.particles)]
        vals, std, weight, idx, modes = [], [], [], [], []
        # rigid modes: translations, then rotations (2D: about z)
        nm = d + r
        Ru = np.zeros((P, d, nm))
        Rw = np.zeros((P, r, nm))
        for j in range(d):
            Ru[:, j, j] = 1.0
        if d == 2:
            Ru[:, 0, 2], Ru[:, 1, 2], Rw[:, 0, 2] = -X[:, 1], X[:, 0], 1.0
        else:
            for a in range(3):
                ea = np.zeros(3)
                ea[a] = 1.0
                Ru[:, :, d + a] = np.cross(ea[None, :], X)
                Rw[:, a, d + a] = 1.0
        for key, kk, off, R, sd, wt in (
            ("u", d, 0, Ru, c.std_u, c.weight_u),
            ("omega", r, d, Rw, c.std_omega, c.weight_omega),
        ):
            v = getattr(c, key)
            if v is None:
                continue
            v = np.asarray(v, float)
            m = np.isfinite(v)
            sd_a = None if sd is None else np.broadcast_to(np.asarray(sd, float), v.shape)
            wt_a = None if wt is None else np.broadcast_to(np.asarray(wt, float), v.shape)
            dof = np.asarray(c.particles)[:, None] * k + off + np.arange(kk)[None, :]
            vals.append(v[m])
            std.append(np.full(m.sum(), np.nan) if sd_a is None else sd_a[m])
            weight.append(np.ones(m.sum()) if wt_a is None else wt_a[m])
            idx.append(dof[m])
            modes.append(R[m])
        std_c = np.concatenate(std)
        return (
            np.concatenate(vals),
            None if np.isnan(std_c).all() else std_c,
            np.concatenate(weight),
            np.concatenate(idx),
            np.concatenate(modes),
        )

    # -- pure JAX
    # -- structure (static) and data (arguments of the compiled functions)
    def data(self) -> dict:
        """The arrays that change between calibrations of the same structure."""
        return {
            "y": jnp.asarray(self.y),
            "sigma": jnp.asarray(self.sigma),
            "S": jnp.asarray(np.stack(self.a_stress)) if self.a_stress else None,
            "E": jnp.asarray(np.stack(self.c_strain)) if self.c_strain else None,
            "F": jnp.asarray(np.stack(self.b_loads)) if self.b_loads else None,
            "Q": tuple(jnp.asarray(g.Q) for g in self.segments if g.Q is not None),
        }

    def key(self) -> tuple:
        """Everything the compiled evaluation depends on besides :meth:`data`."""
        segs = tuple((g.start, g.stop, None if g.Q is None else g.Q.shape) for g in self.segments)
        model = (
            None
            if self.model is None
            else (
                self.model.solver,
                self.model.tol,
                self.model.maxiter,
                tuple(self.model.fixed_particles),
            )
        )
        return (
            _fingerprint(self.packing),
            _digest(*self.a_idx, *self.c_idx, *self.b_idx, self.perm, np.asarray(self.order)),
            tuple(self.c_full),
            segs,
            model,
        )

    def predict(self, law_fn: Callable, theta: jax.Array, slices: Mapping[str, slice], data: dict):
        """Predictions (n,) in case order and the energy table (cases, constants): the share
        of each case's strain energy stored in each calibrated constant's springs
        (``p_k dW/dp_k / W`` at the predicted state; W is linear in every constant)."""
        law = law_fn(theta)
        parts, states = [], []  # states: (M, d + r) contact deformations, route order
        if self.a_stress or self.c_strain:
            C = self.cmodel(law)
        if self.a_stress:
            eps = jnp.linalg.solve(C, data["S"].T).T
            parts.append(eps.reshape(-1)[jnp.asarray(np.concatenate(self.a_idx))])
            states += [jnp.einsum("cai,ki->kca", self.cmodel.B, eps)]
        if self.c_strain:
            E = data["E"]
            dd = self.d * self.d
            CA = C.at[dd:, :].set(0.0).at[:, dd:].set(0.0)
            full = jnp.asarray(np.asarray(self.c_full))[:, None]
            sig = jnp.where(full, E @ C, E @ CA)
            parts.append(sig.reshape(-1)[jnp.asarray(np.concatenate(self.c_idx))])
            states += [jnp.einsum("cai,ki->kca", self.cmodel.B, E)]
        if self.b_loads:
            c = self.model.factor(law)  # one factorisation for every case and tangent
            x = jax.vmap(lambda f: self.model.solve(law, f, c))(data["F"])
            q = self.model.to_full(x)
            parts.append(q.reshape(-1)[jnp.asarray(np.concatenate(self.b_idx))])
            xe = jnp.concatenate([x, jnp.zeros((x.shape[0], 1), x.dtype)], axis=1)
            xc = xe[:, jnp.asarray(self.model.contact_free_dofs)]  # (K, M, 2k)
            states += [jnp.einsum("cai,kci->kca", self.model.D, xc)]
        pred = jnp.concatenate(parts)[jnp.asarray(self.perm)]
        Y = jnp.concatenate(states)  # (cases in route order, M, d + r)
        normals = self.packing.normals
        S_of = lambda th: spring_matrices(law_fn(th), normals)
        W = 0.5 * jnp.einsum("kca,cab,kcb->k", Y, S_of(theta), Y)
        cols = []
        for sl in slices.values():
            t = jnp.zeros_like(theta).at[sl].set(1.0)
            dS = jax.jvp(S_of, (theta,), (t,))[1]
            cols.append(0.5 * jnp.einsum("kca,cab,kcb->k", Y, dS, Y) / W)
        table = jnp.stack(cols, axis=1)[jnp.asarray(np.argsort(self.order))]
        return pred, table

    def weighted_np(self, pred: np.ndarray) -> np.ndarray:
        """numpy twin of :meth:`weighted`."""
        e = (self.y - pred) / self.sigma
        for g in self.segments:
            if g.Q is not None:
                e[g.start : g.stop] -= g.Q @ (g.Q.T @ e[g.start : g.stop])
        return e

    def weighted(self, pred: jax.Array, data: dict) -> jax.Array:
        """Weighted residuals ``(y - pred) / sigma``, rigid modes projected out (free frame)."""
        e = (data["y"] - pred) / data["sigma"]
        Qs = iter(data["Q"])
        for g in self.segments:
            if g.Q is not None:
                Q = next(Qs)
                seg = e[g.start : g.stop]
                e = e.at[g.start : g.stop].add(-Q @ (Q.T @ seg))
        return e


def _fingerprint(packing: Packing) -> str:
    return _digest(
        packing.positions,
        packing.radii,
        packing.contacts,
        packing.contact_points,
        packing.volume,
        packing.origin,
    )


def _sel(a, idx):
    return None if a is None else np.asarray(a, float)[idx]


# --------------------------------------------------------------------------- result


_RAN_AWAY = 1e3
"""A relative standard error above this (100000 %) marks an estimate as diverged."""


def _cell(x, width: int, spec: str) -> str:
    """``x`` in ``spec``, right-aligned in ``width``; a value too wide for it (huge, inf,
    nan) in a short scientific form instead, so that table columns never run together."""
    x = float(x)
    if not math.isfinite(x):
        text = "nan" if math.isnan(x) else ("inf" if x > 0 else "-inf")
    else:
        text = format(x, spec)
        if len(text) > width - 1:
            pct = spec.endswith("%")
            v = 100 * x if pct else x
            text = f"{v:.2e}" + ("%" if pct else "")
            if len(text) > width - 1:
                text = f"{v:.0e}" + ("%" if pct else "")
    return text.rjust(width)


@dataclasses.dataclass(frozen=True)
class CalibrationResult:
    """The estimates, their uncertainty, identifiability and the optimisation's history.

    Fields (p = number of scalar parameters: one a constant, M for a per-contact one):
        estimates: ``{name: value}`` (float, or (M,) array for a per-contact constant).
        law: the calibrated :class:`~jaxgran.LinearContactLaw` (fixed constants included).
        parameter_names: (p,) names of the flat parameters (``"kn"``, ``"kn[17]"``, ...).
        values: (p,) flat estimates. standard_errors, relative_standard_errors: (p,).
        covariance: (p, p) of the constants; log_covariance: (p, p) of their logarithms.
        correlation: (p, p).
        fisher: (p, p) information matrix in log parameters; fisher_condition_number.
        fisher_eigenvalues: (p,) ascending; smallest_eigenvector: (p,).
        error_amplification: (p,) (see the module docstring).
        poorly_determined: names flagged; reasons: ``{name: why}``.
        residual_variance: s2 (1 when every datum has a std); chi2: sum of squared weighted
            data residuals; dof: data count less the effective number of parameters
            (``tr((F_data + F_prior)^+ F_data)``, the rank of J without prior or smoothness)
            less the projected rigid modes.
        thresholds: the identifiability thresholds used.
        residuals: (n,) weighted data residuals at the optimum; predictions: (n,).
        energy_fraction: per case ``{constant: share of the strain energy}``.
        loss_history: (steps,) objective ``1/2 sum e^2`` (+ prior) per step; phases:
            ``[(phase name, first step)]``.
        converged: the refinement met its tolerance and no estimate diverged; iterations
            (LM plus Newton); message.
        diverged: names of the estimates that ran off (not finite, or more than
            :data:`DIVERGENCE_DECADES` decades from their start): not determined by the data
            (also in ``poorly_determined`` and ``reasons``).
        cases: the case names; routes: the routes used.
        seconds: wall time.
    """

    estimates: dict
    law: LinearContactLaw
    parameter_names: tuple[str, ...]
    values: np.ndarray
    standard_errors: np.ndarray
    relative_standard_errors: np.ndarray
    covariance: np.ndarray
    log_covariance: np.ndarray
    correlation: np.ndarray
    fisher: np.ndarray
    fisher_condition_number: float
    fisher_eigenvalues: np.ndarray
    smallest_eigenvector: np.ndarray
    error_amplification: np.ndarray
    poorly_determined: tuple[str, ...]
    reasons: dict
    residual_variance: float
    chi2: float
    dof: float
    residuals: np.ndarray
    predictions: np.ndarray
    energy_fraction: list
    loss_history: np.ndarray
    phases: list
    converged: bool
    iterations: int
    message: str
    cases: tuple[str, ...]
    routes: tuple[str, ...]
    seconds: float
    thresholds: dict = dataclasses.field(default_factory=dict)
    diverged: tuple[str, ...] = ()

    def standard_error(self, name: str):
        """Standard error of a constant (float, or (M,) for a per-contact one)."""
        return self._by_name(self.standard_errors, name)

    def relative_standard_error(self, name: str):
        return self._by_name(self.relative_standard_errors, name)

    def _by_name(self, arr, name):
        if name in self.parameter_names:
            return float(arr[self.parameter_names.index(name)])
        sel = [i for i, n in enumerate(self.parameter_names) if n.startswith(name + "[")]
        if not sel:
            raise KeyError(name)
        return np.asarray(arr)[sel]

    def interval(self, name: str, k: float = 2.0):
        """``(low, high)`` = estimate -/+ k standard errors."""
        v = self.estimates[name]
        se = self.standard_error(name)
        return v - k * se, v + k * se

    def summary(self) -> str:
        """A text table of estimates, standard errors and flags."""
        lines = [
            f"calibration: routes {', '.join(self.routes)}; cases {', '.join(self.cases)}",
            f"{'constant':>12s}{'estimate':>14s}{'std error':>12s}{'rel. SE':>10s}"
            f"{'err. amp.':>11s}  flag",
        ]
        show = range(len(self.parameter_names))
        if len(self.parameter_names) > 24:
            show = list(range(12)) + list(
                range(len(self.parameter_names) - 6, len(self.parameter_names))
            )
        ran_away = []
        for i in show:
            n = self.parameter_names[i]
            flags = ["poorly determined"] if n in self.poorly_determined else []
            rse = float(self.relative_standard_errors[i])
            if not (np.isfinite(self.values[i]) and np.isfinite(rse)) or abs(rse) > _RAN_AWAY:
                flags.append("diverged")
                ran_away.append(n)
            lines.append(
                f"{n:>12s}{_cell(self.values[i], 14, '.6g')}"
                f"{_cell(self.standard_errors[i], 12, '.3g')}"
                f"{_cell(rse, 10, '.2%')}"
                f"{_cell(self.error_amplification[i], 11, '.3g')}  {', '.join(flags)}"
            )
        lines.append(
            f"Fisher condition number {self.fisher_condition_number:.3g}; residual variance "
            f"{self.residual_variance:.3g} (dof {self.dof:.4g}); chi2 {self.chi2:.4g}"
        )
        for case, fr in zip(self.cases, self.energy_fraction, strict=True):
            share = ", ".join(
                f"{k} {v:.2%}" for k, v in fr.items() if abs(v) > 5e-5 or k != "fixed constants"
            )
            lines.append(f"energy share, {case}: {share}")
        items = list(self.reasons.items())
        for n, why in items[:10]:
            lines.append(f"  {n}: {why}")
        if len(items) > 10:
            lines.append(f"  ... and {len(items) - 10} more flagged")
        if ran_away:
            it = "it" if len(ran_away) == 1 else "them"
            lines.append(
                f"warning: {', '.join(ran_away)} diverged (relative standard error above "
                f"{_RAN_AWAY:.0%} or not finite): the data do not determine {it}; fix {it} "
                "(--fixed), give a prior (--prior) or add measurements"
            )
        lines.append(
            f"{self.message} ({self.iterations} refinement iterations, {self.seconds:.2f} s)"
        )
        return "\n".join(lines)

    def to_dict(self) -> dict:
        """JSON-ready dictionary."""

        def f(x):
            a = np.asarray(x, dtype=float)
            return a.tolist() if a.ndim else float(a)

        return {
            "estimates": {k: f(v) for k, v in self.estimates.items()},
            "parameter_names": list(self.parameter_names),
            "values": f(self.values),
            "standard_errors": f(self.standard_errors),
            "relative_standard_errors": f(self.relative_standard_errors),
            "error_amplification": f(self.error_amplification),
            "correlation": f(self.correlation),
            "covariance": f(self.covariance),
            "fisher_condition_number": float(self.fisher_condition_number),
            "fisher_eigenvalues": f(self.fisher_eigenvalues),
            "smallest_eigenvector": f(self.smallest_eigenvector),
            "poorly_determined": list(self.poorly_determined),
            "reasons": dict(self.reasons),
            "thresholds": dict(self.thresholds),
            "residual_variance": float(self.residual_variance),
            "chi2": float(self.chi2),
            "dof": float(self.dof),
            "energy_fraction": dict(zip(self.cases, self.energy_fraction, strict=True)),
            "loss_history": f(self.loss_history),
            "phases": [list(p) for p in self.phases],
            "converged": bool(self.converged),
            "diverged": list(self.diverged),
            "iterations": int(self.iterations),
            "message": self.message,
            "cases": list(self.cases),
            "routes": list(self.routes),
            "seconds": float(self.seconds),
        }


# --------------------------------------------------------------------------- optimisation


class _Printer:
    def __init__(self, progress, every: int, names: list[str], spec: _Spec):
        self.cb = progress if callable(progress) else None
        self.on = bool(progress) and not callable(progress)
        self.every = max(int(every), 1)
        self.spec = spec
        self.t0 = time.perf_counter()

    def __call__(self, phase: str, step: int, total: int, loss: float, theta, force=False):
        if self.cb is not None:
            if not force:  # a forced line repeats the last step for the stderr log only
                self.cb({"phase": phase, "step": step, "loss": loss, "theta": np.asarray(theta)})
            return
        if not self.on or not (force or step % self.every == 0):
            return
        vals = _natural(self.spec, np.asarray(theta))
        shown = ", ".join(
            f"{k}={v:.6g}" if np.ndim(v) == 0 else f"{k}=median {np.median(v):.6g}"
            for k, v in vals.items()
        )
        dt = time.perf_counter() - self.t0
        print(
            f"calibrate [{phase}] {step:>4d}/{total} {dt:7.2f} s  loss {loss:.6e}  {shown}",
            file=sys.stderr,
            flush=True,
        )


def _natural(spec: _Spec, theta: np.ndarray) -> dict:
    out = {}
    for (n, sl), s in zip(spec.slices().items(), spec.sizes, strict=True):
        v = np.exp(theta[sl])
        out[n] = float(v[0]) if s == 1 else v
    return out


class _Evaluator:
    """The compiled functions of one problem structure (data are arguments, so repeated
    calibrations of the same structure, e.g. noise trials, compile once).

    ``full(theta) -> (r, J, (pred, energy table))``; ``residual(theta) -> r``; with few
    parameters the residual comes from ``full`` (cached, so an accepted LM step reuses its
    Jacobian)."""

    def __init__(self, evaluate: Callable, n_params: int, n_res: int):
        jac = jax.jacfwd if n_params <= n_res else jax.jacrev
        self._evaluate = evaluate
        self._full = jax.jit(jac(evaluate, has_aux=True))
        self._res = jax.jit(lambda th, data: evaluate(th, data)[0])
        self._vg = jax.jit(
            jax.value_and_grad(lambda th, data: 0.5 * jnp.sum(evaluate(th, data)[0] ** 2))
        )
        self.small = n_params <= 256
        self.data = None
        self.lbfgs = None
        self._hess = None
        self._cache: tuple | None = None

    def set_data(self, data: dict) -> None:
        self.data = data
        self._cache = None

    def full(self, theta):
        theta = np.asarray(theta, dtype=np.float64)
        if self._cache is not None and np.array_equal(self._cache[0], theta):
            return self._cache[1:]
        J, (r, pred, table) = self._full(jnp.asarray(theta), self.data)
        out = (np.asarray(r), np.asarray(J), (np.asarray(pred), np.asarray(table)))
        self._cache = (theta.copy(), *out)
        return out

    def residual(self, theta):
        if self.small:
            return self.full(theta)[0]
        return np.asarray(self._res(jnp.asarray(theta), self.data))

    def hessian(self, theta) -> np.ndarray:
        """The exact Hessian of the objective (compiled on first use)."""
        if self._hess is None:
            obj = lambda th, data: 0.5 * jnp.sum(self._evaluate(th, data)[0] ** 2)
            self._hess = jax.jit(jax.hessian(obj))
        return np.asarray(self._hess(jnp.asarray(theta), self.data))

    def value_and_grad(self, theta):
        if self.small:
            r, J, _ = self.full(theta)
            return 0.5 * float(r @ r), J.T @ r
        v, g = self._vg(jnp.asarray(theta), self.data)
        return float(v), np.asarray(g)

    def loss(self, theta, data):
        """Traceable objective (for optax's L-BFGS line search)."""
        r = self._evaluate(theta, data)[0]
        return 0.5 * jnp.sum(r * r)


@functools.lru_cache(maxsize=16)
def _evaluator(key: tuple, make: Unkeyed) -> _Evaluator:
    """One :class:`_Evaluator` a problem structure ``key`` (``make.value()`` on a miss)."""
    return make.value()


def _jitted_update(opt):
    """``(theta, state, grad) -> (theta, state)``, compiled, of an optax optimizer."""

    @jax.jit
    def update(theta, state, grad):
        updates, state = opt.update(grad, state, theta)
        return optax.apply_updates(theta, updates), state

    return update


@functools.cache
def _adam():
    """The default optimizer and its update, compiled once a process for every calibration."""
    opt = optax.adam(0.05)
    return opt, _jitted_update(opt)


def _optax_phase(optimizer, ev: _Evaluator, theta, steps, printer, history, phase, patience=0):
    if steps <= 0:
        return np.asarray(theta)
    theta = jnp.asarray(theta)
    if optimizer == "lbfgs":
        if ev.lbfgs is None:  # compiled once per problem structure; data is an argument
            opt = optax.lbfgs()

            def jstep(theta, state, data):
                fn = lambda th: ev.loss(th, data)
                value, grad = optax.value_and_grad_from_state(fn)(theta, state=state)
                updates, state = opt.update(grad, state, theta, value=value, grad=grad, value_fn=fn)
                return optax.apply_updates(theta, updates), state, value

            ev.lbfgs = (opt, jax.jit(jstep))
        opt, jstep = ev.lbfgs

        def step(theta, state):
            return jstep(theta, state, ev.data)

    else:
        opt, update = _adam() if optimizer == "adam" else (optimizer, _jitted_update(optimizer))

        def step(theta, state):
            value, grad = ev.value_and_grad(theta)
            new, state = update(theta, state, jnp.asarray(grad))
            return new, state, value

    state = opt.init(theta)
    best, best_val, last_gain, ref_val = theta, np.inf, 0, np.inf
    for it in range(1, steps + 1):
        new, state, value = step(theta, state)
        value = float(value)
        history.append(value)
        if value < best_val and np.isfinite(value):
            if value < ref_val * (1.0 - 0.01):
                last_gain, ref_val = it, value
            best, best_val = theta, value
        printer(phase, it, steps, value, theta)
        if not np.all(np.isfinite(np.asarray(new))):
            break
        if patience and it - last_gain >= patience:
            printer(phase, it, steps, value, theta, force=True)
            break  # no progress for `patience` steps: leave the rest to the refinement
        theta = new
    return np.asarray(best)  # the best evaluated point (the last update is not evaluated)


def _newton(ev: _Evaluator, theta, *, xtol, printer, history, max_iter: int = 30):
    """Damped Newton iterations on the exact Hessian with a backtracking line search."""
    theta = np.asarray(theta, dtype=np.float64)
    cost, g = ev.value_and_grad(theta)
    it = 0
    for it in range(1, max_iter + 1):  # noqa: B007
        H = ev.hessian(theta)
        w, V = np.linalg.eigh(0.5 * (H + H.T))
        w = np.maximum(w, 1e-12 * max(float(np.abs(w).max()), 1e-300))  # stay a descent step
        step = -(V / w) @ (V.T @ g)
        t, accepted = 1.0, False
        while t > 1e-6:
            new = theta + t * step
            cn = 0.5 * float(np.sum(ev.residual(new) ** 2))
            if np.isfinite(cn) and cn <= cost:
                accepted = True
                break
            t *= 0.5
        if not accepted:
            return theta, True, it, "Newton: converged (no step decreases the objective)"
        theta = new
        cost, g = ev.value_and_grad(theta)
        history.append(cost)
        printer("newton", it, max_iter, cost, theta)
        if np.linalg.norm(t * step) <= xtol * (1.0 + np.linalg.norm(theta)):
            printer("newton", it, max_iter, cost, theta, force=True)
            return theta, True, it, "Newton: converged (step below xtol)"
    return theta, False, it, "Newton: iteration limit reached"


def _levenberg_marquardt(ev: _Evaluator, theta, *, max_iter, xtol, printer, history, ftol=1e-14):
    """Levenberg-Marquardt (Marquardt's diagonal scaling) on the residual vector."""
    theta = np.asarray(theta, dtype=np.float64)
    r, J, _ = ev.full(theta)
    cost = 0.5 * float(r @ r)
    lam = 1e-3
    stalled = 0
    converged, it, message = False, 0, "LM: iteration limit reached"
    for it in range(1, max_iter + 1):  # noqa: B007
        g = J.T @ r
        H = J.T @ J
        dg = np.diag(H).copy()
        dg = np.maximum(dg, 1e-12 * max(dg.max(initial=0.0), 1e-300))
        accepted = False
        while lam < 1e16:
            try:
                step = -np.linalg.solve(H + lam * np.diag(dg), g)
            except np.linalg.LinAlgError:
                lam *= 10
                continue
            new = theta + step
            rn = ev.residual(new)
            cn = 0.5 * float(rn @ rn)
            if np.isfinite(cn) and cn <= cost:
                accepted = True
                break
            lam *= 10
        if not accepted:
            converged, message = True, "LM: converged (no step decreases the objective)"
            break
        dcost = cost - cn
        theta, r, cost = new, rn, cn
        lam = max(lam / 10, 1e-15)
        history.append(cost)
        printer("lm", it, max_iter, cost, theta)
        # theta = log(constants): a step is a relative change of the constants (unit-free);
        # |theta| (which the units shift) only where it bounds what theta itself resolves
        if np.linalg.norm(step) <= xtol * (1.0 + np.linalg.norm(theta)):
            converged, message = True, "LM: converged (step below xtol)"
            break
        if cost == 0.0 or np.max(np.abs(g)) == 0.0:
            converged, message = True, "LM: converged (objective or gradient exactly zero)"
            break
        stalled = stalled + 1 if dcost <= ftol * cost else 0
        if stalled >= 3:
            converged, message = True, "LM: converged (objective change below ftol, 3 times)"
            break
        r, J, _ = ev.full(theta)
    printer("lm", it, max_iter, cost, theta, force=True)
    return theta, converged, it, message


# --------------------------------------------------------------------------- main entry


DIVERGENCE_DECADES = 10.0
"""An estimate that ends more than this many decades from its starting value has run off
(the data do not bound it): it is reported in ``CalibrationResult.diverged``, flagged as
poorly determined, and the result is not ``converged``."""


def _finite_number(x, what: str, *, positive: bool = False) -> float:
    """A finite number (``>= 0``, or ``> 0`` with ``positive``) or OptionError."""
    if isinstance(x, str | bytes | bool):
        raise OptionError(f"{what} must be a number, got {x!r:.60}")
    try:
        v = float(x)
    except (TypeError, ValueError):
        raise OptionError(f"{what} must be a number, got {x!r:.60}") from None
    if not np.isfinite(v) or v < 0 or (positive and v == 0):
        need = "positive" if positive else "non-negative"
        raise OptionError(f"{what} must be a finite {need} number, got {x!r:.60}")
    return v


def _finite_values(x, what: str, *, positive: bool) -> None:
    try:
        a = np.asarray(x)
        if a.dtype.kind not in "iuf":
            raise TypeError
        a = a.astype(np.float64)
    except (TypeError, ValueError):
        raise OptionError(f"{what} must be numbers, got {x!r:.60}") from None
    bad = ~np.isfinite(a) | (a <= 0 if positive else a < 0)
    if bad.any():
        need = "positive" if positive else "non-negative"
        raise OptionError(f"{what} must be finite and {need}; got {float(a[bad].ravel()[0])!r}")


def _count(x, what: str) -> int:
    if isinstance(x, bool) or not isinstance(x, int | np.integer) or x < 0:
        raise OptionError(f"{what} must be a non-negative integer, got {x!r:.60}")
    return int(x)


def _check_options(
    *, optimizer, init, fixed, prior, smoothness, steps, patience, max_iter, restarts, xtol
) -> None:
    """OptionError for every option calibrate does not accept, before any work."""
    if isinstance(optimizer, str):
        if optimizer not in ("adam", "lbfgs"):
            raise OptionError(
                f"optimizer must be 'adam', 'lbfgs' or an optax GradientTransformation, "
                f"got {optimizer!r}"
            )
    elif not (
        callable(getattr(optimizer, "init", None)) and callable(getattr(optimizer, "update", None))
    ):
        raise OptionError(
            f"optimizer must be 'adam', 'lbfgs' or an optax GradientTransformation, got "
            f"{type(optimizer).__name__}"
        )
    for k, v in dict(init or {}).items():
        _finite_values(v, f"init[{k!r}] (a starting value, on a log scale)", positive=True)
    if isinstance(fixed, Mapping):
        for k, v in fixed.items():
            _finite_values(v, f"fixed[{k!r}]", positive=False)
    for k, pv in dict(prior or {}).items():
        if not isinstance(pv, Sequence) or isinstance(pv, str) or len(pv) != 2:
            raise OptionError(f"prior[{k!r}] must be (median, log_std), got {pv!r:.60}")
        _finite_number(pv[0], f"prior[{k!r}] median", positive=True)
        _finite_number(pv[1], f"prior[{k!r}] log_std", positive=True)
    items = smoothness.items() if isinstance(smoothness, Mapping) else [("", smoothness)]
    for k, v in items:
        _finite_number(v, f"smoothness{f'[{k!r}]' if k else ''}")
    for v, what in ((steps, "steps"), (patience, "patience"), (max_iter, "max_iter")):
        _count(v, what)
    _count(restarts, "restarts")
    _finite_number(xtol, "xtol", positive=True)


def _diverged(spec: _Spec, theta0: np.ndarray, theta: np.ndarray) -> dict:
    """``{flat name: why}`` for estimates that are not finite or ran off from the start."""
    out = {}
    for name, t0, t in zip(spec.flat_names(), theta0, theta, strict=True):
        decades = abs(t - t0) / math.log(10.0)
        if not np.isfinite(t):
            out[name] = "the estimate is not finite: the calibration diverged"
        elif decades > DIVERGENCE_DECADES:
            out[name] = (
                f"diverged: ran to {math.exp(t):.3g}, {decades:.0f} decades from its start "
                f"{math.exp(t0):.3g}; these data do not determine it"
            )
    return out


def _as_cases(data) -> tuple[list, Packing | None]:
    if isinstance(data, Measurements):
        return list(data.cases), data.packing
    if isinstance(data, StrainCase | DisplacementCase | StressStrainCase):
        return [data], None
    cases = list(data)
    if not cases:
        raise LoadError("no measurement cases")
    return cases, None


@float64(transformable=False)
def calibrate(
    packing: Packing | None,
    data,
    *,
    params: Sequence[str] = ("kn", "ks", "G"),
    fixed: LinearContactLaw | Mapping | None = None,
    init: Mapping | None = None,
    route: str | Sequence[str] = "auto",
    per_contact: Sequence[str] | None = None,
    prior: Mapping[str, tuple[float, float]] | None = None,
    smoothness: float | Mapping[str, float] = 0.0,
    optimizer: str | optax.GradientTransformation = "adam",
    steps: int = 200,
    patience: int = 20,
    refine: bool = True,
    max_iter: int = 60,
    xtol: float = 1e-12,
    solver: Literal["auto", "dense", "cg"] = "auto",
    fixed_particles: str | int | Sequence[int] = "centroid",
    restarts: int = 0,
    seed: int = 0,
    progress: bool | Callable[[dict], None] = False,
    progress_every: int = 50,
    rse_threshold: float = RSE_THRESHOLD,
    amplification_threshold: float = AMPLIFICATION_THRESHOLD,
    cond_threshold: float = COND_THRESHOLD,
) -> CalibrationResult:
    """Infer spring constants from measurements (routes (a), (b), (c); see the module doc).

    Args:
        packing: the packing (``None`` if ``data`` is a :class:`Measurements` holding one).
        data: a case, a sequence of cases, or :class:`~jaxgran.measurements.Measurements`.
        params: the constants to calibrate (2D: ``kn, ks, G``; 3D also ``kt, Gn, Gs, Gt``;
            in 3D ``ks`` ties ``kt`` and ``G`` ties ``Gn, Gs, Gt`` unless named).
        fixed: values of the constants not calibrated (a law or ``{name: value}``).
        init: starting values ``{name: value}``; default: ``kn : ks : G = 1 : 0.5 : r^2``
            (r the mean radius) scaled by the best overall factor (closed form: every
            prediction is homogeneous in the constants).
        route: ``"auto"`` (every case by its own forward model) or one or more of
            ``"strain"``, ``"displacement"``, ``"stress_strain"`` to use only those cases.
        per_contact: constants calibrated with one value a contact (M values).
        prior: ``{name: (median, log_std)}`` log-normal priors (for a per-contact constant,
            on every contact's value).
        smoothness: weight ``lambda`` (or ``{name: lambda}``) of
            ``lambda / 2 sum_(c, c' share a particle) (log k_c - log k_c')^2``.
        optimizer: ``"adam"`` (lr 0.05 on log-constants), ``"lbfgs"`` or any optax
            ``GradientTransformation``; ``steps`` its iterations (0 to skip); it stops
            early when the objective has not fallen by 1% for ``patience`` steps (0: never):
            its job is to reach the basin, the refinement's to converge.
        refine: finish with Levenberg-Marquardt (``max_iter``, relative step ``xtol``), and,
            if LM has not converged (large residuals: Gauss-Newton converges linearly), with
            Newton's method on the exact Hessian (``jax.hessian`` of the objective).
        solver: route (b)'s linear solver (see :class:`DiscreteModel`).
        fixed_particles: the particles held fixed in route (b) (default: nearest the origin).
        restarts, seed: extra starts from seeded random perturbations (a factor up to 10)
            of the initial values; the best optimum is kept.
        progress: ``True`` prints a line every ``progress_every`` steps to stderr; a callable
            receives ``{"phase", "step", "loss", "theta"}`` every step.
        rse_threshold, amplification_threshold, cond_threshold: identifiability flags.

    Returns:
        :class:`CalibrationResult`.
    """
    t_start = time.perf_counter()
    _check_options(
        optimizer=optimizer,
        init=init,
        fixed=fixed,
        prior=prior,
        smoothness=smoothness,
        steps=steps,
        patience=patience,
        max_iter=max_iter,
        restarts=restarts,
        xtol=xtol,
    )
    cases, pk = _as_cases(data)
    packing = packing if packing is not None else pk
    if packing is None:
        raise LoadError("calibrate needs a packing (none given and the data names none)")
    if route != "auto":
        keep = {route} if isinstance(route, str) else set(route)
        unknown = keep - {"strain", "displacement", "stress_strain"}
        if unknown:
            raise OptionError(f"unknown route(s) {sorted(unknown)}")
        cases = [c for c in cases if c.route in keep]
        if not cases:
            raise LoadError(f"no case of route(s) {sorted(keep)} in the data")
    d = packing.dim
    M = packing.num_contacts
    spec = _make_spec(params, per_contact, fixed, d, M)
    problem = _Problem(packing, cases, fixed=fixed_particles, solver=solver)
    n_data = len(problem.y)

    # prior and smoothness residuals (log space)
    prior = dict(prior or {})
    smooth = (
        {n: float(smoothness) for n in spec.names}
        if not isinstance(smoothness, Mapping)
        else {n: float(smoothness.get(n, 0.0)) for n in spec.names}
    )
    for n in prior:
        if n not in spec.names:
            raise OptionError(f"prior on {n!r}, which is not calibrated")
    edges = (
        contact_adjacency(packing)
        if any(smooth[n] > 0 and s > 1 for n, s in zip(spec.names, spec.sizes, strict=True))
        else np.zeros((0, 2), np.int64)
    )
    slices = spec.slices()

    def extra(theta):
        parts = []
        for n, (med, lstd) in prior.items():
            if not lstd > 0:
                raise OptionError(f"prior on {n!r}: log_std must be positive")
            parts.append((theta[slices[n]] - math.log(med)) / lstd)
        for n, s in zip(spec.names, spec.sizes, strict=True):
            if s > 1 and smooth[n] > 0 and len(edges):
                t = theta[slices[n]]
                parts.append(math.sqrt(smooth[n]) * (t[edges[:, 0]] - t[edges[:, 1]]))
        return jnp.concatenate(parts) if parts else jnp.zeros(0)

    def evaluate(theta, data):
        law_fn = lambda th: spec.law(th, data["fixed"])
        pred, table = problem.predict(law_fn, theta, slices, data)
        r = jnp.concatenate([problem.weighted(pred, data), extra(theta)])
        return r, (r, pred, table)

    n_extra = sum(spec.sizes[spec.names.index(n)] for n in prior) + sum(
        len(edges) for n, s in zip(spec.names, spec.sizes, strict=True) if s > 1 and smooth[n] > 0
    )
    n_res = n_data + n_extra
    key = (
        problem.key(),
        spec.names,
        spec.sizes,
        tuple((k, np.shape(v)) for k, v in sorted(spec.fixed.items())),
        tuple(sorted(prior.items())),
        tuple(sorted(smooth.items())),
        _digest(edges),
    )
    ev = _evaluator(key, Unkeyed(lambda: _Evaluator(evaluate, spec.size, n_res)))
    ev.set_data({**problem.data(), "fixed": dict(spec.fixed)})

    # initial values
    rbar = float(np.mean(np.asarray(packing.radii)))
    base = {
        "kn": 1.0,
        "ks": 0.5,
        "kt": 0.5,
        "G": rbar**2,
        "Gn": rbar**2,
        "Gs": rbar**2,
        "Gt": rbar**2,
    }
    theta0 = np.zeros(spec.size)
    for n, sl in slices.items():
        v = (init or {}).get(n, base[n])
        theta0[sl] = np.log(np.broadcast_to(np.asarray(v, float), (sl.stop - sl.start,)))
    if problem.model is not None:
        vals0 = {k: np.asarray(v) for k, v in spec.fixed.items()}
        vals0.update(_natural(spec, theta0))
        problem.model.check(_law_from(vals0, d))
    if not init or any(n not in init for n in spec.names):
        pred0 = ev.full(theta0)[2][0]
        theta0 = _scale_init(problem, spec, theta0, pred0, init or {})

    printer = _Printer(progress, progress_every, spec.flat_names(), spec)
    starts = [theta0]
    rng = np.random.default_rng(seed)
    for _ in range(int(restarts)):
        starts.append(theta0 + rng.uniform(-math.log(10), math.log(10), size=spec.size))
    best = None
    for k, th in enumerate(starts):
        history: list[float] = []
        phases = [(str(optimizer) if isinstance(optimizer, str) else "optax", 0)]
        th = _optax_phase(optimizer, ev, th, steps, printer, history, phases[0][0], patience)
        conv, iters, msg = False, 0, "no refinement"
        if refine:
            phases.append(("lm", len(history)))
            th, conv, iters, msg = _levenberg_marquardt(
                ev, th, max_iter=max_iter, xtol=xtol, printer=printer, history=history
            )
            if not conv and spec.size <= 256:
                # large residuals (model error): Gauss-Newton converges only linearly; finish
                # with Newton's method on the exact Hessian, which converges quadratically
                phases.append(("newton", len(history)))
                th, conv, k, msg = _newton(ev, th, xtol=xtol, printer=printer, history=history)
                iters += k
        r = ev.residual(th)
        val = 0.5 * float(r @ r)
        if best is None or val < best[0]:
            best = (
                val,
                np.asarray(th),
                history,
                phases,
                conv,
                iters,
                msg + (f" (start {k})" if restarts else ""),
            )
    _, theta, history, phases, conv, iters, msg = best
    if not np.isfinite(best[0]):
        raise ConvergenceError("calibration diverged (non-finite objective)", iterations=iters)

    r_all, J_all, (pred, table) = ev.full(theta)
    report = _uncertainty(
        problem,
        spec,
        r_all,
        J_all,
        theta,
        n_data,
        rse_threshold,
        amplification_threshold,
        cond_threshold,
    )
    diverged = _diverged(spec, np.asarray(theta0), np.asarray(theta))
    if diverged:
        conv = False
        msg = f"diverged ({', '.join(diverged)} not determined by the data); {msg}"
        old = dict(report["reasons"])
        report["reasons"] = {
            **{n: "; ".join(filter(None, (why, old.pop(n, "")))) for n, why in diverged.items()},
            **old,
        }
        report["poorly_determined"] = tuple(
            dict.fromkeys([*diverged, *report["poorly_determined"]])
        )
    fractions = []
    for row in table:
        fr = {n: float(v) for n, v in zip(spec.names, row, strict=True)}
        fr["fixed constants"] = 1.0 - float(np.sum(row))
        fractions.append(fr)
    est = _natural(spec, theta)
    return CalibrationResult(
        estimates=est,
        law=_law_from({**{k: np.asarray(v) for k, v in spec.fixed.items()}, **est}, d),
        loss_history=np.asarray(history),
        phases=phases,
        converged=conv,
        iterations=iters,
        message=msg,
        cases=tuple(g.name for g in problem.segments),
        routes=tuple(sorted({g.route for g in problem.segments})),
        energy_fraction=fractions,
        seconds=time.perf_counter() - t_start,
        thresholds={
            "relative_standard_error": rse_threshold,
            "error_amplification": amplification_threshold,
            "fisher_condition_number": cond_threshold,
            "eigenvector_loading": _LOADING,
        },
        diverged=tuple(diverged),
        **report,
    )


def _scale_init(
    problem: _Problem, spec: _Spec, theta0: np.ndarray, pred0: np.ndarray, init: Mapping
) -> np.ndarray:
    """Multiply the constants not given in ``init`` by the overall factor s that fits best.

    With every constant scaled by s, predictions of routes (a), (b) scale as 1/s and of (c) as
    s; if ``init`` fixes some constants the fit is only approximate (a 1-D search)."""
    e = problem.exponent

    def cost(ls):
        r = problem.weighted_np(pred0 * np.exp(e * ls))
        return float(r @ r)

    log_s = np.linspace(-40, 40, 321) * math.log(10) / 2  # factors 1e-20 .. 1e20
    costs = [cost(ls) for ls in log_s]
    i = int(np.nanargmin(costs))
    lo, hi = log_s[max(i - 1, 0)], log_s[min(i + 1, len(log_s) - 1)]
    for _ in range(60):  # golden section
        a = hi - 0.618 * (hi - lo)
        b = lo + 0.618 * (hi - lo)
        lo, hi = (lo, b) if cost(a) < cost(b) else (a, hi)
    ls = 0.5 * (lo + hi)
    out = theta0.copy()
    for n, sl in spec.slices().items():
        if n not in init:
            out[sl] += ls
    return out


def _scaled_pinv(F: np.ndarray, rtol: float = 1e-10) -> tuple[np.ndarray, np.ndarray]:
    """Pseudo-inverse of a symmetric PSD matrix after Jacobi scaling (robust to parameters
    of very different information), and the mask of parameters in its null space (no
    information on them: infinite variance)."""
    F = 0.5 * (F + F.T)
    p = F.shape[0]
    dg = np.diag(F).copy()
    # no information at all: a diagonal entry below 1e10 tiny of the largest (exactly zero
    # but for round-off), relative to the largest; any units of the residuals work
    top = float(dg.max(initial=0.0))
    info = dg > np.finfo(float).tiny * 1e10 * top if top > 0 else np.zeros(p, bool)
    inv = np.zeros_like(F)
    infinite = ~info
    if info.any():
        sc = 1.0 / np.sqrt(dg[info])
        Fs = F[np.ix_(info, info)] * sc[:, None] * sc[None, :]
        w, V = np.linalg.eigh(Fs)
        null = w <= rtol * max(float(w.max()), 1e-300)
        winv = np.where(null, 0.0, 1.0 / np.where(null, 1.0, w))
        sub = (V * winv) @ V.T * sc[:, None] * sc[None, :]
        inv[np.ix_(info, info)] = sub
        if null.any():
            loads_null = (np.abs(V[:, null]) > 1e-6).any(axis=1)  # of unit eigenvectors
            idx = np.flatnonzero(info)
            infinite[idx[loads_null]] = True
    assert inv.shape == (p, p)
    return inv, infinite


def _uncertainty(problem, spec, r_all, J_all, theta, n_data, rse_thr, amp_thr, cond_thr) -> dict:
    J, r = J_all[:n_data], r_all[:n_data]
    Jp = J_all[n_data:]
    tiny = np.finfo(float).tiny
    Fd, Fp = J.T @ J, Jp.T @ Jp
    # effective number of parameters: tr((Fd + Fp)^+ Fd) (the rank of J without a prior)
    wa, Va = np.linalg.eigh(0.5 * (Fd + Fp + (Fd + Fp).T))
    keep = wa > 1e-12 * max(float(wa.max()), tiny)
    p_eff = float(np.trace(((Va[:, keep] / wa[keep]) @ Va[:, keep].T) @ Fd))
    dof = n_data - p_eff - problem.rigid_removed
    chi2 = float(r @ r)
    if problem.absolute:
        s2 = 1.0
    else:
        # residuals are divided by sigma (dimensionless): the floor is 1e-40 of the noise
        s2 = max(chi2 / dof, 1e-40) if dof > 0.5 else float("nan")
    F = Fd / s2 + Fp
    w, V = np.linalg.eigh(0.5 * (F + F.T))
    cond = float(w[-1] / w[0]) if w[0] > 0 else float("inf")
    log_cov, infinite = _scaled_pinv(F)
    vals = np.exp(np.asarray(theta))
    cov = log_cov * vals[:, None] * vals[None, :]
    se = np.sqrt(np.maximum(np.diag(cov), 0.0))
    rse = np.sqrt(np.maximum(np.diag(log_cov), 0.0))  # delta method: SE(p)/p = SE(log p)
    se = np.where(infinite, np.inf, se)
    rse = np.where(infinite, np.inf, rse)
    sd = np.sqrt(np.maximum(np.diag(log_cov), tiny))
    corr = log_cov / sd[:, None] / sd[None, :]
    # error amplification: predictions relative to each case's data RMS, no noise needed
    Jr = J * (problem.sigma / problem.scale_vec)[:, None]
    Fr_inv, nullr = _scaled_pinv(Jr.T @ Jr)
    amp = np.where(nullr, np.inf, np.sqrt(n_data * np.maximum(np.diag(Fr_inv), 0.0)))
    names = spec.flat_names()
    reasons: dict[str, str] = {}
    vmin = V[:, 0]
    for i, n in enumerate(names):
        why = []
        if infinite[i]:
            why.append("the data carry no information on it (singular Fisher matrix)")
        elif not np.isfinite(amp[i]):
            why.append("the data alone do not determine it (only the prior or smoothness does)")
        else:
            if rse[i] > rse_thr:
                why.append(f"relative standard error {rse[i]:.3g} > {rse_thr:g}")
            if amp[i] > amp_thr:
                why.append(
                    f"error amplification {amp[i]:.3g} > {amp_thr:g} (a 1% data error can "
                    f"give ~{amp[i]:.3g}% error)"
                )
            if cond > cond_thr and vmin[i] ** 2 > _LOADING:
                why.append(
                    f"Fisher condition number {cond:.3g} > {cond_thr:g} and the smallest "
                    f"eigenvector loads on it ({vmin[i] ** 2:.2f})"
                )
        if why:
            reasons[n] = "; ".join(why)
    return {
        "parameter_names": tuple(names),
        "values": vals,
        "standard_errors": se,
        "relative_standard_errors": rse,
        "covariance": cov,
        "log_covariance": log_cov,
        "correlation": corr,
        "fisher": F,
        "fisher_condition_number": cond,
        "fisher_eigenvalues": w,
        "smallest_eigenvector": vmin,
        "error_amplification": amp,
        "poorly_determined": tuple(reasons),
        "reasons": reasons,
        "residual_variance": float(s2),
        "chi2": chi2,
        "dof": float(dof),
        "residuals": r,
        "predictions": np.asarray(problem.y) - r * problem.sigma,
    }


# --------------------------------------------------------------------------- synthetic data


def perturb(cases: Sequence, noise: float, *, seed: int = 0) -> list:
    """Copies of ``cases`` with independent Gaussian noise on every measured value.

    ``noise`` is a standard deviation relative to the RMS of each case's measured values (per
    quantity: strains, stresses, u, omega); the copies carry that std. Deterministic by
    ``seed``."""
    rng = np.random.default_rng(seed)

    def noisy(v):
        v = np.asarray(v, float)
        sd = noise * float(np.sqrt(np.nanmean(v**2)))
        return v + sd * rng.standard_normal(v.shape), np.full(v.shape, sd)

    out = []
    for c in cases:
        if isinstance(c, StrainCase):
            e, sd = noisy(c.strain)
            out.append(dataclasses.replace(c, strain=e, std=sd))
        elif isinstance(c, StressStrainCase):
            s_, sd = noisy(c.stress)
            out.append(dataclasses.replace(c, stress=s_, std=sd))
        elif isinstance(c, DisplacementCase):
            ch = {}
            if c.u is not None:
                ch["u"], ch["std_u"] = noisy(c.u)
            if c.omega is not None:
                ch["omega"], ch["std_omega"] = noisy(c.omega)
            out.append(dataclasses.replace(c, **ch))
        else:
            raise LoadError(f"not a measurement case: {type(c).__name__}")
    return out


@float64
def synthetic_cases(
    packing: Packing,
    law: LinearContactLaw,
    *,
    stresses: Sequence | None = None,
    loads: Sequence[tuple] | None = None,
    strains: Sequence | None = None,
    block: Literal["full", "A"] = "full",
    noise: float = 0.0,
    observed: np.ndarray | None = None,
    frame: Literal["reference", "free"] = "reference",
    seed: int = 0,
) -> list:
    """Measurements that ``law`` would produce, optionally with relative Gaussian noise.

    * ``stresses``: conjugate stress vectors (n,) -> :class:`StrainCase` (route a);
    * ``loads``: ``(forces (N, d), moments (N, r))`` pairs -> :class:`DisplacementCase`
      (route b), observing the ``observed`` particles (default all); with ``frame="free"``
      the motions are reported in a translated frame (a seeded random shift);
    * ``strains``: strain vectors -> :class:`StressStrainCase` (route c, ``block``).

    ``noise > 0`` adds noise by :func:`perturb` (same ``seed``)."""
    rng = np.random.default_rng(seed)
    out: list = []
    C = np.asarray(_C_JIT(cached_model(ConstitutiveModel, packing), law))
    for i, s in enumerate(stresses or ()):
        s = np.asarray(s, float)
        out.append(StrainCase(stress=s, strain=np.linalg.solve(C, s), name=f"strain {i}"))
    for i, e in enumerate(strains or ()):
        e = np.asarray(e, float)
        if block == "A":
            dd = packing.dim**2
            out.append(
                StressStrainCase(
                    strain=e[:dd], stress=C[:dd, :dd] @ e[:dd], block="A", name=f"pair {i}"
                )
            )
        else:
            out.append(StressStrainCase(strain=e, stress=C @ e, name=f"pair {i}"))
    if loads:
        model = cached_model(DiscreteModel, packing)
        parts = np.arange(packing.num_particles) if observed is None else np.asarray(observed)
        F = np.stack([model.free_loads(f, m) for f, m in loads])
        X = np.asarray(_SOLVE_JIT(model, law, jnp.asarray(F)))
        for i, (f, m) in enumerate(loads):
            q = np.zeros(packing.num_particles * model.k)
            q[model.free] = X[i]
            q = q.reshape(packing.num_particles, model.k)
            u, w = q[:, : packing.dim], q[:, packing.dim :]
            if frame == "free":
                u = u + rng.standard_normal(packing.dim) * np.abs(u).max()
            out.append(
                DisplacementCase(
                    forces=np.asarray(f, float),
                    moments=np.asarray(m, float),
                    particles=parts,
                    u=u[parts],
                    omega=w[parts],
                    frame=frame,
                    name=f"loads {i}",
                )
            )
    return perturb(out, noise, seed=seed) if noise > 0 else out


def _c_call(model: ConstitutiveModel, law):
    return model(law)


def _solve_many(model: DiscreteModel, law, F):
    c = model.factor(law)
    return jax.vmap(lambda f: model.solve(law, f, c))(F)


def cached_model(kind: type, packing: Packing, **kwargs):
    """A :class:`ConstitutiveModel` or :class:`DiscreteModel` of ``packing``, reused while the
    packing's arrays are the same (so its compiled functions are reused too)."""
    return _model(kind, ByKey(packing, _fingerprint(packing)), tuple(sorted(kwargs.items())))


@functools.lru_cache(maxsize=32)
def _model(kind: type, packing: ByKey, kwargs: tuple):
    return kind(packing.value, **dict(kwargs))


_C_JIT = jax.jit(_c_call, static_argnums=0)
_SOLVE_JIT = jax.jit(_solve_many, static_argnums=0)


# --------------------------------------------------------------------------- sample data


def write_example(path, *, overwrite: bool = False) -> Path:
    """Write a sample measurement file (``jaxgran calibrate --example FILE``): a generated
    packing, the paper's two loading cases of Table 1 and a shear case, with the strains
    that kn = 1000, ks = 100, G = 100 produce, 1 % noise and its standard deviations. It
    reads back with :func:`~jaxgran.measurements.read_measurements` and calibrates; the
    format is described in docs/measurements.md."""
    from .io.atomic import atomic_write, check_writable
    from .paper import paper_tables

    path = check_writable(path, overwrite)
    if path.suffix.lower() != ".json":
        raise OptionError(f"--example writes JSON: give a FILE.json, got {path.name!r}")
    labels = list(strain_labels(2))
    t1 = paper_tables()["table1_applied_stress"]
    shear = {"sigma_xy": 1.0, "sigma_yx": 1.0}
    rows = t1["rows"]
    doc = {
        "format": "jaxgran-measurements",
        "version": 1,
        "description": "sample written by `jaxgran calibrate --example`: the strains that "
        "kn = 1000 lb/in, ks = 100 lb/in, G = 100 lb-in/rad produce under Table 1's loading "
        "cases and a shear, with 1 % noise; calibrate it with `jaxgran calibrate FILE`",
        "packing": {
            "generate": "random_disks",
            "n": 60,
            "radius": 0.25,
            "target_coordination": 4.6,
            "seed": 0,
        },
        "cases": [
            {"name": c, "route": "strain", "stress": dict(zip(rows, t1[f"case_{c}"], strict=True))}
            for c in ("I", "II")
        ]
        + [{"name": "shear", "route": "strain", "stress": shear}],
    }
    for c in doc["cases"]:  # placeholders, so that the file reads; replaced just below
        c["strain"] = {"values": [0.0] * len(labels), "scale": 1e-4}
    with tempfile.TemporaryDirectory() as tmp:
        draft = Path(tmp) / "draft.json"
        draft.write_text(json.dumps(doc))
        meas = read_measurements(draft)
    law = LinearContactLaw(1000.0, 100.0, 100.0)
    clean = synthetic_cases(meas.packing, law, stresses=[c.stress for c in meas.cases])
    rng = np.random.default_rng(0)
    for c, syn in zip(doc["cases"], clean, strict=True):
        e = np.asarray(syn.strain) * 1e4
        std = 0.01 * np.abs(e) + 1e-3 * np.abs(e).max()
        noisy = e + std * rng.standard_normal(e.shape)
        c["strain"] = {
            "values": {k: round(float(v), 6) for k, v in zip(labels, noisy, strict=True)},
            "std": {k: round(float(v), 6) for k, v in zip(labels, std, strict=True)},
            "scale": 1e-4,
        }
    atomic_write(path, json.dumps(doc, indent=1) + "\n", overwrite=overwrite)
    return path
