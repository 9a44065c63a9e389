"""Tests of jaxgran.io: atomic writes, CSV, npz/json, LAMMPS dumps, YADE text, VTK."""

from __future__ import annotations

import io
import json
import os
import sys
import tempfile
import zipfile
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from jaxgran.errors import JaxgranError, OutputExistsError, ParseError
from jaxgran.io import (
    FormatError,
    MissingDependencyError,
    atomic_open,
    atomic_path,
    atomic_write,
    load_packing,
    read_csv,
    read_lammps_dump,
    read_yade_text,
    save_packing,
    write_csv,
    write_vtk,
)
from jaxgran.packing import Packing
from jaxgran.packings import fcc, hexagonal_disks, square_disks

FIELDS = ("positions", "radii", "contacts", "contact_points", "volume", "origin")


def assert_same_packing(p: Packing, q: Packing) -> None:
    """Every field equal, bit for bit (so -0.0 and 0.0 differ)."""
    for k in FIELDS:
        a, b = np.asarray(getattr(p, k)), np.asarray(getattr(q, k))
        assert a.shape == b.shape, k
        assert a.dtype == b.dtype, k
        assert a.tobytes() == b.tobytes(), k
    assert p.contact_point_rule == q.contact_point_rule
    assert p.gap_tolerance == q.gap_tolerance


def leftovers(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if ".tmp" in p.name)


# --------------------------------------------------------------------------- atomic writes


def test_atomic_write_and_overwrite(tmp_path):
    f = tmp_path / "a.txt"
    assert atomic_write(f, "hello\n") == f
    assert f.read_text() == "hello\n"
    with pytest.raises(OutputExistsError):
        atomic_write(f, b"other")
    assert f.read_text() == "hello\n"
    atomic_write(f, b"\x00\x01", overwrite=True)
    assert f.read_bytes() == b"\x00\x01"
    assert leftovers(tmp_path) == []
    umask = os.umask(0)
    os.umask(umask)
    assert f.stat().st_mode & 0o777 == 0o666 & ~umask
    with pytest.raises(OutputExistsError):
        atomic_write(tmp_path, "x", overwrite=True)  # a folder is never replaced
    with pytest.raises(TypeError):
        atomic_write(tmp_path / "b.txt", 3.0)


def test_atomic_open_failure_leaves_nothing(tmp_path):
    f = tmp_path / "b.txt"
    with pytest.raises(RuntimeError), atomic_open(f, "w") as fh:
        fh.write("partial")
        raise RuntimeError("boom")
    assert not f.exists()
    assert leftovers(tmp_path) == []
    f.write_text("old")
    with pytest.raises(RuntimeError), atomic_open(f, "w", overwrite=True) as fh:
        fh.write("new")
        raise RuntimeError("boom")
    assert f.read_text() == "old"
    with atomic_open(f, "w", overwrite=True) as fh:
        fh.write("new")
    assert f.read_text() == "new"
    with pytest.raises(ValueError):
        with atomic_open(tmp_path / "c.txt", "a"):
            pass


def test_atomic_path_keeps_suffix(tmp_path):
    f = tmp_path / "mesh.vtu"
    with atomic_path(f) as tmp:
        assert tmp.parent == tmp_path and tmp.suffix == ".vtu" and tmp != f
        tmp.write_text("data")
        assert not f.exists()
    assert f.read_text() == "data"
    assert leftovers(tmp_path) == []
    with pytest.raises(OutputExistsError), atomic_path(f):
        pass  # pragma: no cover


# --------------------------------------------------------------------------- strategies


@st.composite
def packings(draw):
    """Random valid packings (2 to 9 particles on a jittered grid, any contact subset)."""
    d = draw(st.sampled_from([2, 3]))
    n = draw(st.integers(2, 9))
    scale = draw(st.sampled_from([1e-3, 1.0, 7.3, 1e4]))
    grid = np.stack(np.unravel_index(np.arange(n), (3,) * d), axis=1).astype(float)
    finite = st.floats(-0.3, 0.3, allow_nan=False, allow_subnormal=False)
    jitter = np.array(draw(st.lists(finite, min_size=n * d, max_size=n * d))).reshape(n, d)
    pos = scale * (grid + jitter) - draw(st.sampled_from([0.0, -0.0, 12.5]))
    rad = scale * np.array(draw(st.lists(st.floats(0.01, 0.6), min_size=n, max_size=n)))
    pairs = [(a, b) for a in range(n) for b in range(a + 1, n)]
    chosen = draw(st.lists(st.sampled_from(pairs), unique=True, max_size=len(pairs)))
    con = np.array(sorted(chosen), dtype=np.int64).reshape(-1, 2)
    rule = draw(st.sampled_from(["center_line", "gap_middle", "given"]))
    if rule == "given":
        vals = st.floats(-1e6, 1e6, allow_nan=False)
        cp = np.array(draw(st.lists(vals, min_size=len(con) * d, max_size=len(con) * d)))
        p = Packing.from_arrays(pos, rad, con, contact_points=cp.reshape(len(con), d))
    else:
        p = Packing.from_arrays(pos, rad, con, contact_point_rule=rule)
    tol = draw(st.one_of(st.none(), st.floats(0.0, 10.0)))
    volume = draw(st.floats(1e-3, 1e6))
    origin = np.array(draw(st.lists(st.floats(-1e3, 1e3), min_size=d, max_size=d)))
    return p.replace(gap_tolerance=tol, volume=np.float64(volume), origin=origin)


