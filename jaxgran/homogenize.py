"""Exact homogenized stiffness of a periodic packing, its moduli, and the continuum estimates.

Shapes: N particles, M contacts, d dimensions, r rotation components (1 in 2D, 3 in 3D).

The problem
-----------
A macroscopic displacement gradient ``E`` (d, d), ``E_ij = du_i/dX_j``, is applied to a
:class:`~jaxgran.periodic.PeriodicPacking`: particle ``a`` moves by ``u^a = E X^a + v^a``
and rotates by ``omega^a = phi^a``, with periodic fluctuations ``q = (v, phi)``. Through
the image of b (eqns 1-2 of Chang & Liao 1990, the branch vector ``l`` through the image)::

    delta = (v^b - v^a) + E l + phi^b x r^bc - phi^a x r^ac,    theta = phi^b - phi^a

and ``W(E, q) = sum_c w_c(delta, theta)``, the contact law's energy (any
:class:`~jaxgran.law.ContactLaw`; ``1/2 (delta.K.delta + theta.G.theta)`` for the linear law).
Minimizing over ``q`` gives the exact (relaxed) energy ``1/2 E:(V C):E`` with ::

    V C = d2W/dE2 - Xi^T K^-1 Xi,     K = d2W/dq2,   Xi = d2W/dq dE

``d2W/dE2 / V`` is the affine (Born, uniform-strain) part, equal to the tensor ``A`` of
eqn 62; ``Xi^T K^-1 Xi / V`` is the non-affine relaxation (positive semi-definite when K
is). All second derivatives come from the operator layer (:mod:`jaxgran.operators`): the
law's tangent ``S_c`` (and ``Kg_c`` for a prestressed reference, with ``dl = E l + v_b - v_a``)
sandwiched between ``D_c`` and the cell strain operator ``B^E_c`` gives each contact's block of
``[q_a, q_b, E]`` (:func:`jaxgran.operators.cell_blocks`); the blocks are scattered into a
sparse K by :func:`jaxgran.discrete.assembly.assemble` and into a dense Xi (ndof, d^2); K is
factorized once by the discrete method's direct solver and solved for the d^2 right-hand
sides (:mod:`jaxgran.homogenization.cell`).

Index convention
----------------
``C`` (d, d, d, d) maps the displacement gradient to jaxgran's stress,
``sigma_ij = C_ijkl E_kl`` with ``sigma_ij = (1/V) sum_c l_i f_j`` (f on particle a,
tension positive; :mod:`jaxgran.stress`). Since ``(1/V) dW/dE_ji = sigma_ij``,
``C_ijkl = (1/V) d2W/dE_ji dE_kl``: the paper's order, in which ``A_ijkl = (1/V) sum_c
l_i K_jk l_l`` and the major symmetry reads ``C_ijkl = C_lkji``. On symmetric strains only
the minor-symmetrized tensor matters (:func:`symmetrize`), and there the index order is
immaterial: ``w = 1/2 eps_ij Csym_ijkl eps_kl``.

Rotations
---------
* ``rotations="free"`` (default, micropolar): every ``phi^a`` is a fluctuation, including
  their mean. A rigid rotation of the cell (skew E with every particle turning with it)
  then costs nothing, so ``C`` has the minor symmetries: classical (Cauchy) elasticity.
* ``rotations="held"``: ``omega = 0`` for every particle; ``C`` acts on the full E and has
  only the major symmetry (rotating the centers without the particles strains the
  tangential springs). This is the frictionless / central-force setting.
* ``mean_rotation=True`` (with free rotations): the mean rotation ``w`` of the particles is a
  macroscopic variable and ``phi`` has zero mean (unweighted, over the particles that have
  rotational stiffness). Since ``delta`` then depends on ``E`` and ``w`` only through the
  micro-strain ``eps_ij = E_ij + e_ijm w_m`` (eqn 26), ``C`` is returned as the
  (non-symmetric) tensor on ``eps`` -- directly comparable with ``A`` of eqn 62, which acts
  on the same ``eps``. :meth:`EffectiveStiffness.displacement_rotation_matrix` gives the
  ``(d^2 + r) x (d^2 + r)`` matrix on ``(E, w)``.

Zero-stiffness degrees of freedom (rattlers, or rotations when ``ks = G = 0``) are dropped;
the rigid translation of each connected cluster is removed by pinning one particle of it.
What is left must be non-singular, else :class:`~jaxgran.errors.SingularSystemError`.

Prestress
---------
A :class:`~jaxgran.law.Prestressed` law carries the contact forces of its reference state;
their geometric stiffness enters the cell problem on ``dl = E l + v_b - v_a``. For a pair
potential ``U(r)``, ``Prestressed(LinearContactLaw(kn=U''), force=U'(r) n)`` with rotations
held is the same as the older route below. For a pair potential ``U(r)`` the Hessian with respect to the relative displacement of the
centers is ``U'' nn + (U'/r)(I - nn)``: a contact law with ``kn = U''`` and ``ks = U'/r``
(negative under compression; ``LinearContactLaw(..., allow_negative=True)``) with rotations
held reproduces the second derivative of the total energy with respect to an affine
deformation ``x -> (I + E) x`` and the positions exactly, because that deformation is linear
in ``E``. ``C`` is then the energy's second derivative / V (what jax-md's
``elasticity.athermal_moduli`` returns on symmetric strains), **not** the Cauchy-stress
tangent, which adds terms linear in the prestress.

Sweeps
------
:func:`sweep` is not :func:`jaxgran.sweep.sweep_moduli`: the exact answer needs a sparse
factorization of the fluctuation stiffness at every point (no ``vmap`` over a SuperLU
factor), so it assembles the cell system of each unit spring once and superposes them
(the system is linear in kn, ks, G), one factorization a point; the moduli of every point
are :func:`jaxgran.moduli.moduli`'s (the tensor algebra both sweeps share).

Layout: the cell problem in :mod:`jaxgran.homogenization.cell`, the exact solve in
:mod:`jaxgran.homogenization.exact`, the continuum estimates in
:mod:`jaxgran.homogenization.estimates`; their public names are re-exported here.
"""

