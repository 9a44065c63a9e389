"""Contact detection and contact-point rules, for free and periodic packings, in one place.

* :func:`detect_contacts` -- pairs of a free packing whose gap is at most a tolerance: KD-trees
  over size classes in normalised coordinates, the candidates counted (and bounded) before
  any is built; O(N log N) time, O(N) memory.
* :func:`detect_periodic_contacts` -- every (a, b, image) of a periodic cell within the
  tolerance: the centres wrapped into the cell plus ghost copies within reach of its faces
  (as many image layers as the reach needs, so tiny and oblique cells work) in one KD-tree;
  O(N log N) time and O(N) memory (O(N^{(d-1)/d}) ghosts for a large cell).
  :func:`minimum_images` gives the nearest image of given pairs.
* :func:`place_contact_points` -- the contact-point rules (``"center_line"``,
  ``"gap_middle"``), with the branch vector through the image for a periodic cell.
"""

from __future__ import annotations

import itertools
from typing import Literal

import numpy as np
from scipy.spatial import cKDTree

from .conventions import check_dim
from .errors import PackingError
from .packing_checks import (
    _check_gap_tolerance,
    _normalised,
    contact_gaps_np,
    row_keys,
    vector_norms,
)

ContactPointRule = Literal["center_line", "gap_middle"]

__all__ = [
    "ContactPointRule",
    "detect_contacts",
    "detect_periodic_contacts",
    "minimum_images",
    "place_contact_points",
]

#: contact detection refuses to build more candidate pairs than this many per particle (plus
#: a constant): a mistyped radius or gap tolerance would otherwise consider every pair
MAX_NEIGHBOURS = 128


def _size_classes(radii: np.ndarray) -> list[np.ndarray]:
    """Particle indices grouped by radius, a factor of 2 a class (smallest first)."""
    level = np.floor(np.log2(radii / radii.min())).astype(np.int64)
    order = np.argsort(level, kind="stable")
    cuts = np.nonzero(np.diff(level[order]))[0] + 1
    return np.split(order, cuts)


def detect_contacts(
    positions: np.ndarray,
    radii: np.ndarray,
    gap_tolerance: float = 0.0,
    *,
    max_neighbours: int = MAX_NEIGHBOURS,
) -> np.ndarray:
    """Pairs ``(a, b)``, ``a < b``, whose surface gap ``|X^b - X^a| - r_a - r_b`` is at most
    ``gap_tolerance`` (overlaps have negative gaps). O(N log N) with KD-trees.

    positions: (N, d); radii: (N,). Returns an int array (M, 2) sorted lexicographically.

    Scale-aware: the search runs in coordinates normalised by the packing's extent (any
    finite coordinates, any units; the gaps are then tested in the given coordinates), and
    particles are grouped by size (a factor 2 a group), each group searching the groups of
    smaller particles within its own reach, so that one huge radius does not make every
    pair a candidate. The candidate pairs are counted before any is built: more than
    ``max_neighbours`` a particle (a mistyped radius or gap tolerance) raises
    :class:`PackingError` naming the particle with the most candidates. A non-finite
    ``gap_tolerance`` raises too.
    """
    positions = np.asarray(positions, dtype=np.float64)
    radii = np.asarray(radii, dtype=np.float64)
    g = _check_gap_tolerance(gap_tolerance)
    n = len(radii)
    if n < 2:
        return np.zeros((0, 2), dtype=np.int64)
    xn, _, s = _normalised(positions)
    rn = radii / s
    reach_g = max(g / s, 0.0)
    groups = _size_classes(radii)
    rmax = [float(rn[idx].max()) for idx in groups]
    # the pairs of groups (i >= j) and their search radii, a little more than the reach so
    # that round-off in the normalised coordinates never loses a pair
    plan = [
        (i, j, (rmax[i] + rmax[j] + reach_g) * (1.0 + 1e-9))
        for i in range(len(groups))
        for j in range(i + 1)
    ]
    limit = int(max_neighbours) * n + 1024
    total, bounds = 0, []
    trees: dict[int, cKDTree] = {}

    def tree(i: int) -> cKDTree:
        if i not in trees:
            trees[i] = cKDTree(xn[groups[i]])
        return trees[i]

    for i, j, reach in plan:  # counted before any pair is built: a grid bound, else exact
        xi = xn[groups[i]] if len(groups) > 1 else xn
        per = _grid_neighbours(xi, xi if i == j else xn[groups[j]], reach)
        bounds.append(per)
        c = None if per is None else int(per.sum())
        if c is None or limit < c <= 16 * limit:  # the bound over-counts 3x-7x: count
            c = int(tree(i).count_neighbors(tree(j), reach))
        total += (c - len(groups[i])) // 2 if i == j else c
        if total > limit:
            raise _too_many_pairs(radii, s, groups, plan, bounds, (total, limit, g))
    found = []
    for i, j, reach in plan:
        if i == j:
            pr = tree(i).query_pairs(reach, output_type="ndarray")
            a, b = groups[i][pr[:, 0]], groups[i][pr[:, 1]]
        else:
            dm = tree(i).sparse_distance_matrix(tree(j), reach, output_type="ndarray")
            a, b = groups[i][dm["i"]], groups[j][dm["j"]]
        found.append(np.stack([np.minimum(a, b), np.maximum(a, b)], axis=1))
    pairs = np.concatenate(found).astype(np.int64)
    if len(pairs) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    gap = contact_gaps_np(positions, radii, pairs)
    pairs = pairs[gap <= g]
    order = np.lexsort((pairs[:, 1], pairs[:, 0]))
    return pairs[order]


