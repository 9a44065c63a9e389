"""Tests of jaxgran.packings: random jammed packings, lattices, rattler removal."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from jaxgran.errors import PackingError
from jaxgran.packing import Packing, contact_gaps_np, detect_contacts
from jaxgran.packings import (
    fcc,
    hcp,
    hexagonal_disks,
    random_disks,
    random_spheres,
    rattler_mask,
    remove_rattlers,
    simple_cubic,
    square_disks,
)

# --------------------------------------------------------------------------- helpers


def _all_pair_gaps(pos: np.ndarray, rad: np.ndarray) -> np.ndarray:
    """Gaps of all pairs closer than 3 max radii (every overlap and every near pair)."""
    pairs = cKDTree(pos).query_pairs(3 * rad.max(), output_type="ndarray")
    d = np.linalg.norm(pos[pairs[:, 1]] - pos[pairs[:, 0]], axis=1)
    return d - rad[pairs[:, 0]] - rad[pairs[:, 1]]


def _gaps(p: Packing) -> np.ndarray:
    """(M,) contact gaps in numpy (as Packing.gaps, without JAX dispatch)."""
    return contact_gaps_np(np.asarray(p.positions), np.asarray(p.radii), np.asarray(p.contacts))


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
    assert np.max(_gaps(p)) == pytest.approx(g.gap_tolerance, rel=1e-12)
    assert p.gap_tolerance == g.gap_tolerance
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
    assert np.all(_gaps(p) <= g.gap_tolerance)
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
    with pytest.raises(PackingError, match="densest"):  # the paper's literal box: 0.956
        random_disks(276, 0.25, box=((0, 0), (7.0, 8.1)))
    with pytest.raises(PackingError, match="denser than the jammed"):  # 0.88: not random
        random_disks(50, 1.0, box=((0, 0), (13.4, 13.4)), seed=0)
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
    with pytest.raises(TypeError):
        random_disks(10, periodic=True)  # periodic packings live in jaxgran.periodic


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


# --------------------------------------------------------------------------- lattices


def _interior(p: Packing, margin: float) -> np.ndarray:
    """Particles farther than ``margin`` from every face of the centres' bounding box."""
    pos = np.asarray(p.positions)
    lo, hi = pos.min(0), pos.max(0)
    return np.nonzero(np.all((pos - lo > margin) & (hi - pos > margin), axis=1))[0]


def _brute_force_contacts(p: Packing) -> int:
    pos, r = np.asarray(p.positions), np.asarray(p.radii)
    d = np.linalg.norm(pos[:, None, :] - pos[None, :, :], axis=-1)
    gap = d - r[:, None] - r[None, :]
    iu = np.triu_indices(len(r), 1)
    return int(np.sum(np.abs(gap[iu]) < 1e-9 * r[0]))


@pytest.mark.parametrize(
    ("make", "args", "z_inner", "phi", "contacts", "margin"),
    [
        (square_disks, (5, 6), 4, math.pi / 4, 4 * 6 + 5 * 5, 1.5),
        (hexagonal_disks, (6, 7), 6, math.pi / (2 * math.sqrt(3)), 7 * 5 + 6 * 11, 1.5),
        (simple_cubic, (4, 5, 6), 6, math.pi / 6, 3 * 30 + 4 * 4 * 6 + 4 * 5 * 5, 1.5),
        (fcc, (3, 3, 4), 12, math.pi / (3 * math.sqrt(2)), 2 * (5 * 5 * 4 + 2 * 5 * 7 * 3), 1.5),
        (hcp, (5, 5, 5), 12, math.pi / (3 * math.sqrt(2)), None, 2.5),
    ],
)
def test_lattices(make, args, z_inner, phi, contacts, margin):
    r = 0.37
    p = make(*args, radius=r)
    assert p.packing_fraction() == pytest.approx(phi, rel=1e-12)
    np.testing.assert_allclose(_gaps(p), 0.0, atol=1e-12 * r)  # zero: of the radius
    assert p.num_contacts == _brute_force_contacts(p)
    if contacts is not None:
        assert p.num_contacts == contacts
    inner = _interior(p, margin * r)  # margin: beyond the boundary layer
    assert len(inner) >= 1
    np.testing.assert_array_equal(p.contacts_per_particle()[inner], z_inner)
    assert p.contacts_per_particle().max() == z_inner
    np.testing.assert_allclose(
        np.asarray(p.origin),
        np.asarray(p.positions).mean(0),
        rtol=1e-14,
        atol=1e-14 * np.abs(np.asarray(p.positions)).max(),
    )
    assert p.gap_tolerance == pytest.approx(1e-9 * r)


