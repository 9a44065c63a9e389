"""The exact homogenized stiffness of a periodic cell: :func:`effective_stiffness` and
:class:`EffectiveStiffness` (the problem, conventions and options: :mod:`jaxgran.homogenize`).

Any :class:`~jaxgran.law.ContactLaw` (a :class:`~jaxgran.law.Prestressed` one included): the
contact blocks, the fluctuation stiffness and the solve are :mod:`.cell`'s, on the operator
layer."""

from __future__ import annotations

import dataclasses
import time
from typing import Any, Literal

import jax
import jax.numpy as jnp
import numpy as np

from ..conventions import float64, levi_civita_rotation, rotation_dim
from ..errors import OptionError
from ..law import ContactLaw
from ..moduli import Moduli, block_tensor, mandel, moduli, symmetrize, tensor_block
from ..progress import reporter
from .cell import (
    _constraint_columns,
    _reduce,
    assemble_cell,
    born_part,
    cell_tangent,
    check_law,
    relax,
    traced_blocks,
)

Rotations = Literal["free", "held"]

__all__ = ["EffectiveStiffness", "effective_stiffness", "relax_mean_rotation"]


@dataclasses.dataclass(frozen=True)
class EffectiveStiffness:
    """The homogenized stiffness of a periodic packing (see :mod:`jaxgran.homogenize`).

    C: (d, d, d, d) exact effective tensor, ``sigma_ij = C_ijkl E_kl``.
    affine: (d, d, d, d) the affine (Born, uniform-strain) part ``(1/V) d2W/dE2`` (= A, eqn 62).
    relaxed: (d, d, d, d) the non-affine relaxation ``(1/V) Xi^T K^-1 Xi``;
        ``C = affine - relaxed``.
    fluctuation: (d, d, N, d + r) the fluctuation dofs ``q`` [v, phi] per particle that the
        unit displacement gradient ``E = e_k e_l^T`` produces (index ``[k, l]``); zero for
        dropped and pinned dofs, and for ``omega`` when rotations are held.
    volume: V. rotations, mean_rotation: the options. stats: sizes and timings.
    """

    C: Any
    affine: Any
    relaxed: Any
    fluctuation: Any
    volume: float
    rotations: str
    mean_rotation: bool
    stats: dict

    @property
    def dim(self) -> int:
        return int(np.shape(self.C)[0])

    def symmetric(self) -> np.ndarray:
        """C restricted to symmetric strains (minor-symmetrized), (d, d, d, d)."""
        return np.asarray(symmetrize(self.C))

    def mandel(self) -> np.ndarray:
        """The Mandel matrix of the symmetric part (3x3 in 2D, 6x6 in 3D)."""
        return np.asarray(mandel(self.C))

    def moduli(self) -> Moduli:
        """Bulk, shear, Poisson, ... of C (see :func:`jaxgran.moduli.moduli`)."""
        return moduli(self.C)

    def stress(self, E) -> np.ndarray:
        """``sigma_ij = C_ijkl E_kl`` (d, d) for a displacement gradient E (d, d)."""
        return np.einsum("ijkl,kl->ij", np.asarray(self.C), np.asarray(E, dtype=float))

    def energy_density(self, E) -> float:
        """``W/V = 1/2 E_ji C_ijkl E_kl`` of the relaxed packing."""
        E = np.asarray(E, dtype=float)
        return 0.5 * float(np.einsum("ji,ijkl,kl->", E, np.asarray(self.C), E))

    def displacement_rotation_matrix(self) -> np.ndarray:
        """For ``mean_rotation=True``: the (d^2 + r, d^2 + r) Hessian / V of the relaxed energy
        with respect to ``(E_ij row-major, w)``, from ``eps_ij = E_ij + e_ijm w_m``.
        Rows/columns in the energy order ``d2(W/V)/dx dx``."""
        d = self.dim
        H = tensor_block(np.asarray(self.C))  # d2(W/V)/deps deps
        P = np.concatenate([np.eye(d * d), _skew_basis(d)], axis=1)  # eps = P [E, w]
        return P.T @ H @ P


# --------------------------------------------------------------------------- helpers


def _skew_basis(d: int) -> np.ndarray:
    """(d^2, r): eps_ij = E_ij + e_ijm w_m, so d eps / d w (row-major ij)."""
    return levi_civita_rotation(d).reshape(d * d, rotation_dim(d))


