"""Linear operators and linear solvers for the discrete method, kept apart (lineax-style).

Operators say what ``A`` is; solvers say how ``A x = b`` is solved. Every solve returns the
solution and a :class:`SolveStats` (solver, status, iterations, relative residual
``||A x - b|| / ||b||``, wall time). A solver that does not reach its tolerance raises
:class:`jaxgran.errors.ConvergenceError` (or, with ``raise_on_failure=False``, returns
status ``"failed"``): never a silent approximation.

Operators
    :class:`SparseOperator` — a scipy sparse matrix (symmetric positive definite here).
    :class:`MatrixFreeOperator` — ``x -> fn(args, x)`` in JAX, e.g. a Hessian-vector
    product, with an optional diagonal for Jacobi preconditioning.

Solvers
    :class:`DirectSolver` — SuperLU (``scipy.sparse.linalg.splu``) with a symmetric mode
    (diagonal pivots) and one step of iterative refinement when it helps.
    :class:`CGSolver` — preconditioned conjugate gradients in JAX (``lax.while_loop``,
    Jacobi preconditioner), matrix-free: the accelerator route.
    :class:`jaxgran.discrete.cholmod.CholmodSolver` — CHOLMOD sparse Cholesky (cholespy,
    optional ``jaxgran[cholmod]``).
    :class:`jaxgran.discrete.pardiso.PardisoSolver` — Intel MKL PARDISO sparse Cholesky,
    threaded (pypardiso, optional ``jaxgran[pardiso]``).
    :class:`jaxgran.discrete.amg.AMGSolver` — pyamg smoothed-aggregation AMG preconditioned
    CG (optional ``jaxgran[amg]``), for large CPU solves.

:func:`solve_operator` solves with an operator and a solver chosen by name or instance
(NumPy out, with :class:`SolveStats`; not traced). :func:`differentiable_cg` is the
differentiable route: Jacobi-preconditioned CG on a JAX ``matvec`` inside
``jax.lax.custom_linear_solve`` so that gradients flow through the solve by implicit differentiation (the adjoint system is
solved with the same CG) and not through the iterations.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..conventions import float64
from ..errors import ConvergenceError, OptionError, SingularSystemError
from .amg import AMGSolver, _pyamg
from .cholmod import CholmodSolver, _cholespy
from .pardiso import PardisoSolver, _pypardiso
from .stats import SolveStats, SolveStatus, _rel, cg_outcome, cg_reason

__all__ = [
    "CGSolver",
    "DirectSolver",
    "LUFactorization",
    "MatrixFreeOperator",
    "SolveStats",
    "SolveStatus",
    "SparseOperator",
    "available",
    "get_solver",
    "solve_operator",
    "differentiable_cg",
]


# --------------------------------------------------------------------------- operators


@dataclasses.dataclass(frozen=True, eq=False)
class SparseOperator:
    """A (symmetric) scipy sparse matrix ``A`` (n, n) as an operator."""

    matrix: sp.spmatrix

    @property
    def size(self) -> int:
        return int(self.matrix.shape[0])

    def matvec(self, x: np.ndarray) -> np.ndarray:
        return self.matrix @ x

    def diagonal(self) -> np.ndarray:
        return self.matrix.diagonal()

    def jax_matvec(self) -> tuple[Callable, Any]:
        """``(fn, args)`` with ``fn(args, x) = A x`` in JAX (a CSR segment sum)."""
        A = sp.csr_matrix(self.matrix)
        rows = np.repeat(np.arange(A.shape[0]), np.diff(A.indptr))
        args = (jnp.asarray(A.data), jnp.asarray(A.indices), jnp.asarray(rows))
        return _csr_matvec, args


def _csr_matvec(args, x):
    data, cols, rows = args
    return jax.ops.segment_sum(data * x[cols], rows, num_segments=x.shape[0])


@dataclasses.dataclass(frozen=True, eq=False)
class MatrixFreeOperator:
    """``A x = fn(args, x)`` for flat (n,) vectors, in JAX.

    ``fn`` should be a module-level function (jitted solvers are cached on it) and ``args``
    a pytree of arrays. ``diag`` (n,), if given, is A's diagonal (for Jacobi)."""

    fn: Callable
    args: Any
    size: int
    diag: np.ndarray | None = None

    def matvec(self, x):
        return self.fn(self.args, x)

    def diagonal(self) -> np.ndarray:
        if self.diag is None:
            raise ValueError("this operator has no diagonal; pass diag= to build it")
        return np.asarray(self.diag)

    def jax_matvec(self) -> tuple[Callable, Any]:
        return self.fn, self.args


