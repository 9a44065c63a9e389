"""Many solves for the price of one: a packing prepared once, solved again and again.

:func:`prepare` does everything of :func:`jaxgran.discrete.solve_discrete` that does not
depend on the loads: the support checks, the contact blocks (eqns 9-10), the pattern and
its fill-reducing ordering, the assembly, the factorization (SuperLU, CHOLMOD) or the AMG
hierarchy, and the check that certifies the system regular: where every contact's ``S_c``
is positive definite and no force is carried, :func:`.checks.contact_certificate` and the
support checks certify it on every route and no probe runs; otherwise the spectral probe (a
factor's at once, an iterative route's after its first load solve, as ``solve_discrete``
orders them). The
:class:`PreparedSolver` it returns then

* :meth:`~PreparedSolver.solve` s for loads (forces, moments, prescribed values on the
  same dofs) with only the triangular solves / the CG iterations and the post-processing;
* :meth:`~PreparedSolver.update` s to new spring magnitudes (any :class:`ContactLaw` on the
  same contacts): the pattern, the ordering and the AMG aggregates are kept; the matrix is
  reassembled into the same pattern. When the new contact stiffnesses ``S_c`` lie within a
  factor ``spread <= REUSE_SPREAD`` of the old ones (generalized eigenvalues of each
  contact's ``(S_new, S_old)`` in ``[rho_min, rho_max]``), the old factor (or the whole
  old AMG hierarchy, one V-cycle of it) stays as the preconditioner of CG (``K_new`` and
  ``K_old`` are then spectrally equivalent, with condition number at most
  ``rho_max / rho_min``), and the old probe certifies the new system
  (``K_new >= rho_min K_old`` in the Loewner order, contact by contact); otherwise it
  refactors (AMG: the aggregates kept, the prolongators re-smoothed) and probes again.
  SuperLU has no separate numeric refactorization and cholespy none at all, so a
  refactorization costs a whole factor: 10 preconditioned CG iterations (two triangular
  solves each) are several times cheaper at 1e5 disks (``benchmarks/README.md``);
* the iterative solves (CG preconditioned by a kept factor or hierarchy, AMG) start from
  the last solution, scaled to its best multiple in the energy norm (never worse than a
  zero start): a springs-only update that solves the same loads again starts near;
* refuses (:class:`jaxgran.errors.PackingError`) a packing whose contacts or positions are
  not those it was prepared for; ``update(packing=...)`` prepares the new packing afresh.

Results are :class:`jaxgran.discrete.DiscreteSolution` s, equal to those of
``solve_discrete`` on the same input to the solver's tolerance; ``solution.stats.reused``
names what was reused. Not traced by JAX (NumPy in, NumPy out).

:func:`~jaxgran.discrete.solve_discrete` is one preparation and one solve of this module
(its differentiable route keeps the preparation for the backward solve): assembly ->
factor / hierarchy -> solve -> solution happens here only.
"""

from __future__ import annotations

import time

import numpy as np

from ..conventions import dofs_per_particle, float64
from ..errors import LoadError, OptionError, PackingError, SingularSystemError, fmt_ids
from ..law import ContactLaw
from ..packing import Packing
from ..progress import reporter
from .assembly import _law_arrays
from .checks import MAX_GAIN, MAX_RESIDUAL, _check_supports, _xcap
from .inputs import _parse_constraints, _parse_loads, load_imbalance
from .prepared_system import (
    _build,
    _Cycle,
    _factor,
    _probe,
    _route,
    _solver,
    _System,
    law_spread,
    resolve,
    stiffness_spread,
)
from .routes import analysis_ahead, compile_post_ahead
from .solution import DiscreteSolution, host_solution

__all__ = ["REUSE_SPREAD", "PreparedSolver", "law_spread", "prepare", "stiffness_spread"]

#: ``update`` keeps the old factor as CG's preconditioner while the new contact
#: stiffnesses are within this factor of the old ones (``rho_max / rho_min``): PCG then
#: needs at most ~``sqrt(spread) ln(2 / tol) / 2`` iterations (~25 at 1e-10)
REUSE_SPREAD = 4.0

#: the phase a finished one is followed by, reported to ``progress=``
_NEXT_PHASE = {
    "checks": "blocks",
    "blocks": "pattern / assembly",
    "pattern": "assembly",
    "assembly": "factor / solve",
    "factor": "probe",
    "setup": "solve",
    "probe": "solve",
    "solve": "post",
}


class _Phases(dict):
    """Phase timings (s); recording one reports the next to the reporter ``rep``."""

    def __init__(self, rep, items=()):
        super().__init__(items)
        self.rep = rep

    def __setitem__(self, key, value):
        super().__setitem__(key, value)
        if self.rep is not None and key in _NEXT_PHASE:
            self.rep.phase(_NEXT_PHASE[key])


# --------------------------------------------------------------------------- the handle


