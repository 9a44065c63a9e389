"""Fabric measures against closed forms: lattices, a frame rotation, random isotropic and
anisotropic sets of normals (bounds that scale like 1 / sqrt(M), fixed seeds)."""

import numpy as np
import pytest

from jaxgran.fabric import bond_order, fabric_anisotropy, fabric_measures, particle_bond_order
from jaxgran.packing import Packing
from jaxgran.packings import hexagonal_disks, square_disks


def _unit(deg):
    t = np.radians(np.asarray(deg, dtype=float))
    return np.stack([np.cos(t), np.sin(t)], axis=1)


def test_hexagonal_bonds_are_sixfold_and_isotropic():
    # the three bond directions of a triangular lattice, equally often
    n = _unit([0, 60, 120] * 4)
    assert abs(bond_order(n, 6)) == pytest.approx(1.0, abs=1e-12)
    assert fabric_anisotropy(n)["a"] == pytest.approx(0.0, abs=1e-12)
    # a finite hexagonal block: every particle's bonds are at multiples of 60 degrees
    fm = fabric_measures(hexagonal_disks(5, 4))
    assert fm["psi6_particles"] == pytest.approx(1.0, abs=1e-12)
    assert fm["psi6_contacts"] == pytest.approx(1.0, abs=1e-12)


def test_square_lattice_has_no_sixfold_order_and_isotropic_second_order_fabric():
    n = 4
    p = square_disks(n, n)  # as many horizontal as vertical bonds
    fm = fabric_measures(p)
    assert fm["psi6_contacts"] == pytest.approx(0.0, abs=1e-12)
    assert fm["anisotropy_a"] == pytest.approx(0.0, abs=1e-12)
    assert abs(bond_order(p, 4)) == pytest.approx(1.0, abs=1e-12)  # but four-fold
    # per particle: 0 inside and at the corners, |2 - 1| / 3 on the 4 (n - 2) edge sites
    assert fm["psi6_particles"] == pytest.approx(4 * (n - 2) / 3 / n**2, abs=1e-12)


def test_cubic_bonds_are_isotropic_in_second_order():
    simple = np.eye(3)
    fcc = np.array([[1, 1, 0], [1, -1, 0], [1, 0, 1], [1, 0, -1], [0, 1, 1], [0, 1, -1]]) / np.sqrt(
        2
    )
    for n in (simple, fcc):
        assert fabric_anisotropy(n)["a"] == pytest.approx(0.0, abs=1e-12)


def test_all_normals_along_one_axis():
    # 2D: phi = diag(1, 0), a = 2 (phi_1 - phi_2) = 2; 3D: a_ij = 15/2 dev(e_z e_z), a = 7.5
    assert fabric_anisotropy(np.tile([1.0, 0.0], (5, 1)))["a"] == pytest.approx(2.0, rel=1e-12)
    three = fabric_anisotropy(np.tile([0.0, 0.0, 1.0], (5, 1)))
    assert three["a"] == pytest.approx(7.5, rel=1e-12)
    assert three["direction_deg"] == pytest.approx(0.0, abs=1e-9)


def test_rotation_of_the_frame_turns_the_phases():
    p = hexagonal_disks(6, 5)
    alpha = 0.3
    c, s = np.cos(alpha), np.sin(alpha)
    rot = np.array([[c, -s], [s, c]])
    q = Packing.from_arrays(np.asarray(p.positions) @ rot.T, p.radii, contacts=p.contacts)
    for k in (2, 6):
        assert bond_order(q, k) == pytest.approx(bond_order(p, k) * np.exp(1j * k * alpha))
    a_p, a_q = fabric_anisotropy(p), fabric_anisotropy(q)
    assert a_q["a"] == pytest.approx(a_p["a"], rel=1e-9)
    assert a_q["direction_deg"] == pytest.approx(a_p["direction_deg"] + np.degrees(alpha))
    assert np.allclose(np.abs(particle_bond_order(q, 6)), 1.0, atol=1e-12)


@pytest.mark.parametrize("M", [400, 1600, 6400])
def test_random_isotropic_normals_are_near_zero_within_1_over_sqrt_M(M):
    # E |<exp(k i theta)>|^2 = 1/M for independent uniform angles; 4 standard deviations
    theta = np.random.default_rng(M).uniform(0.0, 2.0 * np.pi, M)
    n = np.stack([np.cos(theta), np.sin(theta)], axis=1)
    assert abs(bond_order(n, 6)) * np.sqrt(M) < 4.0
    assert fabric_anisotropy(n)["a"] * np.sqrt(M) < 2.0 * 4.0  # a = 2 |<exp(2 i theta)>|


def test_anisotropic_density_recovers_its_fourier_coefficient():
    # normals drawn from (1 + a0 cos 2 (theta - theta0)) / (2 pi) by rejection
    a0, theta0, M = 0.5, 0.4, 20000
    rng = np.random.default_rng(7)
    t = rng.uniform(0.0, 2.0 * np.pi, 3 * M)
    keep = rng.uniform(0.0, 1.0 + a0, 3 * M) < 1.0 + a0 * np.cos(2.0 * (t - theta0))
    t = t[keep][:M]
    fa = fabric_anisotropy(np.stack([np.cos(t), np.sin(t)], axis=1))
    assert fa["a"] == pytest.approx(a0, abs=8.0 / np.sqrt(M))
    assert fa["direction_deg"] == pytest.approx(np.degrees(theta0), abs=3.0)


def test_info_reports_the_fabric_measures(tmp_path, capsys):
    import json

    from jaxgran.cli import main
    from jaxgran.io import save_packing

    p = hexagonal_disks(4, 3, 0.5)
    save_packing(p, tmp_path / "hex.json")
    assert main(["info", str(tmp_path / "hex.json"), "--json"]) == 0
    out = capsys.readouterr().out
    fabric = json.loads(out[: out.rindex("}") + 1])["fabric"]
    assert fabric["psi6_contacts"] == pytest.approx(1.0, abs=1e-4)
    assert fabric["psi6_particles"] == pytest.approx(1.0, abs=1e-4)
    assert fabric["anisotropy_a"] == pytest.approx(fabric_anisotropy(p)["a"], abs=1e-4)
