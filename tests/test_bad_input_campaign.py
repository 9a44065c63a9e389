"""The bad-input campaign of the project's own (issue 10, item 5), property-based.

For every file reader and the public input functions, hypothesis writes a valid input (a
random packing, measurement set or periodic cell), optionally varies it harmlessly (a
UTF-8 BOM, CRLF line ends, blank and comment lines) or corrupts it (truncation, a token
replaced by a bad one, inserted bytes, flipped bytes). The outcome must be one of:

* a :class:`~jaxgran.errors.JaxgranError` whose message names the file (readers) or the
  offending entry (functions);
* a correct answer: for a harmless variation, exactly the values written; for a
  corruption that still parses, a valid object (finite values, positive radii, contacts in
  range) — never a raw exception, a NaN, or a hang (each example runs under a deadline).

Bounded for CI: ``max_examples`` per test, ``derandomize=True``, ``deadline=None`` (the
per-example alarm below bounds a hang instead). CAMPAIGN_CASES is the total it runs.
"""

from __future__ import annotations

import io
import json
import tempfile
from pathlib import Path

import numpy as np
import pytest
from deadline import deadline
from fixtures import dem_formats as W
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import jaxgran
from jaxgran.errors import JaxgranError, LoadError, OptionError
from jaxgran.io import (
    load_packing,
    read_csv,
    read_dem,
    read_lammps_data,
    read_lammps_dump,
    read_mercury_data,
    read_yade_text,
    read_yade_vtk,
    save_packing,
    write_csv,
)
from jaxgran.measurements import StrainCase, read_measurements, write_measurements
from jaxgran.packing import Packing
from jaxgran.periodic import PeriodicPacking, hexagonal_lattice
from jaxgran.sweep import law_grid

EXAMPLES = {
    "reader": 40,
    "periodic": 30,
    "measurements": 30,
    "stress": 25,
    "options": 25,
    "cli": 20,
    "loads": 20,
    "dem": 10,
    "contacts": 8,
}
READER_KINDS = ("csv", "json", "npz", "lammps", "yade")
DEM_KINDS = ("lammps-data", "yade-textext", "spherepack", "mercury", "vtk", "periodic-dump")
CONTACT_KINDS = ("lammps-local", "yade-contacts", "mercury-fstat")
CAMPAIGN_CASES = (
    EXAMPLES["reader"] * len(READER_KINDS)
    + EXAMPLES["dem"] * len(DEM_KINDS)
    + EXAMPLES["contacts"] * len(CONTACT_KINDS)
    + sum(v for k, v in EXAMPLES.items() if k not in ("reader", "dem", "contacts"))
)


def _settings(n: int):
    return settings(
        max_examples=n,
        deadline=None,
        derandomize=True,
        suppress_health_check=[
            HealthCheck.too_slow,
            HealthCheck.data_too_large,
            HealthCheck.function_scoped_fixture,
        ],
    )


BAD_TOKENS = [
    "nan", "inf", "-inf", "1e999", "-1e999", "abc", "", "-1", "0", "1.5", "1e30", "9" * 25,
    "-" + "9" * 25, "[", "{", "null", "NaN", "Infinity", "\x00", "\xe9", "\ufeff", ",", "'",
    '"', "1,2", "0x10", "1_0",
]  # fmt: skip

# --------------------------------------------------------------------------- inputs


@st.composite
def packings(draw, dims=(2, 3)):
    """A valid packing: jittered grid points (never coincident), radii below half the gap."""
    d = draw(st.sampled_from(dims))
    n = draw(st.integers(2, 9))
    scale = draw(st.sampled_from([1e-6, 1.0, 3.5, 1e4]))
    cells = draw(st.lists(st.tuples(*[st.integers(0, 3)] * d), min_size=n, max_size=n, unique=True))
    jitter = draw(
        st.lists(st.tuples(*[st.floats(-0.2, 0.2, allow_nan=False)] * d), min_size=n, max_size=n)
    )
    radii = draw(st.lists(st.floats(0.1, 0.5), min_size=n, max_size=n))
    pos = (np.asarray(cells, float) + np.asarray(jitter)) * scale
    return Packing.from_arrays(pos, np.asarray(radii) * scale, volume=100.0 * scale**d)


