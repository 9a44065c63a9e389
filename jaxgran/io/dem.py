"""Readers for DEM codes' files, one module a code: :mod:`jaxgran.io.lammps`
(LAMMPS/LIGGGHTS dumps, ``write_data`` files, local dumps of contacts),
:mod:`jaxgran.io.yade` (text, ``SpherePack.save``, VTK, contact export) and
:mod:`jaxgran.io.mercury` (``.data`` and ``.fstat``); :mod:`jaxgran.io.detect` recognises a
file by its content. This module dispatches on the detected format
(:func:`particle_frame`, :func:`contact_table`, :func:`load_any`) and keeps the historic
names ``read_lammps_dump`` and ``read_yade_text`` importable from ``jaxgran.io.dem``.

Without a contact file, contacts are detected from the geometry (pairs whose surface gap is
at most ``gap_tolerance``; DEM particles overlap slightly, so the default ``0.0`` finds the
overlapping and touching pairs), and contact points default to the middle of the overlap
(``"gap_middle"``), where DEM codes put them. Units are the file's.
"""

from __future__ import annotations

import os

from ..errors import FormatError, ParseError
from . import lammps, lammps_data, mercury, yade
from ._dem import ContactTable, ParticleFrame
from .detect import CONTACT_FORMATS, detect_format
from .lammps import read_lammps_contacts, read_lammps_data, read_lammps_dump
from .mercury import read_mercury_data, read_mercury_fstat
from .yade import read_yade_contacts, read_yade_text, read_yade_vtk

__all__ = [
    "contact_table",
    "load_any",
    "particle_frame",
    "read_lammps_contacts",
    "read_lammps_data",
    "read_lammps_dump",
    "read_mercury_data",
    "read_mercury_fstat",
    "read_yade_contacts",
    "read_yade_text",
    "read_yade_vtk",
]

_DEM_READERS = {
    "lammps-dump": read_lammps_dump,
    "lammps-data": read_lammps_data,
    "yade-text": read_yade_text,
    "yade-vtk": read_yade_vtk,
    "mercury-data": read_mercury_data,
}


def particle_frame(
    path, *, frame=None, timestep=None, radius=None, periodic="auto", fmt: str | None = None
) -> ParticleFrame:
    """The chosen frame of a DEM particle file of any supported format."""
    fmt = fmt or detect_format(path)
    if radius is not None and fmt != "lammps-dump":
        raise FormatError(f"radius= is for LAMMPS dumps without a size column, not {fmt}")
    if fmt == "lammps-dump":
        return lammps.read_dump_frame(path, frame=frame, timestep=timestep, radius=radius)
    if timestep is not None:
        raise FormatError(f"timestep= chooses a frame of a LAMMPS dump only, not of {fmt}")
    if fmt == "mercury-data":
        return mercury.read_data_frame(path, frame=frame)
    if frame not in (None, 0, -1):
        raise FormatError(f"a {fmt} file holds one frame; frame={frame} asked")
    if fmt == "lammps-data":
        return lammps_data.read_data_frame(path, periodic=periodic is True)
    if fmt == "yade-text":
        return yade.read_text_frame(path)
    if fmt == "yade-vtk":
        return yade.read_vtk_frame(path)
    if fmt in CONTACT_FORMATS:
        raise ParseError(f"is a contact file ({fmt}), not a particle file", path=path)
    raise FormatError(f"{path}: {fmt} is not a DEM particle format")


def contact_table(path, frame: ParticleFrame | None = None, *, columns=None) -> ContactTable:
    """The contacts of a contact file (LAMMPS local dump, YADE contact export, MercuryDPM
    ``.fstat``) for the particle ``frame``: the same timestep (dump) or time (fstat)."""
    fmt = detect_format(path)
    meta = {} if frame is None else frame.meta
    if fmt == "lammps-local":
        ts = meta.get("timestep")
        try:
            return read_lammps_contacts(path, timestep=ts, columns=columns)
        except ParseError as exc:
            if ts is not None and "no frame with timestep" in str(exc):
                raise ParseError(
                    f"no contacts at timestep {ts}, the timestep of the particle frame",
                    path=path,
                ) from None
            raise
    if columns is not None:
        raise FormatError("columns= names the entries of a LAMMPS local dump only")
    if fmt == "yade-contacts":
        return read_yade_contacts(path)
    if fmt == "mercury-fstat":
        return read_mercury_fstat(path, time=meta.get("time"))
    raise ParseError(
        f"is not a contact file ({fmt}); contacts are read from LAMMPS/LIGGGHTS local dumps, "
        "the YADE contact export (see jaxgran.io.yade) and MercuryDPM .fstat files",
        path=path,
    )


def load_any(path: str | os.PathLike, **kwargs):
    """Read a packing, choosing the reader by the file's content
    (:func:`jaxgran.io.detect_format`; the suffix only when the content does not decide):
    LAMMPS/LIGGGHTS dumps and data files, YADE text and VTK exports, MercuryDPM ``.data``,
    jaxgran's ``.npz``/``.json`` (:func:`~jaxgran.io.load_packing`; a periodic ``.npz``:
    :meth:`~jaxgran.periodic.PeriodicPacking.load_npz`) and ``.csv``. Keyword arguments go
    to that reader (e.g. ``periodic="auto"`` for a dump whose box is periodic)."""
    from ..periodic import PeriodicPacking
    from .csvfiles import read_csv
    from .native import load_packing

    fmt = detect_format(path)
    if fmt in _DEM_READERS:
        return _DEM_READERS[fmt](path, **kwargs)
    if fmt in ("npz", "json"):
        return load_packing(path, **kwargs)
    if fmt == "periodic-npz":
        return PeriodicPacking.load_npz(path, **kwargs)
    if fmt == "csv":
        return read_csv(path, **kwargs)
    raise ParseError(
        f"is a contact file ({fmt}), not a packing; read it with jaxgran.io.read_dem(packing, "
        "contacts=...)",
        path=path,
    )