class PreparedSolver:
    """A packing and a contact law prepared for many solves (see the module docstring).

    Made by :func:`prepare`; do not construct directly. Attributes: ``packing``, ``law``,
    ``constrained`` (N, k) bool, ``route`` (``"direct"``, ``"cholmod"``, ``"amg"``,
    ``"cg"``, ``"block_cg"``), ``gain`` (:attr:`gain`), ``phases`` (what preparing cost, s) and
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
        # the first solve reports the preparation's phases (and its progress) too
        self._rep = getattr(phases, "rep", None)
        self._solves = 0
        self._last = None  # the last solution q (n,)
        self.spread = spread

    @property
    def route(self) -> str:
        return self._system.route

    @property
    def gain(self) -> float:
        """~1 / lambda_min of the Jacobi-scaled K, certified below ``MAX_GAIN``: the
        spectral probe's gain (a factor's probe; an iterative route's after its first
        solve, NaN before). An iterative system certified by its contact stiffnesses
        (``stats.info`` ends ``regular by: contacts``) runs no probe: its gain is that of
        its first load solve (at least 1), a lower estimate. After an update that keeps
        the certificate (``reused`` holds ``"probe"``): the old gain times
        ``rho_max / rho_min``."""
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
        p = self.packing
        N, d = p.num_particles, p.dim
        r = dofs_per_particle(d) - d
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
        warn = warn_imbalance and isinstance(self.fixed, str) and self.prescribed is None
        imbalance = load_imbalance(p, F_u, F_w, warn, stacklevel=2)
        F = np.concatenate([F_u, F_w], axis=1).reshape(-1)
        qc = np.where(self.constrained, values, 0.0).reshape(-1)
        return self._solution(F, qc, imbalance, t0)

    def _dofs(self, F: np.ndarray, qc: np.ndarray, phases: dict):
        """The dofs q (n,) of loads F (n,) and prescribed values qc (n,) (natural order) and
        the :class:`SolveStats`; an iterative route's first solve also probes."""
        sysm = self._system
        free = sysm.free
        b = np.where(free, F - sysm.Kmul(qc), 0.0)
        ts = time.perf_counter()
        rhs = sysm.sc * b
        # the last solution (of this preparation or the one it updated) as the start of
        # the iterations: a springs-only update solving the same loads starts near
        guess = None if self._last is None else np.where(free, self._last / sysm.sc, 0.0)
        x, st = sysm.linear(rhs, self.tol, _xcap(rhs, np.ones(len(free)), free), guess=guess)
        phases["solve"] = time.perf_counter() - ts
        if not np.isfinite(sysm.gain):  # an iterative route's spectral probe, once
            tp = time.perf_counter()
            sysm.gain = _probe(sysm, self.packing.dim, self.tol)
            phases["probe"] = time.perf_counter() - tp
        if st.converged and st.residual > MAX_RESIDUAL:  # failed: the caller asked for it
            raise SingularSystemError(
                f"the {st.solver} solve left a relative residual of {st.residual:.3g} (> "
                f"{MAX_RESIDUAL:g}): the system is singular or nearly so (a mechanism).",
                kind="mechanism",
            )
        q = np.where(free, sysm.sc * x, qc)
        self._last = q
        return q, st

    def _solution(self, F, qc, imbalance, t0: float, *, started=None) -> DiscreteSolution:
        """Solve and build the solution (:func:`.solution.host_solution`). The first solve
        reports what preparing cost (as one solve_discrete call would; its wall time counts
        from ``started``, by default ``t0`` less the preparation's phases) and ends the
        progress report; later ones only their own work since ``t0``, ``"prepared"`` among
        what they reused."""
        first = self._solves == 0
        self._solves += 1
        phases = _Phases(self._rep if first else None, self.phases.items() if first else ())
        try:
            q, st = self._dofs(F, qc, phases)
            reused = self.reused if first else self.reused + ("prepared",)
            start = t0 - sum(self.phases.values()) if first else t0
            start = start if started is None else started
            sol = host_solution(
                self.packing,
                self.law,
                q,
                self._system.Kmul(q),
                F,
                self.constrained,
                imbalance,
                st,
                phases,
                reused,
                start,
            )
        except BaseException as exc:
            if first and self._rep is not None:
                self._rep.close(f"failed ({type(exc).__name__})")
            raise
        if first and self._rep is not None:
            self._rep.close()
        return sol

    def resolve(self, G: np.ndarray) -> np.ndarray:
        """``x`` with ``K_ff x_f = g_f``, 0 on the constrained dofs (G (n,) or (n, m)), by
        the prepared factor, hierarchy or iteration (the backward solve of
        :func:`jaxgran.discrete.solve_discrete` under ``jax.grad``)."""
        return resolve(self._system, G, self.tol)

    def Kmul(self, q: np.ndarray) -> np.ndarray:
        """``K q`` (n,), natural dof order."""
        return self._system.Kmul(q)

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
        is reassembled into them. refactor: ``"auto"`` keeps the old factor (AMG: the old
        hierarchy) as CG's preconditioner while :func:`stiffness_spread` of the contact stiffnesses is within
        :data:`REUSE_SPREAD` (and the old probe then certifies the new system), else
        refactors (and probes); ``True`` always refactors; ``False`` always keeps the
        factor. progress: as for :func:`prepare` (reported at the first solve's end)."""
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
        phases = _Phases(reporter(progress, f"update ({p.num_particles} particles)"))
        lo, hi = law_spread(self.law, law, p)
        ok = np.isfinite(lo) and lo > 0 and hi > 0
        certified = bool(ok and old.gain * hi / lo <= MAX_GAIN)
        phases["spread"] = time.perf_counter() - t0
        system = _build(
            p, law, self.constrained, self.solver_instance, old.route, self.tol, phases, prev=old
        )
        keep = (old.fact is not None or old.ml is not None) and (
            refactor is False or (refactor == "auto" and certified and hi / lo <= REUSE_SPREAD)
        )
        tp = time.perf_counter()
        if keep:
            _keep_preconditioner(system, old)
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
        elif system.fact is not None and system.certificate != "contacts":
            system.gain = _probe(system, p.dim, self.tol)
        phases["probe"] = time.perf_counter() - tp
        up = PreparedSolver(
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
        up._last = self._last
        return up

    @property
    def solver_instance(self):
        return self._system.base if self._system.base is not None else self._system.slv


def _keep_preconditioner(system: _System, old: _System) -> None:
    """The old factor (or one V-cycle of the old AMG hierarchy) as the preconditioner of CG
    on the new system, rescaled from the old Jacobi scaling to the new one."""
    if old.prec is not None:
        prec, Dr0 = old.prec
    else:
        prec = old.fact if old.fact is not None else _Cycle(old.ml)
        Dr0 = np.ones(len(old.sc))
    o = system.order
    ratio = old.sc / system.sc if o is None else (old.sc / system.sc)[o]
    system.prec = (prec, Dr0 * ratio)
    if old.fact is not None:
        system.fact = old.fact
        system.reused += ("factor",)
    else:
        system.ml = old.ml
        system.reused += ("hierarchy",)


def _prepared(
    packing,
    law,
    constrained,
    slv,
    tol,
    phases,
    *,
    pattern=None,
    fixed=None,
    prescribed=None,
    solver=None,
    ahead=None,
):
    """The :class:`PreparedSolver` of a checked set-up (constrained (N, k), the solver
    instance ``slv``, made from the user's ``solver``): blocks, pattern, assembly, factor or
    AMG setup, and a factor's probe. ``prescribed``: (the user's argument, values (N, k));
    ``ahead``: the solver's analysis, started before the checks
    (:func:`.routes.analysis_ahead`). Shared by :func:`prepare`,
    :func:`jaxgran.discrete.solve_discrete` and its differentiable route."""
    route = _route(slv)
    system = _build(packing, law, constrained, slv, route, tol, phases, pattern=pattern,
                    ahead=ahead)  # fmt: skip
    compile_post_ahead(packing, _law_arrays(law, packing.num_contacts))  # beside the factor
    tp = time.perf_counter()
    if route not in ("cg", "block_cg"):
        _factor(system, packing)
        phases["setup" if route == "amg" else "factor"] = time.perf_counter() - tp
    if system.fact is not None and system.certificate != "contacts":
        tp = time.perf_counter()  # a factor's probe is one more right-hand side, now
        system.gain = _probe(system, packing.dim, tol)
        phases["probe"] = time.perf_counter() - tp
    # iterative routes probe after their first load solve, as solve_discrete does (a solve
    # that cannot converge then raises ConvergenceError, not a singular-system error); a
    # system certified by its contact stiffnesses takes its gain from that solve instead
    values = np.zeros(constrained.shape) if prescribed is None else prescribed[1]
    user = None if prescribed is None else prescribed[0]
    solver = slv if solver is None else solver
    return PreparedSolver(
        packing, law, fixed, user, constrained, values, solver, tol, system, phases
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
        progress: as for solve_discrete: None, True or a callable receiving
            :class:`jaxgran.progress.ProgressEvent` at every phase of the preparation and
            of the first solve (which ends the report); ``.phases`` holds the timings.

    Raises what solve_discrete raises before and during its factorization: LoadError,
    ContactLawError, SingularSystemError (rattlers, unsupported clusters, mechanisms: the
    same checks and the same spectral probe, paid once here rather than at every solve).
    """
    if not isinstance(packing, Packing):
        raise TypeError(f"packing must be a Packing, got {type(packing).__name__}")
    t0 = time.perf_counter()
    N, M, d = packing.num_particles, packing.num_contacts, packing.dim
    phases = _Phases(reporter(progress, f"prepare ({N} particles)"))
    phases.rep.phase("checks")
    law.check_size(M)
    slv = _solver(solver, tol, N * dofs_per_particle(d), d)
    ahead = analysis_ahead(packing, slv, pattern)  # PARDISO's, beside the checks and blocks
    constrained, values = _parse_constraints(packing, fixed, prescribed)
    _check_supports(packing, constrained)
    phases["checks"] = time.perf_counter() - t0
    opts = dict(pattern=pattern, fixed=fixed, prescribed=(prescribed, values), solver=solver)
    opts["ahead"] = ahead
    return _prepared(packing, law, constrained, slv, tol, phases, **opts)
