"""Periodic packings: a cell of disks (2D) or spheres (3D) repeated in every direction.

Shapes: N particles in the cell, M contacts, d dimensions (2 or 3). Signs and dof layout as in
:mod:`jaxgran.conventions`.

The cell
--------
``cell`` (d, d) holds the lattice vectors **as rows**: the images of particle ``p`` sit at
``X^p + k @ cell`` for every integer vector ``k``. An orthogonal box ``diag(Lx, Ly[, Lz])``
is the common case; any non-singular cell is allowed. The volume (an area in 2D) is
``V = |det cell|``.

Contacts through images
-----------------------
A contact ``c`` joins particle ``a`` and the image ``image[c]`` (an integer (d,) vector) of
particle ``b``; its branch vector is ::

    l = X^b + image @ cell - X^a

and its normal ``n = l / |l|`` points from a to that image of b. Pairs are stored with
``a <= b``. ``a == b`` is a particle touching one of its own images (small cells, e.g. one
particle per primitive cell of a lattice); then ``image != 0``, and of the two equivalent
descriptions ``(a, a, k)`` and ``(a, a, -k)`` the one whose first non-zero entry of ``k`` is
positive is kept. The same pair may touch through several images (several contacts, each
with its own ``image``). Contact points ``X^c`` are stored in the frame of particle ``a``
(``r^ac = X^c - X^a``, ``r^bc = X^c - (X^b + image @ cell)``).

Contact detection
-----------------
:func:`detect_periodic_contacts` wraps the centers into the cell, adds ghost copies of the
particles within reach of the cell's faces (as many layers of images as the reach needs, so
tiny and oblique cells work), and queries one KD-tree: O(N log N) time, with O(N^{(d-1)/d})
ghosts for a large cell.

Generators
----------
:func:`hexagonal_lattice` (2D triangular lattice, rectangular cell or one-particle primitive
cell), :func:`square_lattice`, :func:`cubic_lattice` (simple cubic or fcc, 3D),
:func:`jittered_hexagonal` (a perturbed lattice with gap-tolerance contacts) and
:func:`random_jammed` / :func:`jam` (soft harmonic disks or spheres compressed in a periodic
box and relaxed by FIRE over a neighbour list, :mod:`jaxgran.packings.jam`, deterministic by
seed). The lattices of :mod:`jaxgran.packings.lattices` take ``periodic=True``;
:func:`square_lattice` and :func:`cubic_lattice` (``kind="simple"``) are thin wrappers of them,
and :func:`remove_rattlers` of :func:`jaxgran.packings.remove_rattlers` (one implementation,
``(packing, info)``, for free and periodic packings).
"""

from __future__ import annotations

import dataclasses
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np
from scipy.spatial import cKDTree

from .conventions import check_dim, device_resident, float64, pytree_dataclass
from .errors import ConvergenceError, PackingError
from .packing import (
    ContactPointRule,
    ContactStatistics,
    coincident,
    place_contact_points,
    vector_norms,
)
from .packings.jam import SoftSpheres, fire
from .packings.lattices import simple_cubic, square_disks
from .packings.rattlers import remove_rattlers as _remove_rattlers

__all__ = [
    "JamResult",
    "PeriodicPacking",
    "cubic_lattice",
    "detect_periodic_contacts",
    "hexagonal_lattice",
    "jam",
    "jittered_hexagonal",
    "minimum_images",
    "random_jammed",
    "remove_rattlers",
    "square_lattice",
]


# --------------------------------------------------------------------------- cell helpers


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
    key = np.unique(key, axis=0)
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


# --------------------------------------------------------------------------- the packing


