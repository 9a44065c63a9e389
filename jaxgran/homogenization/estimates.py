"""Continuum estimates of a periodic cell's stiffness beside the exact one: the uniform
strain tensor (eqn 62 through the images), the polynomial-field [C] of the cell and its
condensed first-order tensor, and :func:`compare_with_continuum`. Any
:class:`~jaxgran.law.ContactLaw`: every sum is :func:`jaxgran.operators.constitutive_from_blocks`
of the law's tangent (:func:`jaxgran.operators.tangent`)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ..conventions import float64, strain_blocks, strain_size
from ..law import ContactLaw
from ..moduli import block_tensor, moduli, symmetrize
from ..operators import branch_strain_operator, constitutive_from_blocks, strain_operator
from ..packing import Packing
from .cell import born_part, cell_tangent, check_law
from .exact import (
    EffectiveStiffness,
    Rotations,
    check_options,
    effective_stiffness,
    relax_mean_rotation,
)

__all__ = [
    "cell_as_packing",
    "cell_constitutive_matrix",
    "compare_with_continuum",
    "polynomial_estimate",
    "uniform_strain_tensor",
]


@float64(transformable=False)
def uniform_strain_tensor(packing, law: ContactLaw) -> np.ndarray:
    """Eqn 62 through the periodic images: ``A_ijkl = (1/V) sum_c l_i K_jk l_l`` (d, d, d, d),
    the uniform-strain (Voigt, upper-bound) stiffness, for any law: ``(1/V) sum_c
    B^E_c^T S_c B^E_c`` (+ the geometric term of a prestressed reference) in the
    convention of :class:`~jaxgran.homogenize.EffectiveStiffness`."""
    check_law(law, packing.num_contacts)
    H = np.asarray(born_part(cell_tangent(packing, law)))
    return block_tensor(H, packing.dim) / float(packing.volume)


def _cell_strain_geometry(packing):
    """X^a, X^b (M, d) of each contact placed at its wrapped midpoint, and X^c (M, d)."""
    cell = np.asarray(packing.cell, dtype=np.float64)
    l = np.asarray(packing.branch_vector)
    r_ac = np.asarray(packing.r_ac)
    mid = np.asarray(packing.positions)[np.asarray(packing.contacts)[:, 0]] + 0.5 * l
    frac = mid @ np.linalg.inv(cell)
    Xm = (frac - np.floor(frac)) @ cell  # midpoints wrapped into the cell
    Xm = Xm - Xm.mean(axis=0)
    Xa, Xb = Xm - 0.5 * l, Xm + 0.5 * l
    return Xa, Xb, Xa + r_ac


def cell_as_packing(packing) -> Packing:
    """The cell unfolded contact by contact into a plain :class:`jaxgran.packing.Packing`:
    particles ``2c`` at ``X^a`` and ``2c + 1`` at ``X^b`` (the wrapped-midpoint placement of
    :func:`polynomial_estimate`), contact ``c = (2c, 2c + 1)``, the same contact points,
    ``V = |det cell|`` and origin 0 -- for the continuum module (``jaxgran.continuum``), whose
    sums run over contacts only."""
    Xa, Xb, Xc = _cell_strain_geometry(packing)
    m, d = Xa.shape
    con = np.asarray(packing.contacts)
    rad = np.asarray(packing.radii)
    with jax.enable_x64(True):
        return Packing(
            positions=jnp.asarray(np.stack([Xa, Xb], axis=1).reshape(2 * m, d)),
            radii=jnp.asarray(np.stack([rad[con[:, 0]], rad[con[:, 1]]], axis=1).reshape(-1)),
            contacts=jnp.asarray(np.arange(2 * m).reshape(m, 2), dtype=jnp.int64),
            contact_points=jnp.asarray(Xc),
            volume=jnp.asarray(float(packing.volume)),
            origin=jnp.zeros(d),
        )


@float64(transformable=False)
def cell_constitutive_matrix(packing, law: ContactLaw) -> np.ndarray:
    """The polynomial method's ``[C] = (1/V) d2W/d{eps}2`` (12x12 in 2D, 36x36 in 3D; order of
    :func:`jaxgran.conventions.strain_labels`) for the cell, each contact placed at its
    wrapped midpoint (see :func:`polynomial_estimate`); the same as
    ``jaxgran.continuum.constitutive_matrix(cell_as_packing(packing), law)``: ``B_c`` of
    :func:`jaxgran.operators.strain_operator` on the unfolded cell, ``S_c`` (and ``Kg_c``)
    the law's tangent at the periodic contacts."""
    check_law(law, packing.num_contacts)
    _, _, _, S, Kg = cell_tangent(packing, law)
    unfolded = cell_as_packing(packing)
    B = strain_operator(unfolded)
    Bl = branch_strain_operator(unfolded) if Kg is not None else None
    return np.asarray(constitutive_from_blocks(B, S, float(packing.volume), Bl, Kg))


