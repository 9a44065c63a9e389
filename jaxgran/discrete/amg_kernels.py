"""Compiled (numba) block Gauss-Seidel smoother, in threads, and BSR products for the AMG
V-cycle of :class:`jaxgran.discrete.amg.AMGSolver` (``smoother="compiled"``). Optional:
needs the ``fast`` extra (numba); use it only where :func:`available` says numba imports.

Shapes: a level's matrix is BSR with ``nb`` block rows of ``(k, k)`` blocks (k = 3 in 2D,
6 in 3D). The update of a block row is pyamg's block Gauss-Seidel's,
``x_i += D_i^+ (b_i - sum_j A_ij x_j)`` (``D_i^+``: the pseudo-inverted diagonal block, from
pyamg's ``get_block_diag``). The rows are visited in one fixed order (:func:`sweep_order`,
set up once a level): the block rows are cut into ``parts`` ranges of about equal stored
blocks; a row coupled (by a stored block, either way round) to another part's row is a
*boundary* row, the others are *interior*. The sweep first runs the interior rows of every
part in their natural order, the parts at once (they are uncoupled: an interior row reads
only its own part's rows, and no boundary row changes meanwhile); then the boundary rows
by colours (a greedy colouring of their graph), each colour's rows at once. The forward
sweep is that order, the backward sweep the exact reverse: its adjoint, so a V-cycle with
one before and one after the coarse correction stays symmetric (CG needs that). Interior
rows are swept as pyamg sweeps all of them (natural order, cache-friendly); a level under
``min_rows`` block rows is one part (pure lexicographic Gauss-Seidel, one thread).

Two ways to run the parts on two cores (``mode``): ``"prange"`` (numba's
``parallel=True``: one call a sweep, numba's threading layer runs the parts of each phase)
and ``"threads"`` (a ``nogil`` kernel called for each phase on each part, all parts but
the first in worker threads: one Python-level barrier a phase). The products
(:class:`BSRProduct`) always use ``prange``. ``benchmarks/README.md`` (issue 15,
item 1, third pass) has the measured cost of each, and of the dropped first design
(every row multicoloured: twice as slow a sweep at 1e5 spheres). Compiled with
``cache=True``, no fastmath.
"""

from __future__ import annotations

import functools
import types
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import scipy.sparse as sp

from ..runtime import numba_available as available

__all__ = ["BSRProduct", "BlockGS", "available", "colouring", "install", "sweep_order"]

#: levels with fewer block rows than this are swept in one thread (no parallel start-up)
PARALLEL_MIN_ROWS = 4000
#: ``AMGSolver(smoother="auto")`` takes the compiled path from this many fine-level block
#: rows: numba's cache load and threading start-up (~0.7 s, once a process) is then below
#: the gain of the first solve (0.5 s at 29,765 spheres, 1.2 s at 1e5 disks, loaded)
AUTO_MIN_ROWS = 50_000
#: levels whose boundary rows are more than this fraction of their rows are swept in one
#: thread (the coarse levels: many colours of few rows each)
MAX_BOUNDARY = 0.1
#: the two ways of using the threads (module docstring)
MODES = ("prange", "threads")
#: the loop the kernels split over threads; each build binds its own (:func:`_variant`)
prange = range


def _greedy(indptr, indices, colour, mark):  # pragma: no cover (compiled)
    """Colour rows 0..nb-1 in order with the smallest colour none of its coloured
    neighbours has; ``colour`` starts at -1, ``mark`` (nb + 1,) at -1."""
    nb = indptr.shape[0] - 1
    for i in range(nb):
        for p in range(indptr[i], indptr[i + 1]):
            c = colour[indices[p]]
            if c >= 0:
                mark[c] = i
        c = 0
        while mark[c] == i:
            c += 1
        colour[i] = c


def _sweep(
    indptr, indices, data, dinv, x, b, rows, cut, q0, q1, backward, s0, s1, kt
):  # pragma: no cover
    """Phases q0..q1-1 (backward: phase ``nq - 1 - q``, each part's rows reversed) of the
    order ``rows``; part s of phase q is ``rows[cut[q, s]:cut[q, s + 1]]``, parts s0..s1-1
    are done here (``prange``: at once where compiled with ``parallel=True``). x, b (nb, k),
    data (nnzb, k, k), dinv (nb, k, k); kt: a tuple of length k (its type carries k: the
    block loops compile to constant trip counts)."""
    nq = cut.shape[0]
    k = len(kt)
    for qq in range(q0, q1):
        q = nq - 1 - qq if backward else qq
        for s in prange(s0, s1):
            r = np.empty(k)
            lo, hi = cut[q, s], cut[q, s + 1]
            for tt in range(hi - lo):
                i = rows[hi - 1 - tt] if backward else rows[lo + tt]
                for a in range(k):
                    r[a] = b[i, a]
                for p in range(indptr[i], indptr[i + 1]):
                    j = indices[p]
                    for a in range(k):
                        acc = 0.0
                        for e in range(k):
                            acc += data[p, a, e] * x[j, e]
                        r[a] -= acc
                for a in range(k):
                    acc = 0.0
                    for e in range(k):
                        acc += dinv[i, a, e] * r[e]
                    x[i, a] += acc


