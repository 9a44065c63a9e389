"""LAMMPS and LIGGGHTS files: text dumps (``dump custom``), ``write_data`` files and local
dumps of contacts (``compute pair/gran/local`` or ``property/local``).

Supported layouts (units are the file's; jaxgran never converts):

* **Dumps** (:func:`read_lammps_dump`): frames of ``ITEM: TIMESTEP``, ``ITEM: NUMBER OF
  ATOMS``, ``ITEM: BOX BOUNDS [xy xz yz] b b b`` (orthogonal, or triclinic with tilt
  factors: the cell is a = (lx, 0, 0), b = (xy, ly, 0), c = (xz, yz, lz)) and ``ITEM: ATOMS``
  naming the columns. Coordinates ``x y z`` (wrapped), ``xu yu zu`` (unwrapped), ``xs ys
  zs`` (scaled) or ``xsu ysu zsu``; image flags ``ix iy iz`` are kept in the report; size
  ``radius`` or ``diameter`` (or ``radius=`` for equal particles); ``id`` orders the
  particles (sorted or unsorted dumps), ``type`` is reported; other columns are ignored.
  Boundary ``pp`` on every axis gives a periodic packing (``periodic="auto"``).
* **Data files** (:func:`read_lammps_data`, from ``write_data``): the header (``N atoms``,
  ``xlo xhi`` ..., ``xy xz yz``) and the ``Atoms`` section in atom style ``sphere`` or
  LIGGGHTS ``granular``: ``atom-ID atom-type diameter density x y z [ix iy iz]`` (the
  style named by the ``# sphere`` comment, or taken as sphere/granular when absent). A data
  file does not record the boundary: pass ``periodic=True`` for a periodic box.
* **Local dumps of contacts** (:func:`read_lammps_contacts`): ``ITEM: NUMBER OF ENTRIES``
  and ``ITEM: ENTRIES`` naming the columns. Column names understood: ``id1 id2`` (also
  ``patom1 patom2``, ``batom1 batom2``), ``x1 y1 z1 x2 y2 z2``, ``periodic``, ``fx fy
  fz`` (force on the first particle), ``fnx fny fnz``, ``ftx fty ftz``, ``tx ty tz``,
  ``delta`` (overlap), ``cpx cpy cpz`` (contact point). LIGGGHTS writes ``c_ID[k]``
  columns: pass ``columns=liggghts_columns("pos id force ...")`` (the keywords given to
  ``compute pair/gran/local``, in its fixed order: pos vel id force force_normal
  force_tangential torque history contactArea heatFlux delta contactPoint) to name them.
  LIGGGHTS writes the force acting on the first particle (``id1``): a compressive contact
  pushes it away from the second, which is jaxgran's sign (tension positive), kept as is.
"""

from __future__ import annotations

import os
from collections import deque

import numpy as np

from ..errors import FormatError, ParseError
from ..packing import ContactPointRule, Packing
from ..periodic import PeriodicPacking
from ._common import MAX_FILE_PARTICLES, decode, open_binary, to_floats
from ._dem import (
    DEM_CONTACT_POINT,
    ContactTable,
    ParticleFrame,
    box_cell,
    check_dim_option,
    check_periodic_option,
    frame_info,
    frame_packing,
    int_column,
    parse_rows,
    table_from_columns,
    unique_ids,
)
from .lammps_data import read_data_frame, read_lammps_data  # noqa: F401 (re-exported)

__all__ = [
    "liggghts_columns",
    "read_lammps_contacts",
    "read_lammps_data",
    "read_lammps_dump",
]


# --------------------------------------------------------------------------- lines


