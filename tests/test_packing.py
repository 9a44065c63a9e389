"""Packing construction, derived contact geometry and validation errors."""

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
    np.testing.assert_allclose(p1.gaps, [0.0, 0.2], atol=1e-12)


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
    np.testing.assert_allclose(p.fabric_tensor(), np.eye(2) / 2, atol=1e-12)
    np.testing.assert_allclose(np.sort(p.normal_angles()), [0, np.pi / 3, 2 * np.pi / 3])


def test_default_volume_is_hull_of_centers():
    pos = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0], [1.0, 1.0]])
    p = Packing.from_arrays(pos, 0.5, gap_tolerance=0.5)
    assert float(p.volume) == pytest.approx(4.0)
    np.testing.assert_allclose(p.origin, [1.0, 1.0], atol=1e-12)
    assert p.packing_fraction() == pytest.approx(5 * np.pi * 0.25 / 4.0)


def test_degenerate_centers_fall_back_to_particle_hull():
    p = Packing.from_arrays([[0.0, 0.0], [2.0, 0.0]], 1.0)
    # two unit disks, each sampled as a regular 32-gon with vertices at k pi/16 (so at
    # +-pi/2 too): the hull is the 2x2 rectangle between them plus two half 32-gons, i.e.
    # 4 + one 32-gon of area (32/2) sin(2 pi/32); the disks' own hull would be 4 + pi
    exact = 4.0 + 16.0 * np.sin(np.pi / 16)
    assert float(p.volume) == pytest.approx(exact, rel=1e-12)
    assert abs(exact - (4.0 + np.pi)) > 1e-3 * exact  # the sampling shows at this tolerance
    np.testing.assert_allclose(p.origin, [1.0, 0.0], atol=1e-12)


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
