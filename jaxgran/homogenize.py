"""Exact homogenized stiffness of a periodic packing, its moduli, and the continuum estimates.

Shapes: N particles, M contacts, d dimensions, r rotation components (1 in 2D, 3 in 3D).

The problem
-----------
A macroscopic displacement gradient ``E`` (d, d), ``E_ij = du_i/dX_j``, is applied to a
:class:`~jaxgran.periodic.PeriodicPacking`: particle ``a`` moves by ``u^a = E X^a + v^a``
and rotates by ``omega^a = phi^a``, with periodic fluctuations ``q = (v, phi)``. Through
the image of b (eqns 1-2 of Chang & Liao 1990, the branch vector ``l`` through the image)::

    delta = (v^b - v^a) + E l + phi^b x r^bc - phi^a x r^ac,    theta = phi^b - phi^a

and ``W(E, q) = 1/2 sum_c (delta.K.delta + theta.G.theta)`` (:func:`jaxgran.energy.contact_energy`).
Minimizing over ``q`` gives the exact (relaxed) energy ``1/2 E:(V C):E`` with ::

    V C = d2W/dE2 - Xi^T K^-1 Xi,     K = d2W/dq2,   Xi = d2W/dq dE

``d2W/dE2 / V`` is the affine (Born, uniform-strain) part, equal to the tensor ``A`` of
eqn 62; ``Xi^T K^-1 Xi / V`` is the non-affine relaxation (positive semi-definite when K
is). All second derivatives come from autodiff of the contact energy: a vmapped per-contact
Hessian block of ``[q_a, q_b, E]``, scattered into a sparse K and a dense Xi (ndof, d^2);
K is factorized once (SuperLU) and solved for the d^2 right-hand sides.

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
For a pair potential ``U(r)`` the Hessian with respect to the relative displacement of the
centers is ``U'' nn + (U'/r)(I - nn)``: a contact law with ``kn = U''`` and ``ks = U'/r``
(negative under compression; ``LinearContactLaw(..., allow_negative=True)``) with rotations
held reproduces the second derivative of the total energy with respect to an affine
deformation ``x -> (I + E) x`` and the positions exactly, because that deformation is linear
in ``E``. ``C`` is then the energy's second derivative / V (what jax-md's
``elasticity.athermal_moduli`` returns on symmetric strains), **not** the Cauchy-stress
tangent, which adds terms linear in the prestress.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from typing import Any, Literal

import jax
import jax.numpy as jnp
import numpy as np
import scipy.sparse as sp
import scipy.sparse.csgraph as csgraph
import scipy.sparse.linalg as spla

from .conventions import float64, levi_civita_rotation, rotation_dim
from .energy import contact_energy
from .errors import OptionError, SingularSystemError, fmt_ids
from .kinematics import pair_deformation
from .law import LinearContactLaw, stiffness_tensors
from .moduli import (
    Moduli,
    block_tensor,
    isotropic_tensor,
    mandel,
    moduli,
    symmetrize,
    tensor_block,
)
from .periodic import PeriodicPacking
from .progress import reporter

Rotations = Literal["free", "held"]

__all__ = [
    "EffectiveStiffness",
    "Moduli",
    "compare_with_continuum",
    "effective_stiffness",
    "homogenize_report",
    "isotropic_tensor",
    "mandel",
    "moduli",
    "cell_as_packing",
    "cell_constitutive_matrix",
    "polynomial_estimate",
    "relax_mean_rotation",
    "sweep",
    "symmetrize",
    "uniform_strain_tensor",
]


# --------------------------------------------------------------------------- results


@dataclasses.dataclass(frozen=True)
class EffectiveStiffness:
    """The homogenized stiffness of a periodic packing (see the module docstring).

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
        """Bulk, shear, Poisson, ... of C (see :func:`moduli`)."""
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


# --------------------------------------------------------------------------- geometry


def _geometry(packing: PeriodicPacking, law: LinearContactLaw):
    """l, r_ac, r_bc (M, d), K (M, d, d), G (M, r, r) as float64 jax arrays."""
    law.check_size(packing.num_contacts)
    l = jnp.asarray(packing.branch_vector, dtype=jnp.float64)
    n = l / jnp.linalg.norm(l, axis=1, keepdims=True)
    K, G = stiffness_tensors(law, n)
    return l, jnp.asarray(packing.r_ac), jnp.asarray(packing.r_bc), K, G


_LAW_FIELDS = ("kn", "ks", "kt", "Gn", "Gs", "Gt")
_CHUNK = 1 << 16


