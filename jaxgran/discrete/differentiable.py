"""The differentiable discrete solve.

* :func:`host_dofs`: the dofs ``q`` of :func:`jaxgran.discrete.solve_discrete` as a
  ``jax.custom_vjp`` around the host solve (a :class:`.prepared.PreparedSolver`: SuperLU,
  CHOLMOD, AMG or the CG, every singularity check included). Its forward keeps the
  preparation (the factorization, the AMG hierarchy, the CG set-up); its backward solves
  ``K_ff lambda_f = g_f`` with it (:meth:`.prepared.PreparedSolver.resolve`; K is
  symmetric: one extra solve, no refactorization) and returns the cotangents

  - of the law's parameters: ``-d/dp (lambda^T K(p) q)``, the VJP of the bilinear form of
    the contact blocks (:func:`jaxgran.operators.pair_blocks`) at fixed lambda and q;
  - of the loads: ``lambda`` (0 at the constrained dofs);
  - of the prescribed values: ``g_c - (K lambda)_c`` (the coupling ``K_fc``).

  With concrete inputs (eager ``jax.grad``) the host solve is called directly (its errors
  keep their types); with tracers (``jit``, ``vmap``, ``jacrev``) through
  ``jax.pure_callback``. ``vmap`` over loads or prescribed values: one factorization and one
  multi-right-hand-side solve; over the law: a loop, one factorization per law.
* :func:`solve_displacements`: the solve in pure JAX (CG inside
  ``jax.lax.custom_linear_solve``), differentiable also with respect to the positions.
"""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import numpy as np

from ..conventions import dofs_per_particle, float64
from ..errors import ConvergenceError, LoadError
from ..kinematics import split_dofs
from ..law import ContactLaw
from ..packing import Packing
from .amg import rigid_body_modes
from .assembly import _blocks_impl, _check_law, _law_arrays, contact_blocks, stiffness_diagonal
from .checks import (
    _certify_iterative,
    _check_stiffness,
    _check_supports,
    law_certificate,
)
from .prepared import PreparedSolver, _prepared
from .prepared_system import _carried_forces
from .routes import HostSetup, _hvp, _scaled_masked_hvp, pair_dofs
from .solvers import differentiable_cg
from .stats import largest_entries

__all__ = ["host_dofs", "solve_displacements"]

#: factorizations one differentiable solve keeps for its backward passes (a vmap over laws
#: keeps one a law); one that was dropped is recomputed
KEEP_FACTORS = 16


def _bilinear(packing: Packing, leaves, treedef, lam, q):
    """``lambda^T K(law) q`` summed from the contact blocks (the law from its leaves)."""
    idx = pair_dofs(packing)
    H = _blocks_impl(packing, jax.tree_util.tree_unflatten(treedef, leaves))
    return jnp.einsum("ci,cij,cj->", lam[idx], H, q[idx])


#: (d/d leaves, d/d q) of the bilinear form: the law's cotangent and K lambda
_bilinear_grad = jax.jit(jax.grad(_bilinear, argnums=(1, 4)), static_argnums=(2,))