HARMLESS = st.sampled_from(["none", "bom", "crlf", "blank", "comment"])
CORRUPTION = st.one_of(
    st.tuples(st.just("truncate"), st.floats(0, 1)),
    st.tuples(st.just("token"), st.floats(0, 1), st.sampled_from(BAD_TOKENS)),
    st.tuples(st.just("insert"), st.floats(0, 1), st.binary(min_size=1, max_size=6)),
    st.tuples(st.just("flip"), st.floats(0, 1), st.integers(1, 255)),
)


def _harmless(raw: bytes, how: str, comment: bytes = b"#") -> bytes:
    if how == "bom":
        return b"\xef\xbb\xbf" + raw
    if how == "crlf":
        return raw.replace(b"\n", b"\r\n")
    if how == "blank":
        return raw + b"\n\n"
    if how == "comment" and comment:
        return raw + comment + b" a trailing comment\n"
    return raw


def _corrupt(raw: bytes, op: tuple) -> bytes:
    kind, where = op[0], op[1]
    k = int(where * len(raw))
    if kind == "truncate":
        return raw[:k]
    if kind == "insert":
        return raw[:k] + op[2] + raw[k:]
    if kind == "flip":
        k = min(k, len(raw) - 1)
        return raw[:k] + bytes([raw[k] ^ op[2]]) + raw[k + 1 :]
    # replace one token (a run of characters between separators) by a bad one
    text = raw.decode("utf-8", "surrogateescape")
    starts = [
        i
        for i in range(len(text))
        if text[i] not in ", \n\t" and (i == 0 or text[i - 1] in ", \n\t")
    ]
    if not starts:
        return raw
    s = starts[min(int(where * len(starts)), len(starts) - 1)]
    e = s
    while e < len(text) and text[e] not in ", \n\t":
        e += 1
    return (text[:s] + op[2] + text[e:]).encode("utf-8", "surrogateescape")


# --------------------------------------------------------------------------- outcomes


def _valid_packing(p) -> None:
    """What every packing a reader returns satisfies."""
    pos, rad = np.asarray(p.positions), np.asarray(p.radii)
    assert pos.ndim == 2 and pos.shape[1] in (2, 3) and len(pos) >= 1
    assert np.isfinite(pos).all() and (rad > 0).all() and np.isfinite(rad).all()
    con = np.asarray(p.contacts)
    assert ((con >= 0) & (con < len(pos))).all()
    assert np.isfinite(np.asarray(p.contact_points)).all()
    assert np.isfinite(float(p.volume)) and float(p.volume) > 0


def _outcome(call, path: Path):
    """The reader's result, or None after a located JaxgranError; anything else fails."""
    with deadline():
        try:
            return call()
        except JaxgranError as exc:
            assert str(path) in str(exc), f"{type(exc).__name__} does not name the file: {exc}"
            return None


