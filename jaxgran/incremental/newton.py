"""One increment: Newton on equilibrium with contact-status iterations and a line search.

The unknowns ``x = [q, E]`` (:mod:`.system`) split into *prescribed* entries (a target value
for this increment) and *free* ones (a target load). Each Newton iteration evaluates the
return-mapped contact forces at the trial ``x`` (the contact statuses -- open, stick,
slip -- follow from the trial), assembles the consistent tangent (autodiff of the return
mapping, :func:`.contact.consistent_tangent`) and solves ``K_ff dx_f = r_f``; a backtracking
line search on ``|r|^2`` damps the step when the statuses flip. The iterations end when
the weighted unbalanced force is below ``tol`` times the load scale (the larger of the
applied loads and the internal forces, reactions included); the status is then consistent
with the forces by construction.

The factorization of ``K_ff`` is reused while the free set is the same: exact while the
tangent is unchanged entry for entry (same statuses and, in 2D, the same slip directions:
the tangent is then piecewise constant), else as the GMRES preconditioner on the current
tangent (:class:`LinearSolver`). A Newton step is solved only to a tenth of the Newton
tolerance (with unchanged statuses the next unbalance is the linear residual). Dofs without
stiffness (a particle whose contacts all opened, rotations without rotational stiffness)
are held for the iteration.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..discrete.assembly import stiffness_pattern
from ..errors import ConvergenceError, SingularSystemError, fmt_ids
from .contact import ContactState
from .lu import PardisoLUFactor, SuperLUFactor, lu_factor
from .system import System, evaluate

__all__ = ["IncrementResult", "LinearSolver", "solve_increment"]


class _Empty:
    def solve(self, b, trans=False):
        return np.zeros_like(b)


class _Restriction:
    """The free-set restriction of the tangent in the factor's dof order, kept for a free
    set: the particle block's CSR structure once, then its values by one gather from the
    data array of :func:`jaxgran.discrete.assembly.assemble`'s pattern (values only)."""

    def __init__(self, system: System, order: np.ndarray, free: np.ndarray):
        nq = system.N * system.k
        self.free = free.copy()
        self.qf = order[free[order]]
        self.ef = np.nonzero(free[nq:])[0]
        p = system.pattern
        # entry numbers (1-based: no entry is a zero to drop) through the same slicing
        tmpl = sp.csr_matrix((np.arange(1.0, p.nnz + 1.0), p.indices, p.indptr), shape=(nq, nq))
        sub = tmpl[self.qf][:, self.qf]
        sub.sort_indices()  # sorted columns (PARDISO reads them so), the entry numbers along
        self.nnz = p.nnz
        self.pos = sub.data.astype(np.int64) - 1
        self.indices, self.indptr = sub.indices, sub.indptr

    def blocks(self, out):
        """(Kqq CSR, KqE, KEq, KEE) on the free unknowns."""
        K, qf, ef = out["K"], self.qf, self.ef
        n = len(qf)
        if K.nnz == self.nnz:
            Kqq = sp.csr_matrix((K.data[self.pos], self.indices, self.indptr), shape=(n, n))
        else:  # not the kept pattern (a matrix from elsewhere): slice it
            Kqq = K[qf][:, qf].tocsr()
        return Kqq, out["KqE"][qf][:, ef], out["KEq"][np.ix_(ef, qf)], out["KEE"][np.ix_(ef, ef)]


