"""Bad input at every entry point ends in a located jaxgran error or a correct answer.

Fixed cases (issue 10, item 4), one a defect found by the bad-input campaign; the
property-based campaign of the project's own (item 5) is tests/test_bad_input_campaign.py.
"""

from __future__ import annotations

import io
import json
import os
import tracemalloc
import zipfile
from pathlib import Path

import numpy as np
import pytest
from deadline import deadline

import jaxgran
from jaxgran.calibrate import calibrate
from jaxgran.errors import LoadError, OptionError, PackingError, ParseError
from jaxgran.io import load_packing, read_csv, read_lammps_dump, read_yade_text, save_packing
from jaxgran.io._common import MAX_FILE_PARTICLES
from jaxgran.measurements import MAX_GENERATED_PARTICLES, StrainCase, read_measurements
from jaxgran.packing import Packing
from jaxgran.packings import hexagonal_disks
from jaxgran.periodic import PeriodicPacking, hexagonal_lattice, max_image_offset
from jaxgran.sweep import law_grid, sweep_moduli

BOM = b"\xef\xbb\xbf"
POS = [[0.0, 0.0], [1.0, 0.0], [0.5, 0.875], [1.5, 0.875]]
INLINE = {"positions": POS, "radii": [0.5] * 4}
GOOD = {
    "format": "jaxgran-measurements",
    "version": 1,
    "packing": INLINE,
    "cases": [
        {
            "name": "I",
            "stress": {"paper": [1.5] + [0.0] * 11},
            "strain": {"values": [2.25] + [None] * 11},
        }
    ],
}
CSV_HEAD = "case,route,quantity,particle,component,value,std\n"


def _doc(**changes) -> str:
    doc = json.loads(json.dumps(GOOD))
    doc.update(changes)
    return json.dumps(doc)


def _case(**changes) -> str:
    case = dict(GOOD["cases"][0], **changes)
    return _doc(cases=[case])


def _raises_located(fn, path, cls=ParseError, match=None, line=None):
    with pytest.raises(cls, match=match) as err:
        fn()
    assert str(path) in str(err.value)
    if line is not None:
        assert err.value.line == line
    return err.value


# --------------------------------------------------------------------------- measurements


JSON_CASES = [
    (bytes(range(256)), "not UTF-8"),
    ("é".encode("latin-1") + b"{}", "not UTF-8"),
    (b"[" * 100_000, "nested too deeply"),
    (_doc(version="x").encode(), "unsupported version 'x'"),
    (_doc(version=None).encode(), "unsupported version None"),
    (_doc(cases=5).encode(), "'cases' must be a list"),
    (_doc(cases=[5]).encode(), "case 0 must be an object"),
    (_doc(packing=5).encode(), "'packing' must be an object"),
    (_doc(packing={"generate": "random_disks", "radius": 0.5}).encode(), "'n' is missing"),
    (_doc(packing={"generate": "random_disks", "n": "abc", "radius": 0.5}).encode(), "'n' must"),
    (_doc(packing={"generate": "random_disks", "n": 10**7, "radius": 1}).encode(), "at most"),
    (_doc(packing={"generate": "random_disks", "n": 8, "radius": "r"}).encode(), "'radius'"),
    (_doc(packing={"generate": "__import__", "n": 8, "radius": 1}).encode(), "unknown packing"),
    (_doc(packing={**INLINE, "volume": "abc"}).encode(), "volume"),
    (_case(stress={"paper": ["1"] + [0.0] * 11}).encode(), "must hold numbers"),
    (_case(stress={"sigma_xx": "abc"}).encode(), "must be a finite number"),
    (_case(strain={"values": {"eps_xx": "abc"}}).encode(), "must be a finite number"),
    (_case(strain={"values": [2.25] + [None] * 11, "scale": "x"}).encode(), "scale"),
    (_doc().replace("2.25", "1e999").encode(), "out of the float64 range"),
    (_doc().replace("2.25", "NaN").encode(), "NaN is not allowed"),
    (
        _case(
            route="displacement", loads={}, observed={"particles": [1.5], "u": [[0, 0]]}
        ).encode(),
        "must hold integers, got 1.5",
    ),
    (
        _case(
            route="displacement", loads={"forces": [[1.7, 1.0, 0.0]]}, observed={"u": [[0, 0]] * 4}
        ).encode(),
        "must hold integers, got 1.7",
    ),
]