# --------------------------------------------------------------------------- direct


class LUFactorization:
    """A SuperLU factorization ``A = L U`` of a symmetric positive definite matrix, with
    diagonal pivots (SuperLU's symmetric mode)."""

    def __init__(
        self,
        A: sp.spmatrix,
        *,
        permc_spec: str,
        relax: int | None,
        panel_size: int | None,
    ):
        self.A = sp.csc_matrix(A)
        self.permc_spec = permc_spec
        self.lu = spla.splu(
            self.A,
            permc_spec=permc_spec,
            diag_pivot_thresh=0.0,
            relax=relax,
            panel_size=panel_size,
            options=dict(SymmetricMode=True),
        )

    @property
    def nnz(self) -> int:
        return int(self.lu.nnz)

    def solve(self, b: np.ndarray) -> np.ndarray:
        """Solve ``A x = b``, b (n,) or (n, m)."""
        return self.lu.solve(b)


@dataclasses.dataclass(frozen=True)
class DirectSolver:
    """Sparse direct solve with SuperLU (``scipy.sparse.linalg.splu``).

    Args:
        permc_spec: SuperLU column ordering. ``"auto"`` (default): ``"NATURAL"`` for a
            matrix already in a fill-reducing order (``factor(A, preordered=True)``), else
            ``"MMD_AT_PLUS_A"``. ``"NATURAL"`` when the matrix is already in a
            fill-reducing order (what :func:`jaxgran.discrete.solve_discrete` does, with a
            nested-dissection pattern); ``"MMD_AT_PLUS_A"`` (symmetric minimum degree) is
            the best of SuperLU's own orderings for SPD matrices; ``"COLAMD"`` is for
            unsymmetric matrices and fills much more here.
        refine: at most this many steps of iterative refinement, taken while the relative
            residual is above ``tol``.
        tol: the residual below which refinement stops (it does not make the solve fail).
        relax, panel_size: SuperLU's supernode relaxation and panel size (``None``: SuperLU's
            own).
    """

    permc_spec: str = "auto"
    refine: int = 2
    tol: float = 1e-12
    relax: int | None = 20
    panel_size: int | None = 20
    name: str = "direct"

    def factor(self, A: sp.spmatrix, *, preordered: bool = False) -> LUFactorization:
        """Factor A (SuperLU raises ``RuntimeError`` for an exactly singular matrix)."""
        spec = self.permc_spec
        if spec == "auto":
            spec = "NATURAL" if preordered else "MMD_AT_PLUS_A"
        return LUFactorization(
            A,
            permc_spec=spec,
            relax=self.relax,
            panel_size=self.panel_size,
        )

    def solve_factored(
        self,
        fact: LUFactorization,
        b: np.ndarray,
        *,
        t0: float | None = None,
        x: np.ndarray | None = None,
    ) -> tuple[np.ndarray, SolveStats]:
        """Solve with a factorization (``x``: a first solve already done), refine, report."""
        t0 = time.perf_counter() if t0 is None else t0
        b = np.asarray(b, dtype=np.float64)
        bn = float(np.linalg.norm(b))
        x = fact.solve(b) if x is None else x
        res = _rel(float(np.linalg.norm(fact.A @ x - b)), bn)
        steps = 1
        while res > self.tol and steps <= self.refine and np.isfinite(res):
            x2 = x + fact.solve(b - fact.A @ x)
            res2 = _rel(float(np.linalg.norm(fact.A @ x2 - b)), bn)
            steps += 1
            if not res2 < res:
                break
            x, res = x2, res2
        status = "converged" if np.isfinite(res) else "failed"
        return x, SolveStats(
            solver=self.name,
            status=status,
            iterations=steps,
            residual=res,
            wall_time=time.perf_counter() - t0,
            info=f"SuperLU permc_spec={fact.permc_spec}, nnz(L+U)={fact.nnz}",
        )

    def solve(self, op: SparseOperator, b: np.ndarray) -> tuple[np.ndarray, SolveStats]:
        """Factor and solve; an exactly singular matrix raises :class:`SingularSystemError`
        (no probe here: :func:`jaxgran.discrete.solve_discrete` adds the spectral check)."""
        t0 = time.perf_counter()
        try:
            fact = self.factor(op.matrix)
        except RuntimeError as exc:  # SuperLU: "Factor is exactly singular"
            raise SingularSystemError(
                f"SuperLU could not factor the matrix ({exc}): it is singular",
                kind="mechanism",
            ) from exc
        return self.solve_factored(fact, b, t0=t0)


