"""Sparse Cholesky with Intel MKL PARDISO (optional: ``jaxgran[pardiso]``, i.e. ``pypardiso``).

:class:`PardisoSolver` factors a symmetric positive definite matrix with PARDISO's
``mtype=2`` (real SPD: the upper triangle in CSR, or in BSR for the block assembly's
matrices; METIS nested-dissection ordering; a supernodal Cholesky factorization threaded
with OpenMP on MKL's BLAS) and solves, with
iterative refinement while the relative residual is above ``tol`` (as
:class:`jaxgran.discrete.cholmod.CholmodSolver`). ``pypardiso`` is the dependency that
installs MKL; its ``mkl_rt`` library is loaded from the environment's ``lib`` (or found as
pypardiso finds it, a recursive search), and the analysis (phase 11), numerical
factorization (22), solves (33) and the release of the factor (-1) are called
here directly, with zero-based indices (``iparm[34] = 1``) so that the matrix is not copied.

Singular systems: for ``mtype=2`` PARDISO stops with error -4 (a zero or negative pivot)
when the matrix is not positive definite; that raises
:class:`jaxgran.errors.SingularSystemError`. A nearly singular SPD matrix factors; the
spectral probe of :func:`jaxgran.discrete.solve_discrete` (one more right-hand side of the
same factor) catches it, as for CHOLMOD and SuperLU.
"""

from __future__ import annotations

import ctypes
import dataclasses
import functools
import glob
import importlib.util
import os
import site
import sys
import threading
import time
import weakref

import numpy as np
import scipy.sparse as sp

from ..caching import ByKey, digest
from ..errors import MissingDependencyError, SingularSystemError
from .cholmod import factored_solve

__all__ = ["PardisoAnalysis", "PardisoFactorization", "PardisoSolver"]

#: PARDISO's error codes (MKL reference, ``pardiso`` "error" output)
ERRORS = {
    -1: "input inconsistent",
    -2: "not enough memory",
    -3: "reordering problem",
    -4: "zero pivot, numerical factorization or iterative refinement problem",
    -5: "unclassified (internal) error",
    -6: "reordering failed",
    -7: "diagonal matrix is singular",
    -8: "32-bit integer overflow problem",
    -9: "not enough memory for OOC",
    -10: "error opening OOC files",
    -11: "read/write error with OOC files",
    -12: "pardiso_64 called from 32-bit library",
    -13: "interrupted by the mkl_progress function",
    -15: "reordering, symbolic factorization or Schur complement failed",
}
#: real symmetric positive definite
MTYPE_SPD = 2


def _pypardiso() -> None:
    """Raise MissingDependencyError unless pypardiso is installed (found, not imported:
    importing it searches ``sys.prefix`` recursively for MKL, ~1 s)."""
    if importlib.util.find_spec("pypardiso") is None:
        raise MissingDependencyError(
            "solver='pardiso' needs pypardiso (Intel MKL PARDISO): pip install "
            "jaxgran[pardiso] (or pip install pypardiso)"
        )


def _mkl_candidates() -> list[str]:
    """Where the ``mkl`` wheel puts ``mkl_rt`` (``PYPARDISO_MKL_RT`` first, as pypardiso):
    ``lib/`` (Linux, macOS) or ``Library/bin`` (Windows) of the environment and the user
    base, non-recursively, shortest names first."""
    env = os.environ.get("PYPARDISO_MKL_RT")
    found = [env] if env else []
    for base in (sys.prefix, site.USER_BASE or ""):
        for pat in ("lib/libmkl_rt.so*", "lib/libmkl_rt*.dylib", "Library/bin/mkl_rt*.dll"):
            found += sorted(glob.glob(os.path.join(base, pat)), key=len)
    return found


@functools.lru_cache(maxsize=1)
def _mkl() -> ctypes.CDLL:
    """MKL's runtime library (loaded once): from :func:`_mkl_candidates`, else as pypardiso
    finds it (a recursive search of the environment, its ``find_library`` first)."""
    _pypardiso()
    for path in _mkl_candidates():
        try:
            return ctypes.CDLL(path)
        except OSError:
            continue
    import pypardiso  # noqa: PLC0415 (the slow search, only when the quick one fails)

    return pypardiso.PyPardisoSolver().libmkl


@functools.lru_cache(maxsize=1)
def _entry():
    """MKL's ``pardiso`` function with its argument types (as pypardiso declares them)."""
    f = _mkl().pardiso
    i32 = ctypes.POINTER(ctypes.c_int32)
    void = ctypes.POINTER(None)
    # pt, maxfct, mnum, mtype, phase, n, a, ia, ja, perm, nrhs, iparm, msglvl, b, x, error
    f.argtypes = [ctypes.POINTER(ctypes.c_int64), i32, i32, i32, i32, i32, void, i32, i32,
                  i32, i32, i32, i32, void, void, i32]  # fmt: skip
    f.restype = None
    return f


