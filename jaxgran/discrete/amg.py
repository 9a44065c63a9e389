"""Algebraic multigrid preconditioned CG for large CPU solves (optional: ``jaxgran[amg]``).

:class:`AMGSolver` builds a pyamg smoothed-aggregation hierarchy of the assembled stiffness
matrix, treated as a block matrix with one ``(k, k)`` block per particle pair
(``k = d + r``: 3 in 2D, 6 in 3D), with the rigid-body modes of the packing as the
near-null space ``B`` (2D: two translations and one rotation; 3D: three and three), and
uses one V-cycle (:func:`v_cycle`) as the preconditioner of scipy's conjugate gradients.

The solve reports its iterations and the true relative residual ``||A x - b|| / ||b||``;
one that misses ``tol`` raises :class:`jaxgran.errors.ConvergenceError` (or, with
``raise_on_failure=False``, returns status ``"failed"``).
"""

from __future__ import annotations

import dataclasses
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..errors import (
    ConvergenceError,
    MissingDependencyError,
    OptionError,
    SingularSystemError,
    fmt_ids,
)
from . import amg_kernels
from .stats import SolveStats, _rel, largest_entries

__all__ = ["AMGSolver", "rigid_body_modes", "v_cycle"]


def _pyamg():
    try:
        import pyamg
    except ImportError as exc:
        raise MissingDependencyError(
            "solver='amg' needs pyamg: pip install jaxgran[amg] (or pip install pyamg)"
        ) from exc
    return pyamg


def rigid_body_modes(positions: np.ndarray) -> np.ndarray:
    """The rigid-body modes of particles at ``positions`` (N, d), as (N k, m) dof vectors
    (``k = d + r``; m = 3 in 2D, 6 in 3D), dofs particle by particle ``[u, omega]``.

    A rotation ``theta`` about the origin moves particle ``i`` by ``theta x X_i`` and
    rotates it by ``theta``; centered positions keep the columns well conditioned."""
    X = np.asarray(positions, dtype=np.float64)
    X = X - X.mean(axis=0)
    N, d = X.shape
    if d == 2:
        B = np.zeros((N, 3, 3))
        B[:, 0, 0] = 1.0
        B[:, 1, 1] = 1.0
        B[:, 0, 2] = -X[:, 1]
        B[:, 1, 2] = X[:, 0]
        B[:, 2, 2] = 1.0
        return B.reshape(N * 3, 3)
    B = np.zeros((N, 6, 6))
    B[:, :3, :3] = np.eye(3)
    # theta_j e_j x X  for j = x, y, z
    x, y, z = X[:, 0], X[:, 1], X[:, 2]
    B[:, 1, 3], B[:, 2, 3] = -z, y
    B[:, 0, 4], B[:, 2, 4] = z, -x
    B[:, 0, 5], B[:, 1, 5] = -y, x
    B[:, 3:, 3:] = np.eye(3)
    return B.reshape(N * 6, 6)


#: a product is split over threads only for matrices with more stored entries than this
THREAD_MIN_NNZ = 200_000


class RowSplit:
    """A sparse matrix (CSR or BSR) as ``parts`` row blocks of about equal stored entries
    (views of its arrays, no copy), multiplied in the threads of ``executor``: scipy's
    sparse products release the GIL, so two row halves run on two cores."""

    def __init__(self, A: sp.spmatrix, parts: int):
        A = A if A.format in ("csr", "bsr") else sp.csr_matrix(A)
        self.A = A
        ptr = A.indptr
        cuts = np.unique(np.searchsorted(ptr, np.linspace(0, ptr[-1], parts + 1)))
        cuts[0], cuts[-1] = 0, len(ptr) - 1
        br = A.blocksize[0] if A.format == "bsr" else 1
        self.rows = []
        self.blocks = []
        for r0, r1 in zip(cuts[:-1], cuts[1:], strict=True):
            p0, p1 = ptr[r0], ptr[r1]
            shape = ((r1 - r0) * br, A.shape[1])
            arrs = (A.data[p0:p1], A.indices[p0:p1], ptr[r0 : r1 + 1] - p0)
            sub = sp.bsr_matrix(arrs, shape=shape) if br > 1 else sp.csr_matrix(arrs, shape=shape)
            self.rows.append((r0 * br, r1 * br))
            self.blocks.append(sub)

    def dot(self, x: np.ndarray, executor) -> np.ndarray:
        futs = [executor.submit(B.dot, x) for B in self.blocks]
        out = np.empty(self.A.shape[0], dtype=np.result_type(self.A.dtype, x.dtype))
        for (r0, r1), f in zip(self.rows, futs, strict=True):
            out[r0:r1] = f.result()
        return out


