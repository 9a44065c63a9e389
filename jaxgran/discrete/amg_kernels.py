"""Compiled (numba) multicolour block Gauss-Seidel smoother and BSR products for the AMG
V-cycle of :class:`jaxgran.discrete.amg.AMGSolver` (``smoother="compiled"``). Optional:
needs the ``fast`` extra (numba); use it only where :func:`available` says numba imports.

Shapes: a level's matrix is BSR with ``nb`` block rows of ``(k, k)`` blocks (k = 3 in 2D,
6 in 3D). Setup, once per level (:class:`MulticolourGS`): a greedy colouring of the block
graph (two block rows coupled by a stored block, either way round, get different colours),
the rows sorted by colour, and the (pseudo-)inverted diagonal blocks (pyamg's
``get_block_diag``, the inverses its own block Gauss-Seidel uses). A sweep runs the colours
one after the other; the rows of one colour are uncoupled, so they are updated at once,
split into chunks over the threads: ``x_i += D_i^+ (b_i - sum_j A_ij x_j)``, the update of
pyamg's block Gauss-Seidel. The forward sweep takes the colours in order, the backward
sweep in reverse order: the backward sweep is the adjoint of the forward one, so a V-cycle
with one before and one after the coarse correction stays symmetric (CG needs that).

Two ways to use two cores (``mode``): ``"prange"`` (numba's ``parallel=True``: one call a
sweep, numba's threading layer splits each colour) and ``"threads"`` (a ``nogil`` kernel
called for each colour on each half of its rows, one half in a worker thread: one
Python-level barrier a colour). ``benchmarks/README.md`` (issue 15, item 1, third pass)
has the measured cost of each. Compiled with ``cache=True``, no fastmath.
"""

from __future__ import annotations

import functools
import types
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import scipy.sparse as sp

__all__ = ["MulticolourGS", "BSRProduct", "available", "colouring", "install"]

#: levels with fewer block rows than this are swept in one thread (no parallel start-up)
PARALLEL_MIN_ROWS = 4000
#: the two ways of using the threads (module docstring)
MODES = ("prange", "threads")
#: the loop the kernels split over threads; each build binds its own (:func:`_variant`)
prange = range