@float64(transformable=False)
def polynomial_estimate(
    packing,
    law: ContactLaw,
    *,
    rotations: Rotations = "free",
    mean_rotation: bool = False,
) -> np.ndarray:
    """The polynomial-field (microstructural continuum) estimate of the first-order stiffness.

    The quadratic displacement / linear rotation fields of Chang & Liao (eqns 19-28) are
    applied to the cell with each contact placed at the midpoint of its branch vector wrapped
    into the cell (``X^a = X^m - l/2``, ``X^b = X^m + l/2``, ``J = X^m l + l X^m``, ``X`` from
    the centroid of those midpoints). The fields are not periodic, so the placement is a
    choice (wrapping a different representative changes the estimate slightly); this one
    gives A back for a lattice whose contacts are symmetric about the cell's center.
    ``[C] = (1/V) d2W/d{eps}2`` (12x12 / 36x36) (:func:`cell_constitutive_matrix`).
    The higher-order strains (``eps_ijk`` and, with free rotations, ``kappa``) are then
    condensed out (their conjugate stresses T and M set to zero), leaving a (d, d, d, d)
    tensor in the convention of :class:`EffectiveStiffness`: on the micro-strain
    (``mean_rotation=True``), on E with the mean rotation relaxed (free, default), or on
    ``E = u_i,j`` with ``omega = 0`` (held).

    Not a bound: the quadratic fields are not periodic. It lies below the uniform-strain A
    (it relaxes more variables with the same first-order strain)."""
    free = check_options(rotations, mean_rotation)
    d = packing.dim
    n = strain_size(d)
    Hfull = cell_constitutive_matrix(packing, law)
    blocks = strain_blocks(d)
    first = np.arange(n)[blocks["eps"]]
    eps2 = np.arange(n)[blocks["eps2"]]
    kap = np.arange(n)[blocks["kappa"]]
    # omega = 0 (held): eps_ijk = u_i,jk and kappa = 0 (not free); condense eps_ijk only
    other = np.concatenate([eps2, kap]) if free else eps2
    Hee = Hfull[np.ix_(first, first)]
    Heo = Hfull[np.ix_(first, other)]
    Hoo = Hfull[np.ix_(other, other)]
    Hc = Hee - Heo @ np.linalg.pinv(Hoo, rcond=1e-12) @ Heo.T
    C = block_tensor(Hc, d)
    if free and not mean_rotation:
        C = relax_mean_rotation(C)
    return C


def _moduli_dict(C) -> dict:
    m = moduli(C).as_dict()
    m.pop("dim")
    return m


@float64(transformable=False)
def compare_with_continuum(
    packing,
    law: ContactLaw,
    *,
    rotations: Rotations = "free",
    mean_rotation: bool = False,
    polynomial: bool = True,
    exact: EffectiveStiffness | None = None,
) -> dict:
    """Moduli of the exact stiffness beside the continuum estimates.

    Returns ``{"exact": Moduli-dict, "uniform_strain": ..., "polynomial": ... (if asked),
    "ratio_uniform_strain": {bulk, shear} (estimate / exact), "ratio_polynomial": ...,
    "distance_uniform_strain": |Csym_est - Csym| / |Csym| (Frobenius), "distance_polynomial":
    ...}``. With free rotations and no mean rotation the uniform-strain tensor is taken with
    its mean rotation relaxed (:func:`relax_mean_rotation`), like the exact one."""
    ex = (
        exact
        if exact is not None
        else effective_stiffness(packing, law, rotations=rotations, mean_rotation=mean_rotation)
    )
    Cx = np.asarray(ex.C)
    A = uniform_strain_tensor(packing, law)
    if rotations == "free" and not mean_rotation:
        A = relax_mean_rotation(A)
    est = {"uniform_strain": A}
    if polynomial:
        est["polynomial"] = polynomial_estimate(
            packing, law, rotations=rotations, mean_rotation=mean_rotation
        )
    mx = _moduli_dict(Cx)
    out: dict = {"exact": mx}
    Sx = symmetrize(Cx)
    for name, C in est.items():
        m = _moduli_dict(C)
        out[name] = m
        out[f"ratio_{name}"] = {
            k: (m[k] / mx[k] if mx[k] != 0 else float("nan")) for k in ("bulk", "shear")
        }
        out[f"distance_{name}"] = float(np.linalg.norm(symmetrize(C) - Sx) / np.linalg.norm(Sx))
    return out