class _Factors:
    """The host solves of one differentiable solve, by token (bounded, oldest dropped)."""

    def __init__(self, setup: HostSetup, treedef, shapes):
        self.setup, self.treedef, self.shapes = setup, treedef, shapes
        self.resolvents: dict[int, object] = {}
        self.tokens = itertools.count()

    def law(self, leaves):
        return jax.tree_util.tree_unflatten(self.treedef, [np.asarray(v) for v in leaves])

    def solve(self, leaves, F, qc) -> tuple[PreparedSolver, np.ndarray, int]:
        """Prepare the law of ``leaves`` (checks, assembly, factor, probe) and solve for F
        and qc (n,): (the preparation, kept by token for the backward solve, q, token)."""
        s = self.setup
        prep = _prepared(s.packing, self.law(leaves), s.constrained, s.slv, s.tol, s.phases)
        q, _ = prep._dofs(np.asarray(F), np.asarray(qc), s.phases)
        tok = next(self.tokens)
        self.resolvents[tok] = prep
        while len(self.resolvents) > KEEP_FACTORS:
            self.resolvents.pop(min(self.resolvents))
        return prep, q, tok

    def _batched(self, arrays):
        """(batch shape, [each array broadcast to (B,) + its own shape])."""
        arrays = [np.asarray(a) for a in arrays]
        lead = [a.shape[: a.ndim - len(s)] for a, s in zip(arrays, self.shapes, strict=True)]
        batch = np.broadcast_shapes(*lead)
        B = int(np.prod(batch, dtype=np.int64))
        flat = [
            np.broadcast_to(a, batch + s).reshape((B, *s))
            for a, s in zip(arrays, self.shapes, strict=True)
        ]
        law_batched = any(int(np.prod(lv, dtype=np.int64)) > 1 for lv in lead[:-2])
        return batch, flat, law_batched

    def forward(self, *arrays):
        """q and a token for every batch element (law leaves..., F, qc)."""
        batch, flat, law_batched = self._batched(arrays)
        *leaves, F, qc = flat
        B = F.shape[0]
        q = np.empty((B, F.shape[1]))
        tok = np.empty(B, dtype=np.int64)
        if law_batched:
            for j in range(B):
                _, q[j], tok[j] = self.solve([v[j] for v in leaves], F[j], qc[j])
        else:  # one factorization, every right-hand side
            prep, q[0], tok[:] = self.solve([v[0] for v in leaves], F[0], qc[0])
            if B > 1:
                free = self.setup.free
                rhs = np.stack([F[j] - prep.Kmul(qc[j]) for j in range(1, B)], 1)
                q[1:] = np.where(free, prep.resolve(rhs).T, qc[1:])
        return q.reshape(*batch, -1), tok.reshape(batch)

    def backward(self, tok, g, *leaves):
        """lambda (K_ff lambda_f = g_f, 0 at the constrained dofs) for every batch element."""
        arrays = (*leaves, g, np.zeros(np.shape(g)[-1:]))
        batch, flat, _ = self._batched(arrays)
        *lv, G, _ = flat
        T = np.broadcast_to(np.asarray(tok), batch).reshape(-1)
        lam = np.empty_like(G)
        for t in np.unique(T):
            sel = np.nonzero(T == t)[0]
            prep = self.resolvents.get(int(t))
            if prep is None:  # dropped: factor again
                zero = np.zeros(G.shape[1])
                prep, _, _ = self.solve([v[sel[0]] for v in lv], zero, zero)
            lam[sel] = prep.resolve(G[sel].T).T
        return lam.reshape(*batch, -1)


def _concrete(tree) -> bool:
    return not any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves(tree))


