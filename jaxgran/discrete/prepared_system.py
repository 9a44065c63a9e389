"""The prepared linear systems behind :mod:`.prepared` (issue 15, item 2): one route's
assembled, scaled system ``A = S K_ff S`` with its pattern, factor or hierarchy, the spectral
probe (skipped by every route where the contact stiffnesses certify K_ff regular,
:func:`.checks.contact_certificate`; ``stats.info`` ends with ``regular by: ...``), and the
bounds that certify an update of the spring magnitudes (:func:`stiffness_spread`,
:func:`law_spread`).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..conventions import dofs_per_particle
from ..errors import (
    ConvergenceError,
    OptionError,
    SingularSystemError,
    fmt_ids,
)
from ..law import _FIELDS, ContactLaw, LinearContactLaw
from ..operators import tangent
from ..packing import Packing
from .amg import rigid_body_modes, v_cycle
from .assembly import (
    BlockPattern,
    StiffnessPattern,
    _check_pattern,
    assemble,
    assemble_bsr,
    contact_blocks,
    particle_blocks,
    stiffness_pattern,
)
from .checks import (
    MAX_GAIN,
    _check_stiffness,
    _gain,
    _null_space_particles,
    _probe_error,
    _probe_gain,
    _probe_load,
    law_certificate,
)
from .gpu import BlockCGSolver, PairBlockOperator, pair_block_operator
from .routes import _cached_block_pattern, _cached_pattern, _with, analysis_ahead
from .solvers import DirectSolver, SparseOperator, available, get_solver, on_accelerator
from .stats import SolveStats, _rel, largest_entries

__all__ = ["ROUTES", "law_spread", "resolve", "stiffness_spread"]

ROUTES = ("direct", "cholmod", "amg", "cg", "block_cg")


# --------------------------------------------------------------------------- helpers


def _solver(solver, tol: float, n: int, d: int, traced: bool = False):
    """The solver instance of a route name (``"block_cg"``: the block-Jacobi GPU route;
    ``"auto"`` and the others: :func:`get_solver`'s choice) or a solver instance. Under a
    JAX transformation (``traced``) ``"auto"`` on a CPU is a factorization (CHOLMOD if
    installed, else SuperLU), whose factor the backward pass reuses."""
    if solver == "block_cg":
        return BlockCGSolver(tol=tol)
    if isinstance(solver, str) and solver not in ROUTES + ("pardiso", "auto"):
        raise OptionError(
            f"unknown solver {solver!r}: use one of {', '.join(ROUTES)}, pardiso or 'auto'"
        )
    slv = get_solver(solver, tol=tol, size=n, dim=d)
    if traced and solver == "auto" and not on_accelerator() and hasattr(slv, "setup"):
        slv = get_solver("cholmod" if available("cholmod") else "direct", tol=tol)
    return slv


def _route(slv) -> str:
    if isinstance(slv, DirectSolver):
        return "direct"
    if isinstance(slv, BlockCGSolver):
        return "block_cg"
    name = getattr(slv, "name", "")
    if name in ("cholmod", "amg") or hasattr(slv, "factor") or hasattr(slv, "setup"):
        return "amg" if hasattr(slv, "setup") else "cholmod"
    return "cg"


def stiffness_spread(S_old: np.ndarray, S_new: np.ndarray) -> tuple[float, float]:
    """``(rho_min, rho_max)``: the extreme generalized eigenvalues of the contact
    stiffnesses ``S_new c = rho S_old c`` (M, k, k) over all contacts, so that
    ``rho_min S_old <= S_new <= rho_max S_old`` contact by contact, hence
    ``rho_min K_old <= K_new <= rho_max K_old`` for the same packing. ``(nan, nan)`` when
    an ``S_old`` is not positive definite (no bound)."""
    S_old = np.asarray(S_old, dtype=np.float64)
    S_new = np.asarray(S_new, dtype=np.float64)
    if len(S_old) == 0:
        return 1.0, 1.0
    try:
        L = np.linalg.cholesky(S_old)
    except np.linalg.LinAlgError:
        return float("nan"), float("nan")
    Li = np.linalg.inv(L)
    C = Li @ S_new @ np.swapaxes(Li, 1, 2)
    ev = np.linalg.eigvalsh(0.5 * (C + np.swapaxes(C, 1, 2)))
    return float(ev[:, 0].min()), float(ev[:, -1].max())


def law_spread(old: ContactLaw, new: ContactLaw, packing: Packing) -> tuple[float, float]:
    """:func:`stiffness_spread` of two laws on ``packing``'s contacts (``(nan, nan)`` when a
    law carries forces: the geometric stiffness is not bounded by it). Two
    :class:`LinearContactLaw` s share each contact's local frame, so their generalized
    eigenvalues are the ratios of their constants (``kn``, ``ks``, ``Gt``; in 3D also
    ``kt``, ``Gn``, ``Gs``), contact by contact: no eigenproblem."""
    M = packing.num_contacts
    if type(old) is LinearContactLaw and type(new) is LinearContactLaw:
        names = ("kn", "ks", "Gt") if packing.dim == 2 else _FIELDS
        lo, hi = np.inf, -np.inf
        for f in names:
            a = np.broadcast_to(np.asarray(getattr(old, f), dtype=np.float64), (M,))
            b = np.broadcast_to(np.asarray(getattr(new, f), dtype=np.float64), (M,))
            if M and not (a > 0).all():
                return float("nan"), float("nan")
            ratio = b / a
            lo, hi = (
                min(lo, float(ratio.min(initial=np.inf))),
                max(hi, float(ratio.max(initial=-np.inf))),
            )
        return (lo, hi) if M else (1.0, 1.0)
    S0, G0 = tangent(old, packing)
    S1, G1 = tangent(new, packing)
    if G0 is not None or G1 is not None:
        return float("nan"), float("nan")
    return stiffness_spread(np.asarray(S0), np.asarray(S1))


def _carried_forces(law: ContactLaw, packing: Packing):
    """The contact forces the law's reference carries (None: no geometric stiffness). The
    base class's reference is unloaded: not computed (its gaps cost a JAX compile)."""
    if type(law).reference is ContactLaw.reference:
        return None
    return law.reference(packing).force


