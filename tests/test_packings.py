"""Tests of jaxgran.packings: random jammed packings, lattices, rattler removal."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from jaxgran.errors import PackingError
from jaxgran.packing import Packing, detect_contacts
from jaxgran.packings import random_disks, random_spheres

# --------------------------------------------------------------------------- helpers


def _all_pair_gaps(pos: np.ndarray, rad: np.ndarray) -> np.ndarray:
    """Gaps of all pairs closer than 3 max radii (every overlap and every near pair)."""
    pairs = cKDTree(pos).query_pairs(3 * rad.max(), output_type="ndarray")
    d = np.linalg.norm(pos[pairs[:, 1]] - pos[pairs[:, 0]], axis=1)
    return d - rad[pairs[:, 0]] - rad[pairs[:, 1]]


def _wall_gaps(g) -> np.ndarray:
    pos = np.asarray(g.packing.positions)
    rad = np.asarray(g.packing.radii)[:, None]
    lo, hi = g.box
    return np.concatenate([(pos - rad - lo).ravel(), (hi - pos - rad).ravel()])


@pytest.fixture(scope="module")
def paper_like():
    """276 disks of r = 0.25, z = 5.03, rattlers kept (as the paper counts them)."""
    return random_disks(276, 0.25, target_coordination=5.03, seed=0, remove_rattlers=False)


@pytest.fixture(scope="module")
def paper_like_removed():
    return random_disks(276, 0.25, target_coordination=5.03, seed=0)


# --------------------------------------------------------------------------- random disks


def test_target_coordination_counts_contacts(paper_like):
    p = paper_like.packing
    assert p.num_particles == 276
    assert p.num_contacts == 694  # round(5.03 * 276 / 2) = round(694.14)
    assert abs(p.coordination_number() - 5.03) < 0.01
    assert len(paper_like.removed_rattlers) == 0


def test_target_coordination_after_rattler_removal(paper_like_removed):
    g = paper_like_removed
    p = g.packing
    n = p.num_particles
    assert n + len(g.removed_rattlers) == g.n_generated == 276
    assert p.num_contacts == math.floor(5.03 * n / 2 + 0.5)
    assert abs(p.coordination_number() - 5.03) <= 1.0 / n + 1e-12
    assert np.all(p.contacts_per_particle() >= 1)


def test_no_overlap_inside_box_closest_touching(paper_like):
    g = paper_like
    pos, rad = np.asarray(g.packing.positions), np.asarray(g.packing.radii)
    gaps = _all_pair_gaps(pos, rad)
    walls = _wall_gaps(g)
    r = g.radius
    assert gaps.min() >= -1e-9 * r
    assert walls.min() >= -1e-9 * r
    # the closest pair (or a particle and a wall) just touches: 1e-12 relative safety margin
    assert min(gaps.min(), walls.min()) < 1e-9 * r
    assert np.all(rad == 0.25)


def test_gap_tolerance_reproduces_contacts(paper_like):
    g = paper_like
    p = g.packing
    assert g.gap_tolerance > 0
    assert g.gap_tolerance_over_radius == pytest.approx(g.gap_tolerance / 0.25, rel=1e-15)
    assert np.max(np.asarray(p.gaps)) == pytest.approx(g.gap_tolerance, rel=1e-12)
    again = detect_contacts(np.asarray(p.positions), np.asarray(p.radii), g.gap_tolerance)
    np.testing.assert_array_equal(again, np.asarray(p.contacts))


def test_box_volume_origin_and_fraction(paper_like):
    g = paper_like
    p = g.packing
    lo, hi = g.box
    size = hi - lo
    assert size[0] / size[1] == pytest.approx(7.0 / 8.1, rel=1e-12)
    assert float(p.volume) == pytest.approx(size[0] * size[1], rel=1e-12)
    np.testing.assert_allclose(np.asarray(p.origin), 0.5 * (lo + hi), rtol=1e-14)
    phi = p.packing_fraction()
    assert 0.75 < phi < 0.91
    assert phi == pytest.approx(276 * math.pi * 0.25**2 / (size[0] * size[1]), rel=1e-12)
    assert g.jammed_packing_fraction == pytest.approx(phi, rel=1e-12)


def test_deterministic_by_seed():
    a = random_disks(60, 1.0, seed=3)
    b = random_disks(60, 1.0, seed=3)
    c = random_disks(60, 1.0, seed=4)
    for field in ("positions", "radii", "contacts", "contact_points"):
        np.testing.assert_array_equal(
            np.asarray(getattr(a.packing, field)), np.asarray(getattr(b.packing, field))
        )
    np.testing.assert_array_equal(a.box[1], b.box[1])
    assert a.gap_tolerance == b.gap_tolerance
    assert not np.allclose(
        np.asarray(a.packing.positions[:10]), np.asarray(c.packing.positions[:10])
    )


def test_default_gap_tolerance_and_rattlers():
    g = random_disks(120, 0.5, seed=1, remove_rattlers=False)
    assert g.gap_tolerance == pytest.approx(0.05 * 0.5)
    assert g.gap_tolerance_over_radius == pytest.approx(0.05)
    p = g.packing
    assert np.all(np.asarray(p.gaps) <= g.gap_tolerance)
    again = detect_contacts(np.asarray(p.positions), np.asarray(p.radii), g.gap_tolerance)
    np.testing.assert_array_equal(again, np.asarray(p.contacts))
    # with removal, exactly the contact-less particles go and the rest is unchanged
    h = random_disks(120, 0.5, seed=1)
    np.testing.assert_array_equal(h.removed_rattlers, p.rattlers())
    kept = np.setdiff1d(np.arange(120), h.removed_rattlers)
    np.testing.assert_array_equal(np.asarray(h.packing.positions), np.asarray(p.positions)[kept])
    assert h.packing.num_contacts == p.num_contacts


def test_polydisperse_radii():
    g = random_disks(150, 1.0, polydispersity=0.3, seed=2, remove_rattlers=False)
    rad = np.asarray(g.packing.radii)
    assert rad.min() >= 0.7 and rad.max() <= 1.3
    assert rad.std() > 0.1  # uniform on +-0.3 has std 0.173
    pos = np.asarray(g.packing.positions)
    assert _all_pair_gaps(pos, rad).min() >= -1e-9
    assert _wall_gaps(g).min() >= -1e-9
    assert 0.75 < g.packing.packing_fraction() < 0.91


def test_requested_packing_fraction():
    g = random_disks(
        80, 1.0, seed=5, packing_fraction=0.7, gap_tolerance=0.2, remove_rattlers=False
    )
    assert g.packing.packing_fraction() == pytest.approx(0.7, rel=1e-12)
    area = float(np.prod(g.box[1] - g.box[0]))
    assert 80 * math.pi / area == pytest.approx(0.7, rel=1e-12)
    assert 0.7 < g.jammed_packing_fraction
    with pytest.raises(PackingError, match="denser than the jammed"):
        random_disks(80, 1.0, seed=5, packing_fraction=0.95)


def test_given_box():
    with pytest.raises(PackingError, match="do not fit"):  # the paper's literal box
        random_disks(276, 0.25, box=((0, 0), (7.0, 8.1)))
    lo, hi = np.array([-5.0, 1.0]), np.array([5.0, 13.0])
    g = random_disks(100, 0.5, box=(lo, hi), target_coordination=4.0, seed=0)
    np.testing.assert_array_equal(g.box[0], lo)
    np.testing.assert_array_equal(g.box[1], hi)
    assert float(g.packing.volume) == pytest.approx(120.0)
    assert _wall_gaps(g).min() >= -1e-9
    pos, rad = np.asarray(g.packing.positions), np.asarray(g.packing.radii)
    assert _all_pair_gaps(pos, rad).min() >= -1e-9


def test_bad_arguments():
    with pytest.raises(PackingError):
        random_disks(1)
    with pytest.raises(PackingError):
        random_disks(10, radius=-1.0)
    with pytest.raises(PackingError):
        random_disks(10, target_coordination=4.0, gap_tolerance=0.1)
    with pytest.raises(PackingError):
        random_disks(10, polydispersity=1.5)
    with pytest.raises(PackingError):
        random_disks(10, box=((0, 0), (1, 1)), packing_fraction=0.5)
    with pytest.raises(PackingError):
        random_disks(10, target_coordination=100.0)
    with pytest.raises(NotImplementedError):
        random_disks(10, periodic=True)


def test_describe_mentions_the_numbers(paper_like):
    text = paper_like.describe()
    p = paper_like.packing
    assert "276 disks" in text
    assert f"{p.num_contacts} contacts" in text
    assert f"z = {p.coordination_number():.4f}" in text
    assert f"{p.packing_fraction():.4f}" in text
    assert f"{paper_like.gap_tolerance:.4g}" in text


# --------------------------------------------------------------------------- random spheres


def test_random_spheres():
    g = random_spheres(150, 0.5, target_coordination=6.0, seed=0, remove_rattlers=False)
    p = g.packing
    assert isinstance(p, Packing) and p.dim == 3
    assert p.num_contacts == 450
    assert p.coordination_number() == pytest.approx(6.0)
    pos, rad = np.asarray(p.positions), np.asarray(p.radii)
    assert _all_pair_gaps(pos, rad).min() >= -1e-9
    assert _wall_gaps(g).min() >= -1e-9
    size = g.box[1] - g.box[0]
    np.testing.assert_allclose(size / size[0], 1.0, rtol=1e-12)
    assert 0.5 < p.packing_fraction() < 0.68
    h = random_spheres(40, 1.0, aspect=(1.0, 2.0, 3.0), seed=1)
    size = h.box[1] - h.box[0]
    np.testing.assert_allclose(size / size[0], [1.0, 2.0, 3.0], rtol=1e-12)
    assert "spheres" in h.describe()