# --------------------------------------------------------------------------- CG


#: CG breaks down when ``p.Ap <= BREAKDOWN p.D.p`` (D = diag A): a Rayleigh quotient of the
#: Jacobi-scaled matrix below 1e-13, i.e. a condition number past what float64 resolves (as
#: :data:`jaxgran.discrete.solve.MAX_GAIN`); unit-free
BREAKDOWN = 1e-13


@dataclasses.dataclass(frozen=True)
class PCGResult:
    """What :func:`_pcg_loop` ends with: the iterate x, iterations, the recursive relative
    residual, why it stopped (``breakdown``: p.Ap too small; ``blowup``: |x| passed
    ``xcap``) and the last search direction p and residual r (for diagnostics)."""

    x: Any
    iterations: Any
    rel: Any
    breakdown: Any
    blowup: Any
    p: Any
    r: Any


def _pcg_loop(matvec, b, x0, minv, tol, maxiter, dscale=None, xcap=None):
    """Jacobi-preconditioned CG in a ``lax.while_loop``; stops when ``||r|| <= tol ||b||``,
    at ``maxiter``, at a breakdown (``p.Ap <= BREAKDOWN p.D.p``, ``D = dscale``, default
    ``1 / minv``: a direction with no stiffness, relative to the matrix's own scale) or when
    ``max |x|`` passes ``xcap`` (default: never; a solution that large reveals a
    mechanism). Returns a :class:`PCGResult`."""
    bnorm = jnp.linalg.norm(b)
    r = b - matvec(x0)
    z = minv * r
    rz = jnp.vdot(r, z)
    thresh = tol * bnorm
    dsc = 1.0 / minv if dscale is None else dscale
    cap = jnp.inf if xcap is None else xcap

    def cond(s):
        k, x, r, p, rz, rn, bad, big = s
        return (k < maxiter) & (rn > thresh) & jnp.logical_not(bad | big)

    def body(s):
        k, x, r, p, rz, rn, bad, big = s
        Ap = matvec(p)
        pAp = jnp.vdot(p, Ap)
        bad = jnp.logical_not(pAp > BREAKDOWN * jnp.vdot(p, dsc * p))
        alpha = jnp.where(bad, 0.0, rz / jnp.where(bad, 1.0, pAp))
        x = x + alpha * p
        r = r - alpha * Ap
        z = minv * r
        rz_new = jnp.vdot(r, z)
        beta = rz_new / jnp.where(rz == 0, 1.0, rz)
        p_next = jnp.where(bad, p, z + beta * p)
        big = jnp.max(jnp.abs(x)) > cap
        return k + 1, x, r, p_next, rz_new, jnp.linalg.norm(r), bad, big

    f = jnp.asarray(False)
    init = (jnp.asarray(0), x0, r, z, rz, jnp.linalg.norm(r), f, f)
    k, x, r, p, _, rn, bad, big = jax.lax.while_loop(cond, body, init)
    rel = jnp.where(bnorm > 0, rn / jnp.where(bnorm > 0, bnorm, 1.0), 0.0)
    return PCGResult(x, k, rel, bad, big, p, r)


def _pcg_impl(fn, args, b, x0, minv, tol, maxiter, dscale, xcap):
    mv = lambda x: fn(args, x)
    res = _pcg_loop(mv, b, x0, minv, tol, maxiter, dscale, xcap)
    true = jnp.linalg.norm(b - mv(res.x))
    return res.x, res.iterations, res.rel, res.breakdown, res.blowup, res.p, res.r, true


_pcg_jit = jax.jit(_pcg_impl, static_argnums=(0,))


