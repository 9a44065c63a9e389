"""Many solves for the price of one: a packing prepared once, solved again and again.

:func:`prepare` does everything of :func:`jaxgran.discrete.solve_discrete` that does not
depend on the loads: the support checks, the contact blocks (eqns 9-10), the pattern and
its fill-reducing ordering, the assembly, the factorization (SuperLU, CHOLMOD) or the AMG
hierarchy, and the spectral check that certifies the system regular. The
:class:`PreparedSolver` it returns then

* :meth:`~PreparedSolver.solve` s for loads (forces, moments, prescribed values on the
  same dofs) with only the triangular solves / the CG iterations and the post-processing;
* :meth:`~PreparedSolver.update` s to new spring magnitudes (any :class:`ContactLaw` on the
  same contacts): the pattern, the ordering and the AMG aggregates are kept; the matrix is
  reassembled into the same pattern. When the new contact stiffnesses ``S_c`` lie within a
  factor ``spread <= REUSE_SPREAD`` of the old ones (generalized eigenvalues of each
  contact's ``(S_new, S_old)`` in ``[rho_min, rho_max]``), the old factor stays as the
  preconditioner of CG (``K_new`` and ``K_old`` are then spectrally equivalent, with
  condition number at most ``rho_max / rho_min``), and the old probe certifies the new
  system (``K_new >= rho_min K_old`` in the Loewner order, contact by contact); otherwise
  it refactors and probes again;
* refuses (:class:`jaxgran.errors.PackingError`) a packing whose contacts or positions are
  not those it was prepared for; ``update(packing=...)`` prepares the new packing afresh.

Results are :class:`jaxgran.discrete.DiscreteSolution` s, equal to those of
``solve_discrete`` on the same input to the solver's tolerance; ``solution.stats.reused``
names what was reused. Not traced by JAX (NumPy in, NumPy out).

For ``solve_discrete`` the hook is one line (see the report of issue 15):
``return prepare(packing, law, fixed=fixed, prescribed=prescribed, solver=solver, tol=tol,
pattern=pattern, progress=progress).solve(forces, moments, prescribed=prescribed,
warn_imbalance=warn_imbalance)``.
"""

from __future__ import annotations

import dataclasses
import time
import warnings

import jax.numpy as jnp
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..conventions import dofs_per_particle, float64
from ..errors import (
    ConvergenceError,
    LoadError,
    OptionError,
    PackingError,
    SingularSystemError,
    fmt_ids,
)
from ..law import _FIELDS, ContactLaw, LinearContactLaw
from ..operators import tangent
from ..packing import Packing
from .assembly import (
    BlockPattern,
    StiffnessPattern,
    _check_pattern,
    _law_arrays,
    assemble,
    assemble_bsr,
    contact_blocks,
    stiffness_diagonal,
    stiffness_pattern,
)
from .gpu import BlockCGSolver, PairBlockOperator, pair_block_operator
from .solve import (
    MAX_GAIN,
    MAX_RESIDUAL,
    DiscreteSolution,
    LoadImbalance,
    LoadImbalanceWarning,
    _cached_block_pattern,
    _cached_pattern,
    _check_stiffness,
    _check_supports,
    _gain,
    _null_space_particles,
    _parse_constraints,
    _parse_loads,
    _post_jit,
    _probe_error,
    _probe_load,
    _with,
    _xcap,
    probe_tolerance,
)
from .solvers import DirectSolver, SparseOperator, get_solver
from .stats import SolveStats, _rel, largest_entries

__all__ = ["REUSE_SPREAD", "PreparedSolver", "law_spread", "prepare", "stiffness_spread"]

#: ``update`` keeps the old factor as CG's preconditioner while the new contact
#: stiffnesses are within this factor of the old ones (``rho_max / rho_min``): PCG then
#: needs at most ~``sqrt(spread) ln(2 / tol) / 2`` iterations (~25 at 1e-10)
REUSE_SPREAD = 4.0

ROUTES = ("direct", "cholmod", "amg", "cg", "block_cg")


# --------------------------------------------------------------------------- helpers


