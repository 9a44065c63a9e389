"""A Newton tail for the periodic harmonic jammer (``jam(method="newton")``).

Shapes: N particles, M contacts (overlapping listed pairs), d dimensions; positions and
forces by components (d, N), as :mod:`jaxgran.packings.periodic_fire` holds them. numpy/scipy
only (an edge of the library).

FIRE's tail is slow: about half of its steps at 1e5 disks come after the largest force is
already below 1e-4, where the contact network barely changes and the energy is nearly
quadratic. From such a state :func:`newton_tail` takes Levenberg-Marquardt-damped Newton
steps on the exact sparse Hessian of the harmonic energy. For one contact (separation D
from i to j, r = |D|, n = D / r, overlap h = sigma - r > 0, ``U = k/2 h^2``) the Hessian
over D is::

    K = U''(r) n n^T + (U'(r) / r)(I - n n^T) = k n n^T - (k h / r)(I - n n^T)

(the transverse part is negative for a repulsive force), entering the pair's four d x d
blocks as ``[[K, -K], [-K, K]]``. The rattlers (particles left with fewer than d + 1
contacts by iterative removal, as :mod:`jaxgran.packings.rattlers` does) have no stable
exact Hessian: on the contacts touching them only the positive part ``k n n^T`` is kept
(a Gauss-Newton block, which moves a one-contact rattler straight out of its overlap). The
global translation (and any other floppy mode) is handled by the shift ``lam kbar I``
(kbar the mean contact stiffness), adaptive: a failed Cholesky factorization (not positive
definite) or a step that does not decrease the norm of the forces multiplies lam by 10 and
the step is retried; an accepted one divides it by 10. The contacts are found again at
every iteration (pairs cross r = sigma; the neighbour list rebuilds itself). The cost is
kept down three ways: CHOLMOD's symbolic analysis is done once on a pattern holding the
contacts and the nearly touching listed pairs (:class:`_Pattern`) and kept while the
contacts stay in it; a factor is reused for chord steps while they cut the forces 10x, and
past that preconditions conjugate gradients on the current Hessian (an inexact Newton
step) before a new factorization; the solves run on one BLAS thread. The merit is
the Euclidean norm of all forces (an energy line search stalls below ~1e-8: the energy's
change is then under its own round-off). Returns whether every particle's force is below
the tolerance; the caller falls back to FIRE if not, so the result is always FIRE's
criterion met.
"""

from __future__ import annotations

import contextlib
import dataclasses

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..errors import OptionError
from .periodic_fire import fire
from .rattlers import rattler_mask

__all__ = ["NewtonStats", "contact_hessian", "fire_newton", "newton_tail"]


@dataclasses.dataclass
class NewtonStats:
    """What :func:`newton_tail` did: accepted Newton ``iterations``, ``factorizations``
    (failed ones included), ``evaluations`` of the forces, the final ``lam``, the largest
    per-particle force norm ``max_force`` at the end, the tails tried (``attempts``, by
    :func:`fire_newton`) and the steps on the Gauss-Newton matrix (``gauss_newton``: the
    shifted Hessian would not factor), CHOLMOD's symbolic ``analyses`` (kept while the
    contacts stay in the analysed pattern), the ``inexact`` steps (conjugate gradients
    on the current Hessian, preconditioned by the last factor) and their ``cg``
    iterations; ``diverged``: the tail gave up because the forces grew (``rise``)."""

    iterations: int = 0
    factorizations: int = 0
    evaluations: int = 0
    lam: float = 0.0
    max_force: float = float("inf")
    attempts: int = 0
    gauss_newton: int = 0
    analyses: int = 0
    cg: int = 0
    inexact: int = 0
    diverged: bool = False


_TRANSVERSE = ("all", "backbone", "none")
_ORDERINGS = ("amd", "metis", "nesdis")
_SUMMED = (
    "iterations",
    "factorizations",
    "evaluations",
    "gauss_newton",
    "analyses",
    "cg",
    "inexact",
)


