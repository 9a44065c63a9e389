"""Validation helpers shared by every packing (free :class:`~jaxgran.Packing` and periodic
:class:`~jaxgran.periodic.PeriodicPacking`): one construction path checks positions, radii,
magnitudes, contact lists, coincident centres, branch lengths, overlaps and given contact
points the same way for both, and names what is wrong and where (particle, contact).

Every tolerance is relative (ulps of the coordinates, a fraction of the radii): any units.
"""

from __future__ import annotations

import numpy as np

from .conventions import check_dim
from .errors import PackingError, fmt_ids


def _as_float_array(name: str, x, shape_desc: str) -> np.ndarray:
    try:
        arr = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise PackingError(f"{name} must be a numeric array of shape {shape_desc}: {exc}") from exc
    return arr


def _check_finite(name: str, arr: np.ndarray, *, kind: str = "particles") -> None:
    bad = ~np.isfinite(arr)
    if bad.any():
        rows = np.unique(np.nonzero(bad.reshape(arr.shape[0], -1))[0]) if arr.ndim else [0]
        what = "particle" if kind == "particles" else "contact"
        raise PackingError(
            f"{name} has NaN or infinite values at {what}(s) {rows[:20].tolist()}",
            **{kind: rows},
        )


#: lengths (radii, branch lengths, distances of the centers from the origin) must lie in
#: ``[LENGTH_MIN, LENGTH_MAX]``: the squares and products of lengths that the geometry and the
#: mechanics form (|l|^2, J = X X) stay normal float64 numbers (about 1e-308 .. 1e308)
LENGTH_MIN, LENGTH_MAX = 1e-150, 1e150

#: two centers closer than this many ulps of their coordinates are the same point
_COINCIDENT_ULPS = 16

#: ... and so are two centers closer than this fraction of the sum of their radii
_COINCIDENT_SIZE = 1e-12


def row_norms(v: np.ndarray) -> np.ndarray:
    """(M,) Euclidean norms of the rows of ``v`` (M, d), without overflow or underflow of
    the squares (each row is scaled by its largest component first)."""
    v = np.asarray(v, dtype=np.float64)
    m = np.abs(v).max(axis=1, initial=0.0)
    safe = np.where(m > 0, m, 1.0)
    return m * np.sqrt(((v / safe[:, None]) ** 2).sum(axis=1))


def roundoff(coord, ulps: float = _COINCIDENT_ULPS):
    """``ulps`` units in the last place of coordinates of magnitude ``coord`` (scalar or
    array): the round-off of a difference of such coordinates, in any units."""
    return ulps * np.finfo(np.float64).eps * np.asarray(coord, dtype=np.float64)


