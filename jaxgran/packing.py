"""Packing: particles, contacts and the contact geometry of Chang & Liao (1990).

Shapes: N particles, M contacts, d dimensions (2 or 3). See :mod:`jaxgran.conventions`
for signs and the meaning of ``X`` (positions measured from the packing's origin).
"""

from __future__ import annotations

import itertools
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np
from scipy.spatial import ConvexHull, QhullError, cKDTree

from .conventions import check_dim, device_resident, float64, pytree_dataclass
from .errors import PackingError, fmt_ids

ContactPointRule = Literal["center_line", "gap_middle"]

__all__ = ["Packing", "detect_contacts", "place_contact_points"]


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
#: contact detection refuses to build more candidate pairs than this many per particle (plus
#: a constant): a mistyped radius or gap tolerance would otherwise consider every pair
MAX_NEIGHBOURS = 128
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


def _sphere_samples(d: int) -> np.ndarray:
    if d == 2:
        t = np.linspace(0, 2 * np.pi, 32, endpoint=False)
        return np.stack([np.cos(t), np.sin(t)], 1)
    g = np.array(np.meshgrid(*[[-1, 0, 1]] * 3)).reshape(3, -1).T
    g = g[np.abs(g).sum(1) > 0].astype(float)
    return g / np.linalg.norm(g, axis=1, keepdims=True)


def _hull_volume_and_centroid(positions: np.ndarray, radii: np.ndarray) -> tuple[float, np.ndarray]:
    """Volume (area in 2D) and centroid of the convex hull of the particle centers.

    When the centers are degenerate (fewer than d + 1, or all on a line/plane) the hull of
    the particles themselves (sampled surfaces) is used instead. Computed in coordinates
    normalised by the packing's extent (any units); a volume that float64 cannot hold
    raises :class:`PackingError`."""
    d = positions.shape[1]
    xn, mid, s = _normalised(positions)
    rn = radii / s
    try:
        hull = ConvexHull(xn)
        pts = xn
    except (QhullError, ValueError):
        pts = (xn[:, None, :] + rn[:, None, None] * _sphere_samples(d)[None]).reshape(-1, d)
        try:
            hull = ConvexHull(pts)
        except (QhullError, ValueError) as exc:
            raise PackingError("cannot form a volume for this packing; pass volume=") from exc
    inner = pts[hull.vertices].mean(axis=0)
    simp = pts[hull.simplices]  # (F, d, d)
    edges = simp - inner[None, None, :]
    vols = np.abs(np.linalg.det(edges)) / (2.0 if d == 2 else 6.0)
    cents = (simp.sum(axis=1) + inner) / (d + 1)
    with np.errstate(over="ignore"):
        volume = float(hull.volume) * s**d
    if not np.isfinite(volume) or volume <= 0:
        raise PackingError(
            f"the volume of the convex hull ({float(hull.volume):.6g} x {s:.6g}^{d}) is not a "
            f"positive float64 number{_UNITS_HINT}, or pass volume="
        )
    return volume, mid + s * ((cents * vols[:, None]).sum(0) / vols.sum())


