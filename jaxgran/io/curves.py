"""Stress-strain curve files: a CSV of :class:`~jaxgran.incremental.StressStrainCurve`.

The format (comments after ``#``; blank lines ignored; a ``# name: ...`` comment names the
curve)::

    # name: biaxial test 3
    strain, sigma_11-sigma_00, std_sigma_11-sigma_00
    -0.001, -0.00171, 2e-5
    -0.002, -0.00342, 2e-5

The header names the columns: ``strain`` (the abscissa, see
:func:`~jaxgran.incremental.calibrate_path`), one column a stress component
(``sigma_ij`` or a signed sum such as ``sigma_11-sigma_00``, tension positive) and, for
every component or for none, ``std_<component>``, its standard deviation. Fields are
separated by commas (or blanks when a line has no comma).

Reading: a ParseError names the file and the line (and the column) of a token that is not a
finite number, a row of the wrong length, a missing or repeated column; the curve's own
checks (strictly monotone strain, positive stds) name the row and its file line.
:func:`write_curve` writes the same format atomically (:mod:`jaxgran.io.atomic`).
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import LoadError, ParseError
from ..incremental.calibration import StressStrainCurve
from ._common import data_lines, open_binary, split_fields
from .atomic import atomic_write

__all__ = ["read_curve", "write_curve"]


def _header(fields: list[str], path, lineno: int) -> tuple[list[str], dict]:
    """(components, {std column index: component index})."""
    if len(set(fields)) != len(fields):
        dup = next(f for f in fields if fields.count(f) > 1)
        raise ParseError(f"column {dup!r} appears twice in the header", path=path, line=lineno)
    if "strain" not in fields or fields[0] != "strain":
        raise ParseError(
            f"the first column must be 'strain' (the abscissa), got {fields[0]!r}",
            path=path,
            line=lineno,
        )
    comps = [f for f in fields[1:] if not f.startswith("std_")]
    stds = {i: f[4:] for i, f in enumerate(fields) if f.startswith("std_")}
    if not comps:
        raise ParseError("no stress component column in the header", path=path, line=lineno)
    for i, c in stds.items():
        if c not in comps:
            raise ParseError(f"column {fields[i]!r} is the std of no component column",
                             path=path, line=lineno)  # fmt: skip
    if stds and len(stds) != len(comps):
        missing = [c for c in comps if c not in stds.values()]
        raise ParseError(f"give std_ columns for every component or for none; missing "
                         f"{['std_' + c for c in missing]}", path=path, line=lineno)  # fmt: skip
    return comps, {i: comps.index(c) for i, c in stds.items()}


def _number(tok: str, column: str, path, lineno: int) -> float:
    try:
        v = float(tok)
    except ValueError:
        raise ParseError(f"column {column!r}: {tok[:40]!r} is not a number", path=path,
                         line=lineno) from None  # fmt: skip
    if not math.isfinite(v):
        raise ParseError(f"column {column!r}: {tok[:40]!r} is not a finite number (NaN or "
                         "infinite)", path=path, line=lineno)  # fmt: skip
    return v


def read_curve(path, *, name: str | None = None) -> StressStrainCurve:
    """Read a curve file (module docstring) into a :class:`StressStrainCurve`."""
    header, hline, rows, lines, title = None, None, [], [], None
    with open_binary(path) as fh:
        for lineno, content, comment in data_lines(fh, path):
            if comment.lower().startswith("name:") and title is None:
                title = comment[5:].strip()
            if not content:
                continue
            fields = split_fields(content)
            if header is None:
                header, hline = fields, lineno
                continue
            if len(fields) != len(header):
                raise ParseError(f"{len(fields)} fields, the header has {len(header)}",
                                 path=path, line=lineno)  # fmt: skip
            rows.append([_number(t, c, path, lineno) for t, c in zip(fields, header, strict=True)])
            lines.append(lineno)
    if header is None:
        raise ParseError("no header line (strain, components...)", path=path)
    comps, std_cols = _header(header, path, hline)
    if not rows:
        raise ParseError("no data rows after the header", path=path, line=hline)
    a = np.asarray(rows)
    comp_cols = [header.index(c) for c in comps]
    std = None
    if std_cols:
        std = np.zeros((len(rows), len(comps)))
        for i, c in std_cols.items():
            std[:, c] = a[:, i]
    try:
        return StressStrainCurve(a[:, 0], a[:, comp_cols], tuple(comps), std=std,
                                 name=name or title or str(path), lines=tuple(lines),
                                 source=str(path))  # fmt: skip
    except LoadError as exc:
        raise ParseError(str(exc), path=path) from exc


def write_curve(path, curve: StressStrainCurve, *, overwrite: bool = False):
    """Write ``curve`` in the format of :func:`read_curve` (atomically); the path written."""
    cols = ["strain", *curve.components]
    if curve.std is not None:
        cols += [f"std_{c}" for c in curve.components]
    out = [f"# name: {curve.name}", ", ".join(cols)]
    for k in range(len(curve.strain)):
        vals = [curve.strain[k], *curve.stress[k]]
        if curve.std is not None:
            vals += list(curve.std[k])
        out.append(", ".join(f"{float(v):.17g}" for v in vals))
    return atomic_write(path, "\n".join(out) + "\n", overwrite=overwrite)
