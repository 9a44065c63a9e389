"""The global stiffness matrix of the discrete method (Chang & Liao 1990, eqns 7-10).

The stiffness matrix is the Hessian of the strain energy ``W`` (:mod:`jaxgran.energy`)
with respect to the flat dof vector ``q`` (length ``N (d + r)``, particle by particle as in
:mod:`jaxgran.conventions`). Eqns 9-10 are ``F = K q`` written out; here they are not
written out at all: every contact contributes the block ``K_c = D_c^T S_c D_c + L^T Kg_c L``
(:func:`jaxgran.operators.pair_blocks`; ``2k x 2k``, ``k = d + r``: 6x6 in 2D, 12x12 in 3D)
over the dofs ``[u_a, omega_a, u_b, omega_b]`` of its two particles, ``S_c`` the contact
stiffness of any :class:`jaxgran.law.ContactLaw` (the Hessian of its energy) and ``Kg_c`` the
geometric stiffness of a :class:`jaxgran.law.Prestressed` law.

Three routes to ``K``:

* :func:`assemble` (sparse, the production route): the per-contact blocks
  (:func:`contact_blocks`) are computed by one jitted function and summed into
  the data array of a scipy CSR matrix whose structure (a :class:`StiffnessPattern`) is
  computed once per packing by :func:`stiffness_pattern` and reused when only the spring
  constants change (:func:`assemble_bsr`: the same matrix in BSR form);
* :func:`dense_stiffness` (dense, for small packings and cross-checks): ``jax.hessian`` of
  :func:`jaxgran.energy.strain_energy` over the flat dof vector;
* :func:`stiffness_matvec` (matrix-free): ``q -> K q`` as a Hessian-vector product
  ``jax.jvp(jax.grad(W))``.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import connected_components

from ..conventions import dofs_per_particle, float64
from ..energy import strain_energy
from ..errors import ContactLawError, OptionError
from ..kinematics import split_dofs
from ..law import ContactLaw, per_contact
from ..operators import pair_blocks, pair_operator, tangent
from ..packing import Packing
from .ordering import nested_dissection

__all__ = [
    "BlockPattern",
    "StiffnessPattern",
    "assemble",
    "assemble_bsr",
    "block_pattern",
    "contact_blocks",
    "dense_stiffness",
    "stiffness_diagonal",
    "stiffness_matvec",
    "stiffness_pattern",
]


# --------------------------------------------------------------------------- pattern


class _PatternSize:
    """What both patterns know of their packing: sizes and a fit check (fields
    ``num_particles``, ``dim``, ``num_contacts``, ``contacts``)."""

    num_particles: int
    dim: int
    num_contacts: int
    contacts: np.ndarray

    @property
    def dofs_per_particle(self) -> int:
        return dofs_per_particle(self.dim)

    @property
    def size(self) -> int:
        """n = N (d + r), the number of unknowns."""
        return self.num_particles * self.dofs_per_particle

    def matches(self, packing: Packing) -> bool:
        """Whether this pattern was computed for a packing with these particles and contacts."""
        return (
            packing.num_particles == self.num_particles
            and packing.dim == self.dim
            and packing.num_contacts == self.num_contacts
            and np.array_equal(np.asarray(packing.contacts), self.contacts)
        )


@dataclasses.dataclass(frozen=True, eq=False)
class StiffnessPattern(_PatternSize):
    """The sparsity structure of a packing's stiffness matrix, computed once per packing.

    ``n = N k`` unknowns (``k = d + r``), ``nnz = k^2 (N + 2 M)`` stored entries (a particle's
    diagonal block and the two off-diagonal blocks of every contact; the diagonal block of a
    rattler is stored too, as explicit zeros).

    Fields:
        num_particles: N. dim: d. num_contacts: M.
        indptr: (n + 1,) CSR row pointers. indices: (nnz,) CSR column indices (sorted in
            each row). Both int32 when nnz fits, else int64.
        positions: (M, 2k, 2k) for each entry of each contact block (dof order
            ``[u_a, omega_a, u_b, omega_b]``), its position in the CSR ``data`` array.
        diagonal_positions: (n,) position in ``data`` of the diagonal entry of each dof, in
            the natural dof order (particle by particle).
        contacts: (M, 2) a copy of the packing's contacts (to check a pattern fits).
        particle_order: (N,) the particle of each block row (``arange(N)`` for the natural
            order).
        tree: for a nested-dissection pattern, ``(node, depth)``: the dissection-tree node
            (heap id) of each block row and the tree depth (for tree-based factorizations).
    """

    num_particles: int
    dim: int
    num_contacts: int
    indptr: np.ndarray
    indices: np.ndarray
    positions: np.ndarray
    diagonal_positions: np.ndarray
    contacts: np.ndarray
    particle_order: np.ndarray
    tree: tuple[np.ndarray, int] | None = None

    @property
    def dof_order(self) -> np.ndarray:
        """(n,) the natural dof index of each row: ``K_pattern = K[dof_order][:, dof_order]``."""
        k = self.dofs_per_particle
        return (self.particle_order[:, None] * k + np.arange(k)).reshape(-1)

    @property
    def is_natural(self) -> bool:
        return bool(np.array_equal(self.particle_order, np.arange(self.num_particles)))

    @property
    def nnz(self) -> int:
        return int(self.indices.shape[0])

    def row_indices(self) -> np.ndarray:
        """(nnz,) the row (in the pattern's order) of each entry of ``data``."""
        return np.repeat(np.arange(self.size, dtype=self.indices.dtype), np.diff(self.indptr))

    def block_edges(self) -> np.ndarray:
        """(M, 2) the contacts in block-row numbering (the pattern's order)."""
        new = np.empty(self.num_particles, dtype=np.int64)
        new[self.particle_order] = np.arange(self.num_particles)
        return new[self.contacts]

    def components(self) -> tuple[int, np.ndarray]:
        """Connected components of the contact graph: ``(count, labels (N,))``."""
        N, M = self.num_particles, self.num_contacts
        a, b = self.contacts[:, 0], self.contacts[:, 1]
        graph = sp.csr_matrix((np.ones(M, dtype=np.int8), (a, b)), shape=(N, N))
        return connected_components(graph, directed=False)


def _scalar_csr(N: int, k: int, brow, bcol, bptr, deg):
    """The scalar CSR of a block structure (sorted blocks ``(brow, bcol)``, block-row
    pointers ``bptr``, blocks per row ``deg``): ``(indptr, indices, base, row_len)``, base
    (nblocks,) the data position of each block's (0, 0) entry, row_len (N,) the entries in
    each scalar row of a block row."""
    nblocks = int(bptr[-1])
    nnz = nblocks * k * k
    idx_t = np.int32 if nnz < np.iinfo(np.int32).max else np.int64
    row_len = (deg * k).astype(idx_t)
    indptr = np.zeros(N * k + 1, dtype=np.int64)
    np.cumsum(np.repeat(row_len, k), out=indptr[1:])
    # block position p -> position of its (0, 0) entry in data
    p = np.arange(nblocks, dtype=np.int64)
    base = (k * k * bptr[brow] + k * (p - bptr[brow])).astype(idx_t)  # (nblocks,)
    ar = np.arange(k, dtype=idx_t)
    # entry (alpha, beta) of block p sits at base[p] + alpha * row_len[brow[p]] + beta
    # and has column bcol[p] k + beta
    pos_blocks = (
        base[:, None, None] + ar[None, :, None] * row_len[brow][:, None, None] + ar[None, None, :]
    )  # (nblocks, k, k)
    indices = np.empty(nnz, dtype=idx_t)
    cols = bcol.astype(idx_t)[:, None] * k + ar[None, :]  # (nblocks, k)
    indices[pos_blocks] = cols[:, None, :]
    return indptr.astype(idx_t), indices, base, row_len


def stiffness_pattern(packing: Packing, *, ordering=None, leaf_size: int = 8) -> StiffnessPattern:
    """Compute the CSR structure of the packing's stiffness matrix (numpy only, O(M log M)).

    Args:
        packing: the packing (only its particle count, dimension and contacts are used).
        ordering: ``None`` (natural order: row ``i k + alpha`` is dof ``alpha`` of particle
            ``i``), ``"nested_dissection"`` (a fill-reducing order for sparse factorization,
            :func:`jaxgran.discrete.ordering.nested_dissection`), or an (N,) permutation of
            the particles. With an ordering, the matrix that :func:`assemble` returns is
            ``K[dof_order][:, dof_order]`` (see :attr:`StiffnessPattern.dof_order`).
        leaf_size: particles in a leaf of the nested dissection.

    Block level first: block row ``I`` holds the diagonal block and one block for each
    neighbor of particle ``I``, in increasing column order. Scalar row ``I k + alpha`` then
    holds ``deg(I) k`` entries (``deg`` counting the diagonal block), and the entry
    ``(alpha, beta)`` of the block at block position ``p`` of row ``I`` sits at
    ``k^2 bptr[I] + alpha k deg(I) + k (p - bptr[I]) + beta``.
    """
    N, M, d = packing.num_particles, packing.num_contacts, packing.dim
    k = dofs_per_particle(d)
    con = np.asarray(packing.contacts, dtype=np.int64).reshape(M, 2)
    tree = None
    if ordering is None:
        porder = np.arange(N)
    elif isinstance(ordering, str):
        if ordering != "nested_dissection":
            raise OptionError(f"unknown ordering {ordering!r}: use None or 'nested_dissection'")
        porder, pnode, depth = nested_dissection(
            np.asarray(packing.positions), con, leaf_size, return_tree=True
        )
        tree = (pnode[porder], int(depth))
    else:
        porder = np.asarray(ordering, dtype=np.int64)
        if porder.shape != (N,) or not np.array_equal(np.sort(porder), np.arange(N)):
            raise OptionError(f"ordering must be a permutation of the {N} particles")
    new = np.empty(N, dtype=np.int64)
    new[porder] = np.arange(N)  # new index of each particle
    cnew = new[con]
    a, b = cnew[:, 0], cnew[:, 1]
    # block CSR: rows I, sorted columns J; keys I*N + J sorted
    rows = np.concatenate([np.arange(N), a, b])
    cols = np.concatenate([np.arange(N), b, a])
    keys = rows * N + cols
    order = np.argsort(keys, kind="stable")
    skeys = keys[order]
    brow, bcol = skeys // N, skeys % N
    deg = np.bincount(brow, minlength=N)  # blocks per block row (incl. diagonal)
    bptr = np.zeros(N + 1, dtype=np.int64)
    np.cumsum(deg, out=bptr[1:])
    indptr, indices, base, row_len = _scalar_csr(N, k, brow, bcol, bptr, deg)
    idx_t = indices.dtype
    ar = np.arange(k, dtype=idx_t)

    # block position of each (row, col) key of the unsorted list
    inv = np.empty_like(order)
    inv[order] = np.arange(len(order))
    p_diag = inv[:N]
    # contact quadrants (a,a), (a,b), (b,a), (b,b): (M, 2, 2) block positions
    quad = np.stack([p_diag[a], inv[N : N + M], inv[N + M :], p_diag[b]], 1).reshape(M, 2, 2)
    rl = row_len[cnew]  # (M, 2) row length of the row particle of each quadrant
    positions = (
        base[quad][:, :, None, :, None]
        + ar[None, None, :, None, None] * rl[:, :, None, None, None]
        + ar[None, None, None, None, :]
    ).reshape(M, 2 * k, 2 * k)
    # diagonal positions in the natural dof order (particle i is block row new[i])
    diag_pos = (base[p_diag][new][:, None] + ar[None, :] * (row_len[new] + 1)[:, None]).reshape(-1)
    return StiffnessPattern(
        num_particles=N,
        dim=d,
        num_contacts=M,
        indptr=indptr,
        indices=indices,
        positions=positions,
        diagonal_positions=diag_pos,
        contacts=con.copy(),
        particle_order=porder,
        tree=tree,
    )


@dataclasses.dataclass(frozen=True, eq=False)
class BlockPattern(_PatternSize):
    """The block (BSR) structure of a packing's stiffness matrix, natural particle order.

    One ``(k, k)`` block (``k = d + r``) for each particle's diagonal and for each ordered
    pair of contacting particles: ``N + 2 M`` blocks, ``k^2`` times fewer indices than the
    scalar CSR of :class:`StiffnessPattern`, which is what block solvers (pyamg's
    smoothed aggregation with rigid-body modes) work on directly.

    Fields:
        num_particles: N. dim: d. num_contacts: M.
        indptr: (N + 1,) block-row pointers. indices: (N + 2M,) block columns, sorted in
            each block row.
        diagonal: (N,) block position of particle ``i``'s diagonal block.
        off_ab, off_ba: (M,) block positions of contact ``c``'s blocks ``(a, b)`` and
            ``(b, a)`` (each appears once: contacts are unique pairs).
        contacts: (M, 2) a copy of the packing's contacts (to check a pattern fits).
    """

    num_particles: int
    dim: int
    num_contacts: int
    indptr: np.ndarray
    indices: np.ndarray
    diagonal: np.ndarray
    off_ab: np.ndarray
    off_ba: np.ndarray
    contacts: np.ndarray

    @property
    def num_blocks(self) -> int:
        return int(self.indices.shape[0])

    def block_rows(self) -> np.ndarray:
        """(N + 2M,) the block row (particle) of each block."""
        return np.repeat(
            np.arange(self.num_particles, dtype=self.indices.dtype), np.diff(self.indptr)
        )


def block_pattern(packing: Packing) -> BlockPattern:
    """The BSR structure of the packing's stiffness matrix (numpy only, O(M log M)).

    Block row ``I`` holds particle ``I``'s diagonal block and one block for each neighbor,
    in increasing column order (the block skeleton of :func:`stiffness_pattern` in the
    natural order)."""
    N, M, d = packing.num_particles, packing.num_contacts, packing.dim
    con = np.asarray(packing.contacts, dtype=np.int64).reshape(M, 2)
    a, b = con[:, 0], con[:, 1]
    rows = np.concatenate([np.arange(N), a, b])
    cols = np.concatenate([np.arange(N), b, a])
    order = np.argsort(rows * N + cols, kind="stable")
    idx_t = np.int32 if N + 2 * M < np.iinfo(np.int32).max else np.int64
    indptr = np.zeros(N + 1, dtype=np.int64)
    np.cumsum(np.bincount(rows, minlength=N), out=indptr[1:])
    inv = np.empty_like(order)
    inv[order] = np.arange(len(order))
    return BlockPattern(
        num_particles=N,
        dim=d,
        num_contacts=M,
        indptr=indptr,
        indices=cols[order].astype(idx_t),
        diagonal=inv[:N],
        off_ab=inv[N : N + M],
        off_ba=inv[N + M :],
        contacts=con.copy(),
    )


# --------------------------------------------------------------------------- blocks


def _blocks_impl(packing, law: ContactLaw):
    """``D_c^T S_c D_c (+ L^T Kg_c L)`` of every contact (M, 2k, 2k), exactly symmetric."""
    S, Kg = tangent(law, packing)
    H = pair_blocks(pair_operator(packing.r_ac, packing.r_bc), S, Kg)
    return 0.5 * (H + jnp.swapaxes(H, 1, 2))


_blocks_jit = jax.jit(_blocks_impl)


def _as_float64(v):
    v = jnp.asarray(v)
    return v.astype(jnp.float64) if jnp.issubdtype(v.dtype, jnp.floating) else v


def _law_arrays(law: ContactLaw, num_contacts: int) -> ContactLaw:
    """The law with every float parameter in float64 and every scalar broadcast to (M,), so
    that jitted functions compile once per packing shape, whether the parameters are
    scalars or per-contact arrays."""
    return per_contact(jax.tree_util.tree_map(_as_float64, law), num_contacts)


def _check_law(law, num_contacts: int) -> None:
    if not isinstance(law, ContactLaw):
        raise ContactLawError(
            f"law must be a jaxgran.law.ContactLaw (e.g. LinearContactLaw), got "
            f"{type(law).__name__}"
        )
    law.check_size(num_contacts)


@float64
def contact_blocks(packing: Packing, law: ContactLaw) -> np.ndarray:
    """Per-contact stiffness blocks, (M, 2k, 2k) numpy float64 (``k = d + r``).

    Block ``c`` is ``D_c^T S_c D_c + L^T Kg_c L`` over ``[u_a, omega_a, u_b, omega_b]``
    (:func:`jaxgran.operators.pair_blocks`): ``S_c`` the Hessian of the law's energy over
    ``(delta, theta)`` (eqns 3-6 for the linear law), ``D_c`` the pair kinematics (eqns 1-2)
    and, when the law is :class:`~jaxgran.law.Prestressed`, the geometric stiffness of the
    carried forces; eqns 9-10 restricted to one contact. Any
    :class:`~jaxgran.law.ContactLaw`. Jitted once per (packing shape, law structure)."""
    _check_law(law, packing.num_contacts)
    k = dofs_per_particle(packing.dim)
    if packing.num_contacts == 0:
        return np.zeros((0, 2 * k, 2 * k))
    return np.asarray(_blocks_jit(packing, _law_arrays(law, packing.num_contacts)))


def _check_pattern(pattern: StiffnessPattern | BlockPattern, packing: Packing) -> None:
    if (
        pattern.num_particles != packing.num_particles
        or pattern.dim != packing.dim
        or pattern.num_contacts != packing.num_contacts
    ):
        what, make = (
            ("block", "block_pattern")
            if isinstance(pattern, BlockPattern)
            else ("stiffness", "stiffness_pattern")
        )
        raise ValueError(
            f"{what} pattern is for {pattern.num_particles} particles and "
            f"{pattern.num_contacts} contacts in {pattern.dim}D; the packing has "
            f"{packing.num_particles} particles and {packing.num_contacts} contacts in "
            f"{packing.dim}D: compute a new one with {make}(packing)"
        )


@float64
def assemble(
    pattern: StiffnessPattern,
    packing: Packing,
    law: ContactLaw,
    *,
    blocks: np.ndarray | None = None,
) -> sp.csr_matrix:
    """The global stiffness matrix K (n, n), n = N (d + r), as a scipy CSR matrix (eqns 9-10).

    One jitted block computation (:func:`contact_blocks`) and one ``np.bincount`` into the
    CSR data array of ``pattern`` (from :func:`stiffness_pattern`; reuse it as long as the
    particles and contacts do not change). ``blocks`` (M, 2k, 2k) may be passed if already
    computed. K is exactly symmetric (each block is symmetrized). Rows and columns are in the
    pattern's order (the natural dof order unless the pattern was made with an ordering)."""
    _check_pattern(pattern, packing)
    if blocks is None:
        blocks = contact_blocks(packing, law)
    data = np.bincount(
        pattern.positions.reshape(-1), weights=blocks.reshape(-1), minlength=pattern.nnz
    )
    n = pattern.size
    return sp.csr_matrix((data, pattern.indices, pattern.indptr), shape=(n, n))


@float64
def assemble_bsr(
    pattern: BlockPattern,
    packing: Packing,
    law: ContactLaw,
    *,
    blocks: np.ndarray | None = None,
    own: np.ndarray | None = None,
) -> sp.bsr_matrix:
    """The global stiffness matrix K (n, n) as a scipy BSR matrix with ``(k, k)`` blocks,
    natural dof order (eqns 9-10); the same matrix as :func:`assemble` entry for entry.

    A contact's off-diagonal quadrants go to their own blocks unsummed (contacts are unique
    pairs); only the diagonal blocks are sums (:func:`particle_blocks`). ``blocks``
    (M, 2k, 2k) and ``own`` (N, k, k), the particles' blocks of these contact blocks, may
    be passed if already computed."""
    _check_pattern(pattern, packing)
    if blocks is None:
        blocks = contact_blocks(packing, law)
    N = packing.num_particles
    k = dofs_per_particle(packing.dim)
    data = np.empty((pattern.num_blocks, k, k))
    data[pattern.off_ab] = blocks[:, :k, k:]
    data[pattern.off_ba] = blocks[:, k:, :k]
    data[pattern.diagonal] = particle_blocks(packing, blocks) if own is None else own
    n = N * k
    return sp.bsr_matrix((data, pattern.indices, pattern.indptr), shape=(n, n))


def particle_blocks(packing: Packing, blocks: np.ndarray) -> np.ndarray:
    """(N, k, k) each particle's own block of K (eqns 9-10): the sum over its contacts of
    the ``a-a`` or ``b-b`` quadrant of the contact blocks (M, 2k, 2k), one ``np.bincount``
    a side (the diagonal blocks of :func:`assemble_bsr`; their diagonals are
    :func:`stiffness_diagonal`'s, to round-off)."""
    N, k = packing.num_particles, dofs_per_particle(packing.dim)
    kk = k * k
    con = np.asarray(packing.contacts)
    ent = np.arange(kk)
    own = np.zeros(N * kk)
    for side, sl in ((0, slice(0, k)), (1, slice(k, 2 * k))):
        own += np.bincount(
            (con[:, side, None] * kk + ent).reshape(-1),
            weights=np.ascontiguousarray(blocks[:, sl, sl]).reshape(-1),
            minlength=N * kk,
        )
    return own.reshape(N, k, k)


@float64
def stiffness_diagonal(
    packing: Packing, law: ContactLaw, *, blocks: np.ndarray | None = None
) -> np.ndarray:
    """The diagonal of K, (N (d + r),), summed from the contact blocks (no assembly)."""
    N, k = packing.num_particles, dofs_per_particle(packing.dim)
    if blocks is None:
        blocks = contact_blocks(packing, law)
    diag = np.diagonal(blocks, axis1=1, axis2=2)  # (M, 2k)
    con = np.asarray(packing.contacts)
    dof = (con[:, :, None] * k + np.arange(k)).reshape(-1, 2 * k)
    return np.bincount(dof.reshape(-1), weights=diag.reshape(-1), minlength=N * k)


# --------------------------------------------------------------------------- dense & matrix-free


def _flat_energy(packing: Packing, law: ContactLaw):
    d = packing.dim

    def W(q):
        u, omega = split_dofs(q, d)
        return strain_energy(packing, law, u, omega)

    return W


def _dense_impl(packing: Packing, law: ContactLaw) -> jax.Array:
    n = packing.num_particles * dofs_per_particle(packing.dim)
    q0 = jnp.zeros(n, dtype=packing.positions.dtype)
    return jax.hessian(_flat_energy(packing, law))(q0)


_dense_jit = jax.jit(_dense_impl)


@float64
def dense_stiffness(packing: Packing, law: ContactLaw) -> np.ndarray:
    """K (n, n) as ``jax.hessian`` of :func:`jaxgran.energy.strain_energy` over the flat dof
    vector (jitted). O(n^2) memory and O(n^2 M) work: for small packings and cross-checks."""
    _check_law(law, packing.num_contacts)
    return np.asarray(_dense_jit(packing, _law_arrays(law, packing.num_contacts)))


@float64
def stiffness_matvec(packing: Packing, law: ContactLaw):
    """A function ``q -> K q`` (flat (n,) to (n,)) as the Hessian-vector product
    ``jax.jvp(jax.grad(W), (q0,), (q,))`` (W quadratic, so exact at any q0).

    Pure JAX: usable inside ``jit``, ``vmap``, ``grad``, and as the operator of
    :func:`jaxgran.discrete.differentiable_cg` (gradients flow to the packing and law it closes
    over). Call it with float64 arrays (inside ``jax.enable_x64(True)`` or with
    ``jax_enable_x64`` set) to keep float64."""
    _check_law(law, packing.num_contacts)
    grad_W = jax.grad(_flat_energy(packing, law))

    def matvec(q):
        q = jnp.asarray(q)
        return jax.jvp(grad_W, (jnp.zeros_like(q),), (q,))[1]

    return matvec
