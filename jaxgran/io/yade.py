"""YADE files: sphere exports (``export.text``, ``export.textExt``, ``SpherePack.save``),
VTK sphere exports (``VTKRecorder``, through meshio) and a contact export.

Supported layouts (units are the file's):

* **Text** (:func:`read_yade_text`): one sphere a line, blank- (or comma-) separated.
  With a ``#format`` header (``export.text``/``textExt``: ``#format x_y_z_r``,
  ``x_y_z_r_matId``, ``id_x_y_z_r_matId``, ``x_y_z_r_attrs`` ...) the columns are named by
  it (``_``-separated; ``attrs`` stands for any number of extra columns, which are ignored;
  ``id`` names the body ids). Without one, the first four columns are ``x y z r`` and any
  more are ignored (``SpherePack.save`` writes ``x y z r clumpId``). Every row has the same
  number of columns. A periodic cell: ``SpherePack.save``'s first line
  ``##PERIODIC:: Lx Ly Lz`` (an orthogonal cell; its origin is 0), or the same comment
  written by ``textExt(..., comment='PERIODIC:: Lx Ly Lz')``; nine numbers are YADE's
  ``O.cell.hSize`` row by row (its *columns* are the cell vectors).
* **VTK** (:func:`read_yade_vtk`): ``VTKRecorder(recorders=['spheres'])`` ``.vtu`` files
  (points are the centres, point data ``radii``); read with meshio (extra ``vtk``).
* **Contacts** (:func:`read_yade_contacts`): a text file with a ``#format`` header naming
  its columns, written by this few-line addition to a YADE script::

      with open("contacts.txt", "w") as out:
          out.write("#format id1 id2 nx ny nz cpx cpy cpz fnx fny fnz fsx fsy fsz "
                    "kn ks kr ktw\\n")
          for i in O.interactions:
              if not i.isReal:
                  continue
              g, p = i.geom, i.phys
              kr, ktw = getattr(p, "kr", 0.0), getattr(p, "ktw", 0.0)
              vals = (*g.normal, *g.contactPoint, *p.normalForce, *p.shearForce,
                      p.kn, p.ks, kr, ktw)
              out.write(f"{i.id1} {i.id2} " + " ".join(repr(float(v)) for v in vals) + "\\n")

  Columns: body ids ``id1 id2``; the normal ``nx ny nz`` (YADE's ``ScGeom.normal``, from
  id1 to id2); the contact point ``cpx cpy cpz``; ``NormPhys.normalForce`` ``fnx fny fnz``
  and ``NormShearPhys.shearForce`` ``fsx fsy fsz``; stiffnesses ``kn ks`` and, for
  ``CohFrictPhys``, the rolling and twisting ``kr ktw``; optional ``delta`` (the overlap,
  ``ScGeom.penetrationDepth``). Any subset after ``id1 id2`` may be written. YADE applies
  ``normalForce + shearForce`` to id2 and its opposite to id1, so the force on id1 in
  jaxgran's sign (tension positive) is ``-(normalForce + shearForce)``: the reader converts.
  The ids are YADE body ids; they index the spheres of the particle file when it has an
  ``id`` column (``textExt(format='id_x_y_z_r_matId')``), else its row order (no
  non-spherical bodies before the spheres). In a periodic cell the image of id2 is taken
  as the nearest one (``i.cellDist`` is not needed).
"""

from __future__ import annotations

import contextlib
import io
import os

import numpy as np

from ..errors import FormatError, MissingDependencyError, ParseError
from ..packing import ContactPointRule, Packing
from ..periodic import PeriodicPacking
from ._common import data_lines, open_binary, split_fields, to_floats
from ._dem import (
    DEM_CONTACT_POINT,
    ContactTable,
    ParticleFrame,
    check_dim_option,
    frame_info,
    frame_packing,
    int_column,
    table_from_columns,
    unique_ids,
)

__all__ = ["read_yade_contacts", "read_yade_text", "read_yade_vtk"]


def _periodic_comment(comment: str, path, ln: int) -> np.ndarray | None:
    """The cell of a ``PERIODIC::`` comment, or None."""
    text = comment.lstrip("#").strip()
    if not text.startswith("PERIODIC::"):
        return None
    vals = text[len("PERIODIC::") :].split()
    if len(vals) not in (3, 9):
        raise ParseError(
            f"PERIODIC:: needs 3 cell sizes (or 9 numbers of hSize), got {len(vals)}",
            path=path,
            line=ln,
        )
    v = to_floats([vals], [ln], path, "cell")[0]
    return np.diag(v) if len(v) == 3 else v.reshape(3, 3).T


