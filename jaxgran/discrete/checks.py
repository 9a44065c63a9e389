"""Singularity checks of the discrete method: rattlers, unsupported clusters, dofs without
stiffness, floppy particles (before any solve) and the spectral probe (a random load solved
with the same factor or iteration), and the contact certificate (:func:`contact_certificate`)
that lets every route skip the probe. Every route of
:func:`jaxgran.discrete.solve_discrete` and :func:`jaxgran.discrete.solve_displacements`
runs them; each raises :class:`jaxgran.errors.SingularSystemError` naming the particles.
Shapes: N particles, n = N k dofs, k = d + r."""

from __future__ import annotations

import time

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.sparse.csgraph import connected_components

from ..conventions import dof_labels, dofs_per_particle, levi_civita, rotation_dim
from ..errors import ConvergenceError, SingularSystemError, fmt_ids
from ..law import LinearContactLaw
from ..packing import Packing
from .assembly import particle_blocks
from .stats import largest_entries

__all__ = [
    "CERTIFY_RATIO",
    "FLOPPY",
    "MAX_GAIN",
    "MAX_RESIDUAL",
    "ZERO_STIFFNESS",
    "contact_certificate",
    "law_certificate",
    "linear_law_certificate",
    "probe_tolerance",
]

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
#: the contact-stiffness certificate (:func:`contact_certificate`) holds when every contact's
#: ``S_c`` (rotations in lengths of the mean radius) has ``lambda_min >= CERTIFY_RATIO`` times
#: the largest contact's infinity norm: then ``K >= CERTIFY_RATIO K_stiff`` in the Loewner
#: order, ``K_stiff`` the same network with every spring as stiff as the stiffest; the soft
#: springs stay ~4.5e7 times above the rounding of the assembled K (``eps ||S_c||``), and the
#: gain ``<= gain(K_stiff) / CERTIFY_RATIO`` stays below MAX_GAIN while the contact graph
#: alone keeps ``gain(K_stiff)`` below 1e5 (a graph-Laplacian-like conditioning: its
#: connectivity and size, no soft spring, no geometric mechanism, each contact locking all
#: k relative dofs of its pair)
CERTIFY_RATIO = 1e-8


def probe_tolerance(nfree: int) -> float:
    """The relative residual to which the random probe load is solved by an iterative
    solver. A singular K leaves at least the probe's null-space part ``P w`` in the
    residual (``P (w - K y) = P w``, K symmetric), and for a Gaussian probe ``|P w| / |w|``
    is below ``1e-4 / sqrt(nfree)`` with probability below 1e-4 per null vector: a probe
    solved this far certifies that K is regular."""
    return min(1e-6, 1e-4 / np.sqrt(max(int(nfree), 1)))


def _probe_load(diag: np.ndarray, free: np.ndarray, modes: np.ndarray | None = None) -> np.ndarray:
    """(n,) the probe ``w = D^(1/2) g`` on the free dofs (g standard normal, seed 0; D the
    diagonal of K), 0 on the constrained ones: every dof loaded in its own scale.

    ``modes`` (n, m): the rigid-body modes of the unsupported packing in the system's own
    dofs and scaling (e.g. :func:`.amg.rigid_body_modes`, or the near-null space of a
    Jacobi-scaled system). The probe is then made self-equilibrated (orthogonal to the
    modes on the free dofs): the supports carry no net force or moment, so the answer stays
    local and its attainable residual ``~ eps ||K|| ||y|| / ||w||`` stays far below
    :func:`probe_tolerance` at any size (an unbalanced probe with one held particle stalled
    at 4.5e-7 against 5.8e-8 at 1e6 disks). The rigid motions themselves are checked exactly
    by :func:`_check_supports`; a mechanism ``v`` still leaves ``v^T w``, a Gaussian of
    variance ``|D^(1/2) (I - Q Q^T) v|^2``, in the residual."""
    g = np.random.default_rng(0).standard_normal(len(diag))
    w = np.where(free, np.sqrt(np.where(free, np.abs(diag), 0.0)) * g, 0.0)
    if modes is None:
        return w
    B = np.where(free[:, None], np.asarray(modes, dtype=np.float64), 0.0)
    U, s, _ = np.linalg.svd(B, full_matrices=False)
    U = U[:, s > 1e-10 * s.max(initial=0.0)]
    return np.where(free, w - U @ (U.T @ w), 0.0)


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


def _det(A: np.ndarray) -> np.ndarray:
    """Determinants of (N, k, k) matrices: the rule of Sarrus for k = 3 (6x cheaper than
    LAPACK's LU per matrix at 1e6), ``np.linalg.det`` otherwise."""
    if A.shape[1:] != (3, 3):
        return np.linalg.det(A)
    a, b, c = A[:, 0, 0], A[:, 0, 1], A[:, 0, 2]
    d, e, f = A[:, 1, 0], A[:, 1, 1], A[:, 1, 2]
    g, h, i = A[:, 2, 0], A[:, 2, 1], A[:, 2, 2]
    return a * (e * i - f * h) - b * (d * i - f * g) + c * (d * h - e * g)


