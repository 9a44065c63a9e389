"""Quasi-static incremental loading along a path (the driver).

:func:`load_path` runs a list of targets (:mod:`.paths`) on a free or periodic packing with
a :class:`~.contact.FrictionalLaw`, increment by increment (:func:`.newton.solve_increment`),
and records the outputs of every converged increment (:class:`.outputs.PathResult`).

Small displacements, linearized geometry about the reference (as Chang & Liao 1990): the
reference positions, normals, contact points and branch vectors are used throughout and not
updated; contacts are the packing's pairs (touching, overlapping, or candidates with a
positive gap, which form when the gap closes) and stay the same pairs -- the sparsity
pattern holds for the whole path. The geometric stiffness of the carried forces is not
included (it is second order in the displacements).

Increment control: a target is reached in ``steps`` equal increments; an increment that
fails is cut in half, up to ``max_cuts`` times, and the nominal size is restored after a
success. The reference state carries the contact forces given (``force``/``couple``, e.g.
from a DEM file) or none; an isotropic compression computed here is a first target
(:func:`.paths.isotropic`) or :func:`prestress`.
"""

from __future__ import annotations

import numpy as np

from ..conventions import float64
from ..errors import ContactLawError, ConvergenceError, OptionError, SingularSystemError
from ..io.demstate import DEMState
from ..progress import reporter
from .contact import FrictionalLaw, initial_state, stored_energy
from .dem import dem_reference
from .lu import FACTORS
from .newton import LinearSolver, _frozen, solve_increment
from .outputs import Recorder
from .paths import initial_controls, isotropic, to_segment
from .sensitivity import Sensitivity
from .system import build_system, evaluate

__all__ = ["load_path", "prestress"]


def _pinned(system) -> int:
    return int(np.argmax(np.bincount(np.concatenate([system.a, system.b]), minlength=system.N)))


def _attempt(max_cuts: int, cuts: int, *args, **kwargs):
    """``(increment, cuts)``: :func:`.newton.solve_increment`, or ``(None, cuts + 1)`` when it
    fails and the increment may still be halved; past ``max_cuts`` halvings its error."""
    try:
        return solve_increment(*args, **kwargs), cuts
    except (ConvergenceError, SingularSystemError) as exc:
        if cuts + 1 > max_cuts:
            raise type(exc)(f"{exc} (after {max_cuts} halvings of the increment)") from exc
        return None, cuts + 1


def _reference_state(packing, system, force, couple, gaps):
    """The reference :class:`~.contact.ContactState`: the carried forces and couples, and
    the gaps (``"packing"``, ``"zero"`` or an array (M,)); touching to round-off (a lattice)
    counts as touching: gaps below 1e-9 radii."""
    if isinstance(gaps, str):
        if gaps not in ("packing", "zero"):
            raise OptionError(f"gaps must be 'packing' or 'zero', got {gaps!r}")
        gaps = np.asarray(packing.gaps) * (gaps == "packing")
    gaps = np.where(gaps > 1e-9 * float(np.mean(np.asarray(packing.radii))), gaps, 0.0)
    return initial_state(system.normals, force, couple, gap=gaps)