@pytest.mark.parametrize(("content", "message"), JSON_CASES)
def test_measurement_json_errors_name_the_file(tmp_path, content, message):
    f = tmp_path / "m.json"
    f.write_bytes(content)
    with deadline():
        _raises_located(lambda: read_measurements(f), f, match=message)


def test_measurement_generator_limit_is_checked_before_generating(tmp_path):
    f = tmp_path / "m.json"
    f.write_text(_doc(packing={"generate": "random_disks", "n": 10**7, "radius": 1}))
    assert len(f.read_bytes()) < 400
    tracemalloc.start()
    with pytest.raises(ParseError, match=str(MAX_GENERATED_PARTICLES)):
        read_measurements(f)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 10_000_000  # nothing the size of 10^7 particles was allocated


def test_measurement_file_kinds(tmp_path):
    _raises_located(lambda: read_measurements(tmp_path), tmp_path, match="folder")
    missing = tmp_path / "no.json"
    _raises_located(lambda: read_measurements(missing), missing, match="no such file")


CSV_CASES = [
    ("I,strain,stress,,sigma_xx,nan,\nI,strain,strain,,eps_xx,1,\n", 2, "finite"),
    ("I,strain,stress,,sigma_xx,1,\nI,strain,strain,,eps_xx,inf,\n", 3, "finite"),
    ("I,strain,stress,,sigma_xx,1,-inf\nI,strain,strain,,eps_xx,1,\n", 2, "finite"),
    ("I,strain,stress,,sigma_xx,abc,\n", 2, "bad number"),
    ("I,displacement,force,1.5,x,1,\n", 2, "bad number"),
]


@pytest.mark.parametrize(("body", "line", "message"), CSV_CASES)
def test_measurement_csv_errors_name_file_and_line(tmp_path, body, line, message):
    f = tmp_path / "m.csv"
    f.write_text(CSV_HEAD + body)
    _raises_located(lambda: read_measurements(f), f, match=message, line=line)


def test_measurement_csv_binary_and_generator_line(tmp_path):
    f = tmp_path / "b.csv"
    f.write_bytes(CSV_HEAD.encode() + b"I,strain,stress,,sigma_xx,\xe9,\n")
    _raises_located(lambda: read_measurements(f), f, match="UTF-8", line=2)
    g = tmp_path / "g.csv"
    g.write_text("# a comment\n# generate: random_disks radius=0.5\n" + CSV_HEAD)
    _raises_located(lambda: read_measurements(g), g, match="'n' is missing", line=2)


def test_measured_inf_is_refused_through_the_api():
    stress = np.zeros(12)
    stress[0] = 1.0
    strain = np.full(12, np.nan)
    strain[:2] = [1.0, np.inf]
    with pytest.raises(LoadError, match="entries \\[1\\] are infinite"):
        StrainCase(stress=stress, strain=strain)


def test_measurements_with_bom_read_the_values_written(tmp_path):
    f = tmp_path / "m.json"
    f.write_bytes(BOM + _doc().encode())
    m = read_measurements(f)
    assert m.cases[0].strain[0] == 2.25 and m.cases[0].stress[0] == 1.5
    assert m.packing.num_particles == 4
    np.testing.assert_array_equal(np.asarray(m.packing.positions), POS)
    c = tmp_path / "m.csv"
    c.write_bytes(
        BOM
        + (CSV_HEAD + "I,strain,stress,,sigma_xx,1.5,\nI,strain,strain,,eps_yy,-3.75,\n").encode()
    )
    case = read_measurements(c).cases[0]
    assert case.stress[0] == 1.5 and case.strain[3] == -3.75


