"""Sparse Cholesky with CHOLMOD through ``cholespy`` (optional: ``jaxgran[cholmod]``).

:class:`CholmodSolver` factors the full symmetric positive definite matrix (CHOLMOD picks
its own fill-reducing ordering and a supernodal factorization) and solves, with iterative
refinement while the relative residual is above ``tol``.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import scipy.sparse as sp

from ..errors import MissingDependencyError, SingularSystemError
from .stats import SolveStats, refined_solve

__all__ = ["CholmodFactorization", "CholmodSolver", "factored_solve"]


def _cholespy():
    try:
        import cholespy
    except ImportError as exc:
        raise MissingDependencyError(
            "solver='cholmod' needs cholespy: pip install jaxgran[cholmod] "
            "(or pip install cholespy)"
        ) from exc
    return cholespy


class CholmodFactorization:
    """``A = L L^T`` of a sparse SPD matrix A (n, n) by CHOLMOD (cholespy)."""

    def __init__(self, A: sp.spmatrix):
        cholespy = _cholespy()
        A = sp.csr_matrix(A)
        A.sort_indices()
        self.A = A
        try:
            self.chol = cholespy.CholeskySolverD(
                A.shape[0],
                np.ascontiguousarray(A.indptr, dtype=np.int32),
                np.ascontiguousarray(A.indices, dtype=np.int32),
                np.ascontiguousarray(A.data, dtype=np.float64),
                cholespy.MatrixType.CSR,
            )
        except (ValueError, RuntimeError) as exc:  # not positive definite
            raise SingularSystemError(
                f"CHOLMOD could not factor the matrix ({exc}): it is not positive definite "
                "(a mechanism or missing supports?)",
                kind="mechanism",
            ) from exc

    def solve(self, b: np.ndarray) -> np.ndarray:
        """Solve ``A x = b``, b (n,) or (n, m)."""
        b = np.ascontiguousarray(b, dtype=np.float64)
        x = np.empty_like(b)
        self.chol.solve(b, x)
        return x


@dataclasses.dataclass(frozen=True)
class CholmodSolver:
    """Sparse Cholesky (CHOLMOD via cholespy) for SPD matrices, CPU.

    Args:
        refine: at most this many steps of iterative refinement while the relative
            residual is above ``tol`` (refinement does not make the solve fail).
        tol: the residual below which refinement stops.
    """

    refine: int = 2
    tol: float = 1e-12
    name: str = "cholmod"
    needs_matrix = True

    def factor(self, A: sp.spmatrix) -> CholmodFactorization:
        return CholmodFactorization(A)

    def solve(self, op, b: np.ndarray, *, factorization: CholmodFactorization | None = None):
        """Factor (unless ``factorization`` of the same matrix is given) and solve ``A x = b``
        (op: a :class:`SparseOperator`)."""
        return factored_solve(self, op, b, factorization, lambda fact: "CHOLMOD (cholespy)")


def factored_solve(solver, op, b: np.ndarray, factorization, info) -> tuple[np.ndarray, SolveStats]:
    """The sparse Cholesky routes' ``solve``: ``solver.factor(op.matrix)`` (unless
    ``factorization`` is given), :func:`refined_solve` to ``solver.tol`` in at most
    ``solver.refine`` steps, and its :class:`SolveStats` (``info(fact)`` its info line)."""
    t0 = time.perf_counter()
    fact = solver.factor(op.matrix) if factorization is None else factorization
    t_factor = time.perf_counter() - t0
    x, res, steps = refined_solve(fact, b, solver.tol, solver.refine)
    return x, SolveStats(
        solver=solver.name,
        status="converged" if np.isfinite(res) else "failed",
        iterations=steps,
        residual=res,
        wall_time=time.perf_counter() - t0,
        info=info(fact),
        phases=(("factor", t_factor), ("solve", time.perf_counter() - t0 - t_factor)),
    )