class _Lines:
    """Binary line reader that counts lines (1-based) and knows its byte offset."""

    def __init__(self, f, path):
        self.f, self.path, self.n = f, path, 0

    def next(self, expect: str | None = None) -> str | None:
        raw = self.f.readline()
        if not raw:
            if expect is not None:
                raise ParseError(
                    f"file ends where {expect} was expected", path=self.path, line=self.n + 1
                )
            return None
        self.n += 1
        return decode(raw, self.path, self.n).strip()

    def block(self, count: int, what: str) -> list[bytes]:
        out = []
        for k in range(count):
            raw = self.f.readline()
            if not raw:
                raise ParseError(
                    f"file ends after {k} of the {count} {what} lines (truncated?)",
                    path=self.path,
                    line=self.n + 1,
                )
            self.n += 1
            out.append(raw)
        return out

    def skip(self, count: int, what: str) -> None:
        """Skip ``count`` lines unparsed (counted in blocks of 1 MiB, then one seek)."""
        left, partial = count, False
        while left > 0:
            start = self.f.tell()
            chunk = self.f.read(1 << 20)
            if not chunk and partial and left == 1:  # a last line without its newline
                self.n += 1
                return None
            if not chunk:
                raise ParseError(
                    f"file ends after {count - left + partial} of the {count} {what} lines "
                    "(truncated?)",
                    path=self.path,
                    line=self.n + 1,
                )
            partial = not chunk.endswith(b"\n")
            found = chunk.count(b"\n")
            if found < left:
                left -= found
                self.n += found
                continue
            cut = -1
            for _ in range(left):
                cut = chunk.index(b"\n", cut + 1)
            self.f.seek(start + cut + 1)
            self.n += left
            left = 0
        return None


def _int_line(lines: _Lines, what: str) -> int:
    text = lines.next(expect=what)
    try:
        return int(text)
    except ValueError:
        raise ParseError(
            f"{what} must be an integer, got {text[:40]!r}", path=lines.path, line=lines.n
        ) from None


def _count(lines: _Lines, what: str) -> int:
    n = _int_line(lines, what)
    if n < 0:
        raise ParseError(f"negative {what} {n}", path=lines.path, line=lines.n)
    if n > MAX_FILE_PARTICLES * 16:
        raise ParseError(
            f"{n} {what}; jaxgran reads at most {MAX_FILE_PARTICLES} atoms "
            "(jaxgran.io._common.MAX_FILE_PARTICLES)",
            path=lines.path,
            line=lines.n,
        )
    return n


def _read_header(lines: _Lines, first: str, items: str = "ATOMS") -> dict:
    """One frame header, from ``ITEM: TIMESTEP`` to ``ITEM: ATOMS`` (or ``ENTRIES``)."""
    path = lines.path
    if not first.startswith("ITEM: TIMESTEP"):
        raise ParseError(f"expected 'ITEM: TIMESTEP', got {first[:60]!r}", path=path, line=lines.n)
    head = {"timestep": _int_line(lines, "the timestep"), "line": lines.n}
    count_item = "ITEM: NUMBER OF ATOMS" if items == "ATOMS" else "ITEM: NUMBER OF ENTRIES"
    while True:
        item = lines.next(expect=f"'ITEM: {items} ...'")
        if item.startswith(count_item):
            n = _count(lines, "the number of atoms" if items == "ATOMS" else "entries")
            if items == "ATOMS" and n > MAX_FILE_PARTICLES:
                raise ParseError(
                    f"{n} atoms; jaxgran reads at most {MAX_FILE_PARTICLES} "
                    "(jaxgran.io._common.MAX_FILE_PARTICLES)",
                    path=path,
                    line=lines.n,
                )
            head["n"] = n
        elif item.startswith("ITEM: BOX BOUNDS"):
            _box_bounds(lines, item, head)
        elif item.startswith(f"ITEM: {items}"):
            head["columns"] = item.split()[2:]
            break
        elif item.startswith("ITEM: TIME") or item.startswith("ITEM: UNITS"):
            lines.next(expect="a value")
        else:
            raise ParseError(
                f"unexpected line {item[:60]!r} in a frame header", path=path, line=lines.n
            )
    for key, what in ((("n", count_item)), ("bounds", "ITEM: BOX BOUNDS")):
        if key not in head:
            raise ParseError(f"frame has no {what} before ITEM: {items}", path=path, line=lines.n)
    cols = head["columns"]
    if len(set(cols)) != len(cols):
        raise ParseError(f"repeated column in ITEM: {items} {cols}", path=path, line=lines.n)
    return head


def _box_bounds(lines: _Lines, item: str, head: dict) -> None:
    flags = item.split()[3:]
    tilt = "xy" in flags
    bounds = []
    for _ in range(3):
        text = lines.next(expect="a box bounds line")
        fields = text.split()
        if len(fields) != (3 if tilt else 2):
            raise ParseError(
                f"box bounds line must have {3 if tilt else 2} numbers, got {text[:60]!r}",
                path=lines.path,
                line=lines.n,
            )
        bounds.append(to_floats([fields], [lines.n], lines.path, "box bounds")[0])
    head["bounds"] = np.array(bounds)
    head["tilted"] = tilt
    head["boundary"] = [t for t in flags if t not in ("xy", "xz", "yz")]


