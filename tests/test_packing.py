"""Packing construction, derived contact geometry and validation errors."""

import tracemalloc

import numpy as np
import pytest

from jaxgran.errors import PackingError
from jaxgran.packing import Packing, detect_contacts


def three_disks():
    # a-b touch, b-c have a gap of 0.2
    return np.array([[0.0, 0.0], [2.0, 0.0], [4.2, 0.0]]), np.array([1.0, 1.0, 1.0])


def test_detection_with_gap_tolerance():
    pos, r = three_disks()
    assert detect_contacts(pos, r, 0.0).tolist() == [[0, 1]]
    assert detect_contacts(pos, r, 0.25).tolist() == [[0, 1], [1, 2]]


def test_contact_point_rules_differ_with_gaps():
    pos, r = three_disks()
    p1 = Packing.from_arrays(pos, r, gap_tolerance=0.25, contact_point_rule="center_line")
    p2 = Packing.from_arrays(pos, r, gap_tolerance=0.25, contact_point_rule="gap_middle")
    np.testing.assert_allclose(p1.contact_points, [[1.0, 0.0], [3.0, 0.0]])
    np.testing.assert_allclose(p2.contact_points, [[1.0, 0.0], [3.1, 0.0]])
    np.testing.assert_allclose(p1.gaps, [0.0, 0.2], atol=1e-12 * r.max())  # of the size


def test_geometry_by_hand():
    pos = np.array([[0.0, 0.0], [2.0, 0.0], [1.0, np.sqrt(3.0)]])
    p = Packing.from_arrays(pos, 1.0, volume=10.0, origin=[1.0, 1.0])
    assert p.num_contacts == 3 and p.coordination_number() == 2.0
    X = pos - 1.0
    np.testing.assert_allclose(p.X, X)
    # contact 0 = (0, 1): l = X1 - X0, J = X1 X1 - X0 X0, r_ac = Xc - Xa, r_bc = Xc - Xb
    np.testing.assert_allclose(p.branch_vector[0], [2.0, 0.0])
    np.testing.assert_allclose(p.fabric_J[0], np.outer(X[1], X[1]) - np.outer(X[0], X[0]))
    np.testing.assert_allclose(p.r_ac[0], [1.0, 0.0])
    np.testing.assert_allclose(p.r_bc[0], [-1.0, 0.0])
    np.testing.assert_allclose(p.contact_X[0], [0.0, -1.0])
    np.testing.assert_allclose(np.trace(p.fabric_tensor()), 1.0)
    # three normals at 0, 60, 120 degrees: isotropic fabric I/2
    # the fabric tensor is dimensionless, trace 1: its own scale is 1
    np.testing.assert_allclose(p.fabric_tensor(), np.eye(2) / 2, atol=1e-12 * 1.0)
    np.testing.assert_allclose(np.sort(p.normal_angles()), [0, np.pi / 3, 2 * np.pi / 3])


def test_default_volume_is_hull_of_centers():
    pos = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0], [1.0, 1.0]])
    p = Packing.from_arrays(pos, 0.5, gap_tolerance=0.5)
    assert float(p.volume) == pytest.approx(4.0)
    np.testing.assert_allclose(p.origin, [1.0, 1.0], atol=1e-12 * np.abs(pos).max())
    assert p.packing_fraction() == pytest.approx(5 * np.pi * 0.25 / 4.0)


