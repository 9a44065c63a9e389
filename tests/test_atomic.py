"""jaxgran.io.atomic: outputs complete or absent, unwritable destinations found before the
work, a full disk as a one-line WriteError, and nothing a kill leaves makes a rerun refuse."""

import errno
import os
import subprocess
import sys

import pytest

from jaxgran.errors import OutputExistsError, WriteError
from jaxgran.io import atomic
from jaxgran.io.atomic import (
    atomic_files,
    atomic_write,
    check_output_folder,
    check_writable,
    is_temporary_name,
    staged_folder,
)


def _tree(folder):
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def _enospc(*args, **kwargs):
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


def test_unwritable_destinations_are_found_first(tmp_path):
    f = tmp_path / "a_file"
    f.write_text("x")
    with pytest.raises(WriteError, match="a_file is a file, not a folder"):
        check_writable(f / "out.json")
    with pytest.raises(WriteError, match="a_file is a file, not a folder"):
        check_output_folder(f / "sub" / "out")
    with pytest.raises(WriteError, match="does not exist"):
        check_writable(tmp_path / "missing" / "out.json")
    with pytest.raises(WriteError, match="does not exist"):
        check_output_folder(tmp_path / "missing" / "out")
    with pytest.raises(OutputExistsError, match="not a folder"):
        check_output_folder(f)
    with pytest.raises(WriteError, match="out.json: No space left on device"):
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(atomic.os, "replace", _enospc)
            atomic_write(tmp_path / "out.json", "{}", overwrite=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file"]  # no temporary left


def test_staged_folder_new_and_replaced(tmp_path):
    out = tmp_path / "out"
    with staged_folder(out) as st:
        (st / "results.json").write_text("0")
        (st / "fig.png").write_text("f0")
    assert _tree(out) == {"results.json": b"0", "fig.png": b"f0"}
    (out / "mine.txt").write_text("user")
    inode = (out / "mine.txt").stat().st_ino
    with pytest.raises(OutputExistsError, match="--overwrite"):
        check_output_folder(out, owned={"results.json", "fig.png"})
    # an owned file not written this time (fig.png) is dropped, the user's file is kept
    with staged_folder(out, overwrite=True, owned={"results.json", "fig.png"}) as st:
        (st / "results.json").write_text("1")
    assert _tree(out) == {"results.json": b"1", "mine.txt": b"user"}
    assert (out / "mine.txt").stat().st_ino == inode
    # an error while staging leaves the folder as it was, and no staging folder
    with pytest.raises(RuntimeError), staged_folder(out, overwrite=True) as st:
        (st / "results.json").write_text("2")
        raise RuntimeError("killed")
    assert _tree(out) == {"results.json": b"1", "mine.txt": b"user"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


@pytest.mark.parametrize("swap", [True, False])
def test_staged_folder_full_disk_leaves_old_results(tmp_path, monkeypatch, swap):
    out = tmp_path / "out"
    with staged_folder(out) as st:
        for n in ("a.png", "b.png", "results.json"):
            (st / n).write_text(n + "0")
    before = _tree(out)
    calls = []
    real = os.replace

    def flaky(a, b):  # the second rename into place fails
        calls.append(b)
        if len(calls) == 2:
            _enospc()
        return real(a, b)

    monkeypatch.setattr(atomic, "_exchange", lambda a, b: False)  # force the one-by-one route
    monkeypatch.setattr(atomic.os, "replace", flaky)
    with pytest.raises(WriteError, match="No space left on device"):
        with staged_folder(out, overwrite=True, last={"results.json"}, swap=swap) as st:
            for n in ("a.png", "b.png", "results.json"):
                (st / n).write_text(n + "1")
    monkeypatch.undo()
    assert _tree(out) == before  # rolled back: old figures beside old results
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_full_disk_inside_a_staged_folder_names_the_destination(tmp_path, monkeypatch):
    out = tmp_path / "out"
    monkeypatch.setattr(atomic.os, "replace", _enospc)
    with pytest.raises(WriteError) as info:
        with staged_folder(out) as st:
            atomic_write(st / "results.json", "{}", overwrite=True)
    assert str(info.value) == f"cannot write {out / 'results.json'}: No space left on device"
    assert not os.listdir(tmp_path)


def test_kill_leftovers_do_not_make_a_rerun_refuse(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / ".results.json.0123456789ab.tmp.json").write_text("half")
    (out / ".figure2.png.a1B2c3D4.png").write_text("half")
    stale = tmp_path / f".out.staging-{_dead_pid()}-0123456789ab"
    stale.mkdir()
    (stale / "results.json").write_text("stale")
    assert is_temporary_name(".results.json.0123456789ab.tmp.json")
    assert not is_temporary_name("results.json")
    check_output_folder(out)  # only hidden temporaries: counts as empty
    with staged_folder(out) as st:
        (st / "results.json").write_text("new")
    # the swap dropped jaxgran's own temporary; a tempfile-style name might be the user's: kept
    assert _tree(out) == {"results.json": b"new", ".figure2.png.a1B2c3D4.png": b"half"}
    assert not stale.exists()


def test_atomic_files_all_or_none(tmp_path, monkeypatch):
    a, b = tmp_path / "p.csv", tmp_path / "c.csv"
    a.write_text("old a")
    with pytest.raises(OutputExistsError):
        with atomic_files([a, b]):
            pass
    real = atomic._commit
    n = []

    def second_fails(tmp, dest, overwrite):
        n.append(dest)
        if len(n) == 2:
            _enospc()
        real(tmp, dest, overwrite)

    monkeypatch.setattr(atomic, "_commit", second_fails)
    with pytest.raises(WriteError, match="No space left"):
        with atomic_files([a, b], overwrite=True) as (ta, tb):
            ta.write_text("new a")
            tb.write_text("new b")
    monkeypatch.undo()
    assert a.read_text() == "old a" and not b.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p.csv"]
    with atomic_files([a, b], overwrite=True) as (ta, tb):
        ta.write_text("new a")
        tb.write_text("new b")
    assert (a.read_text(), b.read_text()) == ("new a", "new b")


def test_write_csv_pair_complete_or_absent(tmp_path, monkeypatch):
    from jaxgran.io import read_csv, write_csv
    from jaxgran.packings import hexagonal_disks

    p = hexagonal_disks(3, 3, 0.5)
    parts, cons = tmp_path / "p.csv", tmp_path / "c.csv"
    real = atomic._commit
    n = []

    def second_fails(tmp, dest, overwrite):
        n.append(dest)
        if len(n) == 2:
            _enospc()
        real(tmp, dest, overwrite)

    monkeypatch.setattr(atomic, "_commit", second_fails)
    with pytest.raises(WriteError):
        write_csv(p, parts, contacts_path=cons)
    monkeypatch.undo()
    assert sorted(x.name for x in tmp_path.iterdir()) == []
    with pytest.raises(WriteError, match="does not exist"):
        write_csv(p, parts, contacts_path=tmp_path / "no" / "c.csv")
    assert not parts.exists()
    write_csv(p, parts, contacts_path=cons)
    q = read_csv(parts, contacts_path=cons)
    assert q.num_contacts == p.num_contacts