class LinearSolver:
    """Solves ``K_ff dx_f = r_f`` on the free unknowns: the particle block by a sparse LU
    (:mod:`.lu`; ``factor``: ``"pardiso"`` MKL PARDISO, threaded, its symbolic analysis
    kept for the free set; ``"superlu"`` SuperLU in the nested-dissection order of
    :func:`jaxgran.discrete.assembly.stiffness_pattern`; ``"pardiso32"`` PARDISO in single
    precision, a preconditioner only; ``"auto"`` that for large blocks when pypardiso is
    installed, :func:`.lu.lu_factor`), the E block by a Schur complement. The
    factorization is kept while the free set holds; when
    the tangent has changed since (statuses flipped at some contacts: a low-rank change),
    the old factorization preconditions GMRES on the current tangent (restart
    ``gmres_iterations``), and a new one is made when GMRES does not reach the tolerance,
    or once the GMRES iterations since the last factorization exceed ``refactor_steps``
    (about 8 factorizations' worth: one costs 7-23 GMRES iterations on the benchmark cells;
    the next solve then starts from a new one). The rule counts iterations, not seconds: a
    clock-driven choice made two identical calls follow different solve paths, which a
    frictional increment with several equilibria amplified into different answers.

    Counters: ``factorizations``, ``solves``, ``gmres_calls``, ``gmres_steps``."""

    def __init__(
        self,
        system: System,
        gmres_iterations: int = 40,
        refactor_steps: int = 120,
        factor: str = "auto",
    ):
        self.system = system
        self.gmres_iterations = gmres_iterations
        self.refactor_steps = refactor_steps
        nd = stiffness_pattern(system.packing, ordering="nested_dissection")
        self.order = nd.dof_order
        self._restrictions = []
        self.factor = factor
        self._fact = None  # (restriction, factor tuple)
        self._refresh, self._gmres_its = False, 0
        self._handed = False  # the kept factor was handed out (kept by an adjoint tape)
        self._cache = (None, None, None)  # (out, restriction, blocks)
        self.factorizations = self.solves = self.gmres_calls = self.gmres_steps = 0

    def _restrict(self, free):
        """The kept restriction for this free set (the last few are kept: the stability
        output of :mod:`.outputs` factors on its own free set between solves)."""
        for r in self._restrictions:
            if np.array_equal(r.free, free):
                return r
        r = _Restriction(self.system, self.order, free)
        self._restrictions = [r] + self._restrictions[:2]
        return r

    def _blocks(self, out, free):
        red = self._restrict(free)
        c_out, c_red, blocks = self._cache
        if c_out is not out or c_red is not red:
            blocks = red.blocks(out)
            self._cache = (out, red, blocks)
        return red, blocks

    def _factor(self, out, free, reuse=None):
        """(qf, ef, lu, Z, S, KEq): the factor of the particle block and the Schur
        complement ``S = K_EE - K_Eq K_qq^-1 K_qE`` (e_f, e_f) of the tangent in ``out``;
        ``reuse``: a PARDISO factor of the same free set, no longer used, refactored in
        place (its symbolic analysis kept)."""
        red, (Kqq, KqE, KEq, KEE) = self._blocks(out, free)
        qf, ef = red.qf, red.ef
        if len(qf) == 0:
            lu = _Empty()
        elif isinstance(reuse, PardisoLUFactor) and reuse.n == len(qf):
            lu = reuse
            lu.refactor(Kqq)
        else:
            lu = lu_factor(Kqq, self.factor)
        if getattr(lu, "perturbed", 0):
            # PARDISO perturbed pivots below 1e-13 |K| (a near-mechanism): the exact SuperLU
            # factor in the nested-dissection order instead, as the SuperLU route does
            lu.free()
            lu = SuperLUFactor(Kqq)
        self.factorizations += 1
        Z = lu.solve(KqE) if len(ef) else np.zeros((len(qf), 0))
        S = KEE - KEq @ Z if len(ef) else None
        return qf, ef, lu, Z, S, KEq

    def _apply(self, fact, b):
        qf, ef, lu, Z, S, KEq = fact
        nq = len(qf)
        yq = lu.solve(b[:nq])
        if not len(ef):
            return yq
        try:
            xe = np.linalg.solve(S, b[nq:] - KEq @ yq)
        except np.linalg.LinAlgError as exc:
            raise SingularSystemError(
                "the Schur complement of the cell strain is singular: a mechanism of the cell",
                kind="mechanism",
            ) from exc
        return np.concatenate([yq - Z @ xe, xe])

    def _operator(self, blocks, nq, ne):
        Kqq, KqE, KEq, KEE = blocks

        def mv(v):
            v = np.ravel(v)
            if not ne:
                return Kqq @ v
            top = Kqq @ v[:nq] + KqE @ v[nq:]
            return np.concatenate([top, KEq @ v[:nq] + KEE @ v[nq:]])

        return spla.LinearOperator((nq + ne, nq + ne), matvec=mv, dtype=float)

    def _new_factor(self, out, free, red):
        old, self._fact = self._fact, None
        reuse = old[1][2] if old is not None and old[0] is red and not self._handed else None
        self._fact = (red, self._factor(out, free, reuse))
        self._gmres_its, self._refresh, self._handed = 0, False, False

    def _gmres(self, A, b, y, target):
        """GMRES from ``y`` preconditioned by the kept factor: ``(y, |b - A y|)``."""
        fact = self._fact[1]
        P = spla.LinearOperator(A.shape, matvec=lambda v: self._apply(fact, v))
        its = [0]
        y, _ = spla.gmres(A, b, x0=y, M=P, rtol=0.0, atol=target,
                          callback=lambda _: its.__setitem__(0, its[0] + 1),
                          callback_type="pr_norm", restart=self.gmres_iterations,
                          maxiter=1)  # fmt: skip
        self._gmres_its += its[0]
        self.gmres_calls += 1
        self.gmres_steps += its[0]
        return y, float(np.linalg.norm(b - A @ y))

    def solve(self, out, free, rhs, atol=None):
        """dx (size,) with ``K_ff dx_f = rhs_f``, zero elsewhere; the residual of the free
        rows at most ``atol`` (default, and at least: ``1e-12 |rhs_f|``)."""
        red, blocks = self._blocks(out, free)
        if self._fact is None or self._refresh or self._fact[0] is not red:
            self._new_factor(out, free, red)
        qf, ef = red.qf, red.ef
        nq = self.system.N * self.system.k
        b = np.concatenate([rhs[qf], rhs[nq + ef]])
        bn = max(float(np.linalg.norm(b)), 1e-300)
        target = 1e-12 * bn if atol is None else max(float(atol), 1e-12 * bn)
        y = self._apply(self._fact[1], b)
        A = self._operator(blocks, len(qf), len(ef))
        self.solves += 1
        if np.linalg.norm(b - A @ y) > target:
            y, res = self._gmres(A, b, y, target)
            # refactor for the next solve once GMRES has cost about 8 factorizations
            self._refresh = self._gmres_its > self.refactor_steps
            slack = 100.0 if atol is None else 1.0
            if res > slack * target:
                self._new_factor(out, free, red)
                y = self._apply(self._fact[1], b)
                if _single(self._fact[1]):  # a single-precision factor: a preconditioner
                    y, _ = self._gmres(A, b, y, target)
        dx = np.zeros(self.system.size)
        dx[qf] = y[: len(qf)]
        dx[nq + ef] = y[len(qf) :]
        if not np.all(np.isfinite(dx)):
            raise SingularSystemError("the tangent solve gave non-finite values: a mechanism")
        return dx

    @property
    def factorization(self):
        """The factorization kept now: an opaque handle for :meth:`solve_transposed`."""
        if self._fact is None:
            return None
        red, fact = self._fact
        self._handed = True  # not to be refactored in place from now on
        return (None, red.free, fact)

    def solve_transposed(self, out, free, rhs, factorization=None):
        """``(dy, handle)``: ``K_ff^T dy_f = rhs_f`` (the adjoint solve; ``K`` is not symmetric
        where contacts slide), dy (size,) zero elsewhere. The ``factorization`` handle (a
        :attr:`factorization` kept from an earlier solve; default the one kept now) is
        applied transposed (the LU's transposed solve, the Schur complement transposed) and,
        when
        the tangent has changed since it was made, preconditions GMRES on ``K_ff^T``; a new
        one is made when its free set differs or GMRES does not reach 1e-10. ``handle``: the
        factorization used (for the next call)."""
        key = self.factorization if factorization is None else factorization
        if key is None or not np.array_equal(key[1], free):
            key = (None, free.copy(), self._factor(out, free))
        qf, ef = key[2][:2]
        nq = self.system.N * self.system.k
        b = np.concatenate([rhs[qf], rhs[nq + ef]])
        bn = max(float(np.linalg.norm(b)), 1e-300)
        y = _apply_transposed(key[2], b)
        At = _transposed_operator(out, qf, ef)

        def gmres(y, fact):
            P = spla.LinearOperator(At.shape, matvec=lambda v: _apply_transposed(fact, v))
            return spla.gmres(At, b, x0=y, M=P, rtol=1e-12, atol=0.0,
                              restart=self.gmres_iterations, maxiter=1)[0]  # fmt: skip

        if np.linalg.norm(b - At @ y) > 1e-12 * bn:
            y = gmres(y, key[2])
            if np.linalg.norm(b - At @ y) > 1e-10 * bn:
                key = (None, free.copy(), self._factor(out, free))
                y = _apply_transposed(key[2], b)
                if _single(key[2]):  # a single-precision factor is a preconditioner only
                    y = gmres(y, key[2])
        dy = np.zeros(self.system.size)
        dy[qf] = y[: len(qf)]
        dy[nq + ef] = y[len(qf) :]
        if not np.all(np.isfinite(dy)):
            raise SingularSystemError("the transposed tangent solve gave non-finite values")
        return dy, key