def _normalised(positions: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Positions mapped to ``[-1, 1]^d``: ``(xn (N, d), mid (d,), s)`` with
    ``positions ~= mid + s xn``; ``s`` is the largest half extent (1 for one point).
    Overflow-free for any finite positions (no difference of two large numbers is formed
    before scaling)."""
    lo, hi = positions.min(axis=0), positions.max(axis=0)
    half = hi * 0.5 - lo * 0.5
    mid = lo * 0.5 + hi * 0.5
    s = float(half.max())
    if not s > 0:
        s = 1.0
    return positions / s - mid / s, mid, s


def _check_gap_tolerance(gap_tolerance) -> float:
    try:
        g = float(gap_tolerance)
    except (TypeError, ValueError) as exc:
        raise PackingError(f"gap_tolerance must be a number, got {gap_tolerance!r}") from exc
    if not np.isfinite(g):
        raise PackingError(f"gap_tolerance must be finite, got {g}")
    return g


def vector_norms(l: np.ndarray) -> np.ndarray:
    """(M,) norms of the rows of ``l`` (M, d): ``np.linalg.norm`` where its squares are
    normal numbers (the values every other routine computes), :func:`row_norms` where they
    would overflow or underflow."""
    with np.errstate(over="ignore", under="ignore", invalid="ignore"):
        dist = np.linalg.norm(l, axis=1)
    odd = ~np.isfinite(dist) | (dist < LENGTH_MIN)
    if odd.any():
        with np.errstate(over="ignore", invalid="ignore"):
            dist[odd] = row_norms(l[odd])
    return dist


def branch_lengths_np(pos: np.ndarray, con: np.ndarray) -> np.ndarray:
    """(M,) ``|X^b - X^a|`` of the contacts (see :func:`vector_norms`)."""
    with np.errstate(over="ignore", invalid="ignore"):
        return vector_norms(pos[con[:, 1]] - pos[con[:, 0]])


def contact_gaps_np(pos: np.ndarray, rad: np.ndarray, con: np.ndarray) -> np.ndarray:
    """(M,) surface gaps ``|X^b - X^a| - r_a - r_b`` (negative for overlaps)."""
    return branch_lengths_np(pos, con) - rad[con[:, 0]] - rad[con[:, 1]]


def row_keys(a: np.ndarray) -> np.ndarray:
    """(M,) int64 keys of the rows of an integer array a (M, k): equal exactly where the rows
    are equal, and ordered as the rows are lexicographically (a mixed-radix packing of the
    columns; ``np.unique(a, axis=0)``'s inverse when the packed range would not fit)."""
    a = np.asarray(a, dtype=np.int64)
    if a.size == 0:
        return np.zeros(len(a), np.int64)
    lo = a.min(axis=0)
    span = a.max(axis=0) - lo + 1
    if float(np.prod(span.astype(np.float64))) >= 2.0**62:
        return np.unique(a, axis=0, return_inverse=True)[1].reshape(-1).astype(np.int64)
    key = np.zeros(len(a), np.int64)
    for j in range(a.shape[1]):
        key = key * span[j] + (a[:, j] - lo[j])
    return key


def _check_contacts(con: np.ndarray, n: int) -> np.ndarray:
    if con.size == 0:
        return np.zeros((0, 2), dtype=np.int64)
    if con.ndim != 2 or con.shape[1] != 2:
        raise PackingError(f"contacts must have shape (M, 2), got {con.shape}")
    if not np.issubdtype(con.dtype, np.integer):
        if not np.all(np.isfinite(con)) or np.any(con != np.round(con)):
            rows = np.nonzero(~np.isfinite(con).all(1) | (con != np.round(con)).any(1))[0]
            raise PackingError(
                f"contacts must hold integer particle indices; contact(s) {rows[:20].tolist()} do not",
                contacts=rows,
            )
    con = con.astype(np.int64)
    out = np.nonzero((con < 0).any(1) | (con >= n).any(1))[0]
    if len(out):
        raise PackingError(
            f"contact(s) {out[:20].tolist()} name particles out of range 0..{n - 1}: "
            f"{con[out[:5]].tolist()}",
            contacts=out,
        )
    selfc = np.nonzero(con[:, 0] == con[:, 1])[0]
    if len(selfc):
        raise PackingError(
            f"contact(s) {selfc[:20].tolist()} join a particle to itself "
            f"(particles {con[selfc[:20], 0].tolist()})",
            contacts=selfc,
            particles=con[selfc, 0],
        )
    swapped = con[:, 0] > con[:, 1]
    if swapped.any():
        rows = np.nonzero(swapped)[0]
        raise PackingError(
            f"contacts must be ordered a < b; contact(s) {rows[:20].tolist()} are not "
            f"(e.g. {con[rows[0]].tolist()}); sort each pair with np.sort(contacts, axis=1)",
            contacts=rows,
        )
    _, first, counts = np.unique(row_keys(con), return_index=True, return_counts=True)
    if (counts > 1).any():
        dup_pairs = con[first[counts > 1]]
        rows = [int(i) for p in dup_pairs[:10] for i in np.nonzero((con == p).all(1))[0]]
        raise PackingError(
            f"duplicate contacts: pair(s) {dup_pairs[:10].tolist()} appear more than once "
            f"(contacts {rows[:20]})",
            contacts=rows,
        )
    return con


def _positive_volume(volume) -> float:
    try:
        vol = float(volume)
    except (TypeError, ValueError, OverflowError):
        raise PackingError(f"volume must be a positive number, got {volume!r}") from None
    if not (np.isfinite(vol) and vol > 0):
        raise PackingError(f"volume must be positive and finite, got {volume!r}")
    return vol


def coincident(xa: np.ndarray, xb: np.ndarray, size: np.ndarray | None = None) -> np.ndarray:
    """Indices of the rows of the centers ``xa``, ``xb`` (M, d) that coincide: closer than
    the round-off of their coordinates (:func:`roundoff`) or than ``_COINCIDENT_SIZE`` of
    ``size`` (M,), the sum of the two radii, when given. Relative: any units."""
    with np.errstate(over="ignore", invalid="ignore"):
        dist = vector_norms(xb - xa)
    coord = np.maximum(np.abs(xa).max(axis=1, initial=0.0), np.abs(xb).max(axis=1, initial=0.0))
    tol = roundoff(coord)
    if size is not None:
        tol = np.maximum(tol, _COINCIDENT_SIZE * size)
    return np.nonzero(dist <= tol)[0]


def _check_coincident(pos: np.ndarray, con: np.ndarray, rad: np.ndarray | None = None) -> None:
    """Raise for contacts whose centers coincide: closer than the round-off of their
    coordinates (``_COINCIDENT_ULPS`` ulps: the normal is undefined) or than
    ``_COINCIDENT_SIZE`` of the sum of their radii (duplicate particles). Both are relative:
    any units work."""
    if len(con) == 0:
        return
    size = None if rad is None else rad[con[:, 0]] + rad[con[:, 1]]
    bad = coincident(pos[con[:, 0]], pos[con[:, 1]], size)
    if len(bad):
        raise PackingError(
            f"contact(s) {fmt_ids(bad)} join particles at the same position "
            f"(pairs {con[bad[:5]].tolist()}): duplicate particles?",
            contacts=bad,
            particles=con[bad].ravel(),
        )


_UNITS_HINT = "; express the packing in other units (lengths between 1e-150 and 1e150)"


def _check_magnitudes(pos: np.ndarray, rad: np.ndarray) -> None:
    """Radii and coordinates must lie within ``[LENGTH_MIN, LENGTH_MAX]`` (see there); else
    a PackingError naming the particles and asking for other units."""
    small = np.nonzero(rad < LENGTH_MIN)[0]
    big = np.nonzero(rad > LENGTH_MAX)[0]
    far = np.nonzero(np.abs(pos).max(axis=1, initial=0.0) > LENGTH_MAX)[0]
    for what, ids, vals in (
        (f"radii below {LENGTH_MIN:g}", small, rad),
        (f"radii above {LENGTH_MAX:g}", big, rad),
        (f"coordinates above {LENGTH_MAX:g}", far, np.abs(pos).max(axis=1, initial=0.0)),
    ):
        if len(ids):
            raise PackingError(
                f"{what} at particle(s) {fmt_ids(ids)} ({vals[ids[:3]].tolist()}){_UNITS_HINT}",
                particles=ids,
            )


def _check_branch_lengths(pos: np.ndarray, con: np.ndarray) -> None:
    """Branch lengths ``|X^b - X^a|`` below ``LENGTH_MIN`` (their squares underflow) raise
    a PackingError naming the contacts."""
    if len(con) == 0:
        return
    lens = branch_lengths_np(pos, con)
    short = np.nonzero((lens < LENGTH_MIN) & (lens > 0))[0]
    if len(short):
        raise PackingError(
            f"contact(s) {fmt_ids(short)} have branch lengths below {LENGTH_MIN:g} "
            f"(pairs {con[short[:5]].tolist()}){_UNITS_HINT}",
            contacts=short,
            particles=con[short].ravel(),
        )


def _int_array(name: str, x, width: int) -> np.ndarray:
    arr = np.asarray(x)
    if arr.size == 0:
        return np.zeros((0, width), np.int64)
    if arr.ndim != 2 or arr.shape[1] != width:
        raise PackingError(f"{name} must have shape (M, {width}), got {arr.shape}")
    if not np.issubdtype(arr.dtype, np.integer):
        fl = arr.astype(np.float64)
        bad = ~np.isfinite(fl).all(1) | (fl != np.round(fl)).any(1)
        if bad.any():
            rows = np.nonzero(bad)[0]
            raise PackingError(
                f"{name} must hold integers; row(s) {rows[:20].tolist()} do not", contacts=rows
            )
    return arr.astype(np.int64)


def positions_and_radii(positions, radii) -> tuple[np.ndarray, np.ndarray]:
    """The checked float64 ``positions`` (N, d) and ``radii`` (N,) (a scalar radius is
    broadcast): shapes, dimension, finite values, positive radii within
    ``[LENGTH_MIN, LENGTH_MAX]`` and coordinates below ``LENGTH_MAX``."""
    pos = _as_float_array("positions", positions, "(N, d)")
    if pos.ndim != 2:
        raise PackingError(f"positions must have shape (N, d), got shape {pos.shape}")
    check_dim(pos.shape[1])
    _check_finite("positions", pos)
    rad = _as_float_array("radii", radii, "(N,)")
    if rad.ndim == 0:
        rad = np.full(pos.shape[0], float(rad))
    check_radii(rad, pos.shape[0])
    _check_magnitudes(pos, rad)
    return pos, rad


def check_radii(rad: np.ndarray, n: int) -> None:
    """Radii (N,): the shape, finite and positive values."""
    if rad.shape != (n,):
        raise PackingError(f"radii must have shape ({n},) to match positions, got {rad.shape}")
    _check_finite("radii", rad)
    bad = np.nonzero(rad <= 0)[0]
    if len(bad):
        raise PackingError(
            f"radii must be positive; particle(s) {bad[:20].tolist()} have {rad[bad[:5]].tolist()}",
            particles=bad,
        )


def given_contact_points(contact_points, m: int, d: int) -> np.ndarray:
    """Given contact points as a checked (M, d) float64 array."""
    cp = _as_float_array("contact_points", contact_points, "(M, d)")
    if cp.shape != (m, d):
        raise PackingError(f"contact_points must have shape ({m}, {d}), got {cp.shape}")
    _check_finite("contact_points", cp, kind="contacts")
    return cp


def check_max_overlap(gap: np.ndarray, con: np.ndarray, max_overlap: float | None) -> None:
    """Raise if a contact's overlap (``-gap``) is deeper than ``max_overlap`` (None: no check)."""
    if max_overlap is None or len(con) == 0:
        return
    deep = np.nonzero(gap < -max_overlap)[0]
    if len(deep):
        raise PackingError(
            f"{len(deep)} contact(s) overlap by more than {max_overlap}: "
            f"contacts {deep[:10].tolist()} (pairs {con[deep[:10]].tolist()}), "
            f"deepest overlap {-gap.min():.4g}",
            contacts=deep,
        )
