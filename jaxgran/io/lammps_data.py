"""LAMMPS/LIGGGHTS ``write_data`` files (atom styles sphere and granular): the header
(``N atoms``, ``xlo xhi`` ..., ``xy xz yz``) and the ``Atoms`` section, ``atom-ID atom-type
diameter density x y z [ix iy iz]`` (the style named by its ``# sphere`` comment, or taken
as sphere/granular when absent; LIGGGHTS writes no comment). A data file does not record
the boundary: ``periodic=True`` makes the box a periodic cell. Units are the file's.
"""

from __future__ import annotations

import os

import numpy as np

from ..errors import FormatError, ParseError
from ..packing import ContactPointRule
from ._common import MAX_FILE_PARTICLES, decode, open_binary, to_floats
from ._dem import (
    DEM_CONTACT_POINT,
    ParticleFrame,
    box_cell,
    check_dim_option,
    frame_info,
    frame_packing,
    int_column,
    parse_rows,
    unique_ids,
)

__all__ = ["read_lammps_data"]


_HEADER_KEYS = {
    "atoms": 1,
    "xlo xhi": 2,
    "ylo yhi": 2,
    "zlo zhi": 2,
    "xy xz yz": 3,
}
_DATA_STYLES = {  # atom style -> (id, diameter, x, y, z) column indices
    "sphere": (0, 2, 4),
    "granular": (0, 2, 4),
}


def _data_header(f, path) -> tuple[dict, int, str, list]:
    """Header values, the line of ``Atoms``, its style comment and lines seen."""
    head: dict = {"comment": ""}
    n = 0
    for raw in f:
        n += 1
        text = decode(raw, path, n)
        if n == 1:
            head["comment"] = text.strip()
            continue
        content = text.split("#", 1)[0].strip()
        if not content:
            continue
        if content.split()[0] == "Atoms":
            style = text.split("#", 1)[1].strip() if "#" in text else ""
            return head, n, style, []
        for key, count in _HEADER_KEYS.items():
            if content.endswith(key):
                vals = content[: -len(key)].split()
                if len(vals) != count:
                    raise ParseError(
                        f"header line '{key}' needs {count} number(s)", path=path, line=n
                    )
                head[key] = to_floats([vals], [n], path, key)[0]
                break
    raise ParseError("no 'Atoms' section (not a LAMMPS data file?)", path=path, line=n)


def _timestep(comment: str) -> int | None:
    """The timestep of write_data's first line (``..., timestep = N, ...``), or None."""
    parts = comment.rsplit("timestep =", 1)
    value = parts[1].split(",")[0].strip() if len(parts) == 2 else ""
    return int(value) if value.isdigit() else None


def _atom_lines(f, path, at: int, n: int) -> tuple[list[bytes], int, int]:
    """The ``n`` lines of the Atoms section after its line ``at``: (lines, first, last)."""
    raw, lineno, first = [], at, at + 1
    for r in f:
        lineno += 1
        s = r.split(b"#", 1)[0].strip()
        if not s:
            if raw:
                break
            continue
        if not raw:
            first = lineno
        raw.append(s)
        if len(raw) == n:
            break
    if len(raw) < n:
        raise ParseError(f"Atoms section has {len(raw)} of {n} atom lines", path=path, line=lineno)
    return raw, first, lineno


def read_data_frame(path, *, periodic=False) -> ParticleFrame:
    """The ``Atoms`` section of a ``write_data`` file as a ParticleFrame."""
    with open_binary(path) as f:
        head, at, style, _ = _data_header(f, path)
        style = style.split()[0] if style else "sphere"
        if style not in _DATA_STYLES:
            raise ParseError(
                f"atom style {style!r} is not read; use sphere or granular "
                "(id type diameter density x y z [ix iy iz])",
                path=path,
                line=at,
            )
        if "atoms" not in head:
            raise ParseError("header has no 'N atoms' line", path=path, line=at)
        n = int(head["atoms"][0])
        if n <= 0 or n > MAX_FILE_PARTICLES or n != head["atoms"][0]:
            raise ParseError(f"header declares {head['atoms'][0]:g} atoms", path=path, line=at)
        raw, first, _ = _atom_lines(f, path, at, n)
    ncols = len(decode(raw[0], path, first).split())
    if ncols not in (7, 10):
        raise ParseError(
            f"atom line has {ncols} fields; style {style} has 7 (id type diameter density x y "
            "z) or 10 (with ix iy iz)",
            path=path,
            line=first,
        )
    table = parse_rows(raw, ncols, first, path, "atom")
    linenos = np.arange(first, first + n)
    ids = int_column(table[:, 0], linenos, path, "id")
    order = unique_ids(ids, linenos, path, "atom")
    lo = np.array([head.get(k, np.array([0.0, 0.0]))[0] for k in ("xlo xhi", "ylo yhi", "zlo zhi")])
    hi = np.array([head.get(k, np.array([0.0, 1.0]))[1] for k in ("xlo xhi", "ylo yhi", "zlo zhi")])
    has_box = "xlo xhi" in head and "ylo yhi" in head
    flags = None
    if ncols == 10:
        flags = np.column_stack(
            [int_column(table[:, k], linenos, path, "image flag") for k in (7, 8, 9)]
        )[order]
    meta = {
        "format": "LAMMPS data",
        "frame": 0,
        "timestep": _timestep(head["comment"]),
        "boundary": None,
        "columns": ["id", "type", "diameter", "density", "x", "y", "z"]
        + (["ix", "iy", "iz"] if ncols == 10 else []),
        "style": style,
        "image_flags": flags,
    }
    periodic_axes = (bool(periodic),) * 3 if periodic is True else (False,) * 3
    return ParticleFrame(
        positions=table[order, 4:7],
        radii=0.5 * table[order, 2],
        lines=linenos[order],
        ids=ids[order],
        cell=box_cell(lo, hi, head.get("xy xz yz")) if has_box else None,
        periodic=periodic_axes,
        box_lo=lo if has_box else None,
        head_line=at,
        meta=meta,
    )


def read_lammps_data(
    path: str | os.PathLike,
    *,
    dim: int | None = None,
    contact_point_rule: ContactPointRule = DEM_CONTACT_POINT,
    gap_tolerance: float = 0.0,
    volume: float | str = "box",
    origin=None,
    periodic: bool = False,
    return_info: bool = False,
):
    """Read a LAMMPS/LIGGGHTS ``write_data`` file (atom style sphere or granular: ``id type
    diameter density x y z [ix iy iz]``; module docstring). Particles are ordered by id.
    A data file does not record the boundary, so ``periodic=True`` makes the box a periodic
    cell (contacts through the images); other arguments as for :func:`read_lammps_dump`.
    The timestep is read from the first line (``... timestep = N``) when written."""
    check_dim_option(dim)
    if periodic not in (True, False):
        raise FormatError(f"periodic must be True or False for a data file, got {periodic!r}")
    fr = read_data_frame(path, periodic=periodic)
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
    return (packing, frame_info(fr, packing)) if return_info else packing