# --------------------------------------------------------------------------- resources


READERS = [
    ("p.csv", read_csv),
    ("p.json", load_packing),
    ("p.npz", load_packing),
    ("p.dump", read_lammps_dump),
    ("p.txt", read_yade_text),
    ("m.csv", read_measurements),
    ("m.json", read_measurements),
    ("c.npz", PeriodicPacking.load_npz),
]


def _every_reader(path: Path):
    """(link, call) for every file reader, each on a symlink to ``path`` it reads."""
    out = []
    for k, (name, reader) in enumerate(READERS):
        (path.parent / f"r{k}").mkdir()
        link = path.parent / f"r{k}" / name
        link.symlink_to(path)
        out.append((link, lambda reader=reader, link=link: reader(link)))
    return out


@pytest.mark.parametrize("target", ["fifo", "/dev/zero", "/dev/null", "folder"])
def test_non_regular_files_are_refused_by_every_reader(tmp_path, target):
    if target == "fifo":
        src = tmp_path / "pipe"
        os.mkfifo(src)
    elif target == "folder":
        src = tmp_path / "dir"
        src.mkdir()
    else:
        src = tmp_path / "dev"
        src.symlink_to(target)
    for link, call in _every_reader(src):
        with deadline(), pytest.raises(ParseError, match="regular file|folder") as err:
            call()
        assert err.value.path == str(link)