RT_SETTINGS = settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@RT_SETTINGS
@given(p=packings())
def test_round_trip_npz_json_csv(p):
    with tempfile.TemporaryDirectory() as tmp:
        t = Path(tmp)
        for name in ("p.npz", "p.json"):
            save_packing(p, t / name)
            assert_same_packing(p, load_packing(t / name))
        write_csv(p, t / "p.csv", contacts_path=t / "c.csv")
        assert_same_packing(p, read_csv(t / "p.csv", contacts_path=t / "c.csv"))


def test_save_refuses_to_overwrite(tmp_path):
    p = square_disks(2, 2)
    for name in ("p.npz", "p.json"):
        save_packing(p, tmp_path / name)
        before = (tmp_path / name).read_bytes()
        with pytest.raises(OutputExistsError):
            save_packing(hexagonal_disks(3, 3), tmp_path / name)
        assert (tmp_path / name).read_bytes() == before
        save_packing(hexagonal_disks(3, 3), tmp_path / name, overwrite=True)
        assert load_packing(tmp_path / name).num_particles == 9
    write_csv(p, tmp_path / "p.csv")
    with pytest.raises(OutputExistsError):
        write_csv(p, tmp_path / "q.csv", contacts_path=tmp_path / "p.csv")
    assert not (tmp_path / "q.csv").exists()  # nothing written when one file exists
    with pytest.raises(FormatError):
        save_packing(p, tmp_path / "p.txt")
    assert leftovers(tmp_path) == []


# --------------------------------------------------------------------------- CSV


GOOD_ROWS = [f"{2.0 * i:.1f},{0.5 * (i % 3):.2f},1.0" for i in range(8)]


def _csv(tmp_path, lines, name="p.csv") -> Path:
    f = tmp_path / name
    f.write_text("\n".join(lines) + "\n")
    return f


def test_read_csv_forms(tmp_path):
    # header, comments, blank lines, 3 columns -> 2D
    f = _csv(
        tmp_path,
        ["# two touching disks and one apart", "X, Y, Radius", "", "0,0,1", "2,0,1 # c", "9,9,1"],
    )
    p = read_csv(f)
    assert p.dim == 2 and p.num_particles == 3
    np.testing.assert_array_equal(np.asarray(p.contacts), [[0, 1]])
    assert p.gap_tolerance == 0.0
    # no header, 4 columns -> 3D; blanks as separators; diameters
    f = _csv(tmp_path, ["0 0 0 1", "2 0 0 1", "0 2 0 1", "0 0 2 1"], "q.csv")
    assert read_csv(f).dim == 3
    f = _csv(tmp_path, ["x,y,z,d", "0,0,0,2", "2,0,0,2", "0,2,0,2", "0,0,2,2"], "d.csv")
    np.testing.assert_array_equal(np.asarray(read_csv(f).radii), 1.0)
    # flags: 2D needs dim=2 (or a header) when there are 4 columns
    f = _csv(tmp_path, ["0,0,1,7", "2,0,1,3", "1,2,1,7"], "f.csv")
    p, info = read_csv(f, dim=2, return_info=True)
    assert p.dim == 2
    np.testing.assert_array_equal(info["flags"], [7, 3, 7])
    assert read_csv(f).dim == 3  # read as x y z r
    with pytest.raises(ParseError, match="flags must be integers"):
        read_csv(_csv(tmp_path, ["x,y,r,flags", "0,0,1,7", "2,0,1,0.5", "1,2,1,0"], "g.csv"))