@device_resident
@pytree_dataclass(static=("contact_point_rule", "gap_tolerance"))
class PeriodicPacking(ContactStatistics):
    """A periodic cell of rigid disks (2D) or spheres (3D) and its contacts. A JAX pytree.

    Construct with :meth:`PeriodicPacking.from_arrays` (validates, detects contacts through
    the images, places contact points) or with every field (validated too).

    Fields (N particles, M contacts, d = 2 or 3):
        positions: (N, d) particle centers (anywhere; images are relative to these).
        radii: (N,) radii (> 0).
        cell: (d, d) lattice vectors as rows.
        contacts: (M, 2) int pairs ``(a, b)`` with ``a <= b``.
        image: (M, d) int: the contact joins a to ``X^b + image @ cell``.
        contact_points: (M, d) contact points in the frame of particle a.
        contact_point_rule: how the points were placed (``"given"`` if by the user).
        gap_tolerance: the gap up to which pairs counted as contacts (``None`` if given).
    """

    positions: jax.Array
    radii: jax.Array
    cell: jax.Array
    contacts: jax.Array
    image: jax.Array
    contact_points: jax.Array
    contact_point_rule: str = "given"
    gap_tolerance: float | None = None

    def __post_init__(self):
        if any(isinstance(v, jax.core.Tracer) for v in (self.positions, self.radii, self.cell)):
            return
        validate_periodic(self)

    # ------------------------------------------------------------------ constructors

    @classmethod
    def from_arrays(
        cls,
        positions,
        radii,
        cell,
        contacts=None,
        image=None,
        *,
        contact_points=None,
        contact_point_rule: ContactPointRule = "center_line",
        gap_tolerance: float = 0.0,
        wrap: bool = True,
        max_overlap: float | None = None,
    ) -> PeriodicPacking:
        """Build and validate a periodic packing.

        Args:
            positions: (N, d) centers. radii: (N,) or a scalar.
            cell: (d, d) lattice vectors as rows, or (d,) box lengths of an orthogonal box.
            contacts: (M, 2) pairs; ``None`` detects every pair (through any image) whose gap
                is at most ``gap_tolerance``.
            image: (M, d) integer images of the given contacts; ``None`` takes the nearest
                image of b to a (:func:`minimum_images`).
            contact_points: (M, d) given points (frame of a); else by ``contact_point_rule``
                (``"center_line"``: ``X^a + r_a n``; ``"gap_middle"``: the middle of the gap).
            wrap: move the centers into the cell first (images are then relative to the
                wrapped centers).
            max_overlap: if given, an overlap deeper than this raises, naming the contacts.
        """
        with jax.enable_x64(True):
            pos = np.asarray(positions, dtype=np.float64) if positions is not None else None
            if pos is None or pos.ndim != 2:
                raise PackingError(
                    f"positions must have shape (N, d), got {None if pos is None else pos.shape}"
                )
            check_dim(pos.shape[1])
            d = pos.shape[1]
            _finite_rows("positions", pos)
            c = _check_cell(cell, d)
            rad = np.asarray(radii, dtype=np.float64)
            if rad.ndim == 0:
                rad = np.full(len(pos), float(rad))
            if rad.shape != (len(pos),):
                raise PackingError(f"radii must have shape ({len(pos)},), got {rad.shape}")
            _finite_rows("radii", rad)
            bad = np.nonzero(rad <= 0)[0]
            if len(bad):
                raise PackingError(
                    f"radii must be positive; particle(s) {bad[:20].tolist()}", particles=bad
                )
            if wrap:
                pos, _ = _wrap(pos, c)
            given = contacts is not None
            if contacts is None:
                if image is not None:
                    raise PackingError("image= given without contacts=")
                con, img = detect_periodic_contacts(pos, rad, c, gap_tolerance)
            else:
                con = _int_array("contacts", contacts, 2)
                if image is None:
                    img = minimum_images(pos, c, con) if len(con) else np.zeros((0, d), np.int64)
                else:
                    img = _int_array("image", image, d)
                    if len(img) != len(con):
                        raise PackingError(
                            f"image has {len(img)} rows but there are {len(con)} contacts"
                        )
            if contact_points is None:
                _check_structure(pos, c, con, img, rad)
                cp = _place_points(pos, rad, c, con, img, contact_point_rule)
                rule = contact_point_rule
            else:
                cp = np.asarray(contact_points, dtype=np.float64).reshape(-1, d)
                rule = "given"
            if max_overlap is not None and len(con):
                l = pos[con[:, 1]] + img @ c - pos[con[:, 0]]
                gap = np.linalg.norm(l, axis=1) - rad[con[:, 0]] - rad[con[:, 1]]
                deep = np.nonzero(gap < -max_overlap)[0]
                if len(deep):
                    raise PackingError(
                        f"{len(deep)} contact(s) overlap by more than {max_overlap}: contacts "
                        f"{deep[:10].tolist()}, deepest overlap {-gap.min():.4g}",
                        contacts=deep,
                    )
            return cls(
                positions=jnp.asarray(pos),
                radii=jnp.asarray(rad),
                cell=jnp.asarray(c),
                contacts=jnp.asarray(con.reshape(-1, 2), dtype=jnp.int64),
                image=jnp.asarray(img.reshape(-1, d), dtype=jnp.int64),
                contact_points=jnp.asarray(cp.reshape(-1, d)),
                contact_point_rule=rule,
                gap_tolerance=None if given else float(gap_tolerance),
            )

    def replace(self, **changes) -> PeriodicPacking:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    def with_contacts(self, keep) -> PeriodicPacking:
        """A copy keeping only the contacts selected by ``keep`` (boolean (M,) or indices)."""
        keep = np.asarray(keep)
        return self.replace(
            contacts=jnp.asarray(np.asarray(self.contacts)[keep]).reshape(-1, 2),
            image=jnp.asarray(np.asarray(self.image)[keep]).reshape(-1, self.dim),
            contact_points=jnp.asarray(np.asarray(self.contact_points)[keep]).reshape(-1, self.dim),
        )

    @property
    @float64
    def volume(self) -> jax.Array:
        """V = |det cell| (an area in 2D)."""
        return jnp.abs(jnp.linalg.det(self.cell))

    # ------------------------------------------------------------------ contact geometry

    @property
    @float64
    def image_shift(self) -> jax.Array:
        """(M, d) the translation ``image @ cell`` of particle b for each contact."""
        return self.image.astype(self.cell.dtype) @ self.cell

    @property
    @float64
    def branch_vector(self) -> jax.Array:
        """(M, d) ``l = X^b + image @ cell - X^a`` (through the image)."""
        a, b = self.contacts[:, 0], self.contacts[:, 1]
        return self.positions[b] + self.image_shift - self.positions[a]

    @property
    @float64
    def normals(self) -> jax.Array:
        """(M, d) unit normals from a to the image of b."""
        l = self.branch_vector
        return l / jnp.linalg.norm(l, axis=1, keepdims=True)

    @property
    @float64
    def r_ac(self) -> jax.Array:
        """(M, d) ``r^ac = X^c - X^a``."""
        return self.contact_points - self.positions[self.contacts[:, 0]]

    @property
    @float64
    def r_bc(self) -> jax.Array:
        """(M, d) ``r^bc = X^c - (X^b + image @ cell)``."""
        return self.contact_points - self.positions[self.contacts[:, 1]] - self.image_shift

    @property
    @float64
    def gaps(self) -> jax.Array:
        """(M,) surface gaps ``|l| - r_a - r_b`` (negative for overlaps)."""
        a, b = self.contacts[:, 0], self.contacts[:, 1]
        return jnp.linalg.norm(self.branch_vector, axis=1) - self.radii[a] - self.radii[b]

    # ------------------------------------------------------------------ statistics

    @float64(transformable=False)
    def summary(self) -> dict:
        """Particles, contacts, coordination, packing fraction, cell, fabric and rattlers."""
        g = np.asarray(self.gaps) if self.num_contacts else np.zeros(0)
        return {
            "dimension": self.dim,
            "periodic": True,
            "particles": self.num_particles,
            "contacts": self.num_contacts,
            "self_image_contacts": int(
                np.sum(np.asarray(self.contacts)[:, 0] == np.asarray(self.contacts)[:, 1])
            ),
            "mean_coordination": self.coordination_number(),
            "cell": np.asarray(self.cell).tolist(),
            "volume": float(self.volume),
            "packing_fraction": self.packing_fraction(),
            "fabric_tensor": self.fabric_tensor().tolist(),
            "min_gap": float(g.min()) if len(g) else None,
            "max_gap": float(g.max()) if len(g) else None,
            "rattlers": self.rattlers().tolist(),
            "contact_point_rule": self.contact_point_rule,
            "gap_tolerance": self.gap_tolerance,
        }

    # ------------------------------------------------------------------ files

    def save_npz(self, path, *, overwrite: bool = False) -> None:
        """Write every field to a NumPy ``.npz`` file (read back with :meth:`load_npz`),
        atomically; an existing file is replaced only with ``overwrite=True``."""
        from .io.atomic import atomic_open

        with atomic_open(path, "wb", overwrite=overwrite) as fh:
            self._savez(fh)

    def _savez(self, fh) -> None:
        np.savez(
            fh,
            kind=np.array("periodic"),
            positions=np.asarray(self.positions),
            radii=np.asarray(self.radii),
            cell=np.asarray(self.cell),
            contacts=np.asarray(self.contacts),
            image=np.asarray(self.image),
            contact_points=np.asarray(self.contact_points),
            contact_point_rule=np.array(self.contact_point_rule),
            gap_tolerance=np.array(np.nan if self.gap_tolerance is None else self.gap_tolerance),
        )

    @classmethod
    def load_npz(cls, path) -> PeriodicPacking:
        """Read a file written by :meth:`save_npz` (validated).

        Raises :class:`~jaxgran.errors.ParseError` naming the file for a missing, unreadable
        or non-regular file, a file that is not an ``.npz`` of plain arrays, a missing
        member, members of the wrong shape or dtype (contacts and images must be integers),
        more than :data:`jaxgran.io._common.MAX_FILE_PARTICLES` particles (checked from the
        members' headers before they are inflated) or an image offset larger than
        :func:`max_image_offset`; and :class:`~jaxgran.errors.PackingError`, its message
        starting with the file, for a packing that fails :func:`validate_periodic`."""
        f = _read_periodic_npz(path)
        with jax.enable_x64(True):
            try:
                return cls(
                    positions=jnp.asarray(f["positions"], dtype=jnp.float64),
                    radii=jnp.asarray(f["radii"], dtype=jnp.float64),
                    cell=jnp.asarray(f["cell"], dtype=jnp.float64),
                    contacts=jnp.asarray(f["contacts"], dtype=jnp.int64),
                    image=jnp.asarray(f["image"], dtype=jnp.int64),
                    contact_points=jnp.asarray(f["contact_points"], dtype=jnp.float64),
                    contact_point_rule=f["contact_point_rule"],
                    gap_tolerance=f["gap_tolerance"],
                )
            except PackingError as exc:
                raise PackingError(
                    f"{path}: {exc}", particles=exc.particles, contacts=exc.contacts
                ) from exc