def _check_stiffness(
    packing: Packing, blocks: np.ndarray, diag: np.ndarray, free, own: np.ndarray | None = None
) -> None:
    """Structural checks on K before any solve: free dofs without stiffness (the diagonal,
    relative to the largest of the same kind of dof) and floppy particles (a particle that
    can move alone: its own free block, Jacobi-scaled, has an eigenvalue below FLOPPY).
    ``own``: the particles' blocks (N, k, k) (:func:`.assembly.particle_blocks`), if
    already summed."""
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
    if own is None:
        own = particle_blocks(packing, blocks)
    fr = free.reshape(N, k)
    sd = np.where(fr, 1.0 / np.sqrt(np.where(fr, np.abs(dg), 1.0)), 0.0)
    scaled = own * sd[:, :, None] * sd[:, None, :] + np.eye(k) * (~fr)[:, :, None]
    # unit diagonal, PSD, eigenvalues in [0, k]: lambda_min >= det / k^(k-1), so only the
    # blocks with a small determinant need their eigenvalues
    cand = np.nonzero(_det(scaled) <= FLOPPY * float(k) ** (k - 1))[0]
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


def pair_stiffness(blocks: np.ndarray, packing: Packing) -> np.ndarray:
    """``S_c`` (M, k, k) recovered from the assembled contact blocks ``H_c = D_c^T S_c D_c``
    (M, 2k, 2k; no geometric stiffness): the ``[u_b, w_b]`` columns of ``D_c`` are
    ``T_c = [[I, C], [0, I]]`` (``C w = w x r_bc``, eqn 1), so ``H_bb = T^T S T`` and
    ``S = T^-T H_bb T^-1`` with ``T^-1 = [[I, -C], [0, I]]``. NumPy, no JAX call."""
    M, k, d = blocks.shape[0], blocks.shape[1] // 2, packing.dim
    con = np.asarray(packing.contacts)
    rb = np.asarray(packing.contact_points) - np.asarray(packing.positions)[con[:, 1]]
    Ti = np.broadcast_to(np.eye(k), (M, k, k)).copy()
    if d == 2:  # w x r = w (-r_y, r_x)
        Ti[:, 0, 2], Ti[:, 1, 2] = rb[:, 1], -rb[:, 0]
    else:  # w x r = -[r]_x w: C = -[r]_x, -C = [r]_x
        Ti[:, 0, 4], Ti[:, 0, 5] = -rb[:, 2], rb[:, 1]
        Ti[:, 1, 3], Ti[:, 1, 5] = rb[:, 2], -rb[:, 0]
        Ti[:, 2, 3], Ti[:, 2, 4] = -rb[:, 1], rb[:, 0]
    Hbb = blocks[:, k:, k:]
    return np.swapaxes(Ti, 1, 2) @ Hbb @ Ti


def contact_certificate(packing: Packing, S, Kg) -> str:
    """Whether the contact stiffnesses alone certify ``K_ff`` regular, once the exact checks
    (:func:`_check_supports`, :func:`_check_stiffness`) have passed: ``""`` when they do,
    else why not (the spectral probe then runs).

    The pair operator ``D_c`` maps ``[u_a, w_a, u_b, w_b]`` to ``z = (delta, theta)`` with
    rank k (``delta`` holds ``u_b``, ``theta = w_b - w_a``: its ``[u_b, w_b]`` columns are
    triangular with unit diagonal), its kernel the rigid motions of the pair (eqns 1-2:
    ``w_a = w_b = w``, ``u_b - u_a = w x (X_b - X_a)``). With every ``S_c`` positive definite
    and no geometric stiffness (``Kg`` None), ``q^T K q = sum_c z_c^T S_c z_c`` vanishes only
    on motions rigid for every pair, i.e. a rigid motion of each connected component of the
    contact graph, which the supports stop (:func:`_check_supports`, exact): K_ff is regular.
    Numerically: ``S~_c = T S_c T`` (``T = diag(1_d, 1_r / L)``, L the mean radius: all entries
    force / length) must have ``lambda_min(S~_c) >= CERTIFY_RATIO max_c ||S~_c||_inf``, tested
    by one batched Cholesky factorization of ``S~_c - CERTIFY_RATIO max ||S~||_inf I``.
    ``S`` (M, k, k) (:func:`pair_stiffness` of the assembled blocks, or
    :func:`jaxgran.operators.tangent`'s), ``Kg`` anything but None when the reference
    carries forces (a geometric stiffness: no certificate). Periodic
    cells (their unknown strain E) are not solved here: only a :class:`Packing` qualifies."""
    if not isinstance(packing, Packing):
        return "not a free packing"
    if Kg is not None:
        return "the law carries forces (geometric stiffness)"
    S = np.asarray(S, dtype=np.float64)
    M, k = S.shape[0], S.shape[-1]
    if M == 0:
        return ""
    d = packing.dim
    t = np.ones(k)
    t[d:] = float(np.mean(np.asarray(packing.radii)))  # rotation in lengths: theta L
    St = S / (t[:, None] * t[None, :])  # symmetric to round-off; Cholesky reads one triangle
    top = float(np.abs(St).sum(axis=2).max())
    if not (np.isfinite(top) and top > 0.0):
        return "no contact has a finite, positive stiffness"
    diag = np.arange(k)
    St[:, diag, diag] -= CERTIFY_RATIO * top
    try:
        np.linalg.cholesky(St)
        return ""
    except np.linalg.LinAlgError:
        St[:, diag, diag] += CERTIFY_RATIO * top
        lam = np.linalg.eigvalsh(St)[:, 0]
        c = int(np.argmin(lam))
        return (
            f"contact {c}'s stiffness S_c has lambda_min {lam[c] / top:.3g} times the largest "
            f"contact's (below {CERTIFY_RATIO:g}; e.g. ks = 0 or G = 0)"
        )