def _np_geometry(packing: PeriodicPacking) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """l, r_ac, r_bc (M, d) in numpy (no per-shape JAX dispatch)."""
    pos = np.asarray(packing.positions, dtype=np.float64)
    con = np.asarray(packing.contacts)
    shift = np.asarray(packing.image, dtype=np.float64) @ np.asarray(packing.cell, dtype=np.float64)
    cp = np.asarray(packing.contact_points, dtype=np.float64)
    xb = pos[con[:, 1]] + shift
    return xb - pos[con[:, 0]], cp - pos[con[:, 0]], cp - xb


def _law_columns(law: LinearContactLaw, m: int) -> np.ndarray:
    """(M, 6) the constants kn, ks, kt, Gn, Gs, Gt of every contact."""
    law.check_size(m)
    return np.stack(
        [np.broadcast_to(np.asarray(getattr(law, f), dtype=np.float64), (m,)) for f in _LAW_FIELDS],
        axis=1,
    )


def _law_from_columns(c) -> LinearContactLaw:
    return LinearContactLaw(
        c[:, 0], c[:, 1], kt=c[:, 2], Gn=c[:, 3], Gs=c[:, 4], Gt=c[:, 5], allow_negative=True
    )


def _bucket(m: int) -> int:
    """Padded size: a power of two, at least 256, at most the chunk size."""
    return min(_CHUNK, max(256, 1 << int(np.ceil(np.log2(max(m, 1))))))


def _padded_chunks(packing: PeriodicPacking, law: LinearContactLaw):
    """Yield (start, stop, l, r_ac, r_bc, consts) numpy chunks padded to a bucket size; the
    padding repeats the last contact with zero constants (it adds nothing)."""
    m = packing.num_contacts
    arrs = [*_np_geometry(packing), _law_columns(law, m)]
    chunk = _bucket(m)
    for s in range(0, m, chunk):
        e = min(s + chunk, m)
        part = [x[s:e] for x in arrs]
        if e - s < chunk:
            pad = chunk - (e - s)
            part = [np.concatenate([x, np.repeat(x[-1:], pad, 0)]) for x in part]
            part[3][e - s :] = 0.0
        yield s, e, *part


@functools.cache
def _A_fn(d: int):
    def A_sum(l, consts):
        n = l / jnp.linalg.norm(l, axis=1, keepdims=True)
        K, _ = stiffness_tensors(_law_from_columns(consts), n)
        return jnp.einsum("ci,cjk,cl->ijkl", l, K, l)

    return jax.jit(A_sum)


@float64(transformable=False)
def uniform_strain_tensor(packing: PeriodicPacking, law: LinearContactLaw) -> np.ndarray:
    """Eqn 62 through the periodic images: ``A_ijkl = (1/V) sum_c l_i K_jk l_l`` (d, d, d, d),
    the uniform-strain (Voigt, upper-bound) stiffness, by the explicit sum."""
    d = packing.dim
    A = np.zeros((d, d, d, d))
    for _, _, l, _, _, consts in _padded_chunks(packing, law):
        A += np.asarray(_A_fn(d)(l, consts))
    return A / float(packing.volume)


# --------------------------------------------------------------------------- per-contact blocks


def _pair_energy(z, l, r_ac, r_bc, K, G, *, d: int, free: bool):
    """Energy of one contact as a function of z = [q_a, q_b, E row-major]."""
    r = rotation_dim(d)
    k = d + r if free else d
    qa, qb, E = z[:k], z[k : 2 * k], z[2 * k :].reshape(d, d)
    if free:
        wa, wb = qa[d:], qb[d:]
    else:
        wa = wb = jnp.zeros(r, z.dtype)
    delta, theta = pair_deformation(qa[:d], wa, qb[:d] + E @ l, wb, r_ac, r_bc)
    return contact_energy(delta, theta, K, G)


@functools.cache
def _block_fn(d: int, free: bool):
    """Jitted: per-contact Hessian blocks from (l, r_ac, r_bc, K, G) (traceable) and from
    (l, r_ac, r_bc, consts) (the padded sparse path)."""
    k = d + rotation_dim(d) if free else d
    size = 2 * k + d * d
    hess = jax.hessian(functools.partial(_pair_energy, d=d, free=free))
    z0 = np.zeros(size)

    def blocks(l, r_ac, r_bc, K, G):
        return jax.vmap(lambda *g: hess(jnp.asarray(z0, l.dtype), *g))(l, r_ac, r_bc, K, G)

    def blocks_from_consts(l, r_ac, r_bc, consts):
        n = l / jnp.linalg.norm(l, axis=1, keepdims=True)
        K, G = stiffness_tensors(_law_from_columns(consts), n)
        return blocks(l, r_ac, r_bc, K, G)

    return blocks, jax.jit(blocks_from_consts), k, size


def _contact_blocks_traced(geom, d: int, free: bool):
    blocks, _, k, _ = _block_fn(d, free)
    return blocks(*geom), k


