"""The discrete method (eqns 7-10): assembly, solvers, solve_discrete, singularity diagnosis,
hand-worked problems, invariances and the differentiable solve."""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxgran.conventions import dof_labels
from jaxgran.discrete import (
    CGSolver,
    DirectSolver,
    LoadImbalanceWarning,
    SparseOperator,
    assemble,
    dense_stiffness,
    differentiable_cg,
    solve_discrete,
    solve_displacements,
    solve_operator,
    stiffness_diagonal,
    stiffness_matvec,
    stiffness_pattern,
)
from jaxgran.errors import ContactLawError, ConvergenceError, LoadError, SingularSystemError
from jaxgran.kinematics import contact_deformation
from jaxgran.law import LinearContactLaw, stiffness_tensors
from jaxgran.packing import Packing

# --------------------------------------------------------------------------- packings


def hex_patch(nx: int = 4, ny: int = 3, jitter: float = 0.02, seed: int = 0) -> Packing:
    """A jittered hexagonal patch of unit-diameter disks, contacts within a 0.1 gap."""
    j, i = np.meshgrid(np.arange(ny), np.arange(nx), indexing="ij")
    pos = np.stack([(i + 0.5 * (j % 2)).ravel(), (j * np.sqrt(3) / 2).ravel()], 1)
    pos = pos + np.random.default_rng(seed).uniform(-jitter, jitter, pos.shape)
    return Packing.from_arrays(pos, 0.5, gap_tolerance=0.1)


def cubic_cluster(n=(3, 2, 2), jitter: float = 0.02, seed: int = 1) -> Packing:
    """A jittered simple-cubic cluster of unit-diameter spheres (nearest neighbors only)."""
    g = np.stack(np.meshgrid(*[np.arange(m) for m in n], indexing="ij"), -1).reshape(-1, 3)
    pos = g + np.random.default_rng(seed).uniform(-jitter, jitter, g.shape)
    return Packing.from_arrays(pos.astype(float), 0.5, gap_tolerance=0.1)


def random_packing(d: int, n: int = 10, seed: int = 3) -> Packing:
    pos = np.random.default_rng(seed).uniform(0.0, 2.5, (n, d))
    return Packing.from_arrays(pos, 0.5, gap_tolerance=0.4)


def law_for(p: Packing, seed: int = 0, **kw) -> LinearContactLaw:
    """Per-contact random constants (kn, ks, G > 0); 3D with distinct twisting Gn."""
    rng = np.random.default_rng(seed)
    M = p.num_contacts
    kn = rng.uniform(800, 1200, M)
    ks = rng.uniform(50, 150, M)
    G = rng.uniform(5, 15, M)
    if p.dim == 3:
        return LinearContactLaw(kn, ks, G, Gn=rng.uniform(1, 3, M), **kw)
    return LinearContactLaw(kn, ks, G, **kw)


def balanced_loads(p: Packing, seed: int = 0):
    """Random self-equilibrated forces and moments (net force and moment zero)."""
    rng = np.random.default_rng(seed)
    N, d = p.num_particles, p.dim
    r = 1 if d == 2 else 3
    f = rng.normal(size=(N, d))
    m = rng.normal(size=(N, r)) * 0.3
    f -= f.mean(axis=0)
    X = np.asarray(p.X)
    mom = (X[:, 0] * f[:, 1] - X[:, 1] * f[:, 0])[:, None] if d == 2 else np.cross(X, f)
    m -= (m + mom).sum(axis=0) / N
    return f, m


