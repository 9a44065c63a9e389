"""VTK output of a solved state (u, omega, contact forces and couples, particle stress) and
of a load path (.vtu steps and a .pvd collection), read back with meshio."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pytest

import jaxgran
from jaxgran.errors import FormatError, OutputExistsError
from jaxgran.io import particle_stress, write_vtk, write_vtk_series
from jaxgran.packings import fcc, hexagonal_disks

meshio = pytest.importorskip("meshio")  # the "vtk" extra, part of the test requirements


def by_type(mesh, name):
    return dict(zip([c.type for c in mesh.cells], mesh.cell_data[name], strict=True))


def balanced_loads(packing, scale=1.0):
    """A pair of opposite forces on the two particles farthest apart along y (no net force
    and, on a line through both centres, no net moment)."""
    pos = np.asarray(packing.positions)
    a, b = int(np.argmin(pos[:, 1])), int(np.argmax(pos[:, 1]))
    d = pos[b] - pos[a]
    f = np.zeros_like(pos)
    f[a], f[b] = -scale * d / np.linalg.norm(d), scale * d / np.linalg.norm(d)
    return f


@pytest.fixture(scope="module")
def solved2d():
    p = hexagonal_disks(5, 4, radius=0.25)
    law = jaxgran.LinearContactLaw(kn=1000.0, ks=100.0, G=10.0)
    return p, law, jaxgran.solve_discrete(p, law, forces=balanced_loads(p))


def test_particle_stress_averages_to_the_assembly_stress(solved2d):
    p, _, sol = solved2d
    S = particle_stress(p, sol.contact_forces)
    r = np.asarray(p.radii)
    avg = np.einsum("p,pij->ij", np.pi * r**2, S) / float(p.volume)
    sigma = np.asarray(sol.stress_measures().sigma)
    assert np.abs(sigma).max() > 1e-3
    np.testing.assert_allclose(avg, sigma, atol=1e-12 * np.abs(sigma).max())
    # 3D, random forces: the same identity with 4/3 pi r^3
    q = fcc(1, 1, 2, radius=0.5)
    f = np.random.default_rng(0).normal(size=(q.num_contacts, 3))
    S3 = particle_stress(q, f)
    rq = np.asarray(q.radii)
    sig3 = np.asarray(jaxgran.stress_measures(q, f, np.zeros((q.num_contacts, 3))).sigma)
    avg3 = np.einsum("p,pij->ij", 4 / 3 * np.pi * rq**3, S3) / float(q.volume)
    np.testing.assert_allclose(avg3, sig3, atol=1e-12)


def test_write_vtk_state_round_trip(tmp_path, solved2d):
    p, _, sol = solved2d
    f = write_vtk(p, tmp_path / "state.vtu", solution=sol)
    m = meshio.read(f)
    n = p.num_particles
    np.testing.assert_allclose(m.point_data["u"][:, :2], sol.u)
    np.testing.assert_array_equal(m.point_data["u"][:, 2], 0.0)
    np.testing.assert_allclose(m.point_data["omega"][:, 2], sol.omega[:, 0])
    np.testing.assert_array_equal(m.point_data["omega"][:, :2], 0.0)
    S = particle_stress(p, sol.contact_forces)
    stress = m.point_data["stress"].reshape(n, 3, 3)
    np.testing.assert_allclose(stress[:, :2, :2], S)
    np.testing.assert_array_equal(stress[:, 2, :], 0.0)
    np.testing.assert_allclose(m.point_data["stress_trace"], np.trace(S, axis1=1, axis2=2))
    cf = by_type(m, "contact_force")
    np.testing.assert_allclose(cf["line"][:, :2], sol.contact_forces)
    np.testing.assert_array_equal(cf["vertex"], 0.0)
    cc = by_type(m, "contact_couple")
    np.testing.assert_allclose(cc["line"][:, 2], sol.contact_couples[:, 0])
    assert np.abs(sol.contact_couples).max() > 0
    # 3D legacy .vtk with explicit fields: omega keeps its three components
    q = fcc(1, 1, 2, radius=0.5)
    rng = np.random.default_rng(1)
    w = rng.normal(size=(q.num_particles, 3))
    c = rng.normal(size=(q.num_contacts, 3))
    g = write_vtk(q, tmp_path / "q.vtk", omega=w, contact_couples=c)
    m3 = meshio.read(g)
    np.testing.assert_allclose(m3.point_data["omega"], w)
    np.testing.assert_allclose(by_type(m3, "contact_couple")["line"], c)
    assert "u" not in m3.point_data and "stress" not in m3.point_data
    with pytest.raises(FormatError, match=r"omega must have shape \(\d+, 3\)"):
        write_vtk(q, tmp_path / "bad.vtu", omega=np.ones((q.num_particles, 1)))
    with pytest.raises(FormatError, match="NaN"):
        write_vtk(q, tmp_path / "bad.vtu", u=np.full((q.num_particles, 3), np.nan))
    assert not (tmp_path / "bad.vtu").exists()


def test_write_vtk_series_pvd(tmp_path, solved2d):
    p, law, _ = solved2d
    loads = [0.5, 1.0, 2.0]
    states = [jaxgran.solve_discrete(p, law, forces=balanced_loads(p, s)) for s in loads]
    events = []
    pvd = write_vtk_series(p, states, tmp_path / "path.pvd", times=loads, progress=events.append)
    root = ET.parse(pvd).getroot()
    assert root.tag == "VTKFile" and root.get("type") == "Collection"
    ds = root.find("Collection").findall("DataSet")
    assert [float(d.get("timestep")) for d in ds] == loads
    assert [d.get("file") for d in ds] == [f"path_steps/path_{i:04d}.vtu" for i in range(3)]
    for d, s, sol in zip(ds, loads, states, strict=True):
        m = meshio.read(tmp_path / d.get("file"))
        np.testing.assert_allclose(m.point_data["u"][:, :2], sol.u)
        np.testing.assert_allclose(m.point_data["u"][:, :2], states[1].u * s, rtol=1e-9, atol=1e-15)
    assert [e.done for e in events] == [1, 2, 3, 3] and events[-1].finished
    # never overwritten silently; checked before anything is written
    with pytest.raises(OutputExistsError):
        write_vtk_series(p, states, tmp_path / "path.pvd")
    write_vtk_series(p, [{"u": states[0].u}], tmp_path / "path.pvd", overwrite=True)
    assert len(ET.parse(pvd).getroot().find("Collection").findall("DataSet")) == 1
    with pytest.raises(FormatError, match=r"\.pvd"):
        write_vtk_series(p, states, tmp_path / "path.vtu")
    with pytest.raises(FormatError, match="2 times for 3 states"):
        write_vtk_series(p, states, tmp_path / "other.pvd", times=[0, 1])
    leftovers = [x.name for x in tmp_path.rglob(".*")]
    assert leftovers == []
