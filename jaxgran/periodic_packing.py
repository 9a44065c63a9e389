"""The periodic packing class (see :mod:`jaxgran.periodic` for the cell, images and
contacts): :class:`PeriodicPacking`, its validation and its ``.npz`` files.

Construction shares the free packing's path: :mod:`jaxgran.packing_checks` for positions,
radii, overlaps and contact points, :mod:`jaxgran.contact_detection` for the contacts
through images and the contact-point rules.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from .contact_detection import (
    ContactPointRule,
    _canonical,
    _check_cell,
    _place_points,
    _wrap,
    detect_periodic_contacts,
    minimum_images,
)
from .conventions import check_dim, device_resident, float64, pytree_dataclass
from .errors import PackingError
from .packing import ContactStatistics
from .packing_checks import (
    _check_finite,
    _int_array,
    check_max_overlap,
    check_radii,
    coincident,
    given_contact_points,
    positions_and_radii,
    row_keys,
    vector_norms,
)

__all__ = ["PeriodicPacking", "max_image_offset", "validate_periodic"]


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
            pos, rad = positions_and_radii(positions, radii)
            d = pos.shape[1]
            c = _check_cell(cell, d)
            if wrap:
                pos, _ = _wrap(pos, c)
            given = contacts is not None
            con, img = _periodic_contacts(pos, rad, c, contacts, image, gap_tolerance)
            if contact_points is None:
                _check_structure(pos, c, con, img, rad)
                cp = _place_points(pos, rad, c, con, img, contact_point_rule)
                rule = contact_point_rule
            else:
                cp = given_contact_points(contact_points, len(con), d)
                rule = "given"
            if max_overlap is not None and len(con):
                l = pos[con[:, 1]] + img @ c - pos[con[:, 0]]
                gap = vector_norms(l) - rad[con[:, 0]] - rad[con[:, 1]]
                check_max_overlap(gap, con, max_overlap)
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
    _, inv, counts = np.unique(row_keys(key), return_inverse=True, return_counts=True)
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
    _check_finite("positions", pos)
    cell = _check_cell(np.asarray(p.cell), d)
    rad = np.asarray(p.radii, dtype=np.float64)
    check_radii(rad, len(pos))
    con = _int_array("contacts", np.asarray(p.contacts), 2)
    img = _int_array("image", np.asarray(p.image), d)
    if len(img) != len(con):
        raise PackingError(f"image has {len(img)} rows but there are {len(con)} contacts")
    _check_structure(pos, cell, con, img, rad)
    given_contact_points(p.contact_points, len(con), d)


def _periodic_contacts(pos, rad, cell, contacts, image, gap_tolerance):
    """``(contacts (M, 2), image (M, d))``: detected through the images when ``contacts`` is
    None, else the given pairs with their given images or the nearest ones."""
    d = pos.shape[1]
    if contacts is None:
        if image is not None:
            raise PackingError("image= given without contacts=")
        return detect_periodic_contacts(pos, rad, cell, gap_tolerance)
    con = _int_array("contacts", contacts, 2)
    if image is None:
        img = minimum_images(pos, cell, con) if len(con) else np.zeros((0, d), np.int64)
        return con, img
    img = _int_array("image", image, d)
    if len(img) != len(con):
        raise PackingError(f"image has {len(img)} rows but there are {len(con)} contacts")
    return con, img