def _iparm(ordering: int, threads_nd: bool, vbsr: int, block: int = 0) -> np.ndarray:
    """PARDISO's control array (zero-based here, iparm[i] = the manual's iparm(i+1));
    ``block`` > 0: the matrix comes in BSR with (block, block) blocks."""
    ip = np.zeros(64, dtype=np.int32)
    ip[0] = 1  # no solver defaults: every value below is ours
    ip[1] = 3 if threads_nd else ordering  # 2: METIS nested dissection, 3: its OpenMP version
    ip[7] = 0  # no iterative refinement inside PARDISO (ours, in numpy)
    ip[9] = 13  # pivot perturbation 1e-13 (not used for mtype=2)
    ip[17] = -1  # report the nonzeros of the factor in iparm[17]
    ip[20] = 1  # Bunch-Kaufman pivoting (not used for mtype=2)
    ip[23] = 1  # two-level factorization (better threading)
    ip[34] = 1  # zero-based indices
    # k > 0: BSR input, (k, k) blocks; -t: CSR input converted to variable-block storage
    # (threshold t %); 0: plain CSR
    ip[36] = block if block > 0 else -vbsr
    return ip


def _release(entry, pt, iparm, n, mtype: int = MTYPE_SPD):
    """Phase -1: free every internal memory of the factor ``pt`` (matrix type ``mtype``)."""
    err = ctypes.c_int32(0)
    dummy = np.zeros(1)
    idx = np.zeros(1, dtype=np.int32)
    _call(entry, pt, iparm, -1, n, dummy, idx, idx, dummy, dummy, 1, err, mtype=mtype)


def _call(
    entry, pt, iparm, phase, n, data, indptr, indices, b, x, nrhs, err, perm=None, mtype=MTYPE_SPD
):
    """One call of ``pardiso_64``-style ``entry`` (phase, matrix type ``mtype``; ``err`` a
    ``ctypes.c_int32`` that receives the error code)."""
    i32 = ctypes.POINTER(ctypes.c_int32)
    f64 = ctypes.POINTER(ctypes.c_double)
    one = ctypes.c_int32(1)
    entry(
        pt.ctypes.data_as(ctypes.POINTER(ctypes.c_int64)),
        ctypes.byref(one),  # maxfct
        ctypes.byref(ctypes.c_int32(1)),  # mnum
        ctypes.byref(ctypes.c_int32(mtype)),
        ctypes.byref(ctypes.c_int32(phase)),
        ctypes.byref(ctypes.c_int32(n)),
        data.ctypes.data_as(f64),
        indptr.ctypes.data_as(i32),
        indices.ctypes.data_as(i32),
        None if perm is None else perm.ctypes.data_as(i32),  # perm (n,) int32 or none
        ctypes.byref(ctypes.c_int32(nrhs)),
        iparm.ctypes.data_as(i32),
        ctypes.byref(ctypes.c_int32(0)),  # msglvl
        b.ctypes.data_as(f64),
        x.ctypes.data_as(f64),
        ctypes.byref(err),
    )


def _check(err: int, phase: int) -> None:
    """Raise for PARDISO's error code ``err`` of ``phase``: SingularSystemError for a zero
    or negative pivot (not positive definite), RuntimeError otherwise."""
    if err == 0:
        return
    what = ERRORS.get(err, "unknown error")
    if err in (-4, -7):
        raise SingularSystemError(
            f"PARDISO could not factor the matrix (error {err}: {what}): it is "
            "not positive definite (a mechanism or missing supports?)",
            kind="mechanism",
        )
    raise RuntimeError(f"PARDISO failed in phase {phase}: error {err} ({what})")