from __future__ import annotations

import jax
import numpy as np

from .conventions import float64
from .homogenization.cell import _assemble, _reduce, _System, relax  # noqa: F401
from .homogenization.estimates import (
    cell_as_packing,
    cell_constitutive_matrix,
    compare_with_continuum,
    polynomial_estimate,
    uniform_strain_tensor,
)
from .homogenization.exact import (
    EffectiveStiffness,
    Rotations,
    _to_C,
    check_options,
    effective_stiffness,
    relax_mean_rotation,
)
from .law import ContactLaw, LinearContactLaw
from .moduli import Moduli, isotropic_tensor, mandel, moduli, symmetrize

__all__ = [
    "EffectiveStiffness",
    "Moduli",
    "cell_as_packing",
    "cell_constitutive_matrix",
    "compare_with_continuum",
    "effective_stiffness",
    "homogenize_report",
    "isotropic_tensor",
    "mandel",
    "moduli",
    "polynomial_estimate",
    "relax_mean_rotation",
    "sweep",
    "symmetrize",
    "uniform_strain_tensor",
]

# --------------------------------------------------------------------------- sweep


def _unit_systems(packing, free: bool) -> dict:
    """The assembled cell system of each unit spring (kn, ks, G) for linear sweeps."""
    units = {
        "kn": LinearContactLaw(1.0, 0.0, 0.0),
        "ks": LinearContactLaw(0.0, 1.0, 0.0),
        "G": LinearContactLaw(0.0, 0.0, 1.0),
    }
    if not free:
        units.pop("G")
    return {k: _assemble(packing, v, free) for k, v in units.items()}


def _superpose(units: dict, coef: dict) -> _System:
    parts = [(coef[k], u) for k, u in units.items()]
    return _System(
        K=sum(c * u.K for c, u in parts),
        Xi=sum(c * u.Xi for c, u in parts),
        born=sum(c * u.born for c, u in parts),
        k=parts[0][1].k,
    )