@dataclasses.dataclass(frozen=True)
class CGSolver:
    """Jacobi-preconditioned conjugate gradients in JAX (matrix-free).

    Args:
        tol: stop when ``||b - A x|| <= tol ||b||`` (the recursive residual; the reported
            residual is the true one, recomputed at the end).
        maxiter: iteration cap (default ``10 n``).
        jacobi: precondition with A's diagonal (the operator must provide it).
        raise_on_failure: raise when the tolerance is not met (default): a breakdown
            (``p.Ap <= BREAKDOWN p.D.p``, a direction without stiffness) or an iterate past
            ``xcap`` raises :class:`SingularSystemError`, a solve that runs out of iterations
            :class:`ConvergenceError`, each naming the particles involved (``dofs_per_node``
            dofs a particle); with ``False`` the status is ``"failed"``.
        xcap: stop once ``max |x|`` passes this (``None``: never).
        dofs_per_node: dofs a particle, to name particles in the errors (1: name dofs).
        restarts: CG restarts from the current iterate while the true residual is above
            ``tol`` (all within ``maxiter`` iterations).
    """

    tol: float = 1e-10
    maxiter: int | None = None
    jacobi: bool = True
    raise_on_failure: bool = True
    name: str = "cg"
    xcap: float | None = None
    dofs_per_node: int = 1
    restarts: int = 3

    @float64
    def solve(self, op, b, x0=None) -> tuple[np.ndarray, SolveStats]:
        t0 = time.perf_counter()
        n = op.size
        b = jnp.asarray(b, dtype=jnp.float64)
        x0 = jnp.zeros(n, jnp.float64) if x0 is None else jnp.asarray(x0, jnp.float64)
        dg = None
        try:
            dg = np.asarray(op.diagonal(), dtype=np.float64)
        except ValueError:
            if self.jacobi:
                raise
        if self.jacobi:
            minv = np.where(dg > 0, 1.0 / np.where(dg > 0, dg, 1.0), 1.0)
            dscale = np.where(dg > 0, dg, 1.0)
        else:
            minv = np.ones(n)
            top = float(np.abs(dg).max()) if dg is not None and dg.size else 1.0
            dscale = np.full(n, top if top > 0 else 1.0)
        maxiter = 10 * n if self.maxiter is None else int(self.maxiter)
        cap = np.inf if self.xcap is None else float(self.xcap)
        fn, args = op.jax_matvec()
        bn = float(jnp.linalg.norm(b))
        x, k = x0, 0
        # the recursive residual drifts from the true one on ill-conditioned systems (by
        # ~eps cond): restart from the current x while the true residual misses tol
        for _ in range(1 + self.restarts):
            x, it, rel, bad, big, p, r, true = _pcg_jit(
                fn,
                args,
                b,
                x,
                jnp.asarray(minv),
                jnp.asarray(self.tol),
                jnp.asarray(max(maxiter - k, 0)),
                jnp.asarray(dscale),
                jnp.asarray(cap),
            )
            k += int(it)
            res = _rel(float(true), bn)
            bad, big = bool(bad), bool(big)
            if bad or big or res <= self.tol or k >= maxiter or not np.isfinite(res):
                break
            r = b - fn(args, x)  # the true residual, for the diagnostics
        x = np.asarray(x)
        # the true residual may sit a little above the recursive one: accept up to 10 tol
        ok = not (bad or big) and bool(np.isfinite(res)) and res <= 10 * self.tol
        why = cg_reason("CG", k, self.tol, res, ok, bad, big, cap, f"p.Ap <= {BREAKDOWN:g} p.D.p")
        info = "Jacobi-preconditioned CG" if self.jacobi else "CG"
        stats = cg_outcome(self.name, info, ok=ok, why=why, bad=bad, big=big, k=k, res=res,
                           t0=t0, x=x, p=p, r=r, dofs_per_node=self.dofs_per_node,
                           raise_on_failure=self.raise_on_failure)  # fmt: skip
        return x, stats


# --------------------------------------------------------------------------- selection