def contact_hessian(
    system, X: np.ndarray, transverse: str = "backbone"
) -> tuple[sp.csc_matrix, float]:
    """The Hessian (dN, dN) of ``system``'s energy (a
    :class:`~jaxgran.packings.periodic_fire.PeriodicHarmonic`) at X (d, N), degrees of
    freedom numbered ``d i + a`` (X.T.ravel()'s order: a particle's together), and the mean contact stiffness kbar.

    ``transverse``: where the transverse part ``-(k h / r)(I - n n^T)`` is kept: ``"all"``
    (the exact Hessian), ``"backbone"`` (not on contacts touching a rattler, a particle
    with fewer than d + 1 contacts by iterative removal, or a particle whose own diagonal
    block is indefinite: the module doc), ``"none"`` (the
    Gauss-Newton matrix, sum of ``k n n^T``, positive semi-definite)."""
    i, j, K, kbar = _contact_blocks(system, X, transverse)
    d, n = X.shape
    rows, cols, vals = [], [], []
    for a in range(d):
        for b in range(d):
            ia, ib, ja, jb = d * i + a, d * i + b, d * j + a, d * j + b
            rows += [ia, ja, ia, ja]
            cols += [ib, jb, jb, ib]
            vals += [K[a, b], K[a, b], -K[a, b], -K[a, b]]
    H = sp.csc_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(d * n, d * n)
    )
    return H, kbar


def _contact_blocks(system, X: np.ndarray, transverse: str):
    """The touching pairs i, j (M,) at X (d, N), their Hessian blocks K (d, d, M) over the
    separation (:func:`contact_hessian`'s ``transverse``) and the mean contact stiffness."""
    if transverse not in _TRANSVERSE:
        raise OptionError(
            f"transverse must be one of {', '.join(map(repr, _TRANSVERSE))}, got {transverse!r}"
        )
    d, n = X.shape
    D, dist, h = system._geometry(X)
    on = h > 0
    i, j, k = system.i[on], system.j[on], system.k[on]
    Dn, r, h = D[:, on] / dist[on], dist[on], h[on]
    t = -k * h / r  # the transverse stiffness U'/r
    if transverse == "none":
        t = np.zeros_like(t)
    elif transverse == "backbone":
        removed, _ = rattler_mask(np.stack([i, j], axis=1), n, d + 1)
        removed |= _unstable(i, j, k, t, Dn, n)
        t = np.where(removed[i] | removed[j], 0.0, t)
    K = (k - t) * Dn[:, None] * Dn[None, :] + t * np.eye(d)[:, :, None]
    return i, j, K, float(k.mean()) if len(k) else float(system.eps)


def _unstable(i, j, k, t, Dn, n: int) -> np.ndarray:
    """Which particles (N,) bool a fixed neighbourhood would not hold: the exact diagonal
    block ``sum_c K_c`` (d, d) of the particle has a negative eigenvalue (e.g. three
    contacts on one side, whose transverse parts win: the state is a saddle there, the
    particle rolls off). Contacts i, j (M,), stiffness k and transverse t (M,), normals
    Dn (d, M)."""
    d = Dn.shape[0]
    blocks = np.zeros((n, d, d))
    for a in range(d):
        for b in range(d):
            K = (k - t) * Dn[a] * Dn[b] + (t if a == b else 0.0)
            blocks[:, a, b] = np.bincount(i, K, n) + np.bincount(j, K, n)
    return np.linalg.eigvalsh(blocks)[:, 0] < 0.0