def host_dofs(setup: HostSetup, law: ContactLaw, F, qc) -> jax.Array:
    """The dofs q (n,) solving ``K_ff q_f = F_f - K_fc q_c`` (``q_c = qc``) by the host
    solver of ``setup``, differentiable with respect to the law's parameters, the loads F
    (n,) and the prescribed values qc (n,) (module docstring). Transformable: ``grad``,
    ``jacrev``, ``vmap``, ``jit`` (not forward mode)."""
    packing = setup.packing
    n = setup.free.shape[0]
    leaves, treedef = jax.tree_util.tree_flatten(_law_arrays(law, packing.num_contacts))
    shapes = [tuple(np.shape(v)) for v in leaves] + [(n,), (n,)]
    factors = _Factors(setup, treedef, shapes)
    free = jnp.asarray(setup.free)
    out = (jax.ShapeDtypeStruct((n,), jnp.float64), jax.ShapeDtypeStruct((), jnp.int64))

    def call_forward(lv, F, qc):
        if _concrete((lv, F, qc)):
            q, tok = factors.forward(*lv, F, qc)
            return jnp.asarray(q), jnp.asarray(tok)
        return jax.pure_callback(factors.forward, out, *lv, F, qc, vmap_method="expand_dims")

    def call_backward(tok, g, lv):
        if _concrete((tok, g, lv)):
            return jnp.asarray(factors.backward(tok, g, *lv))
        shape = jax.ShapeDtypeStruct((n,), jnp.float64)
        return jax.pure_callback(factors.backward, shape, tok, g, *lv, vmap_method="expand_dims")

    @jax.custom_vjp
    def dofs(lv, F, qc):
        return call_forward(lv, F, qc)[0]

    def fwd(lv, F, qc):
        q, tok = call_forward(lv, F, qc)
        return q, (lv, q, tok)

    def bwd(res, g):
        lv, q, tok = res
        lam = call_backward(tok, g, lv)

        law_bar, K_lam = _bilinear_grad(packing, list(lv), treedef, lam, q)
        law_bar = [-b for b in law_bar]
        return law_bar, lam, jnp.where(free, 0.0, g - K_lam)

    dofs.defvjp(fwd, bwd)
    return dofs(leaves, jnp.asarray(F, jnp.float64), jnp.asarray(qc, jnp.float64))


# --------------------------------------------------------------------------- pure JAX


def _solve_displacements_impl(packing, law, forces, moments, constrained, qv, tol, maxiter):
    d = packing.dim
    N = packing.num_particles
    free = jnp.logical_not(constrained).reshape(-1)
    F = jnp.concatenate([forces, moments.reshape(N, -1)], 1).reshape(-1)
    qc = jnp.where(free, 0.0, qv.reshape(-1))
    args = (packing, law, free)
    b = jnp.where(free, F - _hvp(args, qc), 0.0)
    # Jacobi from the diagonal of the blocks (no gradient needed through the preconditioner)
    # (a constant: no gradient through the scaling) -- the Jacobi-scaled system, unit-free
    diag = jax.lax.stop_gradient(_diag_jax(packing, law))
    sc = jnp.where(free & (diag > 0), 1.0 / jnp.sqrt(jnp.where(diag > 0, diag, 1.0)), 1.0)
    y, (k, rel) = differentiable_cg(
        lambda v: _scaled_masked_hvp((args, sc), v),
        sc * b,
        tol=tol,
        maxiter=maxiter,
        preconditioner=jnp.ones_like(b),
        return_info=True,
    )
    q = jnp.where(free, sc * y, qc)
    u, omega = split_dofs(q, d)
    return u, omega, k, rel


_solve_displacements_jit = jax.jit(_solve_displacements_impl, static_argnums=(7,))


