"""Recognise a packing or contact file by its content, whatever its suffix.

:func:`detect_format` reads the first few kilobytes and names the format:

==================  ==========================================================
``lammps-dump``     first line ``ITEM: TIMESTEP``, then ``ITEM: NUMBER OF ATOMS``
``lammps-local``    ``ITEM: TIMESTEP`` then ``ITEM: NUMBER OF ENTRIES`` (contacts)
``lammps-data``     a ``N atoms`` header line and an ``Atoms`` section (``write_data``)
``yade-contacts``   ``#format id1 id2 ...`` (the contact export of :mod:`jaxgran.io.yade`)
``yade-text``       ``#format x_y_z_r...``, ``##PERIODIC::``, or rows of >= 4 numbers
``yade-vtk``        VTK XML (``<VTKFile``) or legacy (``# vtk DataFile``)
``mercury-data``    a header of 8 (or 6) numbers starting with an integer count, then
                    rows of 14 (or 8) numbers
``mercury-fstat``   ``#`` lines then rows of 16 numbers (or its ``# time info`` and
                    ``# domain`` header lines)
``npz``             a zip archive (``save_packing``; ``periodic-npz`` with a ``cell``)
``json``            ``{`` (``save_packing``)
``csv``             a ``.csv`` suffix, or a first line of comma-separated names
==================  ==========================================================
"""

from __future__ import annotations

import os
import re
import zipfile
from pathlib import Path

from ..errors import FormatError
from ._common import open_binary

__all__ = ["detect_format", "PARTICLE_FORMATS", "CONTACT_FORMATS"]

PARTICLE_FORMATS = (
    "lammps-dump",
    "lammps-data",
    "yade-text",
    "yade-vtk",
    "mercury-data",
    "npz",
    "periodic-npz",
    "json",
    "csv",
)
CONTACT_FORMATS = ("lammps-local", "yade-contacts", "mercury-fstat")

_HEAD_BYTES = 16384
_NUMBER = re.compile(r"^[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$")


def _numbers(line: str) -> int | None:
    """How many numeric fields a line has (None if any is not a number)."""
    fields = line.split()
    if not fields or not all(_NUMBER.match(t) for t in fields):
        return None
    return len(fields)


def _zip_format(path) -> str:
    try:
        with open_binary(path) as fh, zipfile.ZipFile(fh) as zf:
            names = set(zf.namelist())
    except (zipfile.BadZipFile, OSError, EOFError):
        return "npz"  # the npz reader names what is wrong
    return "periodic-npz" if "cell.npy" in names else "npz"


def _text_format(lines: list[str], suffix: str) -> str | None:
    body = [ln.strip() for ln in lines if ln.strip()]
    if not body:
        return None
    first = body[0]
    if first.startswith("ITEM: TIMESTEP"):
        for ln in body[1:12]:
            if ln.startswith("ITEM: NUMBER OF ENTRIES") or ln.startswith("ITEM: ENTRIES"):
                return "lammps-local"
            if ln.startswith("ITEM: NUMBER OF ATOMS") or ln.startswith("ITEM: ATOMS"):
                return "lammps-dump"
        return "lammps-dump"
    if first.startswith("<?xml") or first.startswith("<VTKFile") or first.startswith("# vtk"):
        return "yade-vtk"
    if first.startswith("{"):
        return "json"
    if any(re.match(r"^\d+\s+atoms\s*(#.*)?$", ln) for ln in body[1:40]):
        return "lammps-data"
    for ln in body[:5]:
        text = ln.lstrip("#").strip()
        if ln.startswith("#") and text.startswith("format"):
            return "yade-contacts" if text.split()[1:3] == ["id1", "id2"] else "yade-text"
        if ln.startswith("#") and text.startswith("PERIODIC::"):
            return "yade-text"
    if len(body) > 1 and body[0].startswith("#") and body[1].startswith("#"):
        if _numbers(body[0][1:]) == 2 and _numbers(body[1][1:]) in (4, 6):
            return "mercury-fstat"  # its time-step header: "# time info", "# domain"
    data = [ln for ln in body if not ln.startswith("#")]
    if suffix == ".csv" or (
        data and "," in data[0] and _numbers(data[0].replace(",", " ")) is None
    ):
        return "csv"
    counts = [_numbers(ln) for ln in data[:3]]
    if (
        counts
        and counts[0] in (8, 6)
        and len(counts) > 1
        and counts[1] == (14 if counts[0] == 8 else 8)
    ):
        return "mercury-data"
    if counts and counts[0] == 16 and any(ln.startswith("#") for ln in body[:5]):
        return "mercury-fstat"
    if suffix == ".fstat":
        return "mercury-fstat"
    if counts and counts[0] is not None and counts[0] >= 4:
        return "yade-text"
    if data and "," in data[0]:
        return "csv"
    return None


_SUFFIXES = {
    ".npz": "npz",
    ".json": "json",
    ".csv": "csv",
    ".dump": "lammps-dump",
    ".lammpstrj": "lammps-dump",
    ".liggghts": "lammps-dump",
    ".lmp": "lammps-dump",
    ".txt": "yade-text",
    ".yade": "yade-text",
    ".vtu": "yade-vtk",
    ".vtk": "yade-vtk",
    ".data": "mercury-data",
    ".fstat": "mercury-fstat",
}


def detect_format(path: str | os.PathLike) -> str:
    """The format of a packing or contact file, from its content (module docstring);
    the suffix decides only when the content does not (e.g. an empty file, whose reader
    then says what is missing). FormatError when neither does."""
    with open_binary(path) as fh:
        head = fh.read(_HEAD_BYTES)
    suffix = Path(path).suffix.lower()
    if head.startswith(b"PK\x03\x04") or (not head and suffix == ".npz"):
        return _zip_format(path) if head else "npz"
    if head.startswith(b"\xef\xbb\xbf"):
        head = head[3:]
    text = head.decode("utf-8", errors="replace")
    lines = text.splitlines()
    if len(head) == _HEAD_BYTES and lines:
        lines = lines[:-1]  # the last may be cut
    fmt = _text_format(lines[:60], suffix)
    if fmt is None:
        fmt = _SUFFIXES.get(suffix)
        if fmt is None and Path(path).name.startswith("dump."):
            fmt = "lammps-dump"
    if fmt is None:
        raise FormatError(
            f"{path}: unknown packing format (suffix {suffix!r}, content not recognised); "
            "jaxgran reads LAMMPS/LIGGGHTS dumps and data files, YADE text and VTK exports, "
            "MercuryDPM .data, and its own .npz, .json and .csv"
        )
    return fmt
