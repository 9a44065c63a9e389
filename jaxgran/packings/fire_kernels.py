"""Compiled (numba) force step of :class:`jaxgran.packings.periodic_fire.PeriodicHarmonic`,
the fast route of :func:`jaxgran.periodic.jam`. Optional: needs the ``fast`` extra (numba);
call :func:`pair_forces` only where :func:`available` says numba imports.

Shapes: N particles, M listed pairs, d = 2 or 3 dimensions. One pass over the pair list
with the arithmetic of the numpy step (``np.take`` gathers, ``np.bincount`` scatters) in
its order, so the forces are the numpy step's bit for bit: per pair
``D = (X[:, j] - X[:, i]) - shift``, ``r = sqrt(0 + D_0^2 + D_1^2 (+ D_2^2))`` (einsum's
order), ``c = (max(sig - r, 0) * k) / max(r, 1e-300)``, ``f = D c``; the contributions to
the j's are summed in pair order from zeros, those to the i's likewise, and the forces are
the first minus the second (``bincount(j, f) - bincount(i, f)``). Pairs out of contact add
a signed zero like numpy's (no branch: a data-dependent branch costs 2.3x at 1e5 disks,
``benchmarks/README.md``, jamming). Compiled with ``cache=True``, ``nogil=True``, no
fastmath: the round-off is IEEE's, not the CPU's.
"""

from __future__ import annotations

import functools

import numpy as np

from ..runtime import numba_available as available

__all__ = ["available", "listed_pairs", "pair_forces"]


def _pairs_2d(X, i, j, shift, sig, k, lo, hi, plus, minus, h_out, want_h):  # pragma: no cover
    plus[:] = 0.0
    minus[:] = 0.0
    for p in range(lo, hi):
        a, b = i[p], j[p]
        d0 = (X[0, b] - X[0, a]) - shift[0, p]
        d1 = (X[1, b] - X[1, a]) - shift[1, p]
        r = np.sqrt(0.0 + d0 * d0 + d1 * d1)
        h = max(sig[p] - r, 0.0)
        if want_h:
            h_out[p - lo] = h
        c = (h * k[p]) / max(r, 1e-300)
        f0, f1 = d0 * c, d1 * c
        plus[0, b] += f0
        plus[1, b] += f1
        minus[0, a] += f0
        minus[1, a] += f1
    plus -= minus


def _pairs_3d(X, i, j, shift, sig, k, lo, hi, plus, minus, h_out, want_h):  # pragma: no cover
    plus[:] = 0.0
    minus[:] = 0.0
    for p in range(lo, hi):
        a, b = i[p], j[p]
        d0 = (X[0, b] - X[0, a]) - shift[0, p]
        d1 = (X[1, b] - X[1, a]) - shift[1, p]
        d2 = (X[2, b] - X[2, a]) - shift[2, p]
        r = np.sqrt(0.0 + d0 * d0 + d1 * d1 + d2 * d2)
        h = max(sig[p] - r, 0.0)
        if want_h:
            h_out[p - lo] = h
        c = (h * k[p]) / max(r, 1e-300)
        f0, f1, f2 = d0 * c, d1 * c, d2 * c
        plus[0, b] += f0
        plus[1, b] += f1
        plus[2, b] += f2
        minus[0, a] += f0
        minus[1, a] += f1
        minus[2, a] += f2
    plus -= minus


def _listed(X, i, j, L, rad, skin, keep, shift):  # pragma: no cover (compiled)
    d = X.shape[0]
    for p in range(i.shape[0]):
        a, b = i[p], j[p]
        r2 = 0.0
        for c in range(d):
            D = X[c, b] - X[c, a]
            s = L[c] * np.round(D / L[c])
            shift[c, p] = s
            D -= s
            r2 += D * D
        keep[p] = np.sqrt(r2) - (rad[a] + rad[b]) < skin


@functools.cache
def _listed_kernel():
    import numba

    return numba.njit(cache=True, nogil=True, fastmath=False, error_model="numpy")(_listed)


def listed_pairs(
    X: np.ndarray, i: np.ndarray, j: np.ndarray, L: np.ndarray, rad: np.ndarray, skin: float
) -> tuple[np.ndarray, np.ndarray]:
    """Of the candidate pairs i, j (M,) intp at positions X (d, N) in the box of edges
    L (d,): the nearest image each is seen through, ``shift = L round((X_j - X_i) / L)``
    (d, M), and whether its surface gap (radii rad (N,)) is below ``skin`` (M,) bool: the
    numpy rebuild's (:meth:`.PeriodicHarmonic._rebuild`) arithmetic, bit for bit."""
    X = np.ascontiguousarray(X, dtype=np.float64)
    keep = np.empty(len(i), dtype=np.bool_)
    shift = np.empty((X.shape[0], len(i)))
    _listed_kernel()(X, i, j, L, rad, float(skin), keep, shift)
    return shift, keep


@functools.cache
def _kernel(d: int):
    """The compiled pair loop of dimension d (numba imported and the loop compiled, or
    loaded from numba's cache, on first use)."""
    import numba

    njit = numba.njit(cache=True, nogil=True, fastmath=False, error_model="numpy")
    return njit(_pairs_2d if d == 2 else _pairs_3d)


def pair_forces(
    X: np.ndarray,
    i: np.ndarray,
    j: np.ndarray,
    shift: np.ndarray,
    sig: np.ndarray,
    k: np.ndarray,
    lo: int = 0,
    hi: int | None = None,
    overlaps: bool = False,
) -> tuple[np.ndarray, np.ndarray | None]:
    """Forces (d, N), d = 2 or 3, of the listed pairs lo:hi (default all) at positions
    X (d, N): i, j (M,) intp, shift (d, M) the image each pair is seen through, sig (M,)
    contact distances, k (M,) stiffnesses; the force on j is ``+k h n`` (h = max(sig - r, 0),
    n from i to j). With ``overlaps`` also h (hi - lo,), else None. Float arrays float64 and
    C-contiguous. Releases the GIL (two calls on two threads run at once)."""
    hi = len(i) if hi is None else int(hi)
    X = np.ascontiguousarray(X, dtype=np.float64)
    F, minus = np.empty_like(X), np.empty_like(X)
    h = np.empty(hi - lo if overlaps else 0)
    _kernel(X.shape[0])(X, i, j, shift, sig, k, int(lo), hi, F, minus, h, overlaps)
    return F, (h if overlaps else None)