class _Pattern:
    """A fixed sparsity pattern of the Hessian's lower triangle and CHOLMOD's symbolic
    analysis of it, kept between Newton steps (one per :func:`newton_tail` call, no module
    state). The pattern holds every listed pair whose surface gap is below ``near`` times
    its contact distance at the time of the analysis (explicit zeros for those not
    touching) and the diagonal: a later step reuses the analysis while its contacts are
    all in it, else the pattern is made again (:meth:`assemble`). ``ordering``: CHOLMOD's
    (``benchmarks/README.md``, jamming)."""

    def __init__(self, system, X: np.ndarray, near: float, ordering: str):
        from sksparse import cholmod

        d, n = X.shape
        D, dist, h = system._geometry(X)
        keep = dist - system.sig < near * system.sig
        i, j = system.i[keep], system.j[keep]
        self.keys = np.sort(np.minimum(i, j) * n + np.maximum(i, j))
        a, b = self.keys // n, self.keys % n  # a < b
        # the lower triangle's entries of each pair's blocks: (b, a) off-diagonal blocks in
        # full, the (a, a) and (b, b) blocks' lower parts; then the diagonal (all dofs)
        rows, cols = [], []
        for p in range(d):
            for q in range(d):
                rows.append(d * b + p)
                cols.append(d * a + q)
        lower = [(p, q) for p in range(d) for q in range(d) if p >= q]
        for p, q in lower:
            rows += [d * a + p, d * b + p]
            cols += [d * a + q, d * b + q]
        rows.append(np.arange(d * n))
        cols.append(np.arange(d * n))
        rows, cols = np.concatenate(rows), np.concatenate(cols)
        unique, self.index = np.unique(cols * (d * n) + rows, return_inverse=True)
        self.nnz = len(unique)
        indptr = np.searchsorted(unique // (d * n), np.arange(d * n + 1))
        self.A = sp.csc_matrix((np.zeros(self.nnz), unique % (d * n), indptr), shape=(d * n, d * n))
        self.n, self.d, self.pairs = n, d, len(self.keys)
        self.factor = cholmod.analyze(self.A, mode="supernodal", ordering_method=ordering)

    def slots(self, i: np.ndarray, j: np.ndarray):
        """Each contact's (i, j (M,)) pair in the pattern (M,), or None if one is not."""
        key = np.minimum(i, j) * self.n + np.maximum(i, j)
        at = np.minimum(np.searchsorted(self.keys, key), len(self.keys) - 1)
        return at if np.array_equal(self.keys[at], key) else None

    def assemble(self, i, j, K, at) -> sp.csc_matrix:
        """The lower triangle (in the pattern) of the Hessian of contacts i, j (M,) with
        blocks K (d, d, M) in the pattern's pairs ``at`` (:meth:`slots`)."""
        d, m = self.d, self.pairs
        blocks = np.zeros((d, d, m))  # K is even in the normal: either order of i, j
        blocks[:, :, at] = K
        lower = [blocks[p, q] for p in range(d) for q in range(d) if p >= q]
        vals = np.concatenate(
            [-blocks.reshape(d * d, m).ravel()]
            + [np.concatenate([v, v]) for v in lower]
            + [np.zeros(d * self.n)]
        )
        self.A.data = np.bincount(self.index, weights=vals, minlength=self.nnz)
        return self.A


def _factor(A: sp.csc_matrix):
    """A solve function of the symmetric A, or None if A is not positive definite: CHOLMOD
    through scikit-sparse (AMD ordering; 2.2 s against cholespy's 3.8 s at 2e5 unknowns,
    ``benchmarks/README.md``) or cholespy, whichever is installed; else SuperLU, which
    cannot tell, so the line search alone guards the step."""
    try:
        from sksparse import cholmod
    except ImportError:
        return _factor_cholespy(A)
    try:
        # supernodal: a simplicial LDL^T would factor an indefinite A without a word
        return cholmod.cholesky(sp.csc_matrix(A), ordering_method="amd", mode="supernodal")
    except cholmod.CholmodNotPositiveDefiniteError:
        return None


def _factor_cholespy(A: sp.csc_matrix):
    """:func:`_factor` by cholespy, or SuperLU without it."""
    try:
        import cholespy
    except ImportError:
        try:
            return spla.factorized(sp.csc_matrix(A))
        except RuntimeError:  # exactly singular
            return None
    A = sp.csr_matrix(A)
    A.sort_indices()
    try:
        chol = cholespy.CholeskySolverD(
            A.shape[0],
            np.ascontiguousarray(A.indptr, dtype=np.int32),
            np.ascontiguousarray(A.indices, dtype=np.int32),
            np.ascontiguousarray(A.data, dtype=np.float64),
            cholespy.MatrixType.CSR,
        )
    except (ValueError, RuntimeError):  # not positive definite
        return None

    def solve(b: np.ndarray) -> np.ndarray:
        x = np.empty_like(b)
        chol.solve(np.ascontiguousarray(b), x)
        return x

    return solve


def _norms(F: np.ndarray) -> np.ndarray:
    """Per-particle Euclidean norms (N,) of forces F (d, N)."""
    return np.sqrt(np.einsum("an,an->n", F, F))


def _line_search(system, X, F, p, tries: int = 8):
    """The energy's minimum along the step p (d, N) from X (d, N), forces F, by its
    derivative ``phi'(a) = -F(X + a p) . p`` (exact where the energy's own change is under
    its round-off): a = 1 if phi'(1) <= 0, else regula falsi on phi' in (0, 1) until
    |phi'| < phi'(0) / 5; then halved while the energy rose by more than its round-off (phi
    need not be convex). Returns (X, F, evaluations), or None if p is not a descent
    direction."""
    g0 = -float(np.einsum("an,an->", F, p))
    if not g0 < 0:
        return None
    lo, g_lo, hi, a = 0.0, g0, 1.0, 1.0
    F1 = system.forces(X + p)
    g_hi = -float(np.einsum("an,an->", F1, p))
    evaluations = 1
    for _ in range(tries if g_hi > 0 else 0):
        a = lo - g_lo * (hi - lo) / (g_hi - g_lo)
        F1 = system.forces(X + a * p)
        evaluations += 1
        g = -float(np.einsum("an,an->", F1, p))
        if abs(g) < -0.2 * g0:
            break
        if g < 0:
            lo, g_lo = a, g
        else:
            hi, g_hi = a, g
    e0 = system.energy(X)
    for _ in range(tries):
        if system.energy(X + a * p) <= e0 + 1e-12 * abs(e0):
            break
        a *= 0.5
        F1 = None
    if F1 is None:
        F1 = system.forces(X + a * p)
        evaluations += 1
    return X + a * p, F1, evaluations


def _shifted_factor(system, X, stats: NewtonStats, retries: int, cache: dict):
    """A solve of ``H + lam kbar I`` (:func:`contact_hessian` at X, rattlers' transverse
    parts dropped) with the smallest lam >= stats.lam (times 100 a try) that factors; after
    ``retries`` failed tries, of the Gauss-Newton matrix (always positive definite with the
    shift) with the first lam. Returns (solve, Gauss-Newton or not). With scikit-sparse,
    CHOLMOD's analysis is kept in ``cache`` (:class:`_Pattern`, ``cache["near"]`` and
    ``cache["ordering"]``) while the contacts stay in its pattern."""
    try:
        from sksparse import cholmod
    except ImportError:
        cholmod = None
    if cholmod is None or cache.get("near") is None:
        return _shifted_factor_fresh(system, X, stats, retries)
    i, j, K, kbar = _contact_blocks(system, X, "backbone")
    pattern = cache.get("pattern")
    at = None if pattern is None else pattern.slots(i, j)
    if at is None:
        pattern = cache["pattern"] = _Pattern(system, X, cache["near"], cache["ordering"])
        stats.analyses += 1
        at = pattern.slots(i, j)
    A = pattern.assemble(i, j, K, at)
    for _ in range(retries):
        stats.factorizations += 1
        try:
            pattern.factor.cholesky_inplace(A, beta=stats.lam * kbar)
            return pattern.factor, False
        except cholmod.CholmodNotPositiveDefiniteError:
            stats.lam *= 100.0
    stats.lam /= 100.0**retries
    stats.gauss_newton += 1
    i, j, K, kbar = _contact_blocks(system, X, "none")
    stats.factorizations += 1
    try:
        pattern.factor.cholesky_inplace(pattern.assemble(i, j, K, at), beta=stats.lam * kbar)
    except cholmod.CholmodNotPositiveDefiniteError:
        return None, True
    return pattern.factor, True


def _inexact_step(system, X, F, precond, stats: NewtonStats, cache: dict, eta, maxiter):
    """An inexact Newton step (d, N): conjugate gradients on the current shifted Hessian
    (:func:`_shifted_factor`'s, assembled in ``cache``'s pattern) preconditioned by the
    solve ``precond`` of an earlier one, to a residual below ``eta`` times the forces';
    None if a contact left the pattern, the curvature along a direction is not positive
    or ``maxiter`` iterations do not get there (then the caller factors afresh)."""
    pattern = cache.get("pattern")
    i, j, K, kbar = _contact_blocks(system, X, "backbone")
    at = pattern.slots(i, j)
    if at is None:
        return None
    A = pattern.assemble(i, j, K, at)
    diag = A.diagonal() - stats.lam * kbar
    At = A.T.tocsr()

    def matvec(v):
        return A @ v + At @ v - diag * v

    with _one_thread():
        return _pcg(matvec, precond, F.T.ravel(), eta, maxiter, stats, X.T.shape)


def _one_thread():
    """A context with BLAS and OpenMP on one thread (threadpoolctl, when installed): CHOLMOD's
    triangular solves of one right-hand side gain nothing from threads and, on a loaded
    machine, lose ~4x to them (``benchmarks/README.md``, jamming)."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        return contextlib.nullcontext()
    return threadpool_limits(1)


def _pcg(matvec, precond, b, eta, maxiter, stats: NewtonStats, shape):
    """Preconditioned conjugate gradients for matvec(x) = b (:func:`_inexact_step`): x
    reshaped to ``shape`` and transposed, or None."""
    x, r = np.zeros_like(b), b.copy()
    z = precond(r)
    q, rz, bound = z.copy(), float(r @ z), (eta * float(np.linalg.norm(b))) ** 2
    for _ in range(maxiter):
        stats.cg += 1
        Aq = matvec(q)
        curvature = float(q @ Aq)
        if not curvature > 0:
            return None
        alpha = rz / curvature
        x += alpha * q
        r -= alpha * Aq
        if float(r @ r) < bound:
            stats.inexact += 1
            return x.reshape(shape).T
        z = precond(r)
        rz, rz_old = float(r @ z), rz
        q = z + (rz / rz_old) * q
    return None


def _shifted_factor_fresh(system, X, stats: NewtonStats, retries: int):
    """:func:`_shifted_factor` analysing every matrix afresh (without scikit-sparse)."""
    H, kbar = contact_hessian(system, X)
    eye = sp.identity(H.shape[0], format="csc")
    for _ in range(retries):
        solve = _factor(H + eye * (stats.lam * kbar))
        stats.factorizations += 1
        if solve is not None:
            return solve, False
        stats.lam *= 100.0
    stats.lam /= 100.0**retries
    stats.gauss_newton += 1
    H, kbar = contact_hessian(system, X, "none")
    stats.factorizations += 1
    return _factor(H + eye * (stats.lam * kbar)), True


def newton_tail(
    system,
    X: np.ndarray,
    *,
    ftol: float,
    max_iterations: int = 30,
    lam: float = 1e-8,
    max_retries: int = 4,
    refactor_ratio: float = 0.1,
    stall: int = 8,
    max_move: float | None = None,
    near: float | None = 0.05,
    ordering: str = "amd",
    cg_iterations: int = 10,
    cg_tolerance: float = 1e-3,
    rise: float = 10.0,
) -> tuple[np.ndarray, np.ndarray, bool, NewtonStats]:
    """Levenberg-Marquardt-shifted Newton with an energy line search on X (d, N) (the
    module doc) until every particle's force norm is below ``ftol``, at most
    ``max_iterations`` steps. ``lam``: the first shift, relative to the mean contact
    stiffness (raised 100x while the matrix does not factor, ``max_retries`` tries: past
    that the state is too far from a minimum and the tail gives up). A
    factorization is reused while each step cuts the norm of the forces by
    ``refactor_ratio`` or better (a chord step costs a solve, not a factorization). The
    tail gives up when ``stall`` steps in a row have not cut the largest force 10x (the
    state is not yet in a minimum's basin: FIRE's job). A particle's step is cut to
    ``max_move`` (default a tenth of the mean radius): a nearly floppy particle (three
    contacts almost in line) has a near-zero mode, along which the Newton step would throw
    it across its neighbours. With scikit-sparse installed, CHOLMOD's symbolic analysis
    (``ordering``: "amd", "metis", "nesdis") is done once on a pattern holding the contacts
    and the listed pairs with a gap below ``near`` times their contact distance, and kept
    while the contacts stay in it (``near=None``: every matrix analysed afresh); where
    the chord step would not do, conjugate gradients preconditioned by the last factor
    first try, at most ``cg_iterations``, for a step whose residual is below
    ``cg_tolerance`` times the forces' (an inexact Newton step, a solve and a product an
    iteration, not a factorization; 0: off).

    The tail also gives up when the largest force ends two steps in a row above ``rise``
    times the least reached (the steps lower the energy but lead away from the minimum: a
    rearrangement, which FIRE does better; seen at 5e4 disks, ``benchmarks/README.md``;
    one such step is common on the way to a minimum).

    Returns (X, forces (d, N), converged, :class:`NewtonStats`): the state reached (if not
    converged, the one with the least largest force), its energy never above the
    input's."""
    if not (max_iterations >= 1 and max_retries >= 1 and stall >= 1 and lam > 0 and ftol > 0):
        raise OptionError(
            "newton_tail needs max_iterations >= 1, max_retries >= 1, stall >= 1, lam > 0 and "
            f"ftol > 0, got {max_iterations}, {max_retries}, {stall}, {lam}, {ftol}"
        )
    if not 0 < refactor_ratio < 1:
        raise OptionError(f"refactor_ratio must be in (0, 1), got {refactor_ratio}")
    if ordering not in _ORDERINGS:
        raise OptionError(
            f"ordering must be one of {', '.join(map(repr, _ORDERINGS))}, got {ordering!r}"
        )
    if near is not None and not near >= 0:
        raise OptionError(f"near must be >= 0 or None, got {near}")
    stats = NewtonStats(lam=float(lam))
    max_move = 0.1 * float(np.mean(system.rad)) if max_move is None else float(max_move)
    X = X.copy()
    F = system.forces(X)
    stats.evaluations += 1
    solve, precond, fresh = None, None, False
    cache = {"near": near, "ordering": ordering}
    mark, since = float(_norms(F).max()), 0  # a stall: no 10x drop in ``stall`` steps
    best, above = (mark, X, F), 0
    for _ in range(max_iterations):
        stats.max_force = float(_norms(F).max())
        if stats.max_force < ftol:
            return X, F, True, stats
        if stats.max_force < best[0]:
            best = (stats.max_force, X, F)
        above = above + 1 if stats.max_force > rise * best[0] else 0
        if above >= 2:  # leaving the minimum's basin: FIRE's job
            stats.diverged = True
            break
        if stats.max_force < 0.1 * mark:
            mark, since = stats.max_force, 0
        elif since >= stall:
            break
        since += 1
        p = None
        if solve is None and precond is not None and cg_iterations:
            p = _inexact_step(system, X, F, precond, stats, cache, cg_tolerance, cg_iterations)
            gauss_newton = fresh = False
        if p is None:
            if solve is None:
                solve, gauss_newton = _shifted_factor(system, X, stats, max_retries, cache)
                if solve is None:
                    break
                fresh = True
                precond = solve if cache.get("pattern") is not None else None
            with _one_thread():
                p = solve(F.T.ravel()).reshape(X.T.shape).T
        p *= np.minimum(1.0, max_move / np.maximum(_norms(p), 1e-300))  # soft modes' jumps
        step = _line_search(system, X, F, p)
        if step is None:  # not a descent direction: refactor, or give up on a fresh one
            if fresh:
                break
            solve = precond = None
            continue
        norm0 = float(np.einsum("an,an->", F, F))
        X, F, evaluations = step
        stats.evaluations += evaluations
        stats.iterations += 1
        stats.lam = max(stats.lam / 100.0, lam)  # back towards Newton after a success
        if gauss_newton or float(np.einsum("an,an->", F, F)) > refactor_ratio**2 * norm0:
            solve = None
        fresh = False
    last = float(_norms(F).max())
    stats.max_force, X, F = (last, X, F) if last < best[0] else best
    return X, F, bool(stats.max_force < ftol), stats