class ContactStatistics:
    """Sizes and statistics shared by :class:`Packing` and
    :class:`jaxgran.periodic.PeriodicPacking` (they need ``positions``, ``contacts``,
    ``radii``, ``volume`` and ``normals``)."""

    @property
    def dim(self) -> int:
        """d: 2 for disks, 3 for spheres."""
        return int(self.positions.shape[1])

    @property
    def num_particles(self) -> int:
        return int(self.positions.shape[0])

    @property
    def num_contacts(self) -> int:
        return int(self.contacts.shape[0])

    def contacts_per_particle(self) -> np.ndarray:
        """(N,) number of contacts of each particle (a periodic self-image contact counts twice)."""
        c = np.asarray(self.contacts)
        return np.bincount(c.ravel(), minlength=self.num_particles)

    def coordination_number(self) -> float:
        """Mean coordination ``2 M / N``."""
        return 2.0 * self.num_contacts / self.num_particles

    def rattlers(self) -> np.ndarray:
        """Indices of particles with no contact."""
        return np.nonzero(self.contacts_per_particle() == 0)[0]

    @float64(transformable=False)
    def fabric_tensor(self) -> np.ndarray:
        """(d, d) fabric tensor ``phi_ij = (1/M) sum_c n_i n_j`` (trace 1; isotropic = I/d)."""
        n = np.asarray(self.normals)
        return n.T @ n / max(len(n), 1)

    @float64(transformable=False)
    def packing_fraction(self) -> float:
        """Solid volume of the particles over V (overlaps not subtracted)."""
        r = np.asarray(self.radii)
        solid = np.pi * r**2 if self.dim == 2 else 4.0 / 3.0 * np.pi * r**3
        return float(solid.sum() / float(self.volume))