def test_read_csv_contacts(tmp_path):
    f = _csv(tmp_path, ["x,y,r"] + GOOD_ROWS)
    c = _csv(tmp_path, ["a,b", "0,1", "3,2", "# comment", "4,7"], "c.csv")
    p = read_csv(f, contacts_path=c)
    np.testing.assert_array_equal(np.asarray(p.contacts), [[0, 1], [2, 3], [4, 7]])
    assert p.contact_point_rule == "center_line" and p.gap_tolerance is None
    c1 = _csv(tmp_path, ["1 2", "4 3"], "c1.csv")
    p1 = read_csv(f, contacts_path=c1, index_base=1)
    np.testing.assert_array_equal(np.asarray(p1.contacts), [[0, 1], [2, 3]])
    cp = _csv(tmp_path, ["0,1,1.5,0.25", "2,3,5.0,0.75"], "cp.csv")
    p2 = read_csv(f, contacts_path=cp)
    np.testing.assert_array_equal(np.asarray(p2.contact_points), [[1.5, 0.25], [5.0, 0.75]])
    assert p2.contact_point_rule == "given"
    p3 = read_csv(f, contacts_path=cp, contact_point_rule="gap_middle")  # placed anew
    assert p3.contact_point_rule == "gap_middle"
    assert float(p3.contact_points[0, 0]) == pytest.approx(1.0)
    empty = _csv(tmp_path, ["a,b"], "e.csv")
    assert read_csv(f, contacts_path=empty).num_contacts == 0


@pytest.mark.parametrize(
    ("bad", "message"),
    [
        ("4.0,1.0", "2 field"),
        ("4.0,1.0,1.0,3.0", "4 field"),
        ("4.0,abc,1.0", "not a number"),
        ("4.0,,1.0", "not a number"),
        ("4.0,nan,1.0", "NaN"),
        ("4.0,1.0,inf", "NaN or infinite"),
        ("4.0,1.0,-1.0", "positive"),
        ("4.0,1.0,0", "positive"),
        ("2.0,0.50,3.0", "duplicate particle"),  # same position as the row of i = 1
    ],
)
def test_read_csv_bad_row_names_line(tmp_path, bad, message):
    rows = list(GOOD_ROWS)
    rows[5] = bad
    f = _csv(tmp_path, ["# comment", "x,y,r"] + rows)
    with pytest.raises(ParseError, match=message) as err:
        read_csv(f)
    assert err.value.line == 8  # the comment, the header, then rows 0..4
    assert err.value.path == str(f)
    assert str(f) in str(err.value) and "line 8" in str(err.value)


@pytest.mark.parametrize(
    ("bad", "message"),
    [
        ("0,8", "numbered 0..7"),
        ("-1,2", "numbered"),
        ("3,3", "itself"),
        ("1,0", "duplicate"),
        ("0,x", "integers"),
    ],
)
def test_read_csv_bad_contact_names_line(tmp_path, bad, message):
    f = _csv(tmp_path, ["x,y,r"] + GOOD_ROWS)
    c = _csv(tmp_path, ["a,b", "0,1", "2,3", bad], "c.csv")
    with pytest.raises(ParseError, match=message) as err:
        read_csv(f, contacts_path=c)
    assert err.value.line == 4 and err.value.path == str(c)


def test_read_csv_bad_files(tmp_path):
    with pytest.raises(ParseError, match="no particle rows"):
        read_csv(_csv(tmp_path, ["# nothing", "x,y,r"]))
    with pytest.raises(ParseError, match="unknown column") as err:
        read_csv(_csv(tmp_path, ["x,y,colour", "0,0,1"], "h.csv"))
    assert err.value.line == 1
    with pytest.raises(ParseError, match="without a header"):
        read_csv(_csv(tmp_path, ["0,0", "1,1"], "t.csv"))
    with pytest.raises(ParseError, match="cannot open"):
        read_csv(tmp_path / "missing.csv")
    (tmp_path / "bin.csv").write_bytes(b"x,y,r\n0,0,1\n\xff\xfe,0,1\n")
    with pytest.raises(ParseError, match="UTF-8") as err:
        read_csv(tmp_path / "bin.csv")
    assert err.value.line == 3
    with pytest.raises(ParseError, match="valid packing"):  # volume must be positive
        read_csv(_csv(tmp_path, ['# jaxgran: {"volume": -1.0}', "0,0,1", "2,0,1"], "v.csv"))
    with pytest.raises(ParseError, match="metadata"):
        read_csv(_csv(tmp_path, ['# jaxgran: {"volume": [1, 2]}', "0,0,1", "2,0,1"], "m.csv"))
    with pytest.raises(ParseError, match="metadata") as err:
        read_csv(_csv(tmp_path, ["# jaxgran: {oops", "0,0,1", "2,0,1"], "m2.csv"))
    assert err.value.line == 1