def _write_reader_file(p: Packing, kind: str, folder: Path) -> tuple[Path, bytes, bytes]:
    """(path, bytes, comment marker) of ``p`` written in format ``kind``."""
    pos, rad = np.asarray(p.positions).tolist(), np.asarray(p.radii).tolist()
    if kind == "csv":
        f = folder / "p.csv"
        write_csv(p, f)
        return f, f.read_bytes(), b"#"
    if kind in ("json", "npz"):
        f = folder / f"p.{kind}"
        save_packing(p, f)
        return f, f.read_bytes(), b""
    if kind == "lammps":
        z = [x[2] if len(x) == 3 else 0.0 for x in pos]
        ids = list(range(1, len(pos) + 1))  # particle i has id i + 1; rows are shuffled
        order = np.random.default_rng(len(pos)).permutation(len(pos)).tolist()
        rows = "".join(
            f"{ids[i]} 1 {pos[i][0]!r} {pos[i][1]!r} {z[i]!r} {rad[i]!r}\n" for i in order
        )
        lo = float(np.min(pos) - 10 * max(rad))
        hi = float(np.max(pos) + 10 * max(rad))
        text = (
            f"ITEM: TIMESTEP\n0\nITEM: NUMBER OF ATOMS\n{len(pos)}\n"
            f"ITEM: BOX BOUNDS pp pp pp\n{lo!r} {hi!r}\n{lo!r} {hi!r}\n{lo!r} {hi!r}\n"
            f"ITEM: ATOMS id type x y z radius\n{rows}"
        )
        f = folder / "p.dump"
        f.write_text(text)
        return f, text.encode(), b""
    z = [x[2] if len(x) == 3 else 0.0 for x in pos]
    text = "#format x_y_z_r\n" + "".join(
        f"{pos[i][0]!r} {pos[i][1]!r} {z[i]!r} {rad[i]!r}\n" for i in range(len(pos))
    )
    f = folder / "p.txt"
    f.write_text(text)
    return f, text.encode(), b"#"


def _reader(kind: str, d: int):
    return {
        "csv": read_csv,
        "json": load_packing,
        "npz": load_packing,
        "lammps": (lambda f: read_lammps_dump(f, dim=d)),
        "yade": (lambda f: read_yade_text(f, dim=d, volume=1.0)),
    }[kind]


@pytest.mark.parametrize("kind", READER_KINDS)
@_settings(EXAMPLES["reader"])
@given(p=packings(), harmless=HARMLESS, corruption=st.none() | CORRUPTION)
def test_readers_answer_correctly_or_locate_the_error(kind, p, harmless, corruption):
    d = p.dim
    with tempfile.TemporaryDirectory() as tmp:
        f, raw, comment = _write_reader_file(p, kind, Path(tmp))
        binary = kind == "npz"
        if not binary:
            raw = _harmless(raw, harmless, comment)
        if corruption is not None:
            raw = _corrupt(raw, corruption)
        f.write_bytes(raw)
        q = _outcome(lambda: _reader(kind, d)(f), f)
    if corruption is None:
        assert q is not None, "a valid file was refused"
        np.testing.assert_array_equal(np.asarray(q.positions), np.asarray(p.positions))
        np.testing.assert_array_equal(np.asarray(q.radii), np.asarray(p.radii))
        if kind in ("csv", "json", "npz"):
            assert float(q.volume) == float(p.volume)
            np.testing.assert_array_equal(np.asarray(q.contacts), np.asarray(p.contacts))
    elif q is not None:
        _valid_packing(q)


# --------------------------------------------------------------------------- DEM files


def _box(pos, rad):
    lo = float(np.min(pos) - 10 * max(rad))
    hi = float(np.max(pos) + 10 * max(rad))
    return [lo] * 3, [hi] * 3


def _write_dem_file(p: Packing, kind: str, folder: Path) -> tuple[Path, bytes, bytes, bool]:
    """(path, bytes, comment marker, binary) of ``p`` in the DEM layout ``kind``."""
    pos, rad = np.asarray(p.positions), np.asarray(p.radii)
    lo, hi = _box(pos, rad)
    f = folder / {"vtk": "p.vtu", "mercury": "p.data"}.get(kind, "p.txt")
    if kind == "vtk":
        W.yade_vtk(f, pos, rad)
        return f, f.read_bytes(), b"", True
    text, comment = {
        "lammps-data": lambda: (W.lammps_data(pos, rad, lo=lo, hi=hi), b"#"),
        "yade-textext": lambda: (W.yade_text(pos, rad, fmt="id_x_y_z_r_attrs", attrs=2), b"#"),
        "spherepack": lambda: (W.spherepack(pos, rad), b"#"),
        "mercury": lambda: (
            W.mercury_data([(0.5, pos, rad, lo[: p.dim], hi[: p.dim])]),
            b"",
        ),
        "periodic-dump": lambda: (W.lammps_dump(pos, rad, lo=lo, hi=hi), b""),
    }[kind]()
    f.write_text(text)
    return f, text.encode(), comment, False


