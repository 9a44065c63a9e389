"""Periodic packings: contacts through images, validation, lattices and the jammer."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxgran.errors import PackingError, ParseError
from jaxgran.periodic import (
    PeriodicPacking,
    cubic_lattice,
    detect_periodic_contacts,
    hexagonal_lattice,
    jam,
    jittered_hexagonal,
    minimum_images,
    random_jammed,
    remove_rattlers,
    square_lattice,
)


def brute_force_contacts(pos, rad, cell, tol, reach=4):
    """Every (a, b, image) with gap <= tol over image shifts in [-reach, reach]^d."""
    n, d = pos.shape
    out = set()
    for a in range(n):
        for b in range(a, n):
            for k in itertools.product(range(-reach, reach + 1), repeat=d):
                k = np.array(k)
                if a == b:
                    nz = np.nonzero(k)[0]
                    if len(nz) == 0 or k[nz[0]] < 0:
                        continue
                l = pos[b] + k @ cell - pos[a]
                if np.linalg.norm(l) - rad[a] - rad[b] <= tol:
                    out.add((a, b, *k.tolist()))
    return out


def as_set(con, img):
    return {(int(a), int(b), *map(int, k)) for (a, b), k in zip(con, img, strict=True)}


# --------------------------------------------------------------------------- detection


@pytest.mark.parametrize("seed", [0, 1])
def test_detection_matches_brute_force_in_an_oblique_cell(seed):
    rng = np.random.default_rng(seed)
    cell = np.array([[3.0, 0.0], [1.2, 2.5]])
    pos = rng.uniform(-2, 5, (9, 2))  # not wrapped: images are relative to these
    rad = rng.uniform(0.4, 0.8, 9)
    con, img = detect_periodic_contacts(pos, rad, cell, gap_tolerance=0.1)
    assert len(con) > 5
    assert as_set(con, img) == brute_force_contacts(pos, rad, cell, 0.1)


def test_detection_in_a_tiny_cell_finds_several_images_of_one_pair():
    # radii larger than the cell: a particle touches many of its own images
    cell = np.array([[1.0, 0.0, 0.0], [0.3, 1.1, 0.0], [0.0, 0.2, 0.9]])
    pos = np.array([[0.1, 0.2, 0.3], [0.6, 0.5, 0.4]])
    rad = np.array([0.7, 0.55])
    con, img = detect_periodic_contacts(pos, rad, cell, gap_tolerance=0.0)
    expected = brute_force_contacts(pos, rad, cell, 0.0, reach=3)
    assert as_set(con, img) == expected
    assert np.sum(con[:, 0] == con[:, 1]) > 3  # self-image contacts
    assert len({(a, b) for a, b, *_ in expected}) < len(expected)  # a pair through >1 image


def test_wrapping_keeps_the_branch_vectors():
    rng = np.random.default_rng(3)
    cell = np.diag([4.0, 5.0])
    pos = rng.uniform(0, 4, (12, 2))
    p0 = PeriodicPacking.from_arrays(pos, 0.7, cell, gap_tolerance=0.05, wrap=False)
    shifted = pos + rng.integers(-3, 4, (12, 2)) @ cell
    p1 = PeriodicPacking.from_arrays(shifted, 0.7, cell, gap_tolerance=0.05, wrap=False)
    p2 = PeriodicPacking.from_arrays(shifted, 0.7, cell, gap_tolerance=0.05, wrap=True)
    for p in (p1, p2):
        np.testing.assert_array_equal(np.asarray(p.contacts), np.asarray(p0.contacts))
        np.testing.assert_allclose(
            np.asarray(p.branch_vector), np.asarray(p0.branch_vector), atol=1e-12
        )
    assert np.all(np.asarray(p2.positions) >= 0) and np.all(np.asarray(p2.positions) < [4, 5])


def test_minimum_images_and_given_contacts():
    cell = np.diag([10.0, 10.0])
    pos = np.array([[0.5, 5.0], [9.6, 5.0], [5.0, 5.0]])
    img = minimum_images(pos, cell, [[0, 1], [0, 2]])
    np.testing.assert_array_equal(img, [[-1, 0], [0, 0]])
    p = PeriodicPacking.from_arrays(pos, 0.5, cell, contacts=[[0, 1]])
    np.testing.assert_allclose(np.asarray(p.branch_vector), [[-0.9, 0.0]], atol=1e-12)
    np.testing.assert_allclose(np.asarray(p.gaps), [-0.1], atol=1e-12)
    assert p.gap_tolerance is None


def test_contact_points_and_r_vectors():
    cell = np.diag([3.0, 3.0])
    pos = np.array([[0.2, 1.0], [2.6, 1.0]])  # touch through the x face, gap 0.1
    for rule, s in (("center_line", 0.3), ("gap_middle", 0.35)):
        p = PeriodicPacking.from_arrays(
            pos, [0.3, 0.2], cell, contact_point_rule=rule, gap_tolerance=0.2
        )
        assert p.num_contacts == 1
        np.testing.assert_array_equal(np.asarray(p.image), [[-1, 0]])
        np.testing.assert_allclose(np.asarray(p.contact_points), [[0.2 - s, 1.0]], atol=1e-12)
        np.testing.assert_allclose(
            np.asarray(p.r_ac - p.r_bc), np.asarray(p.branch_vector), atol=1e-12
        )


# --------------------------------------------------------------------------- lattices


def test_hexagonal_lattices():
    prim = hexagonal_lattice(primitive=True, radius=0.5)
    assert prim.num_particles == 1 and prim.num_contacts == 3
    assert np.all(np.asarray(prim.contacts) == 0)
    assert prim.coordination_number() == 6.0
    np.testing.assert_allclose(np.linalg.norm(np.asarray(prim.branch_vector), axis=1), 1.0)
    np.testing.assert_allclose(float(prim.volume), np.sqrt(3) / 2)
    rect = hexagonal_lattice(3, 2, radius=0.5)
    assert rect.num_particles == 12 and rect.num_contacts == 36
    np.testing.assert_array_equal(rect.contacts_per_particle(), 6)
    np.testing.assert_allclose(rect.fabric_tensor(), np.eye(2) / 2, atol=1e-12)
    np.testing.assert_allclose(rect.packing_fraction(), np.pi / (2 * np.sqrt(3)), rtol=1e-12)
    one = hexagonal_lattice(1, 1)  # 2 particles, self-image contacts along x
    assert one.num_contacts == 6 and one.coordination_number() == 6.0


def test_square_and_cubic_lattices():
    sq = square_lattice(2, 3)
    assert sq.num_contacts == 12 and np.all(sq.contacts_per_particle() == 4)
    sc = cubic_lattice(2, kind="simple")
    assert sc.num_particles == 8 and sc.coordination_number() == 6.0
    fcc = cubic_lattice(1, kind="fcc", radius=0.5)
    assert fcc.num_particles == 4 and fcc.coordination_number() == 12.0
    np.testing.assert_allclose(np.linalg.norm(np.asarray(fcc.branch_vector), axis=1), 1.0)
    np.testing.assert_allclose(fcc.packing_fraction(), np.pi / (3 * np.sqrt(2)), rtol=1e-12)


def test_jittered_hexagonal_is_deterministic_and_keeps_six_neighbours():
    a = jittered_hexagonal(5, 4, jitter=0.03, polydispersity=0.05, seed=7)
    b = jittered_hexagonal(5, 4, jitter=0.03, polydispersity=0.05, seed=7)
    np.testing.assert_array_equal(np.asarray(a.positions), np.asarray(b.positions))
    assert a.num_contacts == 3 * a.num_particles
    np.testing.assert_array_equal(a.contacts_per_particle(), 6)
    assert np.all(np.asarray(a.radii) <= 0.5)


# --------------------------------------------------------------------------- validation


def test_validation_errors_name_the_problem():
    cell = np.diag([2.0, 2.0])
    pos = np.array([[0.5, 0.5], [1.5, 0.5]])
    with pytest.raises(PackingError, match="singular"):
        PeriodicPacking.from_arrays(pos, 0.5, [[1.0, 0.0], [2.0, 0.0]])
    with pytest.raises(PackingError, match="3-dimensional"):
        PeriodicPacking.from_arrays(pos, 0.5, np.eye(3))
    with pytest.raises(PackingError, match="shape"):
        PeriodicPacking.from_arrays(pos, 0.5, np.ones((2, 3)))
    with pytest.raises(PackingError, match="positive"):
        PeriodicPacking.from_arrays(pos, [0.5, -1.0], cell)
    with pytest.raises(PackingError, match="NaN"):
        PeriodicPacking.from_arrays([[np.nan, 0.0], [1.0, 1.0]], 0.5, cell)
    with pytest.raises(PackingError, match="a <= b") as ei:
        PeriodicPacking.from_arrays(pos, 0.5, cell, [[1, 0]], [[0, 0]])
    assert ei.value.contacts == (0,)
    with pytest.raises(PackingError, match="itself with image 0"):
        PeriodicPacking.from_arrays(pos, 0.5, cell, [[0, 0]], [[0, 0]])
    with pytest.raises(PackingError, match="first non-zero"):
        PeriodicPacking.from_arrays(pos, 0.5, cell, [[0, 0]], [[-1, 0]])
    with pytest.raises(PackingError, match="duplicate"):
        PeriodicPacking.from_arrays(pos, 0.5, cell, [[0, 1], [0, 1]], [[0, 0], [0, 0]])
    with pytest.raises(PackingError, match="integers"):
        PeriodicPacking.from_arrays(pos, 0.5, cell, [[0, 1]], [[0.5, 0]])
    with pytest.raises(PackingError, match="out of range"):
        PeriodicPacking.from_arrays(pos, 0.5, cell, [[0, 5]], [[0, 0]])
    with pytest.raises(PackingError, match="coincident"):
        PeriodicPacking.from_arrays([[0.5, 0.5], [0.5, 0.5]], 0.5, cell, [[0, 1]], [[0, 0]])
    with pytest.raises(PackingError, match="overlap by more"):
        PeriodicPacking.from_arrays([[0.5, 0.5], [1.0, 0.5]], 0.5, cell, max_overlap=0.1)
    # the same pair through two different images is fine
    p = PeriodicPacking.from_arrays(pos, 0.5, cell, [[0, 1], [0, 1]], [[0, 0], [-1, 0]])
    np.testing.assert_allclose(np.asarray(p.branch_vector), [[1.0, 0.0], [-1.0, 0.0]])


def test_pytree_jit_and_npz_round_trip(tmp_path):
    p = jittered_hexagonal(2, 2, jitter=0.02, seed=1)
    leaves, tree = jax.tree_util.tree_flatten(p)
    q = jax.tree_util.tree_unflatten(tree, leaves)
    assert q.contact_point_rule == p.contact_point_rule
    mean_len = jax.jit(lambda pk: jnp.mean(jnp.linalg.norm(pk.branch_vector, axis=1)))(p)
    np.testing.assert_allclose(
        float(mean_len), np.mean(np.linalg.norm(np.asarray(p.branch_vector), axis=1))
    )
    path = tmp_path / "cell.npz"
    p.save_npz(path)
    r = PeriodicPacking.load_npz(path)
    for f in ("positions", "radii", "cell", "contacts", "image", "contact_points"):
        np.testing.assert_array_equal(np.asarray(getattr(r, f)), np.asarray(getattr(p, f)))
    assert r.gap_tolerance == p.gap_tolerance
    np.save(tmp_path / "bad.npy", np.zeros(3))
    np.savez(tmp_path / "bad.npz", positions=np.zeros((2, 2)))
    with pytest.raises(ParseError, match="missing"):
        PeriodicPacking.load_npz(tmp_path / "bad.npz")


# --------------------------------------------------------------------------- jamming


def harmonic_pair_forces(p, pairs, eps):
    """Net harmonic soft-sphere force on each particle from the pairs (a, b, *image) and
    each pair's virial r |f| (U = eps/2 (1 - r/sigma)^2, repulsive)."""
    pos, rad, cell = (np.asarray(a) for a in (p.positions, p.radii, p.cell))
    F = np.zeros_like(pos)
    vir = []
    for a, b, *k in pairs:
        l = pos[b] + np.array(k) @ cell - pos[a]
        r, sig = np.linalg.norm(l), rad[a] + rad[b]
        fm = eps / sig * (1.0 - r / sig)  # -U'(r)
        F[a] -= fm * l / r
        F[b] += fm * l / r
        vir.append(fm * r)
    return F, np.array(vir)


