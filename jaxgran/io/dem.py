"""Readers for DEM codes' particle files: LAMMPS/LIGGGHTS dumps and YADE text exports.

Neither format records contacts, so contacts are detected from the geometry (pairs whose
surface gap is at most ``gap_tolerance``; DEM particles overlap slightly, so the default
``0.0`` finds the overlapping and touching pairs). Units are the file's.
"""

from __future__ import annotations

import os
from collections import deque
from typing import BinaryIO

import numpy as np

from ..errors import FormatError, ParseError
from ..packing import ContactPointRule, Packing
from ._common import (
    MAX_FILE_PARTICLES,
    build_packing,
    check_particles,
    data_lines,
    decode,
    open_binary,
    split_fields,
    to_floats,
)

__all__ = ["read_lammps_dump", "read_yade_text"]


# --------------------------------------------------------------------------- helpers


def _flatten_2d(pos: np.ndarray, lines: np.ndarray, path, what: str) -> np.ndarray:
    """Drop z from (N, 3) positions whose z are all equal (a 2D packing); else ParseError."""
    z = pos[:, 2]
    scale = max(1.0, float(np.abs(pos).max()))
    off = np.nonzero(np.abs(z - z[0]) > 1e-12 * scale)[0]
    if len(off):
        k = int(off[0])
        raise ParseError(
            f"dim=2 needs every z equal, but z = {z[k]!r} here and {z[0]!r} for the first {what}",
            path=path,
            line=int(lines[k]),
        )
    return pos[:, :2]


def _finish(
    path,
    pos,
    rad,
    lines,
    *,
    contact_point_rule,
    gap_tolerance,
    volume,
    origin,
    what="particle",
) -> Packing:
    check_particles(pos, rad, lines, path, what=what)
    return build_packing(
        path,
        positions=pos,
        radii=rad,
        contact_point_rule=contact_point_rule,
        gap_tolerance=gap_tolerance,
        volume=volume,
        origin=origin,
    )


# --------------------------------------------------------------------------- LAMMPS


class _Lines:
    """Binary line reader that counts lines (1-based) and knows its byte offset."""

    def __init__(self, f: BinaryIO, path):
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

    def skip(self, count: int, what: str) -> None:
        for k in range(count):
            if not self.f.readline():
                raise ParseError(
                    f"file ends after {k} of the {count} {what} lines (truncated?)",
                    path=self.path,
                    line=self.n + 1,
                )
            self.n += 1


def _int_line(lines: _Lines, what: str) -> int:
    text = lines.next(expect=what)
    try:
        v = int(text)
    except ValueError:
        raise ParseError(
            f"{what} must be an integer, got {text[:40]!r}", path=lines.path, line=lines.n
        ) from None
    return v


def _read_header(lines: _Lines, first: str) -> dict:
    """Parse one frame header, from its ``ITEM: TIMESTEP`` line up to ``ITEM: ATOMS``."""
    path = lines.path
    if not first.startswith("ITEM: TIMESTEP"):
        raise ParseError(f"expected 'ITEM: TIMESTEP', got {first[:60]!r}", path=path, line=lines.n)
    head = {"timestep": _int_line(lines, "the timestep"), "line": lines.n}
    while True:
        item = lines.next(expect="'ITEM: ATOMS ...'")
        if item.startswith("ITEM: NUMBER OF ATOMS"):
            n = _int_line(lines, "the number of atoms")
            if n < 0:
                raise ParseError(f"negative number of atoms {n}", path=path, line=lines.n)
            if n > MAX_FILE_PARTICLES:
                raise ParseError(
                    f"{n} atoms; jaxgran reads at most {MAX_FILE_PARTICLES} "
                    "(jaxgran.io._common.MAX_FILE_PARTICLES)",
                    path=path,
                    line=lines.n,
                )
            head["n"] = n
        elif item.startswith("ITEM: BOX BOUNDS"):
            flags = item.split()[3:]
            tilt = "xy" in flags
            bounds = []
            for _ in range(3):
                text = lines.next(expect="a box bounds line")
                fields = text.split()
                if len(fields) != (3 if tilt else 2):
                    raise ParseError(
                        f"box bounds line must have {3 if tilt else 2} numbers, got {text[:60]!r}",
                        path=path,
                        line=lines.n,
                    )
                bounds.append(to_floats([fields], [lines.n], path, "box bounds")[0])
            head["bounds"] = np.array(bounds)
            head["tilted"] = tilt
            head["boundary"] = [t for t in flags if t not in ("xy", "xz", "yz")]
        elif item.startswith("ITEM: ATOMS"):
            head["columns"] = item.split()[2:]
            break
        elif item.startswith("ITEM: TIME") or item.startswith("ITEM: UNITS"):
            lines.next(expect="a value")
        else:
            raise ParseError(
                f"unexpected line {item[:60]!r} in a frame header", path=path, line=lines.n
            )
    for key, what in (("n", "ITEM: NUMBER OF ATOMS"), ("bounds", "ITEM: BOX BOUNDS")):
        if key not in head:
            raise ParseError(f"frame has no {what} before ITEM: ATOMS", path=path, line=lines.n)
    cols = head["columns"]
    if len(set(cols)) != len(cols):
        raise ParseError(f"repeated column in ITEM: ATOMS {cols}", path=path, line=lines.n)
    return head


