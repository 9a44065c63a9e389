"""The discrete method of Chang & Liao (1990), section 2: solve eqns 7-10 for a packing.

Particle equilibrium (eqns 7-8) with the contact law (eqns 3-6) and the kinematics (eqns
1-2) gives ``K q = F`` (eqns 9-10), ``q = (u, omega)`` particle by particle and ``F`` the
external forces and moments on the particles. With some dofs constrained (fixed supports,
prescribed motions) the free dofs solve ``K_ff q_f = F_f - K_fc q_c`` and the constrained
dofs carry the reactions ``R = K q - F``. Shapes: N particles, M contacts, d, r, k = d + r.

Singular systems are detected and explained before any solve (:func:`solve_discrete`).
"""

from __future__ import annotations

import time
import warnings
import weakref
from collections.abc import Mapping

import jax
import jax.numpy as jnp
import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from ..conventions import (
    dof_labels,
    dofs_per_particle,
    float64,
    levi_civita,
    pytree_dataclass,
    rotation_dim,
)
from ..energy import contact_forces as _contact_forces
from ..energy import energy_split, strain_energy
from ..errors import ConvergenceError, LoadError, SingularSystemError
from ..kinematics import split_dofs
from ..law import LinearContactLaw
from ..packing import Packing
from ..progress import reporter
from ..stress import StressMeasures, stress_from_loads, stress_measures
from .assembly import (
    BlockPattern,
    StiffnessPattern,
    _check_pattern,
    _law_arrays,
    assemble,
    assemble_bsr,
    block_pattern,
    contact_blocks,
    stiffness_diagonal,
    stiffness_pattern,
)
from .solvers import (
    DirectSolver,
    MatrixFreeOperator,
    SolveStats,
    SparseOperator,
    get_solver,
    solve_linear,
)

__all__ = [
    "DiscreteSolution",
    "LoadImbalance",
    "LoadImbalanceWarning",
    "solve_discrete",
    "solve_displacements",
]

#: a free dof whose stiffness (diagonal of K) is below this times the largest is a mechanism
ZERO_STIFFNESS = 1e-12
#: a direct solve whose relative residual stays above this is singular (a mechanism)
MAX_RESIDUAL = 1e-8
#: a random load whose solution is this many times larger than load / stiffness reveals a
#: (near) mechanism: condition numbers of real packings are far smaller, a zero pivot gives
#: about 1 / machine epsilon
MAX_GAIN = 1e13


_stress_contacts_jit = jax.jit(stress_measures)
_stress_loads_jit = jax.jit(stress_from_loads)


class LoadImbalanceWarning(UserWarning):
    """The applied loads are not self-equilibrated, so the support that only removes the
    rigid-body modes (``fixed="centroid"``) carries a reaction."""


@pytree_dataclass(static=("balanced",))
class LoadImbalance:
    """Net force (d,) and net moment about the origin (r,) of the applied loads,
    ``sum_a f^a`` and ``sum_a (m^a + X^a x f^a)``. ``balanced``: both vanish (to 1e-9 of the
    loads' own size); if not, the supports carry the difference as reactions."""

    force: np.ndarray
    moment: np.ndarray
    balanced: bool = True


