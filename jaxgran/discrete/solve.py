"""The discrete method of Chang & Liao (1990), section 2: solve eqns 7-10 for a packing.

Particle equilibrium (eqns 7-8) with the contact law (eqns 3-6) and the kinematics (eqns
1-2) gives ``K q = F`` (eqns 9-10), ``q = (u, omega)`` particle by particle and ``F`` the
external forces and moments on the particles. With some dofs constrained (fixed supports,
prescribed motions) the free dofs solve ``K_ff q_f = F_f - K_fc q_c`` and the constrained
dofs carry the reactions ``R = K q - F``. Shapes: N particles, M contacts, d, r, k = d + r.

Singular systems are detected and explained before any solve (:mod:`.checks`). The pieces:
:mod:`.inputs` (loads and supports), :mod:`.routes` (the host solvers), :mod:`.differentiable`
(the custom VJP that makes :func:`solve_discrete` transformable, and the pure-JAX
:func:`solve_displacements`), :mod:`.solution` (:class:`DiscreteSolution`).
"""

from __future__ import annotations

import time
from collections.abc import Mapping

import jax
import jax.numpy as jnp
import numpy as np

from ..conventions import float64, rotation_dim
from ..errors import TransformError
from ..law import ContactLaw
from ..packing import Packing
from ..progress import reporter
from .assembly import BlockPattern, StiffnessPattern, _check_law, _law_arrays
from .checks import (  # noqa: F401  (re-exported: the constants and probe helpers live here)
    FLOPPY,
    MAX_GAIN,
    MAX_RESIDUAL,
    ZERO_STIFFNESS,
    _check_supports,
    _gain,
    _probe_load,
    probe_tolerance,
)
from .differentiable import host_dofs, solve_displacements
from .inputs import (  # noqa: F401  (re-exported for callers of the old module)
    _parse_constraints,
    _parse_loads,
    load_imbalance,
    net_load,
    traced_constraints,
    traced_loads,
)
from .prepared import _Phases, _prepared
from .prepared_system import _solver
from .routes import HostSetup, _fields_jit, analysis_ahead
from .solution import DiscreteSolution, LoadImbalance, LoadImbalanceWarning

__all__ = [
    "DiscreteSolution",
    "LoadImbalance",
    "LoadImbalanceWarning",
    "solve_discrete",
    "solve_displacements",
]


def _has_tracer(tree) -> bool:
    """Whether ``tree`` holds a JAX tracer (dict values searched whatever their keys)."""
    if isinstance(tree, Mapping):
        return any(_has_tracer(v) for v in tree.values())
    if isinstance(tree, (tuple, list)):
        return any(_has_tracer(v) for v in tree)
    try:
        leaves = jax.tree_util.tree_leaves(tree)
    except (TypeError, ValueError):
        return False
    return any(isinstance(x, jax.core.Tracer) for x in leaves)


def _loads(packing: Packing, forces, moments):
    """(F_u (N, d), F_w (N, r)): numpy when concrete (every value checked), JAX if traced."""
    N, d = packing.num_particles, packing.dim
    r = rotation_dim(d)
    if _has_tracer((forces, moments)):
        return traced_loads(forces, "forces", N, d, d), traced_loads(moments, "moments", N, r, d)
    return _parse_loads(forces, "forces", N, d, d), _parse_loads(moments, "moments", N, r, d)


def _traced_solution(packing, law, q, F, constrained, imbalance, phases):
    """The :class:`DiscreteSolution` (JAX arrays, transformable) of traced dofs q (n,)."""
    N, d = packing.num_particles, packing.dim
    k = d + rotation_dim(d)
    free = jnp.asarray(~constrained.reshape(-1))
    law_a = _law_arrays(law, packing.num_contacts)
    R, Ftot, residual, u, omega, f, m, ws, wr, work = _fields_jit(packing, law_a, q, F, free)
    Ft = Ftot.reshape(N, k)
    phases.rep.close()
    return DiscreteSolution(
        packing=packing,
        law=law,
        u=u,
        omega=omega,
        contact_forces=f,
        contact_couples=m,
        reactions=R.reshape(N, k),
        constrained=constrained,
        external_forces=Ft[:, :d],
        external_moments=Ft[:, d:],
        residual=residual,
        energy_stretch=ws,
        energy_rotation=wr,
        energy_total=ws + wr,
        external_work=work,
        load_imbalance=imbalance,
        stats=None,
    )