def _contact_blocks(packing: PeriodicPacking, law: LinearContactLaw, free: bool):
    """(M, 2k + d^2, 2k + d^2) Hessian blocks of every contact's energy in [q_a, q_b, E].

    The contacts are padded to a power of two (at least 256) and processed in chunks of at
    most 65536: a few compiled shapes serve every packing, and memory stays bounded."""
    d = packing.dim
    _, fn, k, size = _block_fn(d, free)
    out = np.empty((packing.num_contacts, size, size))
    for s, e, l, r_ac, r_bc, consts in _padded_chunks(packing, law):
        out[s:e] = np.asarray(fn(l, r_ac, r_bc, consts))[: e - s]
    return out, k


# --------------------------------------------------------------------------- assembly


@dataclasses.dataclass
class _System:
    K: sp.csr_matrix  # (ndof, ndof)
    Xi: np.ndarray  # (ndof, d^2)
    born: np.ndarray  # (d^2, d^2) = d2W/dE2
    k: int  # dofs a particle in this system


def _assemble(packing: PeriodicPacking, law: LinearContactLaw, free: bool) -> _System:
    d = packing.dim
    H, k = _contact_blocks(packing, law, free)
    con = np.asarray(packing.contacts)
    n = packing.num_particles
    ndof = n * k
    ar = np.arange(k)
    idx = np.concatenate([con[:, :1] * k + ar, con[:, 1:] * k + ar], axis=1)  # (M, 2k)
    kk = 2 * k
    Hqq = H[:, :kk, :kk]
    rows = np.broadcast_to(idx[:, :, None], Hqq.shape).ravel()
    cols = np.broadcast_to(idx[:, None, :], Hqq.shape).ravel()
    Kmat = sp.coo_matrix((Hqq.ravel(), (rows, cols)), shape=(ndof, ndof)).tocsr()
    HqE = H[:, :kk, kk:]
    Xi = np.stack(
        [
            np.bincount(idx.ravel(), weights=HqE[:, :, j].ravel(), minlength=ndof)
            for j in range(d * d)
        ],
        axis=1,
    )
    born = H[:, kk:, kk:].sum(axis=0)
    return _System(Kmat, Xi, born, k)


#: a dof whose (dimensionless) row of |K| is below this times the largest row has no stiffness
_INACTIVE = 1e-12
#: a dof without stiffness whose (dimensionless) strain coupling exceeds this times the
#: stiffness scale is loaded by the strain (a mechanism); round-off couplings are ~1e-16
_LOOSE = 1e-10


def _dimensionless_rows(sys_: _System, packing: PeriodicPacking):
    """Row sums of |K| and of |Xi| in units of the packing's own stiffness scale.

    Lengths are measured in ``L = max |l|`` and energies in ``S L^2`` with ``S = max |born| /
    L^2`` (a stiffness ~ kn, non-zero whenever any spring is): a translation dof scales by L,
    a rotation by 1, so ``K'_ij = K_ij s_i s_j / (S L^2)`` and ``Xi'_ij = Xi_ij s_i / (S L^2)``
    are unit-free and independent of the units of the packing and the springs. Returns
    ``(rowsum' (ndof,), xi' (ndof,), scale')`` with ``scale' = max(rowsum', |born'|)`` (0 only
    when every spring constant is 0)."""
    d, k, n = packing.dim, sys_.k, packing.num_particles
    L = float(np.abs(_np_geometry(packing)[0]).max()) if packing.num_contacts else 1.0
    L = L if np.isfinite(L) and L > 0 else 1.0
    energy = float(np.abs(sys_.born).max()) if sys_.born.size else 0.0
    s = np.tile(np.where(np.arange(k) < d, L, 1.0), n)  # (ndof,) dof scales
    if energy == 0.0:  # no affine stiffness: measure in the fluctuation stiffness alone
        energy = float((abs(sys_.K) @ s * s).max()) if sys_.K.shape[0] else 0.0
    if energy == 0.0:
        z = np.zeros(n * k)
        return z, z, 0.0
    Ks = abs(sp.diags(s) @ sys_.K @ sp.diags(s))
    rowsum = np.asarray(Ks.sum(axis=1)).ravel() / energy
    xi = np.abs(sys_.Xi).sum(axis=1) * s / energy
    born = float(np.abs(sys_.born).max()) / energy
    return rowsum, xi, max(float(rowsum.max(initial=0.0)), born)