def _dem_reader(kind: str, d: int):
    return {
        "lammps-data": lambda f: read_lammps_data(f, dim=d),
        "yade-textext": lambda f: read_yade_text(f, dim=d, volume=1.0),
        "spherepack": lambda f: read_yade_text(f, dim=d, volume=1.0),
        "mercury": lambda f: read_mercury_data(f),
        "vtk": lambda f: read_yade_vtk(f, dim=d, volume=1.0),
        "periodic-dump": lambda f: read_lammps_dump(f, dim=d, periodic=True),
    }[kind]


@pytest.mark.parametrize("kind", DEM_KINDS)
@_settings(EXAMPLES["dem"])
@given(p=packings(), harmless=HARMLESS, corruption=st.none() | CORRUPTION)
def test_dem_readers_answer_correctly_or_locate_the_error(kind, p, harmless, corruption):
    with tempfile.TemporaryDirectory() as tmp:
        f, raw, comment, binary = _write_dem_file(p, kind, Path(tmp))
        if not binary:
            raw = _harmless(raw, harmless, comment)
        if corruption is not None:
            raw = _corrupt(raw, corruption)
        f.write_bytes(raw)
        q = _outcome(lambda: _dem_reader(kind, p.dim)(f), f)
    if corruption is None:
        assert q is not None, "a valid file was refused"
        np.testing.assert_array_equal(np.asarray(q.positions), np.asarray(p.positions))
        np.testing.assert_array_equal(np.asarray(q.radii), np.asarray(p.radii))
    elif q is not None:
        _valid_packing(q)


def _contact_rows(p: Packing):
    """Contacts of ``p`` as written by each code, and the force on a jaxgran reads back."""
    con = np.asarray(p.contacts)
    cp = np.asarray(p.contact_points)
    n = np.asarray(p.normals)
    pad = (lambda v: v) if p.dim == 3 else (lambda v: np.column_stack([v, np.zeros(len(v))]))
    cp3, n3 = pad(cp), pad(n)
    f_on_a = -2.0 * n3  # compressive, magnitude 2
    return con, cp3, n3, f_on_a


def _write_contact_file(p: Packing, kind: str, folder: Path):
    con, cp, n, f = _contact_rows(p)
    if kind == "lammps-local":
        names = "id1 id2 fx fy fz delta cpx cpy cpz"
        rows = [
            " ".join([str(a + 1), str(b + 1)] + [repr(float(v)) for v in (*f[k], 0.01, *cp[k])])
            for k, (a, b) in enumerate(con)
        ]
        head = ["ITEM: TIMESTEP", "0", "ITEM: NUMBER OF ENTRIES", str(len(con))]
        head += ["ITEM: BOX BOUNDS pp pp pp", "0 1", "0 1", "0 1", "ITEM: ENTRIES " + names]
        text, comment = "\n".join(head + rows) + "\n", b""
    elif kind == "yade-contacts":  # YADE's normalForce on id2 = -force on id1
        rows = [
            (a, b, *n[k], *cp[k], *(-f[k]), 0, 0, 0, 1.0, 0.5, 0.1, 0.1)
            for k, (a, b) in enumerate(con)
        ]
        text, comment = W.yade_contacts(rows), b"#"
    else:  # MercuryDPM: i = b, j = a, normal from j to i = n; force on i = 2 n = -f on a
        rows = [
            (b, a, *cp[k], 0.01, 0.0, 2.0, 0.0, *n[k], 0, 0, 1.0) for k, (a, b) in enumerate(con)
        ]
        text, comment = W.mercury_fstat(0.5, rows), b"#"
    g = folder / "contacts.txt"
    g.write_text(text)
    return g, text.encode(), comment, f


