"""Incremental loading of free packings (issue 13): two- and three-disk problems worked by
hand, 3D sliding, the linear limit against solve_discrete, frame invariance, errors."""

import numpy as np
import pytest

import jaxgran
from jaxgran.errors import ContactLawError, ConvergenceError, LoadError, OptionError
from jaxgran.incremental import FrictionalLaw, ParticleTarget, load_path
from jaxgran.incremental.contact import initial_state, return_map

KN, KS, G, MU = 2.0, 0.8, 0.05, 0.4


def _pair(d=2):
    pos = np.zeros((2, d))
    pos[1, 0] = 1.0
    return jaxgran.Packing.from_arrays(pos, 0.5, [[0, 1]], volume=1.0)


def _hold(particle, k, skip=()):
    return {(particle, c): 0.0 for c in range(k) if c not in skip}


def test_two_disks_pressed_then_sheared_slip_at_hand_value():
    """Disk 1 pressed by dn then sheared by ut: f_t = ks ut until ks ut = mu kn dn."""
    law = FrictionalLaw(kn=KN, ks=KS, G=G, mu=MU)
    dn = 0.01
    ut_slip = MU * KN * dn / KS  # 0.01
    path = [
        ParticleTarget(motions={**_hold(0, 3), (1, 0): -dn, (1, 1): 0.0, (1, 2): 0.0}, steps=2),
        ParticleTarget(motions={(1, 1): 2.0 * ut_slip}, steps=8),
    ]
    r = load_path(_pair(), law, path)
    f = np.asarray(r.final_state.f)[0]
    # contact force on particle a = 0, tension positive: compression f_x = -kn dn
    assert abs(f[0] + KN * dn) <= 1e-12 * KN * dn
    assert abs(f[1] - MU * KN * dn) <= 1e-12 * KN * dn  # sliding: mu |f_n|
    ut = np.concatenate([np.zeros(3), np.arange(1, 9) * 2.0 * ut_slip / 8])
    # sigma_xy = (1/V) l_x f_y with l = (1, 0), V = 1: the tangential force, hand values
    ft = np.minimum(KS * ut, MU * KN * dn)
    np.testing.assert_allclose(r.sigma[:, 0, 1], ft, rtol=1e-12, atol=1e-14 * KN * dn)
    assert r.sliding_fraction[5] == 0.0 and r.sliding_fraction[7] == 1.0
    # dissipation: mu |f_n| times the slip (ut - ut_slip), by hand
    diss = MU * KN * dn * np.maximum(ut - ut_slip, 0.0)
    np.testing.assert_allclose(r.dissipation, diss, rtol=1e-10, atol=1e-12 * diss.max())
    assert np.max(r.balance[1:]) < 1e-8


def test_rolling_resistance_limits_the_couple_at_hand_value():
    """Pressed by dn, the disks turned by -phi/2 and +phi/2 (rolling, no shear at the contact
    point): m = G phi until |m| = mu_r R* |f_n|, then the rolling slip dissipates."""
    mu_r = 0.2
    law = FrictionalLaw(kn=KN, ks=KS, G=G, mu=MU, mu_r=mu_r)
    dn = 0.01
    m_max = mu_r * 0.25 * KN * dn  # R* = 1/4
    phi = 2.0 * m_max / G
    path = [
        ParticleTarget(motions={**_hold(0, 3), (1, 0): -dn, (1, 1): 0.0, (1, 2): 0.0}, steps=1),
        ParticleTarget(motions={(0, 2): -0.5 * phi, (1, 2): 0.5 * phi}, steps=4),
    ]
    r = load_path(_pair(), law, path)
    f = np.asarray(r.final_state.f)[0]
    assert abs(f[1]) <= 1e-12 * KN * dn  # no shear force
    np.testing.assert_allclose(np.asarray(r.final_state.m)[0, 0], m_max, rtol=1e-12)
    assert r.sliding_fraction[2] == 0.0
    assert np.max(r.balance[1:]) < 1e-8
    assert r.dissipation[-1] == pytest.approx(m_max * (phi - m_max / G), rel=1e-10)


def _three_disks(P):
    pos = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    pk = jaxgran.Packing.from_arrays(pos, 0.5, [[0, 1], [1, 2]], volume=1.0)
    force = np.array([[-P, 0.0], [-P, 0.0]])  # compression on a: f . n = -P
    return pk, force


