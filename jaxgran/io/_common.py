"""Shared parsing helpers: line sources, numeric rows, particle checks (all raise ParseError)."""

from __future__ import annotations

import os
from collections.abc import Iterator, Sequence
from typing import BinaryIO

import numpy as np
from scipy.spatial import cKDTree

from ..errors import PackingError, ParseError
from ..packing import Packing


def open_binary(path: str | os.PathLike) -> BinaryIO:
    """Open a file for reading in binary, turning OS errors into ParseError."""
    try:
        return open(path, "rb")
    except IsADirectoryError as exc:
        raise ParseError("is a folder, not a file", path=path) from exc
    except OSError as exc:
        raise ParseError(f"cannot open: {exc.strerror or exc}", path=path) from exc


def decode(raw: bytes, path, lineno: int) -> str:
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ParseError(
            f"not UTF-8 text ({exc.reason} at byte {exc.start})", path=path, line=lineno
        ) from exc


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
    pos: np.ndarray, rad: np.ndarray, linenos: np.ndarray, path, *, what: str = "particle"
) -> None:
    """Radii > 0 and no two particles at the same position; ParseError naming the line."""
    bad = np.nonzero(rad <= 0)[0]
    if len(bad):
        k = int(bad[0])
        raise ParseError(
            f"{what} radius must be positive, got {float(rad[k])!r}",
            path=path,
            line=int(linenos[k]),
        )
    if len(pos) < 2:
        return
    eps = 1e-12 * max(1.0, float(np.abs(pos).max()))
    pairs = cKDTree(pos).query_pairs(eps, output_type="ndarray")
    if len(pairs):
        la, lb = linenos[pairs[:, 0]], linenos[pairs[:, 1]]
        later = np.maximum(la, lb)
        k = int(np.argmin(later))  # report the first line that repeats an earlier one
        first_line, second_line = int(min(la[k], lb[k])), int(later[k])
        b = int(pairs[k, 1] if lb[k] >= la[k] else pairs[k, 0])
        raise ParseError(
            f"duplicate {what}: same position {pos[b].tolist()} as on line {first_line}",
            path=path,
            line=second_line,
        )


def build_packing(path, **kwargs) -> Packing:
    """``Packing.from_arrays(**kwargs)`` with PackingError turned into ParseError."""
    try:
        return Packing.from_arrays(**kwargs)
    except PackingError as exc:
        raise ParseError(f"not a valid packing: {exc}", path=path) from exc
