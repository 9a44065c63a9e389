"""MercuryDPM output: the particle file ``.data`` and the contact file ``.fstat``.

Supported layouts (as MercuryDPM writes them; units are the file's):

* ``.data`` (:func:`read_mercury_data`): time steps one after the other, each a header
  line then one line a particle.
  3D header ``N time xmin ymin zmin xmax ymax zmax``, particle lines
  ``x y z vx vy vz rad qx qy qz xi yi zi indSpecies`` (14 columns: position, velocity,
  radius, orientation, angular velocity, species);
  2D header ``N time xmin ymin xmax ymax``, particle lines
  ``x y vx vy rad q xi indSpecies`` (8 columns).
  Particles are numbered by their row (0-based), which the ``.fstat`` indices refer to.
  The domain (xmin..xmax) is the box; a ``.data`` file does not say which walls are
  periodic, so the packing is free (``volume="box"`` gives the domain's volume).
* ``.fstat`` (:func:`read_mercury_fstat`): ``#`` header lines, then one line a contact
  ``time i j cx cy cz delta deltat fn ft nx ny nz tx ty tz``: the time, the indices of the
  two particles (a negative or out-of-range ``j``, a wall, is dropped and counted), the
  contact point, the normal and tangential overlaps, the magnitudes of the normal force
  (positive when repulsive) and of the tangential force, the unit normal (MercuryDPM's
  points from particle j to particle i) and the unit tangential direction of the force on i.
  In jaxgran's signs the force on i (the first particle) is ``fn n_file + ft t``, and the
  normal from i to j is ``-n_file``; the reader converts.
"""

from __future__ import annotations

import os
import re
from collections import deque

import numpy as np

from ..errors import FormatError, ParseError
from ..packing import ContactPointRule
from ._common import MAX_FILE_PARTICLES, data_lines, decode, open_binary, split_fields, to_floats
from ._dem import (
    DEM_CONTACT_POINT,
    ContactTable,
    ParticleFrame,
    box_cell,
    check_dim_option,
    frame_info,
    frame_packing,
    int_column,
    parse_rows,
)

__all__ = ["read_mercury_data", "read_mercury_fstat"]

_NUMBER = re.compile(r"^[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$")

_WIDTH = {8: (3, 14), 6: (2, 8)}  # header fields -> (dim, particle columns)


def _header(text: str, path, ln: int) -> tuple[int, float, np.ndarray, np.ndarray, int, int]:
    fields = text.split()
    if len(fields) not in _WIDTH:
        raise ParseError(
            f"a time-step header has 8 fields (N time xmin ymin zmin xmax ymax zmax) or 6 in "
            f"2D, got {len(fields)}",
            path=path,
            line=ln,
        )
    v = to_floats([fields], [ln], path, "header")[0]
    n = v[0]
    if n != int(n) or n < 1 or n > MAX_FILE_PARTICLES:
        raise ParseError(
            f"particle count {fields[0][:40]!r} is not 1..{MAX_FILE_PARTICLES}", path=path, line=ln
        )
    d, width = _WIDTH[len(fields)]
    return int(n), float(v[1]), v[2 : 2 + d], v[2 + d : 2 + 2 * d], d, width


def _rows(f, n: int, ln: int, path, keep: bool) -> list[bytes]:
    rows = []
    for k in range(n):
        raw = f.readline()
        if not raw:
            raise ParseError(
                f"time step has {k} of {n} particle lines (truncated?)", path=path, line=ln + k + 1
            )
        if keep:
            rows.append(raw)
    return rows


def read_data_frame(path, *, frame=None, time=None) -> ParticleFrame:
    """One time step of a ``.data`` file (streamed: earlier steps are skipped unparsed)."""
    if frame is not None and time is not None:
        raise FormatError("give frame or time, not both")
    frame = -1 if frame is None and time is None else frame
    recent = deque(maxlen=-frame) if frame is not None and frame < 0 else None
    chosen, index, ln = None, 0, 0
    with open_binary(path) as f:
        while chosen is None:
            raw = f.readline()
            if not raw:
                break
            ln += 1
            text = decode(raw, path, ln).strip()
            if not text:
                continue
            n, t, lo, hi, d, width = _header(text, path, ln)
            head = dict(n=n, time=t, lo=lo, hi=hi, d=d, width=width, line=ln, index=index)
            take = (time is not None and t == time) or (frame is not None and frame == index)
            head["rows"] = _rows(f, n, ln, path, keep=take or recent is not None)
            ln += n
            index += 1
            if take:
                chosen = head
            elif recent is not None:
                recent.append(head)
    if chosen is None:
        if time is not None:
            raise ParseError(f"no time step at time {time}", path=path)
        if recent is None or len(recent) < -frame:
            raise ParseError(
                f"frame {frame} asked, but the file has {index} time step(s)", path=path
            )
        chosen = recent[0]
    return _frame(path, chosen)