def _upper(A: sp.csr_matrix) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The upper triangle (diagonal included) of a CSR matrix with sorted indices, as
    ``(data, indptr, indices)`` (float64, int32, int32): what ``mtype=2`` reads."""
    n = A.shape[0]
    rows = np.repeat(np.arange(n, dtype=np.int32), np.diff(A.indptr))
    keep = A.indices >= rows
    indptr = np.zeros(n + 1, dtype=np.int32)
    np.cumsum(np.bincount(rows[keep], minlength=n), out=indptr[1:])
    data = np.ascontiguousarray(A.data[keep], dtype=np.float64)
    return data, indptr, np.ascontiguousarray(A.indices[keep], dtype=np.int32)


def _bsr_upper_map(indptr: np.ndarray, indices: np.ndarray, k: int):
    """The upper block triangle of a BSR structure (block columns sorted in each block row,
    one diagonal block in every block row), what PARDISO's BSR input (``iparm(37) = k``)
    reads for a symmetric matrix: the diagonal blocks whole, then the blocks right of them.
    ``(kept, indptr, indices)``: ``kept`` (nu,) the positions of those blocks in the BSR's
    block list, ``indptr`` (N + 1,) and ``indices`` (nu,) int32 over block rows and
    columns (``k`` is the block size, part of the cache key)."""
    N = len(indptr) - 1
    brow = np.repeat(np.arange(N, dtype=np.int32), np.diff(indptr))
    kept = np.flatnonzero(indices >= brow)  # by row then column: diagonal first
    uptr = np.zeros(N + 1, dtype=np.int32)
    np.cumsum(np.bincount(brow[kept], minlength=N), out=uptr[1:])
    return kept, uptr, np.ascontiguousarray(indices[kept], dtype=np.int32)


@functools.lru_cache(maxsize=2)
def _bsr_upper_cached(key: ByKey):
    return _bsr_upper_map(*key.value)


def _structure(indptr: np.ndarray, indices: np.ndarray, k: int) -> ByKey:
    """A BSR structure keyed by its content (whatever its index dtypes)."""
    key = (len(indptr) - 1, k, digest(indptr.astype(np.int64), indices.astype(np.int64)))
    return ByKey((indptr, indices, k), key)


def _bsr_upper(A: sp.bsr_matrix, structure: ByKey | None = None):
    """``(data, indptr, indices)`` of the upper triangle of a BSR matrix with square blocks
    (the structure's map cached by content, e.g. across the solves of one packing), or
    None when a block row lacks its diagonal block: the upper block triangle,
    ``(data (nu k k,), indptr (N + 1,), indices (nu,))`` (:func:`_bsr_upper_map`)."""
    k = A.blocksize[0]
    A.sort_indices()
    kept, uptr, uind = _bsr_upper_cached(structure or _structure(A.indptr, A.indices, k))
    N = len(uptr) - 1  # each block row's first upper block must be its diagonal one
    if N and (np.diff(uptr).min() < 1 or (uind[uptr[:-1]] != np.arange(N)).any()):
        return None
    data = np.ascontiguousarray(A.data, dtype=np.float64)[kept].reshape(-1)
    return data, uptr, uind


class PardisoAnalysis:
    """PARDISO's analysis (phase 11: METIS ordering and symbolic factorization) of a BSR
    structure ``(indptr, indices)`` with ``(k, k)`` blocks, run in a background thread.

    It reads the structure only (the values come with the factorization, phase 22), so
    :func:`jaxgran.discrete.prepare` starts it as soon as the packing's block pattern is
    known and it overlaps the contact blocks and the assembly (JAX, numpy and METIS each
    release the GIL). One :class:`PardisoFactorization` of a matrix with this structure
    takes it over (``analysis=``); released with the object otherwise."""

    def __init__(self, indptr, indices, k: int, *, ordering=2, threads_nd=False, vbsr=80):
        self.structure = _structure(np.asarray(indptr), np.asarray(indices), int(k))
        self.k = int(k)
        self.n = len(indptr) - 1  # PARDISO's n for BSR input: the block rows
        self.iparm = _iparm(ordering, threads_nd, vbsr, block=self.k)
        self._pt = np.zeros(64, dtype=np.int64)
        self._entry = _entry()
        self._finalizer = weakref.finalize(self, _release, self._entry, self._pt, self.iparm,
                                           self.n)  # fmt: skip
        self._out: tuple | BaseException | None = None
        # not a daemon: the interpreter joins it at exit instead of tearing it down in MKL
        self._thread = threading.Thread(target=self._run)
        self._thread.start()

    def _run(self) -> None:
        try:
            t0, c0 = time.perf_counter(), time.thread_time()
            _, uptr, uind = _bsr_upper_cached(self.structure)
            err = ctypes.c_int32(0)
            zeros = np.zeros(len(uind) * self.k**2)  # the structure only
            _call(self._entry, self._pt, self.iparm, 11, self.n, zeros, uptr, uind,
                  np.zeros(1), np.zeros(1), 1, err)  # fmt: skip
            _check(err.value, 11)
            self._out = (time.perf_counter() - t0, time.thread_time() - c0)
        except BaseException as exc:  # noqa: BLE001 (re-raised in take())
            self._out = exc

    def take(self):
        """Wait for the analysis; ``(pt, iparm, (wall s, CPU s))`` (the CPU seconds of the
        calling thread only), the handle now the caller's to release (a second take
        raises)."""
        self._thread.join()
        if isinstance(self._out, BaseException):
            raise self._out
        if not self._finalizer.alive:
            raise RuntimeError("this PARDISO analysis was taken already")
        self._finalizer.detach()
        return self._pt, self.iparm, self._out


class PardisoFactorization:
    """``A = L L^T`` of a sparse SPD matrix A (n, n) by MKL PARDISO (``mtype=2``).

    A: CSR/CSC/COO, or BSR with square blocks (what the block assembly gives): PARDISO
    then reads its upper block triangle in BSR (``iparm(37) = k``, ``n`` the block rows),
    gathered through a block-level map cached by structure, and the BSR is kept for the
    residuals. perm: an (n,) fill-reducing permutation (the row of A placed at each
    position, ``iparm(5) = 1``) instead of METIS; PARDISO then works on plain CSR (MKL
    2026.2 crashes with variable-block storage and a user permutation). A geometric nested
    dissection of the particles given this way fills 50 % more than METIS on 1e5 disks
    (``benchmarks/README.md``, issue 15).

    Attributes: ``A`` (the full matrix, CSR or BSR, for residuals), ``nnz`` (nonzeros of L;
    from BSR input, its (k, k) blocks times k^2),
    ``perturbed`` (PARDISO's count of perturbed pivots, 0 for an SPD factor), ``phases``
    (``(("analysis", s), ("factor", s))``), ``memory_kib`` (PARDISO's peak memory of the
    analysis and the factor's, ``iparm[14]`` and ``iparm[16]``).
    """

    def __init__(
        self,
        A: sp.spmatrix,
        *,
        ordering: int = 2,
        threads_nd: bool = False,
        vbsr: int = 80,
        perm: np.ndarray | None = None,
        analysis: PardisoAnalysis | None = None,
    ):
        entry = _entry()
        upper = None
        taken = None
        block = 0  # the block size of PARDISO's BSR input, 0 for CSR
        bsr = sp.issparse(A) and A.format == "bsr" and A.blocksize[0] == A.blocksize[1]
        if bsr and perm is None:  # (a user permutation: plain CSR)
            structure = _structure(A.indptr, A.indices, A.blocksize[0])
            if analysis is not None and structure == analysis.structure:
                tw = time.perf_counter()
                taken = analysis.take()  # waits for its thread (which made the map)
                wait = time.perf_counter() - tw
            upper = _bsr_upper(A, structure)  # the BSR kept for the residuals
            block = A.blocksize[0] if upper is not None else 0
        if upper is None:
            if taken is not None:  # (a block row without its diagonal block)
                _release(entry, taken[0], taken[1], A.shape[0] // A.blocksize[0])
                taken = None
            A = sp.csr_matrix(A)
            A.sort_indices()
            upper = _upper(A)
        self.A = A
        self.n = int(A.shape[0])
        self._pn = self.n // max(block, 1)  # PARDISO's n: rows, or block rows of BSR input
        self._data, self._indptr, self._indices = upper
        if len(self._data) and (np.diff(self._indptr) == 0).any():
            row = int(np.nonzero(np.diff(self._indptr) == 0)[0][0])
            raise SingularSystemError(
                f"row {row} of the matrix is empty: it is singular", kind="mechanism"
            )
        self._entry = entry
        self._perm = None
        if taken is not None:  # phase 11 done in the background on the structure
            self._pt, self.iparm, ana = taken
        else:
            self._pt = np.zeros(64, dtype=np.int64)
            self.iparm = _iparm(ordering, threads_nd, vbsr, block=block)
            if perm is not None:
                self._perm = np.ascontiguousarray(perm, dtype=np.int32)
                if self._perm.shape != (self.n,):
                    raise ValueError(f"perm must have shape ({self.n},), got {self._perm.shape}")
                self.iparm[4] = 1  # the fill-reducing ordering is the user's (zero-based)
                self.iparm[36] = 0  # MKL (2026.2) crashes with VBSR and a user permutation
        self._finalizer = weakref.finalize(self, _release, entry, self._pt, self.iparm, self._pn)
        if taken is None:
            t0, c0 = time.perf_counter(), time.process_time()
            self._phase(11)
            ana = (time.perf_counter() - t0, time.process_time() - c0)
        t1, c1 = time.perf_counter(), time.process_time()
        self._phase(22)
        fac = (time.perf_counter() - t1, time.process_time() - c1)
        self.phases = (("analysis", ana[0]), ("factor", fac[0]))
        self.cpu_times = (("analysis", ana[1]), ("factor", fac[1]))
        #: seconds the factorization waited for an analysis run ahead (0: fully overlapped)
        self.analysis_wait = wait if taken is not None else None
        self.nnz = int(self.iparm[17]) * max(block, 1) ** 2
        self.perturbed = int(self.iparm[13])
        self.memory_kib = (int(self.iparm[14]), int(self.iparm[16]))

    def _phase(self, phase: int, b: np.ndarray | None = None) -> np.ndarray:
        nrhs = 1 if b is None or b.ndim == 1 else b.shape[1]
        bb = np.zeros(1) if b is None else b
        x = np.zeros(1) if b is None else np.zeros_like(b)
        err = ctypes.c_int32(0)
        _call(self._entry, self._pt, self.iparm, phase, self._pn, self._data, self._indptr,
              self._indices, bb, x, nrhs, err, self._perm)  # fmt: skip
        _check(err.value, phase)
        return x

    def solve(self, b: np.ndarray) -> np.ndarray:
        """Solve ``A x = b``, b (n,) or (n, m)."""
        b = np.asarray(b, dtype=np.float64)
        if b.ndim == 2:  # PARDISO reads the right-hand sides column by column
            return np.ascontiguousarray(self._phase(33, np.asfortranarray(b)))
        return self._phase(33, np.ascontiguousarray(b))

    def free(self) -> None:
        """Release PARDISO's memory now (also done when the factorization is collected)."""
        self._finalizer()


@dataclasses.dataclass(frozen=True)
class PardisoSolver:
    """Sparse Cholesky (Intel MKL PARDISO via pypardiso) for SPD matrices, CPU, threaded.

    Args:
        refine: at most this many steps of iterative refinement while the relative
            residual is above ``tol`` (refinement does not make the solve fail).
        tol: the residual below which refinement stops.
        ordering: PARDISO's fill-reducing ordering ``iparm(2)``: 2 METIS nested dissection
            (default), 0 minimum degree (which MKL replaces by METIS with the two-level
            factorization used here).
        threads_nd: use the OpenMP version of METIS (``iparm(2) = 3``).
        vbsr: a matrix that is not BSR: PARDISO converts it to its variable-block
            storage, rows whose patterns agree to this percentage forming a block
            (``iparm(37) = -vbsr``; 0: plain CSR).
        block_size: dofs per particle ``k``: :func:`jaxgran.discrete.solve_discrete` then
            assembles the (faster, cached) block matrix, as for AMG, and PARDISO reads its
            upper block triangle in BSR (``iparm(37) = k``; ``get_solver("pardiso",
            dim=d)`` sets it): 1e6 disks 14 % faster than the scalar upper triangle in
            variable-block storage (``benchmarks/README.md``, issue 15).
    """

    refine: int = 2
    tol: float = 1e-12
    ordering: int = 2
    threads_nd: bool = False
    vbsr: int = 80
    block_size: int | None = None
    name: str = "pardiso"
    needs_matrix = True

    def factor(
        self, A: sp.spmatrix, *, analysis: PardisoAnalysis | None = None
    ) -> PardisoFactorization:
        """Factor A (``analysis``: a :meth:`analyse` of A's block structure, taken over)."""
        return PardisoFactorization(
            A, ordering=self.ordering, threads_nd=self.threads_nd, vbsr=self.vbsr,
            analysis=analysis,
        )  # fmt: skip

    def analyse(self, pattern) -> PardisoAnalysis:
        """Start the analysis of a :class:`jaxgran.discrete.BlockPattern`'s structure in a
        background thread (:class:`PardisoAnalysis`)."""
        return PardisoAnalysis(
            pattern.indptr, pattern.indices, pattern.dofs_per_particle,
            ordering=self.ordering, threads_nd=self.threads_nd, vbsr=self.vbsr,
        )  # fmt: skip

    def solve(self, op, b: np.ndarray, *, factorization: PardisoFactorization | None = None):
        """Factor (unless ``factorization`` of the same matrix is given) and solve ``A x = b``
        (op: a :class:`jaxgran.discrete.SparseOperator`)."""
        return factored_solve(self, op, b, factorization, _info)


def _info(fact: PardisoFactorization) -> str:
    return (
        f"MKL PARDISO (mtype=2), nnz(L)={fact.nnz}, perturbed pivots={fact.perturbed}, "
        + ", ".join(
            f"{a} {w:.2f} s ({c:.2f} CPU s)"
            for (a, w), (_, c) in zip(fact.phases, fact.cpu_times, strict=True)
        )
        + (
            ""
            if fact.analysis_wait is None
            else f", analysis ahead, waited {fact.analysis_wait:.2f} s"
        )
    )