def fire_newton(
    system,
    X: np.ndarray,
    *,
    ftol: float,
    switch: float,
    max_steps: int,
    workers=None,
    rounds: int = 4,
) -> tuple[np.ndarray, np.ndarray, int, NewtonStats]:
    """FIRE (:func:`jaxgran.packings.periodic_fire.fire`, ``workers`` as there) on X (d, N)
    until every force norm is below ``switch``, then :func:`newton_tail` to ``ftol``; if
    the tail does not converge, FIRE again from where it stopped to a tolerance 100x lower
    and the tail again, ``rounds`` times, and last FIRE alone to ``ftol``; FIRE alone at
    once after a tail whose forces grew (``NewtonStats.diverged``). ``max_steps`` bounds
    the FIRE steps of all rounds together.

    Returns (X, forces (d, N), FIRE steps, :class:`NewtonStats` of the tails, summed)."""
    total = NewtonStats()
    steps = 0
    for _ in range(rounds):
        X, F, n = fire(system, X, ftol=max(switch, ftol), max_steps=max_steps - steps,
                       workers=workers)  # fmt: skip
        steps += n
        if switch <= ftol or not _norms(F).max() < switch:  # FIRE is done, or out of steps
            return X, F, steps, total
        X, F, ok, st = newton_tail(system, X, ftol=ftol)
        for name in _SUMMED:
            setattr(total, name, getattr(total, name) + getattr(st, name))
        total.lam, total.max_force = st.lam, st.max_force
        total.attempts += 1
        if ok:
            return X, F, steps, total
        if st.diverged:  # the forces grew (5e4 disks: so they did at every try): FIRE alone
            total.diverged = True
            break
        switch = min(switch, st.max_force) / 100.0
    X, F, n = fire(system, X, ftol=ftol, max_steps=max_steps - steps, workers=workers)
    return X, F, steps + n, total
