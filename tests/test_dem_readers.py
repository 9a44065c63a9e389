"""DEM readers (issue 12, items 1-2): every format read back exactly in the codes' own
column conventions, recognised by content whatever the suffix, periodic cells honoured
(contacts through the images), and errors naming file and line.

The LIGGGHTS fixtures (tests/fixtures/dem/liggghts_*) were written by LIGGGHTS 3.8.0
itself (tests/fixtures/make_dem_fixtures.sh); the other layouts by tests/fixtures/dem_formats.py."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from fixtures import dem_formats as W

from jaxgran.errors import FormatError, ParseError
from jaxgran.io import (
    detect_format,
    load_any,
    read_dem,
    read_lammps_data,
    read_lammps_dump,
    read_mercury_data,
    read_yade_text,
    read_yade_vtk,
)
from jaxgran.packing import Packing
from jaxgran.periodic import PeriodicPacking, detect_periodic_contacts

FIX = Path(__file__).parent / "fixtures" / "dem"


def _cloud(n=12, seed=3, d=3):
    """n spheres on a jittered grid, some touching, in a box [0, 10]^d."""
    rng = np.random.default_rng(seed)
    n = min(n, 3**d)
    g = np.stack(np.meshgrid(*[np.arange(3)] * d, indexing="ij"), -1).reshape(-1, d)[:n]
    pos = 1.5 + 2.0 * g + rng.uniform(-0.05, 0.05, (n, d))
    rad = rng.uniform(0.95, 1.05, n)
    return pos, rad


LO, HI = np.zeros(3), np.full(3, 10.0)


def _same(p, pos, rad):
    np.testing.assert_array_equal(np.asarray(p.positions), pos)
    np.testing.assert_array_equal(np.asarray(p.radii), rad)


# --------------------------------------------------------------------------- round trips


@pytest.mark.parametrize("size", ["radius", "diameter"])
@pytest.mark.parametrize("order", ["sorted", "unsorted"])
def test_lammps_dump_round_trip(tmp_path, size, order):
    pos, rad = _cloud()
    perm = None if order == "sorted" else np.random.default_rng(1).permutation(len(pos))
    f = tmp_path / "run.liggghts"  # a suffix the old reader refused
    f.write_text(W.lammps_dump(pos, rad, lo=LO, hi=HI, size=size, order=perm, boundary="ff ff ff"))
    assert detect_format(f) == "lammps-dump"
    p, info = read_lammps_dump(f, return_info=True)
    _same(p, pos, rad)
    np.testing.assert_array_equal(info["ids"], np.arange(1, len(pos) + 1))
    assert info["frame"] == 0 and info["timestep"] == 0 and info["periodic"] is False
    assert float(p.volume) == 1000.0
    q = load_any(f)
    np.testing.assert_array_equal(np.asarray(q.contacts), np.asarray(p.contacts))


def test_lammps_scaled_unwrapped_and_image_flags(tmp_path):
    pos, rad = _cloud()
    f = tmp_path / "s.dump"
    f.write_text(W.lammps_dump(pos, rad, lo=LO, hi=HI, coords="xs"))
    p = read_lammps_dump(f, periodic="auto")
    assert isinstance(p, PeriodicPacking)
    np.testing.assert_allclose(np.asarray(p.positions), pos, rtol=1e-14, atol=1e-14 * 10)
    # unwrapped with image flags: the same particles one box further, same periodic packing
    flags = np.zeros((len(pos), 3), int)
    flags[::3, 0] = 1
    shifted = pos + flags * 10.0
    g = tmp_path / "u.dump"
    g.write_text(W.lammps_dump(shifted, rad, lo=LO, hi=HI, coords="xu", flags=flags))
    q, info = read_lammps_dump(g, periodic="auto", return_info=True)
    np.testing.assert_array_equal(info["image_flags"], flags)
    np.testing.assert_array_equal(np.asarray(q.positions), shifted)  # as written
    np.testing.assert_array_equal(np.asarray(q.contacts), np.asarray(p.contacts))
    bq, bp = np.asarray(q.branch_vector), np.asarray(p.branch_vector)
    np.testing.assert_allclose(bq, bp, rtol=0, atol=1e-13 * 10)  # the same contacts


def test_lammps_data_round_trip(tmp_path):
    pos, rad = _cloud()
    flags = np.zeros((len(pos), 3), int)
    for style, fl in (("# sphere", flags), ("", None)):
        f = tmp_path / "in.data"
        f.write_text(W.lammps_data(pos, rad, lo=LO, hi=HI, flags=fl, style=style))
        assert detect_format(f) == "lammps-data"
        p, info = read_lammps_data(f, return_info=True)
        _same(p, pos, rad)
        assert info["timestep"] == 7 and not info["periodic"]
        assert isinstance(read_lammps_data(f, periodic=True), PeriodicPacking)


@pytest.mark.parametrize(
    "fmt, attrs",
    [("x_y_z_r", 0), ("x_y_z_r_matId", 0), ("x_y_z_r_attrs", 3), ("id_x_y_z_r_matId", 0)],
)
def test_yade_textext_round_trip(tmp_path, fmt, attrs):
    pos, rad = _cloud()
    f = tmp_path / "spheres.out"
    f.write_text(W.yade_text(pos, rad, fmt=fmt, attrs=attrs))
    assert detect_format(f) == "yade-text"
    _same(read_yade_text(f), pos, rad)
    _same(load_any(f), pos, rad)


def test_yade_spherepack_periodic(tmp_path):
    pos, rad = _cloud()
    f = tmp_path / "pack.spheres"
    f.write_text(W.spherepack(pos, rad, cell=(10.0, 10.0, 10.0)))
    assert detect_format(f) == "yade-text"
    free = read_yade_text(f)
    _same(free, pos, rad)
    per = read_yade_text(f, periodic="auto")
    assert isinstance(per, PeriodicPacking)
    np.testing.assert_array_equal(np.asarray(per.cell), np.diag([10.0] * 3))
    g = tmp_path / "pack2.txt"
    g.write_text(W.spherepack(pos, rad))  # no cell: clumpId column ignored, free
    _same(read_yade_text(g), pos, rad)
    with pytest.raises(ParseError, match="not periodic"):
        read_yade_text(g, periodic=True)


def test_yade_vtk_round_trip(tmp_path):
    pos, rad = _cloud()
    f = tmp_path / "spheres.10.vtu"
    W.yade_vtk(f, pos, rad)
    assert detect_format(f) == "yade-vtk"
    _same(read_yade_vtk(f), pos, rad)
    _same(load_any(f), pos, rad)


@pytest.mark.parametrize("d", [2, 3])
def test_mercury_data_round_trip(tmp_path, d):
    pos, rad = _cloud(d=d)
    lo, hi = np.zeros(d), np.full(d, 10.0)
    f = tmp_path / "run.data"
    f.write_text(W.mercury_data([(0.0, pos + 1.0, rad, lo, hi), (0.5, pos, rad, lo, hi)]))
    assert detect_format(f) == "mercury-data"
    p, info = read_mercury_data(f, return_info=True)
    _same(p, pos, rad)
    assert info["frame"] == 1 and info["time"] == 0.5
    assert float(p.volume) == 10.0**d
    _same(read_mercury_data(f, frame=0), pos + 1.0, rad)
    _same(read_mercury_data(f, time=0.5), pos, rad)
    with pytest.raises(ParseError, match="frame 2"):
        read_mercury_data(f, frame=2)


def test_content_not_suffix(tmp_path):
    """Each fixture, copied under a misleading name, is still read by the right reader."""
    for src, fmt in [
        ("liggghts_pp.dump", "lammps-dump"),
        ("liggghts_pp.contacts", "lammps-local"),
        ("liggghts_pp.data", "lammps-data"),
    ]:
        g = tmp_path / f"x_{src}.csv.txt"
        shutil.copy(FIX / src, g)
        assert detect_format(g) == fmt
    with pytest.raises(ParseError, match="contact file"):
        load_any(tmp_path / "x_liggghts_pp.contacts.csv.txt")


# --------------------------------------------------------------------------- real LIGGGHTS


def test_liggghts_dumps_agree_and_report():
    """LIGGGHTS' wrapped, scaled and unwrapped dumps of one run give one packing."""
    kw = dict(periodic="auto", return_info=True)
    p, info = read_lammps_dump(FIX / "liggghts_pp.dump", **kw)
    assert isinstance(p, PeriodicPacking)
    assert (info["frame"], info["timestep"], info["periodic_axes"]) == (1, 1, ["x", "y", "z"])
    for other in ("liggghts_pp_scaled.dump", "liggghts_pp_unwrapped.dump"):
        q, _ = read_lammps_dump(FIX / other, **kw)
        # the dumps print 6 significant digits: agreement to that, relative to the radius
        np.testing.assert_allclose(np.asarray(q.positions), np.asarray(p.positions), atol=1e-8)
        np.testing.assert_array_equal(np.asarray(q.contacts), np.asarray(p.contacts))
    d = read_lammps_data(FIX / "liggghts_pp.data", periodic=True)
    np.testing.assert_array_equal(np.asarray(d.contacts), np.asarray(p.contacts))


