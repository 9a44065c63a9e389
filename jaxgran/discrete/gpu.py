"""The accelerator route: matrix-free conjugate gradients in JAX with a block Jacobi
preconditioner (issue 15, item 3).

No global matrix is formed. The operator is either

* ``"blocks"`` (default): the per-contact Hessian blocks (M, 2k, 2k) (``k = d + r``; the
  blocks of :func:`jaxgran.discrete.contact_blocks`, eqns 9-10 one contact at a time) kept on
  the device, ``K x = sum_c P_c^T H_c P_c x`` by a gather, a batched ``(2k, 2k)`` product and
  a scatter-add: three dense, regular kernels that suit a GPU; or
* ``"hvp"``: the Hessian-vector product ``jax.jvp(jax.grad(W))`` of the strain energy
  (:func:`jaxgran.energy.strain_energy`), which stores nothing per contact.

Both act on the Jacobi-scaled system ``S K_ff S y = S b`` (``S = diag(K)^(-1/2)``, the
identity on constrained dofs), as every solver of :func:`jaxgran.discrete.solve_discrete`
does. The preconditioner inverts each particle's own ``(k, k)`` diagonal block (block
Jacobi; invertible once :func:`jaxgran.discrete.solve` has rejected floppy particles).

Singular systems are detected as on the CPU: a breakdown (``p.Ap <= BREAKDOWN p.p``, the
scaled system having a unit diagonal) or an iterate past ``xcap`` raises
:class:`jaxgran.errors.SingularSystemError`; the spectral probe
(:func:`jaxgran.discrete.solve._certify_iterative`) is solved by the same CG, unless the
contact stiffnesses certify the system regular (:func:`.checks.contact_certificate`: every
``S_c`` positive definite, no geometric stiffness; ``stats.info`` ends ``regular by:
contacts``), as on the other iterative routes.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ..conventions import float64
from ..energy import strain_energy
from ..errors import OptionError
from ..kinematics import split_dofs
from .stats import SolveStats, _rel, cg_outcome, cg_reason

__all__ = ["BREAKDOWN", "BlockCGSolver", "PairBlockOperator", "block_jacobi_inverse"]

#: breakdown threshold of the scaled system (unit diagonal): as :data:`.solvers.BREAKDOWN`
BREAKDOWN = 1e-13


def _pair_matvec(args, x):
    """``y = sum_c P_c^T H_c P_c x + held * x`` for flat x (N k,); args = (H (M, 2k, 2k)
    scaled and masked, a (M,), b (M,), held (N k,) 1.0 at constrained dofs)."""
    H, a, b, held = args
    k = H.shape[1] // 2
    X = x.reshape(-1, k)
    z = jnp.concatenate([X[a], X[b]], axis=1)
    y = jnp.einsum("mij,mj->mi", H, z)
    out = jnp.zeros_like(X).at[a].add(y[:, :k]).at[b].add(y[:, k:])
    return out.reshape(-1) + held * x


def _hvp_matvec(args, x):
    """``S K_ff S x`` (identity on constrained dofs) by a Hessian-vector product of W."""
    packing, law, free, sc = args
    d = packing.dim
    grad_W = jax.grad(lambda q: strain_energy(packing, law, *split_dofs(q, d)))
    v = jnp.where(free, sc * x, 0.0)
    y = jax.jvp(grad_W, (jnp.zeros_like(v),), (v,))[1]
    return jnp.where(free, sc * y, x)


def block_jacobi_inverse(H: np.ndarray, contacts: np.ndarray, num_particles: int, held):
    """(N, k, k) the inverse of each particle's own diagonal block of the (scaled, masked)
    matrix whose contact blocks are ``H`` (M, 2k, 2k); ``held`` (N k,) 1.0 at constrained
    dofs (their row and column are the identity)."""
    k = H.shape[1] // 2
    own = np.zeros((num_particles, k * k))
    con = np.asarray(contacts)
    for side, sl in ((0, slice(0, k)), (1, slice(k, 2 * k))):
        np.add.at(own, con[:, side], np.asarray(H)[:, sl, sl].reshape(-1, k * k))
    own = own.reshape(num_particles, k, k)
    hd = np.asarray(held, dtype=np.float64).reshape(num_particles, k)
    own += hd[:, :, None] * np.eye(k)
    # a particle without contacts (held entirely, or checked out before) keeps identity
    empty = np.abs(own).sum(axis=(1, 2)) == 0
    own[empty] = np.eye(k)
    return np.linalg.inv(own)


@dataclasses.dataclass(frozen=True, eq=False)
class PairBlockOperator:
    """The scaled, masked stiffness ``S K_ff S`` (identity on constrained dofs) as a JAX
    operator, with its block Jacobi inverse.

    fn, args: ``fn(args, x)`` is the product (:func:`_pair_matvec` on the contact blocks or
    :func:`_hvp_matvec`); size: n; dofs_per_node: k; binv: (N, k, k) block Jacobi inverse."""

    fn: Any
    args: Any
    size: int
    dofs_per_node: int
    binv: Any

    def matvec(self, x):
        return self.fn(self.args, x)

    def jax_matvec(self):
        return self.fn, self.args

    def diagonal(self) -> np.ndarray:
        return np.ones(self.size)  # the scaled system's diagonal


@float64
def pair_block_operator(
    blocks, contacts, free, sc, *, matvec: str = "blocks", packing=None, law=None
) -> PairBlockOperator:
    """The :class:`PairBlockOperator` of contact blocks (M, 2k, 2k), contacts (M, 2), the
    free-dof mask (n,) and the Jacobi scaling sc (n,). ``matvec="hvp"`` needs the packing
    and the law (as JAX arrays: the law's constants broadcast to (M,))."""
    blocks = np.asarray(blocks, dtype=np.float64)
    M, kk2, _ = blocks.shape
    k = kk2 // 2
    n = free.shape[0]
    N = n // k
    con = np.asarray(contacts, dtype=np.int64).reshape(M, 2)
    sm = np.where(free, sc, 0.0).reshape(N, k)
    pair = np.concatenate([sm[con[:, 0]], sm[con[:, 1]]], axis=1)  # (M, 2k)
    H = blocks * pair[:, :, None] * pair[:, None, :]
    held = (~np.asarray(free)).astype(np.float64)
    binv = block_jacobi_inverse(H, con, N, held)
    if matvec == "blocks":
        args = (jnp.asarray(H), jnp.asarray(con[:, 0]), jnp.asarray(con[:, 1]), jnp.asarray(held))
        fn = _pair_matvec
    elif matvec == "hvp":
        if packing is None or law is None:
            raise OptionError("matvec='hvp' needs the packing and the law")
        args = (packing, law, jnp.asarray(free), jnp.asarray(sc))
        fn = _hvp_matvec
    else:
        raise OptionError(f"matvec must be 'blocks' or 'hvp', got {matvec!r}")
    return PairBlockOperator(fn, args, n, k, jnp.asarray(binv))


def _block_pcg_impl(fn, args, binv, b, x0, tol, maxiter, xcap):
    """Block-Jacobi preconditioned CG in a ``lax.while_loop``; returns (x, iterations,
    recursive relative residual, breakdown, blowup, last p, last r, true residual norm)."""
    k = binv.shape[-1]

    def mv(x):
        return fn(args, x)

    def prec(r):
        return jnp.einsum("nij,nj->ni", binv, r.reshape(-1, k)).reshape(-1)

    bnorm = jnp.linalg.norm(b)
    r = b - mv(x0)
    z = prec(r)
    rz = jnp.vdot(r, z)
    thresh = tol * bnorm

    def cond(s):
        it, x, r, p, rz, rn, bad, big = s
        return (it < maxiter) & (rn > thresh) & jnp.logical_not(bad | big)

    def body(s):
        it, x, r, p, rz, rn, bad, big = s
        Ap = mv(p)
        pAp = jnp.vdot(p, Ap)
        bad = jnp.logical_not(pAp > BREAKDOWN * jnp.vdot(p, p))
        alpha = jnp.where(bad, 0.0, rz / jnp.where(bad, 1.0, pAp))
        x = x + alpha * p
        r = r - alpha * Ap
        z = prec(r)
        rz_new = jnp.vdot(r, z)
        beta = rz_new / jnp.where(rz == 0, 1.0, rz)
        p_next = jnp.where(bad, p, z + beta * p)
        big = jnp.max(jnp.abs(x)) > xcap
        return it + 1, x, r, p_next, rz_new, jnp.linalg.norm(r), bad, big

    f = jnp.asarray(False)
    init = (jnp.asarray(0), x0, r, z, rz, jnp.linalg.norm(r), f, f)
    it, x, r, p, _, rn, bad, big = jax.lax.while_loop(cond, body, init)
    rel = jnp.where(bnorm > 0, rn / jnp.where(bnorm > 0, bnorm, 1.0), 0.0)
    true = jnp.linalg.norm(b - mv(x))
    return x, it, rel, bad, big, p, r, true


_block_pcg_jit = jax.jit(_block_pcg_impl, static_argnums=(0,))


@dataclasses.dataclass(frozen=True)
class BlockCGSolver:
    """Block-Jacobi preconditioned CG in JAX on a :class:`PairBlockOperator` (the GPU route;
    it runs on whatever device JAX's default backend is, the CPU included).

    Args:
        tol: stop when ``||b - A x|| <= tol ||b||`` (true residual, recomputed; accepted up
            to 10 tol as :class:`jaxgran.discrete.CGSolver` does).
        maxiter: iteration cap over all restarts (default ``10 n``).
        restarts: restarts from the current iterate while the true residual misses tol.
        xcap: stop once ``max |x|`` passes this (``None``: never): a mechanism.
        raise_on_failure: raise :class:`SingularSystemError` (breakdown, blow-up) or
            :class:`ConvergenceError` (iterations) instead of returning status "failed".
        dofs_per_node: k, to name particles in the errors.
    """

    tol: float = 1e-10
    maxiter: int | None = None
    restarts: int = 3
    xcap: float | None = None
    raise_on_failure: bool = True
    dofs_per_node: int = 1
    name: str = "block_cg"

    @float64
    def solve(self, op: PairBlockOperator, b, x0=None) -> tuple[np.ndarray, SolveStats]:
        t0 = time.perf_counter()
        n = op.size
        b = jnp.asarray(b, dtype=jnp.float64)
        x = jnp.zeros(n, jnp.float64) if x0 is None else jnp.asarray(x0, jnp.float64)
        maxiter = 10 * n if self.maxiter is None else int(self.maxiter)
        cap = np.inf if self.xcap is None else float(self.xcap)
        fn, args = op.jax_matvec()
        bn = float(jnp.linalg.norm(b))
        k = 0
        for _ in range(1 + self.restarts):
            x, it, _rel_rec, bad, big, p, r, true = _block_pcg_jit(
                fn,
                args,
                op.binv,
                b,
                x,
                jnp.asarray(self.tol),
                jnp.asarray(max(maxiter - k, 0)),
                jnp.asarray(cap),
            )
            k += int(it)
            res = _rel(float(true), bn)
            bad, big = bool(bad), bool(big)
            if bad or big or res <= self.tol or k >= maxiter or not np.isfinite(res):
                break
        x = np.asarray(x)
        ok = not (bad or big) and bool(np.isfinite(res)) and res <= 10 * self.tol
        why = cg_reason(
            "block-Jacobi CG", k, self.tol, res, ok, bad, big, cap, f"p.Ap <= {BREAKDOWN:g} p.p"
        )
        info = f"block-Jacobi CG on {jax.default_backend()}"
        stats = cg_outcome(self.name, info, ok=ok, why=why, bad=bad, big=big, k=k, res=res,
                           t0=t0, x=x, p=p, r=r, dofs_per_node=self.dofs_per_node,
                           raise_on_failure=self.raise_on_failure)  # fmt: skip
        return x, stats
