"""CSV particle and contact tables.

Particles file: one particle a row, columns ``x, y[, z], r[, flags]`` (N rows, d = 2 or 3).
Fields are separated by commas or, in a row without commas, by blanks. ``#`` starts a
comment. An optional header row names the columns (case-insensitive): ``x``, ``y``, ``z``,
``r`` (or ``radius``; ``d`` or ``diameter`` for diameters) and ``flags`` (integers kept
for the caller, e.g. boundary markers). Without a header the columns are, by count: 3
``x y r`` (2D), 4 ``x y z r`` (3D), 5 ``x y z r flags``; pass ``dim=2`` for ``x y r flags``.

Contacts file (optional): one contact a row, ``a, b`` (particle row numbers, 0-based unless
``index_base=1``) and optionally the contact point ``cx, cy[, cz]``; header optional
(``a, b, cx, cy, cz``). A pair may be written in either order (it is stored as ``a < b``).

:func:`write_csv` writes a header and, in a comment line ``# jaxgran: {json}``, the
packing's volume, origin, contact-point rule and gap tolerance, with every float at full
precision, so :func:`read_csv` gets back exactly the packing written. Units are the user's.
"""

from __future__ import annotations

import io
import json
import os
from pathlib import Path

import numpy as np

from ..errors import FormatError, OutputExistsError, ParseError
from ..packing import ContactPointRule, Packing
from ._common import (
    build_packing,
    check_particles,
    data_lines,
    open_binary,
    split_fields,
    to_floats,
    to_ints,
)
from .atomic import atomic_files, atomic_write, check_writable

__all__ = ["read_csv", "write_csv"]

_META_TAG = "jaxgran:"
_ALIASES = {
    "x": "x",
    "y": "y",
    "z": "z",
    "r": "r",
    "radius": "r",
    "d": "d",
    "diameter": "d",
    "flags": "flags",
    "flag": "flags",
}
_RULES = ("center_line", "gap_middle", "given")


def _is_number(tok: str) -> bool:
    try:
        float(tok)
    except (ValueError, OverflowError):
        return False
    return True


def _read_table(path) -> tuple[list[str] | None, int | None, list[list[str]], list[int], dict]:
    """Header (or None) and its line, data rows of tokens, their line numbers, metadata
    (its line number under the key ``_line``)."""
    header, header_line, rows, linenos, meta = None, None, [], [], {}
    with open_binary(path) as f:
        for ln, content, comment in data_lines(f, path):
            if comment.startswith(_META_TAG) and not rows and header is None:
                try:
                    meta = json.loads(comment[len(_META_TAG) :], parse_constant=_no_constant)
                except (ValueError, RecursionError) as exc:
                    raise ParseError(
                        f"bad jaxgran metadata comment: {exc}", path=path, line=ln
                    ) from None
                if not isinstance(meta, dict):
                    raise ParseError("jaxgran metadata must be a JSON object", path=path, line=ln)
                meta = {**meta, "_line": ln}
            if not content:
                continue
            fields = split_fields(content)
            if header is None and not rows and not all(_is_number(t) for t in fields):
                header, header_line = [t.lower() for t in fields], ln
                continue
            rows.append(fields)
            linenos.append(ln)
    return header, header_line, rows, linenos, meta


def _no_constant(name: str):
    raise ValueError(f"{name} is not allowed")


def _check_counts(rows, linenos, ncol: int, path, what: str) -> None:
    lens = np.fromiter((len(r) for r in rows), dtype=np.int64, count=len(rows))
    bad = np.nonzero(lens != ncol)[0]
    if len(bad):
        k = int(bad[0])
        raise ParseError(
            f"{what} row has {lens[k]} field(s), expected {ncol}", path=path, line=linenos[k]
        )


