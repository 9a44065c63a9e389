"""A DEM state as the reference of a load path (issue 13, :mod:`jaxgran.incremental.dem`).

The fixture is a DEM state in static equilibrium written in YADE's file layouts (sphere
export + contact export, tests/fixtures/dem_formats.py) and read back by
:func:`jaxgran.io.read_dem`: a random jammed periodic packing of soft harmonic disks
relaxed by FIRE (:func:`jaxgran.periodic_generators.random_jammed`, residual force ~1e-12),
whose contact forces are the harmonic ones ``kn_c * overlap_c`` with ``kn_c = eps /
sigma_c^2`` -- the per-contact stiffness the file carries.

Checked: the path starts in equilibrium (the particles' unbalanced forces relative to the
contact force scale), step 0 carries the file's stress ``(1/V) sum l f`` (eqn 45), the
first tangent equals the periodic homogenization of the same state, the law built from the
file is the file's springs, the ``jaxgran load FILE`` command reads the files, and bad
combinations raise the errors family.

A second fixture is real DEM output: ``fixtures/dem/yade_iso_*.txt``, 64 spheres compacted by
YADE 2023.02a without friction to 100 kPa until its unbalanced force was below 1e-4
(``benchmarks/yade_triax_script.py`` with ``yade_biaxial.parameters("small",
candidate_gap=0.0)``), in the layouts of :mod:`jaxgran.io.yade`."""

import dataclasses
import json
import sys
from pathlib import Path

import numpy as np
import pytest

from jaxgran.cli import main
from jaxgran.errors import ContactLawError, OptionError
from jaxgran.homogenize import effective_stiffness
from jaxgran.incremental import FrictionalLaw, biaxial, load_path, triaxial
from jaxgran.incremental.contact import initial_state
from jaxgran.incremental.dem import dem_reference, frictional_law_from_dem
from jaxgran.incremental.system import build_system, evaluate
from jaxgran.io import read_dem
from jaxgran.law import Prestressed
from jaxgran.periodic_generators import random_jammed

sys.path.insert(0, str(Path(__file__).parent / "fixtures"))
import dem_formats as W  # noqa: E402

MU = 0.3
FIXTURES = Path(__file__).parent / "fixtures" / "dem"


def _rel(a, b):
    return np.abs(np.asarray(a) - np.asarray(b)).max() / np.abs(np.asarray(b)).max()


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """The jammed state as YADE files: (spheres, contacts, the JamResult)."""
    jr = random_jammed(24, dim=2, seed=3)
    pk = jr.packing
    con, n = np.asarray(pk.contacts), np.asarray(pk.normals)
    rad, cp = np.asarray(pk.radii), np.asarray(pk.contact_points)
    sig = rad[con[:, 0]] + rad[con[:, 1]]
    kn = jr.energy_scale / sig**2  # U = eps/2 (1 - r/sigma)^2: |f| = eps overlap / sigma^2
    overlap = -np.asarray(pk.gaps)
    rows = []
    for c, (a, b) in enumerate(con):
        fn_on_b = kn[c] * overlap[c] * np.r_[n[c], 0.0]  # YADE: normalForce on id2, along n
        rows.append((a, b, *n[c], 0.0, *cp[c], 0.0, *fn_on_b, 0, 0, 0, kn[c], 0.5 * kn[c], 0, 0))
    folder = tmp_path_factory.mktemp("dem_state")
    L = np.asarray(pk.cell)
    sph, cts = folder / "spheres.txt", folder / "contacts.txt"
    sph.write_text(W.yade_text(np.asarray(pk.positions), rad, cell=(L[0, 0], L[1, 1], 1.0)))
    cts.write_text(W.yade_contacts(rows))
    return sph, cts, jr, kn


@pytest.fixture(scope="module")
def dem(files):
    sph, cts, _, _ = files
    return read_dem(sph, contacts=cts, dim=2)


@pytest.fixture(scope="module")
def path_result(dem):
    law = frictional_law_from_dem(dem, mu=MU)
    s = -float(_file_stress(dem)[0, 0])  # the lateral stress held at the file's value
    return load_path(dem, law, [biaxial(-2e-4, -s, steps=2)], tangent_steps=(0, 1))


def _file_stress(dem):
    """(1/V) sum_c l_i f_j (eqn 45) from the file's forces, by hand."""
    p = dem.packing
    return np.einsum("ci,cj->ij", np.asarray(p.branch_vector), dem.force) / float(p.volume)


def test_law_from_dem_is_the_files_springs(dem, files):
    kn = files[3]
    law = frictional_law_from_dem(dem, mu=MU)
    assert _rel(law.kn, kn) < 1e-14 and _rel(law.ks, 0.5 * kn) < 1e-14
    assert float(law.mu) == MU and float(np.max(np.abs(law.G))) == 0.0
    with pytest.raises(ContactLawError, match="no kn"):
        frictional_law_from_dem(dataclasses.replace(dem, kn=None), mu=MU)