def test_degenerate_centers_fall_back_to_particle_hull():
    p = Packing.from_arrays([[0.0, 0.0], [2.0, 0.0]], 1.0)
    # two unit disks, each sampled as a regular 32-gon with vertices at k pi/16 (so at
    # +-pi/2 too): the hull is the 2x2 rectangle between them plus two half 32-gons, i.e.
    # 4 + one 32-gon of area (32/2) sin(2 pi/32); the disks' own hull would be 4 + pi
    exact = 4.0 + 16.0 * np.sin(np.pi / 16)
    assert float(p.volume) == pytest.approx(exact, rel=1e-12)
    assert abs(exact - (4.0 + np.pi)) > 1e-3 * exact  # the sampling shows at this tolerance
    np.testing.assert_allclose(p.origin, [1.0, 0.0], atol=1e-12 * 2.0)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (
            dict(positions=[[0.0, np.nan], [2.0, 0.0]], radii=1.0),
            r"NaN or infinite .*particle\(s\) \[0\]",
        ),
        (dict(positions=[[0.0, 0.0], [2.0, 0.0]], radii=[1.0, -1.0]), r"particle\(s\) \[1\]"),
        (dict(positions=[[0.0, 0.0], [2.0, 0.0]], radii=1.0, contacts=[[0, 0]]), "itself"),
        (dict(positions=[[0.0, 0.0], [2.0, 0.0]], radii=1.0, contacts=[[0, 5]]), "out of range"),
        (dict(positions=[[0.0, 0.0], [2.0, 0.0]], radii=1.0, contacts=[[1, 0]]), "a < b"),
        (
            dict(positions=[[0.0, 0.0], [2.0, 0.0]], radii=1.0, contacts=[[0, 1], [0, 1]]),
            "duplicate contacts",
        ),
        (dict(positions=[[0.0, 0.0, 0.0, 0.0]], radii=1.0), "dimension must be 2 or 3"),
        (dict(positions=[0.0, 1.0], radii=1.0), "shape"),
        (dict(positions=[[0.0, 0.0], [2.0, 0.0]], radii=[1.0, 1.0, 1.0]), "radii must have shape"),
        (dict(positions=[[0.0, 0.0], [0.0, 0.0]], radii=1.0), "same position"),
        (dict(positions=[[0.0, 0.0], [2.0, 0.0]], radii=1.0, contacts=[[0.5, 1]]), "integer"),
    ],
)
def test_bad_input_is_named(kwargs, match):
    with pytest.raises(PackingError, match=match):
        Packing.from_arrays(**kwargs)


def test_error_carries_indices():
    with pytest.raises(PackingError) as info:
        Packing.from_arrays([[0.0, 0.0], [2.0, 0.0], [4.0, 0.0]], [1.0, 0.0, -2.0])
    assert info.value.particles == (1, 2)


def test_overlap_limit():
    with pytest.raises(PackingError, match="overlap by more than"):
        Packing.from_arrays([[0.0, 0.0], [1.5, 0.0]], 1.0, max_overlap=0.1)


def test_pytree_round_trip_skips_validation():
    import jax

    pos, r = three_disks()
    p = Packing.from_arrays(pos, r, gap_tolerance=0.25)
    leaves, tree = jax.tree_util.tree_flatten(p)
    q = jax.tree_util.tree_unflatten(tree, leaves)
    assert q.contact_point_rule == "center_line" and q.gap_tolerance == 0.25
    np.testing.assert_array_equal(q.contacts, p.contacts)


# --------------------------------------------------------------------------- issue 10: scale


def _brute_force_contacts(pos, r, gap):
    i, j = np.triu_indices(len(r), 1)
    dist = np.linalg.norm(pos[j] - pos[i], axis=1)
    keep = dist - r[i] - r[j] <= gap
    return np.stack([i[keep], j[keep]], 1)


@pytest.mark.parametrize("unit", [1e-13, 1e-100, 1e100, 1e140])
def test_lattice_in_any_units(unit):
    # a touching hexagonal lattice in tiny or huge units: the same contacts, volume and
    # origin (in units of the radius); 1e-13 used to be rejected as "duplicate particles",
    # 1e140 with "origin must be finite"
    from jaxgran.packings import hexagonal_disks

    ref = hexagonal_disks(4, 4)
    pos, r = np.asarray(ref.positions) * unit, np.asarray(ref.radii) * unit
    p = Packing.from_arrays(pos, r, gap_tolerance=1e-9 * unit)
    np.testing.assert_array_equal(p.contacts, ref.contacts)
    v1 = float(Packing.from_arrays(pos / unit, r / unit, gap_tolerance=1e-9).volume)
    assert float(p.volume) / unit**2 == pytest.approx(v1, rel=1e-12)
    np.testing.assert_allclose(np.asarray(p.origin) / unit, pos.mean(0) / unit, rtol=1e-12)