def _single(fact) -> bool:
    """Whether a factorization tuple's LU is single precision (a preconditioner only)."""
    return getattr(fact[2], "dtype", np.float64) != np.float64


def _apply_transposed(fact, b):
    """``K0_ff^{-T} b`` for a factorization ``(qf, ef, lu, Z, S, KEq)`` of
    ``K0 = [[Kqq, KqE], [KEq, KEE]]`` (``Z = Kqq^-1 KqE``, ``S = KEE - KEq Z``):
    ``y_E = S^-T (b_E - Z^T b_q)``, ``y_q = Kqq^-T (b_q - KEq^T y_E)``."""
    qf, ef, lu, Z, S, KEq = fact
    nq = len(qf)

    def solve_t(v):
        return lu.solve(v, trans=True)

    if not len(ef):
        return solve_t(b[:nq])
    ye = np.linalg.solve(S.T, b[nq:] - Z.T @ b[:nq])
    return np.concatenate([solve_t(b[:nq] - KEq.T @ ye), ye])


def _transposed_operator(out, qf, ef):
    Kqq = out["K"][qf][:, qf].T.tocsr()
    KqE = out["KqE"][qf][:, ef]
    KEq = out["KEq"][np.ix_(ef, qf)]
    KEE = out["KEE"][np.ix_(ef, ef)]
    nq = len(qf)

    def mv(v):
        v = np.ravel(v)
        top = Kqq @ v[:nq] + KEq.T @ v[nq:]
        return np.concatenate([top, KqE.T @ v[:nq] + KEE.T @ v[nq:]]) if len(ef) else top

    n = nq + len(ef)
    return spla.LinearOperator((n, n), matvec=mv, dtype=float)


