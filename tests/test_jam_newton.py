"""The Newton tail of the periodic jammer (jaxgran.packings.newton_tail, jam(method="newton")):
its Hessian against a finite difference of the forces, its minima against FIRE's."""

import numpy as np
import pytest
from test_jam import _mean_contact_force, _pair_forces

from jaxgran.errors import OptionError
from jaxgran.packings.newton_tail import contact_hessian, fire_newton, newton_tail
from jaxgran.packings.periodic_fire import PeriodicHarmonic
from jaxgran.packings.periodic_fire import fire as fast_fire
from jaxgran.packings.rattlers import rattler_mask
from jaxgran.periodic import jam, random_jammed


def _start(n: int, seed: int, phi: float = 0.88):
    """random_jammed's start: the harmonic system and positions (2, n)."""
    rng = np.random.default_rng(seed)
    rad = np.where(np.arange(n) < n // 2, 0.5, 0.7)
    L = float(np.sqrt(np.sum(np.pi * rad**2) / phi))
    system = PeriodicHarmonic(rad, np.array([L, L]), 0.4, 1.0)
    return system, rng.uniform(0.0, L, (2, n))


def _norms(F):
    return np.sqrt(np.sum(F * F, axis=0))


def test_hessian_is_the_derivative_of_the_forces():
    """H v = -(dF/dX) v by a central difference, on a partly relaxed state (many contacts,
    some almost touching); the difference step 1e-7 diameters keeps every contact's sign."""
    system, X = _start(300, 1)
    X, _, _ = fast_fire(system, X, ftol=1e-3, max_steps=5000)
    H, kbar = contact_hessian(system, X, transverse="all")
    assert H.shape == (600, 600)
    rng = np.random.default_rng(2)
    for _ in range(3):
        v = rng.normal(size=X.shape)
        e = 1e-7
        fd = (system.forces(X - e * v) - system.forces(X + e * v)) / (2.0 * e)
        assert np.abs(H @ v.T.ravel() - fd.T.ravel()).max() < 1e-6 * np.abs(fd).max()
    # symmetric, and zero on a rigid translation (periodic box)
    assert abs(H - H.T).max() < 1e-14 * abs(H).max()
    t = np.zeros(X.shape)
    t[0] = 1.0
    assert np.abs(H @ t.T.ravel()).max() < 1e-12 * abs(H).max()
    _, _, h = system._geometry(X)
    k = system.k[h > 0]
    assert kbar == pytest.approx(k.mean(), rel=1e-14)


def test_floppy_hessian_keeps_only_the_normal_part_on_rattler_contacts():
    """transverse="backbone" drops, on each contact touching a rattler, the transverse part
    -(k h / r)(I - n n^T) of its blocks [[K, -K], [-K, K]] (built here contact by contact)
    and keeps the exact blocks elsewhere."""
    system, X = _start(300, 0)
    X, _, _ = fast_fire(system, X, ftol=1e-3, max_steps=5000)
    exact, _ = contact_hessian(system, X, transverse="all")
    gn, _ = contact_hessian(system, X)
    D, r, h = system._geometry(X)
    on = np.nonzero(h > 0)[0]
    i, j = system.i[on], system.j[on]
    removed, _ = rattler_mask(np.stack([i, j], 1), 300, 3)
    touching = on[removed[i] | removed[j]]
    assert len(touching) >= 3  # the case is there
    expected = np.zeros((600, 600))
    for c in touching:
        n = D[:, c] / r[c]
        T = -system.k[c] * h[c] / r[c] * (np.eye(2) - np.outer(n, n))
        for p, q, sign in (
            (system.i[c], system.i[c], 1),
            (system.j[c], system.j[c], 1),
            (system.i[c], system.j[c], -1),
            (system.j[c], system.i[c], -1),
        ):
            expected[np.ix_([2 * p, 2 * p + 1], [2 * q, 2 * q + 1])] += sign * T
    diff = (exact - gn).toarray()
    assert np.abs(diff - expected).max() < 1e-13 * abs(exact).max()
    assert np.abs(expected).max() > 1e-4 * abs(exact).max()  # ~ h / r of the largest


def test_tail_reaches_the_tolerance_at_a_minimum_from_a_fire_state():
    """From FIRE's state at max force 1e-5 the tail gets every force below 1e-12 in a few
    Newton steps (FIRE needs hundreds more); the result is a minimum: the exact Hessian on
    the backbone (rattlers out) is positive semi-definite, its smallest eigenvalue >=
    -1e-10 of the largest (the two translations are its zero modes)."""
    system, X = _start(300, 4)
    X, F, _ = fast_fire(system, X, ftol=1e-5, max_steps=20000)
    assert 1e-6 < _norms(F).max() < 1e-5
    Y, G, ok, stats = newton_tail(system, X, ftol=1e-12)
    assert ok and _norms(G).max() < 1e-12 and stats.max_force == _norms(G).max()
    assert 1 <= stats.iterations <= 15 and stats.factorizations <= stats.iterations
    np.testing.assert_array_equal(G, system.forces(Y))
    assert system.energy(Y) <= system.energy(X)
    H, _ = contact_hessian(system, Y, transverse="all")
    _, _, h = system._geometry(Y)
    on = h > 0
    removed, _ = rattler_mask(np.stack([system.i[on], system.j[on]], 1), 300, 3)
    keep = np.nonzero(~np.repeat(removed, 2))[0]
    ev = np.linalg.eigvalsh(H[keep][:, keep].toarray())
    assert ev[0] >= -1e-10 * ev[-1]
    assert np.sum(ev < 1e-10 * ev[-1]) == 2  # the translations alone (a rigid backbone)


def test_fire_newton_falls_back_to_fire_from_far_away():
    """Handed over far from a minimum (max force 1e-2, rearrangements to come) the tail may
    stall; fire_newton then runs FIRE further and tries again, and ends at the tolerance."""
    system, X = _start(200, 5)
    Y, F, steps, stats = fire_newton(system, X, ftol=1e-12, switch=1e-2, max_steps=20000)
    assert _norms(F).max() < 1e-12
    assert stats.attempts >= 1 and steps > 0
    np.testing.assert_array_equal(F, system.forces(Y))


def test_newton_route_gives_a_force_balanced_packing_like_fast():
    """method="newton": every particle in force balance (dense check over every pair) to
    the tolerance; z and the pressure agree with method="fast" from the same seeds (the
    minima may differ: jamming is chaotic)."""
    stats = {"fast": [], "newton": []}
    for seed in range(3):
        for method in stats:
            res = random_jammed(300, seed=seed, method=method)
            p = res.packing
            x, rad = np.asarray(p.positions), np.asarray(p.radii)
            F, _ = _pair_forces(x, rad, np.diag(np.asarray(p.cell)))
            typical = _mean_contact_force(res)
            assert np.abs(F).max() <= 1e-12 + 1e-13 * typical
            assert res.max_force < 1e-12
            assert (res.newton_iterations > 0) == (method == "newton")
            stats[method].append((p.coordination_number(), res.pressure))
    fast_z, fast_p = np.array(stats["fast"]).T
    newton_z, newton_p = np.array(stats["newton"]).T
    assert abs(newton_z.mean() - fast_z.mean()) < 0.05 * fast_z.mean() / 4.0
    assert abs(newton_p.mean() - fast_p.mean()) < 0.1 * fast_p.mean()
    assert newton_z.min() > 4.0


def test_bad_options_raise():
    system, X = _start(50, 0)
    with pytest.raises(OptionError, match="lam > 0"):
        newton_tail(system, X, ftol=1e-12, lam=0.0)
    with pytest.raises(OptionError, match="max_iterations"):
        newton_tail(system, X, ftol=1e-12, max_iterations=0)
    with pytest.raises(OptionError, match="refactor_ratio"):
        newton_tail(system, X, ftol=1e-12, refactor_ratio=1.5)
    with pytest.raises(OptionError, match="'amd', 'metis', 'nesdis'"):
        newton_tail(system, X, ftol=1e-12, ordering="colamd")
    with pytest.raises(OptionError, match="near must be >= 0"):
        newton_tail(system, X, ftol=1e-12, near=-0.1)
    with pytest.raises(OptionError, match="'fire', 'fast', 'newton'"):
        jam(np.zeros((4, 2)), 0.5, [5.0, 5.0], method="Newton")


def test_newton_route_in_3d_is_force_balanced():
    """Spheres: the same tail (d = 3 blocks, rattlers below 4 contacts) ends every force
    below the tolerance, with FIRE's z and pressure."""
    res = random_jammed(250, dim=3, seed=2, method="newton")
    ref = random_jammed(250, dim=3, seed=2, method="fast")
    p = res.packing
    F, _ = _pair_forces(np.asarray(p.positions), np.asarray(p.radii), np.diag(np.asarray(p.cell)))
    assert np.abs(F).max() <= 1e-12 + 1e-13 * _mean_contact_force(res)
    assert res.newton_iterations > 0
    assert p.coordination_number() == pytest.approx(ref.packing.coordination_number(), rel=0.02)
    assert res.pressure == pytest.approx(ref.pressure, rel=0.05)


def test_factor_refuses_an_indefinite_matrix():
    """The positive-definiteness test the Levenberg shift relies on: an indefinite matrix
    gives None (not a silent LDL^T), a positive definite one a solve."""
    import scipy.sparse as sp

    from jaxgran.packings.newton_tail import _factor

    assert _factor(sp.csc_matrix(np.array([[1.0, 2.0], [2.0, 1.0]]))) is None
    solve = _factor(sp.csc_matrix(np.array([[2.0, 1.0], [1.0, 2.0]])))
    np.testing.assert_allclose(solve(np.array([3.0, 3.0])), [1.0, 1.0], rtol=1e-14)


@pytest.mark.parametrize("dim", [2, 3])
def test_pattern_assembly_is_the_lower_triangle_of_the_hessian(dim):
    """_Pattern (CHOLMOD's analysis kept between steps): its matrix is the lower triangle of
    contact_hessian's, explicit zeros on the near pairs not touching (the pattern holds
    more pairs than the contacts); the kept factor of it plus the shift solves the
    shifted (Gauss-Newton) Hessian; a contact outside the pattern is reported (None)."""
    sksparse = pytest.importorskip("sksparse.cholmod")
    import scipy.sparse as sp

    from jaxgran.packings.newton_tail import _contact_blocks, _Pattern

    if dim == 2:
        system, X = _start(300, 3)
    else:
        rng = np.random.default_rng(3)
        rad = np.where(np.arange(200) < 100, 0.5, 0.7)
        L = float(np.cbrt(np.sum(4.0 / 3.0 * np.pi * rad**3) / 0.7))
        system, X = PeriodicHarmonic(rad, np.full(3, L), 0.4, 1.0), rng.uniform(0, L, (3, 200))
    X, _, _ = fast_fire(system, X, ftol=1e-4, max_steps=20000)
    pattern = _Pattern(system, X, 0.05, "amd")
    i, j, K, kbar = _contact_blocks(system, X, "backbone")
    at = pattern.slots(i, j)
    assert at is not None and pattern.pairs > len(i)  # near pairs beyond the contacts
    A = pattern.assemble(i, j, K, at)
    H, _ = contact_hessian(system, X)
    scale = abs(H).max()
    assert abs(A - sp.tril(H)).max() < 1e-14 * scale
    assert A.nnz > sp.tril(H).nnz  # the explicit zeros are kept
    _, _, K, _ = _contact_blocks(system, X, "none")  # positive semi-definite
    pattern.factor.cholesky_inplace(pattern.assemble(i, j, K, at), beta=1e-3 * kbar)
    b = np.random.default_rng(0).normal(size=H.shape[0])
    x = pattern.factor(b)
    H, _ = contact_hessian(system, X, "none")
    residual = H @ x + 1e-3 * kbar * x - b
    assert np.abs(residual).max() < 1e-8 * np.abs(b).max()
    tight = _Pattern(system, X, 0.0, "amd")  # the contacts alone
    assert tight.slots(i, j) is not None and tight.pairs == len(i)
    outside = np.setdiff1d(pattern.keys, tight.keys)[:1]
    wider_i = np.concatenate([i, outside // system.n])
    wider_j = np.concatenate([j, outside % system.n])
    assert tight.slots(wider_i, wider_j) is None
    del sksparse


def test_kept_analysis_and_inexact_steps_reach_the_same_minimum():
    """The tail with CHOLMOD's analysis kept and inexact (preconditioned CG) steps against
    the tail factoring afresh every time (near=None, cg_iterations=0), from the same FIRE
    state: both reach the tolerance, at the same energy to 1e-9 relative, the new one with
    no more factorizations."""
    pytest.importorskip("sksparse.cholmod")
    system, X = _start(600, 0)
    X, _, _ = fast_fire(system, X, ftol=1e-6, max_steps=40000)
    runs = {}
    for name, options in (("fresh", dict(near=None, cg_iterations=0)), ("kept", {})):
        Y, G, ok, stats = newton_tail(system, X, ftol=1e-12, **options)
        assert ok and _norms(G).max() < 1e-12
        runs[name] = system.energy(Y), stats
    (e_fresh, fresh), (e_kept, kept) = runs["fresh"], runs["kept"]
    assert e_kept == pytest.approx(e_fresh, rel=1e-9)
    assert fresh.analyses == 0 and kept.analyses >= 1
    assert kept.factorizations <= fresh.factorizations


def test_a_tail_that_fails_returns_its_best_state():
    """Far from a minimum (FIRE stopped at max force 1e-2) the tail does not converge in 3
    steps; it returns the state with the least largest force it reached (never worse than
    the input's, its energy not above the input's) and that state's forces."""
    system, X = _start(200, 5)
    X, F, _ = fast_fire(system, X, ftol=1e-2, max_steps=20000)
    Y, G, ok, stats = newton_tail(system, X, ftol=1e-12, max_iterations=3)
    assert not ok
    assert stats.max_force == _norms(G).max() <= _norms(F).max()
    np.testing.assert_array_equal(G, system.forces(Y))
    assert system.energy(Y) <= system.energy(X) * (1.0 + 1e-12)


def test_fire_newton_goes_to_fire_alone_after_a_diverged_tail(monkeypatch):
    """A tail that reports its forces grew (NewtonStats.diverged) is not tried again:
    fire_newton runs FIRE alone to the tolerance (one attempt), from the tail's best state."""
    import jaxgran.packings.newton_tail as nt

    calls = []

    def diverging(system, X, *, ftol):
        calls.append(X.copy())
        return X, system.forces(X), False, nt.NewtonStats(iterations=2, diverged=True)

    monkeypatch.setattr(nt, "newton_tail", diverging)
    system, X = _start(200, 5)
    Y, F, steps, stats = fire_newton(system, X, ftol=1e-12, switch=1e-4, max_steps=20000)
    assert len(calls) == 1 and stats.attempts == 1 and stats.diverged
    assert _norms(F).max() < 1e-12 and steps > 0
    np.testing.assert_array_equal(F, system.forces(Y))