def _format_columns(comment: str) -> list[str] | None:
    text = comment.lstrip("#").strip()
    if not text.startswith("format"):
        return None
    return text[len("format") :].strip().split("_")


def read_text_frame(path) -> ParticleFrame:
    """A YADE text export as a ParticleFrame (module docstring)."""
    rows, linenos, fmt, cell = [], [], None, None
    with open_binary(path) as f:
        for ln, content, comment in data_lines(f, path):
            if not content:
                if comment and not rows:
                    fmt = _format_columns(comment) or fmt
                    cell = _periodic_comment(comment, path, ln) if cell is None else cell
                continue
            rows.append(split_fields(content))
            linenos.append(ln)
    if not rows:
        raise ParseError("no sphere rows", path=path)
    names = fmt or ["x", "y", "z", "r"]
    missing = [c for c in ("x", "y", "z", "r") if c not in names]
    if missing:
        raise ParseError(f"#format {'_'.join(names)} has no {missing} column", path=path)
    width = len(rows[0])
    least = len([c for c in names if c != "attrs"])
    lines = np.asarray(linenos)
    fixed = fmt is not None and "attrs" not in names
    for k, r in enumerate(rows):
        if (fixed and len(r) != least) or len(r) < least:
            at = "" if fixed else "at least "
            raise ParseError(
                f"expected {at}{least} fields ({'_'.join(names)}), got {len(r)}",
                path=path,
                line=int(lines[k]),
            )
        if len(r) != width:
            raise ParseError(
                f"{len(r)} fields, but {width} on line {linenos[0]}: every row needs the same",
                path=path,
                line=int(lines[k]),
            )
    idx = [names.index(c) for c in ("x", "y", "z", "r")]
    pick = idx + ([names.index("id")] if "id" in names else [])
    table = to_floats([[r[i] for i in pick] for r in rows], linenos, path, "sphere")
    ids, order = None, np.arange(len(rows))
    if "id" in names:
        ids = int_column(table[:, 4], lines, path, "id")
        order = unique_ids(ids, lines, path, "sphere")
        ids = ids[order]
    return ParticleFrame(
        positions=table[order, :3],
        radii=table[order, 3],
        lines=lines[order],
        ids=ids,
        cell=cell,
        periodic=(cell is not None,) * 3,
        box_lo=None if cell is None else np.zeros(3),
        meta={
            "format": "YADE text",
            "frame": 0,
            "timestep": None,
            "columns": names if fmt else ["x", "y", "z", "r"] + ["?"] * (width - 4),
        },
    )


def read_yade_text(
    path: str | os.PathLike,
    *,
    dim: int | None = None,
    contact_point_rule: ContactPointRule = DEM_CONTACT_POINT,
    gap_tolerance: float = 0.0,
    volume: float | str | None = None,
    origin=None,
    periodic: bool | str = False,
    return_info: bool = False,
) -> Packing | PeriodicPacking | tuple:
    """Read a YADE text export: ``export.text`` / ``textExt`` (through the ``#format``
    header, any extra columns) or ``SpherePack.save`` (``x y z r clumpId``, with its
    ``##PERIODIC::`` cell); layouts in the module docstring. ``#`` comments and blank lines
    are skipped.

    ``dim=2`` reads a 2D packing (z dropped; it must be equal for every sphere). Volume and
    origin default to the convex hull of the centres (``volume="box"``: the periodic cell's).
    ``periodic``: ``False`` (default: a free packing), ``"auto"`` (periodic when the file
    carries a cell) or ``True``. ``contact_point_rule`` defaults to ``"gap_middle"``.

    Raises:
        ParseError: with file and line, for a row with too few (or a differing number of)
            fields, NaN, a radius <= 0, duplicate spheres, or a file that does not make a
            valid packing.
    """
    check_dim_option(dim)
    fr = read_text_frame(path)
    packing = frame_packing(
        path,
        fr,
        dim=dim,
        periodic=periodic,
        contact_point_rule=contact_point_rule,
        gap_tolerance=gap_tolerance,
        volume="hull" if volume is None else volume,
        origin=origin,
        what="sphere",
    )
    return (packing, frame_info(fr, packing)) if return_info else packing


def _xml(path) -> bool:
    """Whether the file is VTK XML (opened safely: regular files only)."""
    with open_binary(path) as fh:
        head = fh.read(256).lstrip(b"\xef\xbb\xbf").lstrip()
    return head.startswith(b"<?xml") or head.startswith(b"<VTKFile")