def _probe_iterative(solve, free: np.ndarray, d: int, modes=None) -> float:
    """The spectral probe of an iterative route (:func:`.checks._probe_gain` with a unit
    diagonal: the system is Jacobi-scaled; ``modes`` make it self-equilibrated), returning
    its gain (which certifies later updates)."""
    return _probe_gain(solve, np.ones(len(free)), free, d, modes)


def _pcg(A, b, psolve, tol: float, maxiter: int, xcap: float | None, k: int, name: str, x0=None):
    """CG on ``A x = b`` (scipy) preconditioned by ``psolve``, from ``x0`` (default 0); (x,
    SolveStats); a blow-up past ``xcap`` raises SingularSystemError, a miss of ``tol``
    ConvergenceError."""
    t0 = time.perf_counter()
    bn = float(np.linalg.norm(b))
    count = [0]
    cap = np.inf if xcap is None else float(xcap)
    if bn == 0.0:
        return np.zeros_like(b), SolveStats(name, "converged", 0, 0.0, 0.0, "b = 0")
    M = spla.LinearOperator(A.shape, matvec=psolve, dtype=np.float64)
    x = np.zeros_like(b) if x0 is None else np.array(x0, dtype=np.float64)

    def cb(xk):
        count[0] += 1
        if not np.abs(xk).max() <= cap:
            raise _Blowup(np.array(xk))

    res = 1.0
    for _ in range(4):  # restarts from the current x while the true residual misses tol
        try:
            x, _ = spla.cg(A, b, x0=x, rtol=0.0, atol=tol * bn, maxiter=maxiter, M=M, callback=cb)
        except _Blowup as stop:
            parts = largest_entries(stop.x, k)
            raise SingularSystemError(
                f"CG preconditioned by the previous factor (hierarchy) stopped after {count[0]} "
                f"iterations: the iterate passed {cap:.3g} (a mechanism), moving mostly "
                f"particle(s) {fmt_ids(parts)}",
                particles=parts,
                kind="mechanism",
            ) from None
        res = _rel(float(np.linalg.norm(A @ x - b)), bn)
        if res <= tol or count[0] >= maxiter:
            break
    if not res <= tol:
        raise ConvergenceError(
            f"CG preconditioned by the previous factor (hierarchy) did not reach tol={tol:g} in "
            f"{count[0]} iterations (relative residual {res:.3g}); update(law, refactor=True)",
            iterations=count[0],
            residual=res,
        )
    info = "CG preconditioned by the previous factorization (AMG hierarchy)"
    return x, SolveStats(name, "converged", count[0], res, time.perf_counter() - t0, info)


