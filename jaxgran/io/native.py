"""Whole-packing files: ``.npz`` (numpy, no pickles) and ``.json`` (plain JSON).

Both hold every field of a :class:`~jaxgran.Packing` exactly (N particles, M contacts, d):
``positions`` (N, d), ``radii`` (N,), ``contacts`` (M, 2) int, ``contact_points`` (M, d),
``volume``, ``origin`` (d,), ``contact_point_rule`` and ``gap_tolerance`` (a number or
none), with ``format = "jaxgran.Packing"`` and ``version = 1``. Floats are stored in binary
(npz) or with Python's shortest exact repr (JSON), so a load gives back the same bits.
``.npz`` files are read with ``np.load(..., allow_pickle=False)``; JSON with :mod:`json`
(``NaN`` and ``Infinity`` refused). Units are the user's.
"""

from __future__ import annotations

import io
import json
import math
import os
from pathlib import Path

import numpy as np

from ..errors import FormatError, PackingError, ParseError
from ..packing import Packing
from ._common import check_counts, check_particles, read_json, read_npz
from .atomic import atomic_write

__all__ = ["load_packing", "save_packing"]

FORMAT = "jaxgran.Packing"
VERSION = 1
_RULES = ("center_line", "gap_middle", "given")
_FLOATS = ("positions", "radii", "contact_points", "volume", "origin")


def _format_of(path, fmt: str | None) -> str:
    f = (fmt or Path(path).suffix.lstrip(".")).lower()
    if f not in ("npz", "json"):
        raise FormatError(f"unknown packing file format {f!r} for {path}: use .npz or .json")
    return f


def _fields(packing: Packing) -> dict:
    return {
        "positions": np.asarray(packing.positions, dtype=np.float64),
        "radii": np.asarray(packing.radii, dtype=np.float64),
        "contacts": np.asarray(packing.contacts, dtype=np.int64).reshape(-1, 2),
        "contact_points": np.asarray(packing.contact_points, dtype=np.float64),
        "volume": np.asarray(packing.volume, dtype=np.float64).reshape(()),
        "origin": np.asarray(packing.origin, dtype=np.float64),
    }


def save_packing(
    packing: Packing, path: str | os.PathLike, overwrite: bool = False, *, format: str | None = None
) -> Path:
    """Save every field of ``packing`` to ``path`` (``.npz`` or ``.json``, or ``format=``),
    atomically; raises :class:`~jaxgran.errors.OutputExistsError` if the file exists and
    ``overwrite`` is false. Returns the path."""
    fmt = _format_of(path, format)
    fields = _fields(packing)
    tol = packing.gap_tolerance
    if fmt == "npz":
        buf = io.BytesIO()
        np.savez(
            buf,
            format=np.array(FORMAT),
            version=np.array(VERSION, dtype=np.int64),
            contact_point_rule=np.array(str(packing.contact_point_rule)),
            gap_tolerance=np.array([] if tol is None else [float(tol)], dtype=np.float64),
            **fields,
        )
        return atomic_write(path, buf.getvalue(), overwrite=overwrite)
    doc = {
        "format": FORMAT,
        "version": VERSION,
        "dim": packing.dim,
        **{k: v.tolist() for k, v in fields.items()},
        "contact_point_rule": str(packing.contact_point_rule),
        "gap_tolerance": None if tol is None else float(tol),
    }
    return atomic_write(path, json.dumps(doc, allow_nan=False) + "\n", overwrite=overwrite)


def _build(path, f: dict) -> Packing:
    """Check types and shapes of the loaded fields and build the Packing (ParseError)."""
    if f.get("format") != FORMAT:
        raise ParseError(f"not a jaxgran packing file (format {f.get('format')!r})", path=path)
    if f.get("version") != VERSION:
        raise ParseError(f"unsupported packing file version {f.get('version')!r}", path=path)
    rule = f.get("contact_point_rule")
    if rule not in _RULES:
        raise ParseError(f"contact_point_rule {rule!r} is not one of {_RULES}", path=path)
    tol = f.get("gap_tolerance")
    if tol is not None and (not isinstance(tol, float) or not np.isfinite(tol)):
        raise ParseError(f"gap_tolerance {tol!r} is not a finite number", path=path)
    pos = f["positions"]
    if pos.ndim != 2 or pos.shape[1] not in (2, 3):
        raise ParseError(f"positions must have shape (N, 2 or 3), got {pos.shape}", path=path)
    n, d = pos.shape
    shapes = {
        "radii": (n,),
        "contacts": (None, 2),
        "contact_points": (None, d),
        "volume": (),
        "origin": (d,),
    }
    for key, shape in shapes.items():
        arr = f[key]
        if arr.ndim != len(shape) or any(
            s is not None and s != t for s, t in zip(shape, arr.shape, strict=True)
        ):
            raise ParseError(f"{key} has shape {arr.shape}, expected {shape}", path=path)
    if f["contact_points"].shape[0] != f["contacts"].shape[0]:
        raise ParseError(
            f"{f['contacts'].shape[0]} contacts but {f['contact_points'].shape[0]} contact points",
            path=path,
        )
    for key in _FLOATS:
        if not np.all(np.isfinite(f[key])):
            raise ParseError(f"{key} has NaN or infinite values", path=path)
    check_counts(path, n, len(f["contacts"]))
    check_particles(pos, f["radii"], None, path)
    try:
        p = Packing.from_arrays(
            pos,
            f["radii"],
            f["contacts"],
            contact_points=f["contact_points"],
            volume=float(f["volume"]),
            origin=f["origin"],
        )
        return p.replace(contact_point_rule=rule, gap_tolerance=tol)
    except PackingError as exc:
        raise ParseError(f"not a valid packing: {exc}", path=path) from exc