def _frame(path, head: dict) -> ParticleFrame:
    d, n = head["d"], head["n"]
    first = head["line"] + 1
    table = parse_rows(head["rows"], head["width"], first, path, "particle")
    lo = np.zeros(3)
    hi = np.ones(3)
    lo[:d], hi[:d] = head["lo"], head["hi"]
    pos = table[:, :3] if d == 3 else table[:, :2]
    rad = table[:, 6] if d == 3 else table[:, 4]
    species = int_column(table[:, -1], np.arange(first, first + n), path, "indSpecies")
    return ParticleFrame(
        positions=pos,
        radii=rad,
        lines=np.arange(first, first + n),
        ids=None,
        cell=box_cell(lo, hi)[:d, :d] if d == 2 else box_cell(lo, hi),
        periodic=(False,) * d,
        box_lo=lo[:d],
        head_line=head["line"],
        meta={
            "format": "MercuryDPM data",
            "frame": int(head["index"]),
            "timestep": None,
            "time": head["time"],
            "columns": "x y z vx vy vz rad qx qy qz xi yi zi indSpecies".split()
            if d == 3
            else "x y vx vy rad q xi indSpecies".split(),
            "types": species,
        },
    )


def read_mercury_data(
    path: str | os.PathLike,
    *,
    frame: int | None = None,
    time: float | None = None,
    dim: int | None = None,
    contact_point_rule: ContactPointRule = DEM_CONTACT_POINT,
    gap_tolerance: float = 0.0,
    volume: float | str = "box",
    origin=None,
    return_info: bool = False,
):
    """Read one time step of a MercuryDPM ``.data`` file (layout in the module docstring):
    ``frame`` its index (default the last; negative from the end) or ``time`` its time.
    A free packing; ``volume="box"`` (default) is the domain's, ``"hull"`` or a number.
    Other arguments as for :func:`jaxgran.io.read_lammps_dump`."""
    check_dim_option(dim)
    fr = read_data_frame(path, frame=frame, time=time)
    packing = frame_packing(
        path,
        fr,
        dim=dim,
        periodic=False,
        contact_point_rule=contact_point_rule,
        gap_tolerance=gap_tolerance,
        volume=volume,
        origin=origin,
    )
    return (packing, frame_info(fr, packing)) if return_info else packing


_FSTAT = "time i j cx cy cz delta deltat fn ft nx ny nz tx ty tz".split()


def read_mercury_fstat(path: str | os.PathLike, *, time: float | None = None) -> ContactTable:
    """Read the contacts of one time of a MercuryDPM ``.fstat`` file (module docstring):
    ``time`` (default the last time in the file). Rows with a wall (negative ``j``) are
    dropped (``meta["walls"]`` counts them). Returns a
    :class:`~jaxgran.io._dem.ContactTable` in jaxgran's signs (force on i, normal i -> j)."""
    rows, linenos, headers = [], [], []
    with open_binary(path) as f:
        for ln, content, comment in data_lines(f, path):
            if not content:
                head = comment.split()
                if len(head) == 2 and all(_NUMBER.match(v) for v in head):
                    headers.append(float(head[0]))  # "# time info": a time step begins
                continue
            fields = split_fields(content)
            if len(fields) != len(_FSTAT):
                raise ParseError(
                    f"expected {len(_FSTAT)} fields ({' '.join(_FSTAT)}), got {len(fields)}",
                    path=path,
                    line=ln,
                )
            rows.append(fields)
            linenos.append(ln)
    if not rows and not headers:
        raise ParseError("no contact rows and no time-step header", path=path)
    table = to_floats(rows, linenos, path, "contact").reshape(len(rows), len(_FSTAT))
    lines = np.asarray(linenos, dtype=np.int64)
    times = table[:, 0]
    last = max([*headers, *(times[-1:].tolist())])
    t = last if time is None else time
    pick = np.nonzero(times == t)[0]
    if len(pick) == 0 and t not in headers:
        raise ParseError(f"no time step at time {t}", path=path)
    table, lines = table[pick], lines[pick]
    ij = np.column_stack([int_column(table[:, k], lines, path, "index") for k in (1, 2)])
    wall = (ij < 0).any(axis=1)
    table, lines, ij = table[~wall], lines[~wall], ij[~wall]
    n_file, t_dir = table[:, 10:13], table[:, 13:16]
    fn, ft = table[:, 8], table[:, 9]
    normal_force = fn[:, None] * n_file
    shear_force = ft[:, None] * t_dir
    return ContactTable(
        ids=ij,
        lines=lines,
        meta={
            "format": "MercuryDPM fstat",
            "frame": None,
            "timestep": None,
            "time": float(t),
            "columns": _FSTAT,
            "walls": int(wall.sum()),
        },
        point=table[:, 3:6].copy(),
        force=normal_force + shear_force,
        normal_force=normal_force,
        shear_force=shear_force,
        normal=-n_file,
        overlap=table[:, 6].copy(),
    )