def test_disk_between_walls_opens_when_normal_force_would_turn_tensile():
    """Walls 0 and 2 held, both contacts pre-compressed by P; a load F on disk 1 along +x:
    u = F / (2 kn) until contact (0, 1) opens at F = 2 P, then u = P/kn + (F - 2P)/kn."""
    P = 0.3
    pk, force = _three_disks(P)
    law = FrictionalLaw(kn=KN, ks=KS, G=G, mu=MU)
    hold = {**_hold(0, 3), **_hold(2, 3)}
    loads = np.array([0.5, 1.2, 1.8, 2.2, 2.9, 3.5, 4.0]) * P  # not on the kink F = 2P
    path = [ParticleTarget(motions=hold, steps=1)] + [
        ParticleTarget(loads={(1, 0): F}, steps=1) for F in loads
    ]
    r = load_path(pk, law, path, force=force)
    u = np.where(loads <= 2 * P, loads / (2 * KN), P / KN + (loads - 2 * P) / KN)
    fn = -P - KN * u
    got = r.sigma[2:, 0, 0]  # sigma_xx = (f1 + f2)_x l_x / V
    hand = np.where(loads <= 2 * P, (-P + KN * u) + fn, fn)
    np.testing.assert_allclose(got, hand, rtol=1e-11)
    opened = r.open_fraction[2:]
    np.testing.assert_array_equal(opened, np.where(loads < 2 * P, 0.0, 0.5))
    assert np.max(r.balance[1:]) < 1e-8
    # the energy: no friction here, and each step starts and ends either side of the kink
    assert np.all(np.abs(r.dissipation) <= 1e-12 * np.max(r.stored_energy))