@pytest.fixture(scope="module")
def jammed2d():
    return random_jammed(48, seed=5)


def test_random_jammed_is_relaxed_stable_and_deterministic(jammed2d):
    res = jammed2d
    p = res.packing
    pos, rad, cell = (np.asarray(a) for a in (p.positions, p.radii, p.cell))
    # the packing fraction of the particles, by hand
    area = np.sum(np.pi * rad**2) / abs(np.linalg.det(cell))
    assert p.packing_fraction() == pytest.approx(area, rel=1e-12)
    cnt = p.contacts_per_particle()
    assert np.all((cnt == 0) | (cnt >= 3))  # rattlers have no contacts, others >= d + 1
    # the contacts are the overlapping pairs (found here by brute force over images), less
    # those of the particles remove_rattlers strips
    over = brute_force_contacts(pos, rad, cell, 0.0, reach=1)
    over = {
        c
        for c in over
        if np.linalg.norm(pos[c[1]] + np.array(c[2:]) @ cell - pos[c[0]]) < rad[c[0]] + rad[c[1]]
    }
    kept = {
        (int(a), int(b), *map(int, k))
        for (a, b), k in zip(np.asarray(p.contacts), np.asarray(p.image), strict=True)
    }
    assert kept <= over
    rattler = set(int(i) for i in res.rattlers)
    assert all(a in rattler or b in rattler for a, b, *_ in over - kept)

    # every particle is in force balance under the harmonic pair forces of its overlaps,
    # recomputed here from the pair list (not from the jammer's all-pairs gradient)
    F_all, _ = harmonic_pair_forces(p, over, res.energy_scale)
    F_kept, fr = harmonic_pair_forces(p, kept, res.energy_scale)
    scale = np.mean(fr / (2 * rad.mean()))  # a typical contact force
    assert np.abs(F_all).max() <= 1e-8 * scale
    assert np.abs(F_kept).max() <= 1e-8 * scale  # the dropped contacts carry no force
    # the pressure is the virial of those forces, -(1/(d V)) sum l . f
    assert res.pressure == pytest.approx(np.sum(fr) / (2 * abs(np.linalg.det(cell))), rel=1e-12)
    assert res.pressure > 0
    assert (
        4.0 <= p.coordination_number() * p.num_particles / (p.num_particles - len(res.rattlers)) < 6
    )
    again = random_jammed(48, seed=5)
    np.testing.assert_array_equal(np.asarray(again.packing.positions), np.asarray(p.positions))
    assert "FIRE" in res.describe()


def test_jam_from_a_compressed_lattice_and_rattler_removal():
    lat = jittered_hexagonal(3, 2, jitter=0.05, seed=2)
    res = jam(np.asarray(lat.positions), 0.53, np.diag(np.asarray(lat.cell)))
    pk = res.packing
    assert pk.num_contacts == 3 * pk.num_particles  # stays hexagonal
    pairs = [
        (int(a), int(b), *map(int, k))
        for (a, b), k in zip(np.asarray(pk.contacts), np.asarray(pk.image), strict=True)
    ]
    F, vir = harmonic_pair_forces(pk, pairs, res.energy_scale)
    assert np.all(vir > 0)  # every contact compressed
    assert np.abs(F).max() <= 1e-8 * vir.mean()  # and every particle balanced
    # a particle with two contacts loses them, then so may its neighbours
    pk = PeriodicPacking.from_arrays(
        [[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]], 0.5, [10.0, 10.0], gap_tolerance=1e-9
    )
    assert pk.num_contacts == 2
    assert remove_rattlers(pk).num_contacts == 0
    with pytest.raises(PackingError, match="orthogonal"):
        jam(np.zeros((2, 2)), 0.5, [[2.0, 0.0], [1.0, 2.0]])
