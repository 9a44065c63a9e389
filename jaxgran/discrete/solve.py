"""The discrete method of Chang & Liao (1990), section 2: solve eqns 7-10 for a packing.

Particle equilibrium (eqns 7-8) with the contact law (eqns 3-6) and the kinematics (eqns
1-2) gives ``K q = F`` (eqns 9-10), ``q = (u, omega)`` particle by particle and ``F`` the
external forces and moments on the particles. With some dofs constrained (fixed supports,
prescribed motions) the free dofs solve ``K_ff q_f = F_f - K_fc q_c`` and the constrained
dofs carry the reactions ``R = K q - F``. Shapes: N particles, M contacts, d, r, k = d + r.

Singular systems are detected and explained before any solve (:func:`solve_discrete`).
"""

from __future__ import annotations

import functools
import time
import warnings
from collections.abc import Mapping

import jax
import jax.numpy as jnp
import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from ..caching import ByKey, digest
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
from ..errors import ConvergenceError, LoadError, SingularSystemError, fmt_ids
from ..kinematics import split_dofs
from ..law import ContactLaw
from ..packing import Packing
from ..progress import reporter
from ..stress import StressMeasures, stress_from_loads, stress_measures
from .assembly import (
    BlockPattern,
    StiffnessPattern,
    _blocks_impl,
    _check_law,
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
    differentiable_cg,
    get_solver,
    largest_entries,
)

__all__ = [
    "DiscreteSolution",
    "LoadImbalance",
    "LoadImbalanceWarning",
    "solve_discrete",
    "solve_displacements",
]

#: a free dof whose stiffness (diagonal of K; a rotation's over the mean radius squared) is
#: below this times the largest is a mechanism
ZERO_STIFFNESS = 1e-12
#: a direct solve whose relative residual stays above this is singular (a mechanism)
MAX_RESIDUAL = 1e-8
#: a random load whose solution is this many times larger than load / stiffness reveals a
#: (near) mechanism: condition numbers of real packings are far smaller, a zero pivot gives
#: about 1 / machine epsilon
MAX_GAIN = 1e13
#: a particle whose own block of K (its free dofs, Jacobi-scaled, eigenvalues in [0, k]) has
#: an eigenvalue below this can move alone without deforming any spring (a floppy particle)
FLOPPY = 1e-13


def probe_tolerance(nfree: int) -> float:
    """The relative residual to which the random probe load is solved by an iterative
    solver. A singular K leaves at least the probe's null-space part ``P w`` in the
    residual (``P (w - K y) = P w``, K symmetric), and for a Gaussian probe ``|P w| / |w|``
    is below ``1e-4 / sqrt(nfree)`` with probability below 1e-4 per null vector: a probe
    solved this far certifies that K is regular."""
    return min(1e-6, 1e-4 / np.sqrt(max(int(nfree), 1)))


def _probe_load(diag: np.ndarray, free: np.ndarray) -> np.ndarray:
    """(n,) the probe ``w = D^(1/2) g`` on the free dofs (g standard normal, seed 0; D the
    diagonal of K), 0 on the constrained ones: every dof loaded in its own scale."""
    g = np.random.default_rng(0).standard_normal(len(diag))
    return np.where(free, np.sqrt(np.where(free, np.abs(diag), 0.0)) * g, 0.0)


def _gain(y: np.ndarray, w: np.ndarray, diag: np.ndarray, free: np.ndarray) -> float:
    """``max |D^(1/2) y| / max |D^(-1/2) w|`` over the free dofs: how much larger the answer
    to the probe is than load / stiffness, dof by dof (unit-free; ~1 / lambda_min of the
    Jacobi-scaled K)."""
    sd = np.sqrt(np.where(free, np.abs(diag), 1.0))
    top = np.abs(np.where(free, w / sd, 0.0)).max(initial=0.0)
    if top == 0.0:
        return 0.0
    with np.errstate(over="ignore", invalid="ignore"):
        return float(np.abs(np.where(free, sd * y, 0.0)).max() / top)