def test_periodic_dump_yields_the_contact_across_the_boundary():
    """Frame 0: atom 3 (x = 9.9995 mm) overlaps atom 1 (x = 0.9 mm) through the x faces of
    the 10 mm box (radii 1 mm); LIGGGHTS flags that contact periodic."""
    per = read_lammps_dump(FIX / "liggghts_pp.dump", frame=0, periodic="auto")
    con, img = np.asarray(per.contacts), np.asarray(per.image)
    k = [i for i, c in enumerate(con.tolist()) if c == [0, 2]]
    assert len(k) == 1 and abs(int(img[k[0], 0])) == 1
    gap = float(np.asarray(per.gaps)[k[0]])  # metres: dx = 0.0009 + 0.01 - 0.0099995
    assert gap == pytest.approx(np.hypot(0.0009005, 0.0002) - 0.002, rel=1e-9)
    assert -gap == pytest.approx(0.00107756, rel=1e-5)  # LIGGGHTS' own delta of that contact
    free = read_lammps_dump(FIX / "liggghts_pp.dump", frame=0)
    assert isinstance(free, Packing)
    assert [0, 2] not in np.asarray(free.contacts).tolist()  # without the images: no contact


def test_triclinic_periodic_contact_through_the_tilted_face(tmp_path):
    tilt = (2.0, 0.0, 0.0)
    pos = np.array([[0.6, 5.0, 5.0], [9.65, 5.0, 5.0], [4.0, 0.3, 5.0], [6.0, 9.85, 5.0]])
    rad = np.full(4, 0.5)
    f = tmp_path / "tri.dump"
    f.write_text(W.lammps_dump(pos, rad, lo=LO, hi=HI, tilt=tilt))
    p = read_lammps_dump(f, periodic="auto")
    cell = np.asarray(p.cell)
    np.testing.assert_array_equal(cell, [[10, 0, 0], [2, 10, 0], [0, 0, 10]])
    con, img = detect_periodic_contacts(pos, rad, cell)
    np.testing.assert_array_equal(np.asarray(p.contacts), con)
    # (0.6, 5) meets (9.65, 5) through a = (10, 0, 0) from its wrapped place x = 10.6 (the
    # tilt moves the cell), and (4, 0.3) meets (6, 9.85) through the tilted face
    assert con.tolist() == [[0, 1], [2, 3]]
    g = tmp_path / "nor.dump"
    g.write_text(W.lammps_dump(pos, rad, lo=LO, hi=HI, tilt=tilt).replace(" radius", " q"))
    with pytest.raises(ParseError, match="radius="):
        read_lammps_dump(g)
    q = read_lammps_dump(g, radius=0.5, periodic="auto")
    np.testing.assert_array_equal(np.asarray(q.contacts), con)