def test_dem_state_starts_in_equilibrium(dem, path_result):
    # the file's forces: compressive, kn * overlap, balanced on every particle
    fscale = float(np.abs(dem.force).max())
    assert dem.equilibrium_residuals().relative.max() < 1e-8
    pk, force, couple, gaps = dem_reference(dem)
    assert force is dem.force and couple is None and np.all(gaps == 0.0)
    system = build_system(pk)
    state = initial_state(system.normals, force, None, gap=gaps)
    F = evaluate(system, frictional_law_from_dem(dem, mu=MU), state, np.zeros(system.size))["F"]
    q = F[: system.N * system.k]  # the particles' unbalanced forces and moments
    assert np.abs(q).max() < 1e-8 * fscale
    # step 0 carries the file's stress, the first increment keeps the lateral stress
    sig0 = _file_stress(dem)
    assert _rel(path_result.sigma[0], sig0) < 1e-12
    assert abs(path_result.sigma[1][0, 0] - sig0[0, 0]) < 1e-9 * abs(sig0[0, 0])


def test_first_tangent_equals_homogenization_of_the_prestressed_state(dem, path_result):
    """The path's tangent at the reference and after the first (sticking) increment is the
    homogenization of the file's springs; the driver leaves out the geometric stiffness of
    the carried forces (driver docstring: small displacements, reference geometry), so the
    Prestressed law's homogenization differs from it by exactly that term, of the order of
    the forces over the contact length (~1e-2 of [C] here): checked to be present and
    small."""
    law = frictional_law_from_dem(dem, mu=MU)
    assert path_result.sliding_fraction[1] == 0.0  # the first increment sticks everywhere
    Ce = effective_stiffness(dem.packing, law.linear()).C
    assert _rel(path_result.C[0], Ce) < 1e-8
    assert _rel(path_result.C[1], Ce) < 1e-8
    Cp = effective_stiffness(dem.packing, dem.prestress(law.linear())).C
    geometric = _rel(Cp, Ce)
    p = -float(np.trace(_file_stress(dem))) / 2
    assert 0.1 * p / np.abs(Ce).max() < geometric < 10 * p / np.abs(Ce).max()
    assert isinstance(dem.prestress(law.linear()), Prestressed)


def test_file_overlaps_are_the_gaps(dem):
    ov = dem.overlap.copy()
    ov[0], ov[1] = -1e-3, -2e-3  # the file lists pairs 0 and 1 apart
    free = dataclasses.replace(dem, overlap=ov, force=None)
    gaps = dem_reference(free)[3]
    assert gaps[0] == 1e-3 and gaps[1] == 2e-3 and np.all(gaps[2:] == 0.0)
    assert dem_reference(free, gaps="zero")[3] == "zero"
    # a contact that carries a compressive force touches, whatever the overlap column says
    assert np.all(dem_reference(dataclasses.replace(dem, overlap=ov))[3] == 0.0)


def test_force_given_twice_and_tensile_file_forces_raise(dem):
    law = frictional_law_from_dem(dem, mu=MU)
    with pytest.raises(OptionError, match="not both"):
        load_path(dem, law, [biaxial(-1e-4, -0.01, steps=1)], force=dem.force)
    with pytest.raises(OptionError, match="gaps"):
        load_path(dem, law, [biaxial(-1e-4, -0.01, steps=1)], gaps="none")
    tensile = dataclasses.replace(dem, force=-dem.force)
    with pytest.raises(ContactLawError, match="tensile"):
        load_path(tensile, law, [biaxial(-1e-4, -0.01, steps=1)])
    with pytest.raises(ContactLawError, match="leading axis"):
        load_path(dem, FrictionalLaw(kn=np.ones(3)), [biaxial(-1e-4, -0.01, steps=1)])


def test_load_command_reads_a_dem_file(files, dem, path_result, tmp_path, capsys):
    sph, cts, _, _ = files
    s = -float(_file_stress(dem)[0, 0])
    out = tmp_path / "run"
    rc = main(["load", str(sph), "--contacts", str(cts), "--dim", "2", "--mu", str(MU),
               "--path", f"biaxial:-2e-4:{s!r}", "--steps", "2", "--out", str(out),
               "--quiet"])  # fmt: skip
    assert rc == 0
    assert "law from the file" in capsys.readouterr().out
    summary = json.loads((out / "path.json").read_text())
    # the same path as the library call: the file's springs and forces
    assert _rel(summary["final_sigma"], path_result.sigma[-1]) < 1e-10
    assert summary["law"]["stiffness"] == "file"


def test_a_yade_state_starts_in_equilibrium_with_its_homogenized_tangent():
    dem = read_dem(FIXTURES / "yade_iso_spheres.txt", contacts=FIXTURES / "yade_iso_contacts.txt")
    assert dem.periodic and dem.packing.dim == 3 and dem.kn is not None
    # YADE stopped at an unbalanced force 1e-4 (mean unbalance over mean contact force)
    res = dem.equilibrium_residuals()
    assert np.median(res.relative[res.scale > 0]) < 1e-3
    # a token rotation spring: YADE's law has none (twisting is a mechanism of the statics)
    G = 1e-4 * float(np.mean(dem.kn)) * float(np.mean(np.asarray(dem.packing.radii))) ** 2
    law = frictional_law_from_dem(dem, mu=0.5, G=G)
    p = -float(np.trace(_file_stress(dem))) / 3
    r = load_path(dem, law, [triaxial(-1e-6, -p, steps=1)], tangent_steps=(0,))
    assert _rel(r.sigma[0], _file_stress(dem)) < 1e-12
    assert abs(p - 1e5) < 1e-3 * 1e5  # YADE's goal, within its stress tolerance 1e-4
    Ce = effective_stiffness(dem.packing, law.linear()).C
    assert _rel(r.C[0], Ce) < 1e-8