def read_vtk_frame(path) -> ParticleFrame:
    """A VTKRecorder spheres file as a ParticleFrame (meshio)."""
    try:
        import meshio
    except ImportError as exc:  # pragma: no cover - meshio is installed in CI
        raise MissingDependencyError(
            "reading VTK needs meshio: pip install 'jaxgran[vtk]'"
        ) from exc
    sink = io.StringIO()  # meshio prints its complaints (and may call sys.exit)
    try:
        with contextlib.redirect_stdout(sink), contextlib.redirect_stderr(sink):
            mesh = meshio.read(os.fspath(path), file_format="vtu" if _xml(path) else None)
    except (Exception, SystemExit) as exc:  # meshio raises many kinds for a bad file
        why = f"{type(exc).__name__}: {exc}" if str(exc) not in ("", "1") else "meshio refused it"
        raise ParseError(f"not a readable VTK file ({why})", path=path) from None
    data = mesh.point_data
    key = next((k for k in ("radii", "radius", "Radius", "radii_0") if k in data), None)
    if key is None:
        raise ParseError(
            f"no 'radii' point data (YADE VTKRecorder 'spheres'); has {sorted(data)}", path=path
        )
    pos = np.asarray(mesh.points, dtype=np.float64)
    rad = np.asarray(data[key], dtype=np.float64).reshape(-1)
    if pos.ndim != 2 or len(rad) != len(pos):
        raise ParseError(f"{len(rad)} radii for {len(pos)} points", path=path)
    bad = ~np.isfinite(pos).all(axis=1) | ~np.isfinite(rad)
    if bad.any():
        raise ParseError(f"point {int(np.nonzero(bad)[0][0])}: NaN or infinite value", path=path)
    return ParticleFrame(
        positions=pos,
        radii=rad,
        lines=None,
        ids=None,
        cell=None,
        periodic=(False,) * 3,
        box_lo=None,
        meta={"format": "YADE VTK", "frame": 0, "timestep": None, "columns": sorted(data)},
    )


def read_yade_vtk(
    path: str | os.PathLike,
    *,
    dim: int | None = None,
    contact_point_rule: ContactPointRule = DEM_CONTACT_POINT,
    gap_tolerance: float = 0.0,
    volume: float | None = None,
    origin=None,
    return_info: bool = False,
):
    """Read a YADE ``VTKRecorder`` spheres export (``.vtu``/``.vtk``: points the centres,
    point data ``radii``) with meshio; a free packing (volume: the convex hull unless
    given). Other arguments as for :func:`read_yade_text`."""
    check_dim_option(dim)
    fr = read_vtk_frame(path)
    packing = frame_packing(
        path,
        fr,
        dim=dim,
        periodic=False,
        contact_point_rule=contact_point_rule,
        gap_tolerance=gap_tolerance,
        volume="hull" if volume is None else volume,
        origin=origin,
        what="sphere",
    )
    return (packing, frame_info(fr, packing)) if return_info else packing


_YADE_NAMES = {"fsx": "ftx", "fsy": "fty", "fsz": "ftz"}


def read_yade_contacts(path: str | os.PathLike) -> ContactTable:
    """Read the contact export of the module docstring (``#format id1 id2 ...``).

    Returns a :class:`~jaxgran.io._dem.ContactTable` in jaxgran's signs: ``force``,
    ``normal_force`` and ``shear_force`` are those on id1 (YADE's ``normalForce`` and
    ``shearForce`` act on id2, so they are negated)."""
    cols, rows, linenos = None, [], []
    with open_binary(path) as f:
        for ln, content, comment in data_lines(f, path):
            if not content:
                if comment and cols is None and comment.startswith("format"):
                    cols = comment[len("format") :].split()
                continue
            rows.append(split_fields(content))
            linenos.append(ln)
    if cols is None:
        raise ParseError(
            "no '#format id1 id2 ...' header naming the columns (see jaxgran.io.yade)", path=path
        )
    if len(set(cols)) != len(cols):
        raise ParseError(f"repeated column in #format {cols}", path=path)
    for k, r in enumerate(rows):
        if len(r) != len(cols):
            raise ParseError(
                f"expected {len(cols)} fields ({' '.join(cols)}), got {len(r)}",
                path=path,
                line=linenos[k],
            )
    table = to_floats(rows, linenos, path, "contact").reshape(len(rows), len(cols))
    names = [_YADE_NAMES.get(c, c) for c in cols]
    meta = {"format": "YADE contacts", "frame": 0, "timestep": None, "columns": cols}
    t = table_from_columns(table, names, np.asarray(linenos, dtype=np.int64), path, meta)
    parts = [v for v in (t.normal_force, t.shear_force) if v is not None]
    if parts:
        t.normal_force = None if t.normal_force is None else -t.normal_force
        t.shear_force = None if t.shear_force is None else -t.shear_force
        t.force = -sum(parts)
    elif t.force is not None:
        raise FormatError("YADE contacts carry fn*/fs* columns, not fx fy fz")
    return t