@float64(transformable=False)
def load_path(
    packing,
    law: FrictionalLaw,
    path,
    *,
    force=None,
    couple=None,
    state=None,
    tol: float = 1e-11,
    maxiter: int = 60,
    max_cuts: int = 6,
    tangent_steps="all",
    sensitivities=(),
    tape=None,
    gaps: str = "packing",
    factor: str = "auto",
    progress=None,
):
    """Run the load ``path`` (a list of targets) and return a :class:`.outputs.PathResult`.

    Args:
        packing: :class:`~jaxgran.Packing` or :class:`~jaxgran.periodic.PeriodicPacking`;
            or a :class:`~jaxgran.io.DEMState` (:func:`jaxgran.io.read_dem`): its packing,
            its contact forces as the reference and its overlaps as the gaps (:mod:`.dem`).
        law: :class:`~.contact.FrictionalLaw` (parameters scalar or per contact).
        path: list of :class:`.paths.CellTarget` (periodic) or :class:`.paths.ParticleTarget`.
        force, couple: (M, d), (M, r) forces/couples the reference carries (on a, tension
            positive); or ``state``, a :class:`~.contact.ContactState` (e.g. a previous
            result's ``final_state``) -- in both cases the reference is taken to be in
            equilibrium under the loads its internal forces define.
        tol: Newton tolerance on the unbalanced force relative to the load scale.
        maxiter, max_cuts: Newton iterations per increment; increment halvings allowed.
        tangent_steps: ``"all"`` or indices of recorded steps (0 = reference) at which the
            consistent tangent, [C] and the stability measures are computed.
        gaps: ``"packing"`` (the packing's gaps: pairs apart are candidates that form when
            the gap closes) or ``"zero"`` (every listed pair touches at the reference, as the
            linear methods of jaxgran take them), or an array (M,) of gaps (a DEM state's).
        factor: the sparse LU of the tangent (:mod:`.lu`): ``"auto"`` (``"pardiso32"`` from
            20,000 rows when pypardiso is installed, else SuperLU), ``"pardiso"``,
            ``"pardiso32"`` (its single-precision factor as the GMRES preconditioner) or
            ``"superlu"``.
        sensitivities: names of scalar law parameters (``"mu"``, ``"kn"``, ``"ks"``, ``"G"``)
            whose derivatives of every output stress are carried along the path
            (:mod:`.sensitivity`).
        tape: a :class:`.adjoint.PathTape` that records what the adjoint sweep
            (:func:`.adjoint.path_gradient`) needs: gradients of any stress objective.
        progress: ``progress=`` as :mod:`jaxgran.progress`.

    Raises :class:`~jaxgran.errors.ConvergenceError` naming the increment, the unbalanced
    force and the contacts that keep flipping status."""
    if not isinstance(law, FrictionalLaw):
        raise ContactLawError(f"load_path needs a FrictionalLaw, got {type(law).__name__}")
    if factor not in FACTORS:
        raise OptionError(f"factor must be one of {FACTORS}, got {factor!r}")
    if isinstance(packing, DEMState):
        packing, force, couple, gaps = dem_reference(packing, force, couple, gaps)
    system = build_system(packing)
    law.check_size(system.M)
    if state is None:
        state = _reference_state(packing, system, force, couple, gaps)
    pinned = _pinned(system) if system.periodic else None
    prescribed, _ = initial_controls(system, pinned)
    x = np.zeros(system.size)
    out = evaluate(system, law, state, np.zeros(system.size))
    loads = out["F"].copy()  # the reference is in equilibrium under its own forces
    linear = LinearSolver(system, factor=factor)
    sens = Sensitivity(system, law, sensitivities) if sensitivities else None
    if tape is not None:
        tape.bind(system, law, state, linear)
    trackers = [t for t in (sens, tape) if t is not None]
    rec = Recorder(system, law, tangent_steps)
    rec.record(x, out, state, prescribed, loads, None, linear, sens)
    segments, controls = [], prescribed
    for target in path:
        segments.append(to_segment(system, target, controls))
        controls = segments[-1].prescribed
    total = sum(s.steps for s in segments)
    rep = reporter(progress, "load path", total, unit="increment")
    for si, seg in enumerate(segments):
        new_free = ~seg.prescribed
        start_loads = np.where(new_free & prescribed, out["F"], loads)
        end_loads = np.where(np.isnan(seg.load), start_loads, seg.load)
        x_start = x.copy()
        for t in trackers:
            t.start_segment(new_free & prescribed, np.isnan(seg.load))
        prescribed = seg.prescribed
        lam, nominal = 0.0, 1.0 / seg.steps
        dlam, cuts, last = nominal, 0, None
        while lam < 1.0 - 1e-14:
            lam_n = min(1.0, lam + dlam)
            x_t = x_start + lam_n * seg.dx
            F_t = start_loads + lam_n * (end_loads - start_loads)
            label = f"increment {rec.count} (target {si} {seg.name!r}, load factor {lam_n:.4g})"
            # predictor: the free unknowns continue the last increment of this target
            guess = None if last is None else x + (x - last[0]) * ((lam_n - lam) / last[1])
            inc, cuts = _attempt(
                max_cuts, cuts, system, law, state, x, prescribed, x_t, F_t,
                tol=tol, maxiter=maxiter, linear=linear, label=label, guess=guess,
            )  # fmt: skip
            if inc is None:  # cut the increment in half
                dlam *= 0.5
                last = None
                continue
            if trackers:
                free = ~prescribed & ~_frozen(inc.out, system, prescribed)
                for t in trackers:
                    t.advance(state, x, inc, prescribed, lam_n, free, linear)
            rec.record(inc.x, inc.out, inc.state, prescribed, F_t, (x, state, loads), linear, sens,
                       segment=si, lam=lam_n, iterations=inc.iterations)  # fmt: skip
            last = (x, lam_n - lam)
            x, state, out, loads = inc.x, inc.state, inc.out, F_t
            lam = lam_n
            dlam = min(nominal, 2.0 * dlam)
            rep.advance(1)
    rep.close()
    return rec.result(final_state=state, x=x, pinned=pinned)


@float64(transformable=False)
def prestress(packing, law: FrictionalLaw, pressure: float, *, steps: int = 5, **kwargs):
    """The state after isotropic compression of a periodic cell to ``pressure`` (a reference
    carrying forces, computed here): the :class:`~.contact.ContactState` at the end."""

    res = load_path(packing, law, [isotropic(pressure, d=packing.dim, steps=steps)], **kwargs)
    return res.final_state


def energy_of(law, state, normals) -> float:
    """Total stored energy of a state (a convenience for checks)."""
    return float(np.sum(stored_energy(law, state.f, state.m, normals)))
