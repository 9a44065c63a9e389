"""Stiffness-tensor algebra and moduli, written once: symmetrization, Mandel and Voigt forms,
isotropic projection, bulk/shear/Poisson/Young moduli, and the relaxed moduli of [C].

Every function is written once for numpy and JAX (:func:`jaxgran.conventions.array_module`:
numpy in, numpy out; a JAX array or tracer in, JAX out -- pure, so ``jit``/``vmap``/``grad``
compose): :mod:`jaxgran.homogenize` calls them on numpy tensors, :mod:`jaxgran.sweep` inside
its vmapped sweeps. The public ones run in float64 (:func:`jaxgran.conventions.float64`), as
the numpy functions of :mod:`jaxgran.homogenize` they replace did, also for a float64 JAX
array given outside JAX's 64-bit mode.

Index convention: ``C`` (d, d, d, d) maps the displacement gradient to jaxgran's stress,
``sigma_ij = C_ijkl E_kl`` (:mod:`jaxgran.homogenize`). The uniform-strain block ``A``
(d^2, d^2) of [C] maps the micro-strain ``eps_kl`` to the conjugate stress
``conj(eps_ij) = sigma_ji``, so ``C_ijkl = A_(ji)(kl)`` (:func:`block_tensor`). On
symmetric strains only the minor-symmetrized tensor matters (:func:`symmetrize`).

Moduli (:func:`isotropic_moduli`), on the symmetric part ``S``, the isotropic tensor
closest to it in the Frobenius (= Mandel) norm (the Voigt average)::

    K = S_iijj / d^2,      G = (d S_ijij - S_iijj) / (d (d - 1) (d + 2))

poisson: 2D ``(K - G)/(K + G)``, 3D ``(3K - 2G)/(2(3K + G))``; young: 2D ``4KG/(K + G)``,
3D ``9KG/(3K + G)``; longitudinal ``K + 2 (d - 1) G / d``; zener ``2 <S_xyxy> / (<S_xxxx>
- <S_xxyy>)`` averaged over the axes (1 for isotropy); anisotropy ``|S - S_iso| / |S|``.
2D also: ``shear_xy = S_xyxy`` and ``shear_pure = (S_xxxx + S_yyyy - S_xxyy - S_yyxx)/4``
(``G`` is their mean). In Voigt terms (engineering shears, :func:`voigt`) these are the
familiar ``K = (D11 + D22 + 2 D12)/4`` (2D), ``K = sum_{i,j<3} D_ij / 9`` and
``G = (D11 + D22 + D33 - D12 - D13 - D23 + 3 (D44 + D55 + D66)) / 15`` (3D).

Relaxed moduli (:func:`moduli_from_C`): those of ``A - X Y^-1 X^T``, the A block of [C]
with the higher-order stresses (T, M) zero (Y the higher-order block, X the coupling).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from .conventions import array_module, float64

__all__ = [
    "MODULI_NAMES_2D",
    "MODULI_NAMES_3D",
    "Moduli",
    "block_tensor",
    "isotropic_moduli",
    "isotropic_tensor",
    "mandel",
    "moduli",
    "moduli_from_C",
    "symmetrize",
    "tensor_block",
    "voigt",
    "voigt_pairs",
]

MODULI_NAMES_2D = ("bulk", "shear", "shear_xy", "shear_pure", "young", "poisson")
"""The moduli of :func:`moduli_from_C` in 2D (each also ``relaxed_``)."""
MODULI_NAMES_3D = ("bulk", "shear")
"""The moduli of :func:`moduli_from_C` in 3D (each also ``relaxed_``)."""


# --------------------------------------------------------------------------- tensor forms


@float64
def symmetrize(C):
    """``Csym_ijkl = (C_ijkl + C_jikl + C_ijlk + C_jilk) / 4`` (d, d, d, d): the tensor that acts
    on symmetric strains (``w = 1/2 eps_ij Csym_ijkl eps_kl`` for symmetric eps)."""
    xp = array_module(C)
    C = xp.asarray(C, dtype=float) if xp is np else C
    return 0.25 * (C + C.transpose(1, 0, 2, 3) + C.transpose(0, 1, 3, 2) + C.transpose(1, 0, 3, 2))


def voigt_pairs(d: int) -> tuple[tuple[int, int], ...]:
    """The index pairs of the Voigt/Mandel basis: 2D ``xx, yy, xy``; 3D ``xx, yy, zz, yz, xz,
    xy``."""
    if d == 2:
        return ((0, 0), (1, 1), (0, 1))
    return ((0, 0), (1, 1), (2, 2), (1, 2), (0, 2), (0, 1))


def _pair_matrix(S):
    """``S`` read at the Voigt pairs: (nv, nv) with entry ``S[i, j, k, l]``."""
    pairs = np.asarray(voigt_pairs(S.shape[0]))
    return S[pairs[:, 0][:, None], pairs[:, 1][:, None], pairs[:, 0][None, :], pairs[:, 1][None]]


@float64
def mandel(C):
    """Mandel matrix of the symmetric part: basis ``xx, yy, sqrt2 xy`` (2D) or ``xx, yy, zz,
    sqrt2 yz, sqrt2 xz, sqrt2 xy`` (3D); an orthonormal basis of symmetric tensors, so its
    eigenvalues are those of C on symmetric strains."""
    S = symmetrize(C)
    w = np.array([1.0 if i == j else np.sqrt(2.0) for i, j in voigt_pairs(S.shape[0])])
    return w[:, None] * _pair_matrix(S) * w[None, :]


@float64
def voigt(C):
    """Voigt matrix ``D`` (engineering shears, ``w = 1/2 e.D.e``) of the symmetric part, made
    symmetric (``(D + D^T)/2``): for an isotropic medium ``D = [[l + 2m, l, 0], [l, l + 2m,
    0], [0, 0, m]]`` (2D)."""
    V = _pair_matrix(symmetrize(C))
    return 0.5 * (V + V.T)


@float64
def isotropic_tensor(bulk, shear, d: int):
    """``lambda d_ij d_kl + mu (d_ik d_jl + d_il d_jk)`` with ``lambda = K - 2 mu / d``."""
    xp = array_module(bulk, shear)
    I = np.eye(d)
    lam = bulk - 2.0 * shear / d
    return lam * xp.asarray(np.einsum("ij,kl->ijkl", I, I)) + shear * xp.asarray(
        np.einsum("ik,jl->ijkl", I, I) + np.einsum("il,jk->ijkl", I, I)
    )


def block_tensor(A, d: int):
    """The (d, d, d, d) tensor ``C_ijkl = A_(ji)(kl)`` of a (d^2, d^2) matrix on the
    micro-strain or displacement gradient in the energy order (``d2(W/V)/dE_ij dE_kl``,
    row-major; for [C]'s A block the rows are ``conj(eps_ij) = sigma_ji``)."""
    return A.reshape(d, d, d, d).swapaxes(0, 1)


def tensor_block(C):
    """Inverse of :func:`block_tensor`: the (d^2, d^2) energy-order matrix of ``C``."""
    d = C.shape[0]
    return C.swapaxes(0, 1).reshape(d * d, d * d)


# --------------------------------------------------------------------------- moduli


def _ratio(xp, num, den, default):
    """``num / den`` where ``den != 0``, else ``default`` (no warning, no NaN gradient)."""
    ok = den != 0
    return xp.where(ok, num / xp.where(ok, den, 1.0), default)


@float64
def isotropic_moduli(C) -> dict:
    """Moduli of a (d, d, d, d) stiffness on its symmetric part (module docstring):
    ``{bulk, shear, poisson, young, longitudinal, zener, anisotropy}`` and in 2D also
    ``shear_xy, shear_pure``; 0-d arrays of the input's kind."""
    xp = array_module(C)
    S = symmetrize(C)
    d = S.shape[0]
    iijj = xp.einsum("iijj->", S)
    ijij = xp.einsum("ijij->", S)
    K = iijj / d**2
    G = (d * ijij - iijj) / (d * (d - 1) * (d + 2))
    if d == 2:
        nu = (K - G) / (K + G)
        young = 4 * K * G / (K + G)
    else:
        nu = (3 * K - 2 * G) / (2 * (3 * K + G))
        young = 9 * K * G / (3 * K + G)
    ax = np.arange(d)
    off_i, off_j = np.nonzero(~np.eye(d, dtype=bool))
    diag = xp.mean(S[ax, ax, ax, ax])
    off = xp.mean(S[off_i, off_i, off_j, off_j])
    shr = xp.mean(S[off_i, off_j, off_i, off_j])
    iso = isotropic_tensor(K, G, d)
    nrm = xp.sqrt(xp.sum(S * S))
    out = {
        "bulk": K,
        "shear": G,
        "poisson": nu,
        "young": young,
        "longitudinal": K + 2.0 * (d - 1) * G / d,
        "zener": _ratio(xp, 2 * shr, diag - off, xp.inf),
        "anisotropy": _ratio(xp, xp.sqrt(xp.sum((S - iso) ** 2)), nrm, 0.0),
    }
    if d == 2:
        out["shear_xy"] = S[0, 1, 0, 1]
        out["shear_pure"] = (S[0, 0, 0, 0] + S[1, 1, 1, 1] - S[0, 0, 1, 1] - S[1, 1, 0, 0]) / 4
    return out


def moduli_from_C(C: jax.Array, d: int) -> dict[str, jax.Array]:
    """Moduli from [C] (n, n) (pure JAX, vmappable): :data:`MODULI_NAMES_2D` / ``_3D`` of the
    uniform-strain block A and the same names prefixed ``relaxed_`` for ``A - X Y^-1 X^T``
    (the higher-order stresses T and M zero; Y the higher-order block), plus ``voigt``
    (nv, nv) and ``relaxed_voigt`` (:func:`voigt`). NaN where Y is singular."""
    C = jnp.asarray(C)
    dd = d * d
    A = C[:dd, :dd]
    X = C[:dd, dd:]
    Y = C[dd:, dd:]
    A_rel = A - X @ jnp.linalg.solve(Y, X.T)
    names = MODULI_NAMES_2D if d == 2 else MODULI_NAMES_3D
    out = {}
    for prefix, blk in (("", A), ("relaxed_", A_rel)):
        T = block_tensor(blk, d)
        out[prefix + "voigt"] = voigt(T)
        m = isotropic_moduli(T)
        out.update({prefix + k: m[k] for k in names})
    return out


# --------------------------------------------------------------------------- typed view


@dataclasses.dataclass(frozen=True)
class Moduli:
    """Isotropic (Voigt-average) moduli of a stiffness tensor and anisotropy measures, as
    floats: the numbers of :func:`isotropic_moduli` (see the module docstring)."""

    dim: int
    bulk: float
    shear: float
    poisson: float
    young: float
    longitudinal: float
    zener: float
    anisotropy: float

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


_FIELDS = tuple(f.name for f in dataclasses.fields(Moduli) if f.name != "dim")


def moduli(C) -> Moduli:
    """Bulk, shear, Poisson, Young, longitudinal moduli and anisotropy of a (d, d, d, d)
    stiffness (:class:`~jaxgran.homogenize.EffectiveStiffness` ``C``/``affine``, eqn 62's A,
    or :func:`block_tensor` of [C]'s A block), on its symmetric part.

    In 2D, ``K = (C_xxxx + C_yyyy + C_xxyy + C_yyxx) / 4`` and
    ``G = (C_xxxx + C_yyyy - 2 C_xxyy + 4 C_xyxy) / 8`` (jax-md's angle averages)."""
    C = np.asarray(C, dtype=np.float64)
    m = isotropic_moduli(C)
    return Moduli(dim=C.shape[0], **{k: float(m[k]) for k in _FIELDS})
