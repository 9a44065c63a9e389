"""Sparse LU factors of the free particle block of the incremental tangent.

Two interchangeable factor types, each with ``solve(b, trans=False)`` (b (n,) or (n, m)) and
``refactor(A)`` (new values on the pattern of the first matrix):

* :class:`SuperLUFactor`: scipy's SuperLU (``splu``), diagonal pivots in SuperLU's symmetric
  mode, no fill-reducing column order of its own (the matrix comes in nested-dissection
  order, :func:`jaxgran.discrete.assembly.stiffness_pattern`); single threaded.
* :class:`PardisoLUFactor`: Intel MKL PARDISO (optional: ``pypardiso``) for a structurally
  symmetric real matrix (``mtype=1``: LU with diagonal pivots, perturbed when below
  ``1e-13`` of the matrix norm, the same pivoting as the SuperLU route), METIS ordering;
  threaded (OpenMP, MKL's thread count) in the conditional-numerical-reproducibility mode
  (``iparm(34)`` = the thread count), so that two identical calls give identical bits. The
  symbolic analysis (phase 11) is done once per pattern; :meth:`~PardisoLUFactor.refactor`
  runs the numerical factorization (phase 22) only. Transposed solves: ``iparm(12) = 2``.
  ``"pardiso32"``: the same in single precision (``iparm(28) = 1``: half the memory
  traffic; a solve is accurate to ~1e-4 relative on these tangents, so it serves as the
  GMRES preconditioner only: :class:`.newton.LinearSolver` always finishes with GMRES on
  the float64 tangent to its tolerance).

:func:`lu_factor` picks one by name (``"superlu"``, ``"pardiso"``, ``"pardiso32"``,
``"auto"``: ``"pardiso32"`` when pypardiso is installed and the matrix has at least
:data:`PARDISO_MIN_ROWS` rows, else SuperLU; benchmarks/README.md, issue 13). An exactly
zero SuperLU pivot raises :class:`~jaxgran.errors.SingularSystemError`; PARDISO perturbs
pivots below ``1e-13`` of
the matrix norm instead (``perturbed`` counts them): that factor is then an approximation,
for which :class:`.newton.LinearSolver` makes a SuperLU factor instead.
"""

from __future__ import annotations

import ctypes
import functools
import importlib.util
import weakref

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..discrete.pardiso import ERRORS, _entry, _mkl
from ..discrete.pardiso import _call as _pardiso_call
from ..discrete.pardiso import _release as _pardiso_release
from ..errors import OptionError, SingularSystemError

__all__ = ["FACTORS", "PardisoLUFactor", "SuperLUFactor", "lu_factor"]

#: accepted names of :func:`lu_factor`
FACTORS = ("auto", "superlu", "pardiso", "pardiso32")
#: ``"auto"`` takes PARDISO from this many rows of the particle block (below: SuperLU, as
#: fast there, and exact where a small cell's status iteration meets a near-mechanism)
PARDISO_MIN_ROWS = 20_000
#: real structurally symmetric (LU with diagonal pivoting)
MTYPE_STRUCT_SYM = 1

_SINGULAR = (
    "the tangent stiffness is singular ({}): a mechanism (too few supports, or sliding and "
    "open contacts leave particles free)"
)


class SuperLUFactor:
    """SuperLU of a matrix already in a fill-reducing order (see the module docstring)."""

    def __init__(self, A: sp.spmatrix, relax: int = 20, panel_size: int = 20):
        self.relax, self.panel_size = relax, panel_size
        self.refactor(A)

    def refactor(self, A: sp.spmatrix) -> None:
        try:
            self.lu = spla.splu(sp.csc_matrix(A), permc_spec="NATURAL", diag_pivot_thresh=0.0,
                                relax=self.relax, panel_size=self.panel_size,
                                options=dict(SymmetricMode=True))  # fmt: skip
        except RuntimeError as exc:
            raise SingularSystemError(_SINGULAR.format(exc), kind="mechanism") from exc

    def solve(self, b: np.ndarray, trans: bool = False) -> np.ndarray:
        return self.lu.solve(np.asarray(b, dtype=np.float64), trans="T" if trans else "N")


@functools.lru_cache(maxsize=1)
def _max_threads() -> int:
    """MKL's thread count (what PARDISO will use)."""
    return int(_mkl().MKL_Get_Max_Threads())


def _iparm(threads: int, mtype: int) -> np.ndarray:
    """PARDISO's control array (zero-based: iparm[i] = the manual's iparm(i+1))."""
    ip = np.zeros(64, dtype=np.int32)
    if mtype == 11:
        ip[10] = ip[12] = 1  # scaling and weighted matching (nonsymmetric defaults)
    ip[0] = 1  # every value below is ours
    ip[1] = 2  # METIS nested dissection (its OpenMP version would rule out CNR)
    ip[7] = 0  # no iterative refinement inside PARDISO (GMRES around it does that)
    ip[9] = 13  # pivot perturbation 1e-13
    ip[17] = -1  # report nnz(L + U) in iparm[17]
    ip[24] = 1  # parallel forward/backward solves (bitwise the sequential ones' here)
    ip[33] = threads  # conditional numerical reproducibility for this thread count
    ip[34] = 1  # zero-based indices
    return ip