def test_gap_closes_into_new_contact():
    """A pair with a gap g: no force until the approach exceeds g, then kn (approach - g)."""
    pos = np.array([[0.0, 0.0], [1.1, 0.0]])
    pk = jaxgran.Packing.from_arrays(pos, 0.5, [[0, 1]], volume=1.0)
    law = FrictionalLaw(kn=KN, ks=KS, G=G, mu=MU)
    path = [
        ParticleTarget(motions={**_hold(0, 3), (1, 0): -0.2, (1, 1): 0.0, (1, 2): 0.0}, steps=4)
    ]
    r = load_path(pk, law, path)
    approach = np.arange(5) * 0.05
    hand = -KN * np.maximum(approach - 0.1, 0.0)
    np.testing.assert_allclose(r.sigma[:, 0, 0] / 1.1, hand, rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(r.open_fraction, [1, 1, 1, 0, 0])


def test_3d_pair_slides_along_the_tangential_motion():
    law = FrictionalLaw(kn=KN, ks=KS, G=G, mu=MU)
    dn = 0.01
    t = np.array([0.0, 0.6, 0.8])
    ut = 3.0 * MU * KN * dn / KS
    path = [
        ParticleTarget(motions={**_hold(0, 6), **_hold(1, 6), (1, 0): -dn}, steps=1),
        ParticleTarget(motions={(1, 1): ut * t[1], (1, 2): ut * t[2]}, steps=3),
    ]
    r = load_path(_pair(3), law, path)
    f = np.asarray(r.final_state.f)[0]
    np.testing.assert_allclose(f, [-KN * dn, *(MU * KN * dn * t[1:])], rtol=1e-12)
    assert r.sliding_fraction[-1] == 1.0 and r.sliding_fraction[2] == 0.0
    assert np.max(r.balance[1:]) < 1e-8


def test_consistent_tangent_equals_finite_differences_in_slip():
    """The autodiff tangent of the return mapping is the derivative of the mapped force."""
    n = np.array([[0.6, 0.8]])
    st = initial_state(n, force=-1.0 * n)
    law = FrictionalLaw(kn=KN, ks=2.0, G=G, mu=MU, mu_r=0.1)
    from jaxgran.incremental.contact import consistent_tangent

    dz = np.array([[0.3, -1.5, 3.0]])  # slides and rolls
    rstar = np.array([0.25])
    T = np.asarray(consistent_tangent(law, dz, st, n, rstar))[0]
    h = 1e-7
    fd = np.zeros((3, 3))
    for j in range(3):
        e = np.zeros((1, 3))
        e[0, j] = h
        fp, mp, *_ = return_map(law, dz + e, st, n, rstar)
        fm, mm, *_ = return_map(law, dz - e, st, n, rstar)
        fd[:, j] = (np.concatenate([fp[0], mp[0]]) - np.concatenate([fm[0], mm[0]])) / (2 * h)
    status = np.asarray(return_map(law, dz, st, n, rstar)[4])[0]
    assert status == 2
    np.testing.assert_allclose(T, fd, rtol=1e-6, atol=1e-7 * np.abs(T).max())
    assert abs(T - T.T).max() > 1e-3  # the slip tangent is not symmetric


def _random_free(seed=1):
    pos = []
    for i in range(4):
        for j in range(4):
            pos.append([i + 0.5 * (j % 2), j * np.sqrt(3) / 2])
    pos = np.array(pos)
    return jaxgran.Packing.from_arrays(pos, 0.5, gap_tolerance=1e-6)


def test_mu_infinite_no_opening_equals_linear_solve():
    pk = _random_free()
    law = FrictionalLaw(kn=KN, ks=KS, G=G, mu=np.inf, no_tension=0.0)
    N = pk.num_particles
    rng = np.random.default_rng(3)
    F = rng.normal(size=(N, 2))
    F -= F.mean(0)
    hold = {(0, c): 0.0 for c in range(3)}
    hold[(3, 1)] = 0.0
    loads = {(i, c): float(F[i, c]) for i in range(1, N) for c in range(2) if (i, c) != (3, 1)}
    r = load_path(pk, law, [ParticleTarget(motions=hold, loads=loads, steps=3)])
    presc = {(0, 0): 0.0, (0, 1): 0.0, (0, 2): 0.0, (3, 1): 0.0}
    Fl = F.copy()
    Fl[0] = 0.0
    Fl[3, 1] = 0.0
    sol = jaxgran.solve_discrete(pk, law.linear(), forces=Fl, prescribed=presc, fixed=None,
                                 solver="direct", warn_imbalance=False)  # fmt: skip
    q = np.asarray(r.x).reshape(N, 3)
    ref = np.concatenate([np.asarray(sol.u), np.asarray(sol.omega).reshape(N, 1)], axis=1)
    assert np.abs(q - ref).max() <= 1e-10 * np.abs(ref).max()


def test_frame_invariance_of_the_three_disk_problem():
    P = 0.3
    pk, force = _three_disks(P)
    a = 0.4
    Q = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    pk2 = jaxgran.Packing.from_arrays(np.asarray(pk.positions) @ Q.T, 0.5, [[0, 1], [1, 2]],
                                      volume=1.0)  # fmt: skip
    law = FrictionalLaw(kn=KN, ks=KS, G=G, mu=MU)
    F = np.array([0.5, 0.2])
    F2 = Q @ F
    hold = {**_hold(0, 3), **_hold(2, 3)}

    def run(p, frc, Fv):
        path = [ParticleTarget(motions=hold, steps=1),
                ParticleTarget(loads={(1, 0): Fv[0], (1, 1): Fv[1]}, steps=4)]  # fmt: skip
        return load_path(p, law, path, force=frc)

    r1, r2 = run(pk, force, F), run(pk2, force @ Q.T, F2)
    for s1, s2 in zip(r1.sigma, r2.sigma, strict=True):
        np.testing.assert_allclose(Q @ s1 @ Q.T, s2, rtol=1e-10, atol=1e-12 * P)
    np.testing.assert_array_equal(r1.sliding_fraction, r2.sliding_fraction)
    np.testing.assert_allclose(r1.dissipation, r2.dissipation, rtol=1e-9, atol=1e-14)


def test_convergence_error_names_increment_and_unbalance():
    law = FrictionalLaw(kn=KN, ks=KS, G=G, mu=MU)
    path = [ParticleTarget(motions={**_hold(0, 3), (1, 0): -0.01, (1, 2): 0.0}, loads={(1, 1): 0.1},
                           steps=1)]  # fmt: skip
    with pytest.raises(ConvergenceError, match=r"increment 1 .*unbalanced force"):
        load_path(_pair(), law, path, maxiter=1, max_cuts=1)


def test_bad_input():
    law = FrictionalLaw(kn=KN, ks=KS, G=G, mu=MU)
    with pytest.raises(LoadError, match="periodic"):
        load_path(_pair(), law, [jaxgran.incremental.isotropic(0.1)])
    with pytest.raises(LoadError, match="particle"):
        load_path(_pair(), law, [ParticleTarget(motions={(7, 0): 0.1})])
    with pytest.raises(OptionError, match="steps"):
        load_path(_pair(), law, [ParticleTarget(motions={(1, 0): 0.1}, steps=0)])
    with pytest.raises(ContactLawError, match="tensile"):
        load_path(_pair(), law, [], force=[[1.0, 0.0]])
    with pytest.raises(ContactLawError, match="mu"):
        load_path(_pair(), FrictionalLaw(kn=1.0, mu=-1.0), [])
    with pytest.raises(OptionError, match="parameter"):
        load_path(_pair(), law, [], sensitivities=("nope",))