#: above this many unknowns "auto" on a CPU prefers AMG to the sparse factorizations
#: (measured in benchmarks/scaling.py: 2D 1e5 disks AMG 4.2 s, SuperLU 4.6 s, CHOLMOD
#: 4.4 s; 1e6 disks AMG 42.7 s, SuperLU 123.6 s, CHOLMOD 120.1 s; 3D 1e3 spheres AMG 1.2 s,
#: SuperLU 1.2 s; 1e4 spheres AMG 2.3 s, SuperLU 8.3 s, CHOLMOD 7.9 s); keyed by dimension
#: With pypardiso installed, 2D systems above :data:`AUTO_PARDISO` go to PARDISO (1e6 disks,
#: load 15-19: 37.8 CPU s for the whole solve_discrete vs 64.5 for the plain pyamg route,
#: while solver="amg"'s probe stagnated; benchmarks/README.md, issue 15 item 1); not in 3D,
#: where its fill is too heavy (1e5 spheres: nnz(L) 4.0e8, factor 88 CPU s).
AUTO_LARGE = {2: 300_000, 3: 20_000}

#: above this many unknowns "auto" on a CPU prefers PARDISO (when installed) in 2D: at 1e5
#: disks (3.0e5 unknowns) the whole solve took 4.0 CPU s vs SuperLU's 6.4 (load 16); at 1e4
#: disks 1.9 vs 1.5 (loading MKL costs ~0.5 s)
AUTO_PARDISO = 100_000


def on_accelerator() -> bool:
    """Whether JAX's default backend is an accelerator (what ``solver="auto"`` asks)."""
    return jax.default_backend() != "cpu"


def available(name: str) -> bool:
    """Whether the optional package behind solver ``name`` is installed."""
    import importlib.util

    mod = {"cholmod": "cholespy", "amg": "pyamg", "pardiso": "pypardiso"}.get(name)
    return mod is None or importlib.util.find_spec(mod) is not None


def get_solver(
    solver="auto",
    *,
    tol: float = 1e-10,
    maxiter: int | None = None,
    size: int | None = None,
    dim: int = 2,
):
    """A solver from a name, or a solver instance (returned as is).

    Names: ``"direct"`` (SuperLU), ``"cholmod"`` (CHOLMOD sparse Cholesky, needs
    ``jaxgran[cholmod]``), ``"pardiso"`` (MKL PARDISO sparse Cholesky, threaded, needs
    ``jaxgran[pardiso]``), ``"amg"`` (pyamg smoothed-aggregation CG, needs ``jaxgran[amg]``),
    ``"cg"`` (matrix-free Jacobi CG in JAX) and ``"auto"``: on an accelerator ``"cg"``; on a
    CPU, in 2D above :data:`AUTO_PARDISO` unknowns ``"pardiso"`` if installed; else for
    ``size`` (unknowns) above :data:`AUTO_LARGE` ``[dim]`` ``"amg"`` if installed, else
    ``"cholmod"`` if installed, else ``"direct"``; below it ``"direct"`` (SuperLU with
    its near-singularity probe; CHOLMOD is about as fast there). "auto" only picks what is installed; a named solver whose package is
    missing raises :class:`jaxgran.errors.MissingDependencyError`.
    """
    if not isinstance(solver, str):
        if not hasattr(solver, "solve"):
            raise OptionError(
                "solver must be 'direct', 'cholmod', 'pardiso', 'amg', 'cg', 'auto' or a "
                f"solver, got {solver!r}"
            )
        return solver
    if solver == "auto":
        large = size is not None and size > AUTO_LARGE.get(dim, AUTO_LARGE[3])
        if on_accelerator():
            solver = "cg"
        elif dim == 2 and size is not None and size > AUTO_PARDISO and available("pardiso"):
            solver = "pardiso"
        elif large and available("amg"):
            solver = "amg"
        elif large and available("cholmod"):
            solver = "cholmod"
        else:
            solver = "direct"
    if solver == "direct":
        return DirectSolver()
    if solver == "cg":
        return CGSolver(tol=tol, maxiter=maxiter)
    if solver == "cholmod":
        _cholespy()  # MissingDependencyError now, not at the solve
        return CholmodSolver()
    if solver == "pardiso":
        _pypardiso()
        return PardisoSolver(block_size=3 if dim == 2 else 6)
    if solver == "amg":
        _pyamg()
        return AMGSolver(tol=tol) if maxiter is None else AMGSolver(tol=tol, maxiter=maxiter)
    raise OptionError(
        f"unknown solver {solver!r}: use 'direct', 'cholmod', 'pardiso', 'amg', 'cg' or 'auto'"
    )