class CoarseCholesky:
    """The coarsest level's solve ``(A, b) -> x`` of a hierarchy: a dense Cholesky factor,
    made at the first call and kept. pyamg's default is a pseudo-inverse (an SVD): at the
    ~1300 unknowns of a 1e5-disk hierarchy's coarsest level it took 14.8 s at one BLAS
    thread and 131 s at two on the loaded machine, against 0.26 s for ``cho_factor``. A level
    that is not positive definite (the probe of a singular system) falls back to the
    pseudo-inverse, as before."""

    def __init__(self) -> None:
        self._factor = None

    def __call__(self, A, b: np.ndarray) -> np.ndarray:
        if self._factor is None:
            M = A.toarray() if sp.issparse(A) else np.asarray(A)
            try:
                self._factor = ("cholesky", sla.cho_factor(M))
            except np.linalg.LinAlgError:
                self._factor = ("pinv", sla.pinv(M))
        kind, F = self._factor
        return sla.cho_solve(F, b) if kind == "cholesky" else F @ b


def _product(M: sp.spmatrix, executor, parts: int, compiled: int = 0):
    """``x -> M @ x``, split over threads when ``executor`` is given and M is large;
    ``compiled``: a large BSR M is multiplied by :class:`.amg_kernels.BSRProduct` in this
    many threads instead (0: not)."""
    if compiled and M.format == "bsr" and M.nnz >= THREAD_MIN_NNZ:
        return amg_kernels.BSRProduct(M, compiled)
    if executor is None or parts < 2 or M.nnz < THREAD_MIN_NNZ:
        return M.dot
    split = RowSplit(M, parts)
    return lambda x: split.dot(x, executor)


def v_cycle(ml, executor=None, parts: int = 2, compiled: int = 0) -> spla.LinearOperator:
    """One V-cycle of the pyamg hierarchy ``ml`` from a zero initial guess, as a linear
    operator (the preconditioner of CG).

    The same cycle as ``ml.aspreconditioner("V")`` (pre-smoothing, residual, restriction,
    the coarse level, prolongation, post-smoothing), without the two residual norms that
    pyamg's ``solve`` computes around it (``||b - A x||`` before and after, for its own
    stopping test): two fine-level products saved per CG iteration. With a thread
    ``executor`` the residual, restriction and prolongation products of the large levels
    run as ``parts`` row blocks in its threads (:class:`RowSplit`); ``compiled``: those of
    large BSR matrices compiled, in this many threads (:func:`_product`). The smoothers are
    the levels' own (pyamg's, or :func:`.amg_kernels.install`'s)."""
    levels = ml.levels
    last = len(levels) - 1
    prods = [
        tuple(_product(M, executor, parts, compiled) for M in (L.A, L.R, L.P))
        for L in levels[:last]
    ]

    def cycle(lvl: int, b: np.ndarray) -> np.ndarray:
        if lvl == last:
            return np.asarray(ml.coarse_solver(levels[lvl].A, b)).reshape(b.shape)
        L = levels[lvl]
        Amul, Rmul, Pmul = prods[lvl]
        x = np.zeros_like(b)
        L.presmoother(L.A, x, b)
        coarse = cycle(lvl + 1, Rmul(b - Amul(x)))
        x += Pmul(coarse)
        L.postsmoother(L.A, x, b)
        return x

    A0 = levels[0].A
    return spla.LinearOperator(
        A0.shape, matvec=lambda b: cycle(0, np.ravel(b).astype(A0.dtype)), dtype=A0.dtype
    )