def test_lattice_sizes_and_small_counts():
    assert fcc(1, 1, 1).num_particles == 4 and fcc(1, 1, 1).num_contacts == 6
    assert fcc(2, 3, 4).num_particles == 96
    assert hcp(2, 2, 2).num_contacts == 18  # 5 + 5 in the layers, 3 + 2 + 2 + 1 between
    assert hcp(2, 3, 4).num_particles == 24
    assert hexagonal_disks(2, 2).num_contacts == 5
    assert square_disks(1, 2).num_contacts == 1
    p = hexagonal_disks(4, 4, radius=2.0)
    assert float(p.volume) == pytest.approx(16 * 2 * math.sqrt(3) * 4.0)
    with pytest.raises(PackingError):
        square_disks(0, 3)
    with pytest.raises(PackingError):
        fcc(1, 1, 1, radius=0.0)
    with pytest.raises(PackingError):
        simple_cubic(2, 2, 2.5)
    with pytest.raises(PackingError):
        square_disks(1, 1)


# --------------------------------------------------------------------------- rattlers


def _toy_packing() -> Packing:
    # triangle 0-1-2, a chain 2-3-4 hanging off it, and particle 5 alone
    pos = np.array([[0, 0], [2, 0], [1, 1.7], [1, 3.7], [1, 5.7], [6, 6]], dtype=float)
    con = np.array([[0, 1], [0, 2], [1, 2], [2, 3], [3, 4]])
    return Packing.from_arrays(pos, 1.0, con, volume=40.0, origin=[1.0, 2.0])


def test_remove_rattlers_iterates():
    p = _toy_packing()
    q, rep = remove_rattlers(p, min_contacts=2)
    np.testing.assert_array_equal(rep["removed"], [3, 4, 5])
    assert rep["rounds"] == 2  # 4 and 5 first, then 3
    np.testing.assert_array_equal(rep["kept"], [0, 1, 2])
    np.testing.assert_array_equal(rep["removed_contacts"], [3, 4])
    np.testing.assert_array_equal(np.asarray(q.contacts), [[0, 1], [0, 2], [1, 2]])
    np.testing.assert_array_equal(np.asarray(q.positions), np.asarray(p.positions)[:3])
    np.testing.assert_array_equal(np.asarray(q.contact_points), np.asarray(p.contact_points)[:3])
    assert float(q.volume) == 40.0
    np.testing.assert_array_equal(np.asarray(q.origin), [1.0, 2.0])
    assert q.contact_point_rule == p.contact_point_rule


def test_remove_rattlers_default_and_renumbering():
    p = _toy_packing()
    q, rep = remove_rattlers(p)  # min_contacts=1: only the isolated particle goes
    np.testing.assert_array_equal(rep["removed"], [5])
    assert rep["rounds"] == 1 and q.num_particles == 5 and q.num_contacts == 5
    # nothing to remove: the same object comes back
    r, rep2 = remove_rattlers(q)
    assert r is q and rep2["rounds"] == 0 and len(rep2["removed"]) == 0
    # a removal in the middle renumbers the later particles
    pos = np.array([[0, 0], [10, 10], [2, 0], [4, 0]], dtype=float)
    s = Packing.from_arrays(pos, 1.0, gap_tolerance=1e-9, volume=30.0)
    assert s.num_contacts == 2
    t, rep3 = remove_rattlers(s)
    np.testing.assert_array_equal(rep3["removed"], [1])
    np.testing.assert_array_equal(np.asarray(t.contacts), [[0, 1], [1, 2]])
    assert t.gap_tolerance == s.gap_tolerance
    with pytest.raises(PackingError, match="nothing would be left"):
        remove_rattlers(_toy_packing(), min_contacts=4)
    with pytest.raises(PackingError):
        rattler_mask(np.zeros((0, 2), int), 3, min_contacts=-1)


def test_rattler_mask_matches_generator(paper_like):
    p = paper_like.packing
    removed, rounds = rattler_mask(np.asarray(p.contacts), p.num_particles)
    assert removed.sum() == len(p.rattlers()) and rounds == int(removed.any())