def _box(head: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """lo (3,), edge lengths (3,) and tilt (xy, xz, yz) of a dump's box."""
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


_COORDS = (("x", "y", "z"), ("xu", "yu", "zu"), ("xs", "ys", "zs"), ("xsu", "ysu", "zsu"))


def _parse_atoms(lines: _Lines, head: dict, radius, dim) -> tuple:
    path, n, cols = lines.path, head["n"], head["columns"]
    if n == 0:
        raise ParseError("the chosen frame has no atoms", path=path, line=head["line"])
    first = lines.n + 1
    rows = []
    for k in range(n):
        text = lines.next(expect=f"atom line {k + 1} of {n}")
        rows.append(text.split())
    lens = np.fromiter((len(r) for r in rows), dtype=np.int64, count=n)
    bad = np.nonzero(lens != len(cols))[0]
    linenos = np.arange(first, first + n)
    if len(bad):
        k = int(bad[0])
        raise ParseError(
            f"atom line has {lens[k]} field(s), ITEM: ATOMS names {len(cols)}",
            path=path,
            line=int(linenos[k]),
        )
    names = None
    for cand in _COORDS:
        if cand[0] in cols and cand[1] in cols:
            names = cand
            break
    if names is None:
        raise ParseError(
            f"no coordinates (x y [z], xu yu, xs ys) in columns {cols}",
            path=path,
            line=head["line"],
        )
    has_z = names[2] in cols
    want = [names[0], names[1]] + ([names[2]] if has_z else [])
    rcol = "radius" if "radius" in cols else "diameter" if "diameter" in cols else None
    if rcol is None and radius is None:
        raise ParseError(
            f"no radius or diameter column in {cols}; pass radius= for equal particles",
            path=path,
            line=head["line"],
        )
    want += [rcol] if rcol else []
    idx = [cols.index(c) for c in want]
    table = to_floats([[r[i] for i in idx] for r in rows], linenos, path, "atom")
    table = table.reshape(n, len(want))
    s = table[:, : len(want) - (1 if rcol else 0)]
    lo, size, tilt = _box(head)
    if names[0].startswith("xs"):  # scaled (fractional) coordinates
        sz = s[:, 2] if has_z else np.zeros(n)
        x = lo[0] + s[:, 0] * size[0] + s[:, 1] * tilt[0] + sz * tilt[1]
        y = lo[1] + s[:, 1] * size[1] + sz * tilt[2]
        pos = np.column_stack([x, y] + ([lo[2] + sz * size[2]] if has_z else []))
    else:
        pos = s
    if rcol == "radius":
        rad = table[:, -1]
    elif rcol == "diameter":
        rad = 0.5 * table[:, -1]
    else:
        rad = np.full(n, float(radius))
    ids = types = None
    if "id" in cols:
        ids = _int_column(rows, cols.index("id"), linenos, path, "id")
        order = np.argsort(ids, kind="stable")
        dup = np.nonzero(ids[order][1:] == ids[order][:-1])[0]
        if len(dup):
            k = int(order[dup[0] + 1])
            raise ParseError(f"duplicate atom id {ids[k]}", path=path, line=int(linenos[k]))
    else:
        order = np.arange(n)
    if "type" in cols:
        types = _int_column(rows, cols.index("type"), linenos, path, "type")[order]
    pos, rad, linenos = pos[order], rad[order], linenos[order]
    d = 3 if has_z else 2
    if dim == 2 and has_z:
        pos = _flatten_2d(pos, linenos, path, "atom")
        d = 2
    elif dim == 3 and not has_z:
        raise ParseError(
            "dim=3 asked, but the dump has no z coordinate", path=path, line=head["line"]
        )
    info = {
        "ids": None if ids is None else ids[order],
        "types": types,
        "box_lo": lo[:d].copy(),
        "box_hi": (lo + size)[:d],
        "tilt": tilt if head["tilted"] else None,
        "boundary": head.get("boundary"),
        "columns": cols,
    }
    return pos, rad, linenos, info, size[:d], lo[:d]


def _int_column(rows, j: int, linenos, path, what: str) -> np.ndarray:
    try:
        return np.array([int(r[j]) for r in rows], dtype=np.int64)
    except (ValueError, OverflowError):
        pass
    lo, hi = np.iinfo(np.int64).min, np.iinfo(np.int64).max
    for r, ln in zip(rows, linenos, strict=True):
        try:
            ok = lo <= int(r[j]) <= hi
        except ValueError:
            ok = False
        if not ok:
            raise ParseError(
                f"{what} {r[j][:40]!r} is not an integer within int64", path=path, line=int(ln)
            )
    raise ParseError(f"cannot read the {what} column", path=path)  # pragma: no cover


def read_lammps_dump(
    path: str | os.PathLike,
    *,
    frame: int | None = None,
    timestep: int | None = None,
    dim: int | None = None,
    radius: float | None = None,
    contact_point_rule: ContactPointRule = "center_line",
    gap_tolerance: float = 0.0,
    volume: float | str = "box",
    origin=None,
    return_info: bool = False,
) -> Packing | tuple[Packing, dict]:
    """Read one frame of a LAMMPS or LIGGGHTS text dump (``dump ... custom``).

    A frame is ``ITEM: TIMESTEP``, ``ITEM: NUMBER OF ATOMS``, ``ITEM: BOX BOUNDS ...``
    (orthogonal, or triclinic with ``xy xz yz``) and ``ITEM: ATOMS id type x y z radius ...``.
    Coordinates may be ``x y z``, unwrapped ``xu yu zu`` or scaled ``xs ys zs``; the size
    ``radius`` or ``diameter`` (or pass ``radius=`` for equal particles). Particles are
    ordered by ``id`` when there is one. Other columns are ignored.

    The file is streamed line by line: frames before the chosen one are skipped without
    being parsed, and reading stops at the chosen frame (``frame=-1``, the default, has to
    reach the end of the file, keeping only the last frame's header in memory).

    Args:
        frame: index of the frame (0-based; negative from the end; default the last).
        timestep: choose the frame by its timestep instead (excludes ``frame``).
        dim: 2 for a 2D packing: z is dropped and must be equal for every atom
            (a dump without z is read as 2D anyway).
        volume: ``"box"`` (default: the box volume, its area in 2D, with the box centre as
            origin), ``"hull"`` (the convex hull of the centres), or a number.
        contact_point_rule, gap_tolerance, origin: as for :meth:`jaxgran.Packing.from_arrays`.
        return_info: also return a dict with ``timestep``, ``frame``, ``ids``, ``types``,
            ``box_lo``, ``box_hi``, ``tilt``, ``boundary`` and ``columns``.

    Raises:
        ParseError: with the file and line, for malformed or truncated frames, duplicate
            ids or particles, non-positive radii, or a frame or timestep not in the file.
    """
    if frame is not None and timestep is not None:
        raise FormatError("give frame or timestep, not both")
    if dim not in (None, 2, 3):
        raise FormatError(f"dim must be 2, 3 or None, got {dim!r}")
    if isinstance(volume, str) and volume not in ("box", "hull"):
        raise FormatError(f"volume must be 'box', 'hull' or a number, got {volume!r}")
    if frame is None and timestep is None:
        frame = -1
    with open_binary(path) as f:
        lines = _Lines(f, path)
        recent: deque = deque(maxlen=max(1, -frame) if frame is not None and frame < 0 else 1)
        index, chosen = 0, None
        while True:
            first = lines.next()
            if first is None:
                break
            if first == "":
                continue
            head = _read_header(lines, first)
            head["frame"] = index
            is_target = (timestep is not None and head["timestep"] == timestep) or (
                frame is not None and frame >= 0 and index == frame
            )
            if is_target:
                chosen = (head, _parse_atoms(lines, head, radius, dim))
                break
            head["offset"], head["lines_before"] = f.tell(), lines.n
            lines.skip(head["n"], "atom")
            recent.append(head)
            index += 1
        if chosen is None:
            if timestep is not None:
                raise ParseError(f"no frame with timestep {timestep}", path=path)
            if frame >= 0 or len(recent) < -frame or index < -frame:
                raise ParseError(
                    f"frame {frame} asked, but the file has {index} frame(s)", path=path
                )
            head = recent[0]
            f.seek(head["offset"])
            lines.n = head["lines_before"]
            chosen = (head, _parse_atoms(lines, head, radius, dim))
    head, (pos, rad, linenos, info, size, lo) = chosen
    if isinstance(volume, str) and volume == "box":
        vol = float(np.prod(size))
        if not vol > 0:
            raise ParseError(
                f"box has no volume (edges {size.tolist()})", path=path, line=head["line"]
            )
        org = origin if origin is not None else lo + 0.5 * size
    else:
        vol = None if isinstance(volume, str) else volume  # "hull"; a number: from_arrays checks
        org = origin
    packing = _finish(
        path,
        pos,
        rad,
        linenos,
        contact_point_rule=contact_point_rule,
        gap_tolerance=gap_tolerance,
        volume=vol,
        origin=org,
        what="atom",
    )
    if return_info:
        info.update(timestep=head["timestep"], frame=head["frame"])
        return packing, info
    return packing


# --------------------------------------------------------------------------- YADE


def read_yade_text(
    path: str | os.PathLike,
    *,
    dim: int | None = None,
    contact_point_rule: ContactPointRule = "center_line",
    gap_tolerance: float = 0.0,
    volume: float | None = None,
    origin=None,
) -> Packing:
    """Read a YADE plain-text export (``yade.export.text``): one sphere a line,
    ``x y z r`` separated by blanks (or commas); ``#`` comments (such as YADE's
    ``#format x_y_z_r``) and blank lines are skipped.

    ``dim=2`` reads a 2D packing (z dropped; it must be equal for every sphere). Volume and
    origin default to the convex hull of the centres, as in
    :meth:`jaxgran.Packing.from_arrays`.

    Raises:
        ParseError: with file and line, for a row that is not 4 numbers, NaN, a radius
            <= 0, duplicate spheres, or a file that does not make a valid packing.
    """
    if dim not in (None, 2, 3):
        raise FormatError(f"dim must be 2, 3 or None, got {dim!r}")
    rows, linenos = [], []
    with open_binary(path) as f:
        for ln, content, _ in data_lines(f, path):
            if not content:
                continue
            fields = split_fields(content)
            if len(fields) != 4:
                raise ParseError(
                    f"expected 4 fields (x y z r), got {len(fields)}", path=path, line=ln
                )
            rows.append(fields)
            linenos.append(ln)
    if not rows:
        raise ParseError("no sphere rows", path=path)
    table = to_floats(rows, linenos, path, "sphere")
    lines = np.asarray(linenos)
    pos, rad = table[:, :3], table[:, 3]
    if dim == 2:
        pos = _flatten_2d(pos, lines, path, "sphere")
    return _finish(
        path,
        pos,
        rad,
        lines,
        contact_point_rule=contact_point_rule,
        gap_tolerance=gap_tolerance,
        volume=volume,
        origin=origin,
        what="sphere",
    )