@float64
def solve_displacements(
    packing: Packing,
    law: ContactLaw,
    forces: jax.Array,
    moments: jax.Array,
    constrained: jax.Array,
    prescribed_values: jax.Array | None = None,
    *,
    tol: float = 1e-10,
    maxiter: int | None = None,
    check: bool = True,
):
    """The discrete solve (eqns 7-10) in pure JAX, differentiable with respect to the law,
    the loads, the prescribed values and the positions: CG inside
    ``jax.lax.custom_linear_solve`` (:func:`jaxgran.discrete.differentiable_cg`), so gradients
    come from one adjoint solve (implicit differentiation). Jitted (cached on shapes).

    Args:
        forces (N, d), moments (N, r): applied loads. constrained: (N, k) bool.
        prescribed_values: (N, k), used at constrained dofs (default 0).
        tol, maxiter: CG tolerance and cap (default 10 n).
        check: called outside transformations (concrete packing, law and constraints),
            first run the checks of :func:`solve_discrete`: rattlers, unsupported clusters,
            dofs without stiffness, floppy particles; then, unless the contact stiffnesses
            certify K_ff regular (:func:`.checks.contact_certificate`: every ``S_c``
            positive definite, no carried forces), the spectral probe (a random load
            solved by the same CG to :func:`probe_tolerance`; about the cost of one more
            solve). Under ``jit``/``grad`` nothing can be checked: validate the set-up
            once with concrete values (or with :func:`solve_discrete`).

    Run in float64 (``jax.enable_x64`` or ``jax_enable_x64``). Returns u (N, d), omega (N, r).
    Raises (outside transformations) :class:`SingularSystemError` for a singular system
    and :class:`ConvergenceError` for a CG that misses ``tol``.
    """
    _check_law(law, packing.num_contacts)
    F = jnp.asarray(forces)
    qv = (
        jnp.zeros(np.shape(constrained), F.dtype)
        if prescribed_values is None
        else jnp.asarray(prescribed_values)
    )
    mi = None if maxiter is None else int(maxiter)
    leaves = jax.tree_util.tree_leaves((packing, law, constrained))
    if check and not any(isinstance(v, jax.core.Tracer) for v in leaves):
        _check_jax_route(packing, law, np.asarray(constrained, dtype=bool), mi)
    u, omega, k, rel = _solve_displacements_jit(
        packing,
        law,
        F,
        jnp.asarray(moments),
        jnp.asarray(constrained, dtype=bool),
        qv,
        float(tol),
        mi,
    )
    if not isinstance(rel, jax.core.Tracer) and not float(rel) <= tol:
        raise ConvergenceError(
            f"CG did not reach tol={tol:g} in {int(k)} iterations (relative residual "
            f"{float(rel):.3g})",
            iterations=int(k),
            residual=float(rel),
        )
    return u, omega


def _check_jax_route(packing: Packing, law, constrained: np.ndarray, maxiter) -> None:
    """The checks of :func:`solve_displacements` (concrete inputs): structure, then the
    contact certificate (:func:`.checks.contact_certificate`, on the host blocks) or, where
    it does not hold, the spectral probe solved by the same jitted CG."""
    N, d = packing.num_particles, packing.dim
    k = dofs_per_particle(d)
    if constrained.shape != (N, k):
        raise LoadError(f"constrained must have shape ({N}, {k}), got {constrained.shape}")
    _check_supports(packing, constrained)
    blocks = contact_blocks(packing, law)
    diag = stiffness_diagonal(packing, law, blocks=blocks)
    free = ~constrained.reshape(-1)
    _check_stiffness(packing, blocks, diag, free)
    carried = _carried_forces(law, packing)  # a geometric stiffness enters
    if not law_certificate(packing, law, blocks, carried):
        return  # every S_c positive definite and the supports hold: K_ff is regular

    def probe(w, t, _cap):
        wq = w.reshape(N, k)
        u, om, it, rel = _solve_displacements_jit(
            packing,
            law,
            jnp.asarray(wq[:, :d]),
            jnp.asarray(wq[:, d:]),
            jnp.asarray(constrained),
            jnp.zeros((N, k)),
            float(t),
            maxiter,
        )
        y = np.concatenate([np.asarray(u), np.asarray(om).reshape(N, -1)], 1).reshape(-1)
        if not (float(rel) <= t and np.all(np.isfinite(y))):
            raise ConvergenceError(
                f"CG stopped after {int(it)} iterations at a relative residual of {float(rel):.3g}",
                iterations=int(it),
                residual=float(rel),
                particles=largest_entries(y, k),
            )
        return y, None

    _certify_iterative(probe, diag, free, d, {}, rigid_body_modes(np.asarray(packing.X)))


def _diag_jax(packing: Packing, law: ContactLaw) -> jax.Array:
    """The diagonal of K (n,) in JAX, from the contact blocks."""
    H = _blocks_impl(packing, law)
    k = H.shape[-1] // 2
    dg = jnp.diagonal(H, axis1=1, axis2=2)
    dof = (packing.contacts[:, :, None] * k + jnp.arange(k)).reshape(-1, 2 * k)
    return jax.ops.segment_sum(dg.reshape(-1), dof.reshape(-1), packing.num_particles * k)
