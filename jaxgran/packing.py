"""Packing: particles, contacts and the contact geometry of Chang & Liao (1990).

Shapes: N particles, M contacts, d dimensions (2 or 3). See :mod:`jaxgran.conventions`
for signs and the meaning of ``X`` (positions measured from the packing's origin).

Construction is shared with :class:`jaxgran.periodic.PeriodicPacking`: the validation
helpers live in :mod:`jaxgran.packing_checks`, contact detection and the contact-point
rules in :mod:`jaxgran.contact_detection` (their public names are re-exported here).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from scipy.spatial import ConvexHull, QhullError

from .contact_detection import (  # noqa: F401  (re-exported)
    MAX_NEIGHBOURS,
    ContactPointRule,
    detect_contacts,
    place_contact_points,
)
from .conventions import check_dim, device_resident, float64, pytree_dataclass
from .errors import PackingError
from .packing_checks import (  # noqa: F401  (re-exported)
    _COINCIDENT_SIZE,
    _COINCIDENT_ULPS,
    _UNITS_HINT,
    LENGTH_MAX,
    LENGTH_MIN,
    _as_float_array,
    _check_branch_lengths,
    _check_coincident,
    _check_contacts,
    _check_finite,
    _check_magnitudes,
    _normalised,
    _positive_volume,
    branch_lengths_np,
    check_max_overlap,
    check_radii,
    coincident,
    contact_gaps_np,
    given_contact_points,
    positions_and_radii,
    roundoff,
    row_norms,
    vector_norms,
)

__all__ = ["ContactStatistics", "Packing", "detect_contacts", "place_contact_points"]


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
            pos, rad = positions_and_radii(positions, radii)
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
                cp = given_contact_points(contact_points, len(con), pos.shape[1])
                rule = "given"
            if max_overlap is not None and len(con):
                check_max_overlap(contact_gaps_np(pos, rad, con), con, max_overlap)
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


def validate(p: Packing) -> None:
    """Check a packing's fields; raise :class:`PackingError` naming what is wrong and where."""
    pos = np.asarray(p.positions, dtype=np.float64)
    if pos.ndim != 2:
        raise PackingError(f"positions must have shape (N, d), got {pos.shape}")
    check_dim(pos.shape[1])
    _check_finite("positions", pos)
    rad = np.asarray(p.radii, dtype=np.float64)
    check_radii(rad, pos.shape[0])
    _check_magnitudes(pos, rad)
    con = _check_contacts(np.asarray(p.contacts), pos.shape[0])
    _check_coincident(pos, con, rad)
    _check_branch_lengths(pos, con)
    given_contact_points(p.contact_points, len(con), pos.shape[1])
    vol = float(np.asarray(p.volume))
    if not np.isfinite(vol) or vol <= 0:
        raise PackingError(f"volume must be positive and finite, got {vol}")
    org = np.asarray(p.origin, dtype=np.float64)
    if org.shape != (pos.shape[1],) or not np.all(np.isfinite(org)):
        raise PackingError(f"origin must be a finite ({pos.shape[1]},) vector, got {org}")