@float64(transformable=False)
def sweep(
    packing,
    ks_over_kn=(0.0, 0.1, 0.5, 1.0),
    G=(0.0,),
    *,
    kn: float = 1.0,
    rotations: Rotations = "free",
    mean_rotation: bool = False,
) -> dict:
    """Exact and uniform-strain moduli as functions of ``ks/kn`` and the rotation spring G.

    The system is linear in the spring constants, so each unit spring is assembled once and
    every point costs one factorization (the solve of :func:`effective_stiffness`). Returns
    arrays of shape (len(ks_over_kn), len(G)): ``bulk``, ``shear``, ``poisson`` (exact),
    ``bulk_affine``, ``shear_affine``, ``poisson_affine`` (eqn 62's A; mean rotation relaxed
    as in :func:`compare_with_continuum`), plus the inputs ``ks_over_kn`` and ``G``. Why
    this is not :mod:`jaxgran.sweep`: see the module docstring."""
    free = check_options(rotations, mean_rotation)
    d = packing.dim
    ks_ = np.atleast_1d(np.asarray(ks_over_kn, dtype=float))
    G_ = np.atleast_1d(np.asarray(G, dtype=float))
    units = _unit_systems(packing, free)
    V = float(packing.volume)
    names = ("bulk", "shear", "poisson")
    out = {k: np.zeros((len(ks_), len(G_))) for k in names}
    out.update({f"{k}_affine": np.zeros((len(ks_), len(G_))) for k in names})
    for i, s in enumerate(ks_):  # loops over sweep points, not contacts
        for j, g in enumerate(G_):
            sys_ = _superpose(units, {"kn": kn, "ks": kn * s, "G": g})
            Z, Xr = relax(sys_, packing, free, mean_rotation)[:2]
            aff = _to_C(sys_.born, d, V)
            C = aff - _to_C(Xr.T @ Z, d, V)
            if free and not mean_rotation:
                aff = relax_mean_rotation(aff)
            for tag, T in (("", C), ("_affine", aff)):
                m = moduli(T)
                for k in names:
                    out[k + tag][i, j] = getattr(m, k)
    out["ks_over_kn"] = ks_
    out["G"] = G_
    return out


# --------------------------------------------------------------------------- report


def _value_summary(v):
    v = np.asarray(v, dtype=float)
    if v.ndim == 0:
        return float(v)
    return {"mean": float(v.mean()), "min": float(v.min()), "max": float(v.max())}


def _law_summary(law: ContactLaw, d: int = 3) -> dict:
    """The law's parameters: for the linear law the spring constants that act in ``d``
    dimensions (2D kn, ks, G (= Gt, the rotation spring about z); 3D kn, ks, kt, Gn, Gs,
    Gt); for any other law every parameter leaf by name (a per-contact one as mean, min,
    max)."""
    if isinstance(law, LinearContactLaw):
        names = (
            (("kn", "kn"), ("ks", "ks"), ("G", "Gt"))
            if d == 2
            else tuple((k, k) for k in ("kn", "ks", "kt", "Gn", "Gs", "Gt"))
        )
        return {k: _value_summary(getattr(law, attr)) for k, attr in names}
    leaves = jax.tree_util.tree_flatten_with_path(law)[0]
    return {jax.tree_util.keystr(p).lstrip("."): _value_summary(v) for p, v in leaves}


_PACKING_KEYS = (
    "dimension",
    "particles",
    "contacts",
    "mean_coordination",
    "volume",
    "packing_fraction",
    "cell",
)


@float64(transformable=False)
def homogenize_report(
    packing,
    law: ContactLaw,
    *,
    rotations: Rotations = "free",
    mean_rotation: bool = False,
    polynomial: bool = False,
    progress=None,
) -> dict:
    """Everything ``jaxgran homogenize PACKING`` prints, as a JSON-ready dict.

    Keys: ``packing`` (summary), ``law``, ``rotations``, ``mean_rotation``, ``C``,
    ``C_affine``, ``C_relaxed`` ((d, d, d, d) nested lists, ``sigma_ij = C_ijkl E_kl``),
    ``mandel`` and ``mandel_affine`` (symmetric parts), ``moduli`` (exact, uniform_strain,
    and, with ``polynomial=True``, polynomial; ratios and distances:
    :func:`compare_with_continuum`), ``stats``. ``progress``: as for
    :func:`effective_stiffness`."""
    ex = effective_stiffness(
        packing, law, rotations=rotations, mean_rotation=mean_rotation, progress=progress
    )
    cmp_ = compare_with_continuum(
        packing,
        law,
        rotations=rotations,
        mean_rotation=mean_rotation,
        polynomial=polynomial,
        exact=ex,
    )
    summ = packing.summary()
    return {
        "packing": {k: summ[k] for k in _PACKING_KEYS} | {"rattlers": len(summ["rattlers"])},
        "law": _law_summary(law, packing.dim),
        "rotations": rotations,
        "mean_rotation": bool(mean_rotation),
        "C": np.asarray(ex.C).tolist(),
        "C_affine": np.asarray(ex.affine).tolist(),
        "C_relaxed": np.asarray(ex.relaxed).tolist(),
        "mandel": mandel(ex.C).tolist(),
        "mandel_affine": mandel(ex.affine).tolist(),
        "moduli": cmp_,
        "stats": dict(ex.stats),
    }