def _energy_scaled(A, b: np.ndarray, g: np.ndarray) -> np.ndarray | None:
    """``alpha g`` with ``alpha = g.b / g.A g``, the multiple of the guess g nearest to the
    solution of ``A x = b`` in A's energy norm (so never farther than the zero start);
    ``None`` when g is 0."""
    Ag = A @ g
    gAg = float(g @ Ag)
    if not gAg > 0.0:
        return None
    return (float(g @ b) / gAg) * g


class _Cycle:
    """One V-cycle of a kept AMG hierarchy (:func:`.amg.v_cycle`) with a factor's
    ``solve``: the preconditioner of CG on an updated matrix of the same pattern."""

    def __init__(self, ml):
        self.op = v_cycle(ml)

    def solve(self, b: np.ndarray) -> np.ndarray:
        return self.op.matvec(b)


class _Blowup(Exception):
    def __init__(self, x):
        super().__init__("iterate past xcap")
        self.x = x


# --------------------------------------------------------------------------- the system


@dataclasses.dataclass(eq=False)
class _System:
    """A prepared linear system ``A y = S b`` (``A = S K_ff S``, the identity on the
    constrained dofs; ``q = S y``) of one route, with what its solves reuse."""

    route: str
    slv: object
    sc: np.ndarray
    free: np.ndarray
    blocks: np.ndarray
    pattern: StiffnessPattern | BlockPattern | None = None
    K: sp.spmatrix | None = None  # unscaled, in the pattern's order
    A: sp.spmatrix | None = None
    fact: object = None  # direct / cholmod factorization
    ml: object = None  # AMG hierarchy
    op: PairBlockOperator | None = None  # cg / block_cg
    prec: tuple | None = None  # (old factorization, Dr): the old factor as preconditioner
    gain: float = float("nan")
    reused: tuple[str, ...] = ()
    contacts: np.ndarray | None = None
    base: object = None  # amg: the solver with the unscaled rigid-body modes
    positions: np.ndarray | None = None  # (N, d): the probe's rigid-body modes
    analysis: object = None  # PARDISO: its analysis of the block structure, running ahead
    #: what certifies K_ff regular: "probe" (the spectral probe), "contacts"
    #: (:func:`.checks.contact_certificate`); ``why`` says why the
    #: contact certificate did not hold
    certificate: str = "probe"
    why: str = ""
    load_gain: float = float("nan")  # the gain of the last load solve (certificate "contacts")
    own: np.ndarray | None = None  # (N, k, k) K's diagonal blocks (:func:`particle_blocks`)

    @property
    def modes(self) -> np.ndarray | None:
        """(n, m) the rigid-body modes of the scaled system (``r / sc``), or None."""
        if self.positions is None:
            return None
        return rigid_body_modes(self.positions) / self.sc[:, None]

    @property
    def order(self) -> np.ndarray | None:
        if isinstance(self.pattern, StiffnessPattern) and not self.pattern.is_natural:
            return self.pattern.dof_order
        return None

    def Kmul(self, q: np.ndarray) -> np.ndarray:
        """``K q`` in the natural dof order (free and constrained dofs alike)."""
        if self.K is None:  # matrix-free: the unscaled contact blocks
            k = self.blocks.shape[1] // 2
            con = self.contacts
            Q = q.reshape(-1, k)
            z = np.concatenate([Q[con[:, 0]], Q[con[:, 1]]], axis=1)
            y = np.einsum("mij,mj->mi", self.blocks, z)
            out = np.zeros_like(Q)
            np.add.at(out, con[:, 0], y[:, :k])
            np.add.at(out, con[:, 1], y[:, k:])
            return out.reshape(-1)
        o = self.order
        if o is None:
            return self.K @ q
        y = np.empty_like(q)
        y[o] = self.K @ q[o]
        return y

    def linear(self, rhs: np.ndarray, tol: float, xcap=None, *, guess=None):
        """Solve ``A y = rhs`` (natural order) on this route; (y, SolveStats). guess: a
        starting point (natural order) for the iterations of CG preconditioned by a kept
        factor or hierarchy and of AMG (:func:`_energy_scaled`; ignored by the other
        routes)."""
        k = self.blocks.shape[1] // 2
        o = self.order
        r = rhs if o is None else rhs[o]
        x0 = None
        if guess is not None and self.A is not None and (self.prec or self.route == "amg"):
            x0 = _energy_scaled(self.A, r, guess if o is None else guess[o])
        if self.prec is not None:
            fact, Dr = self.prec
            y, st = _pcg(
                self.A,
                r,
                lambda v: Dr * fact.solve(np.ascontiguousarray(Dr * np.ravel(v))),
                tol,
                200,
                xcap,
                k,
                self.route,
                x0,
            )
        elif self.route == "direct":
            y, st = self.slv.solve_factored(self.fact, r)
        elif self.route == "cholmod":
            y, st = self.slv.solve(SparseOperator(self.A), r, factorization=self.fact)
        elif self.route == "amg":
            s = _with(self.slv, tol=tol, xcap=xcap, dofs_per_node=k)
            y, st = s.solve(SparseOperator(self.A), r, x0, hierarchy=self.ml)
        else:
            s = _with(self.slv, tol=tol, xcap=xcap, dofs_per_node=k)
            y, st = s.solve(self.op, r)
        if o is not None:
            yn = np.empty_like(y)
            yn[o] = y
            y = yn
        if self.certificate == "contacts":
            self.load_gain = _gain(y, rhs, np.ones(len(y)), self.free)
        return y, dataclasses.replace(st, info=f"{st.info}; regular by: {self.certified_by}")

    @property
    def certified_by(self) -> str:
        """What certifies this system regular: ``"probe"``, ``"contacts"`` (the contact
        stiffnesses, :func:`.checks.contact_certificate`) or ``"update"`` (the Loewner bound
        of an update on the certified system it updated)."""
        return "update" if "probe" in self.reused else self.certificate