def _solver(solver, tol: float, n: int, d: int):
    """The solver instance of a route name (``"block_cg"``: the block-Jacobi GPU route;
    ``"auto"`` and the others: :func:`get_solver`'s choice, as solve_discrete makes it) or a
    solver instance."""
    if solver == "block_cg":
        return BlockCGSolver(tol=tol)
    if isinstance(solver, str) and solver not in ROUTES + ("auto",):
        raise OptionError(f"unknown solver {solver!r}: use one of {', '.join(ROUTES)} or 'auto'")
    return get_solver(solver, tol=tol, size=n, dim=d)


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


def _probe_iterative(solve, free: np.ndarray, d: int) -> float:
    """The spectral probe of an iterative route, as :func:`..solve._certify_iterative`
    (the random load ``w`` solved to :func:`..solve.probe_tolerance` by ``solve(w, tol,
    xcap)``), returning its gain (which certifies later updates)."""
    ones = np.ones(len(free))
    w = _probe_load(ones, free)
    tol = probe_tolerance(int(free.sum()))
    try:
        y, _ = solve(w, tol, _xcap(w, ones, free))
    except SingularSystemError as exc:
        raise SingularSystemError(
            f"the stiffness matrix is singular: a random load could not be solved: {exc}",
            particles=exc.particles,
            kind="mechanism",
        ) from exc
    except ConvergenceError as exc:
        raise SingularSystemError(
            "the stiffness matrix is singular or nearly so: a random load could not be solved "
            f"to {tol:.2g} ({exc}); a mechanism, with residual left mostly at particle(s) "
            f"{fmt_ids(exc.particles)}. Check ks and G, and the supports.",
            particles=exc.particles,
            kind="mechanism",
        ) from exc
    gain = _gain(y, w, ones, free)
    if not np.isfinite(gain) or gain > MAX_GAIN:
        raise _probe_error(np.where(free, y, 0.0), d, gain, "the system is nearly singular")
    return gain


def _pcg(A, b, psolve, tol: float, maxiter: int, xcap: float | None, k: int, name: str):
    """CG on ``A x = b`` (scipy) preconditioned by ``psolve``; (x, SolveStats); a blow-up
    past ``xcap`` raises SingularSystemError, a miss of ``tol`` ConvergenceError."""
    t0 = time.perf_counter()
    bn = float(np.linalg.norm(b))
    count = [0]
    cap = np.inf if xcap is None else float(xcap)
    if bn == 0.0:
        return np.zeros_like(b), SolveStats(name, "converged", 0, 0.0, 0.0, "b = 0")
    M = spla.LinearOperator(A.shape, matvec=psolve, dtype=np.float64)
    x = np.zeros_like(b)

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
                f"CG preconditioned by the previous factor stopped after {count[0]} "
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
            f"CG preconditioned by the previous factor did not reach tol={tol:g} in "
            f"{count[0]} iterations (relative residual {res:.3g}); update(law, refactor=True)",
            iterations=count[0],
            residual=res,
        )
    info = "CG preconditioned by the previous factorization"
    return x, SolveStats(name, "converged", count[0], res, time.perf_counter() - t0, info)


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

    def linear(self, rhs: np.ndarray, tol: float, xcap=None, *, probe=False):
        """Solve ``A y = rhs`` (natural order) on this route; (y, SolveStats)."""
        k = self.blocks.shape[1] // 2
        o = self.order
        r = rhs if o is None else rhs[o]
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
            )
        elif self.route == "direct":
            y, st = self.slv.solve_factored(self.fact, r)
        elif self.route == "cholmod":
            y, st = self.slv.solve(SparseOperator(self.A), r, factorization=self.fact)
        elif self.route == "amg":
            s = _with(self.slv, tol=tol, xcap=xcap, dofs_per_node=k)
            y, st = s.solve(SparseOperator(self.A), r, hierarchy=self.ml)
        else:
            s = _with(self.slv, tol=tol, xcap=xcap, dofs_per_node=k)
            y, st = s.solve(self.op, r)
        if o is not None:
            yn = np.empty_like(y)
            yn[o] = y
            y = yn
        return y, st