# --------------------------------------------------------------------------- file reading

_NPZ_ARRAYS = ("positions", "radii", "cell", "contacts", "image", "contact_points")
_NPZ_INTS = ("contacts", "image")


def _npz_header_check(path):
    """Sizes of the members from their headers (before inflating them)."""
    from .errors import ParseError
    from .io._common import check_counts

    def check(heads: dict) -> None:
        pos, con = heads["positions"][0], heads["contacts"][0]
        if len(pos) != 2 or pos[1] not in (2, 3):
            raise ParseError(f"positions must have shape (N, 2 or 3), got {pos}", path=path)
        n, d = pos
        m = con[0] if len(con) else 0
        check_counts(path, n, m)
        most = {"positions": n * d, "radii": n, "cell": d * d, "contacts": 2 * m}
        most.update(image=m * d, contact_points=m * d)
        for key, (shape, dtype) in heads.items():
            if int(np.prod(shape)) > most.get(key, 1) or dtype.itemsize > 4096:
                raise ParseError(
                    f"{key} has shape {shape} and dtype {dtype}, which do not fit {n} "
                    f"particles and {m} contacts",
                    path=path,
                )

    return check


def _read_periodic_npz(path) -> dict:
    """The checked fields of a periodic packing file (ParseError naming the file)."""
    from .errors import ParseError
    from .io._common import read_npz

    raw = read_npz(
        path,
        _NPZ_ARRAYS,
        ("contact_point_rule", "gap_tolerance"),
        check=_npz_header_check(path),
    )
    for key in _NPZ_ARRAYS:
        kinds = "iu" if key in _NPZ_INTS else "fiu"
        if raw[key].dtype.kind not in kinds:
            what = "integers" if key in _NPZ_INTS else "numbers"
            raise ParseError(f"{key} must hold {what}, got dtype {raw[key].dtype}", path=path)
        if key in _NPZ_INTS and raw[key].size and raw[key].max() > np.iinfo(np.int64).max:
            raise ParseError(f"{key} has a value beyond int64", path=path)
    out = dict(raw)
    rule = raw.get("contact_point_rule")
    if rule is not None and (rule.dtype.kind != "U" or rule.ndim != 0):
        raise ParseError("contact_point_rule must be a string", path=path)
    out["contact_point_rule"] = "given" if rule is None else str(rule)
    tol = raw.get("gap_tolerance")
    if tol is not None and (tol.dtype.kind != "f" or tol.ndim != 0):
        raise ParseError("gap_tolerance must be a float scalar", path=path)
    out["gap_tolerance"] = None if tol is None or np.isnan(tol) else float(tol)
    _check_image_offsets(out, path)
    return out


