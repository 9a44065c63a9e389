"""The cell problem of periodic homogenization on the operator layer (see :mod:`jaxgran.homogenize`).

A macroscopic displacement gradient ``E`` and the periodic fluctuations ``q = (v, phi)``
deform contact ``c`` by ``z_c = D_c [q_a, q_b] + B^E_c vec E`` and turn its branch vector by
``dl = v_b - v_a + E l``. Its energy's Hessian over ``[q_a, q_b, vec E]`` is
:func:`jaxgran.operators.cell_blocks` of the law's tangent (:func:`jaxgran.operators.tangent`:
``S_c`` and, for a prestressed reference, ``Kg_c``), for any :class:`~jaxgran.law.ContactLaw`.
The fluctuation stiffness ``K = d2W/dq2`` is scattered by
:func:`jaxgran.discrete.assembly.assemble` into the CSR pattern of
:func:`jaxgran.discrete.assembly.stiffness_pattern` (extended to contacts through images:
several contacts of one pair and a particle touching its own image), the coupling
``Xi = d2W/dq dE`` (ndof, d^2) by ``np.bincount`` and the affine part ``d2W/dE2`` by
:func:`jaxgran.operators.constitutive_from_blocks`. The factor/solve is the discrete
method's :class:`jaxgran.discrete.solvers.DirectSolver`.

Shapes: N particles, M contacts, d, r, k = d + r dofs a particle (k = d with rotations held).
"""

from __future__ import annotations

import dataclasses
import functools
import time
from types import SimpleNamespace

import jax
import numpy as np
import scipy.sparse as sp
import scipy.sparse.csgraph as csgraph
import scipy.sparse.linalg as spla

from ..caching import ByKey, digest
from ..conventions import dofs_per_particle, rotation_dim
from ..discrete.assembly import StiffnessPattern, assemble, stiffness_pattern
from ..discrete.solvers import DirectSolver
from ..errors import ContactLawError, SingularSystemError, fmt_ids
from ..law import ContactLaw
from ..operators import (
    cell_blocks,
    cell_branch_operator,
    cell_strain_operator,
    constitutive_from_blocks,
    pair_operator,
    tangent,
)

_CHUNK = 1 << 16
#: a dof whose (dimensionless) row of |K| is below this times the largest row has no stiffness
_INACTIVE = 1e-12
#: a dof without stiffness whose (dimensionless) strain coupling exceeds this times the
#: stiffness scale is loaded by the strain (a mechanism); round-off couplings are ~1e-16
_LOOSE = 1e-10
#: the normwise backward error above which a solve is declared (nearly) singular
_MAX_BACKWARD = 1e-8
#: an entry of K below this many ulps of the cell's stiffness scale is round-off (the
#: rotation of a particle touching its own image through a central spring: exactly 0)
_ROUNDOFF = 64 * np.finfo(np.float64).eps


def check_law(law, num_contacts: int) -> None:
    """Raise :class:`ContactLawError` unless ``law`` is a ContactLaw fitting M contacts."""
    if not isinstance(law, ContactLaw):
        raise ContactLawError(
            f"law must be a jaxgran.law.ContactLaw (e.g. LinearContactLaw), got "
            f"{type(law).__name__}"
        )
    law.check_size(num_contacts)


# --------------------------------------------------------------------------- blocks


_tangent_jit = jax.jit(tangent)


def cell_tangent(packing, law):
    """``(l (M, d), r_ac, r_bc, S (M, k, k), Kg (M, d, d) | None)`` of the cell's contacts
    (the stiffness from :func:`jaxgran.operators.tangent`, jitted when concrete: one compile
    per packing shape and law structure); numpy when concrete."""
    traced = any(isinstance(v, jax.core.Tracer) for v in jax.tree_util.tree_leaves((packing, law)))
    if traced:
        S, Kg = tangent(law, packing)
        return packing.branch_vector, packing.r_ac, packing.r_bc, S, Kg
    with jax.enable_x64(True):
        S, Kg = _tangent_jit(law, packing)
        S, Kg = np.asarray(S), None if Kg is None else np.asarray(Kg)
    l, r_ac, r_bc = (np.asarray(x) for x in (packing.branch_vector, packing.r_ac, packing.r_bc))
    return l, r_ac, r_bc, S, Kg