def _masked_scaled(system: _System, packing: Packing, law) -> None:
    """Assemble K into the system's pattern and form ``A = S K_ff S`` (identity on the
    constrained dofs) for the route (CSC for SuperLU, CSR for CHOLMOD, BSR for AMG)."""
    free, sc = system.free, system.sc
    N, k = packing.num_particles, dofs_per_particle(packing.dim)
    pat = system.pattern
    if isinstance(pat, BlockPattern):
        K = assemble_bsr(pat, packing, law, blocks=system.blocks)
        fr = free.reshape(N, k)
        brows = pat.block_rows()
        data = K.data * (fr[brows][:, :, None] & fr[pat.indices][:, None, :])
        sb = sc.reshape(N, k)
        data *= sb[brows][:, :, None] * sb[pat.indices][:, None, :]
        held_p, held_j = np.nonzero(~fr)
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
    right-hand side) or its iteration (:func:`_probe_iterative`); returns its gain."""
    free = system.free
    if system.fact is not None and system.prec is None:
        ones = np.ones(len(free))
        w = _probe_load(ones, free)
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
    return _probe_iterative(lambda w, t, cap: system.linear(w, t, cap), free, d)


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
    packing, law, constrained, slv, route, tol, phases, prev: _System | None = None, pattern=None
):
    """Blocks, checks, scaling, pattern (reused from ``prev``), assembly, factor/setup."""
    d = packing.dim
    tp = time.perf_counter()
    blocks = contact_blocks(packing, law)
    diag = stiffness_diagonal(packing, law, blocks=blocks)
    free = ~constrained.reshape(-1)
    _check_stiffness(packing, blocks, diag, free)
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
    system.base = base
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
    elif route == "amg":
        system.pattern = _cached_block_pattern(packing)
    else:
        system.pattern = stiffness_pattern(packing)
    phases["pattern"] = time.perf_counter() - tp
    tp = time.perf_counter()
    _masked_scaled(system, packing, law)
    phases["assembly"] = time.perf_counter() - tp
    return system


# --------------------------------------------------------------------------- the handle


class PreparedSolver:
    """A packing and a contact law prepared for many solves (see the module docstring).

    Made by :func:`prepare`; do not construct directly. Attributes: ``packing``, ``law``,
    ``constrained`` (N, k) bool, ``route`` (``"direct"``, ``"cholmod"``, ``"amg"``,
    ``"cg"``, ``"block_cg"``), ``gain`` (the spectral probe's gain, ~1 / lambda_min of the
    Jacobi-scaled K; certified below ``MAX_GAIN``), ``phases`` (what preparing cost, s) and
    ``reused`` (what this preparation took over from the one it updated).
    """

    def __init__(
        self,
        packing,
        law,
        fixed,
        prescribed,
        constrained,
        values,
        solver,
        tol,
        system: _System,
        phases: dict,
        spread: tuple[float, float] | None = None,
    ):
        self.packing = packing
        self.law = law
        self.fixed = fixed
        self.prescribed = prescribed
        self.constrained = constrained
        self.values = values
        self.solver = solver
        self.tol = tol
        self._system = system
        self.phases = dict(phases)
        self._solves = 0  # the first solve reports the preparation's phases too
        self.spread = spread

    @property
    def route(self) -> str:
        return self._system.route

    @property
    def gain(self) -> float:
        return self._system.gain

    @property
    def reused(self) -> tuple[str, ...]:
        return self._system.reused

    def matches(self, packing: Packing) -> bool:
        """Whether ``packing`` has this preparation's particles, contacts and positions."""
        p = self.packing
        if packing is p:
            return True
        return (
            packing.num_particles == p.num_particles
            and packing.dim == p.dim
            and packing.num_contacts == p.num_contacts
            and np.array_equal(np.asarray(packing.contacts), np.asarray(p.contacts))
            and np.array_equal(np.asarray(packing.positions), np.asarray(p.positions))
            and np.array_equal(np.asarray(packing.contact_points), np.asarray(p.contact_points))
        )

    def _check_packing(self, packing) -> None:
        if packing is not None and not self.matches(packing):
            raise PackingError(
                "this PreparedSolver was prepared for another packing (its contacts or "
                "positions differ): its pattern, ordering and factorization do not apply. "
                "Call prepared.update(packing=new_packing) or prepare(new_packing, law)."
            )

    def solve(
        self,
        forces=None,
        moments=None,
        prescribed=None,
        *,
        packing=None,
        warn_imbalance: bool = True,
    ) -> DiscreteSolution:
        """Solve for loads (eqns 7-10) with what was prepared.

        forces (N, d) / moments (N, r) or ``{particle: vector}``, as for
        :func:`jaxgran.discrete.solve_discrete`. prescribed: new values for the dofs
        prepared as prescribed (the same dofs; ``None``: the prepared values). packing: if
        given, checked to be the prepared one (:class:`PackingError` otherwise).
        Returns a :class:`DiscreteSolution`; ``stats.reused`` lists what was reused."""
        self._check_packing(packing)
        t0 = time.perf_counter()
        p, sysm = self.packing, self._system
        N, d = p.num_particles, p.dim
        k = dofs_per_particle(d)
        r = k - d
        F_u = _parse_loads(forces, "forces", N, d, d)
        F_w = _parse_loads(moments, "moments", N, r, d)
        values = self.values
        if prescribed is not None:
            mask, values = _parse_constraints(p, self.fixed, prescribed)
            if not np.array_equal(mask, self.constrained):
                diff = np.nonzero((mask != self.constrained).any(axis=1))[0]
                raise LoadError(
                    f"prescribed constrains other dofs than were prepared (particle(s) "
                    f"{fmt_ids(diff)}): the constrained dofs fix the matrix; prepare() again "
                    "with these prescribed dofs",
                    particles=diff,
                )
        imbalance = _imbalance(p, F_u, F_w)
        if (
            warn_imbalance
            and not imbalance.balanced
            and isinstance(self.fixed, str)
            and (self.prescribed is None)
        ):
            warnings.warn(
                f"the applied loads are not self-equilibrated (net force "
                f"{imbalance.force.tolist()}, net moment {imbalance.moment.tolist()}): the "
                "fixed particle nearest the centroid carries the difference as a reaction",
                LoadImbalanceWarning,
                stacklevel=2,
            )
        free = sysm.free
        F = np.concatenate([F_u, F_w], axis=1).reshape(-1)
        qc = np.where(self.constrained, values, 0.0).reshape(-1)
        b = np.where(free, F - sysm.Kmul(qc), 0.0)
        ts = time.perf_counter()
        rhs = sysm.sc * b
        x, st = sysm.linear(rhs, self.tol, _xcap(rhs, np.ones(len(free)), free))
        t_solve = time.perf_counter() - ts
        own = [("solve", t_solve)]
        if not np.isfinite(sysm.gain):  # an iterative route's spectral probe, once
            tp = time.perf_counter()
            sysm.gain = _probe(sysm, d, self.tol)
            own.append(("probe", time.perf_counter() - tp))
        if st.converged and st.residual > MAX_RESIDUAL:  # failed: the caller asked for it
            raise SingularSystemError(
                f"the {st.solver} solve left a relative residual of {st.residual:.3g} (> "
                f"{MAX_RESIDUAL:g}): the system is singular or nearly so (a mechanism).",
                kind="mechanism",
            )
        q = np.where(free, sysm.sc * x, qc)
        Kq = sysm.Kmul(q)
        # the first solve reports what preparing cost (as one solve_discrete call would),
        # later ones only their own work and "prepared" among what they reused
        first = self._solves == 0
        self._solves += 1
        phases = tuple(self.phases.items()) if first else ()
        reused = sysm.reused if first else sysm.reused + ("prepared",)
        extra = sum(self.phases.values()) if first else 0.0
        return _solution(
            p,
            self.law,
            q,
            Kq,
            F,
            free,
            self.constrained,
            imbalance,
            st,
            phases + tuple(own),
            reused,
            t0 - extra,
        )

    def update(
        self,
        law: ContactLaw | None = None,
        *,
        packing: Packing | None = None,
        refactor="auto",
        progress=None,
    ) -> PreparedSolver:
        """A :class:`PreparedSolver` for new spring magnitudes (``law``, any ContactLaw on
        the same contacts) and/or a new ``packing``.

        A packing whose contacts or positions differ is prepared afresh (nothing is
        reused). Otherwise the pattern, the ordering and the AMG aggregates are kept and K
        is reassembled into them. refactor: ``"auto"`` keeps the old factor as CG's
        preconditioner while :func:`stiffness_spread` of the contact stiffnesses is within
        :data:`REUSE_SPREAD` (and the old probe then certifies the new system), else
        refactors (and probes); ``True`` always refactors; ``False`` always keeps the
        factor."""
        if refactor not in ("auto", True, False):
            raise OptionError(f"refactor must be 'auto', True or False, got {refactor!r}")
        law = self.law if law is None else law
        if packing is not None and not self.matches(packing):
            return prepare(
                packing,
                law,
                fixed=self.fixed,
                prescribed=self.prescribed,
                solver=self.solver,
                tol=self.tol,
                progress=progress,
            )
        p, old = self.packing, self._system
        law.check_size(p.num_contacts)
        t0 = time.perf_counter()
        phases: dict = {}
        lo, hi = law_spread(self.law, law, p)
        ok = np.isfinite(lo) and lo > 0 and hi > 0
        certified = bool(ok and old.gain * hi / lo <= MAX_GAIN)
        phases["spread"] = time.perf_counter() - t0
        system = _build(
            p, law, self.constrained, self.solver_instance, old.route, self.tol, phases, prev=old
        )
        keep = old.fact is not None and (
            refactor is False or (refactor == "auto" and certified and hi / lo <= REUSE_SPREAD)
        )
        tp = time.perf_counter()
        if keep:
            fact, Dr0 = (old.fact, np.ones(len(old.sc))) if old.prec is None else old.prec
            o = system.order
            ratio = old.sc / system.sc if o is None else (old.sc / system.sc)[o]
            system.fact, system.prec = fact, (fact, Dr0 * ratio)
            system.reused += ("factor",)
        else:
            if system.route == "amg":
                system.ml = old.ml
                system.reused += ("aggregation",)
            if system.route not in ("cg", "block_cg"):
                _factor(system, p)
        phases["factor"] = time.perf_counter() - tp
        tp = time.perf_counter()
        if certified:
            system.gain = old.gain * hi / lo
            system.reused += ("probe",)
        elif system.fact is not None:
            system.gain = _probe(system, p.dim, self.tol)
        phases["probe"] = time.perf_counter() - tp
        return PreparedSolver(
            p,
            law,
            self.fixed,
            self.prescribed,
            self.constrained,
            self.values,
            self.solver,
            self.tol,
            system,
            phases,
            (lo, hi),
        )

    @property
    def solver_instance(self):
        return self._system.base if self._system.base is not None else self._system.slv


