"""Shared parsing helpers (all raise ParseError naming the file and, where it applies, the
line): the one safe way every reader opens a file (:func:`open_binary`: regular files only),
text and JSON decoding (a UTF-8 byte-order mark is accepted), ``.npz`` members checked from
their headers before they are inflated (:func:`read_npz`), numeric rows and particle checks.
"""

from __future__ import annotations

import json
import math
import os
import stat
import zipfile
from collections.abc import Callable, Iterator, Sequence
from typing import BinaryIO

import numpy as np
from scipy.spatial import cKDTree

from ..errors import PackingError, ParseError
from ..packing import Packing

BOM = b"\xef\xbb\xbf"

MAX_FILE_PARTICLES = 10**7
"""The most particles a packing file may declare (``.npz`` headers, generated packings):
a larger count is refused before any memory is allocated for it."""

MAX_CONTACTS_PER_PARTICLE = 16
"""A packing file may declare at most this many contacts a particle (``M <= 16 N``; the
mean coordination number of a packing is ``2 M / N``)."""

_KINDS = (
    (stat.S_ISDIR, "is a folder, not a file"),
    (stat.S_ISFIFO, "is a FIFO (named pipe), not a regular file"),
    (stat.S_ISCHR, "is a character device, not a regular file"),
    (stat.S_ISBLK, "is a block device, not a regular file"),
    (stat.S_ISSOCK, "is a socket, not a regular file"),
)


def open_binary(path: str | os.PathLike) -> BinaryIO:
    """Open a file for reading in binary; only regular files are read.

    A missing or unreadable file, a folder, a FIFO, a device (e.g. a symlink to
    ``/dev/zero``) or a socket raises :class:`ParseError` naming the file, before anything
    is read (the file is opened non-blocking, so a FIFO without a writer cannot hang)."""
    try:
        fd = os.open(os.fspath(path), os.O_RDONLY | getattr(os, "O_NONBLOCK", 0))
    except FileNotFoundError as exc:
        raise ParseError("cannot open: no such file", path=path) from exc
    except IsADirectoryError as exc:
        raise ParseError("is a folder, not a file", path=path) from exc
    except OSError as exc:
        raise ParseError(f"cannot open: {exc.strerror or exc}", path=path) from exc
    try:
        mode = os.fstat(fd).st_mode
        for test, why in _KINDS:
            if test(mode):
                raise ParseError(why + "; only regular files are read", path=path)
        if not stat.S_ISREG(mode):
            raise ParseError("not a regular file; only regular files are read", path=path)
        if hasattr(os, "set_blocking"):
            os.set_blocking(fd, True)
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def decode(raw: bytes, path, lineno: int) -> str:
    """UTF-8 text of one line (line 1 may start with a byte-order mark, which is dropped)."""
    if lineno == 1 and raw.startswith(BOM):
        raw = raw[len(BOM) :]
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ParseError(
            f"not UTF-8 text ({exc.reason} at byte {exc.start})", path=path, line=lineno
        ) from exc


def read_text(path) -> str:
    """The whole file as UTF-8 text (regular files only; a leading BOM is dropped);
    ParseError naming the line of a byte that is not UTF-8, or of a NUL character."""
    with open_binary(path) as fh:
        raw = fh.read()
    if raw.startswith(BOM):
        raw = raw[len(BOM) :]
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw.count(b"\n", 0, exc.start) + 1
        raise ParseError(
            f"not UTF-8 text ({exc.reason}; binary or Latin-1 bytes?)", path=path, line=line
        ) from exc
    nul = text.find("\x00")
    if nul >= 0:
        raise ParseError(
            "NUL character in a text file (binary data?)",
            path=path,
            line=text.count("\n", 0, nul) + 1,
        )
    return text


def _finite_float(token: str) -> float:
    v = float(token)
    if not math.isfinite(v):
        raise ValueError(f"number {token[:40]} is out of the float64 range")
    return v


def _no_constant(name: str):
    raise ValueError(f"{name} is not allowed (write a finite number, or null)")


def loads_json(text: str, path):
    """Parse JSON text; ``NaN``/``Infinity`` and numbers beyond float64 are refused, and
    every failure (syntax, nesting too deep) is a ParseError naming the file (and line)."""
    try:
        return json.loads(text, parse_constant=_no_constant, parse_float=_finite_float)
    except json.JSONDecodeError as exc:
        raise ParseError(f"invalid JSON: {exc.msg}", path=path, line=exc.lineno) from exc
    except RecursionError:
        raise ParseError("invalid JSON: nested too deeply", path=path) from None
    except ValueError as exc:
        raise ParseError(f"invalid JSON: {exc}", path=path) from exc