def _blocks_impl(r_ac, r_bc, l, S, Kg, free):
    return cell_blocks(pair_operator(r_ac, r_bc), l, S, Kg, rotations=free)


_blocks_jit = jax.jit(_blocks_impl, static_argnums=(5,))


def traced_blocks(l, r_ac, r_bc, S, Kg, free: bool):
    """(M, 2k + d^2, 2k + d^2) blocks, pure JAX (the dense, differentiable route)."""
    return _blocks_impl(r_ac, r_bc, l, S, Kg, free)


def _bucket(m: int) -> int:
    """Padded size: a power of two, at least 256, at most the chunk size."""
    return min(_CHUNK, max(256, 1 << int(np.ceil(np.log2(max(m, 1))))))


def contact_blocks(geom, free: bool) -> tuple[np.ndarray, int]:
    """(M, 2k + d^2, 2k + d^2) numpy blocks of every contact over ``[q_a, q_b, vec E]`` and k.

    The contacts are padded to a power of two (at least 256; the padding repeats the last
    contact and is discarded) and processed in chunks of at most 65536: a few compiled
    shapes serve every packing, and memory stays bounded."""
    l, r_ac, r_bc, S, Kg = (None if x is None else np.asarray(x) for x in geom)
    m, d = l.shape
    k = d + rotation_dim(d) if free else d
    size = 2 * k + d * d
    out = np.empty((m, size, size))
    chunk = _bucket(m)
    for s in range(0, m, chunk):
        e = min(s + chunk, m)
        idx = np.minimum(np.arange(s, s + chunk), m - 1)
        part = [None if x is None else x[idx] for x in (r_ac, r_bc, l, S, Kg)]
        with jax.enable_x64(True):
            out[s:e] = np.asarray(_blocks_jit(*part, free))[: e - s]
    return out, k


def _born_impl(l, S, Kg):
    LE = cell_branch_operator(l) if Kg is not None else None
    return constitutive_from_blocks(cell_strain_operator(l), S, 1.0, LE, Kg)


_born_jit = jax.jit(_born_impl)


def born_part(geom):
    """``d2W/dE2`` (d^2, d^2), row-major ``vec E``: the affine (uniform-strain) energy Hessian,
    ``sum_c B^E_c^T S_c B^E_c (+ L^E_c^T Kg_c L^E_c)`` by
    :func:`jaxgran.operators.constitutive_from_blocks` with V = 1 (jitted when concrete)."""
    l, _, _, S, Kg = geom
    if any(isinstance(x, jax.core.Tracer) for x in (l, S, Kg)):
        return _born_impl(l, S, Kg)
    with jax.enable_x64(True):
        return np.asarray(_born_jit(l, S, Kg))


# --------------------------------------------------------------------------- assembly


def _pattern_key(packing) -> ByKey:
    """``packing`` keyed by what its patterns depend on: particles, dimension, contacts."""
    return ByKey(packing, (packing.num_particles, packing.dim, digest(packing.contacts)))


# the patterns of the last few cells, reused when only the law changes (sweeps, repeats);
# an entry holds its packing until it is evicted
@functools.lru_cache(maxsize=4)
def _cached_patterns(key: ByKey) -> StiffnessPattern:
    return periodic_pattern(key.value)


@functools.lru_cache(maxsize=4)
def _cached_translation_patterns(key: ByKey) -> StiffnessPattern:
    return translation_pattern(_cached_patterns(key))