def _matvec(indptr, indices, data, x, y, s0, s1, ns, brt, bct):  # pragma: no cover (compiled)
    """y = A x for the block rows of chunks s0..s1-1 of ``ns``; data (nnzb, br, bc),
    x (nbc, bc), y (nb, br); brt, bct: tuples of lengths br, bc (as ``kt`` of _sweep)."""
    nb = indptr.shape[0] - 1
    br, bc = len(brt), len(bct)
    for s in prange(s0, s1):
        for i in range(nb * s // ns, nb * (s + 1) // ns):
            for a in range(br):
                y[i, a] = 0.0
            for p in range(indptr[i], indptr[i + 1]):
                j = indices[p]
                for a in range(br):
                    acc = 0.0
                    for e in range(bc):
                        acc += data[p, a, e] * x[j, e]
                    y[i, a] += acc


@functools.cache
def _kernels(parallel: bool):
    """(greedy colouring, sweep, matvec) compiled (or loaded from numba's cache) on first
    use; ``parallel``: the sweep and matvec with ``parallel=True`` (prange over threads)."""
    import numba

    opts = dict(cache=True, nogil=True, fastmath=False, error_model="numpy")
    jit = numba.njit(parallel=parallel, **opts)
    sweep, matvec = (_variant(f, parallel, numba.prange) for f in (_sweep, _matvec))
    return numba.njit(**opts)(_greedy), jit(sweep), jit(matvec)


def _variant(fn, parallel: bool, prange):
    """A copy of fn with ``prange`` bound to numba's (parallel) or to ``range`` (serial),
    the parallel copy named ``<name>_parallel``: numba's cache keys a compiled function by
    its name and signature, not by ``parallel=``, so two builds of one name would load each
    other's cached machine code (this module imports no numba until a kernel is needed)."""
    name = fn.__name__ + ("_parallel" if parallel else "")
    code = fn.__code__.replace(co_name=name, co_qualname=name)
    out = types.FunctionType(code, {**fn.__globals__, "prange": prange if parallel else range})
    out.__qualname__ = name
    return out


def _graph(A: sp.bsr_matrix) -> sp.csr_matrix:
    """The block graph of A, made symmetric (nb, nb) CSR."""
    nb = A.shape[0] // A.blocksize[0]
    G = sp.csr_matrix((np.ones(len(A.indices)), A.indices, A.indptr), shape=(nb, nb))
    return (G + G.T).tocsr()


def colouring(G: sp.csr_matrix) -> np.ndarray:
    """A greedy colouring of the symmetric graph G (n, n): colour (n,) int64, no two
    coupled rows alike, rows in order each taking the smallest colour free among its
    neighbours."""
    n = G.shape[0]
    colour = np.full(n, -1, dtype=np.int64)
    mark = np.full(n + 1, -1, dtype=np.int64)
    _kernels(False)[0](G.indptr.astype(np.int64), G.indices.astype(np.int64), colour, mark)
    return colour


def sweep_order(A: sp.bsr_matrix, parts: int) -> tuple[np.ndarray, np.ndarray]:
    """The order of a sweep on the BSR matrix A in ``parts`` parts (module docstring):
    ``rows`` (nb,) int64, every block row once, and ``cut`` (phases, parts + 1) int64, part
    s of phase q being ``rows[cut[q, s]:cut[q, s + 1]]``. Phase 0: each part's interior
    rows in natural order; phase c + 1: the boundary rows of colour c, cut into ``parts``
    pieces of about equal size. One part: ``rows = arange(nb)``, one phase."""
    G = _graph(A)
    nb = G.shape[0]
    if parts == 1:
        return np.arange(nb, dtype=np.int64), np.array([[0, nb]], dtype=np.int64)
    ptr = G.indptr
    ends = np.searchsorted(ptr, np.linspace(0, ptr[-1], parts + 1)).clip(0, nb)
    ends[0], ends[-1] = 0, nb
    part = np.repeat(np.arange(parts), np.diff(ends))
    src = np.repeat(np.arange(nb), np.diff(ptr))
    boundary = np.zeros(nb, dtype=bool)
    boundary[src[part[src] != part[G.indices]]] = True
    inner = [np.flatnonzero(~boundary[a:b]) + a for a, b in zip(ends[:-1], ends[1:], strict=True)]
    bidx = np.flatnonzero(boundary)
    colour = colouring(G[bidx][:, bidx]) if len(bidx) else np.zeros(0, dtype=np.int64)
    bysort = bidx[np.argsort(colour, kind="stable")]
    sizes = np.bincount(colour, minlength=1) if len(bidx) else np.zeros(0, dtype=np.int64)
    cut = [np.concatenate([[0], np.cumsum([len(r) for r in inner])])]
    start = cut[0][-1]
    for n_c in sizes:
        cut.append(start + (n_c * np.arange(parts + 1)) // parts)
        start += n_c
    rows = np.concatenate([*inner, bysort]).astype(np.int64)
    return rows, np.array(cut, dtype=np.int64)


class BlockGS:
    """One block Gauss-Seidel sweep on the BSR level matrix ``A`` in the order of
    :func:`sweep_order` (module docstring), as pyamg calls a smoother: ``smoother(A, x, b)``
    updates x (n,) in place.

    sweep: ``"forward"`` or ``"backward"`` (the exact reverse order). threads: the parts
    (1: lexicographic, one thread); a level under ``min_rows`` block rows, or whose
    boundary rows are more than ``max_boundary`` of its rows, is one part.
    mode: :data:`MODES`. share: a :class:`BlockGS` of the same matrix whose order and
    inverses this one uses (a level's two smoothers)."""

    def __init__(
        self,
        A,
        sweep="forward",
        threads=2,
        mode="prange",
        share=None,
        min_rows=PARALLEL_MIN_ROWS,
        max_boundary=MAX_BOUNDARY,
    ):
        from pyamg.util.utils import get_block_diag

        self.k = k = A.blocksize[0]
        self.nb = A.shape[0] // k
        self.backward = sweep == "backward"
        self.threads = threads if self.nb >= min_rows else 1
        if share is None:
            self.rows, self.cut = sweep_order(A, self.threads)
            if self.threads > 1 and self.cut[0, -1] < (1.0 - max_boundary) * self.nb:
                self.threads = 1
                self.rows, self.cut = sweep_order(A, 1)
            dinv = np.ascontiguousarray(get_block_diag(A, blocksize=k, inv_flag=True))
            data = np.ascontiguousarray(A.data, dtype=np.float64)
            self.arrays = (A.indptr.astype(np.int64), A.indices.astype(np.int64), data, dinv)
        else:
            self.rows, self.cut, self.arrays = share.rows, share.cut, share.arrays
            self.threads = share.threads
        self.mode = mode
        many = self.threads > 1 and mode == "threads"
        self._ex = ThreadPoolExecutor(self.threads - 1) if many else None

    @property
    def phases(self) -> int:
        """1 (the interiors) + the boundary's colours."""
        return self.cut.shape[0]

    def __call__(self, A, x: np.ndarray, b: np.ndarray) -> None:
        X = x.reshape(self.nb, self.k)
        Bv = np.ascontiguousarray(b, dtype=np.float64).reshape(self.nb, self.k)
        nq, args = self.phases, (*self.arrays, X, Bv, self.rows, self.cut)
        kt, bw, th = (0,) * self.k, self.backward, self.threads
        if th == 1 or self.mode == "prange":
            _kernels(th > 1)[1](*args, 0, nq, bw, 0, th, kt)
        else:
            run = _kernels(False)[1]
            for q in range(nq):
                futs = [
                    self._ex.submit(run, *args, q, q + 1, bw, s, s + 1, kt) for s in range(1, th)
                ]
                run(*args, q, q + 1, bw, 0, 1, kt)
                for f in futs:
                    f.result()
        if not np.shares_memory(X, x):  # pragma: no cover (pyamg's x is contiguous)
            x[:] = X.ravel()


class BSRProduct:
    """``v -> M @ v`` for a BSR matrix M in ``threads`` chunks of block rows (compiled)."""

    def __init__(self, M: sp.bsr_matrix, threads: int = 2):
        self.shape = M.shape
        self.br, self.bc = M.blocksize
        self.arrays = (
            M.indptr.astype(np.int64),
            M.indices.astype(np.int64),
            np.ascontiguousarray(M.data, dtype=np.float64),
        )
        self.threads = threads

    def __call__(self, v: np.ndarray) -> np.ndarray:
        y = np.empty((self.shape[0] // self.br, self.br))
        V = np.ascontiguousarray(v, dtype=np.float64).reshape(-1, self.bc)
        par = self.threads > 1
        tup = (0,) * self.br, (0,) * self.bc
        _kernels(par)[2](*self.arrays, V, y, 0, self.threads, self.threads, *tup)
        return y.ravel()


def install(
    ml,
    threads: int = 2,
    mode: str = "prange",
    min_rows=PARALLEL_MIN_ROWS,
    max_boundary=MAX_BOUNDARY,
) -> list[int]:
    """Replace the pre- and post-smoothers of every BSR level (square blocks) of the pyamg
    hierarchy ``ml`` but the coarsest by :class:`BlockGS` (forward before, backward after,
    one order a level); returns the phases of each level replaced (1: one thread)."""
    out = []
    for L in ml.levels[:-1]:
        A = L.A
        if not (sp.issparse(A) and A.format == "bsr" and A.blocksize[0] == A.blocksize[1]):
            continue
        pre = BlockGS(A, "forward", threads, mode, None, min_rows, max_boundary)
        L.presmoother = pre
        L.postsmoother = BlockGS(A, "backward", threads, mode, share=pre)
        out.append(pre.phases)
    return out