@pytest.mark.parametrize("kind", CONTACT_KINDS)
@_settings(EXAMPLES["contacts"])
@given(p=packings(), harmless=HARMLESS, corruption=st.none() | CORRUPTION)
def test_contact_files_answer_correctly_or_locate_the_error(kind, p, harmless, corruption):
    with tempfile.TemporaryDirectory() as tmp:
        particles = {
            "lammps-local": "periodic-dump",
            "yade-contacts": "yade-textext",
            "mercury-fstat": "mercury",
        }[kind]
        pf = _write_dem_file(p, particles, Path(tmp))[0]
        g, raw, comment, f_on_a = _write_contact_file(p, kind, Path(tmp))
        raw = _harmless(raw, harmless, comment)
        if corruption is not None:
            raw = _corrupt(raw, corruption)
        g.write_bytes(raw)
        q = _outcome(lambda: read_dem(pf, contacts=g, dim=p.dim), g)
    if corruption is None:
        assert q is not None, "a valid contact file was refused"
        np.testing.assert_array_equal(np.asarray(q.packing.contacts), np.asarray(p.contacts))
        np.testing.assert_allclose(q.force, f_on_a[:, : p.dim], rtol=1e-15, atol=0)
    elif q is not None:
        _valid_packing(q.packing)
        if q.force is not None:  # None: a cut header names no force columns
            assert np.isfinite(q.force).all() and len(q.force) == q.packing.num_contacts


# --------------------------------------------------------------------------- periodic


@_settings(EXAMPLES["periodic"])
@given(
    nx=st.integers(1, 3),
    ny=st.integers(1, 3),
    radius=st.sampled_from([1e-3, 0.5, 7.0]),
    corruption=st.none() | CORRUPTION,
    member=st.none() | st.sampled_from(["contacts", "image", "radii", "cell", "positions"]),
)
def test_periodic_files_answer_correctly_or_locate_the_error(nx, ny, radius, corruption, member):
    p = hexagonal_lattice(nx, ny, radius)
    with tempfile.TemporaryDirectory() as tmp:
        f = Path(tmp) / "c.npz"
        buf = io.BytesIO()
        p._savez(buf)
        raw = buf.getvalue()
        if member is not None:  # rewrite one member with a crafted value
            with np.load(io.BytesIO(raw)) as z:
                fields = {k: z[k] for k in z.files}
            a = fields[member]
            fields[member] = {
                "contacts": lambda: a.astype(float) + 0.25,
                "image": lambda: a * 10**7,
                "radii": lambda: np.where(np.arange(len(a)) == 0, np.nan, a),
                "cell": lambda: np.zeros_like(a),
                "positions": lambda: a[:, :1],
            }[member]()
            buf = io.BytesIO()
            np.savez(buf, **fields)
            raw = buf.getvalue()
        if corruption is not None:
            raw = _corrupt(raw, corruption)
        f.write_bytes(raw)
        q = _outcome(lambda: PeriodicPacking.load_npz(f), f)
    if corruption is None and member is None:
        assert q is not None
        for k in ("positions", "radii", "cell", "contacts", "image", "contact_points"):
            np.testing.assert_array_equal(np.asarray(getattr(q, k)), np.asarray(getattr(p, k)))
    elif member is not None and corruption is None:
        assert q is None, f"a crafted {member} was accepted"
    elif q is not None:
        assert np.isfinite(np.asarray(q.positions)).all() and (np.asarray(q.radii) > 0).all()


# --------------------------------------------------------------------------- measurements

INLINE = {
    "positions": [[0.0, 0.0], [1.0, 0.0], [0.5, 0.875], [1.5, 0.875]],
    "radii": [0.5] * 4,
}
finite = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)