def read_json(path):
    """:func:`read_text` then :func:`loads_json`."""
    return loads_json(read_text(path), path)


# --------------------------------------------------------------------------- .npz


def _member_header(zf: zipfile.ZipFile, name: str, path) -> tuple[tuple, np.dtype]:
    """(shape, dtype) of an ``.npz`` member from its ``.npy`` header (nothing inflated)."""
    info = zf.getinfo(name + ".npy")
    with zf.open(info) as m:
        try:
            major, _ = np.lib.format.read_magic(m)
            read = (
                np.lib.format.read_array_header_1_0
                if major == 1
                else np.lib.format.read_array_header_2_0
            )
            shape, _, dtype = read(m)
        except (ValueError, OSError, EOFError) as exc:
            raise ParseError(f"member {name!r} is not a .npy array: {exc}", path=path) from None
        start = m.tell()
    if dtype.hasobject:
        raise ParseError(f"member {name!r} holds Python objects (pickled data)", path=path)
    need = int(np.prod(shape, dtype=np.float64)) * dtype.itemsize if shape else dtype.itemsize
    if need != info.file_size - start:
        raise ParseError(
            f"member {name!r}: its header declares shape {shape} ({need} bytes) but the member "
            f"holds {info.file_size - start} bytes (truncated or crafted)",
            path=path,
        )
    return tuple(int(k) for k in shape), dtype


def read_npz(
    path,
    required: Sequence[str],
    optional: Sequence[str] = (),
    check: Callable[[dict], None] | None = None,
) -> dict:
    """Read the named arrays of a ``.npz`` file safely.

    Every member's ``.npy`` header is read first (shape, dtype; object arrays, non-``.npy``
    members and headers that disagree with the member's size are refused); ``check``
    receives ``{name: (shape, dtype)}`` and raises for shapes it does not accept (e.g. more
    than :data:`MAX_FILE_PARTICLES`), all before any member is inflated. Missing members,
    a truncated or non-zip file: ParseError naming the file."""
    with open_binary(path) as fh:
        try:
            with zipfile.ZipFile(fh) as zf:
                members = {n[:-4] for n in zf.namelist() if n.endswith(".npy")}
                others = {n for n in zf.namelist() if not n.endswith(".npy")}
                missing = [k for k in required if k not in members]
                if missing:
                    bad = [k for k in missing if k in others]
                    what = f" ({bad} are not .npy members)" if bad else ""
                    raise ParseError(f"missing field(s) {sorted(missing)}{what}", path=path)
                names = [k for k in (*required, *optional) if k in members]
                heads = {k: _member_header(zf, k, path) for k in names}
                if check is not None:
                    check(heads)
                out = {}
                for k in names:
                    with zf.open(k + ".npy") as m:
                        out[k] = np.lib.format.read_array(m, allow_pickle=False)
                return out
        except ParseError:
            raise
        except Exception as exc:  # BadZipFile, zlib.error, EOFError, encrypted members...
            raise ParseError(
                f"not a readable .npz (zip) file: {type(exc).__name__}: {exc}", path=path
            ) from exc


def check_counts(path, n: int, m: int | None = None) -> None:
    """Refuse a file declaring more than :data:`MAX_FILE_PARTICLES` particles or more than
    :data:`MAX_CONTACTS_PER_PARTICLE` contacts a particle (before allocating them)."""
    if n > MAX_FILE_PARTICLES:
        raise ParseError(
            f"declares {n} particles; jaxgran reads at most {MAX_FILE_PARTICLES} "
            "(jaxgran.io._common.MAX_FILE_PARTICLES)",
            path=path,
        )
    if m is not None and m > MAX_CONTACTS_PER_PARTICLE * max(n, 1):
        raise ParseError(
            f"declares {m} contacts for {n} particles; at most {MAX_CONTACTS_PER_PARTICLE} a "
            "particle are read",
            path=path,
        )