def test_read_dem_reports_source():
    s = read_dem(FIX / "liggghts_pp.dump", frame=0)
    assert s.periodic and s.source["frame"] == 0 and s.source["timestep"] == 0
    assert s.source["periodic_axes"] == ["x", "y", "z"] and not s.contacts_from_file
    t = read_dem(FIX / "liggghts_pp.dump", frame=0, periodic=False)
    assert not t.periodic and t.source["periodic_axes"] == ["x", "y", "z"]
    with pytest.raises(FormatError, match="frame"):
        read_dem(FIX / "liggghts_pp.data", frame=3)


# --------------------------------------------------------------------------- errors


@pytest.mark.parametrize(
    "writer, edit, message, line",
    [
        ("data", lambda t: t.replace("12 atoms", "13 atoms"), "of 13 atom lines", None),
        ("data", lambda t: t.replace(" 2500.0 ", " 2500.0 x ", 1), "fields", 12),
        ("text", lambda t: t + "1 2 3\n", "expected 4 fields", 14),
        ("text", lambda t: t.replace("#format x_y_z_r", "#format x_y_r"), "no \\['z'\\]", None),
        ("mercury", lambda t: t.replace(t.splitlines()[1], "1 2", 1), "14", 2),
        ("mercury", lambda t: "\n".join(t.splitlines()[:-2]) + "\n", "truncated", None),
    ],
)
def test_new_readers_name_file_and_line(tmp_path, writer, edit, message, line):
    pos, rad = _cloud()
    text = {
        "data": lambda: W.lammps_data(pos, rad, lo=LO, hi=HI),
        "text": lambda: W.yade_text(pos, rad),
        "mercury": lambda: W.mercury_data([(0.0, pos, rad, LO, HI)]),
    }[writer]()
    read = {"data": read_lammps_data, "text": read_yade_text, "mercury": read_mercury_data}
    f = tmp_path / "bad.file"
    f.write_text(edit(text))
    with pytest.raises(ParseError, match=message) as err:
        read[writer](f)
    assert str(f) in str(err.value)
    if line is not None:
        assert err.value.line == line