def _sorted_csr(A: sp.spmatrix) -> sp.csr_matrix:
    """A as CSR with sorted column indices (a sorted copy when not sorted: the caller's
    arrays are never reordered in place)."""
    A = sp.csr_matrix(A)
    return A if A.has_sorted_indices else A.sorted_indices()


def _call(entry, pt, iparm, mtype, phase, n, data, indptr, indices, b, x, nrhs) -> int:
    """One PARDISO call (:func:`jaxgran.discrete.pardiso._call`); returns its error code."""
    err = ctypes.c_int32(0)
    _pardiso_call(entry, pt, iparm, phase, n, data, indptr, indices, b, x, nrhs, err, mtype=mtype)
    return int(err.value)


def _release(entry, pt, iparm, mtype, n) -> None:
    _pardiso_release(entry, pt, iparm, n, mtype)


class PardisoLUFactor:
    """MKL PARDISO LU of a structurally symmetric CSR matrix (``mtype=1``; ``mtype=11``, the
    nonsymmetric type with scaling and matching, is accepted too); see the module
    docstring. ``nnz``: nonzeros of L + U; ``perturbed``: PARDISO's perturbed pivots."""

    def __init__(self, A: sp.spmatrix, mtype: int = MTYPE_STRUCT_SYM, single: bool = False):
        self.mtype = mtype
        self.dtype = np.float32 if single else np.float64
        A = _sorted_csr(A)
        self.n = int(A.shape[0])
        self._indptr = np.ascontiguousarray(A.indptr, dtype=np.int32)
        self._indices = np.ascontiguousarray(A.indices, dtype=np.int32)
        self._entry = _entry()
        self._pt = np.zeros(64, dtype=np.int64)
        self.iparm = _iparm(_max_threads(), mtype)
        self.iparm[27] = int(single)  # single precision factor and solves
        self._finalizer = weakref.finalize(
            self, _release, self._entry, self._pt, self.iparm, mtype, self.n
        )
        self._data = np.ascontiguousarray(A.data, dtype=self.dtype)
        self._phase(11)
        self.refactor(A)

    def _phase(self, phase: int, b: np.ndarray | None = None) -> np.ndarray:
        nrhs = 1 if b is None or b.ndim == 1 else b.shape[1]
        bb = np.zeros(1) if b is None else b
        x = np.zeros(1) if b is None else np.zeros_like(b)
        err = _call(self._entry, self._pt, self.iparm, self.mtype, phase, self.n, self._data,
                    self._indptr,
                    self._indices, bb, x, nrhs)  # fmt: skip
        if err in (-4, -7):
            raise SingularSystemError(
                _SINGULAR.format(f"PARDISO error {err}: {ERRORS[err]}"), kind="mechanism"
            )
        if err:
            what = ERRORS.get(err, "unknown error")
            raise RuntimeError(f"PARDISO failed in phase {phase}: error {err} ({what})")
        return x

    def refactor(self, A: sp.spmatrix) -> None:
        """The numerical factorization of ``A`` (the pattern of the first matrix, CSR with
        sorted indices, or a matrix whose ``data`` follows that pattern)."""
        data = np.ascontiguousarray(_sorted_csr(A).data, dtype=self.dtype)
        if data.shape != self._data.shape:
            raise ValueError("refactor needs a matrix with the pattern of the first one")
        self._data = data
        self._phase(22)
        self.nnz = int(self.iparm[17])
        self.perturbed = int(self.iparm[13])

    def solve(self, b: np.ndarray, trans: bool = False) -> np.ndarray:
        """``A x = b`` (``A^T x = b`` with ``trans``), b (n,) or (n, m)."""
        b = np.asarray(b, dtype=self.dtype)
        self.iparm[11] = 2 if trans else 0
        if b.ndim == 2:  # PARDISO reads the right-hand sides column by column
            x = np.ascontiguousarray(self._phase(33, np.asfortranarray(b)))
        else:
            x = self._phase(33, np.ascontiguousarray(b))
        return x.astype(np.float64, copy=False)

    def free(self) -> None:
        """Release PARDISO's memory now (also done when the factor is collected)."""
        self._finalizer()


def lu_factor(A: sp.spmatrix, factor: str = "auto"):
    """A :class:`SuperLUFactor` or :class:`PardisoLUFactor` of ``A`` by name (``factor``
    one of :data:`FACTORS`)."""
    if factor not in FACTORS:
        raise OptionError(f"factor must be one of {FACTORS}, got {factor!r}")
    if factor == "auto":
        big = A.shape[0] >= PARDISO_MIN_ROWS
        factor = "pardiso32" if big and importlib.util.find_spec("pypardiso") else "superlu"
    if factor == "superlu":
        return SuperLUFactor(A)
    return PardisoLUFactor(A, single=factor == "pardiso32")