@pytest.mark.parametrize("big", [1e154, 1e200, 1e300])
def test_coordinates_beyond_float64_squares_give_a_located_error(big):
    pos = np.array([[0.0, 0.0], [2.0, 0.0], [big, 0.0]])
    with pytest.raises(PackingError, match=r"coordinates above .* particle\(s\) \[2\]") as info:
        Packing.from_arrays(pos, 1.0)
    assert info.value.particles == (2,)


def test_detection_of_any_finite_coordinates_is_scale_aware():
    # detect_contacts itself (public) works in normalised coordinates: no cKDTree overflow
    pos = np.array([[0.0, 0.0], [2.0, 0.0], [5.0, 0.0]]) * 1e200
    assert detect_contacts(pos, np.full(3, 1e200)).tolist() == [[0, 1]]


@pytest.mark.parametrize("gap", [float("nan"), float("inf"), -float("inf"), "abc"])
def test_non_finite_gap_tolerance_is_an_error(gap):
    pos, r = three_disks()
    with pytest.raises(PackingError, match="gap_tolerance"):
        Packing.from_arrays(pos, r, gap_tolerance=gap)


def test_polydisperse_detection_matches_brute_force():
    # radii over six decades, one of them huge: the size classes find exactly the pairs
    rng = np.random.default_rng(3)
    pos = rng.uniform(0, 30, (300, 2))
    r = 10.0 ** rng.uniform(-3, 0, 300)
    r[17] = 1e3  # covers everything
    for gap in (0.0, 0.2, -0.05):
        np.testing.assert_array_equal(
            detect_contacts(pos, r, gap), _brute_force_contacts(pos, r, gap)
        )


def test_one_huge_radius_keeps_detection_bounded():
    # one radius typed as 1e6 among 4000 unit disks: the huge disk touches all, the others
    # only their neighbours (not every pair as candidates)
    rng = np.random.default_rng(0)
    pos = rng.uniform(0, 120, (4000, 2))
    r = np.full(4000, 1.0)
    normal = detect_contacts(pos, r)
    r[17] = 1e6
    tracemalloc.start()
    con = detect_contacts(pos, r)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    # memory bounded by the contacts found (every pair would take 128 MB as int64)
    assert peak < 2000 * (len(con) + len(r)), peak
    with17 = (con == 17).any(axis=1)
    assert with17.sum() == 3999
    np.testing.assert_array_equal(con[~with17], normal[~(normal == 17).any(axis=1)])


def test_gap_tolerance_that_reaches_every_pair_is_refused_before_building():
    rng = np.random.default_rng(0)
    pos = rng.uniform(0, 120, (3000, 2))
    with pytest.raises(PackingError, match=r"candidate pairs .* particle \d+ ") as info:
        Packing.from_arrays(pos, 1.0, gap_tolerance=1e300)
    assert len(info.value.particles) == 1
    # the bound can be raised on purpose
    assert len(detect_contacts(pos[:200], np.ones(200), 1e300, max_neighbours=200)) == 19900


@pytest.mark.parametrize("volume", ["abc", float("nan"), -1.0, 0.0, [1.0, 2.0]])
def test_bad_volume_is_a_packing_error(volume):
    pos, r = three_disks()
    with pytest.raises(PackingError, match="volume must be"):
        Packing.from_arrays(pos, r, volume=volume)


def test_row_keys_order_and_equality_match_numpy_unique_rows():
    from jaxgran.packing_checks import row_keys

    rng = np.random.default_rng(3)
    rows = np.c_[rng.integers(0, 50, 400), rng.integers(0, 50, 400), rng.integers(-2, 3, (400, 3))]
    rows = np.r_[rows, rows[:37]]  # duplicates
    for a in (rows, np.c_[rng.integers(0, 2**40, 300), rng.integers(-(2**40), 0, 300)]):
        keys = row_keys(a)
        np.testing.assert_array_equal(
            a[np.unique(keys, return_index=True)[1]], np.unique(a, axis=0)
        )
        _, inv = np.unique(a, axis=0, return_inverse=True)
        inv = inv.reshape(-1)
        assert np.array_equal(keys[:, None] == keys[None, :], inv[:, None] == inv[None, :])