@_settings(EXAMPLES["measurements"])
@given(
    stress=st.lists(finite, min_size=12, max_size=12),
    strain=st.lists(st.none() | finite, min_size=12, max_size=12).filter(
        lambda v: any(x is not None for x in v)
    ),
    fmt=st.sampled_from(["json", "csv"]),
    harmless=HARMLESS,
    corruption=st.none() | CORRUPTION,
)
def test_measurement_files_answer_correctly_or_locate_the_error(
    stress, strain, fmt, harmless, corruption
):
    s = np.asarray(stress)
    e = np.asarray([np.nan if x is None else x for x in strain])
    case = StrainCase(stress=s, strain=e, name="I")
    with tempfile.TemporaryDirectory() as tmp:
        f = Path(tmp) / f"m.{fmt}"
        if fmt == "json":
            write_measurements([case], f, packing_source=INLINE)
            raw = _harmless(f.read_bytes(), harmless, b"")
        else:
            from jaxgran.conventions import strain_labels

            labels = strain_labels(2)
            rows = [
                f"I,strain,strain,,{labels[i]},{float(e[i])!r}," for i in range(12) if e[i] == e[i]
            ]
            raw = (
                "case,route,quantity,particle,component,value,std\n"
                + "\n".join(f"I,strain,stress,,{lab},{float(v)!r}," for lab, v in _paper_rows(s))
                + "\n"
                + "\n".join(rows)
                + "\n"
            ).encode()
            raw = _harmless(raw, harmless)
        if corruption is not None:
            raw = _corrupt(raw, corruption)
        f.write_bytes(raw)
        m = _outcome(lambda: read_measurements(f), f)
    if corruption is None:
        assert m is not None
        got = m.cases[0]
        np.testing.assert_allclose(got.stress, s, rtol=1e-15, atol=0)
        np.testing.assert_array_equal(got.strain, e)
    elif m is not None:
        for c in m.cases:
            for fld in ("stress", "strain", "std", "weight"):
                v = getattr(c, fld, None)
                if v is not None:
                    assert not np.isinf(np.asarray(v)).any()
            assert np.isfinite(np.asarray(c.stress)).all()


def _paper_rows(conj: np.ndarray):
    """(paper label, paper value) rows whose conjugate vector is ``conj`` (T_jji doubled)."""
    from jaxgran.conventions import stress_labels

    for lab, v in zip(stress_labels(2), conj, strict=True):
        name, idx = lab.split("_")
        yield lab, (2.0 * v if name == "T" and idx[0] == idx[1] else v)


# --------------------------------------------------------------------------- functions


@pytest.fixture(scope="module")
def hexa():
    from jaxgran.packings import hexagonal_disks

    p = hexagonal_disks(4, 4)
    law = jaxgran.LinearContactLaw(1000.0, 100.0, 100.0)
    return p, law, np.asarray(jaxgran.constitutive_matrix(p, law))


@_settings(EXAMPLES["stress"])
@given(
    values=st.lists(
        st.floats(-1e6, 1e6) | st.sampled_from([0.0, np.nan, np.inf, -np.inf]),
        min_size=12,
        max_size=12,
    )
)
def test_stress_inputs_answer_correctly_or_refuse(hexa, values):
    p, law, C = hexa
    s = np.asarray(values)
    ok = bool(np.isfinite(s).all())
    for call in (
        lambda: jaxgran.solve_continuum(p, law, s, C=C),
        lambda: jaxgran.loads_for_stress(p, s, moments=True),
    ):
        with deadline():
            try:
                out = call()
            except LoadError as exc:
                assert ("NaN or infinite" in str(exc)) == (not ok), str(exc)
                continue
        assert ok, "a NaN or infinite stress was accepted"
        if hasattr(out, "strain"):
            eps = np.asarray(out.strain)
            assert np.isfinite(eps).all()
            scale = np.abs(C).max() * np.abs(eps).max() + np.abs(s).max()
            assert np.abs(C @ eps - s).max() <= 1e-8 * scale
        else:
            assert np.isfinite(np.asarray(out.forces)).all()