def _xcap(b: np.ndarray, diag: np.ndarray, free: np.ndarray) -> float | None:
    """A bound on |x| past which an iterative solve of ``K x = b`` stops: ``MAX_GAIN``
    times the largest ``|b_i| / D_ii`` (None for b = 0)."""
    ratio = np.abs(np.where(free, b / np.where(free, np.abs(diag), 1.0), 0.0))
    top = float(ratio.max(initial=0.0))
    return None if top == 0.0 else 10.0 * MAX_GAIN * top


def _with(slv, **fields):
    """``slv`` with those of ``fields`` that it has (a dataclass solver), else as it is."""
    import dataclasses

    if not dataclasses.is_dataclass(slv):
        return slv
    names = {f.name for f in dataclasses.fields(slv)}
    return dataclasses.replace(slv, **{k: v for k, v in fields.items() if k in names})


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
    law: ContactLaw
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


def _index(value, what: str) -> int:
    """An index from an int, a numpy integer, an integral float (2.0) or a decimal string
    ("2"); anything else (1.7, True, "a") raises LoadError naming ``what``."""
    if isinstance(value, (bool, np.bool_)):
        raise LoadError(f"{what} must be an integer index, got {value!r}")
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)) and float(value).is_integer():
        return int(value)
    if isinstance(value, str) and value.strip().lstrip("+-").isdigit():
        return int(value)
    raise LoadError(f"{what} must be an integer index, got {value!r}")


