"""What a linear solve did: :class:`SolveStats` and its :class:`SolveStatus` (one result type
for every solver), plus the two small helpers every solver module shares.

A leaf module: :mod:`.solvers`, :mod:`.amg`, :mod:`.cholmod`, :mod:`.gpu` and
:mod:`.prepared` import from here, so none of them imports another for its result type (the
``solvers <-> amg/cholmod`` import cycle of issue 11 is gone).
"""

from __future__ import annotations

import dataclasses
import enum
import time

import numpy as np

from ..errors import ConvergenceError, SingularSystemError, fmt_ids

__all__ = ["SolveStats", "SolveStatus", "cg_outcome", "cg_reason", "largest_entries"]


class SolveStatus(enum.StrEnum):
    """How a solve ended. A ``str`` enum: ``SolveStatus.CONVERGED == "converged"``."""

    CONVERGED = "converged"
    FAILED = "failed"


@dataclasses.dataclass(frozen=True)
class SolveStats:
    """What a linear solve did.

    solver: ``"direct"``, ``"cholmod"``, ``"amg"``, ``"cg"``, ``"block_cg"``, ...
    status: a :class:`SolveStatus` (``"converged"`` or ``"failed"``; a plain string given
    here is converted). iterations: CG iterations (direct: the number of triangular solves,
    1 + refinements). residual: relative residual ``||A x - b|| / ||b||`` of the solved
    system (0 for b = 0). wall_time: seconds. info: a short note (ordering, factor size,
    reason for failure). phases: ``((name, seconds), ...)``;
    :func:`jaxgran.discrete.solve_discrete` records ``checks``, ``blocks``, ``pattern``,
    ``assembly``, ``factor``, ``solve`` and ``post`` (its ``wall_time`` is then the whole
    call). reused: what a :class:`jaxgran.discrete.prepared.PreparedSolver` reused
    (e.g. ``("pattern", "factor")``; empty for a fresh solve).
    """

    solver: str
    status: SolveStatus
    iterations: int
    residual: float
    wall_time: float
    info: str = ""
    phases: tuple[tuple[str, float], ...] = ()
    reused: tuple[str, ...] = ()

    def __post_init__(self):
        object.__setattr__(self, "status", SolveStatus(self.status))

    @property
    def converged(self) -> bool:
        return self.status == SolveStatus.CONVERGED

    def phase_times(self) -> dict[str, float]:
        return dict(self.phases)


def _rel(res_norm: float, b_norm: float) -> float:
    if b_norm == 0.0:
        return 0.0 if res_norm == 0.0 else float("inf")
    return float(res_norm / b_norm)


def refined_solve(fact, b: np.ndarray, tol: float, refine: int):
    """``(x, relative residual, steps)``: ``fact.solve(b)`` (``fact.A`` the factored matrix)
    followed by up to ``refine`` steps of iterative refinement while the residual is above
    ``tol`` and still falls (the direct routes' common solve)."""
    b = np.asarray(b, dtype=np.float64)
    bn = float(np.linalg.norm(b))
    A = fact.A
    x = fact.solve(b)
    res = _rel(float(np.linalg.norm(A @ x - b)), bn)
    steps = 1
    while res > tol and steps <= refine and np.isfinite(res):
        x2 = x + fact.solve(b - A @ x)
        res2 = _rel(float(np.linalg.norm(A @ x2 - b)), bn)
        steps += 1
        if not res2 < res:
            break
        x, res = x2, res2
    return x, res, steps


def largest_entries(v: np.ndarray, k: int, frac: float = 0.1) -> np.ndarray:
    """The particles (dof // k) whose dofs carry the largest entries of ``v`` (at least
    ``frac`` of the largest; all non-finite ones), sorted: who moves in a near-null vector."""
    v = np.abs(np.asarray(v, dtype=np.float64))
    bad = ~np.isfinite(v)
    top = float(v[~bad].max()) if (~bad).any() else 0.0
    sel = bad | ((v >= frac * top) & (v > 0))
    return np.unique(np.nonzero(sel)[0] // max(int(k), 1))


def cg_reason(label: str, k: int, tol: float, res: float, ok: bool, bad: bool, big: bool,
              cap: float, breakdown: str) -> str:  # fmt: skip
    """Why a CG run (``label``: "CG", "block-Jacobi CG") stopped short, or "" if it did not:
    a breakdown (``p.Ap <= breakdown``), an iterate past ``cap``, or too many iterations."""
    if bad:
        return (
            f"{label} broke down after {k} iterations: a search direction without stiffness "
            f"({breakdown}), a mechanism"
        )
    if big:
        return (
            f"{label} stopped after {k} iterations: the iterate passed {cap:.3g} (a "
            "mechanism takes up the load)"
        )
    if not ok:
        return f"{label} did not reach tol={tol:g} in {k} iterations (relative residual {res:.3g})"
    return ""


def cg_outcome(name: str, info: str, *, ok: bool, why: str, bad: bool, big: bool, k: int,
               res: float, t0: float, x, p, r, dofs_per_node: int,
               raise_on_failure: bool) -> SolveStats:  # fmt: skip
    """The :class:`SolveStats` of a CG run, or the error it ends in when it failed and
    ``raise_on_failure``: :class:`SingularSystemError` for a breakdown or a runaway iterate
    (naming the particles that move most), :class:`ConvergenceError` otherwise (naming the
    largest residuals). x, p, r: the last iterate, search direction and residual (n,)."""
    stats = SolveStats(
        solver=name,
        status="converged" if ok else "failed",
        iterations=k,
        residual=res,
        wall_time=time.perf_counter() - t0,
        info=why or info,
    )
    if ok or not raise_on_failure:
        return stats
    kk = dofs_per_node
    what = "particle(s)" if kk > 1 else "dof(s)"
    if bad or big:
        parts = largest_entries(np.asarray(p) if bad else np.asarray(x), kk)
        raise SingularSystemError(
            f"{why}, moving mostly {what} {fmt_ids(parts)}. Check the springs (ks, G) "
            "and the supports.",
            particles=parts,
            kind="mechanism",
        )
    parts = largest_entries(np.asarray(r), kk)
    raise ConvergenceError(
        f"{why}, largest residuals at {what} {fmt_ids(parts)}; raise maxiter, loosen "
        "tol or use solver='direct'",
        iterations=k,
        residual=res,
        particles=parts if kk > 1 else (),
    )