@_settings(EXAMPLES["loads"])
@given(
    key=st.one_of(
        st.integers(-2, 5), st.floats(-1, 5), st.sampled_from(["1", True, None, np.int64(2)])
    ),
    vec=st.lists(st.floats(-10, 10) | st.sampled_from([np.nan, np.inf]), min_size=1, max_size=3),
)
def test_discrete_load_mappings_answer_or_refuse(hexa, key, vec):
    from jaxgran.packings import hexagonal_disks

    p = hexagonal_disks(2, 2)
    law = jaxgran.LinearContactLaw(1000.0, 100.0, 10.0)
    ok = (
        isinstance(key, int | np.integer)
        and not isinstance(key, bool)
        and 0 <= key < p.num_particles
        and len(vec) == 2
        and np.isfinite(vec).all()
    )
    with deadline():
        try:
            sol = jaxgran.solve_discrete(p, law, forces={key: vec}, fixed=[0, 1])
        except LoadError as exc:
            assert not ok, str(exc)
            assert "forces" in str(exc)
            return
    assert ok, f"forces={{{key!r}: {vec}}} was accepted"
    if int(key) > 1:  # particles 0 and 1 are held: their external force adds the reaction
        np.testing.assert_array_equal(np.asarray(sol.external_forces)[int(key)], vec)
    assert np.isfinite(np.asarray(sol.u)).all()


BAD_OPTION = st.one_of(
    st.floats().filter(lambda x: not (0 < x < np.inf)),  # NaN, infinities, zero, negatives
    st.sampled_from(["abc", None, [1.0, -1.0], "1", ["2"], True]),
)


@_settings(EXAMPLES["options"])
@given(
    which=st.sampled_from(["init", "fixed", "prior_median", "prior_std", "smoothness", "law_grid"]),
    bad=BAD_OPTION,
)
def test_bad_options_are_option_errors(hexa, which, bad):
    from jaxgran.calibrate import calibrate

    p, law, _ = hexa
    s = np.zeros(12)
    s[0] = 1.0
    e = np.full(12, np.nan)
    e[0] = 1e-3
    case = StrainCase(stress=s, strain=e)
    kwargs = {
        "init": {"init": {"kn": bad}},
        "fixed": {"params": ("kn", "ks"), "fixed": {"G": bad}},
        "prior_median": {"prior": {"G": (bad, 1.0)}},
        "prior_std": {"prior": {"G": (1.0, bad)}},
        "smoothness": {"smoothness": bad},
    }
    if which in ("fixed", "smoothness") and isinstance(bad, float) and bad == 0.0:
        return  # a fixed constant (no such springs) and the smoothness weight may be zero
    with deadline(), pytest.raises(OptionError) as err:
        if which == "law_grid":
            law_grid(kn=bad)
        else:
            calibrate(p, [case], steps=0, refine=False, **kwargs[which])
    assert str(err.value)


# --------------------------------------------------------------------------- command line


@_settings(EXAMPLES["cli"])
@given(
    command=st.sampled_from(["info csv", "info json", "homogenize"]),
    corruption=st.none() | CORRUPTION,
)
def test_cli_answers_or_prints_one_located_line(capsys, command, corruption):
    from jaxgran.cli import main
    from jaxgran.packings import hexagonal_disks

    capsys.readouterr()
    with tempfile.TemporaryDirectory() as tmp:
        if command == "homogenize":
            f = Path(tmp) / "cell.npz"
            hexagonal_lattice(1, 1).save_npz(f)
            argv = ["homogenize", str(f), "--rotations", "held"]
        else:
            f = Path(tmp) / f"p.{command.split()[1]}"
            p = hexagonal_disks(3, 2)
            write_csv(p, f) if f.suffix == ".csv" else save_packing(p, f)
            argv = ["info", str(f), "--json"]
        if corruption is not None:
            f.write_bytes(_corrupt(f.read_bytes(), corruption))
        with deadline(60):
            rc = main(argv)
    out, err = capsys.readouterr()
    assert "Traceback" not in err
    if corruption is None:
        assert rc == 0, err
    assert rc in (0, 2)
    if rc == 2:
        lines = [t for t in err.splitlines() if t.strip()]
        assert len(lines) == 1 and str(f) in lines[0], err
    elif command != "homogenize":
        summary = json.loads(out[: out.rindex("}") + 1])
        assert summary["particles"] >= 1 and np.isfinite(summary["mean_coordination"])
