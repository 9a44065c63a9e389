"""The FIRE jammer of jaxgran.packings.jam: its neighbour list, its forces, its minima."""

import importlib.util
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxgran.errors import ConvergenceError, OptionError, PackingError
from jaxgran.packings.jam import SoftSpheres, fire, neighbour_pairs
from jaxgran.packings.periodic_fire import PeriodicHarmonic, spatial_order
from jaxgran.packings.periodic_fire import fire as fast_fire
from jaxgran.periodic import jam, jittered_hexagonal, random_jammed


def brute_force_pairs(x, rad, skin, box=None):
    """Pairs (i < j) with gap below skin, over every pair (nearest image in a box)."""
    dx = x[None, :, :] - x[:, None, :]
    if box is not None:
        dx -= box * np.round(dx / box)
    gap = np.linalg.norm(dx, axis=-1) - rad[:, None] - rad[None, :]
    i, j = np.nonzero(np.triu(gap < skin, k=1))
    return set(zip(i.tolist(), j.tolist(), strict=True))


@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("periodic", [False, True])
@pytest.mark.parametrize("poly", [0.0, 0.3])
def test_neighbour_list_equals_brute_force(d, periodic, poly):
    rng = np.random.default_rng(10 * d + int(periodic))
    n = 150 if d == 2 else 200
    box = np.array([9.0, 7.0, 8.0][:d])
    x = rng.uniform(0.0, 1.0, (n, d)) * box
    if periodic:  # positions outside the box too: the list wraps them
        x += rng.integers(-2, 3, (n, d)) * box
    rad = 0.5 * (1.0 + poly * rng.uniform(-1.0, 1.0, n))
    pairs = neighbour_pairs(x, rad, 0.4, box if periodic else None)
    ref = brute_force_pairs(x, rad, 0.4, box if periodic else None)
    assert len(ref) > n  # a test with something in it
    got = set(map(tuple, pairs.tolist()))
    assert got == ref
    assert len(pairs) == len(got)  # no pair twice
    assert np.all(np.diff(pairs[:, 0]) >= 0)  # sorted by i


def test_neighbour_list_refuses_a_box_too_small():
    with pytest.raises(PackingError, match="too small"):
        neighbour_pairs(np.zeros((2, 2)), np.full(2, 0.5), 0.2, np.array([2.0, 10.0]))
    with pytest.raises(PackingError, match="too small"):
        jam(np.zeros((2, 2)), 0.5, [1.9, 10.0])


def _numeric_forces(system, x, h=1e-6):
    """Minus the central-difference gradient of the system's energy."""
    F = np.zeros_like(x)
    for p in range(x.shape[0]):
        for k in range(x.shape[1]):
            e = []
            for s in (h, -h):
                y = x.copy()
                y[p, k] += s
                e.append(system.overlaps(y)[0])
            F[p, k] = -(e[0] - e[1]) / (2 * h)
    return F


@pytest.mark.parametrize("periodic", [False, True])
def test_forces_are_minus_the_energy_gradient(periodic):
    rng = np.random.default_rng(3)
    L = np.array([4.0, 3.5])
    x = rng.uniform(0.0, 1.0, (14, 2)) * L
    rad = rng.uniform(0.4, 0.6, 14)
    kw = {"periodic": True, "energy_scale": 2.5} if periodic else {"wall_stiffness": 4.0}
    system = SoftSpheres(rad, L, 0.2, **kw)
    F = system.forces(x)
    ref = _numeric_forces(system, x)
    assert np.abs(ref).max() > 0.1
    np.testing.assert_allclose(F, ref, atol=1e-7 * np.abs(ref).max())
    if periodic:  # pair forces only: they sum to zero
        assert np.abs(F.sum(0)).max() <= 1e-12 * np.abs(F).max()


def _pair_forces(x, rad, L, eps=1.0):
    """Net forces (N, d) of the harmonic pairs, every pair and nearest image (dense)."""
    dx = x[None, :, :] - x[:, None, :]
    dx -= L * np.round(dx / L)
    r = np.linalg.norm(dx, axis=-1)
    np.fill_diagonal(r, np.inf)
    sig = rad[:, None] + rad[None, :]
    fm = np.where(r < sig, eps / sig * (1.0 - r / sig), 0.0)  # -U'(r), repulsive
    return -np.einsum("ij,ijk->ik", fm / r, dx), fm