def relax_mean_rotation(C) -> np.ndarray:
    """From a tensor on the micro-strain ``eps = E + e.w`` (e.g. ``mean_rotation=True`` or
    eqn 62's A) to the tensor on E with the mean rotation ``w`` relaxed (minimized out):
    ``H - H P (P^T H P)^+ P^T H`` in the energy form, P the skew directions."""
    C = np.asarray(C, dtype=np.float64)
    d = C.shape[0]
    H = tensor_block(C)
    P = _skew_basis(d)
    S = P.T @ H @ P
    Hr = H - H @ P @ np.linalg.pinv(S) @ P.T @ H
    return block_tensor(Hr, d)


def _to_C(H_E, d: int, V) -> Any:
    """(d^2, d^2) energy Hessian in E -> C_ijkl = (1/V) d2W/dE_ji dE_kl."""
    return block_tensor(H_E, d) / V


def check_options(rotations: str, mean_rotation: bool) -> bool:
    """Validate the rotation options; True for free rotations."""
    if rotations not in ("free", "held"):
        raise OptionError(f"rotations must be 'free' or 'held', got {rotations!r}")
    if mean_rotation and rotations == "held":
        raise OptionError(
            "mean_rotation=True needs rotations='free' (with held rotations the mean rotation is 0)"
        )
    return rotations == "free"


def _fluctuation(Z, keep, n: int, k: int, d: int, xp=np):
    """(d, d, N, d + r) fluctuation dofs from the solved (kept dofs, d^2) Z = -q."""
    r = rotation_dim(d)
    if xp is np:
        full = np.zeros((n * k, d * d))
        full[keep] = -Z
    else:
        full = jnp.zeros((n * k, d * d), Z.dtype).at[np.nonzero(keep)[0]].set(-Z)
    fl = full.reshape(n, k, d, d).transpose(2, 3, 0, 1)
    if xp is np:
        out = np.zeros((d, d, n, d + r))
        out[..., :k] = fl
        return out
    return jnp.zeros((d, d, n, d + r), Z.dtype).at[..., :k].set(fl)


# --------------------------------------------------------------------------- the solve


@float64
def effective_stiffness(
    packing,
    law: ContactLaw,
    *,
    rotations: Rotations = "free",
    mean_rotation: bool = False,
    method: Literal["sparse", "dense"] = "sparse",
    progress=None,
) -> EffectiveStiffness:
    """The exact homogenized stiffness of a periodic packing (see :mod:`jaxgran.homogenize`).

    Args:
        packing: a :class:`~jaxgran.periodic.PeriodicPacking` (N particles, M contacts).
        law: any :class:`~jaxgran.law.ContactLaw` (parameters scalar or per contact), e.g.
            :class:`~jaxgran.law.LinearContactLaw` or a :class:`~jaxgran.law.Prestressed`
            law (its carried forces add the geometric stiffness, with ``dl = E l + v_b - v_a``).
        rotations: ``"free"`` (micropolar fluctuations, default) or ``"held"`` (omega = 0).
        mean_rotation: with free rotations, make the mean rotation macroscopic and return C
            on the micro-strain ``eps = E + e.w`` (non-symmetric); see the module docstring.
        method: ``"sparse"`` (the discrete method's direct solver on the assembled sparse K;
            any size) or ``"dense"`` (pure JAX dense solve: small packings only,
            differentiable with respect to the law and the positions, e.g. ``jax.grad`` of
            a modulus).
        progress: None (silent), True (a phase line on stderr) or a callable receiving
            :class:`jaxgran.progress.ProgressEvent` (phases: assembly, reduce, order,
            factor and solve); see :mod:`jaxgran.progress`.

    Returns:
        :class:`EffectiveStiffness` with ``C``, ``affine``, ``relaxed`` (d, d, d, d) and
        ``stats``: ``ndof`` (unknowns solved for), ``dropped`` (zero-stiffness dofs),
        ``pinned`` (particles whose translation was fixed, one per cluster), ``clusters``,
        ``nnz`` (of K), ``nnz_lu`` (SuperLU's factor storage), ``assembly_s`` (blocks and
        scatter), ``reduce_s``, ``order_s`` (fill-reducing order of the particle blocks),
        ``factor_s``, ``solve_s`` and ``residual`` (normwise backward error of the solve).
    """
    free = check_options(rotations, mean_rotation)
    if method == "dense":
        return _effective_dense(packing, law, free, mean_rotation)
    if method != "sparse":
        raise OptionError(f"method must be 'sparse' or 'dense', got {method!r}")
    d = packing.dim
    V = float(packing.volume)
    rep = reporter(progress, "homogenize")
    rep.phase(f"assembly ({packing.num_particles} particles)")
    t0 = time.perf_counter()
    sys_ = assemble_cell(packing, law, free)
    t1 = time.perf_counter()
    rep.phase("reduce")
    Z, Xr, keep, pinned, B, ncomp, dropped, info = relax(sys_, packing, free, mean_rotation, rep)
    relaxed_E = Xr.T @ Z
    relaxed_E = 0.5 * (relaxed_E + relaxed_E.T)
    n = packing.num_particles
    affine = _to_C(sys_.born, d, V)
    relaxed = _to_C(relaxed_E, d, V)
    rep.close()
    stats = {
        "particles": n,
        "contacts": packing.num_contacts,
        "ndof": int(keep.sum()),
        "dropped": dropped,
        "pinned": pinned.tolist(),
        "clusters": ncomp,
        "constraints": 0 if B is None else int(B.shape[1]),
        "nnz": info.pop("nnz"),
        "assembly_s": t1 - t0,
        "reduce_s": info.pop("reduce_s"),
        **info,
        "method": "sparse",
    }
    return EffectiveStiffness(
        C=affine - relaxed,
        affine=affine,
        relaxed=relaxed,
        fluctuation=_fluctuation(Z, keep, n, sys_.k, d),
        volume=V,
        rotations=rotations,
        mean_rotation=bool(mean_rotation),
        stats=stats,
    )