def linear_law_certificate(packing: Packing, law: LinearContactLaw) -> str:
    """:func:`contact_certificate` of a :class:`~jaxgran.law.LinearContactLaw` from its
    constants, no matrix: its ``S_c = blockdiag(K_c, G_c)``, ``K_c = kn n n^T + ks s s^T
    (+ kt t t^T)`` and ``G_c`` alike (``G`` about z in 2D; ``Gn``, ``Gs``, ``Gt`` in 3D) in
    each contact's orthonormal frame (eqns 3-6), so the eigenvalues of ``S~_c`` are the
    constants (rotations in lengths of the mean radius L: ``G / L^2``). ``lambda_min`` is
    their least per contact; ``k lambda_max >= ||S~_c||_inf`` stands in for the norm, so this
    test never certifies what :func:`contact_certificate` would not. O(M) (at 1e6 disks a few
    ms, against ~2.6 s for :func:`pair_stiffness` and the batched Cholesky test)."""
    M, d = packing.num_contacts, packing.dim
    if M == 0:
        return ""
    k = dofs_per_particle(d)
    L2 = float(np.mean(np.asarray(packing.radii))) ** 2
    names = ("kn", "ks", "Gt") if d == 2 else ("kn", "ks", "kt", "Gn", "Gs", "Gt")
    vals = np.empty((len(names), M))
    for i, f in enumerate(names):
        vals[i] = np.asarray(getattr(law, f), dtype=np.float64) / (1.0 if f[0] == "k" else L2)
    lam = vals.min(axis=0)
    top = k * float(vals.max())
    if not (np.isfinite(top) and top > 0.0):
        return "no contact has a finite, positive stiffness"
    c = int(np.argmin(lam))
    if lam[c] >= CERTIFY_RATIO * top:
        return ""
    return (
        f"contact {c}'s stiffness S_c has lambda_min {lam[c] / top:.3g} times k times the "
        f"largest contact's lambda_max (below {CERTIFY_RATIO:g}; e.g. ks = 0 or G = 0)"
    )


def law_certificate(packing: Packing, law, blocks: np.ndarray, carried) -> str:
    """:func:`contact_certificate` of ``law`` on ``packing``: from the constants of a
    :class:`~jaxgran.law.LinearContactLaw` (:func:`linear_law_certificate`), else from the
    ``S_c`` read back from the assembled contact blocks (M, 2k, 2k) (:func:`pair_stiffness`);
    ``carried``: the reference's contact forces (None: no geometric stiffness)."""
    if carried is None and type(law) is LinearContactLaw and isinstance(packing, Packing):
        return linear_law_certificate(packing, law)
    S = pair_stiffness(blocks, packing) if carried is None else None
    return contact_certificate(packing, S, carried)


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


def _probe_gain(solve, diag, free, d: int, modes=None) -> float:
    """The spectral probe of an iterative solve: the random load ``w`` (:func:`_probe_load`)
    solved to :func:`probe_tolerance` with ``solve(w, tol, xcap) -> (y, stats)``. A probe
    that breaks down, blows up or stagnates, or whose answer is more than ``MAX_GAIN`` times
    load / stiffness, raises SingularSystemError naming the particles; else its gain.
    ``modes``: see :func:`_probe_load`."""
    w = _probe_load(diag, free, modes)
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
    gain = _gain(y, w, diag, free)
    if not np.isfinite(gain) or gain > MAX_GAIN:
        raise _probe_error(np.where(free, y, 0.0), d, gain, "the system is nearly singular")
    return gain


def _certify_iterative(solve, diag, free, d: int, phases: dict, modes=None) -> None:
    """:func:`_probe_gain` of an iterative solve, its time recorded as ``phases["probe"]``."""
    tp = time.perf_counter()
    _probe_gain(solve, diag, free, d, modes)
    phases["probe"] = time.perf_counter() - tp