@pytest.mark.parametrize("dim", [2, 3])
def test_jammed_packing_is_in_force_balance(dim):
    res = random_jammed(400 if dim == 2 else 250, dim=dim, seed=7)
    p = res.packing
    x, rad = np.asarray(p.positions), np.asarray(p.radii)
    L = np.diag(np.asarray(p.cell))
    F, fm = _pair_forces(x, rad, L)
    typical = fm[fm > 0].mean()
    # every particle (rattlers: no force at all) to the jammer's tolerance, 1e-12 eps/sigma,
    # plus round-off of the sums; a typical contact force is about 1e-2
    assert typical > 1e-3
    assert np.abs(F).max() <= 1e-12 + 1e-13 * typical
    assert res.max_force <= 1e-12
    # the energy reported is that of the final state, summed over the pairs
    dx = x[None] - x[:, None]
    dx -= L * np.round(dx / L)
    sig = rad[:, None] + rad[None, :]
    ov = np.maximum(1.0 - np.linalg.norm(dx, axis=-1) / sig, 0.0)
    np.fill_diagonal(ov, 0.0)
    assert res.energy == pytest.approx(0.25 * np.sum(ov**2), rel=1e-10)


def _old_jammer():
    """benchmarks/jamming.py's copy of the dense all-pairs FIRE that jam() used to be."""
    path = Path(__file__).resolve().parents[1] / "benchmarks" / "jamming.py"
    spec = importlib.util.spec_from_file_location("jamming_benchmark", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod._old_fire


def test_old_and_new_jammers_reach_the_same_minimum():
    """From a compressed jittered lattice (one minimum, up to a translation, which neither
    jammer changes: the pair forces sum to zero)."""
    lat = jittered_hexagonal(4, 3, jitter=0.05, seed=4)
    x0 = np.asarray(lat.positions)
    L = np.diag(np.asarray(lat.cell))
    rad = np.full(len(x0), 0.53)
    new = jam(x0, rad, L)
    with jax.enable_x64(True):
        x, f, steps = _old_jammer()(
            jnp.asarray(x0), jnp.asarray(rad), jnp.asarray(L), 1e-12, max_steps=50000
        )
        x_old = np.asarray(x)
    assert 0 < int(steps) < 50000
    d = np.asarray(new.packing.positions) - x_old
    d -= L * np.round(d / L)
    np.testing.assert_allclose(d, 0.0, atol=1e-9)  # positions in radii of 0.53
    assert new.packing.num_contacts == 3 * len(x0)


def test_fire_stops_at_the_tolerance_and_counts_steps():
    rng = np.random.default_rng(0)
    L = np.array([6.0, 6.0])
    x = rng.uniform(0.0, 6.0, (30, 2))
    system = SoftSpheres(np.full(30, 0.55), L, 0.3, periodic=True, energy_scale=1.0)
    x1, F, steps = fire(system, x, ftol=1e-9, max_steps=20000)
    assert np.linalg.norm(F, axis=1).max() < 1e-9
    np.testing.assert_array_equal(F, system.forces(x1))
    _, F5, five = fire(system, x, ftol=1e-9, max_steps=5)
    assert five == 5 and np.linalg.norm(F5, axis=1).max() > 1e-9
    assert steps > 5


def test_jam_raises_when_fire_runs_out_of_steps():
    rng = np.random.default_rng(1)
    with pytest.raises(ConvergenceError, match="after 10 steps") as e:
        jam(rng.uniform(0.0, 5.0, (40, 2)), 0.5, [5.0, 5.0], max_steps=10)
    assert e.value.iterations == 10 and e.value.residual > 1e-12


def test_fast_route_has_the_energy_and_forces_of_soft_spheres():
    """periodic_fire's component layout against SoftSpheres' (N, d) one, and the forces
    against the central difference of its own energy."""
    rng = np.random.default_rng(5)
    L = np.array([6.0, 5.0])
    x = rng.uniform(-1.0, 2.0, (30, 2)) * L  # outside the box too: the list wraps them
    rad = rng.uniform(0.4, 0.7, 30)
    ref = SoftSpheres(rad, L, 0.3, periodic=True, energy_scale=2.5)
    fast = PeriodicHarmonic(rad, L, 0.3, 2.5)
    F_ref, F = ref.forces(x), fast.forces(x.T.copy()).T
    scale = np.abs(F_ref).max()
    assert scale > 0.1
    np.testing.assert_allclose(F, F_ref, atol=1e-13 * scale)
    assert fast.energy(x.T.copy()) == pytest.approx(ref.overlaps(x)[0], rel=1e-13)
    num = _numeric_forces(ref, x)  # the same energy, so the same central difference
    np.testing.assert_allclose(F, num, atol=1e-7 * scale)
    assert fast.evaluations == 1 and fast.rebuilds == 1


def test_fast_forces_on_two_threads_equal_the_one_thread_forces():
    """PeriodicHarmonic.forces with workers (the pair list in two halves on two threads,
    summed in a fixed order): the one-thread forces to 1e-13 of the largest, the same bits
    on every call (deterministic); FIRE with it reaches a force-balanced state."""
    rng = np.random.default_rng(7)
    n = 1500
    rad = np.where(np.arange(n) % 2, 0.7, 0.5)  # a 50:50 mixture in every prefix
    L = np.full(2, np.sqrt(np.sum(np.pi * rad**2) / 0.88))
    X = rng.uniform(0.0, L[0], (2, n))
    one, two = PeriodicHarmonic(rad, L, 0.4, 1.0), PeriodicHarmonic(rad, L, 0.4, 1.0)
    with ThreadPoolExecutor(1) as workers:
        F1, F2 = one.forces(X), two.forces(X, workers)
        assert len(two.i) > 2000
        scale = np.abs(F1).max()
        assert scale > 0.1
        np.testing.assert_allclose(F2, F1, rtol=0, atol=1e-13 * scale)
        assert np.array_equal(two.forces(X, workers), F2)
        m = 200
        small = PeriodicHarmonic(rad[:m], L * np.sqrt(m / n), 0.4, 1.0)
        Y, F, steps = fast_fire(
            small, X[:, :m] * np.sqrt(m / n), ftol=1e-12, max_steps=50000, workers=workers
        )
    D = np.take(Y, small.j, axis=1) - np.take(Y, small.i, axis=1) - small.shift
    h = small.sig - np.sqrt(np.einsum("an,an->n", D, D))
    typical = float(np.mean((small.k * small.sig * h)[h > 0]))  # mean contact force
    assert typical > 1e-3 and 0 < steps < 50000
    assert np.sqrt(np.einsum("an,an->n", F, F)).max() < 1e-12
    np.testing.assert_allclose(F, small.forces(Y), rtol=0, atol=1e-13 * typical)


def test_spatial_order_is_a_permutation_sorted_by_cells():
    """spatial_order: every particle once, cells (of edge >= cell) non-decreasing row-major,
    positions outside the box wrapped into it."""
    rng = np.random.default_rng(3)
    L = np.array([10.0, 7.0])
    x = rng.uniform(-1.0, 2.0, (500, 2)) * L
    p = spatial_order(x, L, 2.4)
    assert np.array_equal(np.sort(p), np.arange(500))
    nc = np.array([4, 2])  # 10 // 2.4, 7 // 2.4
    c = np.floor(np.mod(x[p], L) / (L / nc)).astype(int)
    key = c[:, 0] * nc[1] + c[:, 1]
    assert np.all(np.diff(key) >= 0) and key[0] == 0 and key[-1] == 7


def _mean_contact_force(res):
    p = res.packing
    a, b = np.asarray(p.contacts).T
    x, rad, cell = np.asarray(p.positions), np.asarray(p.radii), np.asarray(p.cell)
    r = np.linalg.norm(x[b] + np.asarray(p.image) @ cell - x[a], axis=1)
    sig = rad[a] + rad[b]
    return float(np.mean(res.energy_scale / sig * (1.0 - r / sig)))


def test_fast_route_gives_a_force_balanced_packing_like_fire():
    """method="fast": every particle in force balance (dense check, every pair) to the
    tolerance relative to the mean contact force, at the requested phi; z and the
    pressure within the spread of FIRE's over a few seeds."""
    stats = {"fire": [], "fast": []}
    for seed in range(3):
        for method in stats:
            res = random_jammed(300, seed=seed, method=method)
            p = res.packing
            x, rad = np.asarray(p.positions), np.asarray(p.radii)
            F, _ = _pair_forces(x, rad, np.diag(np.asarray(p.cell)))
            typical = _mean_contact_force(res)
            assert typical > 1e-3
            assert np.abs(F).max() <= 1e-12 + 1e-13 * typical
            assert res.max_force / typical < 1e-9
            assert p.packing_fraction() == pytest.approx(0.88, rel=1e-12)
            stats[method].append((p.coordination_number(), res.pressure, len(res.rattlers)))
    fire_z, fire_p, _ = np.array(stats["fire"]).T
    fast_z, fast_p, _ = np.array(stats["fast"]).T
    # z of a packing of 300 disks spreads by ~0.03 between seeds; the means agree well inside
    assert abs(fast_z.mean() - fire_z.mean()) < 0.05 * fire_z.mean() / 4.0
    assert abs(fast_p.mean() - fire_p.mean()) < 0.1 * fire_p.mean()
    assert fast_z.min() > 4.0  # isostatic 2d(N - rattlers)/N ~ 4 is the floor of jamming


def test_jam_refuses_an_unknown_method():
    with pytest.raises(OptionError, match="'fire', 'fast'"):
        jam(np.zeros((4, 2)), 0.5, [5.0, 5.0], method="lbfgs")
    with pytest.raises(OptionError, match="method"):
        random_jammed(8, method="FIRE")