def rel(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return float(np.abs(a - b).max() / max(np.abs(b).max(), 1e-300))


# --------------------------------------------------------------------------- assembly


@pytest.mark.parametrize("d", [2, 3])
def test_sparse_stiffness_equals_dense_hessian(d):
    p = random_packing(d)
    law = law_for(p)
    assert p.num_contacts >= 8
    K = assemble(stiffness_pattern(p), p, law).toarray()
    Kd = dense_stiffness(p, law)
    assert K.shape == (p.num_particles * 3 * (d - 1),) * 2
    assert rel(K, Kd) < 1e-13
    assert np.array_equal(K, K.T)  # exactly symmetric
    # a nested-dissection pattern gives the same matrix, permuted
    pn = stiffness_pattern(p, ordering="nested_dissection")
    o = pn.dof_order
    assert rel(assemble(pn, p, law).toarray(), Kd[o][:, o]) < 1e-13
    assert rel(stiffness_diagonal(p, law), np.diag(Kd)) < 1e-13


@pytest.mark.parametrize("d", [2, 3])
def test_matvec_is_hessian_vector_product(d):
    p = random_packing(d)
    law = law_for(p)
    Kd = dense_stiffness(p, law)
    x = np.random.default_rng(0).normal(size=Kd.shape[0])
    with jax.enable_x64(True):
        y = np.asarray(jax.jit(stiffness_matvec(p, law))(jnp.asarray(x)))
    assert rel(y, Kd @ x) < 1e-13


def test_pattern_is_reused_when_constants_change():
    p = hex_patch()
    pat = stiffness_pattern(p)
    for s in range(2):
        law = law_for(p, seed=s)
        assert rel(assemble(pat, p, law).toarray(), dense_stiffness(p, law)) < 1e-13


def test_solve_pattern_cache_follows_the_contacts():
    """The cached nested-dissection pattern is reused for the same contacts (new constants),
    recomputed when the contacts change: the answer changes and equals a fresh solve."""
    from jaxgran.discrete import routes as solve_module

    p = hex_patch()
    f, m = balanced_loads(p)
    s1 = solve_discrete(p, law_for(p), forces=f, moments=m, solver="direct")
    pat = solve_module._cached_pattern(p)
    assert solve_module._cached_pattern(p.replace(radii=p.radii)) is pat  # same content
    # one contact fewer, same positions: a different stiffness and a new pattern
    q = Packing.from_arrays(p.positions, 0.5, np.asarray(p.contacts)[1:])
    law_q = law_for(q)
    s2 = solve_discrete(q, law_q, forces=f, moments=m, solver="direct")
    assert solve_module._cached_pattern(q) is not pat
    assert rel(s2.u, s1.u) > 1e-6
    solve_module._nd_pattern.cache_clear()  # a fresh solve, pattern recomputed from scratch
    s3 = solve_discrete(q, law_q, forces=f, moments=m, solver="direct")
    assert rel(s2.u, s3.u) < 1e-12 and rel(s2.omega, s3.omega) < 1e-12
    # and back to the first packing: its answer again
    s4 = solve_discrete(p, law_for(p), forces=f, moments=m, solver="direct")
    assert rel(s4.u, s1.u) < 1e-12


@pytest.mark.parametrize("p, zeros", [(hex_patch(), 3), (cubic_cluster(), 6)])
def test_connected_packing_has_exactly_the_rigid_body_zero_modes(p, zeros):
    law = law_for(p)
    ev = np.linalg.eigvalsh(dense_stiffness(p, law))
    tiny = 1e-10 * ev[-1]
    assert ev[0] > -tiny  # positive semidefinite
    assert int(np.sum(np.abs(ev) < tiny)) == zeros
    assert ev[zeros] > 1e-6 * ev[-1]


def test_nested_dissection_is_a_post_ordered_tree():
    from jaxgran.discrete.ordering import nested_dissection, post_order_index

    # post-order of a depth-2 tree (heap ids 0..6): 3, 4, 1, 5, 6, 2, 0
    lev, lab = np.array([0, 1, 1, 2, 2, 2, 2]), np.array([0, 0, 1, 0, 1, 2, 3])
    assert post_order_index(lev, lab, 2).tolist() == [6, 2, 5, 0, 1, 3, 4]
    pos = np.random.default_rng(0).uniform(0, 12, (300, 2))
    p = Packing.from_arrays(pos, 0.5, gap_tolerance=0.2)
    order, node, depth = nested_dissection(pos, np.asarray(p.contacts), 4, return_tree=True)
    assert np.array_equal(np.sort(order), np.arange(300))
    nodes = node[order]
    runs = nodes[np.r_[True, np.diff(nodes) != 0]]
    assert len(runs) == len(np.unique(nodes))  # each node's particles are contiguous
    # contacts join a node only to itself, an ancestor or a descendant
    a, b = node[np.asarray(p.contacts)].T
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    while np.any(hi > lo):
        hi = np.where(hi > lo, (hi - 1) // 2, hi)
    assert np.array_equal(hi, lo)


def test_law_of_wrong_length_is_rejected():
    p = hex_patch()
    with pytest.raises(ContactLawError, match=str(p.num_contacts)):
        solve_discrete(p, LinearContactLaw(1000.0, np.ones(p.num_contacts + 1), 1.0))


# --------------------------------------------------------------------------- solved states


def _check_state(sol, tol=1e-10):
    assert sol.stats.status == "converged"
    assert sol.residual < tol
    assert sol.energy_total == pytest.approx(sol.external_work, rel=tol)
    assert sol.energy_total == pytest.approx(sol.energy_stretch + sol.energy_rotation, rel=1e-14)
    a, b = sol.stress_measures(), sol.stress_from_loads()
    floor = 1e-13 * max(np.abs(np.asarray(getattr(b, n))).max() for n in ("sigma", "T", "M"))
    for name in ("sigma", "T", "M"):
        x, y = np.asarray(getattr(a, name)), np.asarray(getattr(b, name))
        assert np.abs(x - y).max() <= tol * np.abs(y).max() + floor, name


@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("solver", ["direct", "cg"])
def test_solved_state_is_in_equilibrium(d, solver):
    p = hex_patch() if d == 2 else cubic_cluster()
    law = law_for(p)
    f, m = balanced_loads(p)
    sol = solve_discrete(p, law, forces=f, moments=m, solver=solver, tol=1e-12)
    _check_state(sol)
    assert sol.stats.solver == solver
    assert sol.load_imbalance.balanced
    # the centroid particle is held, and carries (almost) no reaction under balanced loads
    c = int(np.argmin(np.linalg.norm(np.asarray(p.X), axis=1)))
    assert sol.constrained[c].all() and sol.constrained.sum() == sol.constrained.shape[1]
    assert np.abs(sol.u[c]).max() == 0.0 and np.abs(sol.omega[c]).max() == 0.0
    assert np.abs(sol.reactions).max() < 1e-9 * np.abs(f).max()
    # contact forces are those of the contact law: f = K delta, m = G theta (tension positive)
    assert sol.contact_forces.shape == (p.num_contacts, d)
    assert sol.contact_couples.shape == (p.num_contacts, 1 if d == 2 else 3)
    _check_contact_law_and_particle_balance(sol, p, law, f, m)


def _check_contact_law_and_particle_balance(sol, p, law, f, m, tol=1e-9):
    """f^c = K^c delta^c and m^c = G^c theta^c recomputed from the solved motions, and every
    particle in force and moment equilibrium under its applied loads, its reaction and the
    contact forces/couples (on a: +f, +r^ac x f + m; on b: -f, -(r^bc x f) - m)."""
    with jax.enable_x64(True):  # pure functions: float64 whatever the global setting
        K, Gt = (np.asarray(t) for t in stiffness_tensors(law, p.normals))
        delta, theta = (np.asarray(t) for t in contact_deformation(p, sol.u, sol.omega))
    fc = np.einsum("cij,cj->ci", K, delta)
    mc = np.einsum("cij,cj->ci", Gt, theta)
    fscale = np.abs(fc).max()
    assert np.abs(np.asarray(sol.contact_forces) - fc).max() <= 1e-12 * fscale
    assert np.abs(np.asarray(sol.contact_couples) - mc).max() <= 1e-12 * np.abs(mc).max()

    def cr(r, v):
        return (r[:, 0] * v[:, 1] - r[:, 1] * v[:, 0])[:, None] if p.dim == 2 else np.cross(r, v)

    a, b = np.asarray(p.contacts).T
    ra, rb = np.asarray(p.r_ac), np.asarray(p.r_bc)
    net_f = np.array(f, dtype=float)
    net_m = np.array(m, dtype=float)
    np.add.at(net_f, a, fc)
    np.add.at(net_f, b, -fc)
    np.add.at(net_m, a, cr(ra, fc) + mc)
    np.add.at(net_m, b, -cr(rb, fc) - mc)
    R = np.asarray(sol.reactions)
    net_f += R[:, : p.dim]
    net_m += R[:, p.dim :]
    mscale = max(np.abs(mc).max(), np.abs(cr(ra, fc)).max())
    assert np.abs(net_f).max() <= tol * fscale
    assert np.abs(net_m).max() <= tol * mscale


def test_cg_agrees_with_direct():
    p = hex_patch()
    law = law_for(p)
    f, m = balanced_loads(p, seed=2)
    a = solve_discrete(p, law, forces=f, moments=m, solver="direct")
    b = solve_discrete(p, law, forces=f, moments=m, solver="cg", tol=1e-12)
    assert b.stats.iterations > 1
    assert rel(b.u, a.u) < 1e-8 and rel(b.omega, a.omega) < 1e-8
    assert rel(b.contact_forces, a.contact_forces) < 1e-8


def test_cg_with_too_few_iterations_raises():
    p = hex_patch()
    law = law_for(p)
    f, m = balanced_loads(p)
    with pytest.raises(ConvergenceError) as e:
        solve_discrete(p, law, forces=f, moments=m, solver=CGSolver(maxiter=3))
    assert e.value.iterations == 3 and e.value.residual > 1e-6
    sol = solve_discrete(
        p, law, forces=f, moments=m, solver=CGSolver(maxiter=3, raise_on_failure=False)
    )
    assert sol.stats.status == "failed" and sol.stats.iterations == 3


def test_solve_operator_with_operators_and_solvers():
    p = hex_patch()
    K = assemble(stiffness_pattern(p), p, law_for(p)).tocsr()
    K = K + 1e-3 * np.abs(K).max() * __import__("scipy").sparse.eye(K.shape[0])  # SPD
    b = np.random.default_rng(0).normal(size=K.shape[0])
    t0 = time.perf_counter()
    x1, s1 = solve_operator(SparseOperator(K), b, solver=DirectSolver())
    elapsed = time.perf_counter() - t0
    x2, s2 = solve_operator(SparseOperator(K), b, solver="cg", tol=1e-12)
    assert s1.solver == "direct" and s2.solver == "cg"
    assert s1.residual < 1e-13 and s2.residual < 1e-11
    assert rel(x2, x1) < 1e-9
    assert 0 < s1.wall_time <= elapsed and s2.iterations > 0  # seconds, within the call


# --------------------------------------------------------------------------- hand-worked


def two_disks():
    return Packing.from_arrays([[0.0, 0.0], [1.0, 0.0]], 0.5, volume=1.0)


KN, KS, G, P = 1000.0, 100.0, 10.0, 2.0


def test_two_disks_pulled_apart():
    # Disks a (fixed) at (0,0) and b at (1,0), radius 0.5, contact point c = (0.5, 0),
    # n = x. Pull b with P along x: only the normal spring works, delta = u_b (x), the force
    # on b, -kn u_bx, balances P: u_bx = P / kn; the contact force on a is +P (tension).
    sol = solve_discrete(two_disks(), LinearContactLaw(KN, KS, G), forces={1: [P, 0.0]}, fixed=[0])
    assert sol.u[1] == pytest.approx([P / KN, 0.0], abs=1e-12 * P / KN)  # zero: of P / kn
    assert sol.omega[1, 0] == pytest.approx(0.0, abs=1e-12 * P / KN / 0.5)  # of u / r
    assert sol.contact_forces[0] == pytest.approx([P, 0.0], rel=1e-14)
    assert sol.reactions[0] == pytest.approx([-P, 0.0, 0.0], rel=1e-14)
    assert sol.energy_total == pytest.approx(P**2 / (2 * KN), rel=1e-14)
    _check_state(sol)


def test_two_disks_pushed_sideways():
    # Push b with P along y. r^bc = c - X^b = (-0.5, 0), so
    # delta_y = u_by + (omega_b x r^bc)_y = u_by - 0.5 omega_b and theta = omega_b.
    # On b the contact gives -f = -(ks delta_y) along y and the couple -G theta; its moment
    # about b's center is r^bc x (-f) = +0.5 ks delta_y. Equilibrium of b:
    #   P - ks (u_by - 0.5 w) = 0          (force, y)
    #   0.5 ks (u_by - 0.5 w) - G w = 0     (moment, z)
    # so ks delta_y = P, w = 0.5 P / G, u_by = P / ks + 0.25 P / G.
    sol = solve_discrete(two_disks(), LinearContactLaw(KN, KS, G), forces={1: [0.0, P]}, fixed=[0])
    w = 0.5 * P / G
    assert sol.omega[1, 0] == pytest.approx(w, rel=1e-14)
    assert sol.u[1] == pytest.approx([0.0, P / KS + 0.25 * P / G], rel=1e-14)
    assert sol.contact_forces[0] == pytest.approx([0.0, P], rel=1e-14)
    assert sol.contact_couples[0, 0] == pytest.approx(G * w, rel=1e-14)
    # energy: stretch P^2 / (2 ks), rotation G w^2 / 2
    assert sol.energy_stretch == pytest.approx(P**2 / (2 * KS), rel=1e-14)
    assert sol.energy_rotation == pytest.approx(0.5 * G * w**2, rel=1e-14)
    # the support carries -P and the moment of P about it: -1 * P
    assert sol.reactions[0] == pytest.approx([0.0, -P, -P], rel=1e-14)
    _check_state(sol)


def test_three_disk_cantilever_chain():
    # Disks 0 (fixed), 1, 2 at x = 0, 1, 2 (radius 0.5), contacts c1 = (0,1) at x = 0.5 and
    # c2 = (1,2) at x = 1.5. Load P along y on disk 2. Statics first (forces on a):
    #   disk 2: f2_y = P, and its moment 0.5 P = m2 (couple of c2);
    #   disk 1: f1 = f2, and m1 = m2 + 0.5 f2 + 0.5 f1 = 1.5 P (root moment: P times the
    #           lever 1.5 from c1 to the load).
    # Kinematics: theta1 = w1 = m1 / G, theta2 = w2 - w1 = m2 / G;
    #   delta1_y = u1y - 0.5 w1 = P / ks; delta2_y = (u2y - 0.5 w2) - (u1y + 0.5 w1) = P / ks.
    # Hence w1 = 1.5 P/G, w2 = 2 P/G, u1y = P/ks + 0.75 P/G, u2y = 2 P/ks + 2.5 P/G.
    # A pull Q along x gives u1x = Q/kn, u2x = 2 Q/kn.
    p = Packing.from_arrays([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]], 0.5, volume=1.0)
    Q = 3.0
    sol = solve_discrete(p, LinearContactLaw(KN, KS, G), forces={2: [Q, P]}, fixed=[0])
    assert sol.omega[:, 0] == pytest.approx([0.0, 1.5 * P / G, 2 * P / G], rel=1e-13)
    assert sol.u[:, 1] == pytest.approx(
        [0.0, P / KS + 0.75 * P / G, 2 * P / KS + 2.5 * P / G], rel=1e-13
    )
    assert sol.u[:, 0] == pytest.approx([0.0, Q / KN, 2 * Q / KN], rel=1e-13)
    assert sol.contact_couples[:, 0] == pytest.approx([1.5 * P, 0.5 * P], rel=1e-13)
    assert sol.contact_forces == pytest.approx(np.array([[Q, P], [Q, P]]), rel=1e-13)
    _check_state(sol)


def test_prescribed_displacement_and_reaction():
    # a fixed, u_bx prescribed: the spring stretches by e; reaction at b is kn e, at a -kn e.
    e = 0.01
    law = LinearContactLaw(KN, KS, G)
    for presc in (
        {(1, 0): e},
        {(1, "u_x"): e},
        np.array([[np.nan] * 3, [e, np.nan, np.nan]]),
    ):
        sol = solve_discrete(two_disks(), law, prescribed=presc, fixed=[0])
        assert sol.u[1] == pytest.approx([e, 0.0], abs=1e-13 * e)
        assert sol.reactions[1] == pytest.approx([KN * e, 0.0, 0.0], rel=1e-14)
        assert sol.reactions[0, 0] == pytest.approx(-KN * e, rel=1e-14)
        assert sol.contact_forces[0, 0] == pytest.approx(KN * e, rel=1e-14)  # tension > 0
        assert sol.constrained[1].tolist() == [True, False, False]
        _check_state(sol)


def test_unbalanced_loads_warn_and_report_imbalance():
    p = hex_patch()
    law = law_for(p)
    f = np.zeros((p.num_particles, 2))
    f[3] = [1.0, 2.0]
    with pytest.warns(LoadImbalanceWarning):
        sol = solve_discrete(p, law, forces=f)
    assert not sol.load_imbalance.balanced
    assert sol.load_imbalance.force == pytest.approx([1.0, 2.0])
    X = np.asarray(p.X)[3]
    assert sol.load_imbalance.moment == pytest.approx([X[0] * 2.0 - X[1] * 1.0])
    # the fixed particle carries the whole imbalance
    assert sol.reactions[:, :2].sum(axis=0) == pytest.approx([-1.0, -2.0], rel=1e-12)
    _check_state(sol)


# --------------------------------------------------------------------------- invariances


def test_planar_3d_packing_reproduces_2d():
    p2 = hex_patch(seed=5)
    N, M = p2.num_particles, p2.num_contacts
    rng = np.random.default_rng(7)
    kn, ks, g = rng.uniform(800, 1200, M), rng.uniform(50, 150, M), rng.uniform(5, 15, M)
    f, m = balanced_loads(p2, seed=4)
    s2 = solve_discrete(p2, LinearContactLaw(kn, ks, g), forces=f, moments=m)
    origin = np.append(np.asarray(p2.origin), 0.0)
    pos3 = np.concatenate([np.asarray(p2.positions), np.zeros((N, 1))], 1)
    p3 = Packing.from_arrays(
        pos3, 0.5, np.asarray(p2.contacts), volume=float(p2.volume), origin=origin
    )
    # Gs = Gt = g (any in-plane frame); the twisting Gn does not act on in-plane rotations
    law3 = LinearContactLaw(kn, ks, g, Gn=rng.uniform(1, 3, M))
    held = np.full((N, 6), np.nan)
    held[:, [2, 3, 4]] = 0.0  # u_z, omega_x, omega_y
    f3 = np.concatenate([f, np.zeros((N, 1))], 1)
    m3 = np.concatenate([np.zeros((N, 2)), m], 1)
    s3 = solve_discrete(p3, law3, forces=f3, moments=m3, prescribed=held)
    assert rel(s3.u[:, :2], s2.u) < 1e-10
    assert rel(s3.omega[:, 2:], s2.omega) < 1e-10
    assert np.abs(s3.u[:, 2]).max() == 0.0 and np.abs(s3.omega[:, :2]).max() == 0.0
    assert rel(s3.contact_forces[:, :2], s2.contact_forces) < 1e-10
    assert rel(s3.contact_couples[:, 2:], s2.contact_couples) < 1e-10
    assert s3.energy_total == pytest.approx(float(s2.energy_total), rel=1e-10)
    assert rel(s3.stress_measures().sigma[:2, :2], s2.stress_measures().sigma) < 1e-10


def _rotation_3d(seed=0):
    q, _ = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    return q * np.sign(np.linalg.det(q))


def test_frame_invariance_2d():
    p = hex_patch()
    law = law_for(p)
    f, m = balanced_loads(p, seed=1)
    a = 0.7
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    s0 = solve_discrete(p, law, forces=f, moments=m)
    pr = Packing.from_arrays(np.asarray(p.positions) @ R.T + 3.0, 0.5, np.asarray(p.contacts))
    s1 = solve_discrete(pr, law, forces=f @ R.T, moments=m)
    assert rel(s1.u, s0.u @ R.T) < 1e-9
    assert rel(s1.omega, s0.omega) < 1e-9  # 2D: omega_z unchanged
    assert rel(s1.contact_forces, s0.contact_forces @ R.T) < 1e-9
    assert rel(s1.contact_couples, s0.contact_couples) < 1e-9


def test_frame_invariance_3d():
    p = cubic_cluster()
    law = law_for(p)  # ks = kt, Gs = Gt: the tangent frame does not matter
    f, m = balanced_loads(p, seed=1)
    R = _rotation_3d(2)
    s0 = solve_discrete(p, law, forces=f, moments=m)
    pr = Packing.from_arrays(np.asarray(p.positions) @ R.T - 1.0, 0.5, np.asarray(p.contacts))
    s1 = solve_discrete(pr, law, forces=f @ R.T, moments=m @ R.T)
    assert rel(s1.u, s0.u @ R.T) < 1e-9
    assert rel(s1.omega, s0.omega @ R.T) < 1e-9
    assert rel(s1.contact_forces, s0.contact_forces @ R.T) < 1e-9
    assert rel(s1.contact_couples, s0.contact_couples @ R.T) < 1e-9


# --------------------------------------------------------------------------- bad input


def test_rattler_is_named():
    p0 = hex_patch()
    pos = np.vstack([np.asarray(p0.positions), [[20.0, 20.0]]])
    p = Packing.from_arrays(pos, 0.5, gap_tolerance=0.1)
    with pytest.raises(SingularSystemError, match=str(p.num_particles - 1)) as e:
        solve_discrete(p, LinearContactLaw(KN, KS, G))
    assert e.value.kind == "rattler" and e.value.particles == (p.num_particles - 1,)


def test_unsupported_packing():
    p = hex_patch()
    with pytest.raises(SingularSystemError, match="no constrained dof") as e:
        solve_discrete(p, LinearContactLaw(KN, KS, G), fixed=None)
    assert e.value.kind == "unsupported"
    assert e.value.particles == tuple(range(p.num_particles))
    # one dof held is not enough either
    with pytest.raises(SingularSystemError, match="too few") as e:
        solve_discrete(p, LinearContactLaw(KN, KS, G), fixed=None, prescribed={(0, 0): 0.0})
    assert e.value.kind == "unsupported"
    # two translations of one particle and one of another stop all three rigid motions
    sol = solve_discrete(
        p, LinearContactLaw(KN, KS, G), fixed=None, prescribed={(0, 0): 0, (0, 1): 0, (3, 1): 0}
    )
    _check_state(sol)


def test_second_cluster_without_support_is_named():
    p0 = hex_patch(3, 2)
    n0 = p0.num_particles
    pos = np.vstack([np.asarray(p0.positions), np.asarray(p0.positions) + [10.0, 0.0]])
    p = Packing.from_arrays(pos, 0.5, gap_tolerance=0.1)
    with pytest.raises(SingularSystemError) as e:
        solve_discrete(p, LinearContactLaw(KN, KS, G), fixed=[0])
    assert e.value.kind == "unsupported"
    assert e.value.particles == tuple(range(n0, 2 * n0))
    assert str(n0) in str(e.value)
    sol = solve_discrete(p, LinearContactLaw(KN, KS, G), fixed=[0, n0])
    _check_state(sol)


def test_rotations_without_stiffness_are_a_mechanism():
    # ks = 0 and G = 0 on the center line: nothing resists the particle rotations
    p = hex_patch()
    with pytest.raises(SingularSystemError, match="omega_z") as e:
        solve_discrete(p, LinearContactLaw(KN, 0.0, 0.0))
    assert e.value.kind == "mechanism"
    c = int(np.argmin(np.linalg.norm(np.asarray(p.X), axis=1)))
    assert set(e.value.particles) == set(range(p.num_particles)) - {c}


def test_hidden_mechanism_is_caught_by_the_factorization():
    # a square of four disks with normal springs only (ks = 0) and rolling springs: every
    # dof has stiffness, but the square shears (and turns about the held disk) freely, a
    # mechanism the factorization reveals: exactly singular for the perfect square, nearly
    # singular (the random-load probe) for a jittered one, which names the moving disks
    square = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    law = LinearContactLaw(KN, 0.0, G)
    for jitter in (0.0, 0.01):
        pos = square + np.random.default_rng(0).uniform(-jitter, jitter, (4, 2))
        p = Packing.from_arrays(pos, 0.5, [[0, 1], [0, 2], [1, 3], [2, 3]])
        assert (stiffness_diagonal(p, law) > 0).all()
        with pytest.raises(SingularSystemError, match="singular") as e:
            solve_discrete(p, law, forces={3: [1.0, 0.0]}, fixed=[0], solver="direct")
        assert e.value.kind == "mechanism"
        assert set(e.value.particles) <= {1, 2, 3}
        if jitter:
            assert len(e.value.particles) >= 2 and "u_y" in str(e.value)


@pytest.mark.parametrize(
    "kwargs, match, particles",
    [
        (dict(forces=np.zeros((3, 2))), r"\(12, 2\)", ()),
        (dict(forces={2: [1.0, 2.0, 3.0]}), "particle 2", (2,)),
        (dict(forces={99: [1.0, 2.0]}), "particle 99", (99,)),
        (dict(moments=np.zeros((12, 3))), r"\(12, 1\)", ()),
        (dict(prescribed={(1, 7): 0.0}), "dof 7 of particle 1", (1,)),
        (dict(prescribed={(1, "u_z"): 0.0}), "u_z", (1,)),
        (dict(prescribed={(13, 0): 0.0}), "particle 13 is out of range", (13,)),
        (dict(fixed=[0, 12, 40]), r"\[12, 40\] out of range", (12, 40)),
    ],
)
def test_loads_of_wrong_shape(kwargs, match, particles):
    p = hex_patch()
    assert p.num_particles == 12
    with pytest.raises(LoadError, match=match) as e:
        solve_discrete(p, LinearContactLaw(KN, KS, G), **kwargs)
    assert e.value.particles == particles


def test_nan_loads_name_the_particle():
    p = hex_patch()
    f = np.zeros((12, 2))
    f[5, 1] = np.nan
    f[7, 0] = np.inf
    with pytest.raises(LoadError, match=r"particle\(s\) \[5, 7\]") as e:
        solve_discrete(p, LinearContactLaw(KN, KS, G), forces=f)
    assert e.value.particles == (5, 7)
    with pytest.raises(LoadError, match="particle 4") as e:
        solve_discrete(p, LinearContactLaw(KN, KS, G), moments={4: np.nan})
    assert e.value.particles == (4,)


# --------------------------------------------------------------------------- differentiable


def test_solve_displacements_matches_solve_discrete():
    p = hex_patch()
    law = law_for(p)
    f, m = balanced_loads(p)
    s = solve_discrete(p, law, forces=f, moments=m, fixed=[0])
    with jax.enable_x64(True):
        u, w = solve_displacements(p, law, f, m, s.constrained, tol=1e-13)
    assert rel(u, s.u) < 1e-9 and rel(w, s.omega) < 1e-9


def test_gradient_through_the_solve_matches_finite_differences():
    p = hex_patch()
    M = p.num_contacts
    f, m = balanced_loads(p, seed=3)
    held = np.zeros((p.num_particles, 3), bool)
    held[0] = True
    ks0 = np.random.default_rng(1).uniform(50, 150, M)

    def objective(kn, ks, g):
        u, w = solve_displacements(p, LinearContactLaw(kn, ks, g), f, m, held, tol=1e-13)
        return jnp.sum(u[:, 0] * jnp.arange(u.shape[0])) + 10.0 * jnp.sum(w**2)

    with jax.enable_x64(True):
        args = (jnp.asarray(1000.0), jnp.asarray(ks0), jnp.asarray(10.0))
        g_kn, g_ks, g_g = jax.jit(jax.grad(objective, argnums=(0, 1, 2)))(*args)
        for h, fd_of, ad in (
            (1e-2, lambda e: objective(args[0] + e, args[1], args[2]), g_kn),
            (1e-4, lambda e: objective(args[0], args[1], args[2] + e), g_g),
            (1e-3, lambda e: objective(args[0], args[1].at[4].add(e), args[2]), g_ks[4]),
        ):
            fd = (float(fd_of(h)) - float(fd_of(-h))) / (2 * h)
            assert float(ad) == pytest.approx(float(fd), rel=1e-6, abs=1e-14)


def test_differentiable_cg_reports_and_raises():
    A = jnp.diag(jnp.arange(1.0, 31.0))
    b = jnp.ones(30)
    with jax.enable_x64(True):
        x, (k, r) = differentiable_cg(lambda v: A @ v, b, tol=1e-12, return_info=True)
        assert np.asarray(x) == pytest.approx(1.0 / np.arange(1.0, 31.0), rel=1e-10)
        assert int(k) <= 30 and float(r) < 1e-12
        with pytest.raises(ConvergenceError):
            differentiable_cg(lambda v: A @ v, b, tol=1e-12, maxiter=2)


def test_dof_labels_in_mechanism_message_are_the_conventions():
    assert dof_labels(2)[2] == "omega_z"


def test_solution_is_a_pytree_with_documented_shapes():
    p = hex_patch()
    f, m = balanced_loads(p)
    sol = solve_discrete(p, law_for(p), forces=f, moments=m)
    N, M = p.num_particles, p.num_contacts
    shapes = {
        "u": (N, 2),
        "omega": (N, 1),
        "contact_forces": (M, 2),
        "contact_couples": (M, 1),
        "reactions": (N, 3),
        "constrained": (N, 3),
        "external_forces": (N, 2),
        "external_moments": (N, 1),
        "residual": (),
        "energy_total": (),
    }
    for name, shape in shapes.items():
        assert np.shape(getattr(sol, name)) == shape, name
    leaves, tree = jax.tree_util.tree_flatten(sol)
    back = jax.tree_util.tree_unflatten(tree, leaves)
    assert back.stats == sol.stats and np.array_equal(back.u, sol.u)
    assert set(sol.stats.phase_times()) >= {"checks", "blocks", "assembly", "factor", "solve"}