@pytree_dataclass(static=("stats",))
class DiscreteSolution:
    """A solved state of the discrete method (eqns 7-10). A JAX pytree of numpy arrays.

    Fields (N particles, M contacts, k = d + r dofs a particle):
        packing, law: what was solved.
        u: (N, d) particle displacements. omega: (N, r) particle rotations.
        contact_forces: (M, d) contact forces ``f^c`` on particle a (tension positive).
        contact_couples: (M, r) contact couples ``m^c`` on particle a.
        reactions: (N, k) ``R = K q - F`` at constrained dofs (0 at free dofs).
        constrained: (N, k) bool, the constrained (fixed or prescribed) dofs.
        external_forces: (N, d) applied forces plus reaction forces.
        external_moments: (N, r) applied moments plus reaction moments.
        residual: () relative equilibrium residual ``||(K q - F)_free|| / ||F + R||``.
        energy_stretch, energy_rotation, energy_total: () strain energy of the stretch
            springs, of the rotation springs and their sum (Table 3 of the paper).
        external_work: () ``1/2 (F + R) . q`` (equals ``energy_total`` at equilibrium).
        load_imbalance: :class:`LoadImbalance` of the applied loads (reactions excluded).
        stats: the :class:`SolveStats` of the linear solve.
    """

    packing: Packing
    law: LinearContactLaw
    u: np.ndarray
    omega: np.ndarray
    contact_forces: np.ndarray
    contact_couples: np.ndarray
    reactions: np.ndarray
    constrained: np.ndarray
    external_forces: np.ndarray
    external_moments: np.ndarray
    residual: np.ndarray
    energy_stretch: np.ndarray
    energy_rotation: np.ndarray
    energy_total: np.ndarray
    external_work: np.ndarray
    load_imbalance: LoadImbalance
    stats: SolveStats | None = None

    @property
    def q(self) -> np.ndarray:
        """(N, k) the dofs ``[u, omega]`` of each particle."""
        return np.concatenate([np.asarray(self.u), np.asarray(self.omega)], axis=1)

    @float64
    def stress_measures(self) -> StressMeasures:
        """sigma, T, M from the contact forces and couples (eqns 45, 50, 58)."""
        return _stress_contacts_jit(
            self.packing, jnp.asarray(self.contact_forces), jnp.asarray(self.contact_couples)
        )

    @float64
    def stress_from_loads(self) -> StressMeasures:
        """sigma, T, M from the external forces and moments, reactions included (eqns 43,
        48, 56). Equal to :meth:`stress_measures` at equilibrium."""
        return _stress_loads_jit(
            self.packing, jnp.asarray(self.external_forces), jnp.asarray(self.external_moments)
        )


# --------------------------------------------------------------------------- input parsing


def _parse_loads(value, name: str, N: int, width: int, d: int) -> np.ndarray:
    """Loads as an (N, width) float array; ``value`` is None, an array or {particle: vec}."""
    out = np.zeros((N, width))
    if value is None:
        return out
    if isinstance(value, Mapping):
        for key, vec in value.items():
            try:
                p = int(key)
            except (TypeError, ValueError) as exc:
                raise LoadError(f"{name}: keys must be particle indices, got {key!r}") from exc
            if not 0 <= p < N:
                raise LoadError(f"{name}: particle {p} is out of range 0..{N - 1}", particles=[p])
            try:
                v = np.asarray(vec, dtype=np.float64).reshape(-1)
            except (TypeError, ValueError) as exc:
                raise LoadError(
                    f"{name} on particle {p} must be numeric: {exc}", particles=[p]
                ) from exc
            if v.shape != (width,):
                raise LoadError(
                    f"{name} on particle {p} must have {width} component(s) in {d}D, "
                    f"got shape {np.shape(vec)}",
                    particles=[p],
                )
            if not np.all(np.isfinite(v)):
                raise LoadError(
                    f"{name} on particle {p} is NaN or infinite: {v.tolist()}", particles=[p]
                )
            out[p] += v
        return out
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise LoadError(f"{name} must be a numeric ({N}, {width}) array or a dict: {exc}") from exc
    if width == 1 and arr.shape == (N,):
        arr = arr[:, None]
    if arr.shape != (N, width):
        raise LoadError(
            f"{name} must have shape ({N}, {width}) for {N} particles in {d}D, got {arr.shape}"
        )
    bad = np.nonzero(~np.isfinite(arr).all(axis=1))[0]
    if len(bad):
        raise LoadError(
            f"{name} is NaN or infinite at particle(s) {bad[:20].tolist()}"
            + (" ..." if len(bad) > 20 else ""),
            particles=bad,
        )
    return arr


def _nearest_to_origin(packing: Packing) -> int:
    """The particle nearest the origin among those with contacts (any, if none has)."""
    dist = np.linalg.norm(np.asarray(packing.X), axis=1)
    has = packing.contacts_per_particle() > 0
    if has.any():
        dist = np.where(has, dist, np.inf)
    return int(np.argmin(dist))