def _grid_neighbours(xa: np.ndarray, xb: np.ndarray, reach: float) -> np.ndarray | None:
    """(A,) for each point of ``xa`` (A, d) an upper bound on the points of ``xb`` (B, d)
    within ``reach`` (both in ``[-1, 1]^d``): the points of B in the ``3^d`` grid cells of
    side ``reach`` around its own. O((A + B) log B) time, O(A + B) memory; ``None`` when
    the grid would be too fine to number (the KD-tree counts instead)."""
    d = xa.shape[1]
    m = 2.0 / reach + 4.0
    if not m < 2.0 ** (62 // d):
        return None
    weights = int(m) ** np.arange(d, dtype=np.int64)

    def keys(x):
        return (np.floor((x + 1.0) / reach).astype(np.int64) + 1) @ weights  # cells 1..m-2

    if xa is xb:
        kb, inv, nb = np.unique(keys(xb), return_inverse=True, return_counts=True)
        ka = kb
    else:
        kb, nb = np.unique(keys(xb), return_counts=True)
        ka, inv = np.unique(keys(xa), return_inverse=True)
    per_cell = np.zeros(len(ka), dtype=np.int64)
    for off in itertools.product((-1, 0, 1), repeat=d):
        key = ka + int(np.asarray(off, dtype=np.int64) @ weights)
        pos = np.minimum(np.searchsorted(kb, key), len(kb) - 1)
        hit = kb[pos] == key
        per_cell[hit] += nb[pos[hit]]
    return per_cell[inv.ravel()]


def _too_many_pairs(radii, s, groups, plan, bounds, what) -> PackingError:
    """The error for a search that would build ``total > limit`` candidate pairs, naming
    the particle with the most candidates (by the grid bounds: counted, not built)."""
    total, limit, g = what
    counts = np.zeros(len(radii), dtype=np.int64)
    for (i, _, _), per in zip(plan, bounds, strict=True):
        if per is not None:
            counts[groups[i]] += per  # the larger particle of a pair counts it
    worst = int(np.argmax(counts)) if counts.any() else int(np.argmax(radii))
    return PackingError(
        f"contact detection would consider {total} or more candidate pairs (limit {limit}): "
        f"particle {worst} (radius {radii[worst]:.6g}, the packing spans {2 * s:.6g}) "
        f"reaches up to {max(int(counts[worst]) - 1, 0)} particles with gap_tolerance={g:g}. "
        "Check that particle's radius and the gap tolerance, raise max_neighbours, or pass "
        "contacts=",
        particles=[worst],
    )


def place_contact_points(
    positions: np.ndarray,
    radii: np.ndarray,
    contacts: np.ndarray,
    rule: ContactPointRule = "center_line",
    branch: np.ndarray | None = None,
) -> np.ndarray:
    """Contact points X^c, shape (M, d), by a documented rule.

    * ``"center_line"``: on the center line at distance ``r_a`` from the center of ``a``
      (the paper's picture of touching disks);
    * ``"gap_middle"``: in the middle of the gap (or overlap) between the two surfaces,
      ``X^a + (r_a + g/2) n`` with ``g = |l| - r_a - r_b`` (as DEM codes such as YADE do).

    For touching particles both rules agree; with gaps they differ by ``g/2`` along ``n``.
    ``branch`` (M, d) overrides ``X^b - X^a`` (a periodic cell passes the branch vector
    through the image).
    """
    a, b = contacts[:, 0], contacts[:, 1]
    l = positions[b] - positions[a] if branch is None else branch
    dist = vector_norms(l)
    n = l / dist[:, None]
    if rule == "center_line":
        s = radii[a]
    elif rule == "gap_middle":
        s = radii[a] + 0.5 * (dist - radii[a] - radii[b])
    else:
        raise PackingError(
            f"unknown contact point rule {rule!r}: use 'center_line' or 'gap_middle'"
        )
    return positions[a] + s[:, None] * n


# --------------------------------------------------------------------------- periodic cells


def _check_cell(cell, d: int | None = None) -> np.ndarray:
    try:
        c = np.asarray(cell, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise PackingError(
            f"cell must be a numeric (d, d) array of lattice vectors: {exc}"
        ) from exc
    if c.ndim == 1:  # lengths of an orthogonal box
        c = np.diag(c)
    if c.ndim != 2 or c.shape[0] != c.shape[1]:
        raise PackingError(f"cell must have shape (d, d) (lattice vectors as rows), got {c.shape}")
    check_dim(c.shape[0])
    if d is not None and c.shape[0] != d:
        raise PackingError(
            f"cell is {c.shape[0]}-dimensional but the positions are {d}-dimensional"
        )
    if not np.all(np.isfinite(c)):
        raise PackingError("cell has NaN or infinite entries")
    s = float(np.abs(c).max())
    cn = c / s if s > 0 else c  # judged in units of the cell's size: any units work
    det = float(np.linalg.det(cn))
    scale = float(np.prod(np.linalg.norm(cn, axis=1)))
    if scale == 0.0 or abs(det) <= 1e-12 * scale:  # relative to the product of the row norms
        raise PackingError(
            f"cell is singular (det = {det:.3g} x {s:.3g}^{len(c)}): its lattice vectors "
            "are dependent"
        )
    with np.errstate(over="ignore", under="ignore"):
        vol = abs(det) * np.float64(s) ** len(c)
    if not np.isfinite(vol) or vol < np.finfo(np.float64).tiny:
        raise PackingError(
            f"the cell's volume ({abs(det):.3g} x {s:.3g}^{len(c)}) is not a normal float64 "
            "number; express the packing in other units"
        )
    return c


def _widths(cell: np.ndarray) -> np.ndarray:
    """Distance between opposite faces of the cell, along each lattice direction (d,)."""
    recip = np.linalg.inv(cell)  # columns b_j with a_i . b_j = delta_ij
    return 1.0 / np.linalg.norm(recip, axis=0)


def _wrap(pos: np.ndarray, cell: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centers wrapped into the cell and the integer shifts s with pos = wrapped + s @ cell."""
    frac = pos @ np.linalg.inv(cell)
    shift = np.floor(frac)
    frac = frac - shift
    frac[frac >= 1.0] -= 1.0  # round-off at the upper face
    return frac @ cell, shift.astype(np.int64)


def _canonical(con: np.ndarray, img: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Order each contact as a <= b; for a == b make the first non-zero image entry positive."""
    con = con.copy()
    img = img.copy()
    swap = con[:, 0] > con[:, 1]
    con[swap] = con[swap][:, ::-1]
    img[swap] = -img[swap]
    same = con[:, 0] == con[:, 1]
    if same.any():
        nz = img[same] != 0
        first = np.argmax(nz, axis=1)
        sign = np.sign(img[same][np.arange(same.sum()), first])
        img[same] = img[same] * np.where(sign < 0, -1, 1)[:, None]
    return con, img


def _sort_contacts(con: np.ndarray, img: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    keys = [img[:, k] for k in range(img.shape[1] - 1, -1, -1)] + [con[:, 1], con[:, 0]]
    order = np.lexsort(keys)
    return con[order], img[order]


def minimum_images(positions, cell, contacts) -> np.ndarray:
    """The image (M, d) of b nearest to a for each pair (a, b) of ``contacts`` (M, 2).

    Exact for any cell: the nearest-image search checks the shifts around the rounded
    fractional separation."""
    pos = np.asarray(positions, dtype=np.float64)
    cell = _check_cell(cell, pos.shape[1])
    s = float(np.abs(cell).max())
    pos, cell = pos / s, cell / s  # in units of the cell's size (the tie test below)
    con = np.asarray(contacts, dtype=np.int64).reshape(-1, 2)
    d = pos.shape[1]
    dx = pos[con[:, 1]] - pos[con[:, 0]]
    frac = dx @ np.linalg.inv(cell)
    base = -np.round(frac)
    offsets = np.array(np.meshgrid(*[[-1, 0, 1]] * d, indexing="ij")).reshape(d, -1).T
    best = np.full(len(con), np.inf)
    img = np.zeros((len(con), d), dtype=np.int64)
    for off in offsets:  # 3^d candidate shifts, vectorized over contacts
        k = base + off
        dist = np.linalg.norm(dx + k @ cell, axis=1)
        better = dist < best - 1e-12  # relative to the cell (of size 1 here): ties keep the first
        best = np.where(better, dist, best)
        img[better] = k[better].astype(np.int64)
    return img


def detect_periodic_contacts(
    positions, radii, cell, gap_tolerance: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """Contacts of a periodic packing: every (a, b, image) with surface gap
    ``|X^b + image @ cell - X^a| - r_a - r_b <= gap_tolerance`` (overlaps count).

    positions (N, d), radii (N,), cell (d, d) rows. Returns ``contacts`` (M, 2) int with
    a <= b and ``image`` (M, d) int (images relative to the positions as given, wrapped or
    not), canonical and sorted (see the module docstring). O(N log N) with one KD-tree over
    the wrapped centers and their ghost copies near the faces."""
    pos = np.asarray(positions, dtype=np.float64)
    rad = np.asarray(radii, dtype=np.float64)
    d = pos.shape[1]
    cell = _check_cell(cell, d)
    n = len(pos)
    empty = (np.zeros((0, 2), np.int64), np.zeros((0, d), np.int64))
    if n == 0:
        return empty
    # the search runs in units of the cell's size (any finite coordinates, any units); the
    # gaps are then tested in the given coordinates
    s = float(np.abs(cell).max())
    wpos, shift = _wrap(pos / s, cell / s)
    reach = 2.0 * float(rad.max()) / s + max(float(gap_tolerance) / s, 0.0)
    given_cell, cell = cell, cell / s
    widths = _widths(cell)
    pad = reach / widths  # fractional padding per lattice direction
    layers = np.ceil(pad).astype(int)
    frac = wpos @ np.linalg.inv(cell)
    grids = [np.arange(-m, m + 1) for m in layers]
    shifts = np.array(np.meshgrid(*grids, indexing="ij")).reshape(d, -1).T
    shifts = shifts[np.argsort(np.abs(shifts).sum(1), kind="stable")]  # the zero shift first
    ext_pos, ext_pid, ext_shift = [wpos], [np.arange(n)], [np.zeros((n, d), np.int64)]
    for k in shifts[1:]:
        f = frac + k
        keep = np.all((f >= -pad) & (f <= 1.0 + pad), axis=1)
        if keep.any():
            idx = np.nonzero(keep)[0]
            ext_pos.append(wpos[idx] + k @ cell)
            ext_pid.append(idx)
            ext_shift.append(np.broadcast_to(k, (len(idx), d)).astype(np.int64))
    ext_pos = np.concatenate(ext_pos)
    ext_pid = np.concatenate(ext_pid)
    ext_shift = np.concatenate(ext_shift)
    tree = cKDTree(ext_pos)
    pairs = tree.query_pairs(reach * (1.0 + 1e-12), output_type="ndarray")
    if len(pairs) == 0:
        return empty
    pairs = pairs[(pairs[:, 0] < n) | (pairs[:, 1] < n)]
    i, j = pairs[:, 0], pairs[:, 1]
    con = np.stack([ext_pid[i], ext_pid[j]], axis=1)
    img_w = ext_shift[j] - ext_shift[i]
    ok = ~((con[:, 0] == con[:, 1]) & np.all(img_w == 0, axis=1))
    con, img_w = con[ok], img_w[ok]
    con, img_w = _canonical(con, img_w)
    # image relative to the given positions: X_w = X - s @ cell
    img = img_w + shift[con[:, 0]] - shift[con[:, 1]]
    key = np.concatenate([con, img], axis=1)
    key = key[np.unique(row_keys(key), return_index=True)[1]]  # = np.unique(key, axis=0)
    con, img = key[:, :2], key[:, 2:]
    l = pos[con[:, 1]] + img @ given_cell - pos[con[:, 0]]
    gap = vector_norms(l) - rad[con[:, 0]] - rad[con[:, 1]]
    keep = gap <= gap_tolerance
    return _sort_contacts(con[keep], img[keep])


def _place_points(pos, rad, cell, con, img, rule: str) -> np.ndarray:
    """Contact points by :func:`jaxgran.packing.place_contact_points`, with the branch
    vector taken through the image."""
    branch = pos[con[:, 1]] + img @ cell - pos[con[:, 0]]
    return place_contact_points(pos, rad, con, rule, branch=branch)