def solve_operator(op, b, solver="auto", **kwargs) -> tuple[np.ndarray, SolveStats]:
    """Solve ``A x = b`` for an operator with a solver (name or instance), outside JAX
    transformations: NumPy ``x`` and :class:`SolveStats`. For a differentiable solve use
    :func:`differentiable_cg`."""
    s = get_solver(solver, **kwargs)
    needs = isinstance(s, DirectSolver) or getattr(s, "needs_matrix", False)
    if needs and not isinstance(op, SparseOperator):
        raise OptionError(f"the {s.name} solver needs a SparseOperator (an assembled matrix)")
    return s.solve(op, b)


# --------------------------------------------------------------------------- differentiable


def differentiable_cg(
    matvec: Callable,
    b: jax.Array,
    *,
    tol: float = 1e-10,
    maxiter: int | None = None,
    preconditioner: jax.Array | None = None,
    x0: jax.Array | None = None,
    return_info: bool = False,
):
    """Solve the SPD system ``matvec(x) = b`` with CG, differentiably (implicit diff).

    ``jax.lax.custom_linear_solve`` wraps the CG so that derivatives of ``x`` with respect
    to anything ``matvec`` or ``b`` depend on (spring constants, loads, positions) come
    from solving the (symmetric) adjoint system, not from differentiating the iterations.

    Args:
        matvec: ``x -> A x`` on flat (n,) arrays, pure JAX (e.g.
            :func:`jaxgran.discrete.stiffness_matvec`, with constrained dofs masked).
        b: (n,) right-hand side.
        tol, maxiter: CG tolerance on ``||r|| / ||b||`` and cap (default ``10 n``).
        preconditioner: (n,) inverse diagonal (Jacobi) or ``None``.
        return_info: also return ``(iterations, relative residual)`` (arrays).

    Returns ``x`` (n,), or ``(x, (iterations, residual))``. Outside transformations a
    solve that misses ``tol`` raises :class:`ConvergenceError`, and a breakdown (a search
    direction without stiffness: ``p.Ap <= BREAKDOWN p.D.p`` with the preconditioner's
    diagonal, ``p.Ap <= 0`` without one) :class:`SingularSystemError`; under
    ``jit``/``grad`` it cannot raise, so check the info (or call once without
    transformations).
    """
    b = jnp.asarray(b)
    n = b.shape[0]
    minv = jnp.ones_like(b) if preconditioner is None else jnp.asarray(preconditioner, b.dtype)
    cap = 10 * n if maxiter is None else int(maxiter)
    start = jnp.zeros_like(b) if x0 is None else jnp.asarray(x0, b.dtype)

    # breakdown relative to the Jacobi scale; without a preconditioner only p.Ap <= 0
    dscale = jnp.zeros_like(b) if preconditioner is None else 1.0 / minv

    def _solve(mv, rhs):
        res = _pcg_loop(mv, rhs, start, minv, tol, cap, dscale)
        return res.x, (res.iterations, res.rel, res.breakdown)

    def _solve_adjoint(mv, rhs):  # the adjoint system starts from zero, not from x0
        res = _pcg_loop(mv, rhs, jnp.zeros_like(rhs), minv, tol, cap, dscale)
        return res.x, (res.iterations, res.rel, res.breakdown)

    x, (k, rel, bad) = jax.lax.custom_linear_solve(
        matvec, b, _solve, transpose_solve=_solve_adjoint, symmetric=True, has_aux=True
    )
    if not isinstance(rel, jax.core.Tracer):
        if bool(bad):
            raise SingularSystemError(
                f"CG in differentiable_cg broke down after {int(k)} iterations: a direction "
                f"without stiffness (p.Ap <= {BREAKDOWN:g} p.D.p), the matrix is singular",
                kind="mechanism",
            )
        if not float(rel) <= tol:
            raise ConvergenceError(
                f"CG in differentiable_cg did not reach tol={tol:g} in {int(k)} iterations "
                f"(relative residual {float(rel):.3g})",
                iterations=int(k),
                residual=float(rel),
            )
    return (x, (k, rel)) if return_info else x