@dataclasses.dataclass(frozen=True, eq=False)
class TranslationPattern(StiffnessPattern):
    """A :class:`~jaxgran.discrete.assembly.StiffnessPattern` on the translations only
    (k = d dofs a particle, rotations held): ``positions`` (M, 2d, 2d) over
    ``[u_a, u_b]``, so :func:`jaxgran.discrete.assembly.assemble` scatters the (M, 2d, 2d)
    blocks of held rotations straight into the N d x N d matrix."""

    @property
    def dofs_per_particle(self) -> int:
        return self.dim


def translation_pattern(pattern: StiffnessPattern) -> TranslationPattern:
    """The entries of the (d + r)-dof CSR ``pattern`` that couple translations only, as a
    pattern of its own (rows and columns ``i d + alpha``; columns stay sorted in each row)."""
    d, k = pattern.dim, dofs_per_particle(pattern.dim)
    rows = pattern.row_indices()
    cols = pattern.indices
    keep = (rows % k < d) & (cols % k < d)
    entries = np.nonzero(keep)[0]
    new_rows = (rows[entries] // k) * d + rows[entries] % k
    indices = ((cols[entries] // k) * d + cols[entries] % k).astype(cols.dtype)
    indptr = np.zeros(pattern.num_particles * d + 1, dtype=pattern.indptr.dtype)
    np.cumsum(np.bincount(new_rows, minlength=pattern.num_particles * d), out=indptr[1:])
    where = np.full(pattern.nnz, -1, dtype=np.int64)
    where[entries] = np.arange(len(entries))
    t = np.concatenate([np.arange(d), k + np.arange(d)])
    positions = where[pattern.positions[:, t[:, None], t[None, :]]].astype(indices.dtype)
    diag = pattern.diagonal_positions.reshape(pattern.num_particles, k)[:, :d]
    return TranslationPattern(
        num_particles=pattern.num_particles,
        dim=d,
        num_contacts=pattern.num_contacts,
        indptr=indptr,
        indices=indices,
        positions=positions,
        diagonal_positions=where[diag].reshape(-1),
        contacts=pattern.contacts,
        particle_order=pattern.particle_order,
    )


def periodic_pattern(packing) -> StiffnessPattern:
    """The CSR pattern of a periodic packing's stiffness (k = d + r dofs a particle):
    :func:`jaxgran.discrete.assembly.stiffness_pattern` of its distinct pairs, with the
    entry positions of every contact -- a pair touching through several images shares one
    block, and a particle touching its own image adds all four quadrants of its block to
    its diagonal block."""
    con = np.asarray(packing.contacts, dtype=np.int64).reshape(-1, 2)
    n, d, m = packing.num_particles, packing.dim, len(con)
    k = dofs_per_particle(d)
    other = con[:, 0] != con[:, 1]
    # the distinct pairs, sorted as (a, b) rows; by their scalar keys a N + b (np.unique on
    # rows sorts structured records: 0.2 s of CPU for 3e5 contacts against 0.02 s)
    keys, inv = np.unique(con[other, 0] * n + con[other, 1], return_inverse=True)
    pairs = np.stack([keys // n, keys % n], axis=1)
    proxy = SimpleNamespace(
        num_particles=n, num_contacts=len(pairs), dim=d, contacts=pairs, positions=None
    )
    base = stiffness_pattern(proxy)
    ar = np.arange(k)
    pos = np.empty((m, 2 * k, 2 * k), dtype=base.positions.dtype)
    pos[other] = base.positions[inv.ravel()]
    a = con[~other, 0]
    if len(a):
        dpos = base.diagonal_positions[a[:, None] * k + ar]  # (S, k): entries (alpha, alpha)
        diag = dpos[:, :, None] - ar[None, :, None] + ar[None, None, :]  # (S, k, k)
        pos[~other] = np.tile(diag, (1, 2, 2))
    return dataclasses.replace(base, num_contacts=m, positions=pos, contacts=con.copy())


@dataclasses.dataclass
class _System:
    K: sp.csr_matrix  # (ndof, ndof)
    Xi: np.ndarray  # (ndof, d^2)
    born: np.ndarray  # (d^2, d^2) = d2W/dE2
    k: int  # dofs a particle in this system


def assemble_cell(packing, law, free: bool, pattern: StiffnessPattern | None = None) -> _System:
    """The cell system: K (sparse), Xi and the Born part, for any contact law."""
    check_law(law, packing.num_contacts)
    geom = cell_tangent(packing, law)
    return system_from_geometry(packing, geom, free, pattern)


def _assemble(packing, law, free: bool) -> _System:
    """The cell system of ``law`` (the name the tests of the reduction use)."""
    return assemble_cell(packing, law, free)


def system_from_geometry(packing, geom, free: bool, pattern=None) -> _System:
    """The cell system from the contact geometry and tangent ``geom``
    (:func:`cell_tangent`); ``pattern`` the (d + r)-dof pattern (:func:`periodic_pattern`;
    default the cached one of the packing)."""
    d, n = packing.dim, packing.num_particles
    H, k = contact_blocks(geom, free)
    kk = 2 * k
    if pattern is None:
        key = _pattern_key(packing)
        pattern = _cached_patterns(key) if free else _cached_translation_patterns(key)
    elif not free:
        pattern = translation_pattern(pattern)
    K = assemble(pattern, packing, None, blocks=H[:, :kk, :kk])
    born = np.asarray(born_part(geom))
    _drop_roundoff(K, born, packing, k)
    con = np.asarray(packing.contacts)
    ar = np.arange(k)
    idx = np.concatenate([con[:, :1] * k + ar, con[:, 1:] * k + ar], axis=1)  # (M, 2k)
    HqE = H[:, :kk, kk:]
    Xi = np.stack(
        [
            np.bincount(idx.ravel(), weights=HqE[:, :, j].ravel(), minlength=n * k)
            for j in range(d * d)
        ],
        axis=1,
    )
    return _System(K, Xi, born, k)


def _dof_scales(packing, k: int) -> np.ndarray:
    """(N k,) the length scale of each dof: ``L = max |l|`` for a translation, 1 for a
    rotation (what makes K and Xi unit-free, :func:`_dimensionless_rows`)."""
    L = float(np.abs(np.asarray(packing.branch_vector)).max()) if packing.num_contacts else 1.0
    L = L if np.isfinite(L) and L > 0 else 1.0
    return np.tile(np.where(np.arange(k) < packing.dim, L, 1.0), packing.num_particles)


def _drop_roundoff(K: sp.csr_matrix, born: np.ndarray, packing, k: int) -> None:
    """Set to 0, in place, the entries of K that are round-off of the cell's stiffness scale
    (``|K_ij| s_i s_j <= _ROUNDOFF max |born|``, s the dof scales): a relative change below
    1e-14 that lets a dof whose stiffness is pure round-off count as one without stiffness."""
    energy = float(np.abs(born).max()) if born.size else 0.0
    if energy == 0.0 or K.nnz == 0:
        return
    s = _dof_scales(packing, k)
    rows = np.repeat(np.arange(K.shape[0]), np.diff(K.indptr))
    small = np.abs(K.data) * s[rows] * s[K.indices] <= _ROUNDOFF * energy
    K.data[small] = 0.0


# --------------------------------------------------------------------------- reduction


def _dimensionless_rows(sys_: _System, packing):
    """Row sums of |K| and of |Xi| in units of the packing's own stiffness scale.

    Lengths are measured in ``L = max |l|`` and energies in ``S L^2`` with ``S = max |born| /
    L^2`` (a stiffness ~ kn, non-zero whenever any spring is): a translation dof scales by L,
    a rotation by 1, so ``K'_ij = K_ij s_i s_j / (S L^2)`` and ``Xi'_ij = Xi_ij s_i / (S L^2)``
    are unit-free and independent of the units of the packing and the springs. Returns
    ``(rowsum' (ndof,), xi' (ndof,), scale')`` with ``scale' = max(rowsum', |born'|)`` (0 only
    when every spring constant is 0)."""
    k, n = sys_.k, packing.num_particles
    energy = float(np.abs(sys_.born).max()) if sys_.born.size else 0.0
    s = _dof_scales(packing, k)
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


def _constraint_columns(act: np.ndarray, keep: np.ndarray, d: int, skip_empty: bool):
    """The mean-rotation constraint columns B (kept dofs, <= r): ``B^T phi = 0`` is the zero
    mean of each rotation component over the particles that have rotational stiffness."""
    n, k = act.shape
    cols = []
    for j in range(rotation_dim(d)):
        rot = act[:, d + j]
        if skip_empty and not rot.any():
            continue
        col = np.zeros((n, k))
        col[:, d + j] = rot / max(rot.sum(), 1)
        cols.append(col.ravel()[keep])
    return np.stack(cols, axis=1) if cols else None


def _reduce(sys_: _System, packing, free: bool, mean_rotation: bool):
    """Active dofs, pinned dofs and the constraint columns (mean rotation).

    Every threshold is relative to the system's own scale (:func:`_dimensionless_rows`): a
    dof is active when its row of |K| exceeds ``_INACTIVE`` times the largest row, and an
    inactive dof whose strain coupling exceeds ``_LOOSE`` times the stiffness scale is a
    loaded mechanism (an exactly zero K with round-off couplings is not)."""
    d, k, n = packing.dim, sys_.k, packing.num_particles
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
    B = _constraint_columns(act, keep, d, True) if free and mean_rotation else None
    return keep, pinned, B, int(ncomp), int((~active).sum())


# --------------------------------------------------------------------------- solve


def _backward_error(A, Z, rhs, anorm: float) -> float:
    """Normwise backward error ``|A Z - rhs| / (|A| |Z| + |rhs|)`` (1-norms, worst column)."""
    res = np.abs(A @ Z - rhs).sum(axis=0)
    den = anorm * np.abs(Z).sum(axis=0) + np.abs(rhs).sum(axis=0)
    ok = den > 0
    return float(np.max(res[ok] / den[ok])) if ok.any() else 0.0


@functools.lru_cache(maxsize=8)
def _solver():
    """The discrete method's direct solver with SuperLU's own supernode settings: on the cell
    problem of 1e5 disks they factor faster than the discrete solve's relax = panel = 20
    (benchmarks/homogenize.py, same run: free rotations 8.1 s vs 9.5 s, held 3.1 s vs 4.3 s)."""
    return DirectSolver(relax=None, panel_size=None)


def _block_order(packing, keep: np.ndarray, k: int) -> np.ndarray:
    """A fill-reducing order of the kept dofs, particle block by particle block.

    SuperLU's minimum degree (``MMD_AT_PLUS_A``) is run on the particle contact graph (N x N,
    a diagonally dominant stand-in with the graph's pattern) and expanded to each particle's
    dofs: less fill and a faster factorization than ordering the scalar matrix (2D, free
    rotations: 14.3 M instead of 16.1 M factor entries and 1.3 s instead of 2.0 s for 2e4
    disks; 87 M instead of 91 M and 10 s instead of 13 s for 1e5 disks, ordering included).
    The particle order depends on the contacts only: it is cached with the cell's patterns
    (a repeat or a sweep of the law orders once; 0.7 s at 1e5 disks)."""
    porder = _cached_particle_order(_pattern_key(packing))
    dof = (porder[:, None] * k + np.arange(k)).ravel()
    pos = np.full(len(keep), -1, dtype=np.int64)
    pos[np.nonzero(keep)[0]] = np.arange(int(keep.sum()))
    o = pos[dof]
    return o[o >= 0]


@functools.lru_cache(maxsize=4)
def _cached_particle_order(key: ByKey) -> np.ndarray:
    """(N,) the particles in SuperLU's minimum-degree order of the contact graph."""
    packing = key.value
    n = packing.num_particles
    con = np.asarray(packing.contacts)
    con = con[con[:, 0] != con[:, 1]]
    deg = np.bincount(con.ravel(), minlength=n).astype(float)
    G = sp.coo_matrix((np.ones(len(con)), (con[:, 0], con[:, 1])), shape=(n, n))
    G = (G + G.T + sp.diags(deg + 1.0)).tocsc()
    lu = spla.splu(
        G, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options={"SymmetricMode": True}
    )
    order = np.argsort(lu.perm_c)
    order.flags.writeable = False
    return order


def _singular(exc=None) -> SingularSystemError:
    why = f" ({exc})" if exc is not None else ""
    return SingularSystemError(
        f"the fluctuation stiffness is singular{why}: a floppy cluster or mechanism, "
        "e.g. a particle with too few contacts or a network below isostaticity (a square "
        "lattice without tangential springs)",
        kind="mechanism",
    )


def factor_solve(Kr: sp.csr_matrix, rhs: np.ndarray, B: np.ndarray | None, order: np.ndarray):
    """Solve ``Kr Z = rhs`` (with the constraint ``B^T Z = 0`` if B is given) with the
    discrete method's direct solver (SuperLU, symmetric mode) in the fill-reducing ``order``
    (a permutation of Kr's rows). The constraint is taken by its Schur complement: with
    ``W = Kr^-1 B``, ``Z = Kr^-1 rhs - W (B^T W)^-1 B^T Kr^-1 rhs`` (one factor, d^2 + r
    right-hand sides). Returns ``(Z, info)``."""
    t0 = time.perf_counter()
    slv = _solver()
    A = sp.csc_matrix(Kr[order][:, order])
    cols = rhs if B is None else np.concatenate([rhs, B], axis=1)
    b = cols[order]
    try:
        fact = slv.factor(A, preordered=True)
    except RuntimeError as exc:  # SuperLU: "Factor is exactly singular"
        raise _singular(exc) from exc
    t1 = time.perf_counter()
    Y, _ = slv.solve_factored(fact, b)
    t2 = time.perf_counter()
    rel = _backward_error(A, Y, b, spla.norm(A, 1))
    if not np.all(np.isfinite(Y)) or rel > _MAX_BACKWARD:
        raise SingularSystemError(
            f"the fluctuation stiffness is (nearly) singular: relative residual {rel:.2g}",
            kind="mechanism",
        )
    Z = np.empty_like(Y)
    Z[order] = Y
    if B is not None:
        nr = rhs.shape[1]
        Z0, W = Z[:, :nr], Z[:, nr:]
        Z = Z0 - W @ np.linalg.solve(B.T @ W, B.T @ Z0)
    info = {"factor_s": t1 - t0, "solve_s": t2 - t1, "residual": rel, "nnz_lu": fact.nnz}
    return Z, info


def relax(sys_: _System, packing, free: bool, mean_rotation: bool, rep=None):
    """Reduce, order, factor and solve the cell system: ``(Z, keep, pinned, B, ncomp,
    dropped, info)`` with Z (kept dofs, d^2) the (negated) fluctuation of each unit E."""
    d = packing.dim
    t1 = time.perf_counter()
    keep, pinned, B, ncomp, dropped = _reduce(sys_, packing, free, mean_rotation)
    Kr, Xr = sys_.K[keep][:, keep], sys_.Xi[keep]
    t2 = time.perf_counter()
    info = {"reduce_s": t2 - t1, "nnz": int(Kr.nnz)}
    if Kr.shape[0]:
        if rep is not None:
            rep.phase("order")
        order = _block_order(packing, keep, sys_.k)
        t3 = time.perf_counter()
        if rep is not None:
            rep.phase(f"factor and solve ({Kr.shape[0]} unknowns)")
        Z, more = factor_solve(Kr, Xr, B, order)
        info.update(order_s=t3 - t2, **more)
    else:
        Z = np.zeros((0, d * d))
        info.update(order_s=0.0, factor_s=0.0, solve_s=0.0, residual=0.0, nnz_lu=0)
    return Z, Xr, keep, pinned, B, ncomp, dropped, info