@dataclasses.dataclass(frozen=True)
class AMGSolver:
    """pyamg smoothed-aggregation AMG as the preconditioner of CG (CPU, sparse matrix).

    Args:
        tol: stop when ``||b - A x|| <= tol ||b||``; the reported residual is recomputed.
        maxiter: cap on the CG iterations (all restarts together).
        restarts: CG restarts from the current iterate while the true residual (recomputed
            after each CG run) is above ``tol``.
        block_size: dofs per particle ``k`` (3 in 2D, 6 in 3D) for a block (BSR) hierarchy;
            ``None``: scalar aggregation.
        near_null_space: (n, m) ``B`` for pyamg, e.g. :func:`rigid_body_modes`; ``None``:
            pyamg's default (constant per block component).
        strength, smooth, max_coarse: passed to ``pyamg.smoothed_aggregation_solver``.
            ``smooth`` defaults to Jacobi prolongation smoothing with *local* (row-sum)
            weights, ``omega = 1.6``: pyamg's default (``omega = 4/3`` over an Arnoldi
            estimate of the spectral radius of ``D^-1 A``) spent 12.7 of the 17.2 s of the
            setup at 1e6 disks in that estimate; the row-sum bound over-estimates the radius,
            which the larger ``omega`` compensates (26 vs 28 iterations at 1e5 disks, 44 vs
            48 at 3e4 spheres, 41 vs 45 at 1e6 disks).
        improve_candidates: pyamg's relaxation of ``B`` before each level's tentative
            prolongator; ``None`` (default) keeps the exact rigid-body modes as they are
            (pyamg's default, 4 symmetric Gauss-Seidel sweeps on each mode, cost 25% of the
            setup at 1e6 disks and no iteration).
        presmoother, postsmoother: one forward block Gauss-Seidel sweep before and one
            backward sweep after the coarse correction (a symmetric V-cycle, as CG needs,
            with half of pyamg's default smoothing: 28 instead of 22 iterations at 1e5
            disks, 0.8 s instead of 1.1 s a cycle at 1e6; ``benchmarks/README.md``).
        raise_on_failure: raise when ``tol`` is missed (default): :class:`ConvergenceError`,
            or :class:`SingularSystemError` when the iterate passed ``xcap`` (a mechanism
            takes up the load), each naming the particles (``dofs_per_node`` dofs a particle).
        xcap: stop once ``max |x|`` passes this (``None``: never).
        threads: run the large sparse products (CG's, and the V-cycle's residual,
            restriction and prolongation) as this many row blocks in threads
            (:class:`RowSplit`; 1: one thread). ``benchmarks/README.md`` has the measured
            effect.
        smoother: ``"auto"`` (default): ``"compiled"`` where numba imports (the ``fast``
            extra), the matrix is BSR and its block rows are at least
            :data:`.amg_kernels.AUTO_MIN_ROWS` (50,000; a smaller system keeps pyamg's
            smoother and pays no compile or cache load), else ``"pyamg"``. ``"pyamg"``:
            pyamg's block Gauss-Seidel (``presmoother``, ``postsmoother``). ``"compiled"``:
            after pyamg's setup each BSR level's smoothers become a compiled block
            Gauss-Seidel in ``smoother_threads`` threads (each thread's interior rows in
            natural order, the rows between them by colours; forward before, the exact
            reverse after: the V-cycle stays symmetric; :class:`.amg_kernels.BlockGS`),
            :class:`MissingDependencyError` without numba. With the compiled smoother the
            large BSR products (CG's, the V-cycle's residual, restriction and
            prolongation) are compiled too, in ``smoother_threads`` threads
            (:class:`.amg_kernels.BSRProduct`). 1e5 spheres: the CG phase 0.54x of
            pyamg's with an idle second core, ~0.83x without, the same iterations
            (``benchmarks/README.md``, issue 15, item 1, third pass). ``stats.info`` says
            ``compiled smoother`` when it ran.
        smoother_threads, smoother_mode: the compiled smoother's threads and how it runs
            them (:data:`.amg_kernels.MODES`).
    """

    tol: float = 1e-10
    maxiter: int = 500
    block_size: int | None = None
    near_null_space: np.ndarray | None = dataclasses.field(default=None, repr=False)
    strength: object = ("symmetric", {"theta": 0.0})
    smooth: object = ("jacobi", {"omega": 1.6, "weighting": "local"})
    max_coarse: int = 500
    improve_candidates: object = None
    presmoother: object = ("block_gauss_seidel", {"sweep": "forward"})
    postsmoother: object = ("block_gauss_seidel", {"sweep": "backward"})
    restarts: int = 3
    threads: int = 1
    raise_on_failure: bool = True
    name: str = "amg"
    xcap: float | None = None
    dofs_per_node: int = 1
    smoother: str = "auto"
    smoother_threads: int = 2
    smoother_mode: str = "prange"
    needs_matrix = True

    def _compiled_smoother(self, A: sp.spmatrix) -> bool:
        """Whether :meth:`setup` installs the compiled smoother on the hierarchy of A."""
        if self.smoother not in ("pyamg", "compiled", "auto"):
            raise OptionError(
                f"unknown smoother {self.smoother!r}: use 'pyamg', 'compiled' or 'auto'"
            )
        if self.smoother_mode not in amg_kernels.MODES:
            raise OptionError(
                f"unknown smoother_mode {self.smoother_mode!r}: use "
                + " or ".join(repr(m) for m in amg_kernels.MODES)
            )
        if self.smoother == "compiled" and not amg_kernels.available():
            raise MissingDependencyError(
                "smoother='compiled' needs numba: pip install jaxgran[fast] (or pip install "
                "numba), or use smoother='pyamg'"
            )
        bsr = A.format == "bsr" and A.blocksize[0] == A.blocksize[1] > 1
        if self.smoother == "auto":
            big = bsr and A.shape[0] // A.blocksize[0] >= amg_kernels.AUTO_MIN_ROWS
            return big and amg_kernels.available()
        return self.smoother == "compiled" and bsr

    def with_packing(self, positions: np.ndarray, dim: int) -> AMGSolver:
        """This solver with the block size and rigid-body modes of a packing."""
        k = 3 if dim == 2 else 6
        return dataclasses.replace(
            self, block_size=k, near_null_space=rigid_body_modes(np.asarray(positions))
        )

    def _matrix(self, A: sp.spmatrix) -> sp.spmatrix:
        """A as BSR with ``(block_size, block_size)`` blocks (kept as it is when it already
        is), else CSR."""
        bs = self.block_size
        if bs and A.shape[0] % bs == 0:
            if sp.issparse(A) and A.format == "bsr" and A.blocksize == (bs, bs):
                return A
            return sp.bsr_matrix(sp.csr_matrix(A), blocksize=(bs, bs))
        return sp.csr_matrix(A)

    def setup(self, A: sp.spmatrix, *, keep: bool = False, reuse=None):
        """The pyamg multilevel hierarchy of A (n, n) (CSR, or BSR with the block size).

        keep: keep each level's strength graph ``C`` and aggregation ``AggOp`` (what
        ``reuse`` needs). reuse: a hierarchy of a matrix with the same pattern (the same
        packing, other spring constants), built with ``keep=True``: its strength graphs and
        aggregates are taken as they are (pyamg's ``"predefined"``), so only the tentative
        and smoothed prolongators and the Galerkin products are recomputed."""
        pyamg = _pyamg()
        strength, aggregate = self.strength, "standard"
        lv = [] if reuse is None else reuse.levels[:-1]  # one level: nothing to reuse
        if lv:
            if getattr(lv[0], "AggOp", None) is None:
                raise ValueError("reuse= needs a hierarchy built with keep=True")
            strength = [("predefined", {"C": L.C}) for L in lv]
            aggregate = [("predefined", {"AggOp": L.AggOp}) for L in lv]
        ml = pyamg.smoothed_aggregation_solver(
            self._matrix(A),
            B=self.near_null_space,
            symmetry="hermitian",
            strength=strength,
            aggregate=aggregate,
            smooth=self.smooth,
            max_coarse=self.max_coarse,
            improve_candidates=self.improve_candidates,
            presmoother=self.presmoother,
            postsmoother=self.postsmoother,
            keep=keep or reuse is not None,
        )
        ml.coarse_solver = CoarseCholesky()
        if self._compiled_smoother(ml.levels[0].A):
            amg_kernels.install(ml, self.smoother_threads, self.smoother_mode)
        return ml

    def _cg(self, A, b, x0, ml, ex, cb, count):
        """CG preconditioned by one V-cycle, restarted from the current x while the true
        residual misses tol (CG's recursive residual drifts from it on ill-conditioned
        systems); returns (x, true relative residual, blown up)."""
        compiled = self.smoother_threads if self._compiled_smoother(A) else 0
        M = v_cycle(ml, ex, self.threads, compiled)
        Amul = _product(A, ex, self.threads, compiled)
        Aop = spla.LinearOperator(A.shape, matvec=lambda v: Amul(np.ravel(v)), dtype=A.dtype)
        bn = float(np.linalg.norm(b))
        x = np.zeros_like(b) if x0 is None else np.asarray(x0, dtype=np.float64)
        res = _rel(float(np.linalg.norm(Amul(x) - b)), bn)
        blown = False
        for _ in range(1 + self.restarts):
            left = self.maxiter - count[0]
            if res <= self.tol or left <= 0 or bn == 0.0:
                break
            try:
                x, _ = spla.cg(
                    Aop,
                    b,
                    x0=x,
                    rtol=0.0,
                    atol=self.tol * bn,
                    maxiter=left,
                    M=M,
                    callback=cb,
                )
            except _Blowup as stop:
                x, blown = stop.x, True
            res = _rel(float(np.linalg.norm(Amul(x) - b)), bn)
            if blown:
                break
        return x, res, blown

    def solve(self, op, b: np.ndarray, x0: np.ndarray | None = None, *, hierarchy=None):
        """Solve ``A x = b`` (op: a :class:`SparseOperator`), returns ``(x, SolveStats)``;
        ``hierarchy``: a :meth:`setup` of the same matrix to reuse."""
        t0 = time.perf_counter()
        A = self._matrix(op.matrix)  # BSR stays BSR: its products are as fast as CSR's
        b = np.asarray(b, dtype=np.float64)
        ml = self.setup(A) if hierarchy is None else hierarchy
        t_setup = time.perf_counter() - t0
        count = [0]
        cap = np.inf if self.xcap is None else float(self.xcap)

        def cb(xk):
            count[0] += 1
            if not np.abs(xk).max() <= cap:
                raise _Blowup(np.array(xk))

        ex = ThreadPoolExecutor(self.threads) if self.threads > 1 else None
        try:
            x, res, blown = self._cg(A, b, x0, ml, ex, cb, count)
        finally:
            if ex is not None:
                ex.shutdown()
        k = count[0]
        ok = bool(np.isfinite(res) and res <= self.tol) and not blown
        why = ""
        if blown:
            why = (
                f"AMG-CG stopped after {k} iterations: the iterate passed {cap:.3g} (a "
                "mechanism takes up the load)"
            )
        elif not ok:
            why = (
                f"AMG-CG did not reach tol={self.tol:g} in {k} iterations "
                f"(relative residual {res:.3g})"
            )
        stats = SolveStats(
            solver=self.name,
            status="converged" if ok else "failed",
            iterations=k,
            residual=res,
            wall_time=time.perf_counter() - t0,
            info=why
            or f"pyamg SA ({len(ml.levels)} levels, operator complexity "
            f"{ml.operator_complexity():.2f}, setup {t_setup:.2f} s{_smoother_note(ml)})",
            phases=(("setup", t_setup), ("cg", time.perf_counter() - t0 - t_setup)),
        )
        if not ok and self.raise_on_failure:
            kk = self.dofs_per_node
            what = "particle(s)" if kk > 1 else "dof(s)"
            if blown:
                parts = largest_entries(x, kk)
                raise SingularSystemError(
                    f"{why}, moving mostly {what} {fmt_ids(parts)}. Check the springs (ks, G) "
                    "and the supports.",
                    particles=parts,
                    kind="mechanism",
                )
            parts = largest_entries(A @ x - b, kk)
            raise ConvergenceError(
                f"{why}, largest residuals at {what} {fmt_ids(parts)}; raise maxiter, loosen "
                "tol or use solver='cholmod'/'direct'",
                iterations=k,
                residual=res,
                particles=parts if kk > 1 else (),
            )
        return x, stats


def _smoother_note(ml) -> str:
    """``", compiled smoother"`` when the hierarchy's fine level runs :class:`BlockGS`."""
    pre = getattr(ml.levels[0], "presmoother", None)
    return ", compiled smoother" if isinstance(pre, amg_kernels.BlockGS) else ""


class _Blowup(Exception):
    """Raised inside scipy's CG callback to stop at an iterate past ``xcap``."""

    def __init__(self, x: np.ndarray):
        super().__init__("iterate past xcap")
        self.x = x
