"""jax.grad, jax.jacrev and jax.vmap of scalars of solve_discrete (issue 11 item 6): with
respect to the law's parameters, the loads and the prescribed values, against central
finite differences of the (concrete) solve, in 2D and 3D; the backward pass reuses the
forward factorization; vmap equals a loop; singular systems are still detected."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from coupled_law import CoupledLaw

from jaxgran.discrete import DirectSolver, solve_discrete
from jaxgran.errors import SingularSystemError
from jaxgran.law import LinearContactLaw
from jaxgran.packing import Packing

#: relative step of the central differences; their error is O(H^2) (truncation) plus
#: O(eps / H) (round-off of a solve accurate to ~1e-13): both far below TOL
H = 1e-4
TOL = 1e-6


def hex_patch(nx=4, ny=3, jitter=0.02, seed=0) -> Packing:
    j, i = np.meshgrid(np.arange(ny), np.arange(nx), indexing="ij")
    pos = np.stack([(i + 0.5 * (j % 2)).ravel(), (j * np.sqrt(3) / 2).ravel()], 1)
    pos = pos + np.random.default_rng(seed).uniform(-jitter, jitter, pos.shape)
    return Packing.from_arrays(pos, 0.5, gap_tolerance=0.1)


def cubic_cluster(n=(3, 2, 2), jitter=0.02, seed=1) -> Packing:
    g = np.stack(np.meshgrid(*[np.arange(m) for m in n], indexing="ij"), -1).reshape(-1, 3)
    pos = g + np.random.default_rng(seed).uniform(-jitter, jitter, g.shape)
    return Packing.from_arrays(pos.astype(float), 0.5, gap_tolerance=0.1)


@pytest.fixture(autouse=True)
def _x64():
    with jax.enable_x64(True):
        yield


def setup(d):
    p = hex_patch() if d == 2 else cubic_cluster()
    N, r = p.num_particles, (1 if d == 2 else 3)
    rng = np.random.default_rng(11)
    f, m = rng.normal(size=(N, d)), rng.normal(size=(N, r))
    return p, f, m


PRESCRIBED_DOF = (3, "u_x")


def objective(p, f, m, kn, ks, G, u3=0.01, solver="direct"):
    """A scalar of every transformable field kind: displacements, rotations, contact
    forces, a reaction and the stress."""
    s = solve_discrete(
        p,
        LinearContactLaw(kn, ks, G),
        forces=f,
        moments=m,
        fixed=[0],
        prescribed={PRESCRIBED_DOF: u3},
        solver=solver,
        tol=1e-13,
    )
    sig = s.stress_measures().sigma
    return (
        jnp.sum(s.u**2)
        + jnp.sum(s.omega**2)
        + 1e-3 * jnp.sum(s.contact_forces**2)
        + 1e-2 * s.reactions[0, 0]
        + sig[0, 0]
        + s.energy_total
    )


def simple(p, f, m, kn, ks=100.0, G=40.0, solver="direct"):
    """Displacements, rotations and contact forces of a solve held at particles 0 and 1."""
    s = solve_discrete(
        p, LinearContactLaw(kn, ks, G), forces=f, moments=m, fixed=[0, 1], solver=solver
    )
    return jnp.sum(s.u**2) + jnp.sum(s.omega**2) + 1e-3 * jnp.sum(s.contact_forces**2)


def central(fn, x, h):
    return (fn(x + h) - fn(x - h)) / (2 * h)


def close(a, b, tol=TOL):
    a, b = np.asarray(a, float), np.asarray(b, float)
    assert np.abs(a - b).max() <= tol * np.abs(b).max(), (a, b)


# --------------------------------------------------------------------------- grad


@pytest.mark.parametrize("d", [2, 3])
def test_grad_wrt_law_parameters_matches_finite_differences(d):
    """2D: a scalar of every field kind (u, omega, contact forces, a reaction, the stress,
    the energy); 3D: of u, omega and the contact forces."""
    p, f, m = setup(d)
    L = objective if d == 2 else simple
    x = (1000.0, 100.0, 40.0)
    g = jax.grad(lambda *a: L(p, f, m, *a), argnums=(0, 1, 2))(*x)
    for i in range(3):

        def along(t, i=i):
            y = list(x)
            y[i] = t
            return float(L(p, f, m, *y))

        close(g[i], central(along, x[i], H * x[i]))


@pytest.mark.parametrize("d", [2, 3])
def test_grad_wrt_loads_and_prescribed_values_matches_finite_differences(d):
    p, f, m = setup(d)
    law = (1000.0, 100.0, 40.0)
    gf, gm, gu = jax.grad(lambda f_, m_, u_: objective(p, f_, m_, *law, u3=u_), (0, 1, 2))(
        f, m, 0.01
    )
    rng = np.random.default_rng(3)
    vf, vm = rng.normal(size=f.shape), rng.normal(size=m.shape)
    fd_f = central(lambda t: float(objective(p, f + t * vf, m, *law)), 0.0, H)
    fd_m = central(lambda t: float(objective(p, f, m + t * vm, *law)), 0.0, H)
    fd_u = central(lambda t: float(objective(p, f, m, *law, u3=t)), 0.01, H * 0.01)
    close(np.sum(np.asarray(gf) * vf), fd_f)
    close(np.sum(np.asarray(gm) * vm), fd_m)
    close(gu, fd_u)


def test_grad_of_a_coupled_law_and_per_contact_parameters():
    """Any ContactLaw: the gradient over CoupledLaw's c and over a per-contact kn array."""
    p, f, m = setup(2)
    M = p.num_contacts
    kn = np.random.default_rng(4).uniform(800, 1200, M)

    def L(kn_, c):
        law = CoupledLaw(kn=kn_, ks=100.0, G=40.0, c=c)
        s = solve_discrete(p, law, forces=f, moments=m, fixed=[0, 1], solver="direct")
        return jnp.sum(s.u**2) + jnp.sum(s.contact_couples**2)

    g_kn, g_c = jax.grad(L, argnums=(0, 1))(kn, 30.0)
    close(g_c, central(lambda t: float(L(kn, t)), 30.0, H * 30.0))
    v = np.random.default_rng(5).normal(size=M)
    close(np.dot(np.asarray(g_kn), v), central(lambda t: float(L(kn + t * v, 30.0)), 0.0, 1e-2))


