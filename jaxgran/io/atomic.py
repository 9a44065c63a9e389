"""Atomic writes: a reader never sees a half-written file, or a half-written set of files.

One file is written to a temporary file in the destination's own folder (so that the final
rename stays on one file system), flushed and ``fsync``-ed, then renamed onto the
destination. An existing destination is never replaced unless ``overwrite=True``
(:class:`~jaxgran.errors.OutputExistsError` otherwise); with ``overwrite=False`` the final
step is a hard link, which fails if the destination appeared meanwhile, so even a race
cannot overwrite a file (on file systems without hard links it falls back to a check
followed by ``os.replace``). On any error the temporary file is removed and the destination
is left as it was.

A destination that cannot be written -- its folder missing, a path under a regular file, a
read-only file system, a full disk -- raises :class:`~jaxgran.errors.WriteError` naming the
path and the reason. :func:`check_writable` and :func:`check_output_folder` find the first
three *before* a computation starts (they create and remove a probe file).

Single files:

* :func:`atomic_write` ``(path, data)`` for bytes or text already in memory;
* :func:`atomic_open` ``(path, "w" | "wb")``, a context manager yielding an open file;
* :func:`atomic_path` ``(path)``, a context manager yielding a temporary *path* for
  libraries that insist on opening the file themselves (the suffix is kept).

Several files that belong together (complete or absent):

* :func:`atomic_files` ``(paths)`` yields one temporary path for each; at the end all are
  renamed into place, and if one rename fails the others are rolled back;
* :func:`staged_folder` ``(folder)`` yields a hidden staging folder *next to* ``folder``
  (``.NAME.staging-PID-XXXX``); at the end it is swapped in: renamed onto a new folder, or,
  over an existing one, exchanged with it in one atomic ``renameat2(RENAME_EXCHANGE)`` (Linux)
  after the files jaxgran does not own have been hard-linked across, so a kill at any moment
  leaves either the old folder or the complete new one. Where no exchange is possible (the
  folder is the current working folder or holds it; other systems) the files are renamed in
  one by one, the ``last`` ones (e.g. ``results.json``) removed first and renamed in last, so
  old results never sit beside new figures: an error rolls every rename back, and a kill in
  that short window leaves a folder without its ``last`` files, marked incomplete. Staging
  folders left by a killed process are removed by the next run, and hidden temporary files
  never count as content (:func:`is_temporary_name`).
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import os
import re
import secrets
import shutil
import stat
import sys
from collections.abc import Callable, Collection, Iterator, Sequence
from pathlib import Path
from typing import IO

from ..errors import JaxgranError, OptionError, OutputExistsError, WriteError

__all__ = [
    "atomic_files",
    "atomic_open",
    "atomic_path",
    "atomic_write",
    "check_output_folder",
    "check_writable",
    "is_temporary_name",
    "staged_folder",
]

_TEMP_RE = re.compile(
    r"^\..+\.(?:[0-9a-f]{12}\.(?:tmp|bak)[^/]*|[A-Za-z0-9_]{8}(?:\.png)?"
    r"|staging-\d+-[0-9a-f]{12})$"
)
_OWN_TEMP_RE = re.compile(r"^\..+\.(?:[0-9a-f]{12}\.(?:tmp|bak)[^/]*|staging-\d+-[0-9a-f]{12})$")


def is_temporary_name(name: str) -> bool:
    """Whether ``name`` is one of jaxgran's hidden temporary files (``.NAME.XXXX.tmp...``,
    ``.NAME.XXXX.bak``, or a ``tempfile`` name ``.NAME.XXXXXXXX``), which a killed process
    may leave behind and which never count as the content of an output folder."""
    return bool(_TEMP_RE.match(name))


def _reason(exc: OSError) -> str:
    return exc.strerror or str(exc) or type(exc).__name__


@contextlib.contextmanager
def _as_write_error(what: Path) -> Iterator[None]:
    """Turn an ``OSError`` (not one of jaxgran's own) into a one-line :class:`WriteError`."""
    try:
        yield
    except JaxgranError:
        raise
    except OSError as exc:
        raise WriteError(f"cannot write {what}: {_reason(exc)}") from exc


def _check_parent(p: Path, probe: bool = True) -> None:
    """The folder that will hold ``p`` exists, is a folder and takes a new file."""
    parent = p.parent
    anc = parent
    while not os.path.lexists(anc) and anc != anc.parent:
        anc = anc.parent
    if anc != parent or not parent.is_dir():
        if os.path.lexists(anc) and not anc.is_dir():
            raise WriteError(f"cannot write {p}: {anc} is a file, not a folder")
        raise WriteError(f"cannot write {p}: the folder {parent} does not exist")
    if probe:
        with _as_write_error(p):
            _new_temp(p).unlink()


def check_writable(path: str | os.PathLike, overwrite: bool = False, *, probe: bool = True) -> Path:
    """Check that the file ``path`` can be written before any work is done; return it as a
    :class:`~pathlib.Path`.

    Raises :class:`OutputExistsError` if it exists and ``overwrite`` is false, or if it is a
    folder; :class:`WriteError` if its folder is missing, is a file, or does not take a new
    file (``probe``: a temporary file is created and removed there)."""
    p = Path(path)
    if p.is_dir():
        raise OutputExistsError(f"{p} is a folder, not a file; refusing to replace it")
    if os.path.lexists(p) and not overwrite:
        raise OutputExistsError(f"{p} exists; pass overwrite=True to replace it")
    _check_parent(p, probe)
    return p


def _owned_fn(owned) -> Callable[[str], bool]:
    if owned is None:
        return lambda name: False
    if callable(owned):
        return owned
    names = frozenset(owned)
    return names.__contains__


def _content(folder: Path) -> list[str]:
    return sorted(e.name for e in os.scandir(folder) if not is_temporary_name(e.name))


def check_output_folder(
    path: str | os.PathLike,
    *,
    overwrite: bool = False,
    owned: Collection[str] | Callable[[str], bool] | None = None,
) -> Path:
    """Check, before any work, that ``path`` can become an output folder; return it.

    ``owned``: the names jaxgran writes there (a collection or a predicate). Without it, a
    folder that holds anything (jaxgran's hidden temporaries aside) is refused unless
    ``overwrite``; with it, only a folder that holds one of those names is. Raises
    :class:`OutputExistsError` for those and for a path that is a file, :class:`WriteError`
    where the folder (or its parent, for a new one) is missing or does not take files."""
    p = Path(path)
    if os.path.lexists(p) and not p.is_dir():
        raise OutputExistsError(f"{p} exists and is not a folder")
    if not p.is_dir():
        _check_parent(Path(os.path.abspath(p)))
    else:
        content = _content(p)
        is_owned = _owned_fn(owned)
        clash = content if owned is None else [n for n in content if is_owned(n)]
        if clash and not overwrite:
            shown = ", ".join(clash[:3]) + (f" and {len(clash) - 3} more" if len(clash) > 3 else "")
            what = "is not empty" if owned is None else f"already holds {shown}"
            raise OutputExistsError(
                f"output folder {p} {what}; choose another or pass --overwrite to replace "
                "the files jaxgran writes there"
            )
        with _as_write_error(p):
            _new_temp(p / "probe").unlink()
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


def _new_temp(dest: Path, kind: str = "tmp") -> Path:
    """Create an empty temporary file next to ``dest``, with the permissions a new file
    gets from the umask (``tempfile.mkstemp`` would make it private)."""
    for _ in range(100):
        suffix = dest.suffix if kind == "tmp" else ""
        tmp = dest.parent / f".{dest.name}.{secrets.token_hex(6)}.{kind}{suffix}"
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
    written if ``path`` exists and ``overwrite`` is false, and :class:`WriteError` if it
    cannot be written (an ``OSError`` while the body writes the temporary file, e.g. a full
    disk, becomes one too)."""
    dest = check_writable(path, overwrite, probe=False)
    with _as_write_error(dest):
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
        raise OptionError(f"atomic_open writes only: mode must be 'w' or 'wb', got {mode!r}")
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


# --------------------------------------------------------------------------- several files


def _commit_many(ops: Sequence[tuple[Path | None, Path]], overwrite: bool) -> None:
    """Apply ``(source, dest)`` renames in order (``source`` None: remove ``dest``); if one
    fails, undo those done (each replaced file is kept as a hard-linked backup meanwhile)."""
    backups: dict[Path, Path] = {}
    done: list[Path] = []
    try:
        for src, dest in ops:
            if os.path.lexists(dest):
                if not overwrite and src is not None:
                    raise OutputExistsError(f"{dest} exists; pass overwrite=True to replace it")
                bak = dest.parent / f".{dest.name}.{secrets.token_hex(6)}.bak"
                try:
                    os.link(dest, bak)
                except OSError:
                    shutil.copy2(dest, bak)
                backups[dest] = bak
            if src is None:
                os.unlink(dest)
            else:
                with open(src, "rb+") as f:
                    os.fsync(f.fileno())
                _commit(src, dest, overwrite)
            done.append(dest)
    except BaseException:
        for dest in reversed(done):
            with contextlib.suppress(OSError):
                if dest in backups:
                    os.replace(backups[dest], dest)
                else:
                    os.unlink(dest)
        raise
    finally:
        for bak in backups.values():
            with contextlib.suppress(FileNotFoundError):
                os.unlink(bak)
    for folder in {dest.parent for _, dest in ops}:
        _fsync_dir(folder)


@contextlib.contextmanager
def atomic_files(paths: Sequence[str | os.PathLike], overwrite: bool = False) -> Iterator[list]:
    """Yield one temporary path for each of ``paths`` (same folder, same suffix); on a clean
    exit all of them are renamed into place, or none: a failed rename rolls back the others.

    Every path is checked (:func:`check_writable`) before anything is written."""
    dests = [check_writable(p, overwrite) for p in paths]
    if len({os.path.realpath(d) for d in dests}) != len(dests):
        raise OutputExistsError(f"the output files must differ: {', '.join(map(str, dests))}")
    tmps: list[Path] = []
    try:
        with _as_write_error(dests[0] if len(dests) == 1 else Path(dests[0]).parent):
            for d in dests:
                tmps.append(_new_temp(d))
            yield list(tmps)
            for t in tmps:
                if not t.exists():
                    raise FileNotFoundError(f"nothing was written to the temporary file {t}")
            _commit_many(list(zip(tmps, dests, strict=True)), overwrite)
    finally:
        for t in tmps:
            with contextlib.suppress(FileNotFoundError):
                t.unlink()


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # e.g. PermissionError: someone else's live process
        return True
    return True


def _clean_stale(dest: Path) -> None:
    """Remove the staging folders of ``dest`` that killed processes left."""
    pat = re.compile(rf"^\.{re.escape(dest.name)}\.staging-(\d+)-[0-9a-f]{{12}}$")
    for folder in (dest.parent, dest):
        with contextlib.suppress(OSError):
            for e in os.scandir(folder):
                m = pat.match(e.name)
                if m and not _pid_alive(int(m.group(1))):
                    shutil.rmtree(folder / e.name, ignore_errors=True)


def _exchange(a: Path, b: Path) -> bool:
    """Swap two folders atomically (Linux ``renameat2(RENAME_EXCHANGE)``); False where the
    system or the file system cannot."""
    if not sys.platform.startswith("linux"):  # pragma: no cover
        return False
    try:
        fn = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError):  # pragma: no cover - old C library
        return False
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    at_fdcwd, rename_exchange = -100, 2
    if fn(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.EOPNOTSUPP, errno.EXDEV, errno.EPERM):
        return False  # pragma: no cover - file systems without the flag
    raise OSError(err, os.strerror(err), str(b))


def _holds_cwd(folder: Path) -> bool:
    cwd, real = os.path.realpath(os.getcwd()), os.path.realpath(folder)
    return cwd == real or cwd.startswith(real.rstrip(os.sep) + os.sep)


def _link_across(src: Path, dst: Path) -> None:
    if src.is_symlink():
        os.symlink(os.readlink(src), dst)
    elif src.is_dir():
        shutil.copytree(src, dst, symlinks=True, copy_function=os.link)
    else:
        os.link(src, dst)


def _swap_in(staging: Path, dest: Path, owned: Callable[[str], bool], written: set) -> bool:
    """Carry over what jaxgran does not own, then exchange; False where that cannot be done
    atomically (the caller then renames the files in one by one)."""
    if _holds_cwd(dest):
        return False
    try:
        for name in sorted(os.listdir(dest)):  # drop only the temporaries jaxgran names
            if name not in written and not owned(name) and not _OWN_TEMP_RE.match(name):
                _link_across(dest / name, staging / name)
        os.chmod(staging, stat.S_IMODE(os.stat(dest).st_mode))
    except OSError:
        return False
    if not _exchange(staging, dest):  # pragma: no cover - file systems without the flag
        return False
    shutil.rmtree(staging, ignore_errors=True)  # it now holds the old folder
    _fsync_dir(dest.parent)
    return True


@contextlib.contextmanager
def staged_folder(
    path: str | os.PathLike,
    *,
    overwrite: bool = False,
    owned: Collection[str] | Callable[[str], bool] | None = None,
    last: Collection[str] = (),
    swap: bool = True,
) -> Iterator[Path]:
    """Yield a staging folder for the files of the output folder ``path``; on a clean exit
    they replace it as a whole (complete or absent), on an error the staging folder is removed
    and ``path`` is left as it was.

    The checks of :func:`check_output_folder` (``overwrite``, ``owned``) run first. Over an
    existing folder, entries that jaxgran does not own (``owned``) and did not write are kept;
    owned ones it did not write this time are dropped, so no stale output survives beside new
    ones. ``swap=False`` (e.g. a user's own folder of plots) renames the files in one by one
    instead of swapping the folder, ``last`` (markers such as ``results.json``) removed first
    and renamed in last. An ``OSError`` while the body writes the staging folder (e.g. a full
    disk) becomes a :class:`WriteError`."""
    dest = Path(os.path.abspath(path))
    if dest.is_symlink():
        dest = Path(os.path.realpath(dest))
    check_output_folder(dest, overwrite=overwrite, owned=owned)
    is_owned = _owned_fn(owned)
    _clean_stale(dest)
    staging = dest.parent / f".{dest.name}.staging-{os.getpid()}-{secrets.token_hex(6)}"
    try:
        with _as_write_error(dest):
            try:
                staging.mkdir()
            except OSError:
                if not dest.is_dir():
                    raise
                # the parent takes no new folder (the output folder itself does): stage
                # inside it and rename the files in one by one
                staging = dest / staging.name
                staging.mkdir()
                swap = False
            yield staging
            written = set(_content(staging))
            if not os.path.lexists(dest):
                try:
                    os.rename(staging, dest)
                    _fsync_dir(dest.parent)
                    return
                except OSError as exc:  # it appeared meanwhile
                    if exc.errno not in (errno.EEXIST, errno.ENOTEMPTY):
                        raise
            check_output_folder(dest, overwrite=overwrite, owned=owned)
            if swap and _swap_in(staging, dest, is_owned, written):
                return
            present = set(_content(dest))
            order = sorted(written - set(last)) + sorted(written & set(last))
            drop = sorted(n for n in present if n not in written and is_owned(n))
            first = sorted(n for n in present & set(last))
            ops = [(None, dest / n) for n in drop + first]
            ops += [(staging / n, dest / n) for n in order]
            _commit_many(ops, overwrite=True)
    except WriteError as exc:  # name the destination, not the staging folder
        msg = str(exc).replace(str(staging), str(dest))
        raise (exc if msg == str(exc) else WriteError(msg)) from exc.__cause__
    finally:
        shutil.rmtree(staging, ignore_errors=True)