def _particle_columns(header, header_line, ncol: int, dim, path) -> tuple[list[str], int]:
    if header is not None:
        names = []
        for t in header:
            if t not in _ALIASES:
                raise ParseError(
                    f"unknown column {t!r}: use x, y, z, r (radius, d, diameter), flags",
                    path=path,
                    line=header_line,
                )
            names.append(_ALIASES[t])
        if len(set(names)) != len(names) or ("r" in names and "d" in names):
            raise ParseError(f"repeated column in header {header}", path=path, line=header_line)
        if not {"x", "y"} <= set(names) or not ({"r", "d"} & set(names)):
            raise ParseError(
                f"header {header} needs x, y and r (or d)", path=path, line=header_line
            )
        d = 3 if "z" in names else 2
        if dim is not None and dim != d:
            raise ParseError(f"header {header} has {d} coordinates, dim={dim} asked", path=path)
        return names, d
    if dim is None:
        table = {3: (["x", "y", "r"], 2), 4: (["x", "y", "z", "r"], 3)}
        table[5] = (["x", "y", "z", "r", "flags"], 3)
    else:
        ax = ["x", "y", "z"][:dim]
        table = {dim + 1: (ax + ["r"], dim), dim + 2: (ax + ["r", "flags"], dim)}
    if ncol not in table:
        raise ParseError(
            f"cannot tell the columns of a {ncol}-column file without a header"
            + ("" if dim else " (pass dim=2 or dim=3, or add a header row)"),
            path=path,
        )
    return table[ncol]


def _meta_value(meta: dict, key: str, path):
    v = meta.get(key)
    if v is None:
        return None
    line = meta.get("_line")
    if key == "contact_point_rule":
        if v not in _RULES:
            raise ParseError(
                f"metadata contact_point_rule {v!r} is not one of {_RULES}", path=path, line=line
            )
        return v
    try:
        arr = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        raise ParseError(f"metadata {key} {v!r} is not numeric", path=path, line=line) from None
    want_ndim = 1 if key == "origin" else 0
    if isinstance(v, bool) or arr.ndim != want_ndim or not np.all(np.isfinite(arr)):
        what = "a list of finite numbers" if want_ndim else "a finite number"
        raise ParseError(f"metadata {key} {v!r} is not {what}", path=path, line=line)
    return float(arr) if arr.ndim == 0 else arr


def _read_contacts(path, n: int, d: int, index_base: int):
    header, header_line, rows, linenos, _ = _read_table(path)
    if header is not None:
        want2 = ["a", "b"]
        want = want2 + ["cx", "cy", "cz"][:d]
        if header not in (want2, want):
            raise ParseError(
                f"contacts header {header} must be {want2} or {want}", path=path, line=header_line
            )
        ncol = len(header)
    else:
        ncol = len(rows[0]) if rows else 2
        if ncol not in (2, 2 + d):
            raise ParseError(
                f"contacts row has {ncol} field(s): expected 2 (a, b) or {2 + d} (a, b and the "
                "contact point)",
                path=path,
                line=linenos[0] if rows else None,
            )
    if not rows:
        return np.zeros((0, 2), np.int64), (np.zeros((0, d)) if ncol > 2 else None)
    _check_counts(rows, linenos, ncol, path, "contact")
    pairs = to_ints([r[:2] for r in rows], linenos, path, "contact") - index_base
    points = to_floats([r[2:] for r in rows], linenos, path, "contact point") if ncol > 2 else None
    lines = np.asarray(linenos)
    out = np.nonzero((pairs < 0).any(1) | (pairs >= n).any(1))[0]
    if len(out):
        k = int(out[0])
        raise ParseError(
            f"contact names particle(s) {(pairs[k] + index_base).tolist()}, but the particles "
            f"are numbered {index_base}..{n - 1 + index_base}",
            path=path,
            line=int(lines[k]),
        )
    same = np.nonzero(pairs[:, 0] == pairs[:, 1])[0]
    if len(same):
        raise ParseError("contact joins a particle to itself", path=path, line=int(lines[same[0]]))
    pairs = np.sort(pairs, axis=1)
    order = np.lexsort((pairs[:, 1], pairs[:, 0]))
    sp = pairs[order]
    dup = np.nonzero((sp[1:] == sp[:-1]).all(1))[0]
    if len(dup):
        first, second = sorted((int(order[dup[0]]), int(order[dup[0] + 1])))
        raise ParseError(
            f"duplicate contact {(pairs[second] + index_base).tolist()} (also on line "
            f"{int(lines[first])})",
            path=path,
            line=int(lines[second]),
        )
    return pairs, points