def _masked_scaled(system: _System, packing: Packing, law) -> None:
    """Assemble K into the system's pattern and form ``A = S K_ff S`` (identity on the
    constrained dofs) for the route (CSC for SuperLU, CSR for CHOLMOD, BSR for AMG)."""
    free, sc = system.free, system.sc
    N, k = packing.num_particles, dofs_per_particle(packing.dim)
    pat = system.pattern
    if isinstance(pat, BlockPattern):
        K = assemble_bsr(pat, packing, law, blocks=system.blocks, own=system.own)
        sb = np.where(free, sc, 0.0).reshape(N, k)  # the scaling, 0 on the held dofs
        brows = pat.block_rows()
        # K's blocks scaled by rows, then by columns (the CSR routes' order of products);
        # np.take gathers the rows ~1.5x faster than fancy indexing at 1e6 disks
        data = K.data * np.take(sb, brows, axis=0)[:, :, None]
        data *= np.take(sb, pat.indices, axis=0)[:, None, :]
        held_p, held_j = np.nonzero(~free.reshape(N, k))
        data[pat.diagonal[held_p], held_j, held_j] = 1.0
        system.K, system.A = K, sp.bsr_matrix((data, K.indices, K.indptr), shape=K.shape)
        return
    K = assemble(pat, packing, law, blocks=system.blocks)
    o = pat.dof_order
    fp, so = free[o], sc[o]
    rows = pat.row_indices()
    data = K.data * (fp[rows] & fp[pat.indices]) * so[rows] * so[pat.indices]
    data[pat.diagonal_positions[~free]] = 1.0
    fmt = sp.csc_matrix if system.route == "direct" else sp.csr_matrix
    system.K, system.A = K, fmt((data, K.indices, K.indptr), shape=K.shape)