def _npz_with_header(members: dict) -> bytes:
    """A zip of raw .npy members: {name: (header dict, payload bytes)}."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        for name, (header, payload) in members.items():
            raw = io.BytesIO()
            np.lib.format.write_array_header_1_0(raw, header)
            z.writestr(name + ".npy", raw.getvalue() + payload)
    return buf.getvalue()


def _saved_members(p) -> dict:
    buf = io.BytesIO()
    if isinstance(p, PeriodicPacking):
        p._savez(buf)
    else:
        from jaxgran.io.native import FORMAT, VERSION

        np.savez(
            buf,
            format=np.array(FORMAT),
            version=np.array(VERSION),
            contact_point_rule=np.array(p.contact_point_rule),
            gap_tolerance=np.array([0.0]),
            positions=np.asarray(p.positions),
            radii=np.asarray(p.radii),
            contacts=np.asarray(p.contacts),
            contact_points=np.asarray(p.contact_points),
            volume=np.asarray(p.volume),
            origin=np.asarray(p.origin),
        )
    with np.load(io.BytesIO(buf.getvalue())) as z:
        return {k: z[k] for k in z.files}


def _write_npz_streamed(path: Path, members: dict, big: str, big_shape: tuple) -> None:
    """Members as .npy, the ``big`` one of ``big_shape`` zeros, deflated in chunks."""
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
        for k, v in members.items():
            if k == big:
                continue
            b = io.BytesIO()
            np.save(b, v)
            z.writestr(k + ".npy", b.getvalue())
        with z.open(big + ".npy", "w", force_zip64=True) as m:
            np.lib.format.write_array_header_1_0(
                m, {"descr": "<f8", "fortran_order": False, "shape": big_shape}
            )
            chunk = bytes(1 << 22)
            left = int(np.prod(big_shape)) * 8
            while left:
                m.write(chunk[: min(left, len(chunk))])
                left -= min(left, len(chunk))


@pytest.mark.parametrize("kind", ["packing", "periodic"])
def test_npz_bomb_refused_from_the_headers(tmp_path, kind):
    p = hexagonal_disks(3, 3) if kind == "packing" else hexagonal_lattice(2, 2)
    members = _saved_members(p)
    f = tmp_path / "bomb.npz"
    # 160 MB of particle positions that deflate to well under 1 MB
    _write_npz_streamed(f, members, "positions", (MAX_FILE_PARTICLES + 1, 2))
    assert f.stat().st_size < 1_000_000
    load = load_packing if kind == "packing" else PeriodicPacking.load_npz
    tracemalloc.start()
    with pytest.raises(ParseError, match=f"at most {MAX_FILE_PARTICLES}") as err:
        load(f)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert str(f) in str(err.value)
    assert peak < 20_000_000  # far below the 160 MB the member inflates to


@pytest.mark.parametrize("kind", ["packing", "periodic"])
def test_npz_headers_that_lie_or_members_that_are_not_npy(tmp_path, kind):
    p = hexagonal_disks(3, 3) if kind == "packing" else hexagonal_lattice(2, 2)
    load = load_packing if kind == "packing" else PeriodicPacking.load_npz
    members = _saved_members(p)

    def npy(a):
        b = io.BytesIO()
        np.save(b, a)
        return b.getvalue()

    def write(change: dict, drop=()):
        f = tmp_path / "c.npz"
        buf = io.BytesIO()
        with zipfile.ZipFile(buf, "w") as z:
            for k, v in members.items():
                if k in drop:
                    continue
                if k in change:
                    name, data = change[k]
                    z.writestr(name, data)
                else:
                    z.writestr(k + ".npy", npy(v))
        f.write_bytes(buf.getvalue())
        return f

    header = {"descr": "<f8", "fortran_order": False, "shape": (10**8,)}
    raw = io.BytesIO()
    np.lib.format.write_array_header_1_0(raw, header)
    cases = [
        ({"radii": ("radii.npy", raw.getvalue() + bytes(64))}, "declares shape"),
        ({"radii": ("radii", b"1 2 3 4")}, "not .npy members"),
        ({"radii": ("radii.npy", b"this is not an npy file at all")}, "not a .npy array"),
    ]
    for change, message in cases:
        f = write(change)
        with pytest.raises(ParseError, match=message) as err:
            load(f)
        assert str(f) in str(err.value)


# --------------------------------------------------------------------------- periodic files


def test_periodic_files_name_the_file(tmp_path):
    p = hexagonal_lattice(2, 2)
    good = tmp_path / "p.npz"
    p.save_npz(good)
    members = _saved_members(p)
    raw = good.read_bytes()
    files = {
        "missing": (tmp_path / "none.npz", None, "no such file"),
        "csv": (tmp_path / "c.npz", b"1,2,3\n", "not a readable .npz"),
        "random": (
            tmp_path / "r.npz",
            bytes(np.random.default_rng(0).integers(0, 256, 999, np.uint8)),
            "npz",
        ),
        "truncated": (tmp_path / "t.npz", raw[: len(raw) // 2], "not a readable .npz"),
    }
    for f, data, message in files.values():
        if data is not None:
            f.write_bytes(data)
        _raises_located(lambda f=f: PeriodicPacking.load_npz(f), f, match=message)
    for key, change, message, cls in [
        ("cell", None, "missing field", ParseError),
        ("contacts", lambda a: a.astype(float) + 0.5, "must hold integers", ParseError),
        ("image", lambda a: a.astype(float), "must hold integers", ParseError),
        ("radii", lambda a: np.array([object()] * len(a), dtype=object), "pickled", ParseError),
        ("image", lambda a: a * 10**6, "image offsets", ParseError),
        ("radii", lambda a: -a, "radii must be positive", PackingError),
    ]:
        m = dict(members)
        if change is None:
            del m[key]
        else:
            m[key] = change(m[key])
        f = tmp_path / "bad.npz"
        with open(f, "wb") as fh:
            np.savez(fh, **m)
        _raises_located(lambda f=f: PeriodicPacking.load_npz(f), f, cls=cls, match=message)
    # a good file still reads back exactly
    q = PeriodicPacking.load_npz(good)
    for k in ("positions", "radii", "cell", "contacts", "image", "contact_points"):
        np.testing.assert_array_equal(np.asarray(getattr(q, k)), np.asarray(getattr(p, k)))


def test_max_image_offset_admits_every_lattice_contact():
    for p in (hexagonal_lattice(1, 1, primitive=True), hexagonal_lattice(3, 2)):
        bound = max_image_offset(p.positions, p.radii, p.cell)
        assert (np.abs(np.asarray(p.image)) <= bound).all()
        assert (bound < 10).all()


# --------------------------------------------------------------------------- parsing details


def test_bom_accepted_by_csv_json_and_lammps(tmp_path):
    c = tmp_path / "p.csv"
    c.write_bytes(BOM + b"x,y,r\n0,0,1\n2,0,1\n0,2.5,1.25\n")
    p = read_csv(c)
    np.testing.assert_array_equal(np.asarray(p.positions), [[0, 0], [2, 0], [0, 2.5]])
    np.testing.assert_array_equal(np.asarray(p.radii), [1, 1, 1.25])
    q = hexagonal_disks(2, 2)
    save_packing(q, tmp_path / "q.json")
    j = tmp_path / "b.json"
    j.write_bytes(BOM + (tmp_path / "q.json").read_bytes())
    np.testing.assert_array_equal(np.asarray(load_packing(j).positions), np.asarray(q.positions))
    d = tmp_path / "d.dump"
    d.write_bytes(
        BOM + b"ITEM: TIMESTEP\n7\nITEM: NUMBER OF ATOMS\n2\nITEM: BOX BOUNDS pp pp pp\n"
        b"0 5\n0 5\n0 5\nITEM: ATOMS id type x y z radius\n2 1 2 1 1 0.5\n1 1 1 1 1 0.5\n"
    )
    r, info = read_lammps_dump(d, return_info=True)
    assert info["timestep"] == 7
    np.testing.assert_array_equal(np.asarray(r.positions), [[1, 1, 1], [2, 1, 1]])


@pytest.mark.parametrize("column", ["id", "type"])
def test_lammps_integers_beyond_int64(tmp_path, column):
    big = "9" * 25
    row = f"{big} 1" if column == "id" else f"1 {big}"
    d = tmp_path / "d.dump"
    d.write_text(
        "ITEM: TIMESTEP\n0\nITEM: NUMBER OF ATOMS\n2\nITEM: BOX BOUNDS pp pp pp\n0 5\n0 5\n0 5\n"
        f"ITEM: ATOMS id type x y z radius\n{row} 1 1 1 0.5\n2 1 2 1 1 0.5\n"
    )
    _raises_located(lambda: read_lammps_dump(d), d, match=f"{column} .* within int64", line=10)


def test_csv_flags_beyond_int64_and_metadata_line(tmp_path):
    f = tmp_path / "p.csv"
    f.write_text("x,y,r,flags\n0,0,1,7\n2,0,1,1e30\n0,2,1,0\n")
    _raises_located(lambda: read_csv(f), f, match="within int64", line=3)
    for meta in ('{"volume": "a"}', '{"origin": [1]}', '{"contact_point_rule": "x"}'):
        g = tmp_path / "m.csv"
        g.write_text(f"# jaxgran: {meta}\nx,y,r\n0,0,1\n2,0,1\n0,2,1\n")
        _raises_located(lambda g=g: read_csv(g), g, match="metadata", line=1)
    f.write_text("x,y,r,flags\n0,0,1,7\n2,0,1,-3\n0,2,1,0\n")
    assert read_csv(f, return_info=True)[1]["flags"].tolist() == [7, -3, 0]


def test_load_packing_validates_like_read_csv(tmp_path):
    p = hexagonal_disks(2, 2)
    members = _saved_members(p)
    for change, message in [
        ({"positions": np.zeros((4, 2)), "contacts": np.zeros((0, 2), np.int64)}, "duplicate"),
        (
            {
                "positions": np.zeros((0, 2)),
                "radii": np.zeros(0),
                "contacts": np.zeros((0, 2), np.int64),
                "contact_points": np.zeros((0, 2)),
            },
            "no particles",
        ),
    ]:
        m = {**members, **change}
        if "contacts" in change and "contact_points" not in change:
            m["contact_points"] = np.zeros((0, 2))
        m["radii"] = np.asarray(m["radii"])[: len(m["positions"])]
        f = tmp_path / "x.npz"
        np.savez(f, **m)
        _raises_located(lambda f=f: load_packing(f), f, match=message)
        doc = {k: np.asarray(v).tolist() for k, v in m.items()}
        doc["gap_tolerance"] = 0.0
        g = tmp_path / "x.json"
        g.write_text(json.dumps(doc))
        # JSON cannot write a (0, 2) array: an empty one fails on its shape, also located
        _raises_located(lambda g=g: load_packing(g), g, match=message if len(m["radii"]) else None)
        c = tmp_path / "x.csv"
        rows = "".join(
            f"{x},{y},{r}\n" for (x, y), r in zip(m["positions"], m["radii"], strict=True)
        )
        c.write_text("x,y,r\n" + rows)
        _raises_located(lambda c=c: read_csv(c), c)


def test_api_index_and_number_options():
    p = hexagonal_disks(2, 2)
    law = jaxgran.LinearContactLaw(1000.0, 100.0, 10.0)
    with pytest.raises(LoadError, match="particle index.*got 1.7"):
        jaxgran.solve_discrete(p, law, forces={1.7: [1.0, 0.0]}, fixed=[0])
    with pytest.raises(LoadError, match="must be a number, got 'abc'"):
        jaxgran.solve_discrete(p, law, prescribed={(1, 0): "abc"}, fixed=[0])
    with pytest.raises(PackingError, match="volume must be a positive number, got 'abc'"):
        Packing.from_arrays(np.asarray(POS), 0.5, volume="abc")
    with pytest.raises(PackingError, match="volume"):
        Packing.from_arrays(np.asarray(POS), 0.5, volume=float("nan"))


def test_reader_volume_options(tmp_path):
    c = tmp_path / "p.csv"
    c.write_text("x,y,r\n0,0,1\n2,0,1\n0,2,1\n")
    d = tmp_path / "d.dump"
    d.write_text(
        "ITEM: TIMESTEP\n0\nITEM: NUMBER OF ATOMS\n2\nITEM: BOX BOUNDS pp pp pp\n0 5\n0 5\n0 5\n"
        "ITEM: ATOMS id type x y z radius\n1 1 1 1 1 0.5\n2 1 2 1 1 0.5\n"
    )
    for bad in ("abc", [1.0, 2.0], np.array([1.0, 2.0]), -1.0):
        _raises_located(lambda bad=bad: read_csv(c, volume=bad), c, match="volume")
        if not isinstance(bad, str):
            _raises_located(lambda bad=bad: read_lammps_dump(d, volume=bad), d, match="volume")
    assert float(read_csv(c, volume=2.5).volume) == 2.5
    assert float(read_lammps_dump(d, volume=2.5).volume) == 2.5
    assert float(read_lammps_dump(d).volume) == 125.0


# --------------------------------------------------------------------------- stress and [C]


@pytest.fixture(scope="module")
def hexa():
    p = hexagonal_disks(4, 4)
    law = jaxgran.LinearContactLaw(1000.0, 100.0, 100.0)
    return p, law, np.asarray(jaxgran.constitutive_matrix(p, law))


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_stress_is_refused(hexa, bad):
    p, law, C = hexa
    s = np.zeros(12)
    s[0] = 1.0
    s[4] = bad
    with pytest.raises(LoadError, match="NaN or infinite.*eps_xxx"):
        jaxgran.solve_continuum(p, law, s)
    with pytest.raises(LoadError, match="NaN or infinite"):
        jaxgran.solve_continuum(p, law, s, C=C)
    with pytest.raises(LoadError, match="NaN or infinite"):
        jaxgran.loads_for_stress(p, s, moments=True)
    with pytest.raises(LoadError, match="NaN or infinite"):
        jaxgran.loads_for_stress(p, s, moments=True, vector="paper")


def test_stress_mappings_with_strings(hexa):
    p, _, _ = hexa
    table = {lab: 0.0 for lab in jaxgran.conventions.stress_labels(2)}
    for bad in ("abc", "1", None, True):
        with pytest.raises(LoadError, match="sigma_xy must be a number"):
            jaxgran.loads_for_stress(p, {**table, "sigma_xy": bad}, moments=True)
    with pytest.raises(LoadError, match="must be numbers"):
        jaxgran.loads_for_stress(p, ["a"] * 12, moments=True, vector="paper")
    loads = jaxgran.loads_for_stress(p, {**table, "sigma_xx": 2.0}, moments=True)
    achieved = jaxgran.stress_from_loads(p, loads.forces, loads.moments)
    assert float(achieved.sigma[0, 0]) == pytest.approx(2.0, rel=1e-9)


def test_user_C_must_be_a_stiffness_matrix(hexa):
    p, law, C = hexa
    s = np.zeros(12)
    s[0] = 1.0
    big = np.abs(C).max()
    good = jaxgran.solve_continuum(p, law, s, C=C)
    np.testing.assert_allclose(C @ np.asarray(good.strain), s, atol=1e-9 * np.abs(s).max())
    asym = C.copy()
    asym[0, 1] += 1e-3 * big
    with pytest.raises(OptionError, match="not symmetric"):
        jaxgran.solve_continuum(p, law, s, C=asym)
    # indefinite with a positive diagonal (the eigenvalue test): a Jacobi-scaled 2 x 2 minor
    # [[1, 1.5], [1.5, 1]] has the eigenvalue -0.5
    sc = np.sqrt(np.diag(C))
    indef = C.copy()
    indef[0, 3] = indef[3, 0] = 1.5 * sc[0] * sc[3]
    assert (np.diag(indef) > 0).all()
    with pytest.raises(OptionError, match="eigenvalues range"):
        jaxgran.solve_continuum(p, law, s, C=indef)
    neg = C.copy()
    neg[0, 0] = -C[0, 0]
    with pytest.raises(OptionError, match="indefinite"):
        jaxgran.solve_continuum(p, law, s, C=neg)
    # the same checks pass a rescaled matrix: nothing absolute
    scaled = jaxgran.solve_continuum(p, law, s * 1e-30, C=C * 1e-30)
    np.testing.assert_allclose(np.asarray(scaled.strain), np.asarray(good.strain), rtol=1e-9)
    for bad in (np.nan, 0.0, -1.0, 1.0, "x"):
        with pytest.raises(OptionError, match="rtol"):
            jaxgran.solve_continuum(p, law, s, rtol=bad)


# --------------------------------------------------------------------------- sweep, calibrate


def test_sweep_constants_and_undefined_moduli():
    for values in ({"kn": 0.0}, {"kn": [1.0, np.nan]}, {"G": -1.0}, {"ks": "a"}):
        with pytest.raises(OptionError):
            law_grid(**values)
    line = Packing.from_arrays(np.c_[np.arange(5.0), np.zeros(5)], 0.5, volume=5.0)
    mod = sweep_moduli(line, law_grid(kn=1000.0, ks_over_kn=[0.1, 0.5], G=10.0))
    assert not mod["defined"].any()
    assert np.isnan(mod["relaxed_bulk"]).all()
    sq = hexagonal_disks(3, 3)
    mod = sweep_moduli(sq, law_grid(kn=1000.0, ks_over_kn=[0.1, 0.5], G=10.0))
    assert mod["defined"].all() and np.isfinite(mod["relaxed_bulk"]).all()


def test_sweep_cli_writes_valid_json_for_undefined_moduli(tmp_path):
    from jaxgran.cli import main

    line = Packing.from_arrays(np.c_[np.arange(5.0), np.zeros(5)], 0.5, volume=5.0)
    save_packing(line, tmp_path / "line.npz")
    out = tmp_path / "out"
    rc = main(
        ["sweep", "--packing", str(tmp_path / "line.npz"), "--ks-over-kn", "0.5", "--G", "10"]
        + ["--out", str(out), "--no-plot", "--quiet"]
    )
    assert rc == 0
    doc = json.loads(
        (out / "sweep.json").read_text(), parse_constant=lambda c: pytest.fail(f"bare {c}")
    )
    col = doc["columns"].index("relaxed_bulk")
    assert doc["rows"][0][col] is None and doc["undefined"]["relaxed_bulk"] == 1
    bulk = sweep_moduli(line, law_grid(kn=1000.0, ks_over_kn=0.5, G=10.0))["bulk"][0]
    assert doc["rows"][0][doc["columns"].index("bulk")] == pytest.approx(bulk, rel=1e-12)
    bad = ["sweep", "--packing", str(tmp_path / "line.npz"), "--kn", "0", "--quiet"]
    assert main([*bad, "--out", str(tmp_path / "o2")]) == 2
    assert not (tmp_path / "o2").exists()


def test_calibrate_options_are_checked(hexa):
    p, law, _ = hexa
    s = np.zeros(12)
    s[0] = 1.0
    e = np.full(12, np.nan)
    e[:4] = np.asarray(jaxgran.solve_continuum(p, law, s).strain)[:4]
    case = StrainCase(stress=s, strain=e)
    for kw, message in [
        ({"optimizer": "bogus"}, "optimizer"),
        ({"optimizer": 3}, "optimizer"),
        ({"params": ("kn", "ks"), "fixed": {"G": np.nan}}, "fixed\\['G'\\]"),
        ({"prior": {"G": (-1.0, 1.0)}}, "median"),
        ({"prior": {"G": (1.0, np.nan)}}, "log_std"),
        ({"init": {"kn": 0.0}}, "init\\['kn'\\]"),
        ({"init": {"kn": np.inf}}, "init\\['kn'\\]"),
        ({"smoothness": np.nan}, "smoothness"),
        ({"steps": -1}, "steps"),
        ({"xtol": 0.0}, "xtol"),
    ]:
        with pytest.raises(OptionError, match=message):
            calibrate(p, [case], **kw)


def test_calibrate_command_line_values():
    from jaxgran.cli.calibrate import parse_assign

    assert parse_assign("G=2.5,kn=1e3") == {"G": 2.5, "kn": 1000.0}
    assert parse_assign("G=1:0.25", pair=True) == {"G": (1.0, 0.25)}
    for text, pair in (("G=abc", False), ("G=1:abc", True), ("G", False)):
        with pytest.raises(OptionError, match="G"):
            parse_assign(text, pair=pair)


def test_calibrate_reports_a_constant_that_runs_off(hexa):
    p, law, _ = hexa
    s = np.zeros(12)
    s[0], s[10] = 1.0, 0.3
    e = np.asarray(jaxgran.solve_continuum(p, law, s).strain).copy()
    e[4:10] = np.nan
    e[10:] = 0.0  # no curvature under a couple stress: only G -> infinity fits
    r = calibrate(p, [StrainCase(stress=s, strain=e, name="c")])
    assert r.diverged == ("G",)
    assert not r.converged and "diverged" in r.message
    assert "G" in r.poorly_determined and r.reasons["G"].startswith("diverged")
    assert r.estimates["kn"] == pytest.approx(1000.0, rel=1e-6)
    assert r.to_dict()["diverged"] == ["G"]
