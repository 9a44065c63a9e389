"""Loads on boundary particles that produce prescribed stress measures exactly, in
equilibrium (Chang & Liao 1990, eqns 43, 48, 56; the conditions on the targets in
:mod:`jaxgran.loads`): least norm (:func:`loads_for_stress`) or least norm weighted by
tributary length (:func:`tributary_loads_for_stress`); the targets from a table of the
paper's values (:func:`stress_from_table`) and the result, :class:`Loads`.

Shapes: N particles, d, r, ``Nb`` loaded particles, n = 12 (2D) or 36 (3D) entries of the
conjugate stress vector (:mod:`jaxgran.stress_vector`).
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Mapping, Sequence
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np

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
from .loads_boundary import _check_particles, tributary_lengths
from .packing import Packing
from .stress import StressMeasures, conjugate_to_paper, paper_to_conjugate, stress_from_loads
from .stress_vector import conjugate_map, parse_stress_label

__all__ = [
    "Loads",
    "loads_for_stress",
    "stress_from_table",
    "tributary_loads_for_stress",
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
    res = float(np.max(np.abs(paper_to_conjugate(ach) - paper_to_conjugate(target))))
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
        return conjugate_to_paper(vec, d)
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


def _why_unreachable(tgt, d: int, moments: bool, As, rn, rank: int, nb: int, nz: int) -> str:
    """Why :func:`loads_for_stress` cannot reach the target: the equilibrium conditions of
    forces-only loads, or the combinations of target and equilibrium (rows of the
    row-equilibrated load matrix ``As``, norms ``rn``) that the loads do not span."""
    reasons = [] if moments else _forces_only_conditions(tgt, d)
    if reasons:
        return (
            "with forces only (moments=False), overall equilibrium requires "
            + "; ".join(reasons)
            + ". Pass moments=True to apply moments as well"
        )
    left = np.linalg.svd(As, full_matrices=True)[0][:, rank:]
    labs = _row_labels(d)
    combos = []
    for k in range(min(left.shape[1], 4)):
        v = left[:, k] / rn
        v = v / np.abs(v).max()
        terms = [f"{v[i]:+.3g} {labs[i]}" for i in np.argsort(-np.abs(v))[:4] if abs(v[i]) > 1e-3]
        combos.append(" ".join(terms))
    return (
        f"the loads on these {nb} particles ({nz} unknowns) span only {rank} of the "
        f"{As.shape[0]} stress and equilibrium components (too few particles, or positions "
        "on a line/conic); unreachable combinations: " + "; ".join(f"[{c}]" for c in combos)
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
    tconj = paper_to_conjugate(tgt)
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
        why = _why_unreachable(tgt, d, moments, As, rn, int(keep.sum()), nb, nz)
        raise LoadError(
            f"cannot produce the target stress with loads on {nb} particles: residual "
            f"{loads.residual:.3g} (target scale {scale:.3g}); {why}"
        )
    return loads


# --------------------------------------------------------------------------- tributary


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
    b = np.concatenate([paper_to_conjugate(tgt), np.zeros(d + r)])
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