def read_csv(
    path: str | os.PathLike,
    *,
    contacts_path: str | os.PathLike | None = None,
    dim: int | None = None,
    index_base: int = 0,
    contact_point_rule: ContactPointRule | None = None,
    gap_tolerance: float | None = None,
    volume: float | None = None,
    origin=None,
    return_info: bool = False,
) -> Packing | tuple[Packing, dict]:
    """Read a packing from a particles CSV (and optionally a contacts CSV).

    Args:
        path: the particles file (see the module doc for its columns).
        contacts_path: the contacts file; without it contacts are detected as the pairs with
            a surface gap up to ``gap_tolerance``.
        dim: 2 or 3 when the file has no header and its column count is ambiguous.
        index_base: 0 or 1, how the contacts file numbers particles (rows of the particles
            file, in order).
        contact_point_rule, gap_tolerance, volume, origin: as for
            :meth:`jaxgran.Packing.from_arrays`; each defaults to the value recorded in the
            file's ``# jaxgran:`` metadata comment if there is one, else to
            ``"center_line"``, ``0.0``, the convex hull and its centroid. Contact points in
            the contacts file are used as given unless ``contact_point_rule`` is passed,
            which places them anew.
        return_info: also return ``{"flags": (N,) int array or None, "metadata": dict}``.

    Raises:
        ParseError: naming the file and line of a malformed row (wrong number of fields,
            not a number, NaN, radius <= 0), of a duplicate particle (same position) or of a
            contact that names a missing particle; also for a file that does not make a
            valid packing.
    """
    if dim not in (None, 2, 3):
        raise FormatError(f"dim must be 2, 3 or None, got {dim!r}")
    if index_base not in (0, 1):
        raise FormatError(f"index_base must be 0 or 1, got {index_base!r}")
    header, header_line, rows, linenos, meta = _read_table(path)
    if not rows:
        raise ParseError("no particle rows", path=path)
    names, d = _particle_columns(header, header_line, len(rows[0]), dim, path)
    _check_counts(rows, linenos, len(names), path, "particle")
    table = to_floats(rows, linenos, path, "particle")
    col = {name: table[:, k] for k, name in enumerate(names)}
    pos = np.stack([col[a] for a in "xyz"[:d]], axis=1)
    rad = col["r"] if "r" in col else 0.5 * col["d"]
    lines = np.asarray(linenos)
    check_particles(pos, rad, lines, path)
    flags = None
    if "flags" in col:
        f = col["flags"]
        bad = np.nonzero((f != np.round(f)) | (np.abs(f) >= 2.0**63))[0]
        if len(bad):
            raise ParseError(
                f"flags must be integers within int64, got {float(f[bad[0]])!r}",
                path=path,
                line=int(lines[bad[0]]),
            )
        flags = f.astype(np.int64)

    rule_meta = _meta_value(meta, "contact_point_rule", path)
    tol_meta = _meta_value(meta, "gap_tolerance", path)
    vol = volume if volume is not None else _meta_value(meta, "volume", path)
    org = origin if origin is not None else _meta_value(meta, "origin", path)
    if origin is None and org is not None and org.shape != (d,):
        raise ParseError(
            f"metadata origin {org.tolist()} must have {d} entries", path=path, line=meta["_line"]
        )
    rule = contact_point_rule or (rule_meta if rule_meta in ("center_line", "gap_middle") else None)
    tol = gap_tolerance if gap_tolerance is not None else tol_meta
    contacts = points = None
    if contacts_path is not None:
        contacts, points = _read_contacts(contacts_path, len(rad), d, index_base)
        if contact_point_rule is not None:
            points = None  # an explicit rule places the contact points anew
    packing = build_packing(
        path,
        positions=pos,
        radii=rad,
        contacts=contacts,
        contact_points=points,
        contact_point_rule=rule or "center_line",
        gap_tolerance=0.0 if tol is None else tol,
        volume=vol,
        origin=org,
    )
    if contacts is not None:
        # explicit contacts: restore what the file records about how they were made
        if points is not None:
            label = rule_meta or "given"
        else:
            label = packing.contact_point_rule
        packing = packing.replace(contact_point_rule=label, gap_tolerance=tol)
    if return_info:
        return packing, {
            "flags": flags,
            "metadata": {k: v for k, v in meta.items() if k != "_line"},
        }
    return packing