def _prepare(packing, law, forces, moments, prescribed, fixed, solver, tol, pattern, warn, phases):
    """Parse and check the inputs (numpy, eagerly even inside the user's ``jit``): the host
    set-up, the loads F (n,), the prescribed values qc (n,) and the load imbalance."""
    t_start = time.perf_counter()
    with jax.ensure_compile_time_eval():
        _check_law(law, packing.num_contacts)
        traced = _has_tracer((law, forces, moments, prescribed))
        n = packing.num_particles * (packing.dim + rotation_dim(packing.dim))
        slv = _solver(solver, tol, n, packing.dim, traced)
        ahead = None if traced else analysis_ahead(packing, slv, pattern)  # PARDISO's
        F_u, F_w = _loads(packing, forces, moments)
        if _has_tracer(prescribed):
            constrained, values = traced_constraints(packing, fixed, prescribed)
        else:
            constrained, values = _parse_constraints(packing, fixed, prescribed)
        warn = warn and isinstance(fixed, str) and prescribed is None
        imbalance = load_imbalance(packing, F_u, F_w, warn, stacklevel=4)
        _check_supports(packing, constrained)  # rattlers and unsupported clusters (numpy only)
        phases["checks"] = time.perf_counter() - t_start
        setup = HostSetup(packing, constrained, slv, pattern, phases, tol, ahead=ahead)
        xp = jnp if traced else np
        F = xp.concatenate([F_u, F_w], axis=1).reshape(-1)
        qc = xp.where(constrained, values, 0.0).reshape(-1)
    return setup, F, qc, imbalance, traced