def _structural_keep(packing, law, free: bool, mean_rotation: bool):
    """Dof mask for the dense path: from the values when they are concrete, else from the
    contact structure (rattlers dropped)."""
    concrete = not any(
        isinstance(v, jax.core.Tracer) for v in jax.tree_util.tree_leaves((packing, law))
    )
    if concrete:
        sys_ = assemble_cell(packing, law, free)
        keep, pinned, B, _, dropped = _reduce(sys_, packing, free, mean_rotation)
        return keep, pinned, B, dropped
    d = packing.dim
    k = d + rotation_dim(d) if free else d
    n = packing.num_particles
    cnt = np.bincount(np.asarray(packing.contacts).ravel(), minlength=n)
    act = np.repeat((cnt > 0)[:, None], k, axis=1)
    first = int(np.argmax(cnt > 0))
    keep = act.copy()
    keep[first, :d] = False
    B = _constraint_columns(act, keep.ravel(), d, False) if free and mean_rotation else None
    return keep.ravel(), np.array([first]), B, int((~act).sum())


def _dense_solve(Kr, Xr, B, d: int):
    if B is not None:
        nb = B.shape[1]
        Bj = jnp.asarray(B)
        A = jnp.block([[Kr, Bj], [Bj.T, jnp.zeros((nb, nb))]])
        return jnp.linalg.solve(A, jnp.concatenate([Xr, jnp.zeros((nb, d * d))]))[: Kr.shape[0]]
    if Kr.shape[0]:
        return jnp.linalg.solve(Kr, Xr)
    return jnp.zeros((0, d * d))


def _effective_dense(packing, law, free: bool, mean_rotation: bool) -> EffectiveStiffness:
    d = packing.dim
    check_law(law, packing.num_contacts)
    keep, pinned, B, dropped = _structural_keep(packing, law, free, mean_rotation)
    geom = cell_tangent(packing, law)
    H = traced_blocks(*geom, free)
    k = d + rotation_dim(d) if free else d
    n = packing.num_particles
    con = np.asarray(packing.contacts)
    ar = np.arange(k)
    idx = np.concatenate([con[:, :1] * k + ar, con[:, 1:] * k + ar], axis=1)
    kk = 2 * k
    ndof = n * k
    Kd = jnp.zeros((ndof, ndof), H.dtype).at[idx[:, :, None], idx[:, None, :]].add(H[:, :kk, :kk])
    Xi = jnp.zeros((ndof, d * d), H.dtype).at[idx].add(H[:, :kk, kk:])
    sel = np.nonzero(keep)[0]
    Xr = Xi[sel]
    Z = _dense_solve(Kd[sel][:, sel], Xr, B, d)
    relaxed_E = Xr.T @ Z
    relaxed_E = 0.5 * (relaxed_E + relaxed_E.T)
    V = packing.volume
    affine, relaxed = _to_C(born_part(geom), d, V), _to_C(relaxed_E, d, V)
    stats = {
        "particles": n,
        "contacts": packing.num_contacts,
        "ndof": len(sel),
        "dropped": dropped,
        "pinned": np.asarray(pinned).tolist(),
        "constraints": 0 if B is None else int(B.shape[1]),
        "method": "dense",
    }
    return EffectiveStiffness(
        C=affine - relaxed,
        affine=affine,
        relaxed=relaxed,
        fluctuation=_fluctuation(Z, keep, n, k, d, xp=jnp),
        volume=V,
        rotations="free" if free else "held",
        mean_rotation=bool(mean_rotation),
        stats=stats,
    )