@dataclasses.dataclass
class IncrementResult:
    """A converged increment: ``x`` (size,), the evaluation ``out`` at it (forces, tangent,
    statuses), the new contact ``state``, Newton ``iterations``, the relative unbalance."""

    x: np.ndarray
    out: dict
    state: ContactState
    iterations: int
    unbalance: float


def _frozen(out, system: System, prescribed):
    """Dofs with no stiffness (zero diagonal relative to the largest)."""
    K = out["K"]
    diag = np.abs(K.diagonal())
    w = system.weights()[: system.N * system.k]
    dscale = diag * w * w
    frozen = np.zeros(system.size, bool)
    frozen[: len(diag)] = dscale <= 1e-12 * max(dscale.max(initial=0.0), 1e-300)
    return frozen & ~prescribed


def _unbalance(out, system, prescribed, F_target, w):
    """The unbalanced force r (size,), its weighted norm relative to the load scale, and
    the load scale."""
    r = F_target - out["F"]
    r[prescribed] = 0.0
    scale = max(np.linalg.norm(w * out["F"]), np.linalg.norm(w * np.where(prescribed, 0, F_target)))
    scale = max(scale, 1e-300)
    return r, np.linalg.norm(w * r) / scale, scale


def _flipping(history):
    """Contacts whose status changed at least twice over the iterations."""
    if len(history) < 3:
        return np.zeros(0, np.int64)
    h = np.stack(history)
    changes = np.sum(h[1:] != h[:-1], axis=0)
    return np.nonzero(changes >= 2)[0]