def _factor(system: _System, packing: Packing) -> None:
    """Factor (direct, cholmod) or set up (amg) the system's matrix; a factorization that
    fails is a mechanism (SingularSystemError naming who moves)."""
    k = dofs_per_particle(packing.dim)
    if system.route == "amg":
        system.ml = system.slv.setup(system.A, keep=True, reuse=system.ml)
        return
    o = system.order
    try:
        if system.route == "direct":
            system.fact = system.slv.factor(system.A, preordered=o is not None)
        elif system.analysis is not None:  # PARDISO, its analysis done ahead
            ahead, system.analysis = system.analysis, None
            system.fact = system.slv.factor(system.A, analysis=ahead)
        else:
            system.fact = system.slv.factor(system.A)
    except (RuntimeError, SingularSystemError) as exc:
        parts = _null_space_particles(system.A, system.free if o is None else system.free[o], k, o)
        raise SingularSystemError(
            f"the stiffness matrix of the free dofs is singular ({exc}): a mechanism, moving "
            f"mostly particle(s) {fmt_ids(parts)}. Check ks and G (rotations need ks > 0 or "
            "G > 0), and the supports.",
            particles=parts,
            kind="mechanism",
        ) from exc


def _probe(system: _System, d: int, tol: float) -> float:
    """The spectral check: the random probe load through the system's factor (one more
    right-hand side) or its iteration (:func:`_probe_iterative`); returns its gain. A
    system certified by its contact stiffnesses (``certificate == "contacts"``,
    :func:`.checks.contact_certificate`, decided in :func:`_build`) skips the probe (one more
    right-hand side of a factor, a whole second solve of an iteration) and returns the gain of its last load solve instead (at least 1: a lower
    estimate of ~1 / lambda_min, which an update's Loewner bound carries on; K_new >=
    rho_min K_old > 0 keeps the updated system regular exactly)."""
    free = system.free
    if system.certificate == "contacts":  # regular by the contact stiffnesses: no probe
        return max(1.0, system.load_gain) if np.isfinite(system.load_gain) else 1.0
    if system.fact is not None and system.prec is None:
        ones = np.ones(len(free))
        w = _probe_load(ones, free, system.modes)
        o = system.order
        if o is None:
            y = system.fact.solve(np.ascontiguousarray(w))
        else:
            y = np.empty_like(w)
            y[o] = system.fact.solve(np.ascontiguousarray(w[o]))
        gain = _gain(y, w, ones, free)
        if not np.isfinite(gain) or gain > MAX_GAIN:
            raise _probe_error(y, d, gain, "the factorization is (nearly) singular")
        return gain
    return _probe_iterative(lambda w, t, cap: system.linear(w, t, cap), free, d, system.modes)


def resolve(system: _System, G: np.ndarray, tol: float) -> np.ndarray:
    """``x`` with ``K_ff x_f = g_f`` and ``x = 0`` on the constrained dofs, G (n,) or (n, m)
    (natural order), by the system's factor (all columns at once, one step of iterative
    refinement), hierarchy or iteration (column by column, to ``tol``): the backward solve of
    the differentiable route, no refactorization."""
    G = np.asarray(G, dtype=np.float64)
    B = G[:, None] if G.ndim == 1 else G
    free, sc = system.free[:, None], system.sc[:, None]
    R = np.where(free, sc * B, 0.0)
    if system.fact is not None and system.prec is None:
        o = system.order
        Ro = np.ascontiguousarray(R if o is None else R[o])
        X = system.fact.solve(Ro)
        X = X + system.fact.solve(np.ascontiguousarray(Ro - system.A @ X))
        if o is not None:
            Xn = np.empty_like(X)
            Xn[o] = X
            X = Xn
    else:
        cols = [system.linear(np.ascontiguousarray(R[:, j]), tol)[0] for j in range(R.shape[1])]
        X = np.stack(cols, 1)
    X = np.where(free, sc * X, 0.0)
    return X[:, 0] if G.ndim == 1 else X