def data_lines(f: BinaryIO, path, comment: str = "#") -> Iterator[tuple[int, str, str]]:
    """Yield ``(lineno, content, comment_text)`` for every line (1-based numbers): the
    content with the comment and surrounding blanks removed, and the comment's text."""
    for lineno, raw in enumerate(f, start=1):
        text = decode(raw, path, lineno)
        if "\x00" in text:
            raise ParseError("NUL character in a text file", path=path, line=lineno)
        cut = text.find(comment)
        if cut >= 0:
            yield lineno, text[:cut].strip(), text[cut + 1 :].strip()
        else:
            yield lineno, text.strip(), ""


def split_fields(content: str) -> list[str]:
    """Fields of a CSV or whitespace-separated line: comma-separated if it has a comma."""
    if "," in content:
        return [t.strip() for t in content.split(",")]
    return content.split()


def to_floats(rows: Sequence[Sequence[str]], linenos: Sequence[int], path, what: str) -> np.ndarray:
    """Convert equal-length rows of tokens to a float array (R, C); a token that is not a
    number raises ParseError naming its line. NaN and infinities are refused too."""
    if len(rows) == 0:
        return np.zeros((0, 0))
    try:
        arr = np.array(rows, dtype=np.float64)
    except (ValueError, TypeError, OverflowError):
        for row, ln in zip(rows, linenos, strict=True):
            for tok in row:
                try:
                    float(tok)
                except (ValueError, TypeError, OverflowError):
                    raise ParseError(
                        f"{what}: {tok!r} is not a number", path=path, line=ln
                    ) from None
        raise ParseError(
            f"{what}: cannot read the numbers", path=path
        ) from None  # pragma: no cover
    bad = ~np.isfinite(arr)
    if bad.any():
        r = int(np.nonzero(bad.any(axis=1))[0][0])
        raise ParseError(f"{what}: NaN or infinite value", path=path, line=int(linenos[r]))
    return arr


def to_ints(rows: Sequence[Sequence[str]], linenos: Sequence[int], path, what: str) -> np.ndarray:
    """Convert rows of integer tokens to an int64 array (R, C); ParseError naming the line."""
    out = np.zeros((len(rows), len(rows[0]) if rows else 0), dtype=np.int64)
    for k, (row, ln) in enumerate(zip(rows, linenos, strict=True)):
        try:
            out[k] = [int(t) for t in row]
        except (ValueError, OverflowError):
            raise ParseError(f"{what}: {row!r} are not integers", path=path, line=ln) from None
    return out


def check_particles(
    pos: np.ndarray, rad: np.ndarray, linenos: np.ndarray | None, path, *, what: str = "particle"
) -> None:
    """At least one particle, radii > 0 and no two particles at the same position:
    ParseError naming the line (``linenos``) or, for binary files, the particle index."""
    if len(rad) == 0:
        raise ParseError(f"no {what}s: a packing needs at least one", path=path)
    idx = np.arange(len(rad)) if linenos is None else np.asarray(linenos)

    def where(k: int) -> dict:
        return {"line": None if linenos is None else int(idx[k])}

    bad = np.nonzero(~(rad > 0))[0]
    if len(bad):
        k = int(bad[0])
        label = "" if linenos is not None else f" {k}"
        raise ParseError(
            f"{what}{label} radius must be positive, got {float(rad[k])!r}", path=path, **where(k)
        )
    if len(pos) < 2:
        return
    eps = 1e-12 * max(1.0, float(np.abs(pos).max()))
    pairs = cKDTree(pos).query_pairs(eps, output_type="ndarray")
    if len(pairs):
        la, lb = idx[pairs[:, 0]], idx[pairs[:, 1]]
        later = np.maximum(la, lb)
        k = int(np.argmin(later))  # report the first row that repeats an earlier one
        b = int(pairs[k, 1] if lb[k] >= la[k] else pairs[k, 0])
        a = int(pairs[k, 0] if b == int(pairs[k, 1]) else pairs[k, 1])
        if linenos is None:
            raise ParseError(
                f"duplicate {what}s {a} and {b}: same position {pos[b].tolist()}", path=path
            )
        raise ParseError(
            f"duplicate {what}: same position {pos[b].tolist()} as on line {int(idx[a])}",
            path=path,
            line=int(idx[b]),
        )


def build_packing(path, **kwargs) -> Packing:
    """``Packing.from_arrays(**kwargs)`` with PackingError turned into ParseError."""
    try:
        return Packing.from_arrays(**kwargs)
    except PackingError as exc:
        raise ParseError(f"not a valid packing: {exc}", path=path) from exc