CSV_TOKENS = list("0123456789.,-+eE #\nnaif x y r z\t") + ["1.5", "\n0,0,1\n", "x,y,r\n"]
CSV_TEXT = st.lists(st.sampled_from(CSV_TOKENS), max_size=80).map("".join)


def _csv_text(rows, header: bool, sep: str, junk: str, at: int) -> str:
    """A valid particles CSV (``x y r`` rows, optional header, a comment), then ``junk``
    inserted at character ``at``: often still valid, often not."""
    lines = ["# particles"] + (["x" + sep + "y" + sep + "r"] if header else [])
    lines += [sep.join(repr(float(v)) for v in row) for row in rows]
    text = "\n".join(lines) + "\n"
    return text[:at] + junk + text[at:]


VALID_CSV = st.builds(
    _csv_text,
    st.lists(
        st.tuples(st.integers(-50, 50), st.integers(-50, 50), st.sampled_from([0.25, 0.5, 1.5])),
        min_size=2,
        max_size=8,
        unique_by=lambda t: t[:2],
    ),
    st.booleans(),
    st.sampled_from([",", " ", ", ", "\t"]),
    st.sampled_from(CSV_TOKENS + ["", "", "#", "nan", "-1", "1e999"]),
    st.integers(0, 300),
)


@settings(max_examples=80, deadline=None)
@given(text=st.one_of(st.text(max_size=200), CSV_TEXT, VALID_CSV))
def test_random_csv_text_gives_parse_error_or_packing(text):
    with tempfile.TemporaryDirectory() as tmp:
        f = Path(tmp) / "r.csv"
        f.write_text(text, encoding="utf-8")
        c = Path(tmp) / "c.csv"
        c.write_text(text[::-1], encoding="utf-8")
        for kwargs in ({}, {"dim": 2}, {"contacts_path": c}):
            try:
                p = read_csv(f, **kwargs)
            except ParseError as exc:
                assert exc.path is not None
            else:  # a parse that succeeds reads exactly the numbers the text holds
                pos, rad = _reference_csv(text)
                np.testing.assert_array_equal(np.asarray(p.positions), pos)
                np.testing.assert_array_equal(np.asarray(p.radii), rad)


def _reference_csv(text: str) -> tuple[np.ndarray, np.ndarray]:
    """Positions and radii of a particles CSV, read independently of jaxgran.io (only for
    text that read_csv accepted): '#' comments, a header row of names or columns by count."""
    header, rows = None, []
    for line in text.split("\n"):
        content = line.split("#", 1)[0].strip()
        if not content:
            continue
        fields = [t.strip() for t in content.split(",")] if "," in content else content.split()
        try:
            rows.append([float(t) for t in fields])
        except ValueError:
            assert header is None and not rows, f"a second header {fields}"
            header = [t.lower() for t in fields]
    table = np.asarray(rows)
    aliases = {"radius": "r", "diameter": "d", "flag": "flags"}
    names = [aliases.get(t, t) for t in header] if header else ["x", "y", "z", "r", "flags"]
    if header is None and table.shape[1] == 3:
        names = ["x", "y", "r"]
    if header is None and table.shape[1] == 4:
        names = ["x", "y", "z", "r"]
    col = dict(zip(names, table.T, strict=False))
    pos = np.stack([col[a] for a in "xyz" if a in col], axis=1)
    return pos, col["r"] if "r" in col else 0.5 * col["d"]


@settings(max_examples=60, deadline=None)
@given(
    row=st.integers(0, 7),
    bad=st.sampled_from(["1,2", "a,b,c", "1,2,-3", "1,2,nan", "1,2,3,4,5,6", "1;2;3", "1e999,0,1"]),
)
def test_random_bad_line_is_reported(row, bad):
    rows = list(GOOD_ROWS)
    rows[row] = bad
    with tempfile.TemporaryDirectory() as tmp:
        f = Path(tmp) / "p.csv"
        f.write_text("\n".join(["x,y,r"] + rows) + "\n")
        with pytest.raises(ParseError) as err:
            read_csv(f)
        assert err.value.line == row + 2


# --------------------------------------------------------------------------- npz / json