@device_resident
@pytree_dataclass(static=("contact_point_rule", "gap_tolerance"))
class Packing(ContactStatistics):
    """A packing of rigid disks (2D) or spheres (3D) and its contacts. A JAX pytree.

    Construct with :meth:`Packing.from_arrays` (validates, detects contacts and places
    contact points) or directly with every field (validated too).

    Fields (N particles, M contacts, d = 2 or 3):
        positions: (N, d) particle centers in the user's frame and units.
        radii: (N,) particle radii (> 0).
        contacts: (M, 2) int, pairs ``(a, b)`` with ``a < b``.
        contact_points: (M, d) contact points ``X^c`` in the user's frame.
        volume: () the assembly volume V (an area in 2D).
        origin: (d,) the centroid from which ``X`` is measured.
        contact_point_rule: how the contact points were placed (``"given"`` if by the user).
        gap_tolerance: the gap up to which pairs counted as contacts (``None`` if given).
    """

    positions: jax.Array
    radii: jax.Array
    contacts: jax.Array
    contact_points: jax.Array
    volume: jax.Array
    origin: jax.Array
    contact_point_rule: str = "given"
    gap_tolerance: float | None = None

    def __post_init__(self):
        if any(isinstance(v, jax.core.Tracer) for v in (self.positions, self.radii)):
            return
        validate(self)

    # ------------------------------------------------------------------ constructors

    @classmethod
    def from_arrays(
        cls,
        positions,
        radii,
        contacts=None,
        *,
        contact_points=None,
        contact_point_rule: ContactPointRule = "center_line",
        gap_tolerance: float = 0.0,
        volume: float | None = None,
        origin=None,
        max_overlap: float | None = None,
    ) -> Packing:
        """Build and validate a packing from arrays.

        Args:
            positions: (N, d) centers. radii: (N,) or a scalar for equal particles.
            contacts: (M, 2) pairs; ``None`` detects pairs whose gap is at most
                ``gap_tolerance`` (in length units; overlaps count as contacts).
            contact_points: (M, d) given contact points; else placed by
                ``contact_point_rule`` (see :func:`place_contact_points`).
            volume: V; default the volume (area in 2D) of the convex hull of the centers.
            origin: (d,) the centroid; default the centroid of that hull (or the mean of the
                centers when ``volume`` is given).
            max_overlap: if given, an overlap deeper than this raises, naming the pairs.
        """
        with jax.enable_x64(True):
            pos = _as_float_array("positions", positions, "(N, d)")
            if pos.ndim != 2:
                raise PackingError(f"positions must have shape (N, d), got shape {pos.shape}")
            check_dim(pos.shape[1])
            _check_finite("positions", pos)
            rad = _as_float_array("radii", radii, "(N,)")
            if rad.ndim == 0:
                rad = np.full(pos.shape[0], float(rad))
            if rad.shape != (pos.shape[0],):
                raise PackingError(
                    f"radii must have shape ({pos.shape[0]},) to match positions, got {rad.shape}"
                )
            _check_finite("radii", rad)
            bad = np.nonzero(rad <= 0)[0]
            if len(bad):
                raise PackingError(
                    f"radii must be positive; particle(s) {bad[:20].tolist()} have "
                    f"{rad[bad[:5]].tolist()}",
                    particles=bad,
                )
            _check_magnitudes(pos, rad)
            given_contacts = contacts is not None
            if contacts is None:
                con = detect_contacts(pos, rad, gap_tolerance)
            else:
                con = _check_contacts(np.asarray(contacts), pos.shape[0])
            _check_coincident(pos, con, rad)
            _check_branch_lengths(pos, con)
            if contact_points is None:
                cp = place_contact_points(pos, rad, con, contact_point_rule)
                rule = contact_point_rule
            else:
                cp = _as_float_array("contact_points", contact_points, "(M, d)")
                if cp.shape != (len(con), pos.shape[1]):
                    raise PackingError(
                        f"contact_points must have shape ({len(con)}, {pos.shape[1]}), "
                        f"got {cp.shape}"
                    )
                rule = "given"
            if max_overlap is not None and len(con):
                gap = contact_gaps_np(pos, rad, con)
                deep = np.nonzero(gap < -max_overlap)[0]
                if len(deep):
                    raise PackingError(
                        f"{len(deep)} contact(s) overlap by more than {max_overlap}: "
                        f"contacts {deep[:10].tolist()} (pairs {con[deep[:10]].tolist()}), "
                        f"deepest overlap {-gap.min():.4g}",
                        contacts=deep,
                    )
            if volume is None:
                vol, cen = _hull_volume_and_centroid(pos, rad)
            else:
                vol = _positive_volume(volume)
                cen = pos.mean(axis=0)
            if origin is not None:
                cen = _as_float_array("origin", origin, "(d,)")
            put = jax.device_put  # no per-shape compile, unlike jnp.asarray
            return cls(
                positions=put(pos),
                radii=put(rad),
                contacts=put(np.asarray(con, dtype=np.int64).reshape(-1, 2)),
                contact_points=put(
                    np.asarray(cp, dtype=np.float64).reshape(len(con), pos.shape[1])
                ),
                volume=put(np.float64(vol)),
                origin=put(np.asarray(cen, dtype=np.float64)),
                contact_point_rule=rule,
                gap_tolerance=None if given_contacts else float(gap_tolerance),
            )

    def replace(self, **changes) -> Packing:
        """A copy with some fields changed (validated again)."""
        import dataclasses

        return dataclasses.replace(self, **changes)

    # ------------------------------------------------------------------ geometry (eqns 21-28)

    @property
    @float64
    def X(self) -> jax.Array:
        """(N, d) particle centers measured from the origin (the paper's ``X^a``)."""
        return self.positions - self.origin

    @property
    @float64
    def contact_X(self) -> jax.Array:
        """(M, d) contact points measured from the origin (``X^c``)."""
        return self.contact_points - self.origin

    @property
    @float64
    def branch_vector(self) -> jax.Array:
        """(M, d) fabric (branch) vector ``l^c = X^b - X^a`` (eqn 21)."""
        X = self.X
        return X[self.contacts[:, 1]] - X[self.contacts[:, 0]]

    @property
    @float64
    def normals(self) -> jax.Array:
        """(M, d) unit contact normals from a to b (``l / |l|``)."""
        l = self.branch_vector
        return l / jnp.linalg.norm(l, axis=1, keepdims=True)

    @property
    @float64
    def fabric_J(self) -> jax.Array:
        """(M, d, d) second-order fabric ``J_jk = X^b_j X^b_k - X^a_j X^a_k`` (eqn 28)."""
        X = self.X
        Xa, Xb = X[self.contacts[:, 0]], X[self.contacts[:, 1]]
        return Xb[:, :, None] * Xb[:, None, :] - Xa[:, :, None] * Xa[:, None, :]

    @property
    @float64
    def r_ac(self) -> jax.Array:
        """(M, d) ``r^ac = X^c - X^a`` (eqn 22)."""
        return self.contact_points - self.positions[self.contacts[:, 0]]

    @property
    @float64
    def r_bc(self) -> jax.Array:
        """(M, d) ``r^bc = X^c - X^b`` (eqn 22)."""
        return self.contact_points - self.positions[self.contacts[:, 1]]

    @property
    @float64
    def gaps(self) -> jax.Array:
        """(M,) surface gaps ``|l| - r_a - r_b`` (negative for overlaps)."""
        l = self.branch_vector
        return (
            jnp.linalg.norm(l, axis=1)
            - self.radii[self.contacts[:, 0]]
            - self.radii[self.contacts[:, 1]]
        )

    # ------------------------------------------------------------------ statistics

    @float64(transformable=False)
    def normal_angles(self) -> np.ndarray:
        """2D: (M,) contact-normal angles in [0, pi) (a direction and its opposite are one).
        3D: (M, 2) polar angle in [0, pi/2] and azimuth in (-pi, pi] of the normal pointing
        into the upper half space."""
        n = np.asarray(self.normals)
        if self.dim == 2:
            return np.mod(np.arctan2(n[:, 1], n[:, 0]), np.pi)
        n = np.where(n[:, 2:3] < 0, -n, n)
        return np.stack([np.arccos(np.clip(n[:, 2], -1, 1)), np.arctan2(n[:, 1], n[:, 0])], 1)

    def summary(self) -> dict:
        """Particles, contacts, coordination, packing fraction, fabric tensor and rattlers."""
        return {
            "dimension": self.dim,
            "particles": self.num_particles,
            "contacts": self.num_contacts,
            "mean_coordination": self.coordination_number(),
            "volume": float(self.volume),
            "packing_fraction": self.packing_fraction(),
            "fabric_tensor": self.fabric_tensor().tolist(),
            "rattlers": self.rattlers().tolist(),
            "contact_point_rule": self.contact_point_rule,
            "gap_tolerance": self.gap_tolerance,
        }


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
    _, first, counts = np.unique(con, axis=0, return_index=True, return_counts=True)
    if (counts > 1).any():
        dup_pairs = np.unique(con, axis=0)[counts > 1]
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