def max_image_offset(positions, radii, cell) -> np.ndarray:
    """(d,) the largest image offset (in cells, per cell vector) a contact can need: the
    spread of the particles' fractional coordinates, plus the number of cell widths that
    a pair of the largest particles spans, plus one."""
    pos = np.asarray(positions, dtype=np.float64)
    cell = np.asarray(cell, dtype=np.float64)
    frac = pos @ np.linalg.inv(cell)
    spread = np.ptp(frac, axis=0) if len(frac) else np.zeros(cell.shape[0])
    vol = abs(np.linalg.det(cell))
    inv_rows = np.linalg.norm(np.linalg.inv(cell).T, axis=1)  # 1 / width between faces
    widths = 1.0 / inv_rows if vol > 0 else np.full(cell.shape[0], np.inf)
    rmax = float(np.max(radii)) if np.size(radii) else 0.0
    return np.ceil(spread) + np.ceil(4.0 * rmax / widths) + 1.0


def _check_image_offsets(f: dict, path) -> None:
    from .errors import ParseError

    pos, cell, img = f["positions"], f["cell"], f["image"]
    d = pos.shape[1]
    ok = (
        cell.shape == (d, d)
        and np.isfinite(cell).all()
        and np.isfinite(pos).all()
        and np.isfinite(f["radii"]).all()
        and img.ndim == 2
        and img.shape[1] == d
        and abs(np.linalg.det(cell)) > 0
    )
    if not ok or len(img) == 0:
        return  # validate_periodic reports the shapes and values
    bound = max_image_offset(pos, f["radii"], cell)
    bad = np.nonzero((np.abs(img) > bound).any(axis=1))[0]
    if len(bad):
        k = int(bad[0])
        raise ParseError(
            f"contact(s) {bad[:20].tolist()} have image offsets such as {img[k].tolist()} cells, "
            f"beyond the {bound.astype(int).tolist()} that particles of radius up to "
            f"{float(np.max(f['radii'])):.6g} in this cell can reach",
            path=path,
        )