def _parse_constraints(packing: Packing, fixed, prescribed) -> tuple[np.ndarray, np.ndarray]:
    """(constrained (N, k) bool, values (N, k) float, 0 where free)."""
    N, d = packing.num_particles, packing.dim
    k = dofs_per_particle(d)
    labels = dof_labels(d)
    mask = np.zeros((N, k), dtype=bool)
    vals = np.zeros((N, k))
    if isinstance(fixed, str):
        if fixed != "centroid":
            raise LoadError(f"fixed must be 'centroid', None or particle indices, got {fixed!r}")
        mask[_nearest_to_origin(packing)] = True
    elif fixed is not None:
        idx = np.atleast_1d(np.asarray(fixed))
        if idx.dtype == bool:
            if idx.shape != (N,):
                raise LoadError(f"a boolean fixed mask must have shape ({N},), got {idx.shape}")
            idx = np.nonzero(idx)[0]
        if idx.size and not np.issubdtype(idx.dtype, np.integer):
            raise LoadError(f"fixed must hold particle indices, got {fixed!r}")
        out = idx[(idx < 0) | (idx >= N)]
        if len(out):
            raise LoadError(
                f"fixed names particle(s) {out[:20].tolist()} out of range 0..{N - 1}",
                particles=out,
            )
        mask[idx.astype(np.int64)] = True
    if prescribed is None:
        return mask, vals
    if isinstance(prescribed, Mapping):
        for key, value in prescribed.items():
            try:
                p, j = key
            except (TypeError, ValueError) as exc:
                raise LoadError(
                    f"prescribed keys must be (particle, dof) pairs, got {key!r}"
                ) from exc
            if isinstance(j, str):
                if j not in labels:
                    raise LoadError(
                        f"prescribed dof {j!r} of particle {p}: use one of {labels}",
                        particles=[p],
                    )
                j = labels.index(j)
            p, j = int(p), int(j)
            if not 0 <= p < N:
                raise LoadError(
                    f"prescribed: particle {p} is out of range 0..{N - 1}", particles=[p]
                )
            if not 0 <= j < k:
                raise LoadError(
                    f"prescribed: dof {j} of particle {p} is out of range 0..{k - 1}", particles=[p]
                )
            v = float(value)
            if not np.isfinite(v):
                raise LoadError(
                    f"prescribed {labels[j]} of particle {p} is NaN or infinite", particles=[p]
                )
            mask[p, j] = True
            vals[p, j] = v
        return mask, vals
    arr = np.asarray(prescribed, dtype=np.float64)
    if arr.shape != (N, k):
        raise LoadError(
            f"prescribed must be a dict or an ({N}, {k}) array with NaN at free dofs, "
            f"got shape {arr.shape}"
        )
    inf = np.nonzero(np.isinf(arr).any(axis=1))[0]
    if len(inf):
        raise LoadError(f"prescribed is infinite at particle(s) {inf[:20].tolist()}", particles=inf)
    given = ~np.isnan(arr)
    mask |= given
    vals[given] = arr[given]
    return mask, vals


# --------------------------------------------------------------------------- singularity checks


def _fmt(ids, limit: int = 20) -> str:
    ids = list(ids)
    return str(ids[:limit])[:-1] + (f", ... ({len(ids)} in all)]" if len(ids) > limit else "]")