def _fmt(a: np.ndarray) -> np.ndarray:
    return np.char.mod("%.17g", np.asarray(a, dtype=np.float64))


def write_csv(
    packing: Packing,
    path: str | os.PathLike,
    *,
    contacts_path: str | os.PathLike | None = None,
    flags=None,
    overwrite: bool = False,
) -> None:
    """Write the particles (and, with ``contacts_path``, the contacts and their contact
    points) as CSV, atomically. Floats are written with 17 significant digits, so reading
    them back gives the same numbers. ``flags``: optional (N,) integers, a ``flags`` column.

    Without ``contacts_path`` only the particles are written, and :func:`read_csv` detects
    the contacts again (with the recorded gap tolerance, if there is one).

    The two files are written together: both or neither (:func:`~jaxgran.io.atomic_files`).
    Raises :class:`~jaxgran.errors.OutputExistsError` (before writing anything) if a file
    exists and ``overwrite`` is false, :class:`~jaxgran.errors.WriteError` if one cannot be
    written."""
    d = packing.dim
    check_writable(path, overwrite)
    if contacts_path is not None:
        check_writable(contacts_path, overwrite)
        if Path(contacts_path).resolve() == Path(path).resolve():
            raise OutputExistsError("the particles and contacts files must differ")
    meta = {
        "format": "jaxgran csv",
        "dim": d,
        "volume": float(np.asarray(packing.volume)),
        "origin": np.asarray(packing.origin, dtype=np.float64).tolist(),
        "contact_point_rule": packing.contact_point_rule,
        "gap_tolerance": packing.gap_tolerance,
        "contacts_written": contacts_path is not None,
    }
    cols = [_fmt(np.asarray(packing.positions)[:, k]) for k in range(d)]
    cols.append(_fmt(np.asarray(packing.radii)))
    names = list("xyz"[:d]) + ["r"]
    if flags is not None:
        fl = np.asarray(flags)
        if fl.shape != (packing.num_particles,) or not np.issubdtype(fl.dtype, np.integer):
            raise FormatError(f"flags must be ({packing.num_particles},) integers, got {fl.shape}")
        cols.append(fl.astype(str))
        names.append("flags")
    buf = io.StringIO()
    buf.write(f"# {_META_TAG} {json.dumps(meta, allow_nan=False)}\n")
    buf.write(",".join(names) + "\n")
    if packing.num_particles:
        buf.write("\n".join(_join(cols)) + "\n")
    text = buf.getvalue()
    ctext = None
    if contacts_path is not None:
        con = np.asarray(packing.contacts, dtype=np.int64)
        cp = np.asarray(packing.contact_points, dtype=np.float64)
        ccols = [con[:, 0].astype(str), con[:, 1].astype(str)]
        ccols += [_fmt(cp[:, k]) for k in range(d)]
        ctext = ",".join(["a", "b"] + ["cx", "cy", "cz"][:d]) + "\n"
        if len(con):
            ctext += "\n".join(_join(ccols)) + "\n"
        with atomic_files([path, contacts_path], overwrite=overwrite) as tmps:
            for tmp, data in zip(tmps, (text, ctext), strict=True):
                tmp.write_text(data, encoding="utf-8", newline="\n")
        return
    atomic_write(path, text, overwrite=overwrite)


def _join(cols: list[np.ndarray]) -> np.ndarray:
    out = cols[0].astype(object)
    for c in cols[1:]:
        out = out + "," + c.astype(object)
    return out
