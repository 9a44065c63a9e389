"""What the DEM readers share: one particle frame as read from a file
(:class:`ParticleFrame`), turned into a free :class:`~jaxgran.Packing` or a
:class:`~jaxgran.periodic.PeriodicPacking` by :func:`frame_packing`, and the table of
contacts a DEM code wrote (:class:`ContactTable`).

Periodicity: a frame knows which axes of its box are periodic (``periodic``, one flag an
axis). ``periodic="auto"`` makes a periodic packing when every axis of the packing's
dimension is periodic (a box periodic in some axes only is read as a free packing: jaxgran's
periodic cells repeat in every direction); ``True`` demands it, ``False`` refuses it.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..errors import FormatError, PackingError, ParseError
from ..packing import Packing
from ..periodic import PeriodicPacking
from ._common import build_packing, check_particles, decode, to_floats

__all__ = ["ContactTable", "ParticleFrame", "frame_packing"]

DEM_CONTACT_POINT = "gap_middle"
"""The default contact point of DEM files: the middle of the overlap, where DEM codes put it."""


@dataclasses.dataclass
class ParticleFrame:
    """One frame of particles as a DEM file holds it (NumPy, the file's units).

    positions (N, 3) or (N, 2); radii (N,); lines (N,) the file line of each particle (or
    its index for binary files); ids (N,) the code's particle ids or None (then the row
    index is the id); cell (D, D) lattice vectors as rows or None; periodic (D,) bools;
    box_lo (D,); meta: format, frame, timestep, boundary, columns, ... for the report."""

    positions: np.ndarray
    radii: np.ndarray
    lines: np.ndarray
    ids: np.ndarray | None
    cell: np.ndarray | None
    periodic: tuple
    box_lo: np.ndarray | None
    meta: dict
    head_line: int | None = None

    @property
    def file_dim(self) -> int:
        return self.positions.shape[1]


@dataclasses.dataclass
class ContactTable:
    """The contacts a DEM code wrote for one frame (NumPy; the file's units and, after
    :func:`jaxgran.io.read_dem`, jaxgran's signs).

    ids (M, 2) the two particles' ids as written; lines (M,) the file lines. Optional (None
    where the file does not carry them): point (M, 3) contact point; force (M, 3) the total
    contact force **on the first particle** (jaxgran's sign: a compressive contact pushes the
    first particle away from the second); normal_force, shear_force (M, 3) its parts; normal
    (M, 3) unit normal from the first particle to the second; overlap (M,) (positive when
    the particles overlap); kn, ks, kr, ktw (M,) normal, shear, rolling and twisting
    stiffnesses; couple (M, 3) the contact couple on the first particle; image (M, 3) the
    cell shift of the second particle (YADE ``cellDist``, LIGGGHTS' periodic flag is only 0/1).
    meta: format, frame, timestep, columns."""

    ids: np.ndarray
    lines: np.ndarray
    meta: dict
    point: np.ndarray | None = None
    force: np.ndarray | None = None
    normal_force: np.ndarray | None = None
    shear_force: np.ndarray | None = None
    normal: np.ndarray | None = None
    overlap: np.ndarray | None = None
    kn: np.ndarray | None = None
    ks: np.ndarray | None = None
    kr: np.ndarray | None = None
    ktw: np.ndarray | None = None
    couple: np.ndarray | None = None

    VECTORS = ("point", "force", "normal_force", "shear_force", "normal", "couple")
    SCALARS = ("overlap", "kn", "ks", "kr", "ktw")

    def __len__(self) -> int:
        return len(self.ids)

    def take(self, index) -> ContactTable:
        """The rows ``index`` (an index array or boolean mask)."""
        out = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            out[f.name] = v if f.name == "meta" or v is None else v[index]
        return ContactTable(**out)


def check_dim_option(dim) -> None:
    if dim not in (None, 2, 3):
        raise FormatError(f"dim must be 2, 3 or None, got {dim!r}")


def check_periodic_option(periodic) -> None:
    if periodic not in ("auto", True, False):
        raise FormatError(f"periodic must be 'auto', True or False, got {periodic!r}")


def flatten_2d(pos: np.ndarray, lines: np.ndarray, path, what: str) -> np.ndarray:
    """Drop z from (N, 3) positions whose z are all equal (a 2D packing); else ParseError."""
    z = pos[:, 2]
    scale = float(np.abs(pos).max(initial=0.0))  # relative to the coordinates: any units
    off = np.nonzero(np.abs(z - z[0]) > 1e-12 * scale)[0]
    if len(off):
        k = int(off[0])
        raise ParseError(
            f"dim=2 needs every z equal, but z = {z[k]!r} here and {z[0]!r} for the first {what}",
            path=path,
            line=None if lines is None else int(lines[k]),
        )
    return pos[:, :2]


def frame_dim(path, frame: ParticleFrame, dim, what: str) -> tuple[np.ndarray, int]:
    """Positions in the chosen dimension (2D: z dropped, equal for every particle)."""
    pos = frame.positions
    if dim == 2 and pos.shape[1] == 3:
        return flatten_2d(pos, frame.lines, path, what), 2
    if dim == 3 and pos.shape[1] == 2:
        raise ParseError("dim=3 asked, but the file has no z coordinate", path=path)
    return pos, pos.shape[1]


def wants_periodic(path, frame: ParticleFrame, d: int, periodic) -> bool:
    """Whether to build a periodic packing (module docstring)."""
    check_periodic_option(periodic)
    axes = tuple(bool(b) for b in frame.periodic[:d])
    every = frame.cell is not None and len(axes) == d and all(axes)
    if periodic is True and not every:
        raise ParseError(
            "periodic=True, but the file's box is not periodic in every axis "
            f"(periodic flags {list(axes)}; jaxgran's periodic cells repeat in every direction)",
            path=path,
        )
    return every if periodic == "auto" else bool(periodic)


def frame_packing(
    path,
    frame: ParticleFrame,
    *,
    dim=None,
    periodic="auto",
    contact_point_rule=DEM_CONTACT_POINT,
    gap_tolerance: float = 0.0,
    volume="box",
    origin=None,
    contacts=None,
    image=None,
    contact_points=None,
    wrap: bool = False,
    what: str = "particle",
) -> Packing | PeriodicPacking:
    """The packing of a frame: periodic (contacts through the images) or free.

    ``volume``: ``"box"`` (the box volume, its area in 2D, origin the box centre; needs a
    box), ``"hull"`` (convex hull of the centres), or a number. ``contacts`` (M, 2) indices
    with ``a < b`` (``a <= b`` and ``image`` in a periodic cell) are used as given; else
    they are detected (gap at most ``gap_tolerance``); the centres of a periodic frame are kept
    as the file writes them (``wrap=False``; images relative to them), ``wrap=True`` moves
    them into the cell based at the origin."""
    check_dim_option(dim)
    pos, d = frame_dim(path, frame, dim, what)
    rad = frame.radii
    check_particles(pos, rad, frame.lines, path, what=what)
    if wants_periodic(path, frame, d, periodic):
        cell = frame.cell[:d, :d]
        try:
            return PeriodicPacking.from_arrays(
                pos,
                rad,
                cell,
                contacts,
                image,
                contact_points=contact_points,
                contact_point_rule=contact_point_rule,
                gap_tolerance=gap_tolerance,
                wrap=wrap,
            )
        except PackingError as exc:
            raise ParseError(f"not a valid periodic packing: {exc}", path=path) from exc
    vol, org = _volume_origin(path, frame, d, volume, origin)
    return build_packing(
        path,
        positions=pos,
        radii=rad,
        contacts=contacts,
        contact_points=contact_points,
        contact_point_rule=contact_point_rule,
        gap_tolerance=gap_tolerance,
        volume=vol,
        origin=org,
    )


def _volume_origin(path, frame: ParticleFrame, d: int, volume, origin):
    if isinstance(volume, str):
        if volume not in ("box", "hull"):
            raise FormatError(f"volume must be 'box', 'hull' or a number, got {volume!r}")
        if volume == "hull" or frame.cell is None:
            return None, origin
        cell = frame.cell[:d, :d]
        triangular = not np.triu(cell, 1).any()  # LAMMPS boxes: the product of the edges
        vol = abs(float(np.prod(np.diag(cell)) if triangular else np.linalg.det(cell)))
        if not vol > 0:
            edges = np.linalg.norm(cell, axis=1).tolist()
            raise ParseError(f"box has no volume (edges {edges})", path=path, line=frame.head_line)
        centre = frame.box_lo[:d] + 0.5 * cell.sum(axis=0)
        return vol, origin if origin is not None else centre
    return volume, origin  # a number: Packing.from_arrays checks it


def box_cell(lo, hi, tilt=None) -> np.ndarray:
    """(3, 3) lattice vectors as rows of a LAMMPS-style box: a = (lx, 0, 0),
    b = (xy, ly, 0), c = (xz, yz, lz)."""
    size = np.asarray(hi, float) - np.asarray(lo, float)
    cell = np.diag(size)
    if tilt is not None:
        xy, xz, yz = tilt
        cell[1, 0], cell[2, 0], cell[2, 1] = xy, xz, yz
    return cell


def parse_rows(raw: list[bytes], ncols: int, first_line: int, path, what: str) -> np.ndarray:
    """A block of ``len(raw)`` text lines of ``ncols`` numbers each as a float array
    (R, ncols): one fast pass (``np.fromstring``), and on any irregularity the slow one that
    names the line (a wrong number of fields, a token that is not a number, NaN or inf)."""
    n = len(raw)
    try:
        arr = np.fromstring(b" ".join(raw), sep=" ")  # noqa: NPY201 (text mode is kept)
        ok = arr.size == n * ncols and np.isfinite(arr).all()
    except ValueError:
        ok = False
    if ok:
        return arr.reshape(n, ncols)
    rows = [decode(r, path, first_line + k).split() for k, r in enumerate(raw)]
    for k, r in enumerate(rows):
        if len(r) != ncols:
            raise ParseError(
                f"{what} line has {len(r)} field(s), {ncols} expected",
                path=path,
                line=first_line + k,
            )
    return to_floats(rows, np.arange(first_line, first_line + n), path, what)


def int_column(values: np.ndarray, lines, path, what: str) -> np.ndarray:
    """Float column of integer ids (exact below 2**53) as int64; ParseError naming the line."""
    bad = np.nonzero((values != np.round(values)) | (np.abs(values) >= 2.0**53))[0]
    if len(bad):
        k = int(bad[0])
        raise ParseError(
            f"{what} {values[k]!r} is not an integer within int64 (below 2**53)",
            path=path,
            line=int(lines[k]),
        )
    return values.astype(np.int64)


def unique_ids(ids: np.ndarray, lines, path, what: str) -> np.ndarray:
    """The permutation sorting ``ids``; ParseError naming the line of a repeated id."""
    order = np.argsort(ids, kind="stable")
    dup = np.nonzero(ids[order][1:] == ids[order][:-1])[0]
    if len(dup):
        k = int(order[dup[0] + 1])
        raise ParseError(f"duplicate {what} id {ids[k]}", path=path, line=int(lines[k]))
    return order


def frame_info(fr: ParticleFrame, packing) -> dict:
    """The report dict of a frame (``return_info=True``)."""
    d = packing.dim
    info = dict(fr.meta)
    info.pop("has_z", None)
    lo = None if fr.box_lo is None else fr.box_lo[:d].copy()
    info.update(
        ids=fr.ids,
        box_lo=lo,
        box_hi=None if lo is None else lo + np.diag(fr.cell)[:d],
        periodic=isinstance(packing, PeriodicPacking),
        periodic_axes=[ax for ax, b in zip("xyz", fr.periodic[:d], strict=False) if b],
    )
    return info


_VECTOR_COLUMNS = {
    "force": ("fx", "fy", "fz"),
    "normal_force": ("fnx", "fny", "fnz"),
    "shear_force": ("ftx", "fty", "ftz"),
    "point": ("cpx", "cpy", "cpz"),
    "normal": ("nx", "ny", "nz"),
}
_SCALAR_COLUMNS = {"overlap": "delta", "kn": "kn", "ks": "ks", "kr": "kr", "ktw": "ktw"}


def table_from_columns(table, cols, linenos, path, meta) -> ContactTable:
    """A ContactTable from named float columns (the names of the module docstring)."""
    for need in ("id1", "id2"):
        if need not in cols:
            raise ParseError(
                f"no {need} column in {cols} (name the columns with columns=, e.g. "
                "liggghts_columns('pos id force delta contactPoint'))",
                path=path,
            )
    ids = np.column_stack(
        [int_column(table[:, cols.index(c)], linenos, path, c) for c in ("id1", "id2")]
    )
    out = {"ids": ids, "lines": np.asarray(linenos), "meta": meta}
    for key, names in _VECTOR_COLUMNS.items():
        have = [c for c in names if c in cols]
        if len(have) >= 2:
            v = np.zeros((len(ids), 3))
            for k, c in enumerate(names):
                if c in cols:
                    v[:, k] = table[:, cols.index(c)]
            out[key] = v
    for key, name in _SCALAR_COLUMNS.items():
        if name in cols:
            out[key] = table[:, cols.index(name)].copy()
    return ContactTable(**out)