def _usable_pattern(pattern, route: str, packing: Packing):
    """A user's pattern if it serves the route (as solve_discrete takes it): a
    StiffnessPattern for SuperLU (any order) and CHOLMOD (natural order), a BlockPattern for
    AMG; checked against the packing. Anything else: None (the route computes its own)."""
    ok = (
        (route == "direct" and isinstance(pattern, StiffnessPattern))
        or (route == "cholmod" and isinstance(pattern, StiffnessPattern) and pattern.is_natural)
        or (route == "amg" and isinstance(pattern, BlockPattern))
    )
    if not ok:
        return None
    _check_pattern(pattern, packing)
    return pattern


def _build(
    packing,
    law,
    constrained,
    slv,
    route,
    tol,
    phases,
    prev: _System | None = None,
    pattern=None,
    ahead=None,
):
    """Blocks, checks, scaling, the contact certificate (which spares the probe), pattern
    (reused from ``prev``), assembly, factor/setup. ``ahead``: the solver's analysis started
    by the caller (:func:`.routes.analysis_ahead`); a fresh build starts it here otherwise
    (an update may keep the old factor: none)."""
    d = packing.dim
    tp = time.perf_counter()
    if ahead is None and prev is None:  # it overlaps the blocks
        ahead = analysis_ahead(packing, slv, pattern)
    t_ahead, tp = time.perf_counter() - tp, time.perf_counter()
    blocks = contact_blocks(packing, law)
    own = particle_blocks(packing, blocks)  # K's diagonal blocks: the checks', the BSR's
    diag = np.ascontiguousarray(np.einsum("nii->ni", own)).reshape(-1)
    free = ~constrained.reshape(-1)
    _check_stiffness(packing, blocks, diag, free, own)
    sc = np.where(free, 1.0 / np.sqrt(np.where(free, diag, 1.0)), 1.0)
    phases["blocks"] = time.perf_counter() - tp
    base = None
    if route == "amg":  # block size k, rigid-body modes (of the scaled system) as near-null
        base = prev.base if prev is not None else None
        if base is None:
            has = slv.near_null_space is not None
            base = slv if has else slv.with_packing(np.asarray(packing.X), d)
        slv = _with(base, near_null_space=base.near_null_space / sc[:, None])
    system = _System(route, slv, sc, free, blocks, contacts=np.asarray(packing.contacts))
    system.own = own
    system.base, system.analysis = base, ahead
    system.positions = np.asarray(packing.X, dtype=np.float64)
    tp = time.perf_counter()  # a certificate, or the probe (one more rhs, or a second solve)
    carried = _carried_forces(law, packing)  # a geometric stiffness enters
    system.why = law_certificate(packing, law, blocks, carried)
    system.certificate = "probe" if system.why else "contacts"
    phases["certificate"] = time.perf_counter() - tp
    tp = time.perf_counter()
    if route in ("cg", "block_cg"):
        system.op = pair_block_operator(blocks, packing.contacts, free, sc)
        phases["assembly"] = time.perf_counter() - tp
        return system
    given = _usable_pattern(pattern, route, packing)
    if prev is not None and prev.pattern is not None:
        system.pattern = prev.pattern
        system.reused += ("pattern",)
    elif given is not None:
        system.pattern = given
    elif route == "direct":
        system.pattern = _cached_pattern(packing)  # shared with solve_discrete's cache
    elif route == "amg" or getattr(slv, "block_size", None):  # AMG, PARDISO: the BSR
        system.pattern = _cached_block_pattern(packing)
    else:
        system.pattern = stiffness_pattern(packing)
    phases["pattern"] = time.perf_counter() - tp + t_ahead
    tp = time.perf_counter()
    _masked_scaled(system, packing, law)
    phases["assembly"] = time.perf_counter() - tp
    return system