@functools.cache
def available() -> bool:
    """Whether numba imports (the ``fast`` extra)."""
    try:
        import numba  # noqa: F401
    except ImportError:
        return False
    return True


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
    indptr, indices, data, dinv, x, b, cstart, q0, q1, backward, s0, s1, ns
):  # pragma: no cover
    """Colours q0..q1-1 (reversed: colour ``nc - 1 - q``) of a matrix whose block rows are
    sorted by colour (colour c: rows ``cstart[c]:cstart[c + 1]``), each colour's rows split
    into ``ns`` chunks of which s0..s1-1 are done here (``prange``: in parallel where
    compiled with ``parallel=True``); x, b (nb, k), data (nnzb, k, k), dinv (nb, k, k)."""
    nc = cstart.shape[0] - 1
    k = dinv.shape[1]
    for q in range(q0, q1):
        c = nc - 1 - q if backward else q
        lo, hi = cstart[c], cstart[c + 1]
        for s in prange(s0, s1):
            r = np.empty(k)
            for i in range(lo + (hi - lo) * s // ns, lo + (hi - lo) * (s + 1) // ns):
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


def _matvec(indptr, indices, data, x, y, s0, s1, ns):  # pragma: no cover (compiled)
    """y = A x for the block rows of chunks s0..s1-1 of ``ns``; data (nnzb, br, bc),
    x (nbc, bc), y (nb, br)."""
    nb = indptr.shape[0] - 1
    br, bc = data.shape[1], data.shape[2]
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


def colouring(A: sp.bsr_matrix) -> tuple[np.ndarray, np.ndarray]:
    """A greedy colouring of the block graph of A (the pattern of its stored blocks made
    symmetric): ``colour`` (nb,) int64 with no two coupled block rows alike, rows in order
    each taking the smallest colour free among its neighbours. Returns ``(order, cstart)``:
    the block rows sorted by colour (stable), and (ncolours + 1,) offsets of each colour."""
    nb = A.shape[0] // A.blocksize[0]
    G = sp.csr_matrix((np.ones(len(A.indices)), A.indices, A.indptr), shape=(nb, nb))
    G = (G + G.T).tocsr()
    colour = np.full(nb, -1, dtype=np.int64)
    mark = np.full(nb + 1, -1, dtype=np.int64)
    _kernels(False)[0](G.indptr.astype(np.int64), G.indices.astype(np.int64), colour, mark)
    order = np.argsort(colour, kind="stable").astype(np.int64)
    cstart = np.concatenate([[0], np.cumsum(np.bincount(colour))]).astype(np.int64)
    return order, cstart


def permuted(A: sp.bsr_matrix, order: np.ndarray) -> tuple[np.ndarray, ...]:
    """The block rows and columns of the BSR matrix A in ``order`` (new block row t is old
    ``order[t]``), as ``(indptr, indices, data)`` (int64, int64, (nnzb, br, bc) float64)
    with sorted block indices."""
    nb = A.shape[0] // A.blocksize[0]
    slot = np.arange(1, len(A.indices) + 1, dtype=np.float64)  # 1-based: no zero is lost
    G = sp.csr_matrix((slot, A.indices, A.indptr), shape=(nb, nb))[order][:, order]
    G.sort_indices()
    data = np.ascontiguousarray(A.data[G.data.astype(np.int64) - 1], dtype=np.float64)
    return G.indptr.astype(np.int64), G.indices.astype(np.int64), data


class MulticolourGS:
    """One multicolour block Gauss-Seidel sweep on the BSR level matrix ``A`` (module
    docstring), as pyamg calls a smoother: ``smoother(A, x, b)`` updates x (n,) in place.

    The matrix is kept with its block rows and columns sorted by colour (each colour's rows
    contiguous, in their old order: the neighbours' entries stay near each other in memory);
    a sweep gathers x and b into that order and scatters x back.

    sweep: ``"forward"`` (colours in order) or ``"backward"`` (reverse). threads: chunks a
    colour is split into (1: serial); levels under ``min_rows`` block rows are always
    serial. mode: :data:`MODES`. share: a :class:`MulticolourGS` of the same matrix
    whose colouring and permuted arrays this one uses (a level's two smoothers)."""

    def __init__(
        self, A, sweep="forward", threads=2, mode="prange", share=None, min_rows=PARALLEL_MIN_ROWS
    ):
        from pyamg.util.utils import get_block_diag

        self.k = k = A.blocksize[0]
        self.nb = A.shape[0] // k
        self.backward = sweep == "backward"
        if share is None:
            self.order, self.cstart = colouring(A)
            dinv = get_block_diag(A, blocksize=k, inv_flag=True)[self.order]
            self.arrays = (*permuted(A, self.order), np.ascontiguousarray(dinv))
        else:
            self.order, self.cstart, self.arrays = share.order, share.cstart, share.arrays
        self.threads = threads if self.nb >= min_rows else 1
        self.mode = mode
        self._ex = ThreadPoolExecutor(1) if self.threads > 1 and mode == "threads" else None

    @property
    def ncolours(self) -> int:
        return len(self.cstart) - 1

    def __call__(self, A, x: np.ndarray, b: np.ndarray) -> None:
        X = x.reshape(self.nb, self.k)
        Xp = X[self.order]
        Bp = np.asarray(b, dtype=np.float64).reshape(self.nb, self.k)[self.order]
        nc, args = self.ncolours, (*self.arrays, Xp, Bp, self.cstart)
        if self.threads == 1:
            _kernels(False)[1](*args, 0, nc, self.backward, 0, 1, 1)
        elif self.mode == "prange":
            _kernels(True)[1](*args, 0, nc, self.backward, 0, self.threads, self.threads)
        else:
            run = _kernels(False)[1]
            for q in range(nc):
                fut = self._ex.submit(run, *args, q, q + 1, self.backward, 1, 2, 2)
                run(*args, q, q + 1, self.backward, 0, 1, 2)
                fut.result()
        X[self.order] = Xp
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
        _kernels(par)[2](*self.arrays, V, y, 0, self.threads, self.threads)
        return y.ravel()


def install(ml, threads: int = 2, mode: str = "prange", min_rows=PARALLEL_MIN_ROWS) -> list[int]:
    """Replace the pre- and post-smoothers of every BSR level (square blocks) of the pyamg
    hierarchy ``ml`` but the coarsest by :class:`MulticolourGS` (forward before, backward
    after, one colouring a level); returns the number of colours of each level replaced."""
    out = []
    for L in ml.levels[:-1]:
        A = L.A
        if not (sp.issparse(A) and A.format == "bsr" and A.blocksize[0] == A.blocksize[1]):
            continue
        pre = MulticolourGS(A, "forward", threads, mode, min_rows=min_rows)
        L.presmoother = pre
        L.postsmoother = MulticolourGS(A, "backward", threads, mode, pre, min_rows)
        out.append(pre.ncolours)
    return out