def _reduce(sys_: _System, packing: PeriodicPacking, free: bool, mean_rotation: bool):
    """Active dofs, pinned dofs and the constraint columns (mean rotation).

    Every threshold is relative to the system's own scale (:func:`_dimensionless_rows`): a
    dof is active when its row of |K| exceeds ``_INACTIVE`` times the largest row, and an
    inactive dof whose strain coupling exceeds ``_LOOSE`` times the stiffness scale is a
    loaded mechanism (an exactly zero K with round-off couplings is not)."""
    d = packing.dim
    k = sys_.k
    n = packing.num_particles
    rowsum, xi_abs, scale = _dimensionless_rows(sys_, packing)
    top = float(rowsum.max(initial=0.0))
    active = rowsum > _INACTIVE * top if top > 0 else np.zeros(len(rowsum), bool)
    loose = ~active & (xi_abs > _LOOSE * scale) if scale > 0 else np.zeros(len(rowsum), bool)
    if loose.any():
        parts = np.unique(np.nonzero(loose)[0] // k)
        raise SingularSystemError(
            f"degrees of freedom without stiffness are loaded by the strain (particles "
            f"{fmt_ids(parts)})",
            particles=parts,
            kind="mechanism",
        )
    act = active.reshape(n, k)
    # pin the translation of one particle per connected cluster
    con = np.asarray(packing.contacts)
    adj = sp.coo_matrix((np.ones(len(con)), (con[:, 0], con[:, 1])), shape=(n, n))
    ncomp, label = csgraph.connected_components(adj, directed=False)
    has = np.nonzero(act[:, :d].any(axis=1))[0]
    _, first = np.unique(label[has], return_index=True)  # lowest particle of each cluster
    pinned = has[first].astype(np.int64)
    keep = act.copy()
    keep[pinned, :d] = False
    keep = keep.ravel()
    B = None
    if free and mean_rotation:
        r = rotation_dim(d)
        rot = act[:, d:]  # (n, r) rotational dofs with stiffness
        cols = []
        for j in range(r):
            col = np.zeros((n, k))
            col[:, d + j] = rot[:, j] / max(rot[:, j].sum(), 1)
            if rot[:, j].any():
                cols.append(col.ravel()[keep])
        B = np.stack(cols, axis=1) if cols else None
    return keep, pinned, B, int(ncomp), int((~active).sum())


def _backward_error(A, Z, rhs, anorm: float) -> float:
    """Normwise backward error ``|A Z - rhs| / (|A| |Z| + |rhs|)`` (1-norms, worst column)."""
    res = np.abs(A @ Z - rhs).sum(axis=0)
    den = anorm * np.abs(Z).sum(axis=0) + np.abs(rhs).sum(axis=0)
    ok = den > 0
    return float(np.max(res[ok] / den[ok])) if ok.any() else 0.0


def _block_order(packing: PeriodicPacking, keep: np.ndarray, k: int) -> np.ndarray:
    """A fill-reducing order of the kept dofs, particle block by particle block.

    SuperLU's minimum degree (``MMD_AT_PLUS_A``) is run on the particle contact graph (N x N,
    a diagonally dominant stand-in with the graph's pattern) and expanded to each particle's
    dofs: less fill and a faster factorization than ordering the scalar matrix (2D, free
    rotations: 14.3 M instead of 16.1 M factor entries and 1.3 s instead of 2.0 s for 2e4
    disks; 87 M instead of 91 M and 10 s instead of 13 s for 1e5 disks, ordering included)."""
    n = packing.num_particles
    con = np.asarray(packing.contacts)
    con = con[con[:, 0] != con[:, 1]]
    deg = np.bincount(con.ravel(), minlength=n).astype(float)
    G = sp.coo_matrix((np.ones(len(con)), (con[:, 0], con[:, 1])), shape=(n, n))
    G = (G + G.T + sp.diags(deg + 1.0)).tocsc()
    lu = spla.splu(
        G, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options={"SymmetricMode": True}
    )
    porder = np.argsort(lu.perm_c)
    dof = (porder[:, None] * k + np.arange(k)).ravel()
    pos = np.full(len(keep), -1, dtype=np.int64)
    pos[np.nonzero(keep)[0]] = np.arange(int(keep.sum()))
    o = pos[dof]
    return o[o >= 0]


def _factor_solve(
    Kr: sp.csr_matrix, rhs: np.ndarray, B: np.ndarray | None, order: np.ndarray | None = None
):
    """Solve Kr Z = rhs (with the constraint B^T Z = 0 if B is given) by SuperLU; ``order``
    (a permutation of Kr's rows) is a fill-reducing order to use instead of SuperLU's own."""
    t0 = time.perf_counter()
    m = Kr.shape[0]
    if B is None:
        if order is not None:
            A = Kr[order][:, order].tocsc()
            rhs = rhs[order]
            opts = dict(
                permc_spec="NATURAL", diag_pivot_thresh=0.0, options={"SymmetricMode": True}
            )
        else:
            A = Kr.tocsc()
            opts = dict(
                permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options={"SymmetricMode": True}
            )
    else:
        order = None
        nb = B.shape[1]
        Bs = sp.csr_matrix(B)
        A = sp.bmat([[Kr, Bs], [Bs.T, None]], format="csc")
        rhs = np.concatenate([rhs, np.zeros((nb, rhs.shape[1]))])
        opts = dict(permc_spec="COLAMD")
    try:
        lu = spla.splu(A, **opts)
    except RuntimeError as exc:
        raise SingularSystemError(
            f"the fluctuation stiffness is singular ({exc}): a floppy cluster or mechanism, "
            "e.g. a particle with too few contacts or a network below isostaticity (a square "
            "lattice without tangential springs)",
            kind="mechanism",
        ) from exc
    t1 = time.perf_counter()
    Z = lu.solve(rhs)
    t2 = time.perf_counter()
    anorm = spla.norm(A, 1)
    rel = _backward_error(A, Z, rhs, anorm)
    if not np.all(np.isfinite(Z)) or rel > 1e-8:
        # retry with partial pivoting before giving up
        lu = spla.splu(A, permc_spec="COLAMD")
        Z = lu.solve(rhs)
        rel = _backward_error(A, Z, rhs, anorm)
        if not np.all(np.isfinite(Z)) or rel > 1e-8:
            raise SingularSystemError(
                f"the fluctuation stiffness is (nearly) singular: relative residual {rel:.2g}",
                kind="mechanism",
            )
    Z = Z[:m]
    if order is not None:
        Zu = np.empty_like(Z)
        Zu[order] = Z
        Z = Zu
    info = {"factor_s": t1 - t0, "solve_s": t2 - t1, "residual": rel, "nnz_lu": int(lu.nnz)}
    return Z, info


def _to_C(H_E: np.ndarray, d: int, V: float) -> np.ndarray:
    """(d^2, d^2) energy Hessian in E -> C_ijkl = (1/V) d2W/dE_ji dE_kl."""
    return block_tensor(np.asarray(H_E), d) / V


def _check_options(rotations: str, mean_rotation: bool) -> bool:
    if rotations not in ("free", "held"):
        raise OptionError(f"rotations must be 'free' or 'held', got {rotations!r}")
    if mean_rotation and rotations == "held":
        raise OptionError(
            "mean_rotation=True needs rotations='free' (with held rotations the mean rotation is 0)"
        )
    return rotations == "free"


@float64
def effective_stiffness(
    packing: PeriodicPacking,
    law: LinearContactLaw,
    *,
    rotations: Rotations = "free",
    mean_rotation: bool = False,
    method: Literal["sparse", "dense"] = "sparse",
    progress=None,
) -> EffectiveStiffness:
    """The exact homogenized stiffness of a periodic packing (see the module docstring).

    Args:
        packing: a :class:`~jaxgran.periodic.PeriodicPacking` (N particles, M contacts).
        law: the contact law; constants scalar or (M,).
        rotations: ``"free"`` (micropolar fluctuations, default) or ``"held"`` (omega = 0).
        mean_rotation: with free rotations, make the mean rotation macroscopic and return C
            on the micro-strain ``eps = E + e.w`` (non-symmetric); see the module docstring.
        method: ``"sparse"`` (SuperLU on the assembled sparse K; any size) or ``"dense"``
            (pure JAX dense solve: small packings only, differentiable with respect to the
            law and the positions, e.g. ``jax.grad`` of a modulus).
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
    free = _check_options(rotations, mean_rotation)
    if method == "dense":
        return _effective_dense(packing, law, free, mean_rotation)
    if method != "sparse":
        raise OptionError(f"method must be 'sparse' or 'dense', got {method!r}")
    d = packing.dim
    r = rotation_dim(d)
    V = float(packing.volume)
    rep = reporter(progress, "homogenize")
    rep.phase(f"assembly ({packing.num_particles} particles)")
    t0 = time.perf_counter()
    sys_ = _assemble(packing, law, free)
    t1 = time.perf_counter()
    rep.phase("reduce")
    keep, pinned, B, ncomp, dropped = _reduce(sys_, packing, free, mean_rotation)
    Kr = sys_.K[keep][:, keep]
    Xr = sys_.Xi[keep]
    t2 = time.perf_counter()
    if Kr.shape[0]:
        t3 = time.perf_counter()
        rep.phase("order")
        order = _block_order(packing, keep, sys_.k) if B is None else None
        t4 = time.perf_counter()
        rep.phase(f"factor and solve ({Kr.shape[0]} unknowns)")
        Z, info = _factor_solve(Kr, Xr, B, order)
        info["order_s"] = t4 - t3
    else:
        Z, info = (
            np.zeros((0, d * d)),
            {"order_s": 0.0, "factor_s": 0.0, "solve_s": 0.0, "residual": 0.0, "nnz_lu": 0},
        )
    relaxed_E = Xr.T @ Z
    relaxed_E = 0.5 * (relaxed_E + relaxed_E.T)
    n = packing.num_particles
    k = sys_.k
    full = np.zeros((n * k, d * d))
    full[keep] = -Z
    fl = full.reshape(n, k, d, d).transpose(2, 3, 0, 1)
    fluct = np.zeros((d, d, n, d + r))
    fluct[..., :k] = fl
    affine = _to_C(sys_.born, d, V)
    relaxed = _to_C(relaxed_E, d, V)
    rep.close()
    stats = {
        "particles": n,
        "contacts": packing.num_contacts,
        "ndof": int(Kr.shape[0]),
        "dropped": dropped,
        "pinned": pinned.tolist(),
        "clusters": ncomp,
        "constraints": 0 if B is None else int(B.shape[1]),
        "nnz": int(Kr.nnz),
        "assembly_s": t1 - t0,
        "reduce_s": t2 - t1,
        **info,
        "method": "sparse",
    }
    return EffectiveStiffness(
        C=affine - relaxed,
        affine=affine,
        relaxed=relaxed,
        fluctuation=fluct,
        volume=V,
        rotations=rotations,
        mean_rotation=bool(mean_rotation),
        stats=stats,
    )


def _structural_keep(packing: PeriodicPacking, law, free: bool, mean_rotation: bool):
    """Dof mask for the dense path: from the values when they are concrete, else from the
    contact structure (rattlers dropped)."""
    concrete = not any(
        isinstance(v, jax.core.Tracer) for v in jax.tree_util.tree_leaves((packing, law))
    )
    if concrete:
        sys_ = _assemble(packing, law, free)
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
    B = None
    if free and mean_rotation:
        cols = []
        for j in range(rotation_dim(d)):
            col = np.zeros((n, k))
            col[:, d + j] = act[:, d + j] / max(act[:, d + j].sum(), 1)
            cols.append(col.ravel()[keep.ravel()])
        B = np.stack(cols, axis=1)
    return keep.ravel(), np.array([first]), B, int((~act).sum())


def _effective_dense(packing, law, free: bool, mean_rotation: bool) -> EffectiveStiffness:
    d = packing.dim
    r = rotation_dim(d)
    keep, pinned, B, dropped = _structural_keep(packing, law, free, mean_rotation)
    H, k = _contact_blocks_traced(_geometry(packing, law), d, free)
    n = packing.num_particles
    con = np.asarray(packing.contacts)
    ar = np.arange(k)
    idx = np.concatenate([con[:, :1] * k + ar, con[:, 1:] * k + ar], axis=1)
    kk = 2 * k
    ndof = n * k
    Kd = jnp.zeros((ndof, ndof), H.dtype).at[idx[:, :, None], idx[:, None, :]].add(H[:, :kk, :kk])
    Xi = jnp.zeros((ndof, d * d), H.dtype).at[idx].add(H[:, :kk, kk:])
    born = H[:, kk:, kk:].sum(axis=0)
    sel = np.nonzero(keep)[0]
    Kr = Kd[sel][:, sel]
    Xr = Xi[sel]
    if B is not None:
        nb = B.shape[1]
        Bj = jnp.asarray(B)
        A = jnp.block([[Kr, Bj], [Bj.T, jnp.zeros((nb, nb))]])
        Z = jnp.linalg.solve(A, jnp.concatenate([Xr, jnp.zeros((nb, d * d))]))[: len(sel)]
    elif len(sel):
        Z = jnp.linalg.solve(Kr, Xr)
    else:
        Z = jnp.zeros((0, d * d))
    relaxed_E = Xr.T @ Z
    relaxed_E = 0.5 * (relaxed_E + relaxed_E.T)
    V = packing.volume

    def toC(h):
        return block_tensor(h, d) / V

    affine, relaxed = toC(born), toC(relaxed_E)
    full = jnp.zeros((ndof, d * d), H.dtype).at[sel].set(-Z)
    fl = full.reshape(n, k, d, d).transpose(2, 3, 0, 1)
    fluct = jnp.zeros((d, d, n, d + r), H.dtype).at[..., :k].set(fl)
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
        fluctuation=fluct,
        volume=V,
        rotations="free" if free else "held",
        mean_rotation=bool(mean_rotation),
        stats=stats,
    )


# --------------------------------------------------------------------------- condensation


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


# --------------------------------------------------------------------------- polynomial method


@dataclasses.dataclass(frozen=True)
class _CellGeometry:
    """The contact geometry the continuum kinematics (eqn 28) reads, through the images."""

    dim: int
    branch_vector: Any
    fabric_J: Any
    contact_X: Any
    normals: Any


@functools.cache
def _strain_hessian_fn(d: int):
    """Jitted d2W/d{eps}2 of the contact geometry (l, J, X^c) and the law columns."""
    from .energy import strain_energy_of_strain

    def energy_of_strain(e, l, J, Xc, consts):
        n = l / jnp.linalg.norm(l, axis=1, keepdims=True)
        return strain_energy_of_strain(_CellGeometry(d, l, J, Xc, n), _law_from_columns(consts), e)

    return jax.jit(jax.hessian(energy_of_strain))


def _cell_strain_geometry(packing: PeriodicPacking):
    """X^a, X^b (M, d) of each contact placed at its wrapped midpoint, and X^c (M, d)."""
    cell = np.asarray(packing.cell, dtype=np.float64)
    l, r_ac, _ = _np_geometry(packing)
    mid = np.asarray(packing.positions)[np.asarray(packing.contacts)[:, 0]] + 0.5 * l
    frac = mid @ np.linalg.inv(cell)
    Xm = (frac - np.floor(frac)) @ cell  # midpoints wrapped into the cell
    Xm = Xm - Xm.mean(axis=0)
    Xa, Xb = Xm - 0.5 * l, Xm + 0.5 * l
    return Xa, Xb, Xa + r_ac


@float64(transformable=False)
def cell_constitutive_matrix(packing: PeriodicPacking, law: LinearContactLaw) -> np.ndarray:
    """The polynomial method's ``[C] = (1/V) d2W/d{eps}2`` (12x12 in 2D, 36x36 in 3D; order of
    :func:`jaxgran.conventions.strain_labels`) for the cell, each contact placed at its
    wrapped midpoint (see :func:`polynomial_estimate`); the same as
    ``jaxgran.continuum.constitutive_matrix(cell_as_packing(packing), law)``."""
    from .conventions import strain_size

    d = packing.dim
    Xa, Xb, Xc = _cell_strain_geometry(packing)
    m = len(Xa)
    arrs = [
        Xb - Xa,
        Xb[:, :, None] * Xb[:, None, :] - Xa[:, :, None] * Xa[:, None, :],
        Xc,
        _law_columns(law, m),
    ]
    size = max(256, 1 << int(np.ceil(np.log2(max(m, 1)))))  # padded: few compiled shapes
    arrs = [np.concatenate([x, np.repeat(x[-1:], size - m, 0)]) for x in arrs]
    arrs[3][m:] = 0.0  # padding contacts have no springs
    n = strain_size(d)
    return np.asarray(_strain_hessian_fn(d)(jnp.zeros(n), *arrs)) / float(packing.volume)


def cell_as_packing(packing: PeriodicPacking):
    """The cell unfolded contact by contact into a plain :class:`jaxgran.packing.Packing`:
    particles ``2c`` at ``X^a`` and ``2c + 1`` at ``X^b`` (the wrapped-midpoint placement of
    :func:`polynomial_estimate`), contact ``c = (2c, 2c + 1)``, the same contact points,
    ``V = |det cell|`` and origin 0 -- for the continuum module (``jaxgran.continuum``), whose
    sums run over contacts only."""
    from .packing import Packing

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
def polynomial_estimate(
    packing: PeriodicPacking,
    law: LinearContactLaw,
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
    ``[C] = (1/V) d2W/d{eps}2`` (12x12 / 36x36) by autodiff of the same contact energy.
    The higher-order strains (``eps_ijk`` and, with free rotations, ``kappa``) are then
    condensed out (their conjugate stresses T and M set to zero), leaving a (d, d, d, d)
    tensor in the convention of :class:`EffectiveStiffness`: on the micro-strain
    (``mean_rotation=True``), on E with the mean rotation relaxed (free, default), or on
    ``E = u_i,j`` with ``omega = 0`` (held).

    Not a bound: the quadratic fields are not periodic. It lies below the uniform-strain A
    (it relaxes more variables with the same first-order strain)."""
    from .conventions import strain_blocks, strain_size

    free = _check_options(rotations, mean_rotation)
    d = packing.dim
    n = strain_size(d)
    Hfull = cell_constitutive_matrix(packing, law)
    blocks = strain_blocks(d)
    first = np.arange(n)[blocks["eps"]]
    eps2 = np.arange(n)[blocks["eps2"]]
    kap = np.arange(n)[blocks["kappa"]]
    if free:
        other = np.concatenate([eps2, kap])
    else:
        # omega = 0: eps_ijk = u_i,jk and kappa = 0 (not free); condense eps_ijk only
        other = eps2
    Hee = Hfull[np.ix_(first, first)]
    Heo = Hfull[np.ix_(first, other)]
    Hoo = Hfull[np.ix_(other, other)]
    Hc = Hee - Heo @ np.linalg.pinv(Hoo, rcond=1e-12) @ Heo.T
    C = block_tensor(Hc, d)
    if free and not mean_rotation:
        C = relax_mean_rotation(C)
    return C


