"""Real contacts and forces from DEM files (issue 12, item 3): LIGGGHTS pair/gran/local
dumps (real output, tests/fixtures/make_dem_fixtures.sh), the YADE contact export and
MercuryDPM .fstat (hand-written in their layouts, tests/fixtures/make_dem_fixtures.py).

Checks: file contacts equal the detected ones where both exist; forces converted to
jaxgran's sign (on particle a, tension positive); equilibrium residuals per particle equal
the hand sums; the per-contact law from the file's stiffnesses; prestress."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from fixtures import dem_formats as W

from jaxgran.continuum import constitutive_matrix
from jaxgran.errors import ContactLawError, FormatError, ParseError
from jaxgran.io import liggghts_columns, read_dem, read_lammps_contacts
from jaxgran.law import LinearContactLaw, Prestressed
from jaxgran.periodic import PeriodicPacking

FIX = Path(__file__).parent / "fixtures" / "dem"
PGL = "pos id force force_normal force_tangential delta contactPoint"


def test_liggghts_columns():
    cols = liggghts_columns(PGL)
    assert len(cols) == 22  # what LIGGGHTS wrote for these keywords (the fixture)
    assert cols[6:9] == ["id1", "id2", "periodic"] and cols[-4:] == ["delta", "cpx", "cpy", "cpz"]
    with pytest.raises(FormatError, match="history"):
        liggghts_columns("pos history")


@pytest.mark.parametrize("frame", [0, 1])
def test_liggghts_contacts_equal_detected(frame):
    """The file's contacts equal the detected ones; contact points the middle of the
    overlap; overlaps LIGGGHTS' delta (to the dump's 6 significant digits)."""
    det = read_dem(FIX / "liggghts_pp.dump", frame=frame)
    got = read_dem(
        FIX / "liggghts_pp.dump", frame=frame, contacts=FIX / "liggghts_pp.contacts", columns=PGL
    )
    assert isinstance(got.packing, PeriodicPacking) and got.contacts_from_file
    assert got.source["timestep"] == frame
    p, q = det.packing, got.packing
    np.testing.assert_array_equal(np.asarray(q.contacts), np.asarray(p.contacts))
    np.testing.assert_array_equal(np.asarray(q.image), np.asarray(p.image))
    r = float(np.asarray(p.radii).max())
    tol = 1e-4 * r  # 6 printed digits of coordinates up to 10 r
    np.testing.assert_allclose(np.asarray(q.contact_points), np.asarray(p.contact_points), atol=tol)
    np.testing.assert_allclose(got.overlap, -np.asarray(p.gaps), atol=tol)
    # forces on a, compressive: f . n < 0 for every contact; normal + shear parts add up
    n = np.asarray(q.normals)
    fn = np.sum(got.force * n, axis=1)
    assert (fn < 0).all()
    np.testing.assert_allclose(
        got.normal_force + got.shear_force,
        got.force,
        rtol=1e-5,
        atol=1e-5 * np.abs(got.force).max(),
    )


def test_liggghts_force_on_first_particle_kept_or_negated():
    """LIGGGHTS writes the force on id1: contact (5, 4) is stored as (3, 4) (ids 4 and 5),
    so its force is negated; contact (1, 2) is kept."""
    t = read_lammps_contacts(FIX / "liggghts_pp.contacts", timestep=1, columns=PGL)
    s = read_dem(FIX / "liggghts_pp.dump", contacts=FIX / "liggghts_pp.contacts", columns=PGL)
    rows = {tuple(ids): k for k, ids in enumerate(t.ids.tolist())}
    con = np.asarray(s.packing.contacts).tolist()
    np.testing.assert_array_equal(s.force[con.index([0, 1])], t.force[rows[(1, 2)]])
    np.testing.assert_array_equal(s.force[con.index([3, 4])], -t.force[rows[(5, 4)]])


def test_liggghts_residuals_are_the_hand_sums():
    s = read_dem(FIX / "liggghts_pp.dump", contacts=FIX / "liggghts_pp.contacts", columns=PGL)
    res = s.equilibrium_residuals()
    con = np.asarray(s.packing.contacts)
    for i in range(s.packing.num_particles):
        want = sum(s.force[c] for c in range(len(con)) if con[c, 0] == i) - sum(
            (s.force[c] for c in range(len(con)) if con[c, 1] == i), np.zeros(3)
        )
        np.testing.assert_allclose(res.force[i], want, rtol=1e-12, atol=0)
    # two spheres a contact, no other load: each is pushed by one contact only
    np.testing.assert_allclose(res.relative[1:], 1.0, rtol=1e-12)


@pytest.mark.parametrize("source", ["yade", "mercury"])
def test_yade_and_mercury_forces_residuals_and_law(source):
    """The state of make_dem_fixtures.py, read from YADE's and MercuryDPM's layouts."""
    if source == "yade":
        s = read_dem(FIX / "yade_spheres.txt", contacts=FIX / "yade_contacts.txt")
    else:
        s = read_dem(FIX / "mercury.data", contacts=FIX / "mercury.fstat")
        assert s.source["time"] == 0.25
    np.testing.assert_array_equal(np.asarray(s.packing.contacts), [[0, 1], [1, 2], [0, 3]])
    # on a, compressive (kn * overlap = 10, 10, 5), shear 1 along z on b of contact 0
    np.testing.assert_allclose(
        s.force, [[-10, 0, -1], [-10, 0, 0], [0, -5, 0]], rtol=1e-15, atol=1e-15
    )
    np.testing.assert_allclose(s.overlap, [0.1, 0.1, 0.05], rtol=1e-12)
    res = s.equilibrium_residuals()
    np.testing.assert_allclose(
        res.force, [[-10, -5, -1], [0, 0, 1], [10, 0, 0], [0, 5, 0]], atol=1e-12
    )
    # sphere 1: the shear (0, 0, 1) pushed on it at r_bc = (-0.95, 0, 0): r x f = (0, 0.95, 0)
    np.testing.assert_allclose(res.moment[1], [0, 0.95, 0], atol=1e-12)
    f0 = np.sqrt(101.0)  # |(-10, 0, -1)|
    np.testing.assert_allclose(res.scale, [f0 + 5, f0 + 10, 10, 5], rtol=1e-12)
    assert res.worst(1) == [(2, pytest.approx(1.0, rel=1e-12))]  # 10 / 10, held by a wall
    if source == "mercury":
        with pytest.raises(ContactLawError, match="kn or ks"):
            s.law_from_file()
        return
    law = s.law_from_file()
    ref = LinearContactLaw(100.0, 50.0, 2.0, Gn=3.0, Gs=2.0, Gt=2.0)
    C, Cref = constitutive_matrix(s.packing, law), constitutive_matrix(s.packing, ref)
    np.testing.assert_allclose(C, Cref, rtol=0, atol=1e-13 * np.abs(Cref).max())
    pre = s.prestress()
    assert isinstance(pre, Prestressed)
    np.testing.assert_array_equal(np.asarray(pre.force), s.force)


def test_contact_file_errors_are_located(tmp_path):
    spheres = FIX / "yade_spheres.txt"
    text = (FIX / "yade_contacts.txt").read_text().splitlines()
    cases = [
        (text[:2] + ["0 9" + text[2][3:]], "id\\(s\\) \\[0, 9\\]", 3),
        (text[:2] + ["1 0" + text[1][3:]], "written twice", 3),
        (text[:2] + ["1 1" + text[1][3:]], "itself", 3),
        (text[:2] + [text[2] + " 7"], "expected 18 fields", 3),
        (text[1:], "not a contact file", None),  # no #format header: spheres, not contacts
    ]
    for lines, message, line in cases:
        f = tmp_path / "c.txt"
        f.write_text("\n".join(lines) + "\n")
        with pytest.raises(ParseError, match=message) as err:
            read_dem(spheres, contacts=f)
        assert str(f) in str(err.value) and err.value.line == line
    with pytest.raises(ParseError, match="timestep 7"):
        dump = tmp_path / "d.dump"
        dump.write_text(
            (FIX / "liggghts_pp.dump").read_text().replace("TIMESTEP\n1\n", "TIMESTEP\n7\n")
        )
        read_dem(dump, contacts=FIX / "liggghts_pp.contacts", columns=PGL)
    with pytest.raises(ParseError, match="not a contact file"):
        read_dem(spheres, contacts=spheres)


def test_periodic_yade_contacts_through_the_image(tmp_path):
    """A YADE periodic cell: the contact between spheres at x = 0.95 and 9.05 (cell 10)
    is through the image; its contact point, written next to id2's image, is moved next
    to particle a."""
    pos = np.array([[0.95, 5.0, 5.0], [9.05, 5.0, 5.0]])
    sp = tmp_path / "s.txt"
    sp.write_text(W.yade_text(pos, [1.0, 1.0], cell=(10.0, 10.0, 10.0)))
    rows = [(0, 1, -1.0, 0, 0, 10.0, 5.0, 5.0, -9.0, 0, 0, 0, 0, 0, 100.0, 50.0, 0, 0)]
    c = tmp_path / "c.txt"
    c.write_text(W.yade_contacts(rows))
    s = read_dem(sp, contacts=c)
    assert s.periodic
    np.testing.assert_array_equal(np.asarray(s.packing.image), [[-1, 0, 0]])
    np.testing.assert_allclose(np.asarray(s.packing.contact_points), [[0.0, 5.0, 5.0]], atol=1e-14)
    np.testing.assert_allclose(s.overlap, -np.asarray(s.packing.gaps), rtol=1e-12)
    assert float(np.sum(s.force * np.asarray(s.packing.normals))) < 0  # compressive on a