def _check_supports(packing: Packing, constrained: np.ndarray, pattern_components=None) -> None:
    """Raise for rattlers with free dofs and clusters whose rigid-body motions the
    constrained dofs do not all stop (a rank test on the rigid-body modes, exact)."""
    N, d = packing.num_particles, packing.dim
    r = rotation_dim(d)
    nc = packing.contacts_per_particle()
    ratt = np.nonzero((nc == 0) & ~constrained.all(axis=1))[0]
    if len(ratt):
        raise SingularSystemError(
            f"particle(s) {_fmt(ratt)} have no contact (rattlers) and free dofs: nothing "
            "holds them. Remove them from the packing, or fix them (fixed=[...]).",
            particles=ratt,
            kind="rattler",
        )
    if pattern_components is None:
        con = np.asarray(packing.contacts)
        g = sp.csr_matrix((np.ones(len(con), np.int8), (con[:, 0], con[:, 1])), shape=(N, N))
        ncomp, lab = connected_components(g, directed=False)
    else:
        ncomp, lab = pattern_components
    # rigid-body modes (translations, rotations about X0) evaluated at the constrained dofs,
    # lengths scaled by the mean radius L so that the rows are O(1)
    X = np.asarray(packing.X)
    L = float(np.mean(np.asarray(packing.radii)))
    pi, ji = np.nonzero(constrained)
    w = np.bincount(lab[pi], minlength=ncomp).astype(float)
    X0 = np.stack([np.bincount(lab[pi], weights=X[pi, i], minlength=ncomp) for i in range(d)], 1)
    X0 = X0 / np.maximum(w, 1.0)[:, None]
    rel = (X[pi] - X0[lab[pi]]) / L  # (C, d)
    nrb = d + r
    # row of a constrained dof: the value of each mode there. Modes: translations e_i
    # (u = e_i), rotations e_m (omega = e_m, u = e_m x (X - X0)); a dof's index j equals the
    # column of the mode that moves it by 1 (u_j <-> translation j, omega <-> rotation).
    rows = np.zeros((len(pi), nrb))
    rows[np.arange(len(pi)), ji] = 1.0
    ui = np.nonzero(ji < d)[0]
    if d == 2:  # rotation about z: u = (-y, x)
        rows[ui, 2] = np.where(ji[ui] == 0, -rel[ui, 1], rel[ui, 0])
    else:  # u_i of rotation m: (e_m x x)_i = e_imk x_k
        rows[ui, d:] = np.einsum("cmk,ck->cm", levi_civita()[ji[ui]], rel[ui])
    gram = np.zeros((ncomp, nrb, nrb))
    np.add.at(gram, lab[pi], rows[:, :, None] * rows[:, None, :])
    ev = np.linalg.eigvalsh(gram)  # ascending
    bad = np.nonzero(ev[:, 0] <= 1e-9 * np.maximum(ev[:, -1], 1.0))[0]
    if len(bad):
        parts = np.nonzero(np.isin(lab, bad))[0]
        held = [int(np.sum(constrained[lab == c])) for c in bad[:5]]
        what = (
            "no constrained dof"
            if all(h == 0 for h in held)
            else "too few constrained dofs to stop all rigid-body motions"
        )
        raise SingularSystemError(
            f"{len(bad)} cluster(s) of particles connected by contacts have {what} "
            f"(constrained dofs per cluster: {held}{' ...' if len(bad) > 5 else ''}): "
            f"particle(s) {_fmt(parts)} can move rigidly. Fix a particle of each cluster "
            f"(fixed=[...]) or prescribe enough dofs ({d + r} independent ones in {d}D).",
            particles=parts,
            kind="unsupported",
        )


