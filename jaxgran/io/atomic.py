"""Atomic file writes: a reader never sees a half-written file.

Everything is written to a temporary file in the destination's own folder (so that the
final rename stays on one file system), flushed and ``fsync``-ed, then renamed onto the
destination. An existing destination is never replaced unless ``overwrite=True``
(:class:`~jaxgran.errors.OutputExistsError` otherwise); with ``overwrite=False`` the final
step is a hard link, which fails if the destination appeared meanwhile, so even a race
cannot overwrite a file (on file systems without hard links it falls back to a check
followed by ``os.replace``). On any error the temporary file is removed and the destination
is left as it was.

Three forms:

* :func:`atomic_write` ``(path, data)`` for bytes or text already in memory;
* :func:`atomic_open` ``(path, "w" | "wb")``, a context manager yielding an open file;
* :func:`atomic_path` ``(path)``, a context manager yielding a temporary *path* for
  libraries that insist on opening the file themselves (the suffix is kept).
"""

from __future__ import annotations

import contextlib
import os
import secrets
from collections.abc import Iterator
from pathlib import Path
from typing import IO

from ..errors import OutputExistsError

__all__ = ["atomic_open", "atomic_path", "atomic_write", "check_writable"]


def check_writable(path: str | os.PathLike, overwrite: bool = False) -> Path:
    """Raise :class:`OutputExistsError` if ``path`` exists and ``overwrite`` is false, or if
    it is a folder; return it as a :class:`~pathlib.Path`."""
    p = Path(path)
    if p.is_dir():
        raise OutputExistsError(f"{p} is a folder, not a file; refusing to replace it")
    if p.exists() and not overwrite:
        raise OutputExistsError(f"{p} exists; pass overwrite=True to replace it")
    return p


def _fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:  # pragma: no cover - e.g. Windows
        return
    try:
        os.fsync(fd)
    except OSError:  # pragma: no cover
        pass
    finally:
        os.close(fd)


def _commit(tmp: Path, dest: Path, overwrite: bool) -> None:
    if overwrite:
        os.replace(tmp, dest)
    else:
        try:
            os.link(tmp, dest)
        except FileExistsError:
            raise OutputExistsError(f"{dest} exists; pass overwrite=True to replace it") from None
        except OSError:  # no hard links here: check, then replace
            if dest.exists():
                raise OutputExistsError(
                    f"{dest} exists; pass overwrite=True to replace it"
                ) from None
            os.replace(tmp, dest)
        else:
            os.unlink(tmp)
    _fsync_dir(dest.parent)


def _new_temp(dest: Path) -> Path:
    """Create an empty temporary file next to ``dest``, with the permissions a new file
    gets from the umask (``tempfile.mkstemp`` would make it private)."""
    for _ in range(100):
        tmp = dest.parent / f".{dest.name}.{secrets.token_hex(6)}.tmp{dest.suffix}"
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
        except FileExistsError:  # pragma: no cover - 48 random bits
            continue
        os.close(fd)
        return tmp
    raise FileExistsError(f"could not create a temporary file next to {dest}")  # pragma: no cover


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, overwrite: bool = False) -> Iterator[Path]:
    """Yield a temporary path next to ``path`` (same suffix); on a clean exit the file
    written there becomes ``path``. Raises :class:`OutputExistsError` before anything is
    written if ``path`` exists and ``overwrite`` is false."""
    dest = check_writable(path, overwrite)
    tmp = _new_temp(dest)
    try:
        yield tmp
        if not tmp.exists():
            raise FileNotFoundError(f"nothing was written to the temporary file {tmp}")
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        _commit(tmp, dest, overwrite)
    finally:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()


@contextlib.contextmanager
def atomic_open(
    path: str | os.PathLike, mode: str = "w", overwrite: bool = False, encoding: str = "utf-8"
) -> Iterator[IO]:
    """Open a temporary file for writing (``mode`` ``"w"`` or ``"wb"``); on a clean exit it
    becomes ``path`` atomically. Text is written as ``encoding`` with ``"\\n"`` newlines."""
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_open writes only: mode must be 'w' or 'wb', got {mode!r}")
    with atomic_path(path, overwrite) as tmp:
        if mode == "w":
            f = open(tmp, "w", encoding=encoding, newline="\n")
        else:
            f = open(tmp, "wb")
        with f:
            yield f
            f.flush()
            os.fsync(f.fileno())


def atomic_write(
    path: str | os.PathLike, data: bytes | str, overwrite: bool = False, encoding: str = "utf-8"
) -> Path:
    """Write ``data`` (bytes, or text encoded as ``encoding``) to ``path`` atomically.

    Returns the path written. Raises :class:`OutputExistsError` if it exists and
    ``overwrite`` is false (nothing is written then)."""
    if isinstance(data, str):
        data = data.encode(encoding)
    elif not isinstance(data, bytes | bytearray | memoryview):
        raise TypeError(f"data must be bytes or str, got {type(data).__name__}")
    with atomic_open(path, "wb", overwrite) as f:
        f.write(data)
    return Path(path)