def test_jit_grad_equals_eager_grad():
    p, f, m = setup(2)

    def L(kn, ks):
        return simple(p, f, m, kn, ks)

    eager = jax.grad(L, argnums=(0, 1))(1000.0, 100.0)
    jitted = jax.jit(jax.grad(L, argnums=(0, 1)))(1000.0, 100.0)
    close(jitted, eager, 1e-10)


def test_jacrev_wrt_forces_is_the_compliance():
    """jacrev of u (all particles) over the forces: columns from finite differences."""
    p, f, m = setup(2)
    law = LinearContactLaw(1000.0, 100.0, 40.0)

    def u(f_):
        return solve_discrete(p, law, forces=f_, moments=m, fixed=[0, 1], solver="direct").u

    J = np.asarray(jax.jacrev(u)(f))  # (N, d, N, d)
    for a, i in [(3, 0), (7, 1)]:
        e = np.zeros_like(f)
        e[a, i] = 1.0
        col = (np.asarray(u(f + H * e)) - np.asarray(u(f - H * e))) / (2 * H)
        close(J[:, :, a, i], col)


# --------------------------------------------------------------------------- vmap


def test_vmap_over_loads_and_over_the_law_equals_a_loop(monkeypatch):
    """vmap equals a loop; a batch of loads is solved with one factorization (forward and
    backward), a batch of laws with one a law."""
    p, f, m = setup(2)
    calls = []
    original = DirectSolver.factor

    def counting(self, A, **kw):
        calls.append(A.shape)
        return original(self, A, **kw)

    monkeypatch.setattr(DirectSolver, "factor", counting)
    F = np.stack([f, -0.5 * f, f + 1.0])
    grad_f = jax.vmap(jax.grad(lambda f_: simple(p, f_, m, 1000.0)))(F)
    assert len(calls) == 1
    for x, gx in zip(F, grad_f, strict=True):
        close(gx, jax.grad(lambda f_: simple(p, f_, m, 1000.0))(x), 1e-10)
    calls.clear()
    kns = jnp.array([900.0, 1300.0])
    values, grads = jax.vmap(jax.value_and_grad(lambda k: simple(p, f, m, k)))(kns)
    assert len(calls) == 2
    for k, v, gk in zip(kns, values, grads, strict=True):
        close(v, float(simple(p, f, m, float(k))), 1e-10)
        close(gk, central(lambda t: float(simple(p, f, m, t)), float(k), H * float(k)))


# --------------------------------------------------------------------------- the factor


def test_backward_reuses_the_forward_factorization(monkeypatch):
    p, f, m = setup(2)
    calls = []
    original = DirectSolver.factor

    def counting(self, A, **kw):
        calls.append(A.shape)
        return original(self, A, **kw)

    monkeypatch.setattr(DirectSolver, "factor", counting)
    jax.value_and_grad(lambda k, f_: simple(p, f_, m, k), argnums=(0, 1))(1000.0, f)
    assert len(calls) == 1  # the forward's factor, reused by the backward solve


# --------------------------------------------------------------------------- other routes


def test_grad_through_cg_matches_the_direct_route():
    p, f, m = setup(2)
    gd = jax.grad(lambda kn: simple(p, f, m, kn, solver="direct"))(1000.0)
    gc = jax.grad(lambda kn: simple(p, f, m, kn, solver="cg"))(1000.0)
    close(gc, gd, 1e-7)


def test_singular_systems_are_detected_under_grad():
    p, f, m = setup(2)

    def L(kn):  # no rotation springs and no tangential springs: rotations are mechanisms
        s = solve_discrete(p, LinearContactLaw(kn, 0.0, 0.0), forces=f, fixed=[0, 1])
        return jnp.sum(s.u**2)

    with pytest.raises(SingularSystemError):
        jax.grad(L)(1000.0)