# --------------------------------------------------------------------------- validation


def _finite_rows(name: str, arr: np.ndarray) -> None:
    bad = ~np.isfinite(arr)
    if bad.any():
        rows = np.unique(np.nonzero(bad.reshape(arr.shape[0], -1))[0])
        raise PackingError(
            f"{name} has NaN or infinite values at particle(s) {rows[:20].tolist()}", particles=rows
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


def _check_structure(
    pos: np.ndarray,
    cell: np.ndarray,
    con: np.ndarray,
    img: np.ndarray,
    rad: np.ndarray | None = None,
) -> None:
    n, d = pos.shape
    if len(con) == 0:
        return
    if img.shape != (len(con), d):
        raise PackingError(f"image must have shape ({len(con)}, {d}), got {img.shape}")
    out = np.nonzero((con < 0).any(1) | (con >= n).any(1))[0]
    if len(out):
        raise PackingError(
            f"contact(s) {out[:20].tolist()} name particles out of range 0..{n - 1}", contacts=out
        )
    swapped = np.nonzero(con[:, 0] > con[:, 1])[0]
    if len(swapped):
        raise PackingError(
            f"contacts must be ordered a <= b; contact(s) {swapped[:20].tolist()} are not "
            "(swap the pair and negate its image)",
            contacts=swapped,
        )
    same = con[:, 0] == con[:, 1]
    zero_self = np.nonzero(same & np.all(img == 0, axis=1))[0]
    if len(zero_self):
        raise PackingError(
            f"contact(s) {zero_self[:20].tolist()} join a particle to itself with image 0 "
            f"(particles {con[zero_self[:20], 0].tolist()})",
            contacts=zero_self,
            particles=con[zero_self, 0],
        )
    ccon, cimg = _canonical(con, img)
    neg = np.nonzero(same & np.any(cimg != img, axis=1))[0]
    if len(neg):
        raise PackingError(
            f"self-image contact(s) {neg[:20].tolist()} must have an image whose first non-zero "
            "entry is positive ((a, a, k) and (a, a, -k) are the same contact)",
            contacts=neg,
        )
    key = np.concatenate([con, img], axis=1)
    _, inv, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    dup = np.nonzero(counts[inv.ravel()] > 1)[0]
    if len(dup):
        raise PackingError(
            f"duplicate contacts (same pair and image): contacts {dup[:20].tolist()}",
            contacts=dup,
        )
    size = None if rad is None else rad[con[:, 0]] + rad[con[:, 1]]
    bad = coincident(pos[con[:, 0]], pos[con[:, 1]] + img @ cell, size)
    if len(bad):
        raise PackingError(
            f"contact(s) {bad[:20].tolist()} join coincident centers (zero branch vector): "
            "duplicate particles?",
            contacts=bad,
            particles=con[bad].ravel(),
        )


def validate_periodic(p: PeriodicPacking) -> None:
    """Check a periodic packing's fields; raise :class:`PackingError` naming what is wrong."""
    pos = np.asarray(p.positions, dtype=np.float64)
    if pos.ndim != 2:
        raise PackingError(f"positions must have shape (N, d), got {pos.shape}")
    check_dim(pos.shape[1])
    d = pos.shape[1]
    _finite_rows("positions", pos)
    cell = _check_cell(np.asarray(p.cell), d)
    rad = np.asarray(p.radii, dtype=np.float64)
    if rad.shape != (len(pos),):
        raise PackingError(f"radii must have shape ({len(pos)},), got {rad.shape}")
    _finite_rows("radii", rad)
    bad = np.nonzero(rad <= 0)[0]
    if len(bad):
        raise PackingError(
            f"radii must be positive; particle(s) {bad[:20].tolist()}", particles=bad
        )
    con = _int_array("contacts", np.asarray(p.contacts), 2)
    img = _int_array("image", np.asarray(p.image), d)
    if len(img) != len(con):
        raise PackingError(f"image has {len(img)} rows but there are {len(con)} contacts")
    _check_structure(pos, cell, con, img, rad)
    cp = np.asarray(p.contact_points, dtype=np.float64)
    if cp.shape != (len(con), d):
        raise PackingError(f"contact_points must have shape ({len(con)}, {d}), got {cp.shape}")
    badc = np.nonzero(~np.isfinite(cp).all(1))[0]
    if len(badc):
        raise PackingError(
            f"contact_points has NaN or infinite values at contact(s) {badc[:20].tolist()}",
            contacts=badc,
        )


# --------------------------------------------------------------------------- lattices


@float64(transformable=False)
def hexagonal_lattice(
    nx: int = 1,
    ny: int = 1,
    radius: float = 0.5,
    *,
    primitive: bool = False,
    gap_tolerance: float | None = None,
) -> PeriodicPacking:
    """Periodic 2D triangular (hexagonal close-packed) lattice of touching equal disks.

    Spacing ``a = 2 radius``. ``primitive=False``: a rectangular cell of ``nx`` by ``ny``
    units of size ``a x a sqrt(3)``, two particles a unit (2 nx ny particles, all
    equivalent). ``primitive=True``: one particle in the oblique primitive cell
    ``[[a, 0], [a/2, a sqrt(3)/2]]`` (its three contacts are with its own images).
    Contacts: the six nearest neighbours (gap tolerance ``1e-6 a`` by default)."""
    a = 2.0 * radius
    tol = 1e-6 * a if gap_tolerance is None else gap_tolerance
    if primitive:
        cell = np.array([[a, 0.0], [0.5 * a, 0.5 * np.sqrt(3.0) * a]])
        return PeriodicPacking.from_arrays(np.zeros((1, 2)), radius, cell, gap_tolerance=tol)
    _check_counts(nx, ny)
    h = np.sqrt(3.0) * a
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    base = np.stack([i.ravel() * a, j.ravel() * h], axis=1)
    pos = np.concatenate([base, base + [0.5 * a, 0.5 * h]])
    cell = np.diag([nx * a, ny * h])
    return PeriodicPacking.from_arrays(pos, radius, cell, gap_tolerance=tol)


@float64(transformable=False)
def square_lattice(nx: int = 1, ny: int = 1, radius: float = 0.5) -> PeriodicPacking:
    """Periodic 2D square lattice of touching equal disks, spacing ``a = 2 radius``, in an
    ``nx a x ny a`` box (nx ny particles; 4 contacts each, none diagonal).

    A thin wrapper of :func:`jaxgran.packings.square_disks` with ``periodic=True``."""
    _check_counts(nx, ny)
    return square_disks(
        int(nx), int(ny), radius, periodic=True, gap_tolerance=1e-6 * (2.0 * radius)
    )


@float64(transformable=False)
def cubic_lattice(
    n: int = 1, radius: float = 0.5, *, kind: Literal["simple", "fcc"] = "simple"
) -> PeriodicPacking:
    """Periodic 3D lattice of touching equal spheres in an ``n x n x n`` block of cubic cells.

    ``kind="simple"``: spacing ``a = 2 radius``, one sphere a cube, 6 neighbours (a thin
    wrapper of :func:`jaxgran.packings.simple_cubic` with ``periodic=True``).
    ``kind="fcc"``: cube side ``a = 2 sqrt(2) radius``, four spheres a cube, 12 neighbours."""
    _check_counts(n, n)
    if kind == "simple":
        n = int(n)
        return simple_cubic(n, n, n, radius, periodic=True, gap_tolerance=1e-6 * radius)
    if kind != "fcc":
        raise PackingError(f"unknown cubic lattice kind {kind!r}: use 'simple' or 'fcc'")
    # fcc keeps its own (corner + basis) site order and arithmetic, which differ from
    # jaxgran.packings.fcc(periodic=True) in the last bit of some coordinates
    a = 2.0 * np.sqrt(2.0) * radius
    basis = 0.5 * a * np.array([[0, 0, 0], [1, 1, 0], [1, 0, 1], [0, 1, 1]], dtype=float)
    g = np.arange(n) * a
    corners = np.array(np.meshgrid(g, g, g, indexing="ij")).reshape(3, -1).T
    pos = (corners[:, None, :] + basis[None]).reshape(-1, 3)
    return PeriodicPacking.from_arrays(pos, radius, np.eye(3) * n * a, gap_tolerance=1e-6 * radius)


def _check_counts(*counts: int) -> None:
    for c in counts:
        if int(c) != c or c < 1:
            raise PackingError(f"lattice repeat counts must be positive integers, got {c}")


@float64(transformable=False)
def jittered_hexagonal(
    nx: int,
    ny: int,
    radius: float = 0.5,
    *,
    jitter: float = 0.0,
    polydispersity: float = 0.0,
    gap_tolerance: float | None = None,
    seed: int = 0,
) -> PeriodicPacking:
    """A hexagonal lattice (rectangular cell, 2 nx ny disks) with random perturbations.

    Each center moves by a uniform random vector of length up to ``jitter * a``
    (``a = 2 radius``); each radius is scaled by a uniform factor in
    ``[1 - polydispersity, 1]`` (so no new overlaps appear). Contacts: pairs whose gap is at
    most ``gap_tolerance`` (default ``2 jitter a + polydispersity a + 1e-6 a``, which keeps
    the six lattice neighbours of every disk when the perturbations are small).
    Deterministic by ``seed``."""
    lat = hexagonal_lattice(nx, ny, radius)
    rng = np.random.default_rng(seed)
    a = 2.0 * radius
    pos = np.asarray(lat.positions)
    ang = rng.uniform(0.0, 2.0 * np.pi, len(pos))
    rr = jitter * a * np.sqrt(rng.uniform(0.0, 1.0, len(pos)))
    pos = pos + rr[:, None] * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    rad = radius * (1.0 - polydispersity * rng.uniform(0.0, 1.0, len(pos)))
    tol = (2.0 * jitter + polydispersity + 1e-6) * a if gap_tolerance is None else gap_tolerance
    return PeriodicPacking.from_arrays(pos, rad, np.asarray(lat.cell), gap_tolerance=tol)


# --------------------------------------------------------------------------- jamming

# the neighbour list's skin, in mean radii (as the free generators' 0.8 for mean radius 1)
_JAM_SKIN = 0.8


@dataclasses.dataclass(frozen=True)
class JamResult:
    """What :func:`jam` and :func:`random_jammed` return.

    packing: the relaxed periodic packing (contacts: overlapping pairs, rattlers' contacts
    removed if asked); energy: final harmonic energy; max_force: largest residual force
    component; steps: FIRE steps taken; rattlers: particles left without contacts;
    pressure: ``-(1/(d V)) sum_c l . f`` with the soft-sphere forces (positive in compression);
    energy_scale: the ``eps`` of the harmonic potential ``U(r) = eps/2 (1 - r/sigma)^2``."""

    packing: PeriodicPacking
    energy: float
    max_force: float
    steps: int
    rattlers: np.ndarray
    pressure: float
    energy_scale: float

    def describe(self) -> str:
        p = self.packing
        return (
            f"{p.num_particles} particles, {p.num_contacts} contacts (z = "
            f"{p.coordination_number():.3f}), phi = {p.packing_fraction():.4f}, "
            f"{len(self.rattlers)} rattlers, pressure {self.pressure:.3g}, energy "
            f"{self.energy:.3g}, max force {self.max_force:.2g} after {self.steps} FIRE steps"
        )


def remove_rattlers(packing: PeriodicPacking, min_contacts: int | None = None) -> PeriodicPacking:
    """Drop, repeatedly, the contacts of particles with fewer than ``min_contacts``
    (default d + 1, the frictionless stability minimum) contacts. The particles stay.

    A thin wrapper of :func:`jaxgran.packings.rattlers.remove_rattlers` (which returns
    ``(packing, info)`` for free and periodic packings alike) returning the packing alone."""
    return _remove_rattlers(packing, min_contacts)[0]


@float64(transformable=False)
def jam(
    positions,
    radii,
    box,
    *,
    energy_scale: float = 1.0,
    drop_rattlers: bool = True,
    contact_point_rule: ContactPointRule = "gap_middle",
    max_steps: int = 50000,
    force_tolerance: float = 1e-12,
) -> JamResult:
    """Relax soft harmonic particles ``U(r) = eps/2 (1 - r/sigma)^2`` (``sigma = r_a + r_b``,
    ``r < sigma``) in an orthogonal periodic box by FIRE, from the given positions.

    positions (N, d), radii (N,), box (d,) lengths or a diagonal (d, d) cell. The contacts
    of the result are the overlapping pairs; with ``drop_rattlers`` the contacts of
    particles with fewer than d + 1 of them are dropped, repeatedly. The jammer is
    :mod:`jaxgran.packings.jam`'s (FIRE over a KD-tree neighbour list, O(N) a step; timings
    in ``benchmarks/README.md``). The nearest image is the only one: every edge must
    exceed twice the largest diameter. Raises :class:`ConvergenceError` if some particle's
    force (its Euclidean norm) stays above ``force_tolerance`` after ``max_steps`` (times
    eps/sigma).
    The contact points default to the middle of each overlap (``"gap_middle"``), which keeps
    the moment arms of the two particles equal (``"center_line"`` puts the point at
    ``r_a`` from a, off-centre when particles overlap)."""
    pos = np.asarray(positions, dtype=np.float64)
    if pos.ndim != 2:
        raise PackingError(f"positions must have shape (N, d), got {pos.shape}")
    rad = np.asarray(radii, dtype=np.float64)
    if rad.ndim == 0:
        rad = np.full(len(pos), float(rad))
    if rad.shape != (len(pos),) or np.any(rad <= 0):
        raise PackingError(
            f"radii must be positive with shape ({len(pos)},), got shape {rad.shape}"
        )
    cell = _check_cell(box, pos.shape[1])
    if np.count_nonzero(cell - np.diag(np.diag(cell))):
        raise PackingError("jam() needs an orthogonal box (a diagonal cell)")
    L = np.diag(cell)
    skin = min(_JAM_SKIN * float(rad.mean()), 0.49 * float(L.min()) - 2.0 * float(rad.max()))
    if not skin > 0:
        raise PackingError(
            f"the box {L.tolist()} is too small for jam(): every edge must exceed twice the "
            f"largest diameter ({4.0 * float(rad.max()):.4g})"
        )
    system = SoftSpheres(rad, L, skin, periodic=True, energy_scale=float(energy_scale))
    x, f, steps = fire(system, pos, ftol=float(force_tolerance), max_steps=int(max_steps))
    e_final, _ = system.overlaps(x)
    x = np.mod(x, L)
    x[x >= L] = 0.0
    fmax = float(np.abs(f).max())
    fnorm = float(np.linalg.norm(f, axis=1).max())
    if not fnorm < force_tolerance:
        raise ConvergenceError(
            f"FIRE did not relax the packing: largest force {fnorm:.3g} >= "
            f"{force_tolerance:.3g} after {int(steps)} steps",
            iterations=int(steps),
            residual=fnorm,
        )
    con, img = detect_periodic_contacts(x, rad, cell, 0.0)
    l = x[con[:, 1]] + img @ cell - x[con[:, 0]]
    gap = np.linalg.norm(l, axis=1) - rad[con[:, 0]] - rad[con[:, 1]]
    over = gap < 0
    con, img = con[over], img[over]
    pk = PeriodicPacking.from_arrays(
        x, rad, cell, con, img, contact_point_rule=contact_point_rule, wrap=False
    )
    if drop_rattlers:
        pk = remove_rattlers(pk)
    # pressure from the pair forces of the contacts kept (rattlers carry ~no force)
    a, b = np.asarray(pk.contacts).T
    l = x[b] + np.asarray(pk.image) @ cell - x[a]
    r = np.linalg.norm(l, axis=1)
    sig = rad[a] + rad[b]
    fmag = energy_scale / sig * (1.0 - r / sig)  # repulsive magnitude -U'(r)
    V = float(np.abs(np.linalg.det(cell)))
    pressure = float(np.sum(fmag * r) / (pk.dim * V))
    return JamResult(
        packing=pk,
        energy=float(e_final),
        max_force=fmax,
        steps=int(steps),
        rattlers=pk.rattlers(),
        pressure=pressure,
        energy_scale=energy_scale,
    )


@float64(transformable=False)
def random_jammed(
    n: int,
    packing_fraction: float | None = None,
    *,
    dim: int = 2,
    size_ratio: float = 1.4,
    radius: float = 0.5,
    energy_scale: float = 1.0,
    seed: int = 0,
    max_steps: int = 50000,
    force_tolerance: float = 1e-12,
    contact_point_rule: ContactPointRule = "gap_middle",
) -> JamResult:
    """A random jammed periodic packing of soft harmonic disks/spheres, by seed.

    A 50:50 bidisperse mixture (radii ``radius`` and ``size_ratio * radius``) is placed
    uniformly at random in a square/cubic box sized for ``packing_fraction`` (default 0.88
    in 2D, 0.70 in 3D: above jamming, phi_J ~ 0.84 / 0.64) and relaxed by FIRE (:func:`jam`);
    rattlers' contacts are removed."""
    check_dim(dim)
    if n < 2:
        raise PackingError(f"random_jammed needs at least 2 particles, got {n}")
    phi = (0.88 if dim == 2 else 0.70) if packing_fraction is None else float(packing_fraction)
    if not 0.0 < phi < 1.5:
        raise PackingError(f"packing_fraction must be in (0, 1.5), got {phi}")
    rng = np.random.default_rng(seed)
    rad = np.where(np.arange(n) < n // 2, radius, size_ratio * radius).astype(np.float64)
    solid = np.sum(np.pi * rad**2) if dim == 2 else np.sum(4.0 / 3.0 * np.pi * rad**3)
    L = (solid / phi) ** (1.0 / dim)
    pos = rng.uniform(0.0, L, (n, dim))
    return jam(
        pos,
        rad,
        np.full(dim, L),
        energy_scale=energy_scale,
        contact_point_rule=contact_point_rule,
        max_steps=max_steps,
        force_tolerance=force_tolerance,
    )
