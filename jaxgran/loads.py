"""External loads on boundary particles that produce prescribed stress measures
(Chang & Liao 1990, eqns 43, 48, 56), and classic traction loadings.

Shapes: N particles, d dimensions, r rotation components (1 in 2D, 3 in 3D), ``Nb`` loaded
(boundary) particles. Forces ``f^a`` and moments ``m^a`` act at particle centers; the stress
measures of loads are :func:`jaxgran.stress.stress_from_loads`::

    sigma_ij = (1/V) sum_a X_i f_j                       (43)
    T_ijk    = (1/V) sum_a X_i X_j f_k                   (48)
    M_ij     = (1/V) sum_a X_i (m_j + e_jkl X_k f_l)     (56)

Which targets loads can produce
-------------------------------
``T_ijk`` is symmetric in ``i, j`` by definition, so only its independent components count
(the conjugate vector of :func:`jaxgran.stress.paper_to_conjugate` holds exactly those).
Overall equilibrium (``sum f = 0``, ``sum (m + X x f) = 0``) constrains the targets when
the loads are forces only: the net moment of the forces is ``V e_ijk sigma_jk``, so
``sigma`` must be symmetric, and ``M_ij = e_jkl T_ikl`` (in 2D: ``M_xz = T_xxy - T_xyx``,
``M_yz = T_xyy - T_yyx``). The paper's Table 1 has ``sigma_xy != sigma_yx``: it needs
applied moments too (``moments=True``), which carry the net moment ``V (sigma_yx -
sigma_xy)`` (2D) and make ``M`` independent of ``T``.

Table 1's row order
-------------------
The paper prints Table 1 as ``sigma_xx, sigma_yx, sigma_xy, sigma_yy, M_xz, M_yz, T_xxx,
T_xyx, T_yyx, T_xxy, T_xyy, T_yyy`` (:data:`PAPER_TABLE1_ROWS`, the ``rows`` of the
transcribed table in ``jaxgran/data``); jaxgran's conjugate order
(:func:`jaxgran.conventions.stress_labels`) puts ``M_xz, M_yz`` last. The two differ: pass
the table's own labels (``stress_from_table(values, 2, labels=PAPER_TABLE1_ROWS)``) or a
``{label: value}`` mapping. (In the printed order the values obey ``M_xz = T_xxy - T_xyx``
and ``M_yz = T_xyy - T_yyx`` in both cases, as loads of forces only would give.)
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Mapping, Sequence
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np
from scipy.spatial import ConvexHull, QhullError, cKDTree

from .conventions import (
    AXES,
    float64,
    levi_civita,
    levi_civita_rotation,
    moment,
    rotation_dim,
    stress_labels,
)
from .errors import LoadError, OptionError
from .packing import Packing, roundoff
from .stress import StressMeasures, stress_from_loads
from .stress_vector import (
    PAPER_TABLE1_ROWS,
    conjugate_map,
    from_conjugate,
    parse_stress_label,
    to_conjugate,
)

__all__ = [
    "PAPER_TABLE1_ROWS",
    "Loads",
    "boundary_particles",
    "linear_traction_loads",
    "loads_for_stress",
    "stress_from_table",
    "tributary_lengths",
    "tributary_loads_for_stress",
    "uniform_stress_loads",
]

_RTOL = 1e-9


# --------------------------------------------------------------------------- tables


@float64(transformable=False, use_instead="jaxgran.conjugate_to_paper")
def stress_from_table(values, d: int = 2, labels: Sequence[str] | None = None) -> StressMeasures:
    """The paper's stress measures from a table of values (paper values, not conjugate).

    Args:
        values: (n,) values (n = 12 in 2D, 36 in 3D) in the order of ``labels``, or a
            ``{label: value}`` mapping with every component.
        d: 2 or 3.
        labels: the order of ``values``; default :func:`jaxgran.conventions.stress_labels`
            (jaxgran's conjugate order). For the paper's Table 1 as printed pass
            :data:`PAPER_TABLE1_ROWS` (module docstring).

    ``T_ijk`` is set symmetric in ``i, j`` (``T_xyx`` also sets ``T_yxx``). Raises
    :class:`LoadError` for unknown, repeated, contradictory or missing components.
    """
    if isinstance(values, Mapping):
        items = list(values.items())
    else:
        try:
            vals = np.asarray(values, dtype=np.float64).ravel()
        except (TypeError, ValueError) as exc:
            raise LoadError(f"stress table values must be numbers: {exc}") from None
        labs = tuple(stress_labels(d) if labels is None else labels)
        if len(vals) != len(labs):
            raise LoadError(f"{len(vals)} values for {len(labs)} labels {list(labs)}")
        items = list(zip(labs, vals.tolist(), strict=True))
    r = rotation_dim(d)
    sigma = np.full((d, d), np.nan)
    T = np.full((d, d, d), np.nan)
    M = np.full((d, r), np.nan)
    for lab, v in items:
        name, ii = parse_stress_label(str(lab), d)
        if isinstance(v, str | bytes | bool) or not isinstance(v, int | float | np.number):
            raise LoadError(f"{lab} must be a number, got {v!r:.40}")
        v = float(v)
        if not np.isfinite(v):
            raise LoadError(f"{lab} is NaN or infinite")
        arr = {"sigma": sigma, "T": T, "M": M}[name]
        targets = [ii] if name != "T" else [ii, (ii[1], ii[0], ii[2])]
        for t in targets:
            if np.isfinite(arr[t]) and arr[t] != v:
                raise LoadError(
                    f"{lab} = {v} contradicts an earlier value {arr[t]} of the same component "
                    "(T_ijk is symmetric in i, j)"
                )
            arr[t] = v
    parts = {"sigma": sigma, "T": T, "M": M}
    missing = [lab for lab, k, ii, _ in conjugate_map(d) if not np.isfinite(parts[k][ii])]
    if missing:
        raise LoadError(f"the table lacks {missing}")
    return StressMeasures(sigma=jnp.asarray(sigma), T=jnp.asarray(T), M=jnp.asarray(M))


# --------------------------------------------------------------------------- boundary


def _hull(points: np.ndarray) -> ConvexHull:
    try:
        return ConvexHull(points)
    except (QhullError, ValueError) as exc:
        raise LoadError(
            f"cannot take the convex hull of the {len(points)} particle centers (fewer than "
            "d + 1, or all on a line/plane): no boundary to load"
        ) from exc


def _distance_to_hull(points: np.ndarray, hull: ConvexHull, block: int = 4096) -> np.ndarray:
    """Distance of points inside the hull to its boundary (negative outside)."""
    eq = hull.equations  # n . x + o <= 0 inside, n outward unit
    out = np.empty(len(points))
    for s in range(0, len(points), block):  # blocks of particles, for memory
        p = points[s : s + block]
        out[s : s + block] = np.min(-(p @ eq[:, :-1].T + eq[:, -1]), axis=1)
    return out


def boundary_particles(packing: Packing, *, width: float | None = None) -> np.ndarray:
    """Indices (sorted) of the particles whose centers lie within ``width`` of the boundary
    of the convex hull of all centers (2D and 3D).

    ``width`` defaults to 1.5 x the largest radius: the outer layer of particles (hull
    vertices, and particles set back from the hull by up to three quarters of a diameter),
    without the next layer of a dense packing (a hexagonal lattice's second row sits
    ``sqrt(3)/2`` diameters in, and 1.5 radii is 0.75 diameters)."""
    pos = np.asarray(packing.positions)
    if width is None:
        width = 1.5 * float(np.max(np.asarray(packing.radii)))
    if not np.isfinite(width) or width < 0:
        raise OptionError(f"width must be a non-negative length, got {width}")
    hull = _hull(pos)
    dist = _distance_to_hull(pos, hull)
    # slack for the round-off of the hull distances: relative to the coordinates (4096 ulps)
    slack = roundoff(float(np.abs(pos).max()), ulps=4096)
    return np.flatnonzero(dist <= width + slack)


def _check_particles(packing: Packing, particles) -> np.ndarray:
    N = packing.num_particles
    if particles is None:
        return boundary_particles(packing)
    p = np.asarray(particles)
    if p.dtype == bool:
        if p.shape != (N,):
            raise LoadError(f"a particle mask must have shape ({N},), got {p.shape}")
        p = np.flatnonzero(p)
    p = np.asarray(p, dtype=np.int64).ravel()
    bad = p[(p < 0) | (p >= N)]
    if len(bad):
        raise LoadError(f"particle(s) {bad[:20].tolist()} out of range 0..{N - 1}")
    if len(np.unique(p)) != len(p):
        raise LoadError("particles are listed more than once")
    if len(p) == 0:
        raise LoadError("no particles to load")
    return np.sort(p)


# --------------------------------------------------------------------------- loads


@dataclasses.dataclass(frozen=True)
class Loads:
    """External loads on particles and the stress measures they produce.

    Fields:
        forces: (N, d) forces at the particle centers (zero off ``particles``).
        moments: (N, r) moments (zero unless the loads carry moments).
        particles: (Nb,) indices of the loaded particles.
        achieved: :class:`~jaxgran.stress.StressMeasures` of the loads (eqns 43, 48, 56).
        target: the stress measures asked for (for traction loadings: those of the continuum
            traction field on the hull of the centers; see each function).
        residual: ``max |conj(achieved) - conj(target)|`` over the conjugate vector (stress
            units).
        net_force: (d,) ``sum f``; net_moment: (r,) ``sum (m + X x f)`` (about the origin).
    """

    forces: jax.Array
    moments: jax.Array
    particles: np.ndarray
    achieved: StressMeasures
    target: StressMeasures
    residual: float
    net_force: np.ndarray
    net_moment: np.ndarray


def _make_loads(packing, F, Mo, particles, target: StressMeasures) -> Loads:
    F = np.asarray(F, dtype=np.float64)
    Mo = np.asarray(Mo, dtype=np.float64)
    ach, nf, nm, _ = _loads_stress(packing, jnp.asarray(F), jnp.asarray(Mo))
    res = float(np.max(np.abs(_conj_np(ach) - _conj_np(target))))
    nf, nm = np.asarray(nf), np.asarray(nm)
    return Loads(
        forces=F,
        moments=Mo,
        particles=np.asarray(particles),
        achieved=jax.tree_util.tree_map(np.asarray, ach),
        target=jax.tree_util.tree_map(np.asarray, target),
        residual=res,
        net_force=nf,
        net_moment=nm,
    )


def _as_target(packing: Packing, target, vector: str) -> StressMeasures:
    d = packing.dim
    r = rotation_dim(d)
    if isinstance(target, StressMeasures):
        sig, T, M = (np.asarray(x, dtype=np.float64) for x in (target.sigma, target.T, target.M))
        if sig.shape != (d, d) or T.shape != (d, d, d) or M.shape != (d, r):
            raise LoadError(
                f"target stress measures must have shapes sigma ({d}, {d}), T ({d}, {d}, {d}), "
                f"M ({d}, {r}) for this {d}D packing; got {sig.shape}, {T.shape}, {M.shape}"
            )
        if not (np.isfinite(sig).all() and np.isfinite(T).all() and np.isfinite(M).all()):
            raise LoadError("target stress measures have NaN or infinite entries")
        asym = np.abs(T - T.transpose(1, 0, 2)).max()
        if asym > 1e-12 * max(np.abs(T).max(), 1e-300):
            raise LoadError(
                f"target T_ijk is not symmetric in i, j (largest |T_ijk - T_jik| = {asym:.3g}): "
                "the first moment of stress of loads is symmetric by definition (eqn 48)"
            )
        return StressMeasures(
            sigma=jnp.asarray(sig),
            T=jnp.asarray(0.5 * (T + T.transpose(1, 0, 2))),
            M=jnp.asarray(M),
        )
    if isinstance(target, Mapping):
        return stress_from_table(target, d)
    try:
        vec = np.asarray(target, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise LoadError(f"target must be numbers: {exc}") from None
    n = len(stress_labels(d))
    if vec.shape != (n,):
        raise LoadError(
            f"target must be StressMeasures, a {{label: value}} mapping or a ({n},) vector; "
            f"got shape {vec.shape}"
        )
    if vector == "conjugate":
        return _paper_np(vec, d)
    if vector == "paper":
        return stress_from_table(vec, d)
    raise LoadError(f"vector must be 'conjugate' or 'paper', got {vector!r}")


def _finite_target(t: StressMeasures) -> StressMeasures:
    """LoadError naming the entries of a target that are NaN or infinite."""
    bad = []
    for name, x in (("sigma", t.sigma), ("T", t.T), ("M", t.M)):
        a = np.asarray(x, dtype=np.float64)
        bad += [f"{name}{list(map(int, i))}" for i in np.argwhere(~np.isfinite(a))]
    if bad:
        raise LoadError(f"the target stress has NaN or infinite entries: {', '.join(bad[:12])}")
    return t


def _number(x) -> float:
    try:
        return float(x)
    except (TypeError, ValueError):
        raise OptionError(f"length_scale must be a positive number, got {x!r}") from None


def _forces_only_conditions(t: StressMeasures, d: int) -> list[str]:
    """Conditions forces-only equilibrated loads impose, each that the target violates."""
    sig, T, M = (np.asarray(x) for x in (t.sigma, t.T, t.M))
    scale = max(np.abs(sig).max(), np.abs(T).max(), np.abs(M).max(), 1e-300)
    out = []
    ax = AXES
    for i, j in itertools.combinations(range(d), 2):
        if abs(sig[i, j] - sig[j, i]) > _RTOL * scale:
            out.append(
                f"sigma_{ax[i]}{ax[j]} == sigma_{ax[j]}{ax[i]} (target {sig[i, j]:.6g} vs "
                f"{sig[j, i]:.6g}; forces alone in moment equilibrium give a symmetric sigma)"
            )
    e = levi_civita()
    if d == 2:

        def tl(a, b, c):  # the independent label of T_abc = T_bac
            return f"T_{ax[min(a, b)]}{ax[max(a, b)]}{ax[c]}"

        for i in range(2):
            want = T[i, 0, 1] - T[i, 1, 0]
            if abs(M[i, 0] - want) > _RTOL * scale:
                out.append(
                    f"M_{ax[i]}z == {tl(i, 0, 1)} - {tl(i, 1, 0)} "
                    f"(target {M[i, 0]:.6g} vs {want:.6g})"
                )
    else:
        want = np.einsum("jkl,ikl->ij", e, T)
        for i, j in itertools.product(range(3), range(3)):
            if abs(M[i, j] - want[i, j]) > _RTOL * scale:
                out.append(
                    f"M_{ax[i]}{ax[j]} == e_{ax[j]}kl T_{ax[i]}kl "
                    f"(target {M[i, j]:.6g} vs {want[i, j]:.6g})"
                )
    return out


def _conj_np(sm: StressMeasures) -> np.ndarray:
    """:func:`jaxgran.stress.paper_to_conjugate` in numpy (no JAX dispatch)."""
    return to_conjugate(*(np.asarray(x) for x in (sm.sigma, sm.T, sm.M)))


def _paper_np(vec: np.ndarray, d: int) -> StressMeasures:
    """:func:`jaxgran.stress.conjugate_to_paper` in numpy (T symmetric in i, j)."""
    sigma, T, M = from_conjugate(np.asarray(vec, dtype=np.float64), d)
    return StressMeasures(sigma=jnp.asarray(sigma), T=jnp.asarray(T), M=jnp.asarray(M))


def _load_matrix(packing: Packing, parts: np.ndarray, L: float, moments: bool) -> np.ndarray:
    """The linear map (n + d + r, Nb (d + [r])) from ``z = (f, m / L)`` of the loaded
    particles to [conjugate stress vector of the loads (eqns 43, 48, 56), net force, net
    moment]. Written out in numpy; :func:`loads_for_stress` checks its result with
    :func:`jaxgran.stress.stress_from_loads`."""
    d = packing.dim
    r = rotation_dim(d)
    V = float(packing.volume)
    X = np.asarray(packing.X)[parts]  # (nb, d)
    nb = len(parts)
    e_rtt = levi_civita_rotation(d).transpose(2, 0, 1)  # e_bkl, b a rotation axis
    I = np.eye(d)
    dsig = np.einsum("pa,bl->abpl", X, I) / V  # d sigma_ab / d f_pl
    dT = np.einsum("pa,pb,cl->abcpl", X, X, I) / V  # d T_abc / d f_pl
    dMf = np.einsum("pa,bkl,pk->abpl", X, e_rtt, X) / V  # d M_ab / d f_pl
    dMm = L * np.einsum("pa,bq->abpq", X, np.eye(r)) / V  # d M_ab / d (m_pq / L)
    rows = []
    for _, k, ii, fac in conjugate_map(d):
        if k == "sigma":
            rf, rm = dsig[ii], np.zeros((nb, r))
        elif k == "T":
            rf, rm = dT[ii], np.zeros((nb, r))
        else:
            rf, rm = dMf[ii], dMm[ii]
        rows.append(fac * np.concatenate([rf.ravel(), rm.ravel()]))
    for k in range(d):  # net force
        rows.append(np.concatenate([np.tile(I[k], nb), np.zeros(nb * r)]))
    for b in range(r):  # net moment sum (m_b + e_bkl X_k f_l)
        rows.append(
            np.concatenate(
                [np.einsum("kl,pk->pl", e_rtt[b], X).ravel(), L * np.tile(np.eye(r)[b], nb)]
            )
        )
    A = np.asarray(rows)
    return A if moments else A[:, : nb * d]


@jax.jit
def _loads_stress(packing: Packing, F: jax.Array, Mo: jax.Array):
    sm = stress_from_loads(packing, F, Mo)
    mom = moment(packing.X, F)
    return sm, F.sum(axis=0), (Mo + mom).sum(axis=0), jnp.abs(mom).sum()


def _row_labels(d: int) -> list[str]:
    r = rotation_dim(d)
    rot = ["z"] if d == 2 else list(AXES)
    return (
        [f"conj({s})" for s in stress_labels(d)]
        + [f"sum f_{AXES[k]}" for k in range(d)]
        + [f"sum moment_{rot[k]}" for k in range(r)]
    )


@float64(transformable=False, use_instead="jaxgran.stress_from_loads")
def loads_for_stress(
    packing: Packing,
    target,
    *,
    particles=None,
    moments: bool = False,
    length_scale: float | None = None,
    vector: Literal["conjugate", "paper"] = "conjugate",
) -> Loads:
    """Least-norm loads on boundary particles that produce exactly the target sigma, T, M
    (eqns 43, 48, 56) and are in overall force and moment equilibrium.

    Args:
        packing: the packing.
        target: :class:`~jaxgran.stress.StressMeasures`, a ``{label: value}`` mapping of the
            paper's stress measures, or an (n,) vector: the conjugate stress vector
            (``vector="conjugate"``, default) or the paper's values in
            :func:`~jaxgran.conventions.stress_labels` order (``vector="paper"``; see
            :func:`stress_from_table` for Table 1's printed order).
        particles: indices (or an (N,) mask) of the particles to load; default
            :func:`boundary_particles`.
        moments: also apply moments (needed when sigma is not symmetric, e.g. Table 1).
        length_scale: ``L`` in the norm ``||f||^2 + ||m / L||^2`` that is minimized (default
            the mean radius).

    Returns :class:`Loads` (forces (N, d), moments (N, r) zero off ``particles``).

    Raises:
        LoadError: the target is not achievable with these loads (the message says why:
            the equilibrium conditions of forces-only loads, or too few / degenerate
            particles for the number of stress components).

    The problem is linear and underdetermined: ``A z = b`` with ``z = (f, m / L)`` of the
    loaded particles and ``b`` the target conjugate vector with zero net force and moment;
    ``A`` (eqns 43, 48, 56 and the equilibrium sums written out, rows equilibrated) is
    solved by the SVD pseudo-inverse, and the achieved stress is checked with
    :func:`~jaxgran.stress.stress_from_loads`.
    """
    if not isinstance(packing, Packing):
        raise TypeError(f"packing must be a Packing, got {type(packing).__name__}")
    d = packing.dim
    r = rotation_dim(d)
    tgt = _finite_target(_as_target(packing, target, vector))
    parts = _check_particles(packing, particles)
    nb = len(parts)
    L = float(np.mean(np.asarray(packing.radii))) if length_scale is None else _number(length_scale)
    if not np.isfinite(L) or L <= 0:
        raise OptionError(f"length_scale must be positive, got {length_scale}")
    N = packing.num_particles
    kw = r if moments else 0
    nz = nb * (d + kw)
    A = _load_matrix(packing, parts, L, bool(moments))
    tconj = _conj_np(tgt)
    b = np.concatenate([tconj, np.zeros(d + r)])
    rn = np.linalg.norm(A, axis=1)
    rn = np.where(rn > 0, rn, 1.0)
    As, bs = A / rn[:, None], b / rn
    U, s, Vt = np.linalg.svd(As, full_matrices=False)
    keep = s > 1e-12 * (s[0] if len(s) else 1.0)
    z = Vt[keep].T @ ((U[:, keep].T @ bs) / s[keep])
    F = np.zeros((N, d))
    F[parts] = z[: nb * d].reshape(nb, d)
    Mo = np.zeros((N, r))
    if moments:
        Mo[parts] = L * z[nb * d :].reshape(nb, r)
    loads = _make_loads(packing, F, Mo, parts, tgt)

    scale = max(float(np.abs(tconj).max()), 1e-300)
    X = np.asarray(packing.X)
    arm = X[:, 0] * F[:, 1] - X[:, 1] * F[:, 0] if d == 2 else np.cross(X, F)
    mom_scale = float(np.abs(Mo).sum() + np.abs(arm).sum())
    bad_eq = np.abs(loads.net_force).max() > _RTOL * max(np.abs(F).sum(), 1e-300) or np.abs(
        loads.net_moment
    ).max() > _RTOL * max(mom_scale, 1e-300)
    if loads.residual > _RTOL * scale or bad_eq:
        reasons = [] if moments else _forces_only_conditions(tgt, d)
        rank = int(keep.sum())
        if reasons:
            why = (
                "with forces only (moments=False), overall equilibrium requires "
                + "; ".join(reasons)
                + ". Pass moments=True to apply moments as well"
            )
        else:
            # the combinations of target and equilibrium the loads cannot reach
            left = np.linalg.svd(As, full_matrices=True)[0][:, rank:]
            labs = _row_labels(d)
            combos = []
            for k in range(min(left.shape[1], 4)):
                v = left[:, k] / rn
                v = v / np.abs(v).max()
                terms = [
                    f"{v[i]:+.3g} {labs[i]}" for i in np.argsort(-np.abs(v))[:4] if abs(v[i]) > 1e-3
                ]
                combos.append(" ".join(terms))
            why = (
                f"the loads on these {nb} particles ({nz} unknowns) span only {rank} of the "
                f"{len(b)} stress and equilibrium components (too few particles, or positions "
                "on a line/conic); unreachable combinations: " + "; ".join(f"[{c}]" for c in combos)
            )
        raise LoadError(
            f"cannot produce the target stress with loads on {nb} particles: residual "
            f"{loads.residual:.3g} (target scale {scale:.3g}); {why}"
        )
    return loads


# --------------------------------------------------------------------------- tractions


def _exponents(d: int, max_deg: int) -> list[tuple[int, ...]]:
    return [
        a
        for deg in range(max_deg + 1)
        for a in itertools.product(range(deg + 1), repeat=d)
        if sum(a) == deg
    ]


def _hull_moments(hull: ConvexHull, points: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Volume, ``int X dV`` (d,) and ``int X X^T dV`` (d, d) of the hull (simplex fan)."""
    d = points.shape[1]
    c = points[hull.vertices].mean(axis=0)
    V = points[hull.simplices]  # (F, d, d)
    verts = np.concatenate([V, np.broadcast_to(c, (len(V), 1, d))], axis=1)  # (F, d+1, d)
    vol = np.abs(np.linalg.det(V - c)) / (2.0 if d == 2 else 6.0)
    s = verts.sum(axis=1)
    first = (vol[:, None] * s / (d + 1)).sum(axis=0)
    outer = np.einsum("fvi,fvj->fij", verts, verts) + np.einsum("fi,fj->fij", s, s)
    second = (vol[:, None, None] * outer / ((d + 1) * (d + 2))).sum(axis=0)
    return float(vol.sum()), first, second


def _surface_samples(hull: ConvexHull, points: np.ndarray, h: float):
    """Points on the hull surface and their outward area vectors (subsegments in 2D,
    sub-triangles in 3D of size about ``h``)."""
    d = points.shape[1]
    normals = hull.equations[:, :d]
    P = points[hull.simplices]  # (F, d, d)
    if d == 2:
        length = np.linalg.norm(P[:, 1] - P[:, 0], axis=1)
        k = np.maximum(1, np.ceil(length / h).astype(int))
        f = np.repeat(np.arange(len(P)), k)
        start = np.repeat(np.cumsum(k) - k, k)
        i = np.arange(len(f)) - start
        t = (i + 0.5) / k[f]
        x = P[f, 0] + t[:, None] * (P[f, 1] - P[f, 0])
        a = normals[f] * (length[f] / k[f])[:, None]
        return x, a
    e1, e2 = P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]
    area = 0.5 * np.linalg.norm(np.cross(e1, e2), axis=1)
    edge = np.max(
        np.stack(
            [
                np.linalg.norm(e1, axis=1),
                np.linalg.norm(e2, axis=1),
                np.linalg.norm(P[:, 2] - P[:, 1], axis=1),
            ]
        ),
        axis=0,
    )
    k = np.maximum(1, np.ceil(edge / h).astype(int))
    xs, as_ = [], []
    for kk in np.unique(k):  # a few distinct subdivision levels, not a loop over facets
        sel = np.flatnonzero(k == kk)
        up = [((i + 1 / 3) / kk, (j + 1 / 3) / kk) for i in range(kk) for j in range(kk - i)]
        down = [((i + 2 / 3) / kk, (j + 2 / 3) / kk) for i in range(kk) for j in range(kk - i - 1)]
        bary = np.asarray(up + down)  # (kk^2, 2)
        x = (
            P[sel, None, 0]
            + bary[None, :, 0, None] * e1[sel, None]
            + bary[None, :, 1, None] * e2[sel, None]
        )
        a = np.broadcast_to((normals[sel] * (area[sel] / kk**2)[:, None])[:, None], x.shape)
        xs.append(x.reshape(-1, 3))
        as_.append(a.reshape(-1, 3))
    return np.concatenate(xs), np.concatenate(as_)


def _area_vectors(
    packing: Packing, parts: np.ndarray, spacing: float | None, order: int
) -> tuple[np.ndarray, dict]:
    """Tributary area vectors (Nb, d) of the loaded particles.

    The hull of the centers is cut into pieces of size ``spacing`` (subsegments in 2D,
    sub-triangles in 3D); each piece's outward area vector ``n dS`` goes to the nearest
    loaded particle (``a0``). The particles sit up to ``width`` inside the hull, so the
    discrete surface moments ``sum_a phi(X_a) a_a`` fall short of the exact ones; a
    correction, least norm weighted by each particle's tributary area (particles without
    area stay nearly unloaded), makes them equal ``int_S phi n dS = int_V grad phi dV`` for
    every monomial ``phi`` of degree ``<= order`` (divergence theorem over the hull; exact
    volume moments of the hull), scaled by ``V / V_hull``."""
    pos = np.asarray(packing.positions)
    X = np.asarray(packing.X)
    org = np.asarray(packing.origin)
    d = packing.dim
    hull = _hull(pos)
    rad = np.asarray(packing.radii)
    h = 0.5 * float(rad.mean()) if spacing is None else float(spacing)
    if not np.isfinite(h) or h <= 0:
        raise OptionError(f"spacing must be a positive length, got {spacing}")
    xs, avec = _surface_samples(hull, pos, h)
    owner = cKDTree(pos[parts]).query(xs)[1]
    a0 = np.zeros((len(parts), d))
    np.add.at(a0, owner, avec)
    Vh, first, second = _hull_moments(hull, pos - org)
    V = float(packing.volume)
    # targets: int_S X^alpha n_k dS = int_V d_k X^alpha dV = alpha_k int_V X^(alpha - e_k) dV
    exps = _exponents(d, order)
    Lx = max(float(np.abs(X).max()), 1e-300)

    def vol_moment(beta):
        deg = sum(beta)
        if deg == 0:
            return Vh
        if deg == 1:
            return first[int(np.argmax(beta))]
        ij = [i for i in range(d) for _ in range(beta[i])]
        return second[ij[0], ij[1]]

    tgt = np.zeros((len(exps), d))
    for q, al in enumerate(exps):  # monomials, not particles
        for k in range(d):
            if al[k]:
                beta = list(al)
                beta[k] -= 1
                tgt[q, k] = al[k] * vol_moment(tuple(beta)) / Lx ** sum(al)
    tgt *= V / Vh
    Xs = X[parts] / Lx
    Phi = np.stack([np.prod(Xs ** np.asarray(al), axis=1) for al in exps], axis=1)  # (Nb, nq)
    area = np.linalg.norm(a0, axis=1)
    w = area + 1e-2 * max(area.mean(), 1e-300)
    # min sum_a |da_a|^2 / w_a  subject to  Phi^T (a0 + da) = tgt
    lam = np.linalg.lstsq(Phi.T @ (w[:, None] * Phi), tgt - Phi.T @ a0, rcond=1e-13)[0]
    a = a0 + w[:, None] * (Phi @ lam)
    info = {
        "hull_volume": Vh,
        "hull_first": first,
        "hull_second": second,
        "samples": len(xs),
        "correction": float(np.linalg.norm(a - a0) / max(np.linalg.norm(a0), 1e-300)),
    }
    return a, info


def _symmetric_divfree(sigma0: np.ndarray, g: np.ndarray, d: int) -> None:
    scale = max(np.abs(sigma0).max(), 1e-300)
    if np.abs(sigma0 - sigma0.T).max() > _RTOL * scale:
        raise LoadError(
            "sigma must be symmetric for tractions of forces only in moment equilibrium "
            f"(sigma_xy = {sigma0[0, 1]:.6g}, sigma_yx = {sigma0[1, 0]:.6g}); use "
            "loads_for_stress(..., moments=True) for a non-symmetric stress"
        )
    if g is not None:
        gs = max(np.abs(g).max(), 1e-300)
        if np.abs(g - g.transpose(1, 0, 2)).max() > _RTOL * gs:
            raise LoadError(
                "the stress gradient g_kjm must be symmetric in k, j (a symmetric stress field)"
            )
        div = np.einsum("kjk->j", g)
        if np.abs(div).max() > _RTOL * gs:
            raise LoadError(
                f"the stress field sigma_kj + g_kjm X_m is not in equilibrium: div sigma = "
                f"g_kjk = {div.tolist()} must vanish (no body forces)"
            )


def _traction_target(packing, info, sigma0, g) -> StressMeasures:
    """sigma, T, M of the continuum stress field ``sigma0 + g.X`` (symmetric, div-free)
    whose tractions act on the hull: ``sigma = (1/V) int sigma dV``, ``T_ijk = (1/V) int
    (X_i sigma_jk + X_j sigma_ik) dV``, ``M_ij = e_jkl T_ikl``, scaled to V."""
    d = packing.dim
    Vh, first, second = info["hull_volume"], info["hull_first"], info["hull_second"]
    s = float(packing.volume) / Vh
    # int sigma_jk dV = sigma0 Vh + g_jkm first_m
    # int X_i sigma_jk dV = sigma0_jk first_i + g_jkm second_im
    isig = sigma0 * Vh + np.einsum("jkm,m->jk", g, first)
    ixs = np.einsum("jk,i->ijk", sigma0, first) + np.einsum("jkm,im->ijk", g, second)
    V = float(packing.volume)
    sigma = s * isig / V
    T = s * (ixs + ixs.transpose(1, 0, 2)) / V
    if d == 2:
        M = (T[:, 0, 1] - T[:, 1, 0])[:, None]
    else:
        M = np.einsum("jkl,ikl->ij", levi_civita(), T)
    return StressMeasures(sigma=jnp.asarray(sigma), T=jnp.asarray(T), M=jnp.asarray(M))


@float64(transformable=False)
def linear_traction_loads(
    packing: Packing,
    gradient,
    sigma=None,
    *,
    particles=None,
    spacing: float | None = None,
    exact_order: int = 3,
) -> Loads:
    """Forces from the tractions ``t_j = sigma_kj(X) n_k`` of a linearly varying stress field
    ``sigma_kj(X) = sigma_kj + g_kjm X_m`` on the hull of the particle centers.

    Args:
        packing: the packing.
        gradient: (d, d, d) ``g_kjm``, symmetric in k, j and divergence free (``g_kjk = 0``),
            so that the tractions are in equilibrium.
        sigma: (d, d) symmetric stress at the origin (default 0).
        particles: loaded particles (default :func:`boundary_particles`).
        spacing: size of the pieces the hull surface is cut into (default half the mean
            radius).
        exact_order: the discrete surface moments of the area vectors are made exact up to
            this polynomial degree (see ``_area_vectors``): 3 (default) makes sigma, T and M
            of the loads exactly those of the linear field; 2 makes sigma exact and T, M
            approximate, with a smaller correction of the tributary areas (the cubic
            moments need corrections of some 20-50 % for random packings whose boundary
            particles sit inside the hull, the quadratic ones some 5-10 %).

    Each loaded particle gets ``f^a = sigma(X^a)^T a^a`` with ``a^a`` its tributary area
    vector (the hull pieces nearest to it, corrected so that the discrete surface moments up
    to ``exact_order`` equal the exact ones; see ``_area_vectors``). The loads are in force
    and moment equilibrium, and (``exact_order=3``) reproduce exactly the stress measures of
    the continuum field on the hull (``Loads.target``):
    ``sigma = <sigma(X)>``, ``T_ijk = <X_i sigma_jk + X_j sigma_ik>``, ``M_ij = e_jkl T_ikl``
    (averages over the hull, scaled by ``V_hull / V``).

    Example (2D bending, a polar stress M_xz): ``sigma_xx = c y`` is ``gradient[0, 0, 1] =
    c``; it gives ``T_xyx = c I_yy`` and ``M_xz = -c I_yy`` (``I_yy = <y^2>``), like loading
    case II of the paper.
    """
    if not isinstance(packing, Packing):
        raise TypeError(f"packing must be a Packing, got {type(packing).__name__}")
    d = packing.dim
    g = np.asarray(gradient, dtype=np.float64)
    if g.shape != (d, d, d) or not np.isfinite(g).all():
        raise LoadError(f"gradient must be a finite ({d}, {d}, {d}) array, got shape {g.shape}")
    s0 = np.zeros((d, d)) if sigma is None else np.asarray(sigma, dtype=np.float64)
    if s0.shape != (d, d) or not np.isfinite(s0).all():
        raise LoadError(f"sigma must be a finite ({d}, {d}) array, got shape {s0.shape}")
    _symmetric_divfree(s0, g, d)
    if exact_order not in (2, 3):
        raise OptionError(f"exact_order must be 2 or 3 (equilibrium needs 2), got {exact_order}")
    parts = _check_particles(packing, particles)
    a, info = _area_vectors(packing, parts, spacing, int(exact_order))
    X = np.asarray(packing.X)[parts]
    sig_at = s0[None] + np.einsum("kjm,am->akj", g, X)  # (Nb, d, d)
    f = np.einsum("akj,ak->aj", sig_at, a)
    F = np.zeros((packing.num_particles, d))
    F[parts] = f
    Mo = np.zeros((packing.num_particles, rotation_dim(d)))
    return _make_loads(packing, F, Mo, parts, _traction_target(packing, info, s0, g))


@float64(transformable=False)
def uniform_stress_loads(
    packing: Packing, sigma, particles=None, *, spacing: float | None = None
) -> Loads:
    """Forces from the tractions ``t = sigma . n`` of a uniform stress on the hull of the
    particle centers (the classic boundary loading), lumped onto the loaded particles by
    tributary area (see :func:`linear_traction_loads`, of which this is ``g = 0``).

    ``sigma`` (d, d) must be symmetric. The loads are in equilibrium and reproduce exactly
    ``sigma`` through eqn 43, with ``T_ijk = sigma_jk xbar_i + sigma_ik xbar_j`` (``xbar``
    the hull centroid from the origin: zero for the default origin) and ``M_ij =
    e_jkl T_ikl`` (surface moments exact to degree 2, which is all a uniform stress needs).
    """
    d = packing.dim
    return linear_traction_loads(
        packing, np.zeros((d, d, d)), sigma, particles=particles, spacing=spacing, exact_order=2
    )


# --------------------------------------------------------------------------- tributary


def tributary_lengths(packing: Packing, particles=None, *, spacing: float | None = None):
    """(Nb,) tributary length (2D; area in 3D) of each loaded particle: the pieces of the
    hull of the centers (size ``spacing``, default half the mean radius) nearest to it.
    Their sum is the hull's perimeter (surface area)."""
    parts = _check_particles(packing, particles)
    pos = np.asarray(packing.positions)
    h = 0.5 * float(np.mean(np.asarray(packing.radii))) if spacing is None else float(spacing)
    if not np.isfinite(h) or h <= 0:
        raise OptionError(f"spacing must be a positive length, got {spacing}")
    xs, avec = _surface_samples(_hull(pos), pos, h)
    owner = cKDTree(pos[parts]).query(xs)[1]
    return np.bincount(owner, weights=np.linalg.norm(avec, axis=1), minlength=len(parts))


@float64(transformable=False, use_instead="jaxgran.stress_from_loads")
def tributary_loads_for_stress(
    packing: Packing,
    target,
    *,
    particles=None,
    moments: bool = False,
    length_scale: float | None = None,
    spacing: float | None = None,
    vector: Literal["conjugate", "paper"] = "conjugate",
    moment_equilibrium: bool = True,
) -> Loads:
    """Loads that produce exactly the target sigma, T, M in overall equilibrium, like
    :func:`loads_for_stress`, but least norm in the norm weighted by tributary length:
    minimize ``sum_a (|f_a|^2 + |m_a / L|^2) / w_a`` with ``w_a`` the tributary length of
    particle ``a`` (:func:`tributary_lengths`, floored at 1 % of their mean).

    The solution is ``z_a = w_a (A^T lambda)_a``: the loads are those of a traction density
    (a polynomial of the position, degree 2) times each particle's share of the boundary,
    so particles set back from the hull, with little share, carry little load. Arguments
    as :func:`loads_for_stress` (``spacing`` as :func:`tributary_lengths`).

    ``moment_equilibrium=False`` drops the net-moment condition (the net force stays zero):
    with forces only, the loads then reach a non-symmetric sigma, whose net moment
    ``V (sigma_xy - sigma_yx)`` (2D) a support must carry, while ``M_ij = e_jkl T_ikl``
    still holds (eqn 56 for forces only), as in the paper's Table 1."""
    if not isinstance(packing, Packing):
        raise TypeError(f"packing must be a Packing, got {type(packing).__name__}")
    d = packing.dim
    r = rotation_dim(d)
    tgt = _as_target(packing, target, vector)
    parts = _check_particles(packing, particles)
    L = float(np.mean(np.asarray(packing.radii))) if length_scale is None else float(length_scale)
    if not np.isfinite(L) or L <= 0:
        raise OptionError(f"length_scale must be positive, got {length_scale}")
    w = tributary_lengths(packing, parts, spacing=spacing)
    w = w + 1e-2 * max(float(w.mean()), 1e-300)
    nb = len(parts)
    A = _load_matrix(packing, parts, L, bool(moments))
    b = np.concatenate([_conj_np(tgt), np.zeros(d + r)])
    if not moment_equilibrium:
        A, b = A[:-r], b[:-r]
    # z = D y, min |y|: D = sqrt(w) per force (and moment) component of each particle
    D = np.sqrt(np.concatenate([np.repeat(w, d), np.repeat(w, r) if moments else []]))
    rn = np.linalg.norm(A, axis=1)
    rn = np.where(rn > 0, rn, 1.0)
    U, s, Vt = np.linalg.svd(A * D[None, :] / rn[:, None], full_matrices=False)
    keep = s > 1e-12 * (s[0] if len(s) else 1.0)
    z = D * (Vt[keep].T @ ((U[:, keep].T @ (b / rn)) / s[keep]))
    F = np.zeros((packing.num_particles, d))
    F[parts] = z[: nb * d].reshape(nb, d)
    Mo = np.zeros((packing.num_particles, r))
    if moments:
        Mo[parts] = L * z[nb * d :].reshape(nb, r)
    loads = _make_loads(packing, F, Mo, parts, tgt)
    scale = max(float(np.abs(b).max()), 1e-300)
    if loads.residual > _RTOL * scale or np.abs(loads.net_force).max() > _RTOL * max(
        np.abs(F).sum(), 1e-300
    ):
        raise LoadError(
            f"cannot produce the target stress with loads on {nb} particles: residual "
            f"{loads.residual:.3g} (target scale {scale:.3g}); see loads_for_stress for the "
            "diagnosis"
        )
    return loads