def _box(head: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """lo (3,), edge lengths (3,) and tilt (xy, xz, yz) of a dump's box (LAMMPS's
    bounding-box convention for triclinic boxes undone)."""
    b = head["bounds"]
    if not head["tilted"]:
        lo, hi = b[:, 0], b[:, 1]
        return lo, hi - lo, np.zeros(3)
    xy, xz, yz = b[0, 2], b[1, 2], b[2, 2]
    xlo = b[0, 0] - min(0.0, xy, xz, xy + xz)
    xhi = b[0, 1] - max(0.0, xy, xz, xy + xz)
    ylo = b[1, 0] - min(0.0, yz)
    yhi = b[1, 1] - max(0.0, yz)
    lo = np.array([xlo, ylo, b[2, 0]])
    return lo, np.array([xhi - xlo, yhi - ylo, b[2, 1] - b[2, 0]]), np.array([xy, xz, yz])


def _frames(path, lines: _Lines, frame, timestep, items: str):
    """Stream to the chosen frame; returns its header, the reader positioned at its rows."""
    f = lines.f
    recent: deque = deque(maxlen=max(1, -frame) if frame is not None and frame < 0 else 1)
    index = 0
    while True:
        first = lines.next()
        if first is None:
            break
        if first == "":
            continue
        head = _read_header(lines, first, items)
        head["frame"] = index
        if (timestep is not None and head["timestep"] == timestep) or (
            frame is not None and frame >= 0 and index == frame
        ):
            return head
        head["offset"], head["lines_before"] = f.tell(), lines.n
        lines.skip(head["n"], "atom" if items == "ATOMS" else "entry")
        recent.append(head)
        index += 1
    if timestep is not None:
        raise ParseError(f"no frame with timestep {timestep}", path=path)
    if frame >= 0 or len(recent) < -frame or index < -frame:
        raise ParseError(f"frame {frame} asked, but the file has {index} frame(s)", path=path)
    head = recent[0]
    f.seek(head["offset"])
    lines.n = head["lines_before"]
    return head


def _frame_options(frame, timestep):
    if frame is not None and timestep is not None:
        raise FormatError("give frame or timestep, not both")
    return -1 if frame is None and timestep is None else frame


# --------------------------------------------------------------------------- dumps


_COORDS = (("x", "y", "z"), ("xu", "yu", "zu"), ("xs", "ys", "zs"), ("xsu", "ysu", "zsu"))


def _atom_table(lines: _Lines, head: dict) -> tuple[np.ndarray, np.ndarray]:
    path, n, cols = lines.path, head["n"], head["columns"]
    if n == 0:
        raise ParseError("the chosen frame has no atoms", path=path, line=head["line"])
    first = lines.n + 1
    table = parse_rows(lines.block(n, "atom"), len(cols), first, path, "atom")
    return table, np.arange(first, first + n)


def _coordinates(head, cols, table, path) -> tuple[np.ndarray, bool]:
    names = next((c for c in _COORDS if c[0] in cols and c[1] in cols), None)
    if names is None:
        raise ParseError(
            f"no coordinates (x y [z], xu yu, xs ys) in columns {cols}",
            path=path,
            line=head["line"],
        )
    has_z = names[2] in cols
    s = table[:, [cols.index(c) for c in names if c in cols]]
    if not names[0].startswith("xs"):
        return s, has_z
    lo, size, tilt = _box(head)  # scaled (fractional) coordinates
    sz = s[:, 2] if has_z else np.zeros(len(s))
    x = lo[0] + s[:, 0] * size[0] + s[:, 1] * tilt[0] + sz * tilt[1]
    y = lo[1] + s[:, 1] * size[1] + sz * tilt[2]
    return np.column_stack([x, y] + ([lo[2] + sz * size[2]] if has_z else [])), has_z


def _dump_frame(lines: _Lines, head: dict, radius) -> ParticleFrame:
    path, cols = lines.path, head["columns"]
    table, linenos = _atom_table(lines, head)
    pos, has_z = _coordinates(head, cols, table, path)
    if "radius" in cols:
        rad = table[:, cols.index("radius")]
    elif "diameter" in cols:
        rad = 0.5 * table[:, cols.index("diameter")]
    elif radius is not None:
        rad = np.full(len(pos), float(radius))
    else:
        raise ParseError(
            f"no radius or diameter column in {cols}; pass radius= for equal particles",
            path=path,
            line=head["line"],
        )
    ids = types = flags = None
    order = np.arange(len(pos))
    if "id" in cols:
        ids = int_column(table[:, cols.index("id")], linenos, path, "id")
        order = unique_ids(ids, linenos, path, "atom")
        ids = ids[order]
    if "type" in cols:
        types = int_column(table[:, cols.index("type")], linenos, path, "type")[order]
    if all(c in cols for c in ("ix", "iy")):
        fl = [c for c in ("ix", "iy", "iz") if c in cols]
        flags = np.column_stack([int_column(table[:, cols.index(c)], linenos, path, c) for c in fl])
        flags = flags[order]
    lo, size, tilt = _box(head)
    boundary = head.get("boundary") or []
    return ParticleFrame(
        positions=pos[order],
        radii=rad[order],
        lines=linenos[order],
        ids=ids,
        cell=box_cell(lo, lo + size, tilt if head["tilted"] else None),
        periodic=tuple(b == "pp" for b in boundary[:3]),
        box_lo=lo,
        head_line=head["line"],
        meta={
            "format": "LAMMPS dump",
            "frame": int(head["frame"]),
            "timestep": int(head["timestep"]),
            "boundary": list(boundary),
            "columns": cols,
            "types": types,
            "image_flags": flags,
            "tilt": tilt if head["tilted"] else None,
            "has_z": has_z,
        },
    )


def read_dump_frame(path, *, frame=None, timestep=None, radius=None) -> ParticleFrame:
    """One dump frame as a :class:`~jaxgran.io._dem.ParticleFrame` (streamed)."""
    frame = _frame_options(frame, timestep)
    with open_binary(path) as f:
        lines = _Lines(f, path)
        head = _frames(path, lines, frame, timestep, "ATOMS")
        return _dump_frame(lines, head, radius)


def read_lammps_dump(
    path: str | os.PathLike,
    *,
    frame: int | None = None,
    timestep: int | None = None,
    dim: int | None = None,
    radius: float | None = None,
    contact_point_rule: ContactPointRule = DEM_CONTACT_POINT,
    gap_tolerance: float = 0.0,
    volume: float | str = "box",
    origin=None,
    periodic: bool | str = False,
    return_info: bool = False,
) -> Packing | PeriodicPacking | tuple:
    """Read one frame of a LAMMPS or LIGGGHTS text dump (``dump ... custom``; layouts in
    the module docstring).

    The file is streamed line by line: frames before the chosen one are skipped without
    being parsed, and reading stops at the chosen frame (``frame=-1``, the default, has to
    reach the end of the file, keeping only the last frame's header in memory).

    Args:
        frame: index of the frame (0-based; negative from the end; default the last).
        timestep: choose the frame by its timestep instead (excludes ``frame``).
        dim: 2 for a 2D packing: z is dropped and must be equal for every atom
            (a dump without z is read as 2D anyway).
        radius: the radius of every atom, for a dump without a radius or diameter column.
        contact_point_rule: ``"gap_middle"`` (default: the middle of the overlap, as DEM
            codes place it) or ``"center_line"``.
        volume: ``"box"`` (default: the box volume, its area in 2D, with the box centre as
            origin), ``"hull"`` (the convex hull of the centres), or a number (free packings).
        periodic: ``False`` (default: a free :class:`~jaxgran.Packing`, as before),
            ``"auto"`` (a :class:`~jaxgran.periodic.PeriodicPacking`, contacts through the
            images, when the boundary is ``pp`` on every axis) or ``True`` (demand it).
        gap_tolerance, origin: as for :meth:`jaxgran.Packing.from_arrays`.
        return_info: also return a dict with ``format``, ``timestep``, ``frame``, ``ids``,
            ``types``, ``box_lo``, ``box_hi``, ``tilt``, ``boundary``, ``periodic``,
            ``image_flags`` and ``columns``.

    Raises:
        ParseError: with the file and line, for malformed or truncated frames, duplicate
            ids or particles, non-positive radii, or a frame or timestep not in the file.
    """
    check_dim_option(dim)
    check_periodic_option(periodic)
    if isinstance(volume, str) and volume not in ("box", "hull"):
        raise FormatError(f"volume must be 'box', 'hull' or a number, got {volume!r}")
    fr = read_dump_frame(path, frame=frame, timestep=timestep, radius=radius)
    if dim is None and not fr.meta["has_z"]:
        dim = 2
    packing = frame_packing(
        path,
        fr,
        dim=dim,
        periodic=periodic,
        contact_point_rule=contact_point_rule,
        gap_tolerance=gap_tolerance,
        volume=volume,
        origin=origin,
        what="atom",
    )
    if return_info:
        return packing, frame_info(fr, packing)
    return packing


# --------------------------------------------------------------------------- contacts


_LIGGGHTS_BLOCKS = (
    ("pos", ("x1", "y1", "z1", "x2", "y2", "z2")),
    ("vel", ("vx1", "vy1", "vz1", "vx2", "vy2", "vz2")),
    ("id", ("id1", "id2", "periodic")),
    ("force", ("fx", "fy", "fz")),
    ("force_normal", ("fnx", "fny", "fnz")),
    ("force_tangential", ("ftx", "fty", "ftz")),
    ("torque", ("tx", "ty", "tz")),
    ("contactArea", ("area",)),
    ("heatFlux", ("heatflux",)),
    ("delta", ("delta",)),
    ("contactPoint", ("cpx", "cpy", "cpz")),
)
_ALIASES = {"patom1": "id1", "patom2": "id2", "batom1": "id1", "batom2": "id2"}


def liggghts_columns(keywords: str | list[str]) -> list[str]:
    """Column names of a local dump of LIGGGHTS ``compute pair/gran/local KEYWORDS``
    (``c_ID[1] ... c_ID[K]``), in the order LIGGGHTS writes the blocks: pos (x1 y1 z1 x2
    y2 z2), vel, id (id1 id2 periodic), force (fx fy fz, on particle id1), force_normal
    (fnx fny fnz), force_tangential (ftx fty ftz), torque, contactArea, heatFlux, delta,
    contactPoint (cpx cpy cpz). ``history`` (a model-dependent count) is not supported."""
    words = keywords.split() if isinstance(keywords, str) else list(keywords)
    known = dict(_LIGGGHTS_BLOCKS)
    bad = [w for w in words if w not in known]
    if bad:
        raise FormatError(f"unknown pair/gran/local keyword(s) {bad}; accepted: {', '.join(known)}")
    return [c for name, cols in _LIGGGHTS_BLOCKS if name in words for c in cols]


def read_lammps_contacts(
    path: str | os.PathLike,
    *,
    frame: int | None = None,
    timestep: int | None = None,
    columns: list[str] | str | None = None,
) -> ContactTable:
    """Read one frame of a LAMMPS/LIGGGHTS local dump of contacts (``dump local``; layout
    and column names in the module docstring).

    ``columns`` names the entries when the dump's own names are ``c_ID[k]``: a list of
    names, or the string of ``compute pair/gran/local`` keywords (:func:`liggghts_columns`).
    Frame choice as for :func:`read_lammps_dump`. Returns a
    :class:`~jaxgran.io._dem.ContactTable` (ids as written; force on the first particle)."""
    frame = _frame_options(frame, timestep)
    with open_binary(path) as f:
        lines = _Lines(f, path)
        head = _frames(path, lines, frame, timestep, "ENTRIES")
        cols = list(head["columns"])
        if columns is not None:
            names = liggghts_columns(columns) if isinstance(columns, str) else list(columns)
            if len(names) != len(cols):
                raise ParseError(
                    f"columns= names {len(names)} columns, the dump has {len(cols)}",
                    path=path,
                    line=lines.n,
                )
            cols = names
        cols = [_ALIASES.get(c, c) for c in cols]
        first = lines.n + 1
        table = parse_rows(lines.block(head["n"], "entry"), len(cols), first, path, "entry")
    meta = {
        "format": "LAMMPS local dump",
        "frame": int(head["frame"]),
        "timestep": int(head["timestep"]),
        "columns": cols,
    }
    return table_from_columns(
        table.reshape(-1, len(cols)), cols, np.arange(first, first + head["n"]), path, meta
    )