def test_npz_json_crafted_and_truncated(tmp_path):
    p = fcc(1, 1, 1).replace(gap_tolerance=0.125)
    save_packing(p, tmp_path / "p.npz")
    save_packing(p, tmp_path / "p.json")
    good = (tmp_path / "p.npz").read_bytes()
    for cut in (0, 10, len(good) // 3, len(good) // 2, len(good) - 5):
        (tmp_path / "t.npz").write_bytes(good[:cut])
        with pytest.raises(ParseError):
            load_packing(tmp_path / "t.npz")
    text = (tmp_path / "p.json").read_text()
    for cut in (0, 5, len(text) // 2, len(text) - 3):
        (tmp_path / "t.json").write_text(text[:cut])
        with pytest.raises(ParseError):
            load_packing(tmp_path / "t.json")

    def npz_with(**changes) -> Path:
        with np.load(tmp_path / "p.npz") as z:
            fields = {k: z[k] for k in z.files}
        fields.update(changes)
        for k in [k for k, v in changes.items() if v is None]:
            del fields[k]
        buf = io.BytesIO()
        np.savez(buf, **fields)
        f = tmp_path / "c.npz"
        f.write_bytes(buf.getvalue())
        return f

    crafted = [
        ({"radii": np.array([1.0, 1.0, 1.0, -1.0])}, "positive"),
        ({"radii": np.ones(3)}, "shape"),
        ({"positions": np.full((4, 3), np.nan)}, "NaN"),
        ({"contacts": np.array([[0, 9]] * 6)}, "out of range"),
        ({"contacts": np.ones((6, 2))}, "integers"),
        ({"format": np.array("something else")}, "not a jaxgran"),
        ({"version": np.array(99)}, "version"),
        ({"contact_point_rule": np.array("magic")}, "contact_point_rule"),
        ({"gap_tolerance": np.array([1.0, 2.0])}, "gap_tolerance"),
        ({"volume": None}, "missing"),
        ({"radii": np.array([object()] * 4, dtype=object)}, "pickled"),
    ]
    for change, message in crafted:
        with pytest.raises(ParseError, match=message) as err:
            load_packing(npz_with(**change))
        assert err.value.path == str(tmp_path / "c.npz")

    doc = json.loads(text)

    def json_with(**changes) -> Path:
        d = {**doc, **changes}
        f = tmp_path / "c.json"
        f.write_text(json.dumps(d))
        return f

    for change, message in [
        ({"radii": [1, 1, True, 1]}, "only numbers"),
        ({"positions": [[0, 0, 0], [1, 1]]}, "only numbers"),
        ({"contacts": [[0, 1.0]] * 6}, "only integers"),
        ({"gap_tolerance": "0.1"}, "gap_tolerance"),
        ({"origin": [0, 0]}, "shape"),
        ({"volume": -1.0}, "volume"),
    ]:
        with pytest.raises(ParseError, match=message):
            load_packing(json_with(**change))
    (tmp_path / "n.json").write_text(text.replace('"volume": ', '"volume": NaN, "x": '))
    with pytest.raises(ParseError, match="NaN"):
        load_packing(tmp_path / "n.json")
    (tmp_path / "l.json").write_text(text.replace(', "radii"', ',\n\n} "radii"', 1))
    with pytest.raises(ParseError) as err:
        load_packing(tmp_path / "l.json")
    assert err.value.line == 3
    (tmp_path / "list.json").write_text("[1, 2]")
    with pytest.raises(ParseError, match="one JSON object"):
        load_packing(tmp_path / "list.json")
    with zipfile.ZipFile(tmp_path / "z.npz", "w") as z:
        z.writestr("format.npy", b"garbage")
    with pytest.raises(ParseError):
        load_packing(tmp_path / "z.npz")


@settings(max_examples=40, deadline=None)
@given(data=st.binary(max_size=400), fmt=st.sampled_from(["npz", "json"]))
def test_random_bytes_never_crash_load(data, fmt):
    with tempfile.TemporaryDirectory() as tmp:
        f = Path(tmp) / f"r.{fmt}"
        f.write_bytes(data)
        with pytest.raises(ParseError):
            load_packing(f)


# --------------------------------------------------------------------------- LAMMPS


def _frame(step, ids, xyz, radius, cols="id type x y z radius", box="pp pp ff", bounds=None):
    bounds = bounds or ["0 10", "0 20", "-1 1"]
    lines = ["ITEM: TIMESTEP", str(step), "ITEM: NUMBER OF ATOMS", str(len(ids))]
    lines += [f"ITEM: BOX BOUNDS {box}"] + bounds + [f"ITEM: ATOMS {cols}"]
    extra = " 0.0" if "vx" in cols else ""
    for i, (x, y, z), r in zip(ids, xyz, radius, strict=True):
        lines.append(f"{i} 1 {x!r} {y!r} {z!r} {r!r}{extra}")
    return lines


XYZ = [(1.0, 1.0, 0.0), (3.0, 1.0, 0.0), (5.0, 1.0, 0.0), (2.0, 4.0, 0.0)]


def _dump(tmp_path, lines, name="d.dump") -> Path:
    f = tmp_path / name
    f.write_text("\n".join(lines) + "\n")
    return f


def test_lammps_frames(tmp_path):
    cols = "id type x y z radius vx"
    frames = []
    for k, step in enumerate((0, 100, 200)):
        xyz = [(x + k, y, z) for x, y, z in XYZ]
        frames += _frame(step, [4, 2, 9, 7], xyz, [1.0, 1.0, 1.0, 1.0], cols=cols)
    f = _dump(tmp_path, frames)
    p, info = read_lammps_dump(f, return_info=True)
    assert info["timestep"] == 200 and info["frame"] == 2
    np.testing.assert_array_equal(info["ids"], [2, 4, 7, 9])
    # sorted by id: 2 -> XYZ[1], 4 -> XYZ[0], 7 -> XYZ[3], 9 -> XYZ[2]; x shifted by 2
    np.testing.assert_array_equal(np.asarray(p.positions)[:, 0], [5.0, 3.0, 4.0, 7.0])
    assert p.dim == 3 and float(p.volume) == pytest.approx(400.0)
    np.testing.assert_allclose(np.asarray(p.origin), [5.0, 10.0, 0.0])
    np.testing.assert_array_equal(np.asarray(p.contacts), [[0, 1], [0, 3]])  # touching pairs
    assert read_lammps_dump(f, frame=0, return_info=True)[1]["timestep"] == 0
    assert read_lammps_dump(f, frame=-2, return_info=True)[1]["timestep"] == 100
    assert read_lammps_dump(f, timestep=100, return_info=True)[1]["frame"] == 1
    q = read_lammps_dump(f, dim=2)
    assert q.dim == 2 and float(q.volume) == pytest.approx(200.0)
    with pytest.raises(ParseError, match="timestep 150"):
        read_lammps_dump(f, timestep=150)
    with pytest.raises(ParseError, match="3 frame"):
        read_lammps_dump(f, frame=3)
    with pytest.raises(ParseError, match="3 frame"):
        read_lammps_dump(f, frame=-4)
    with pytest.raises(FormatError):
        read_lammps_dump(f, frame=0, timestep=0)


def test_lammps_streams_only_what_it_needs(tmp_path):
    good = _frame(5, [1, 2, 3, 4], XYZ, [1.0] * 4)
    # a later frame that is garbage, then a truncated frame: frame 0 never reads them
    garbage = _frame(6, [1, 2, 3, 4], XYZ, [1.0] * 4)
    garbage[-2] = "3 1 abc 1.0 0.0 1.0"
    truncated = _frame(7, [1, 2, 3, 4], XYZ, [1.0] * 4)[:-2]
    f = _dump(tmp_path, good + garbage + truncated)
    assert read_lammps_dump(f, frame=0).num_particles == 4
    with pytest.raises(ParseError, match="truncated") as err:
        read_lammps_dump(f)  # the last frame is cut short
    assert err.value.line == len(good) + len(garbage) + len(truncated) + 1
    with pytest.raises(ParseError, match="not a number") as err:
        read_lammps_dump(f, frame=1)  # parsed only when chosen
    assert err.value.line == len(good) + len(garbage) - 1
    # a frame that is skipped is not parsed: the bad x of frame 1 does not stop frame -1
    g = _dump(tmp_path, good + garbage + good, "g.dump")
    assert read_lammps_dump(g, return_info=True)[1]["frame"] == 2


def test_lammps_column_variants(tmp_path):
    # diameters and scaled coordinates in a 2D dump (no z column)
    lines = ["ITEM: TIMESTEP", "3", "ITEM: NUMBER OF ATOMS", "3", "ITEM: BOX BOUNDS pp pp pp"]
    lines += ["0 8", "0 4", "-0.5 0.5", "ITEM: ATOMS id xs ys diameter"]
    lines += ["1 0.125 0.25 2.0", "2 0.375 0.25 2.0", "3 0.875 0.75 1.0"]
    p = read_lammps_dump(_dump(tmp_path, lines))
    assert p.dim == 2
    np.testing.assert_array_equal(np.asarray(p.positions), [[1, 1], [3, 1], [7, 3]])
    np.testing.assert_array_equal(np.asarray(p.radii), [1.0, 1.0, 0.5])
    assert float(p.volume) == pytest.approx(32.0) and p.num_contacts == 1
    # no size column: radius= for equal particles
    lines2 = [t.replace(" diameter", "") for t in lines[:9]] + [
        "1 0.125 0.25",
        "2 0.375 0.25",
        "3 0.875 0.75",
    ]
    with pytest.raises(ParseError, match="radius="):
        read_lammps_dump(_dump(tmp_path, lines2, "n.dump"))
    assert read_lammps_dump(_dump(tmp_path, lines2, "n.dump"), radius=1.0).num_contacts == 1
    # triclinic box: volume of the tilted cell
    tri = _frame(0, [1, 2], XYZ[:2], [1.0, 1.0], box="xy xz yz pp pp pp")
    tri[5:8] = ["0 12 2", "0 20 0", "-1 1 0"]  # xlo_bound xhi_bound xy
    p, info = read_lammps_dump(_dump(tmp_path, tri, "t.dump"), return_info=True)
    np.testing.assert_allclose(info["tilt"], [2, 0, 0])
    assert float(p.volume) == pytest.approx(10 * 20 * 2)


@pytest.mark.parametrize(
    ("edit", "message", "line"),
    [
        ((10, "2 1 3.0 1.0 0.0"), "5 field", 11),
        ((10, "2 1 3.0 1.0 0.0 -1.0"), "positive", 11),
        ((10, "4 1 3.0 1.0 0.0 1.0"), "duplicate atom id", 11),
        ((10, "2 1 1.0 1.0 0.0 1.0"), "duplicate atom", 11),  # the position of id 4
        ((1, "zero"), "integer", 2),
        ((5, "0 10 3"), "2 numbers", 6),
        ((0, "ITEM: STEP"), "expected 'ITEM: TIMESTEP'", 1),
        ((4, "ITEM: SOMETHING"), "unexpected", 5),
    ],
)
def test_lammps_bad_lines(tmp_path, edit, message, line):
    lines = _frame(0, [4, 2, 9, 7], XYZ, [1.0] * 4)
    k, text = edit
    lines[k] = text
    with pytest.raises(ParseError, match=message) as err:
        read_lammps_dump(_dump(tmp_path, lines))
    assert err.value.line == line


def test_lammps_2d_needs_flat_z(tmp_path):
    xyz = [(x, y, 0.5 if i == 2 else 0.0) for i, (x, y, _) in enumerate(XYZ)]
    f = _dump(tmp_path, _frame(0, [1, 2, 3, 4], xyz, [1.0] * 4))
    with pytest.raises(ParseError, match="z equal") as err:
        read_lammps_dump(f, dim=2)
    assert err.value.line == 12
    assert read_lammps_dump(f).dim == 3


@settings(max_examples=60, deadline=None)
@given(cut=st.integers(0, 400), junk=st.text(max_size=30))
def test_lammps_truncated_or_crafted(cut, junk):
    text = "\n".join(_frame(0, [1, 2, 3, 4], XYZ, [1.0] * 4) * 2) + "\n"
    crafted = text[:cut] + junk + text[cut:]
    with tempfile.TemporaryDirectory() as tmp:
        f = Path(tmp) / "t.dump"
        f.write_text(crafted)
        for kwargs, which in (({}, -1), ({"frame": 0}, 0)):
            try:
                p = read_lammps_dump(f, **kwargs)
            except ParseError as exc:
                assert exc.path == str(f)
            else:  # a parse that succeeds reads exactly the atoms of the frame asked for
                pos, rad = _reference_frame(crafted, which)
                np.testing.assert_array_equal(np.asarray(p.positions), pos)
                np.testing.assert_array_equal(np.asarray(p.radii), rad)


def _reference_frame(text: str, which: int) -> tuple[np.ndarray, np.ndarray]:
    """The (positions, radii) of frame ``which`` of a dump with plain ``x y [z]`` and
    ``radius`` or ``diameter`` columns, read independently of jaxgran.io."""
    lines = [t.strip() for t in text.split("\n")]
    starts = [k for k, t in enumerate(lines) if t.startswith("ITEM: ATOMS")]
    k = starts[which]
    count = max(j for j in range(k) if lines[j].startswith("ITEM: NUMBER OF ATOMS"))
    n = int(lines[count + 1])
    cols = lines[k].split()[2:]
    rows = np.asarray([[float(v) for v in t.split()] for t in lines[k + 1 : k + 1 + n]])
    if "id" in cols:
        rows = rows[np.argsort(rows[:, cols.index("id")], kind="stable")]
    xyz = [cols.index(a) for a in "xyz" if a in cols]
    rad = (
        rows[:, cols.index("radius")] if "radius" in cols else 0.5 * rows[:, cols.index("diameter")]
    )
    return rows[:, xyz], rad


# --------------------------------------------------------------------------- YADE


def test_yade_text(tmp_path):
    f = tmp_path / "y.txt"
    f.write_text("#format x_y_z_r\n0 0 0 1\n2 0 0 1\n\n0 2 0 1  # a comment\n0 0 2.5 1\n")
    p = read_yade_text(f)
    assert p.dim == 3 and p.num_particles == 4
    np.testing.assert_array_equal(np.asarray(p.contacts), [[0, 1], [0, 2]])
    assert read_yade_text(f, gap_tolerance=0.6).num_contacts == 3  # + (0, 3), gap 0.5
    assert read_yade_text(f, gap_tolerance=0.9).num_contacts == 4  # + (1, 2), gap 0.83
    with pytest.raises(ParseError, match="z equal") as err:
        read_yade_text(f, dim=2)
    assert err.value.line == 6
    g = tmp_path / "g.txt"
    g.write_text("0 0 0.5 1\n2 0 0.5 1\n1 1.7 0.5 1\n")
    q = read_yade_text(g, dim=2)
    assert q.dim == 2 and q.num_contacts == 3
    for bad, message in [
        ("1 2 3", "4 fields"),
        ("1 2 3 x", "not a number"),
        ("1 2 3 0", "positive"),
        ("2 0 0 1", "duplicate"),
    ]:
        h = tmp_path / "h.txt"
        h.write_text("#format x_y_z_r\n0 0 0 1\n2 0 0 1\n" + bad + "\n")
        with pytest.raises(ParseError, match=message) as err:
            read_yade_text(h)
        assert err.value.line == 4


# --------------------------------------------------------------------------- VTK


def test_write_vtk_round_trip(tmp_path):
    import meshio  # the optional "vtk" extra, part of the test requirements

    p = fcc(1, 1, 2, radius=0.5)
    rng = np.random.default_rng(0)
    forces = rng.normal(size=(p.num_contacts, 3))
    f = write_vtk(p, tmp_path / "p.vtu", contact_forces=forces)
    m = meshio.read(f)
    np.testing.assert_array_equal(m.points, np.asarray(p.positions))
    np.testing.assert_array_equal(m.point_data["radius"], np.asarray(p.radii))
    lines = m.cells_dict["line"]
    np.testing.assert_array_equal(lines, np.asarray(p.contacts))
    assert len(m.cells_dict["vertex"]) == p.num_particles
    kinds = dict(zip([c.type for c in m.cells], m.cell_data["kind"], strict=True))
    np.testing.assert_array_equal(kinds["line"], 1)
    force = dict(zip([c.type for c in m.cells], m.cell_data["contact_force"], strict=True))
    np.testing.assert_allclose(force["line"], forces)
    normal = dict(zip([c.type for c in m.cells], m.cell_data["normal_force"], strict=True))
    np.testing.assert_allclose(normal["line"], np.einsum("ij,ij->i", forces, np.asarray(p.normals)))
    with pytest.raises(OutputExistsError):
        write_vtk(p, f)
    # 2D, legacy format, no forces: z = 0
    q = hexagonal_disks(3, 2)
    g = write_vtk(q, tmp_path / "q.vtk")
    m2 = meshio.read(g)
    np.testing.assert_array_equal(m2.points[:, 2], 0.0)
    np.testing.assert_array_equal(m2.points[:, :2], np.asarray(q.positions))
    with pytest.raises(FormatError):
        write_vtk(q, tmp_path / "q.png")
    with pytest.raises(FormatError):
        write_vtk(q, tmp_path / "r.vtu", contact_forces=np.ones((2, 2)))
    assert leftovers(tmp_path) == []


def test_write_vtk_without_meshio(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "meshio", None)  # import meshio now raises ImportError
    with pytest.raises(MissingDependencyError, match=r"pip install jaxgran\[vtk\]") as err:
        write_vtk(square_disks(2, 2), tmp_path / "p.vtu")
    assert isinstance(err.value, JaxgranError)
    assert not (tmp_path / "p.vtu").exists()


def test_load_any_dispatches_by_suffix(tmp_path):
    from jaxgran.errors import FormatError
    from jaxgran.io import load_any, save_packing
    from jaxgran.packings import hexagonal_disks

    p = hexagonal_disks(3, 3, 0.5)
    save_packing(p, tmp_path / "p.npz")
    q = load_any(tmp_path / "p.npz")
    np.testing.assert_array_equal(np.asarray(q.contacts), np.asarray(p.contacts))
    (tmp_path / "p.yade").write_text("0 0 0 0.5\n1 0 0 0.5\n0.5 0.8660254037844386 0 0.5\n")
    assert load_any(tmp_path / "p.yade", dim=2).num_particles == 3
    (tmp_path / "p.xyz").write_text("hello\n")  # neither the content nor the suffix says
    with pytest.raises(FormatError, match="unknown packing format"):
        load_any(tmp_path / "p.xyz")