# --------------------------------------------------------------------------- comparisons


def _moduli_dict(C) -> dict:
    m = moduli(C).as_dict()
    m.pop("dim")
    return m


@float64(transformable=False)
def compare_with_continuum(
    packing: PeriodicPacking,
    law: LinearContactLaw,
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


def _unit_systems(packing: PeriodicPacking, free: bool, d: int):
    """The assembled system of each unit spring (kn, ks/kt, G...) for linear sweeps."""
    units = {
        "kn": LinearContactLaw(1.0, 0.0, 0.0),
        "ks": LinearContactLaw(0.0, 1.0, 0.0),
        "G": LinearContactLaw(0.0, 0.0, 1.0),
    }
    if not free:
        units.pop("G")
    return {k: _assemble(packing, v, free) for k, v in units.items()}


@float64(transformable=False)
def sweep(
    packing: PeriodicPacking,
    ks_over_kn=(0.0, 0.1, 0.5, 1.0),
    G=(0.0,),
    *,
    kn: float = 1.0,
    rotations: Rotations = "free",
    mean_rotation: bool = False,
) -> dict:
    """Exact and uniform-strain moduli as functions of ``ks/kn`` and the rotation spring G.

    The system is linear in the spring constants, so each unit spring is assembled once and
    every point costs one factorization. Returns arrays of shape (len(ks_over_kn), len(G)):
    ``bulk``, ``shear``, ``poisson`` (exact), ``bulk_affine``, ``shear_affine``,
    ``poisson_affine`` (eqn 62's A; mean rotation relaxed as in
    :func:`compare_with_continuum`), plus the inputs ``ks_over_kn`` and ``G``."""
    free = _check_options(rotations, mean_rotation)
    d = packing.dim
    ks_ = np.atleast_1d(np.asarray(ks_over_kn, dtype=float))
    G_ = np.atleast_1d(np.asarray(G, dtype=float))
    units = _unit_systems(packing, free, d)
    V = float(packing.volume)
    names = ("bulk", "shear", "poisson")
    out = {k: np.zeros((len(ks_), len(G_))) for k in names}
    out.update({f"{k}_affine": np.zeros((len(ks_), len(G_))) for k in names})
    for i, s in enumerate(ks_):  # loops over sweep points, not contacts
        for j, g in enumerate(G_):
            coef = {"kn": kn, "ks": kn * s, "G": g}
            parts = [(coef[k], u) for k, u in units.items()]
            sys_ = _System(
                K=sum(c * u.K for c, u in parts),
                Xi=sum(c * u.Xi for c, u in parts),
                born=sum(c * u.born for c, u in parts),
                k=parts[0][1].k,
            )
            keep, _, B, _, _ = _reduce(sys_, packing, free, mean_rotation)
            Kr, Xr = sys_.K[keep][:, keep], sys_.Xi[keep]
            if Kr.shape[0]:
                order = _block_order(packing, keep, sys_.k) if B is None else None
                Z = _factor_solve(Kr, Xr, B, order)[0]
            else:
                Z = np.zeros((0, d * d))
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


def _law_summary(law: LinearContactLaw, d: int = 3) -> dict:
    """The spring constants that act in ``d`` dimensions: 2D kn, ks, G (= Gt, the rotation
    spring about z); 3D kn, ks, kt, Gn, Gs, Gt."""
    out = {}
    names = (
        (("kn", "kn"), ("ks", "ks"), ("G", "Gt"))
        if d == 2
        else ((k, k) for k in ("kn", "ks", "kt", "Gn", "Gs", "Gt"))
    )
    for k, attr in names:
        v = np.asarray(getattr(law, attr), dtype=float)
        out[k] = (
            float(v)
            if v.ndim == 0
            else {"mean": float(v.mean()), "min": float(v.min()), "max": float(v.max())}
        )
    return out


@float64(transformable=False)
def homogenize_report(
    packing: PeriodicPacking,
    law: LinearContactLaw,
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
        "packing": {
            k: summ[k]
            for k in (
                "dimension",
                "particles",
                "contacts",
                "mean_coordination",
                "volume",
                "packing_fraction",
                "cell",
            )
        }
        | {"rattlers": len(summ["rattlers"])},
        "law": _law_summary(law, packing.dim),
        "rotations": rotations,
        "mean_rotation": bool(mean_rotation),
        "C": np.asarray(ex.C).tolist(),
        "C_affine": np.asarray(ex.affine).tolist(),
        "C_relaxed": np.asarray(ex.relaxed).tolist(),
        "mandel": mandel(ex.C).tolist(),
        "mandel_affine": mandel(ex.affine).tolist(),
        "moduli": cmp_,
        "stats": {k: v for k, v in ex.stats.items()},
    }