def solve_increment(
    system: System,
    law,
    state: ContactState,
    x_prev: np.ndarray,
    prescribed: np.ndarray,
    x_target: np.ndarray,
    F_target: np.ndarray,
    *,
    tol: float = 1e-11,
    maxiter: int = 60,
    linear: LinearSolver | None = None,
    label: str = "increment",
    guess: np.ndarray | None = None,
) -> IncrementResult:
    """Newton with status iterations and line search for one increment (module docstring).

    prescribed (size,) bool; x_target (size,) the values of the prescribed entries;
    F_target (size,) the loads on the free entries; ``guess`` a first iterate of the free
    entries (default ``x_prev``). Raises :class:`ConvergenceError`
    naming ``label``, the unbalanced force and the contacts that keep flipping."""
    linear = LinearSolver(system) if linear is None else linear
    w = system.weights()
    x = np.where(prescribed, x_target, x_prev if guess is None else guess)
    out = evaluate(system, law, state, x - x_prev)
    history = [out["status"]]
    r, rel, scale = _unbalance(out, system, prescribed, F_target, w)
    wmax = float(np.max(w))
    for it in range(maxiter):
        if rel <= tol:
            new = ContactState(
                z=np.asarray(state.z) + out["dz"],
                f=out["f"],
                m=out["m"],
                fn0=state.fn0,
                gap=state.gap,
            )
            return IncrementResult(x=x, out=out, state=new, iterations=it, unbalance=rel)
        free = ~prescribed & ~_frozen(out, system, prescribed)
        # the step only needs the accuracy of the Newton test: with unchanged statuses the
        # next unbalance is the linear residual, here a tenth of the tolerance
        dx = linear.solve(out, free, np.where(free, r, 0.0), atol=0.1 * tol * scale / wmax)
        phi0 = rel
        best = None
        alpha = 1.0
        for _ in range(8):
            xt = x + alpha * dx
            ot = evaluate(system, law, state, xt - x_prev)
            rt, relt, st = _unbalance(ot, system, prescribed, F_target, w)
            if best is None or relt < best[3]:
                best = (xt, ot, rt, relt, st)
            if relt <= (1.0 - 1e-4 * alpha) * phi0:
                break
            alpha *= 0.5
        x, out, r, rel, scale = best
        history.append(out["status"])
    flips = _flipping(history)
    worst = np.argsort(-np.abs(w * r))[:5]
    parts = sorted({int(i) // system.k for i in worst if i < system.N * system.k})
    raise ConvergenceError(
        f"{label}: Newton did not converge in {maxiter} iterations; unbalanced force "
        f"{rel:.3g} of the load scale (tolerance {tol:g}); contacts that keep flipping "
        f"status: {fmt_ids(flips) if len(flips) else 'none'}",
        iterations=maxiter,
        residual=float(rel),
        particles=parts,
    )


def tangent_at(system: System, law, state: ContactState, dx=None) -> dict:
    """The evaluation (forces, consistent tangent) at increment ``dx`` from ``state``."""
    return evaluate(system, law, state, np.zeros(system.size) if dx is None else dx)


def full_free_matrix(out, free) -> sp.csr_matrix:
    """The tangent restricted to the free unknowns, one sparse matrix (small systems)."""
    K = sp.bmat(
        [[out["K"], sp.csr_matrix(out["KqE"])], [sp.csr_matrix(out["KEq"]), out["KEE"]]]
        if out["KEE"].size
        else [[out["K"]]]
    ).tocsr()
    idx = np.nonzero(free)[0]
    return K[idx][:, idx]