_NPZ_FIELDS = ("format", "version", "contact_point_rule", "gap_tolerance", "contacts", *_FLOATS)


def _npz_shapes(path):
    """Check the members' declared sizes (from their headers, before inflating them)."""

    def check(heads: dict) -> None:
        pos, con = heads["positions"][0], heads["contacts"][0]
        if len(pos) != 2 or pos[1] not in (2, 3):
            raise ParseError(f"positions must have shape (N, 2 or 3), got {pos}", path=path)
        if len(con) != 2 or con[1] != 2:
            raise ParseError(f"contacts must have shape (M, 2), got {con}", path=path)
        n, m, d = pos[0], con[0], pos[1]
        check_counts(path, n, m)
        most = {"positions": n * d, "contacts": 2 * m, "radii": n, "contact_points": m * d}
        most["origin"] = d
        for key in _NPZ_FIELDS:
            size = math.prod(heads[key][0])
            if size > most.get(key, 1) or heads[key][1].itemsize > 4096:
                raise ParseError(
                    f"{key} has shape {heads[key][0]} and dtype {heads[key][1]}, which do not "
                    f"fit {n} particles and {m} contacts",
                    path=path,
                )

    return check


def _load_npz(path) -> dict:
    raw = read_npz(path, _NPZ_FIELDS, check=_npz_shapes(path))
    out = {}
    for k in ("format", "contact_point_rule"):
        a = raw[k]
        if a.dtype.kind != "U" or a.ndim != 0:
            raise ParseError(f"{k} must be a string", path=path)
        out[k] = str(a)
    v = raw["version"]
    out["version"] = int(v) if v.dtype.kind in "iu" and v.ndim == 0 else None
    t = raw["gap_tolerance"]
    if t.dtype.kind != "f" or t.shape not in ((0,), (1,)):
        raise ParseError("gap_tolerance must be a float array of length 0 or 1", path=path)
    out["gap_tolerance"] = float(t[0]) if t.shape == (1,) else None
    for k in _FLOATS:
        if raw[k].dtype.kind not in "fiu":
            raise ParseError(f"{k} must be numeric, got dtype {raw[k].dtype}", path=path)
        out[k] = raw[k].astype(np.float64)
    if raw["contacts"].dtype.kind not in "iu":
        raise ParseError(f"contacts must be integers, got dtype {raw['contacts'].dtype}", path=path)
    out["contacts"] = raw["contacts"].astype(np.int64)
    return out


def _json_array(doc: dict, key: str, kind: str, path) -> np.ndarray:
    if key not in doc:
        raise ParseError(f"missing field {key!r}", path=path)
    v = doc[key]
    try:
        obj = np.array(v, dtype=object)
    except (ValueError, TypeError, RecursionError):
        raise ParseError(f"{key} is not a rectangular array", path=path) from None
    flat = obj.reshape(-1)
    if kind == "int":
        ok = all(type(x) is int for x in flat)
    else:
        ok = all(type(x) in (int, float) for x in flat)
    if not ok:
        what = "integers" if kind == "int" else "numbers"
        raise ParseError(f"{key} must hold only {what}", path=path)
    try:
        return obj.astype(np.int64 if kind == "int" else np.float64)
    except OverflowError:
        raise ParseError(f"{key} has a number out of range", path=path) from None


def _load_json(path) -> dict:
    doc = read_json(path)
    if not isinstance(doc, dict):
        raise ParseError("a packing file holds one JSON object", path=path)
    out = {k: doc.get(k) for k in ("format", "version", "contact_point_rule")}
    if type(out["version"]) is not int:
        out["version"] = None
    tol = doc.get("gap_tolerance")
    if type(tol) is int:
        tol = float(tol)
    out["gap_tolerance"] = tol if tol is None or type(tol) is float else "invalid"
    for k in _FLOATS:
        out[k] = _json_array(doc, k, "float", path)
    out["contacts"] = _json_array(doc, "contacts", "int", path)
    if out["contacts"].size == 0:
        out["contacts"] = out["contacts"].reshape(0, 2)
    if out["contact_points"].size == 0 and out["positions"].ndim == 2:
        out["contact_points"] = out["contact_points"].reshape(0, out["positions"].shape[1])
    return out


def load_packing(path: str | os.PathLike, *, format: str | None = None) -> Packing:
    """Load a packing saved by :func:`save_packing` (``.npz`` or ``.json``, or ``format=``).

    Raises :class:`~jaxgran.errors.ParseError` (naming the file, and the line for bad
    JSON) for a truncated, crafted or otherwise invalid file."""
    fmt = _format_of(path, format)
    fields = _load_npz(path) if fmt == "npz" else _load_json(path)
    return _build(path, fields)