def validate(p: Packing) -> None:
    """Check a packing's fields; raise :class:`PackingError` naming what is wrong and where."""
    pos = np.asarray(p.positions, dtype=np.float64)
    if pos.ndim != 2:
        raise PackingError(f"positions must have shape (N, d), got {pos.shape}")
    check_dim(pos.shape[1])
    _check_finite("positions", pos)
    rad = np.asarray(p.radii, dtype=np.float64)
    if rad.shape != (pos.shape[0],):
        raise PackingError(f"radii must have shape ({pos.shape[0]},), got {rad.shape}")
    _check_finite("radii", rad)
    bad = np.nonzero(rad <= 0)[0]
    if len(bad):
        raise PackingError(
            f"radii must be positive; particle(s) {bad[:20].tolist()}", particles=bad
        )
    _check_magnitudes(pos, rad)
    con = _check_contacts(np.asarray(p.contacts), pos.shape[0])
    _check_coincident(pos, con, rad)
    _check_branch_lengths(pos, con)
    cp = np.asarray(p.contact_points, dtype=np.float64)
    if cp.shape != (len(con), pos.shape[1]):
        raise PackingError(
            f"contact_points must have shape ({len(con)}, {pos.shape[1]}), got {cp.shape}"
        )
    _check_finite("contact_points", cp, kind="contacts")
    vol = float(np.asarray(p.volume))
    if not np.isfinite(vol) or vol <= 0:
        raise PackingError(f"volume must be positive and finite, got {vol}")
    org = np.asarray(p.origin, dtype=np.float64)
    if org.shape != (pos.shape[1],) or not np.all(np.isfinite(org)):
        raise PackingError(f"origin must be a finite ({pos.shape[1]},) vector, got {org}")
