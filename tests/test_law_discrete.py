"""Any contact law through the discrete method (issue 11): the stiffness of a law given only
as an energy (tests/coupled_law.py), of a prestressed law, and the solutions built on them,
each against an independent construction (a hand-written pair kinematics and a dense
numpy solve, the dense Hessian of the strain energy, the closed-form geometric block)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from coupled_law import CoupledLaw

from jaxgran.discrete import (
    assemble,
    assemble_bsr,
    block_pattern,
    contact_blocks,
    dense_stiffness,
    solve_discrete,
    stiffness_diagonal,
    stiffness_matvec,
    stiffness_pattern,
)
from jaxgran.energy import strain_energy
from jaxgran.kinematics import split_dofs
from jaxgran.law import LinearContactLaw, Prestressed, contact_geometry, reference_state
from jaxgran.packing import Packing


def hex_patch(nx=4, ny=3, jitter=0.02, seed=0) -> Packing:
    j, i = np.meshgrid(np.arange(ny), np.arange(nx), indexing="ij")
    pos = np.stack([(i + 0.5 * (j % 2)).ravel(), (j * np.sqrt(3) / 2).ravel()], 1)
    pos = pos + np.random.default_rng(seed).uniform(-jitter, jitter, pos.shape)
    return Packing.from_arrays(pos, 0.5, gap_tolerance=0.1)


def cubic_cluster(n=(3, 2, 2), jitter=0.02, seed=1) -> Packing:
    g = np.stack(np.meshgrid(*[np.arange(m) for m in n], indexing="ij"), -1).reshape(-1, 3)
    pos = g + np.random.default_rng(seed).uniform(-jitter, jitter, g.shape)
    return Packing.from_arrays(pos.astype(float), 0.5, gap_tolerance=0.1)


PACKINGS = {2: hex_patch, 3: cubic_cluster}


def params(p: Packing, seed=0):
    """Per-contact kn, ks, G (G in moment/radian, of the order kn R^2) and a coupling c with
    c^2 < kn G (positive definite)."""
    rng = np.random.default_rng(seed)
    M = p.num_contacts
    kn = rng.uniform(800.0, 1200.0, M)
    ks = rng.uniform(50.0, 150.0, M)
    G = rng.uniform(40.0, 60.0, M)
    c = 0.5 * np.sqrt(kn * G) * rng.uniform(-1.0, 1.0, M)
    return kn, ks, G, c


def rel(a, b) -> float:
    a, b = np.asarray(a), np.asarray(b)
    return float(np.abs(a - b).max() / np.abs(b).max())


# --------------------------------------------------------------------------- by hand


def cross_matrix(r: np.ndarray) -> np.ndarray:
    """The matrix of ``w -> w x r`` (d, r): 2D w about z, (-w r_y, w r_x); 3D w x r."""
    if r.shape[0] == 2:
        return np.array([[-r[1]], [r[0]]])
    return -np.array([[0.0, -r[2], r[1]], [r[2], 0.0, -r[0]], [-r[1], r[0], 0.0]])


def pair_kinematics(r_ac: np.ndarray, r_bc: np.ndarray) -> np.ndarray:
    """D (k, 2k) of eqns 1-2 written out: delta = u_b + w_b x r_bc - u_a - w_a x r_ac,
    theta = w_b - w_a."""
    d = r_ac.shape[0]
    r = 1 if d == 2 else 3
    D = np.zeros((d + r, 2 * (d + r)))
    k = d + r
    D[:d, :d] = -np.eye(d)
    D[:d, d:k] = -cross_matrix(r_ac)
    D[:d, k : k + d] = np.eye(d)
    D[:d, k + d :] = cross_matrix(r_bc)
    D[d:, d:k] = -np.eye(r)
    D[d:, k + d :] = np.eye(r)
    return D


def law_hessians(law, p: Packing) -> np.ndarray:
    """(M, k, k): jax.hessian of the law's one-contact energy over z = (delta, theta),
    mapped over the contacts."""
    M, d = p.num_contacts, p.dim
    k = d + (1 if d == 2 else 3)
    one = jax.tree_util.tree_map(lambda v: np.broadcast_to(np.asarray(v, float), (M,)), law)

    def w(lc, z, gc, rc):
        return lc.energy(z[:d], z[d:], gc, rc)

    with jax.enable_x64(True):
        H = jax.vmap(jax.hessian(w, argnums=1))(
            one, jnp.zeros((M, k)), contact_geometry(p), reference_state(p)
        )
    return np.asarray(H)


def hand_stiffness(law, p: Packing) -> np.ndarray:
    """K (n, n) scattered by hand from D_c^T S_c D_c."""
    d = p.dim
    k = d + (1 if d == 2 else 3)
    S = law_hessians(law, p)
    K = np.zeros((p.num_particles * k, p.num_particles * k))
    r_ac, r_bc = np.asarray(p.r_ac), np.asarray(p.r_bc)
    for c, (a, b) in enumerate(np.asarray(p.contacts)):
        D = pair_kinematics(r_ac[c], r_bc[c])
        blk = D.T @ S[c] @ D
        dofs = np.concatenate([a * k + np.arange(k), b * k + np.arange(k)])
        K[np.ix_(dofs, dofs)] += blk
    return K


# --------------------------------------------------------------------------- c = 0


@pytest.mark.parametrize("d", [2, 3])
def test_coupled_law_at_zero_coupling_is_the_linear_law(d):
    p = PACKINGS[d]()
    kn, ks, G, _ = params(p)
    coupled = CoupledLaw(kn=kn, ks=ks, G=G, c=np.zeros_like(kn))
    linear = LinearContactLaw(kn, ks, G)
    assert rel(contact_blocks(p, coupled), contact_blocks(p, linear)) <= 1e-12
    N, r = p.num_particles, (1 if d == 2 else 3)
    rng = np.random.default_rng(5)
    f, m = rng.normal(size=(N, d)), rng.normal(size=(N, r))
    a = solve_discrete(p, coupled, forces=f, moments=m, fixed=[0, 1], solver="direct")
    b = solve_discrete(p, linear, forces=f, moments=m, fixed=[0, 1], solver="direct")
    for name in ("u", "omega", "contact_forces", "contact_couples", "reactions"):
        assert rel(getattr(a, name), getattr(b, name)) <= 1e-12, name
    assert abs(float(a.energy_total) - float(b.energy_total)) <= 1e-12 * float(b.energy_total)


# --------------------------------------------------------------------------- c != 0


@pytest.mark.parametrize("d", [2, 3])
def test_coupled_stiffness_equals_the_hand_assembled_law_hessian(d):
    p = PACKINGS[d]()
    kn, ks, G, c = params(p)
    law = CoupledLaw(kn=kn, ks=ks, G=G, c=c)
    K_hand = hand_stiffness(law, p)
    # the coupling is really there: the hand matrix differs from the uncoupled one
    K0 = hand_stiffness(law.replace(c=np.zeros_like(c)), p)
    assert rel(K_hand, K0) > 1e-3
    scale = np.abs(K_hand).max()
    assert np.abs(assemble(stiffness_pattern(p), p, law).toarray() - K_hand).max() <= 1e-12 * scale
    assert np.abs(assemble_bsr(block_pattern(p), p, law).toarray() - K_hand).max() <= 1e-12 * scale
    assert np.abs(dense_stiffness(p, law) - K_hand).max() <= 1e-12 * scale
    assert np.abs(stiffness_diagonal(p, law) - np.diag(K_hand)).max() <= 1e-12 * scale
    q = np.random.default_rng(2).normal(size=K_hand.shape[0])
    with jax.enable_x64(True):
        Kq = np.asarray(stiffness_matvec(p, law)(jnp.asarray(q)))
    assert np.abs(Kq - K_hand @ q).max() <= 1e-12 * np.abs(K_hand @ q).max()


@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("solver", ["direct", "cg"])
def test_coupled_solution_equals_a_dense_solve(d, solver):
    p = PACKINGS[d]()
    kn, ks, G, c = params(p, seed=1)
    law = CoupledLaw(kn=kn, ks=ks, G=G, c=c)
    N, r = p.num_particles, (1 if d == 2 else 3)
    k = d + r
    K = hand_stiffness(law, p)
    rng = np.random.default_rng(7)
    f, m = rng.normal(size=(N, d)), rng.normal(size=(N, r))
    fixed = [0, N - 1]
    sol = solve_discrete(p, law, forces=f, moments=m, fixed=fixed, solver=solver, tol=1e-13)
    free = np.ones((N, k), bool)
    free[fixed] = False
    free = free.reshape(-1)
    F = np.concatenate([f, m], 1).reshape(-1)
    q = np.zeros(N * k)
    q[free] = np.linalg.solve(K[np.ix_(free, free)], F[free])
    qq = q.reshape(N, k)
    tol = 1e-10 if solver == "direct" else 1e-8
    assert rel(sol.u, qq[:, :d]) <= tol
    assert rel(sol.omega, qq[:, d:]) <= tol
    # contact forces and couples: S_c z_c with the hand kinematics
    S = law_hessians(law, p)
    r_ac, r_bc = np.asarray(p.r_ac), np.asarray(p.r_bc)
    fc = []
    for ci, (a, b) in enumerate(np.asarray(p.contacts)):
        z = pair_kinematics(r_ac[ci], r_bc[ci]) @ np.concatenate([qq[a], qq[b]])
        fc.append(S[ci] @ z)
    fc = np.array(fc)
    assert rel(sol.contact_forces, fc[:, :d]) <= tol
    assert rel(sol.contact_couples, fc[:, d:]) <= tol
    # reactions: K q - F at the fixed dofs
    R = (K @ q - F).reshape(N, k)
    assert rel(sol.reactions[fixed], R[fixed]) <= tol


# --------------------------------------------------------------------------- prestress


@pytest.mark.parametrize("d", [2, 3])
def test_prestressed_stiffness_equals_the_strain_energy_hessian(d):
    p = PACKINGS[d]()
    kn, ks, G, _ = params(p, seed=2)
    M = p.num_contacts
    fn = -np.random.default_rng(3).uniform(5.0, 20.0, M)  # compressed contacts
    law = Prestressed(LinearContactLaw(kn, ks, G), force=fn[:, None] * np.asarray(p.normals))
    n = p.num_particles * (d + (1 if d == 2 else 3))

    def W(q):
        return strain_energy(p, law, *split_dofs(q, d))

    with jax.enable_x64(True):
        H = np.asarray(jax.hessian(W)(jnp.zeros(n)))
    K = assemble(stiffness_pattern(p), p, law).toarray()
    assert np.abs(K - H).max() <= 1e-12 * np.abs(H).max()
    K0 = assemble(stiffness_pattern(p), p, law.law).toarray()
    assert np.abs(K - K0).max() >= 1e-3 * np.abs(fn).min()  # the geometric term is there


@pytest.mark.parametrize("d", [2, 3])
def test_geometric_block_of_a_compressed_pair(d):
    """A pair potential's compressed contact: the geometric block on dl = u_b - u_a is
    (f_n / |l|)(I - n n), the 'negative transverse stiffness' U'(r)/r."""
    l = np.array([0.9, 0.3, -0.2][:d])
    pos = np.stack([np.zeros(d), l])
    p = Packing.from_arrays(pos, 0.5, gap_tolerance=0.2)
    assert p.num_contacts == 1
    fn = -7.0
    nrm = np.asarray(p.normals)[0]
    law = LinearContactLaw(kn=300.0, ks=40.0, G=10.0)
    pre = Prestressed(law, force=(fn * nrm)[None])
    Kg = contact_blocks(p, pre)[0] - contact_blocks(p, law)[0]
    g = fn / np.linalg.norm(l) * (np.eye(d) - np.outer(nrm, nrm))
    k = d + (1 if d == 2 else 3)
    expect = np.zeros((2 * k, 2 * k))
    ua, ub = np.arange(d), k + np.arange(d)
    expect[np.ix_(ua, ua)] = g
    expect[np.ix_(ub, ub)] = g
    expect[np.ix_(ua, ub)] = -g
    expect[np.ix_(ub, ua)] = -g
    assert np.abs(Kg - expect).max() <= 1e-12 * abs(fn) / np.linalg.norm(l)