def _parse_loads(value, name: str, N: int, width: int, d: int) -> np.ndarray:
    """Loads as an (N, width) float array; ``value`` is None, an array or {particle: vec}."""
    out = np.zeros((N, width))
    if value is None:
        return out
    if isinstance(value, Mapping):
        for key, vec in value.items():
            p = _index(key, f"{name}: a key (particle index)")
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
            p = _index(p, f"prescribed: the particle of key {key!r}")
            if isinstance(j, str) and j in labels:
                j = labels.index(j)
            elif isinstance(j, str) and not j.strip().isdigit():
                raise LoadError(
                    f"prescribed dof {j!r} of particle {p}: use one of {labels}",
                    particles=[p] if 0 <= p < N else [],
                )
            j = _index(j, f"prescribed: the dof of key {key!r}")
            if not 0 <= p < N:
                raise LoadError(
                    f"prescribed: particle {p} is out of range 0..{N - 1}", particles=[p]
                )
            if not 0 <= j < k:
                raise LoadError(
                    f"prescribed: dof {j} of particle {p} is out of range 0..{k - 1}", particles=[p]
                )
            try:
                v = float(value)
            except (TypeError, ValueError) as exc:
                raise LoadError(
                    f"prescribed {labels[j]} of particle {p} must be a number, got {value!r}",
                    particles=[p],
                ) from exc
            if not np.isfinite(v):
                raise LoadError(
                    f"prescribed {labels[j]} of particle {p} is NaN or infinite", particles=[p]
                )
            mask[p, j] = True
            vals[p, j] = v
        return mask, vals
    try:
        arr = np.asarray(prescribed, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise LoadError(f"prescribed must be a dict or a numeric ({N}, {k}) array: {exc}") from None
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


def _check_supports(packing: Packing, constrained: np.ndarray, pattern_components=None) -> None:
    """Raise for rattlers with free dofs and clusters whose rigid-body motions the
    constrained dofs do not all stop (a rank test on the rigid-body modes, exact)."""
    N, d = packing.num_particles, packing.dim
    r = rotation_dim(d)
    nc = packing.contacts_per_particle()
    ratt = np.nonzero((nc == 0) & ~constrained.all(axis=1))[0]
    if len(ratt):
        raise SingularSystemError(
            f"particle(s) {fmt_ids(ratt)} have no contact (rattlers) and free dofs: nothing "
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
    bad = np.nonzero(ev[:, 0] <= 1e-9 * ev[:, -1])[0]  # (all 0 without a constrained dof)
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
            f"particle(s) {fmt_ids(parts)} can move rigidly. Fix a particle of each cluster "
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


def _check_stiffness(packing: Packing, blocks: np.ndarray, diag: np.ndarray, free) -> None:
    """Structural checks on K before any solve: free dofs without stiffness (the diagonal,
    relative to the largest of the same kind of dof) and floppy particles (a particle that
    can move alone: its own free block, Jacobi-scaled, has an eigenvalue below FLOPPY)."""
    N, d = packing.num_particles, packing.dim
    k = dofs_per_particle(d)
    if N == 0:
        return
    dg = diag.reshape(N, k)
    # unit-free: a rotation's stiffness (moment / radian) over L^2 is a force / length, as
    # a translation's is (L the mean radius)
    L = float(np.mean(np.asarray(packing.radii)))
    per_length = dg / np.where(np.arange(k) < d, 1.0, L * L)
    top = float(np.abs(per_length).max())
    zero = np.nonzero(free & (per_length.reshape(-1) <= ZERO_STIFFNESS * top))[0]
    if len(zero):
        raise _mechanism_error(zero, d, "these free dofs have no stiffness")
    if len(blocks) == 0:
        return
    con = np.asarray(packing.contacts)
    M = len(con)
    own = np.zeros((N, k * k))
    for side, sl in ((0, slice(0, k)), (1, slice(k, 2 * k))):
        P = sp.csr_matrix((np.ones(M), (con[:, side], np.arange(M))), shape=(N, M))
        own += P @ blocks[:, sl, sl].reshape(M, k * k)
    own = own.reshape(N, k, k)
    fr = free.reshape(N, k)
    sd = np.where(fr, 1.0 / np.sqrt(np.where(fr, np.abs(dg), 1.0)), 0.0)
    scaled = own * sd[:, :, None] * sd[:, None, :] + np.eye(k) * (~fr)[:, :, None]
    # unit diagonal, PSD, eigenvalues in [0, k]: lambda_min >= det / k^(k-1), so only the
    # blocks with a small determinant need their eigenvalues
    cand = np.nonzero(np.linalg.det(scaled) <= FLOPPY * float(k) ** (k - 1))[0]
    lam, vec = np.linalg.eigh(scaled[cand])
    floppy = cand[lam[:, 0] <= FLOPPY]
    if len(floppy):
        p0 = int(floppy[0])
        v = vec[int(np.nonzero(cand == p0)[0][0]), :, 0]
        moves = ", ".join(
            f"{lab} {c:+.3f}" for lab, c in zip(dof_labels(d), v, strict=True) if abs(c) > 1e-3
        )
        raise SingularSystemError(
            f"the stiffness matrix is singular: particle(s) {fmt_ids(floppy)} can move alone "
            f"without deforming any spring (a floppy particle, e.g. particle {p0} along "
            f"{moves}): too few contacts, or contacts in a line with ks = 0. Give it more "
            "contacts or stiffer springs (ks > 0, G > 0), or fix it (fixed=[...]).",
            particles=floppy,
            kind="mechanism",
        )


def _probe_error(y: np.ndarray, d: int, gain: float, what: str) -> SingularSystemError:
    """The error of a probe that revealed a (near) mechanism; ``y`` the probe's answer (or
    residual) in the natural dof order: its largest entries show who moves."""
    a = np.abs(np.asarray(y, dtype=np.float64))
    bad = ~np.isfinite(a)
    top = np.nanmax(np.where(bad, np.nan, a)) if (~bad).any() else 0.0
    big = np.nonzero(bad | (a >= 0.1 * top) & (a > 0))[0]
    return _mechanism_error(
        big,
        d,
        f"{what} (a random load gives displacements {gain:.2g} times load / stiffness), "
        "a mechanism moving mostly",
    )


def _null_space_particles(A, free, k: int, order=None) -> np.ndarray:
    """The particles that move most in a near-null vector of the Jacobi-scaled ``A``
    (unit diagonal on the free dofs; ``order[i]`` the natural dof of row i): one solve of
    ``(A + 1e-8 I) y = w`` for the random probe ``w`` (only when A failed to factor)."""
    import scipy.sparse.linalg as spla

    n = A.shape[0]
    try:
        lu = spla.splu(sp.csc_matrix(A + 1e-8 * sp.identity(n)), permc_spec="MMD_AT_PLUS_A")
        y = lu.solve(_probe_load(np.ones(n), free))
    except RuntimeError:
        return np.zeros(0, dtype=np.int64)
    y = np.where(free, y, 0.0)
    if order is not None:
        yn = np.empty(n)
        yn[order] = y
        y = yn
    return largest_entries(y, k)


def _certify_iterative(solve, diag, free, d: int, phases: dict) -> None:
    """The spectral check of an iterative solve: solve the probe ``w`` (:func:`_probe_load`)
    to :func:`probe_tolerance` with ``solve(w, tol, xcap) -> (y, stats)``. A probe that
    breaks down, blows up or stagnates, or whose answer is more than ``MAX_GAIN`` times
    load / stiffness, raises SingularSystemError naming the particles."""
    tp = time.perf_counter()
    w = _probe_load(diag, free)
    tol = probe_tolerance(int(free.sum()))
    try:
        y, _ = solve(w, tol, _xcap(w, diag, free))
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
    phases["probe"] = time.perf_counter() - tp
    gain = _gain(y, w, diag, free)
    if not np.isfinite(gain) or gain > MAX_GAIN:
        raise _probe_error(np.where(free, y, 0.0), d, gain, "the system is nearly singular")


# --------------------------------------------------------------------------- pattern cache


def _solve_assembled(slv, A: sp.spmatrix, b: np.ndarray, diag, free, d: int, phases: dict):
    """``A x = b`` by a matrix solver (CHOLMOD, AMG), with the probe of the spectral check
    (CHOLMOD: a second right-hand side of the same factor; AMG: a second solve with the
    same hierarchy, :func:`_certify_iterative`); a residual above MAX_RESIDUAL is a (near)
    mechanism. Records the ``factor``/``setup``, ``solve`` and ``probe`` phases."""
    k = dofs_per_particle(d)
    op = SparseOperator(A)
    if hasattr(slv, "factor"):  # CHOLMOD
        tp = time.perf_counter()
        try:
            fact = slv.factor(A)
        except SingularSystemError as exc:  # not positive definite: say who moves
            parts = _null_space_particles(A, free, k)
            raise SingularSystemError(
                f"{exc}; moving mostly particle(s) {fmt_ids(parts)}",
                particles=parts,
                kind="mechanism",
            ) from exc
        phases["factor"] = time.perf_counter() - tp
        tp = time.perf_counter()
        w = _probe_load(diag, free)
        y = fact.solve(np.ascontiguousarray(w))
        gain = _gain(y, w, diag, free)
        phases["probe"] = time.perf_counter() - tp
        if not np.isfinite(gain) or gain > MAX_GAIN:
            raise _probe_error(y, d, gain, "the factorization is (nearly) singular")
        tp = time.perf_counter()
        x, stats = slv.solve(op, b, factorization=fact)
        phases["solve"] = time.perf_counter() - tp
    elif hasattr(slv, "setup"):  # AMG: one hierarchy for the solve and the probe
        tp = time.perf_counter()
        ml = slv.setup(slv._matrix(A))
        phases["setup"] = time.perf_counter() - tp
        slv = _with(slv, dofs_per_node=k)
        tp = time.perf_counter()
        x, stats = _with(slv, xcap=_xcap(b, diag, free)).solve(op, b, hierarchy=ml)
        phases["solve"] = time.perf_counter() - tp
        _certify_iterative(
            lambda w, t, cap: _with(slv, tol=t, xcap=cap).solve(op, w, hierarchy=ml),
            diag,
            free,
            d,
            phases,
        )
    else:  # another matrix solver: its own solve and the probe
        tp = time.perf_counter()
        x, stats = slv.solve(op, b)
        phases["solve"] = time.perf_counter() - tp
        _certify_iterative(lambda w, t, cap: slv.solve(op, w), diag, free, d, phases)
    if stats.residual > MAX_RESIDUAL:
        raise SingularSystemError(
            f"the {stats.solver} solve left a relative residual of {stats.residual:.3g} "
            f"(> {MAX_RESIDUAL:g}): the system is singular or nearly so (a mechanism).",
            kind="mechanism",
        )
    return x, stats


def _pattern_key(packing: Packing) -> ByKey:
    """``packing`` keyed by what its patterns depend on: the contacts and the positions (the
    nested-dissection ordering is geometric), the number of particles and the dimension. A
    packing made by ``replace`` of other fields (spring constants, loads) has the same key."""
    key = (packing.num_particles, packing.dim, digest(packing.contacts, packing.positions))
    return ByKey(packing, key)


# the patterns (nested-dissection CSR for the direct solver, BSR for AMG) of the last two
# packings solved, e.g. reused in a sweep over spring constants or loads; a cache entry holds
# its packing until it is evicted
@functools.lru_cache(maxsize=2)
def _nd_pattern(packing: ByKey) -> StiffnessPattern:
    return stiffness_pattern(packing.value, ordering="nested_dissection")


@functools.lru_cache(maxsize=2)
def _bsr_pattern(packing: ByKey) -> BlockPattern:
    return block_pattern(packing.value)


def _cached_pattern(packing: Packing) -> StiffnessPattern:
    """The nested-dissection stiffness pattern of ``packing`` (cached by content)."""
    return _nd_pattern(_pattern_key(packing))


def _cached_block_pattern(packing: Packing) -> BlockPattern:
    """The BSR pattern of ``packing`` (cached by content)."""
    return _bsr_pattern(_pattern_key(packing))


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


def _scaled_masked_hvp(args_sc, y):
    """``S K_ff S y`` (the identity on the constrained dofs), ``S`` the Jacobi scaling."""
    args, sc = args_sc
    return sc * _masked_hvp(args, sc * y)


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
        SingularSystemError: the same from every solver. Before solving, for rattlers
            (``kind="rattler"``), clusters whose rigid-body motions are not all stopped
            (``"unsupported"``), free dofs without stiffness and floppy particles (one that
            can move alone; ``"mechanism"``). Then a spectral check, a random probe load
            ``w`` (every dof in its own stiffness scale) solved with the same factor or
            iteration: a factor that fails, a probe answer more than ``MAX_GAIN`` times load
            / stiffness, an iterative probe that breaks down, blows up or cannot reach
            :func:`probe_tolerance` (a singular K keeps ``w``'s null-space part in the
            residual), or a residual above 1e-8 (``"mechanism"``, naming the particles that
            move where the solver can tell). The probe costs a second right-hand side for
            SuperLU and CHOLMOD (0.35 s and 0.08 s of 14 s at 1e5 disks) and a second,
            looser CG for AMG and CG (at 1e5 disks, 2 CPU cores: AMG 5.7 s beside the 8.9 s
            solve; Jacobi CG 137 s beside 157 s).
        ConvergenceError: CG did not converge (unless the solver has
            ``raise_on_failure=False``).

    Every solver works on the Jacobi-scaled system ``S K S y = S b``, ``q = S y``
    (``S = diag(K)^(-1/2)``): its residuals and stopping tests are unit-free, so the same
    packing in other units gives the same answer. ``stats.residual`` is the scaled one.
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
    _check_law(law, M)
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
        np.all(np.abs(net_f) <= 1e-9 * scale_f) and np.all(np.abs(net_m) <= 1e-9 * scale_m)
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
    _check_stiffness(packing, blocks, diag, free)
    # every solver works on the Jacobi-scaled system S K S y = S b, q = S y (S = D^(-1/2) on
    # the free dofs, 1 on the constrained): unit-free, so residuals, stopping tests and AMG's
    # hierarchy do not depend on the units of lengths, forces and moments
    sc = np.where(free, 1.0 / np.sqrt(np.where(free, diag, 1.0)), 1.0)
    ones = np.ones(n)
    if getattr(slv, "near_null_space", None) is not None:
        slv = _with(slv, near_null_space=slv.near_null_space / sc[:, None])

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
        so = sc[o]
        data = K.data * (fp[rows] & fp[pattern.indices]) * so[rows] * so[pattern.indices]
        data[pattern.diagonal_positions[~free]] = 1.0
        A = sp.csc_matrix((data, K.indices, K.indptr), shape=K.shape)
        b = np.where(free, F - Kmul(qc), 0.0)
        phases["assembly"] = time.perf_counter() - tp
        t0 = time.perf_counter()
        try:
            fact = slv.factor(A, preordered=not pattern.is_natural)
        except RuntimeError as exc:  # SuperLU: "Factor is exactly singular"
            parts = _null_space_particles(A, free[o], k, o)
            raise SingularSystemError(
                f"the stiffness matrix of the free dofs is singular ({exc}): a mechanism, "
                f"a group of particles that can move without deforming any spring, moving "
                f"mostly particle(s) {fmt_ids(parts)}. Check ks and G (rotations need ks > 0 "
                "or G > 0), and the supports.",
                particles=parts,
                kind="mechanism",
            ) from exc
        phases["factor"] = time.perf_counter() - t0
        # near-singularity probe: solve for a random load on the free dofs too (one solve
        # with two right-hand sides); a mechanism (a ~zero pivot) blows the answer up by
        # ~1/eps, and its largest entries show where
        tp = time.perf_counter()
        w = _probe_load(ones, free)  # of the scaled system
        bo = (sc * b)[o]
        Y = fact.solve(np.column_stack([bo, w[o]]))
        y = np.empty(n)
        y[o] = Y[:, 1]
        gain = _gain(y, w, ones, free)
        phases["probe"] = time.perf_counter() - tp
        if not np.isfinite(gain) or gain > MAX_GAIN:
            raise _probe_error(y, d, gain, "the factorization is (nearly) singular")
        tp = time.perf_counter()
        xp, stats = slv.solve_factored(fact, bo, t0=t0, x=np.ascontiguousarray(Y[:, 0]))
        phases["solve"] = time.perf_counter() - tp
        q = np.empty(n)
        q[o] = so * xp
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
            sb = sc.reshape(N, k)
            data *= sb[brows][:, :, None] * sb[bpat.indices][:, None, :]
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
            data *= sc[rows] * sc[pattern.indices]
            data[pattern.diagonal_positions[~free]] = 1.0
            A = sp.csr_matrix((data, K.indices, K.indptr), shape=K.shape)
        b = np.where(free, F - K @ qc, 0.0)
        phases["assembly"] = time.perf_counter() - tp
        x, stats = _solve_assembled(slv, A, sc * b, ones, free, d, phases)
        q = np.where(free, sc * x, qc)
        Kq = K @ q
    else:
        args = (packing, law_a, jnp.asarray(free))
        Kqc = np.asarray(_hvp_jit(args, jnp.asarray(qc)))
        b = sc * np.where(free, F - Kqc, 0.0)
        op = MatrixFreeOperator(_scaled_masked_hvp, (args, jnp.asarray(sc)), n, ones)
        tp = time.perf_counter()
        slv = _with(slv, dofs_per_node=k)
        x, stats = _with(slv, xcap=_xcap(b, ones, free)).solve(op, b)
        phases["solve"] = time.perf_counter() - tp
        _certify_iterative(
            lambda w, t, cap: _with(slv, tol=t, xcap=cap).solve(op, w), ones, free, d, phases
        )
        q = np.where(free, sc * x, qc)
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
    # (a constant: no gradient through the scaling) -- the Jacobi-scaled system, unit-free
    diag = jax.lax.stop_gradient(_diag_jax(packing, law))
    sc = jnp.where(free & (diag > 0), 1.0 / jnp.sqrt(jnp.where(diag > 0, diag, 1.0)), 1.0)
    y, (k, rel) = differentiable_cg(
        lambda v: _scaled_masked_hvp((args, sc), v),
        sc * b,
        tol=tol,
        maxiter=maxiter,
        preconditioner=jnp.ones_like(b),
        return_info=True,
    )
    q = jnp.where(free, sc * y, qc)
    u, omega = split_dofs(q, d)
    return u, omega, k, rel


_solve_displacements_jit = jax.jit(_solve_displacements_impl, static_argnums=(7,))


@float64
def solve_displacements(
    packing: Packing,
    law: ContactLaw,
    forces: jax.Array,
    moments: jax.Array,
    constrained: jax.Array,
    prescribed_values: jax.Array | None = None,
    *,
    tol: float = 1e-10,
    maxiter: int | None = None,
    check: bool = True,
):
    """The discrete solve (eqns 7-10) in pure JAX, differentiable with respect to the law,
    the loads, the prescribed values and the positions: CG inside
    ``jax.lax.custom_linear_solve`` (:func:`jaxgran.discrete.differentiable_cg`), so gradients
    come from one adjoint solve (implicit differentiation). Jitted (cached on shapes).

    Args:
        forces (N, d), moments (N, r): applied loads. constrained: (N, k) bool.
        prescribed_values: (N, k), used at constrained dofs (default 0).
        tol, maxiter: CG tolerance and cap (default 10 n).
        check: called outside transformations (concrete packing, law and constraints),
            first run the checks of :func:`solve_discrete`: rattlers, unsupported clusters,
            dofs without stiffness, floppy particles, and the spectral probe (a random load
            solved by the same CG to :func:`probe_tolerance`; about the cost of one more
            solve). Under ``jit``/``grad`` nothing can be checked: validate the set-up
            once with concrete values (or with :func:`solve_discrete`).

    Run in float64 (``jax.enable_x64`` or ``jax_enable_x64``). Returns u (N, d), omega (N, r).
    Raises (outside transformations) :class:`SingularSystemError` for a singular system
    and :class:`ConvergenceError` for a CG that misses ``tol``.
    """
    _check_law(law, packing.num_contacts)
    F = jnp.asarray(forces)
    qv = (
        jnp.zeros(np.shape(constrained), F.dtype)
        if prescribed_values is None
        else jnp.asarray(prescribed_values)
    )
    mi = None if maxiter is None else int(maxiter)
    leaves = jax.tree_util.tree_leaves((packing, law, constrained))
    if check and not any(isinstance(v, jax.core.Tracer) for v in leaves):
        _check_jax_route(packing, law, np.asarray(constrained, dtype=bool), mi)
    u, omega, k, rel = _solve_displacements_jit(
        packing,
        law,
        F,
        jnp.asarray(moments),
        jnp.asarray(constrained, dtype=bool),
        qv,
        float(tol),
        mi,
    )
    if not isinstance(rel, jax.core.Tracer) and not float(rel) <= tol:
        raise ConvergenceError(
            f"CG did not reach tol={tol:g} in {int(k)} iterations (relative residual "
            f"{float(rel):.3g})",
            iterations=int(k),
            residual=float(rel),
        )
    return u, omega


def _check_jax_route(packing: Packing, law, constrained: np.ndarray, maxiter) -> None:
    """The checks of :func:`solve_displacements` (concrete inputs): structure, then the
    spectral probe solved by the same jitted CG."""
    N, d = packing.num_particles, packing.dim
    k = dofs_per_particle(d)
    if constrained.shape != (N, k):
        raise LoadError(f"constrained must have shape ({N}, {k}), got {constrained.shape}")
    _check_supports(packing, constrained)
    blocks = contact_blocks(packing, law)
    diag = stiffness_diagonal(packing, law, blocks=blocks)
    free = ~constrained.reshape(-1)
    _check_stiffness(packing, blocks, diag, free)

    def probe(w, t, _cap):
        wq = w.reshape(N, k)
        u, om, it, rel = _solve_displacements_jit(
            packing,
            law,
            jnp.asarray(wq[:, :d]),
            jnp.asarray(wq[:, d:]),
            jnp.asarray(constrained),
            jnp.zeros((N, k)),
            float(t),
            maxiter,
        )
        y = np.concatenate([np.asarray(u), np.asarray(om).reshape(N, -1)], 1).reshape(-1)
        if not (float(rel) <= t and np.all(np.isfinite(y))):
            raise ConvergenceError(
                f"CG stopped after {int(it)} iterations at a relative residual of {float(rel):.3g}",
                iterations=int(it),
                residual=float(rel),
                particles=largest_entries(y, k),
            )
        return y, None

    _certify_iterative(probe, diag, free, d, {})


def _diag_jax(packing: Packing, law: ContactLaw) -> jax.Array:
    H = _blocks_impl(packing, law)
    k = H.shape[-1] // 2
    dg = jnp.diagonal(H, axis1=1, axis2=2)
    dof = (packing.contacts[:, :, None] * k + jnp.arange(k)).reshape(-1, 2 * k)
    return jax.ops.segment_sum(dg.reshape(-1), dof.reshape(-1), packing.num_particles * k)