def _mechanism_error(dofs: np.ndarray, d: int, why: str) -> SingularSystemError:
    k = dofs_per_particle(d)
    labels = dof_labels(d)
    parts = np.unique(dofs // k)
    named = [f"particle {int(i // k)} {labels[int(i % k)]}" for i in dofs[:12]]
    more = f" ... ({len(dofs)} dofs in all)" if len(dofs) > 12 else ""
    return SingularSystemError(
        f"the stiffness matrix is singular: {why}: {', '.join(named)}{more}. Give the springs "
        "that resist these motions a stiffness (e.g. ks > 0 or G > 0 for rotations) or "
        "constrain these dofs (prescribed={(particle, dof): 0.0}).",
        particles=parts,
        kind="mechanism",
    )


# --------------------------------------------------------------------------- pattern cache

# the patterns (nested-dissection CSR for the direct solver, BSR for AMG) of the last packing
# solved, keyed by its contacts array (a weak reference: a packing that is gone frees its
# pattern at the next solve)
_LAST_PATTERN: list = []
_LAST_BLOCK_PATTERN: list = []


def _solve_assembled(slv, A: sp.spmatrix, b: np.ndarray, phases: dict):
    """``A x = b`` by a matrix solver (CHOLMOD, AMG); a residual above MAX_RESIDUAL is a
    (near) mechanism. Records the ``solve`` phase."""
    tp = time.perf_counter()
    x, stats = slv.solve(SparseOperator(A), b)
    phases["solve"] = time.perf_counter() - tp
    if stats.residual > MAX_RESIDUAL:
        raise SingularSystemError(
            f"the {stats.solver} solve left a relative residual of {stats.residual:.3g} "
            f"(> {MAX_RESIDUAL:g}): the system is singular or nearly so (a mechanism).",
            kind="mechanism",
        )
    return x, stats


def _cached(packing: Packing, cache: list, make):
    """``make(packing)``, reused while the same contacts array (the same packing, or one made
    by ``replace`` of other fields) is solved again, e.g. in a sweep over spring constants or
    loads (a one-entry cache)."""
    con = packing.contacts
    if cache:
        ref, pos_ref, pat = cache[0]
        if ref() is con and pos_ref() is packing.positions and pat.matches(packing):
            return pat
    pat = make(packing)
    try:
        cache[:] = [(weakref.ref(con), weakref.ref(packing.positions), pat)]
    except TypeError:  # arrays that do not support weak references: no caching
        cache.clear()
    return pat


def _cached_pattern(packing: Packing) -> StiffnessPattern:
    """The nested-dissection stiffness pattern of ``packing`` (cached)."""
    return _cached(
        packing, _LAST_PATTERN, lambda p: stiffness_pattern(p, ordering="nested_dissection")
    )


def _cached_block_pattern(packing: Packing) -> BlockPattern:
    """The BSR pattern of ``packing`` (cached)."""
    return _cached(packing, _LAST_BLOCK_PATTERN, block_pattern)


# --------------------------------------------------------------------------- JAX pieces


def _hvp(args, x):
    packing, law, _ = args
    d = packing.dim
    grad_W = jax.grad(lambda q: strain_energy(packing, law, *split_dofs(q, d)))
    return jax.jvp(grad_W, (jnp.zeros_like(x),), (x,))[1]


def _masked_hvp(args, x):
    """K restricted to the free dofs, the identity on the constrained ones."""
    free = args[2]
    y = _hvp(args, jnp.where(free, x, 0.0))
    return jnp.where(free, y, x)


_hvp_jit = jax.jit(_hvp)


def _post_impl(packing, law, u, omega):
    f, m = _contact_forces(packing, law, u, omega)
    ws, wr = energy_split(packing, law, u, omega)
    return f, m, ws, wr


_post_jit = jax.jit(_post_impl)


# --------------------------------------------------------------------------- solve


_NEXT_PHASE = {
    "checks": "blocks",
    "blocks": "pattern / assembly",
    "pattern": "assembly",
    "assembly": "factor / solve",
    "factor": "probe",
    "probe": "solve",
    "solve": "post",
}


class _PhaseDict(dict):
    """solve_discrete's phase timings; recording one reports the next to ``progress``."""

    def __init__(self, rep):
        super().__init__()
        self.rep = rep

    def __setitem__(self, key, value):
        super().__setitem__(key, value)
        if key in _NEXT_PHASE:
            self.rep.phase(_NEXT_PHASE[key])


@float64(transformable=False, use_instead="jaxgran.discrete.solve_displacements")
def solve_discrete(
    packing: Packing,
    law: LinearContactLaw,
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
        law: the contact law (scalar or (M,) constants).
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

    Raises:
        LoadError: loads or prescribed motions of the wrong shape, NaN, out of range.
        ContactLawError: per-contact constants of the wrong length.
        SingularSystemError: before solving, for rattlers (``kind="rattler"``), clusters
            whose rigid-body motions are not all stopped (``"unsupported"``) and free dofs
            without stiffness (``"mechanism"``); after factoring, for a (nearly) singular
            factor or a residual above 1e-8 (``"mechanism"``).
        ConvergenceError: CG did not converge (unless the solver has
            ``raise_on_failure=False``).
    """
    t_start = time.perf_counter()
    if not isinstance(packing, Packing):
        raise TypeError(f"packing must be a Packing, got {type(packing).__name__}")
    N, M, d = packing.num_particles, packing.num_contacts, packing.dim
    phases = _PhaseDict(reporter(progress, f"solve_discrete ({N} particles)"))
    phases.rep.phase("checks")
    r = rotation_dim(d)
    k = d + r
    n = N * k
    law.check_size(M)
    F_u = _parse_loads(forces, "forces", N, d, d)
    F_w = _parse_loads(moments, "moments", N, r, d)
    constrained, values = _parse_constraints(packing, fixed, prescribed)
    X = np.asarray(packing.X)

    # net load (reactions excluded)
    net_f = F_u.sum(axis=0)
    if d == 2:
        mom = (X[:, 0] * F_u[:, 1] - X[:, 1] * F_u[:, 0])[:, None]
    else:
        mom = np.cross(X, F_u)
    net_m = (F_w + mom).sum(axis=0)
    scale_f = np.abs(F_u).sum()
    scale_m = np.abs(F_w).sum() + np.abs(mom).sum()
    balanced = bool(
        np.all(np.abs(net_f) <= 1e-9 * max(scale_f, 1e-300))
        and np.all(np.abs(net_m) <= 1e-9 * max(scale_m, 1e-300))
    )
    imbalance = LoadImbalance(force=net_f, moment=net_m, balanced=balanced)
    if warn_imbalance and not balanced and isinstance(fixed, str) and prescribed is None:
        warnings.warn(
            f"the applied loads are not self-equilibrated (net force {net_f.tolist()}, net "
            f"moment {net_m.tolist()}): the fixed particle nearest the centroid carries the "
            "difference as a reaction (see solution.reactions, solution.load_imbalance)",
            LoadImbalanceWarning,
            stacklevel=3,
        )

    # topology: rattlers and unsupported clusters (numpy only)
    _check_supports(packing, constrained)
    phases["checks"] = time.perf_counter() - t_start
    tp = time.perf_counter()

    # the solver
    slv = get_solver(solver, tol=tol, size=n, dim=d)
    if getattr(slv, "name", "") == "amg" and getattr(slv, "near_null_space", 0) is None:
        slv = slv.with_packing(X, d)  # block size k, rigid-body modes as near-null space
    blocks = contact_blocks(packing, law)
    phases["blocks"] = time.perf_counter() - tp
    diag = stiffness_diagonal(packing, law, blocks=blocks)
    free = ~constrained.reshape(-1)
    scale = float(np.max(np.abs(diag))) if n else 0.0
    zero = np.nonzero(free & (diag <= ZERO_STIFFNESS * scale))[0]
    if len(zero):
        raise _mechanism_error(zero, d, "these free dofs have no stiffness")

    F = np.concatenate([F_u, F_w], axis=1).reshape(-1)
    qc = np.where(constrained, values, 0.0).reshape(-1)
    law_a = _law_arrays(law, M)

    if isinstance(slv, DirectSolver):
        if not isinstance(pattern, StiffnessPattern):  # None, or a BlockPattern (for AMG)
            tp = time.perf_counter()
            pattern = _cached_pattern(packing)
            phases["pattern"] = time.perf_counter() - tp
        else:
            _check_pattern(pattern, packing)
        tp = time.perf_counter()
        K = assemble(pattern, packing, law, blocks=blocks)  # in the pattern's order
        o = pattern.dof_order

        def Kmul(q):  # K q in the natural order
            y = np.empty(n)
            y[o] = K @ q[o]
            return y

        fp = free[o]
        rows = pattern.row_indices()
        # K_ff in place, the identity on constrained dofs; K is symmetric, so its CSR arrays
        # read as CSC are the same matrix (no transposition for SuperLU)
        data = K.data * (fp[rows] & fp[pattern.indices])
        data[pattern.diagonal_positions[~free]] = 1.0
        A = sp.csc_matrix((data, K.indices, K.indptr), shape=K.shape)
        b = np.where(free, F - Kmul(qc), 0.0)
        phases["assembly"] = time.perf_counter() - tp
        t0 = time.perf_counter()
        try:
            fact = slv.factor(A, preordered=not pattern.is_natural)
        except RuntimeError as exc:  # SuperLU: "Factor is exactly singular"
            raise SingularSystemError(
                f"the stiffness matrix of the free dofs is singular ({exc}): a mechanism, "
                "a group of particles that can move without deforming any spring. Check "
                "ks and G (rotations need ks > 0 or G > 0), and the supports.",
                kind="mechanism",
            ) from exc
        phases["factor"] = time.perf_counter() - t0
        # near-singularity probe: solve for a random load on the free dofs too (one solve
        # with two right-hand sides); a mechanism (a ~zero pivot) blows the answer up by
        # ~1/eps, and its largest entries show where
        tp = time.perf_counter()
        w = np.where(fp, np.random.default_rng(0).standard_normal(n), 0.0)
        bo = b[o]
        Y = fact.solve(np.column_stack([bo, w]))
        y = Y[:, 1]
        gain = np.abs(y).max() * np.abs(A.diagonal()).max() / np.abs(w).max()
        phases["probe"] = time.perf_counter() - tp
        if not np.isfinite(gain) or gain > MAX_GAIN:
            big = np.nonzero(~np.isfinite(y) | (np.abs(y) >= 0.1 * np.nanmax(np.abs(y))))[0]
            raise _mechanism_error(
                np.sort(o[big]),
                d,
                f"the factorization is (nearly) singular (a random load gives displacements "
                f"{gain:.2g} times too large), a mechanism moving mostly",
            )
        tp = time.perf_counter()
        xp, stats = slv.solve_factored(fact, bo, t0=t0, x=np.ascontiguousarray(Y[:, 0]))
        phases["solve"] = time.perf_counter() - tp
        q = np.empty(n)
        q[o] = xp
        if stats.residual > MAX_RESIDUAL:
            raise SingularSystemError(
                f"the direct solve left a relative residual of {stats.residual:.3g} (> "
                f"{MAX_RESIDUAL:g}): the system is singular or nearly so (a mechanism). Check "
                "ks and G, and the supports.",
                kind="mechanism",
            )
        q = np.where(free, q, qc)
        Kq = Kmul(q)
    elif getattr(slv, "needs_matrix", False):  # cholmod, amg: the natural-order matrix
        tp = time.perf_counter()
        if getattr(slv, "block_size", None) == k:  # amg on the (k, k) blocks: BSR
            if isinstance(pattern, BlockPattern) and pattern.matches(packing):
                bpat = pattern
            else:
                bpat = _cached_block_pattern(packing)
            phases["pattern"] = time.perf_counter() - tp
            tp = time.perf_counter()
            K = assemble_bsr(bpat, packing, law, blocks=blocks)
            # zero the rows and columns of constrained dofs, one on their diagonal: only the
            # blocks of particles with a constrained dof are touched
            fr = free.reshape(N, k)
            touched = ~fr.all(axis=1)
            brows = bpat.block_rows()
            sel = np.nonzero(touched[brows] | touched[bpat.indices])[0]
            data = K.data.copy()
            data[sel] *= fr[brows[sel]][:, :, None] & fr[bpat.indices[sel]][:, None, :]
            held_p, held_j = np.nonzero(~fr)
            data[bpat.diagonal[held_p], held_j, held_j] = 1.0
            A = sp.bsr_matrix((data, K.indices, K.indptr), shape=K.shape)
        else:  # cholmod, scalar amg: CSR
            if not isinstance(pattern, StiffnessPattern) or not pattern.is_natural:
                pattern = stiffness_pattern(packing)
            else:
                _check_pattern(pattern, packing)
            phases["pattern"] = time.perf_counter() - tp
            tp = time.perf_counter()
            K = assemble(pattern, packing, law, blocks=blocks)
            rows = pattern.row_indices()
            data = K.data * (free[rows] & free[pattern.indices])
            data[pattern.diagonal_positions[~free]] = 1.0
            A = sp.csr_matrix((data, K.indices, K.indptr), shape=K.shape)
        b = np.where(free, F - K @ qc, 0.0)
        phases["assembly"] = time.perf_counter() - tp
        x, stats = _solve_assembled(slv, A, b, phases)
        q = np.where(free, x, qc)
        Kq = K @ q
    else:
        args = (packing, law_a, jnp.asarray(free))
        Kqc = np.asarray(_hvp_jit(args, jnp.asarray(qc)))
        b = np.where(free, F - Kqc, 0.0)
        op = MatrixFreeOperator(_masked_hvp, args, n, np.where(free, diag, 1.0))
        tp = time.perf_counter()
        x, stats = slv.solve(op, b)
        phases["solve"] = time.perf_counter() - tp
        q = np.where(free, x, qc)
        Kq = np.asarray(_hvp_jit(args, jnp.asarray(q)))

    # reactions, residual, derived quantities
    R = np.where(free, 0.0, Kq - F)
    Ftot = F + R
    fn = float(np.linalg.norm(Ftot))
    rn = float(np.linalg.norm(np.where(free, Kq - F, 0.0)))
    residual = 0.0 if rn == 0.0 else (rn / fn if fn > 0 else float("inf"))
    qq = q.reshape(N, k)
    u, omega = qq[:, :d], qq[:, d:]
    tp = time.perf_counter()
    f, m, ws, wr = _post_jit(packing, law_a, jnp.asarray(u), jnp.asarray(omega))
    ws, wr = float(ws), float(wr)
    phases["post"] = time.perf_counter() - tp
    Ft = Ftot.reshape(N, k)
    phases.rep.close()
    stats = SolveStats(
        solver=stats.solver,
        status=stats.status,
        iterations=stats.iterations,
        residual=stats.residual,
        wall_time=time.perf_counter() - t_start,
        info=stats.info,
        phases=tuple((k_, float(v)) for k_, v in phases.items()),
    )
    return DiscreteSolution(
        packing=packing,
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


# --------------------------------------------------------------------------- differentiable


def _solve_displacements_impl(packing, law, forces, moments, constrained, qv, tol, maxiter):
    d = packing.dim
    N = packing.num_particles
    free = jnp.logical_not(constrained).reshape(-1)
    F = jnp.concatenate([forces, moments.reshape(N, -1)], 1).reshape(-1)
    qc = jnp.where(free, 0.0, qv.reshape(-1))
    args = (packing, law, free)
    b = jnp.where(free, F - _hvp(args, qc), 0.0)
    # Jacobi from the diagonal of the blocks (no gradient needed through the preconditioner)
    diag = jax.lax.stop_gradient(_diag_jax(packing, law))
    minv = jnp.where(free & (diag > 0), 1.0 / jnp.where(diag > 0, diag, 1.0), 1.0)
    x, (k, rel) = solve_linear(
        lambda v: _masked_hvp(args, v),
        b,
        tol=tol,
        maxiter=maxiter,
        preconditioner=minv,
        return_info=True,
    )
    q = jnp.where(free, x, qc)
    u, omega = split_dofs(q, d)
    return u, omega, k, rel


_solve_displacements_jit = jax.jit(_solve_displacements_impl, static_argnums=(6, 7))


@float64
def solve_displacements(
    packing: Packing,
    law: LinearContactLaw,
    forces: jax.Array,
    moments: jax.Array,
    constrained: jax.Array,
    prescribed_values: jax.Array | None = None,
    *,
    tol: float = 1e-10,
    maxiter: int | None = None,
):
    """The discrete solve (eqns 7-10) in pure JAX, differentiable with respect to the law,
    the loads, the prescribed values and the positions: CG inside
    ``jax.lax.custom_linear_solve`` (:func:`jaxgran.discrete.solve_linear`), so gradients
    come from one adjoint solve (implicit differentiation). Jitted (cached on shapes).

    Args:
        forces (N, d), moments (N, r): applied loads. constrained: (N, k) bool.
        prescribed_values: (N, k), used at constrained dofs (default 0).
        tol, maxiter: CG tolerance and cap (default 10 n).

    No singularity checks: validate the set-up with :func:`solve_discrete` first. Run in
    float64 (``jax.enable_x64`` or ``jax_enable_x64``). Returns u (N, d), omega (N, r).
    Called outside transformations, a CG that misses ``tol`` raises ConvergenceError.
    """
    F = jnp.asarray(forces)
    qv = (
        jnp.zeros(np.shape(constrained), F.dtype)
        if prescribed_values is None
        else jnp.asarray(prescribed_values)
    )
    u, omega, k, rel = _solve_displacements_jit(
        packing,
        law,
        F,
        jnp.asarray(moments),
        jnp.asarray(constrained, dtype=bool),
        qv,
        float(tol),
        None if maxiter is None else int(maxiter),
    )
    if not isinstance(rel, jax.core.Tracer) and not float(rel) <= tol:
        raise ConvergenceError(
            f"CG did not reach tol={tol:g} in {int(k)} iterations (relative residual "
            f"{float(rel):.3g})",
            iterations=int(k),
            residual=float(rel),
        )
    return u, omega


def _diag_jax(packing: Packing, law: LinearContactLaw) -> jax.Array:
    from .assembly import _blocks_impl

    H = _blocks_impl(packing.positions, packing.contacts, packing.contact_points, law)
    k = H.shape[-1] // 2
    dg = jnp.diagonal(H, axis1=1, axis2=2)
    dof = (packing.contacts[:, :, None] * k + jnp.arange(k)).reshape(-1, 2 * k)
    return jax.ops.segment_sum(dg.reshape(-1), dof.reshape(-1), packing.num_particles * k)