def _imbalance(p: Packing, F_u: np.ndarray, F_w: np.ndarray) -> LoadImbalance:
    """Net force and moment about the origin of the applied loads (as solve_discrete)."""
    X = np.asarray(p.X)
    net_f = F_u.sum(axis=0)
    if p.dim == 2:
        mom = (X[:, 0] * F_u[:, 1] - X[:, 1] * F_u[:, 0])[:, None]
    else:
        mom = np.cross(X, F_u)
    net_m = (F_w + mom).sum(axis=0)
    scale_f = np.abs(F_u).sum()
    scale_m = np.abs(F_w).sum() + np.abs(mom).sum()
    balanced = bool(
        np.all(np.abs(net_f) <= 1e-9 * scale_f) and np.all(np.abs(net_m) <= 1e-9 * scale_m)
    )
    return LoadImbalance(force=net_f, moment=net_m, balanced=balanced)


@float64
def _solution(p, law, q, Kq, F, free, constrained, imbalance, st, phases, reused, t0):
    """The DiscreteSolution of a solved state q (natural order), as solve_discrete's."""
    N, d = p.num_particles, p.dim
    k = dofs_per_particle(d)
    R = np.where(free, 0.0, Kq - F)
    Ftot = F + R
    fn = float(np.linalg.norm(Ftot))
    rn = float(np.linalg.norm(np.where(free, Kq - F, 0.0)))
    residual = 0.0 if rn == 0.0 else (rn / fn if fn > 0 else float("inf"))
    qq = q.reshape(N, k)
    u, omega = qq[:, :d], qq[:, d:]
    tp = time.perf_counter()
    f, m, ws, wr = _post_jit(
        p, _law_arrays(law, p.num_contacts), jnp.asarray(u), jnp.asarray(omega)
    )
    ws, wr = float(ws), float(wr)
    Ft = Ftot.reshape(N, k)
    stats = SolveStats(
        solver=st.solver,
        status=st.status,
        iterations=st.iterations,
        residual=st.residual,
        wall_time=time.perf_counter() - t0,
        info=st.info,
        phases=tuple(phases) + (("post", time.perf_counter() - tp),),
        reused=tuple(reused),
    )
    return DiscreteSolution(
        packing=p,
        law=law,
        u=u.copy(),
        omega=omega.copy(),
        contact_forces=np.asarray(f),
        contact_couples=np.asarray(m),
        reactions=R.reshape(N, k),
        constrained=constrained,
        external_forces=Ft[:, :d].copy(),
        external_moments=Ft[:, d:].copy(),
        residual=np.asarray(residual),
        energy_stretch=np.asarray(ws),
        energy_rotation=np.asarray(wr),
        energy_total=np.asarray(ws + wr),
        external_work=np.asarray(0.5 * float(Ftot @ q)),
        load_imbalance=imbalance,
        stats=stats,
    )


