"""Classic traction loadings of a packing's boundary (Chang & Liao 1990, eqns 43, 48, 56):
forces from the tractions of a uniform (:func:`uniform_stress_loads`) or linearly varying
(:func:`linear_traction_loads`) stress field on the hull of the particle centres, lumped
onto the boundary particles by tributary area vectors whose surface moments are made exact.
"""

from __future__ import annotations

import itertools

import jax.numpy as jnp
import numpy as np
from scipy.spatial import cKDTree

from .conventions import float64, levi_civita, rotation_dim
from .errors import LoadError, OptionError
from .loads_boundary import _check_particles, _hull, _hull_moments, _surface_samples
from .loads_stress import _RTOL, Loads, _make_loads
from .packing import Packing
from .stress import StressMeasures

__all__ = ["linear_traction_loads", "uniform_stress_loads"]


def _exponents(d: int, max_deg: int) -> list[tuple[int, ...]]:
    return [
        a
        for deg in range(max_deg + 1)
        for a in itertools.product(range(deg + 1), repeat=d)
        if sum(a) == deg
    ]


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