@float64
def solve_discrete(
    packing: Packing,
    law: ContactLaw,
    *,
    forces=None,
    moments=None,
    prescribed=None,
    fixed="centroid",
    solver="auto",
    tol: float = 1e-10,
    pattern: StiffnessPattern | BlockPattern | None = None,
    warn_imbalance: bool = True,
    progress=None,
) -> DiscreteSolution:
    """Solve the discrete method's equilibrium equations (eqns 7-10) for a packing.

    Args:
        packing: the packing (N particles, M contacts).
        law: any :class:`jaxgran.law.ContactLaw` (scalar or per-contact parameters), e.g.
            :class:`~jaxgran.law.LinearContactLaw` or a :class:`~jaxgran.law.Prestressed` law.
        forces: (N, d) external forces at the particle centers, or ``{particle: (d,)}``.
        moments: (N, r) external moments (2D: (N, 1) or (N,)), or ``{particle: (r,)}``.
        prescribed: prescribed motions, ``{(particle, dof): value}`` (dof an index
            0..k-1 or a label of :func:`jaxgran.conventions.dof_labels`, e.g. ``"u_x"``), or
            an (N, k) array with NaN at free dofs. A prescribed value overrides the 0 of
            ``fixed`` on the same dof.
        fixed: ``"centroid"`` (default) holds every dof of the particle nearest the
            packing's origin (among particles with contacts): it removes the rigid-body
            motions, and the results are relative to that particle as in the paper; with
            self-equilibrated loads its reaction is zero. ``None``: no support. A list of
            particle indices (or an (N,) boolean mask): hold those particles.
        solver: ``"direct"`` (SuperLU on a nested-dissection ordered matrix), ``"cholmod"``
            (CHOLMOD, ``jaxgran[cholmod]``), ``"amg"`` (pyamg AMG-CG, ``jaxgran[amg]``), ``"cg"``
            (matrix-free Jacobi-preconditioned CG in JAX), ``"auto"`` (CG on an accelerator;
            on a CPU CHOLMOD or SuperLU, AMG for large systems: see :func:`get_solver`) or a solver instance (:class:`DirectSolver`, :class:`CGSolver`).
        tol: CG tolerance (relative residual).
        pattern: a pattern of this packing to reuse: :class:`StiffnessPattern` (direct
            solver, or CHOLMOD with a natural-order one) or :class:`BlockPattern` (AMG). By
            default the pattern is computed (nested-dissection CSR for the direct solver,
            natural-order BSR for AMG, which works on the ``(k, k)`` blocks directly) and
            reused by the next call on the same packing (a one-entry cache).
        warn_imbalance: warn (:class:`LoadImbalanceWarning`) when the loads are not
            self-equilibrated and the only support is ``fixed="centroid"``.
        progress: None (silent), True (a phase line on stderr) or a callable receiving
            :class:`jaxgran.progress.ProgressEvent` at every phase (checks, blocks,
            pattern, assembly, factor, solve, post); see :mod:`jaxgran.progress`.

    Returns a :class:`DiscreteSolution`.

    Transformable: ``jax.grad``, ``jax.jacrev``, ``jax.vmap`` and ``jax.jit`` of a function
    of the result work with respect to the law's parameters, the loads (``forces``,
    ``moments``: arrays or dicts) and the prescribed values (``prescribed`` as a dict), with
    x64 on. The packing, ``fixed`` and the keys of ``prescribed`` stay concrete (for
    derivatives with respect to the positions use :func:`solve_displacements`). Under a
    transformation the array fields (``u``, ``omega``, ``contact_forces``,
    ``contact_couples``, ``reactions``, ``external_forces``, ``external_moments``,
    ``residual``, the energies, ``external_work``, ``load_imbalance.force``/``moment``) are
    JAX arrays and transformable, as are :meth:`DiscreteSolution.stress_measures` and
    :meth:`DiscreteSolution.stress_from_loads`; ``stats`` is ``None`` and
    ``load_imbalance.balanced`` is ``None`` for traced loads (no imbalance warning). The
    solve runs on the host with the chosen solver (``"auto"``: SuperLU or CHOLMOD on a CPU,
    the CG on an accelerator) and every check below; the backward pass reuses its
    factorization (or hierarchy, or CG) for one extra solve
    (:mod:`jaxgran.discrete.differentiable`). ``vmap`` over loads or prescribed values
    factors once; over law parameters it loops, one factorization per law. Forward mode
    (``jax.jvp``, ``jacfwd``) is not supported. Under ``jit`` an error of the solve is raised
    by the host callback (its message kept). Reverse-mode derivatives are exact to the
    solve's residual.

    Raises:
        LoadError: loads or prescribed motions of the wrong shape, NaN, out of range.
        ContactLawError: per-contact constants of the wrong length.
        SingularSystemError: the same from every solver. Before solving, for rattlers
            (``kind="rattler"``), clusters whose rigid-body motions are not all stopped
            (``"unsupported"``), free dofs without stiffness and floppy particles (one that
            can move alone; ``"mechanism"``). Then a spectral check, a random probe load
            ``w`` (every dof in its own stiffness scale) solved with the same factor or
            iteration (every route skips it when the contact stiffnesses certify K_ff
            regular, :func:`.checks.contact_certificate`: every ``S_c`` positive definite,
            no carried forces; ``stats.info`` ends ``regular by: contacts``, else ``regular
            by: probe``): a factor that fails, a probe answer more than ``MAX_GAIN`` times load
            / stiffness, an iterative probe that breaks down, blows up or cannot reach
            :func:`probe_tolerance` (a singular K keeps ``w``'s null-space part in the
            residual), or a residual above 1e-8 (``"mechanism"``, naming the particles that
            move where the solver can tell). The probe costs a second right-hand side for
            SuperLU and CHOLMOD (0.35 s and 0.08 s of 14 s at 1e5 disks) and a second,
            looser CG for AMG and CG where it runs (at 1e5 disks, 2 CPU cores: AMG 5.7 s
            beside the 8.9 s solve; Jacobi CG 137 s beside 157 s).
        ConvergenceError: CG did not converge (unless the solver has
            ``raise_on_failure=False``).

    Every solver works on the Jacobi-scaled system ``S K S y = S b``, ``q = S y``
    (``S = diag(K)^(-1/2)``): its residuals and stopping tests are unit-free, so the same
    packing in other units gives the same answer. ``stats.residual`` is the scaled one.
    """
    t_start = time.perf_counter()
    if not isinstance(packing, Packing):
        raise TypeError(f"packing must be a Packing, got {type(packing).__name__}")
    if _has_tracer(packing):
        raise TransformError(
            "solve_discrete differentiates with respect to the law, the loads and the "
            "prescribed values, not the packing (it got traced positions or radii); for "
            "derivatives with respect to the positions use jaxgran.discrete.solve_displacements"
        )
    N = packing.num_particles
    phases = _Phases(reporter(progress, f"solve_discrete ({N} particles)"))
    phases.rep.phase("checks")
    setup, F, qc, imbalance, traced = _prepare(
        packing,
        law,
        forces,
        moments,
        prescribed,
        fixed,
        solver,
        tol,
        pattern,
        warn_imbalance,
        phases,
    )
    constrained = setup.constrained
    if traced:
        q = host_dofs(setup, law, F, qc)
        return _traced_solution(packing, law, q, F, constrained, imbalance, phases)
    prep = _prepared(packing, law, constrained, setup.slv, tol, phases, pattern=pattern,
                     ahead=setup.ahead)  # fmt: skip
    return prep._solution(F, qc, imbalance, t_start, started=t_start)