@float64(transformable=False, use_instead="jaxgran.discrete.solve_displacements")
def prepare(
    packing: Packing,
    law: ContactLaw,
    *,
    fixed="centroid",
    prescribed=None,
    solver="auto",
    tol: float = 1e-10,
    pattern=None,
    progress=None,
) -> PreparedSolver:
    """Prepare ``packing`` with ``law`` for many solves: a :class:`PreparedSolver`.

    Args:
        packing, law: as for :func:`jaxgran.discrete.solve_discrete`.
        fixed, prescribed: the supports (as for ``solve_discrete``); the constrained dofs
            are part of the matrix, their prescribed values can change at every solve.
        solver: ``"direct"`` (SuperLU, nested dissection), ``"cholmod"``, ``"amg"``,
            ``"cg"`` (Jacobi CG in JAX), ``"block_cg"`` (block-Jacobi CG in JAX on the
            contact blocks, the GPU route), ``"auto"`` (:func:`jaxgran.discrete.get_solver`'s
            choice, ``"cg"`` on an accelerator) or a solver instance. For
            many load cases a factorization (``"direct"``, ``"cholmod"``) pays most: its
            later solves are two triangular solves.
        tol: the iterative solvers' tolerance (relative residual of the scaled system).
        pattern: a pattern of this packing to use, as for solve_discrete (a
            StiffnessPattern for SuperLU / a natural one for CHOLMOD, a BlockPattern for
            AMG); by default the route's own, cached by content as solve_discrete's.
        progress: accepted for symmetry with solve_discrete (phases are in ``.phases``).

    Raises what solve_discrete raises before and during its factorization: LoadError,
    ContactLawError, SingularSystemError (rattlers, unsupported clusters, mechanisms: the
    same checks and the same spectral probe, paid once here rather than at every solve).
    """
    if not isinstance(packing, Packing):
        raise TypeError(f"packing must be a Packing, got {type(packing).__name__}")
    t0 = time.perf_counter()
    N, M, d = packing.num_particles, packing.num_contacts, packing.dim
    k = dofs_per_particle(d)
    law.check_size(M)
    constrained, values = _parse_constraints(packing, fixed, prescribed)
    _check_supports(packing, constrained)
    phases = {"checks": time.perf_counter() - t0}
    slv = _solver(solver, tol, N * k, d)
    route = _route(slv)
    system = _build(packing, law, constrained, slv, route, tol, phases, pattern=pattern)
    tp = time.perf_counter()
    if route not in ("cg", "block_cg"):
        _factor(system, packing)
        phases["setup" if route == "amg" else "factor"] = time.perf_counter() - tp
    if system.fact is not None:  # a factor: the probe is one more right-hand side, now
        tp = time.perf_counter()
        system.gain = _probe(system, d, tol)
        phases["probe"] = time.perf_counter() - tp
    # iterative routes probe after their first load solve, as solve_discrete does (a solve
    # that cannot converge then raises ConvergenceError, not a singular-system error)
    return PreparedSolver(
        packing, law, fixed, prescribed, constrained, values, solver, tol, system, phases
    )
