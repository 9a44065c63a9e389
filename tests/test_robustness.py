"""Robustness: random and malformed packings fed to the constructor, solve_discrete and
constitutive_matrix give the documented error that the packing's data predict (checked
against the packing: a rattler has no contact, a mechanism is a null vector of the
stiffness) or a correct answer -- never a crash inside JAX, never a NaN."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import jaxgran
from jaxgran.discrete import assemble, stiffness_pattern
from jaxgran.errors import JaxgranError, SingularSystemError

SETTINGS = settings(
    max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True
)


SEEDS = 20  # the fixed examples
TOL = 0.1  # the gap tolerance of every packing: contacts are the pairs closer than this


def raw_packing(seed: int):
    """A random packing, possibly corrupted, from a seed.

    A tree of particles (each at a small gap or overlap from a random earlier one, well
    clear of the others), a link broken now and then by a gap wider than TOL: most trees
    are connected (solvable), some split into rattlers or loose clusters. One packing in four
    is corrupted, and about one in seven has G = 0 (rolling mechanisms: a tree has no loop).
    Trees keep the contact count at n - 1 mostly, and the gap tolerance is one fixed TOL
    (it is static in the Packing pytree), so the few array shapes compile once: each new
    shape or tolerance costs seconds of XLA compilation."""
    rng = np.random.default_rng(seed)
    d = int(rng.choice([2, 3]))
    n = 6
    scale = rng.uniform(0.5, 1.2)
    radii = scale * rng.uniform(0.8, 1.2, n)
    pos = np.zeros((n, d))
    for i in range(1, n):
        for _ in range(1000):
            j = rng.integers(i)
            e = rng.normal(size=d)
            gap = rng.uniform(-0.03, 0.08) if rng.uniform() < 0.96 else rng.uniform(0.12, 0.3)
            x = pos[j] + (radii[i] + radii[j] + gap) * e / np.linalg.norm(e)
            clear = np.linalg.norm(pos[:i] - x, axis=1) >= 1.3 * (radii[:i] + radii[i])
            clear[j] = True
            if clear.all():
                break
        pos[i] = x
    corrupt = rng.choice(["none"] * 12 + ["nan", "radius", "contact", "selfcontact"])
    contacts = None
    if corrupt == "nan":
        pos[rng.integers(n), rng.integers(d)] = np.nan
    elif corrupt == "radius":
        radii[rng.integers(n)] = -rng.uniform(0.0, 1.0)
    elif corrupt == "contact":
        contacts = np.array([[0, n + rng.integers(6)]])
    elif corrupt == "selfcontact":
        contacts = np.array([[1, 1]])
    G = 0.0 if rng.uniform() < 0.15 else 10.0
    return pos, radii, contacts, G


def _stiffness(p, law):
    """The assembled stiffness as a dense array (equal to the dense Hessian of the energy,
    tests/test_discrete.py); the dense Hessian itself would compile anew for every shape."""
    return assemble(stiffness_pattern(p), p, law).toarray()


def _finite(x):
    return np.all(np.isfinite(np.asarray(x)))


def _check_singular(exc, p, law, held):
    """A SingularSystemError says something true of the packing: a rattler has no contact;
    an unsupported cluster can translate rigidly (a null vector of K on the free dofs); a
    mechanism is a null vector of the free-dof stiffness that moves the particles named."""
    k = 3 * (p.dim - 1)
    N = p.num_particles
    named = np.array(exc.particles, dtype=int)
    free = np.ones((N, k), dtype=bool)
    free[held] = False
    free = free.reshape(-1)
    if exc.kind == "rattler":
        cnt = p.contacts_per_particle()
        assert len(named) and np.all(cnt[named] == 0)
        assert set(named) == set(np.nonzero(cnt == 0)[0]) - {held}
        return
    K = _stiffness(p, law)
    Kf = K[np.ix_(free, free)]
    if exc.kind == "unsupported":
        assert len(named) and held not in named
        # exactly the particles that no chain of contacts joins to the held one
        con = np.asarray(p.contacts)
        reach = np.zeros(N, dtype=bool)
        reach[held] = True
        for _ in range(N):
            reach[con[reach[con[:, 0]], 1]] = True
            reach[con[reach[con[:, 1]], 0]] = True
        assert set(named) == set(np.nonzero(~reach)[0])
        v = np.zeros((N, k))
        v[named, 0] = 1.0  # the named clusters translate along x: no spring deforms
        assert np.linalg.norm(K @ v.reshape(-1)) <= 1e-10 * np.abs(K).max() * np.sqrt(N)
        return
    assert exc.kind == "mechanism", exc.kind
    lam, V = np.linalg.eigh(Kf)
    null = V[:, lam <= 1e-9 * np.abs(lam).max()]
    assert null.shape[1] >= 1  # the free-dof stiffness really is singular
    if len(named):
        part = np.zeros(N * k)
        part[free] = np.sum(null**2, axis=1)  # each dof's share of the null space
        share = np.sqrt(part.reshape(N, k).sum(axis=1))
        assert np.all(share[named] >= 1e-3 * share.max()), (share, named)


def expected_outcome(pos, radii, contacts, G):
    """What a packing of raw_packing must meet, from its data alone: a corrupted one is
    refused by the constructor; a particle without a neighbour within TOL is a rattler; a
    contact graph in several pieces is an unsupported cluster; a connected tree with G = 0
    is a mechanism (rolling without slip, and twisting in 3D, deform no spring); else solved."""
    n = len(pos)
    if contacts is not None or not np.isfinite(pos).all() or (radii <= 0).any():
        return "constructor"
    gap = np.linalg.norm(pos[:, None] - pos[None], axis=-1) - radii[:, None] - radii[None]
    adj = (gap <= TOL) & ~np.eye(n, dtype=bool)
    if not adj.any(axis=1).all():
        return "rattler"
    reach = np.eye(n, dtype=bool)[0]
    for _ in range(n):
        reach = reach | adj[reach].any(axis=0)
    if not reach.all():
        return "unsupported"
    assert adj.sum() // 2 == n - 1  # a tree
    return "mechanism" if G == 0 else "solved"


def test_most_generated_packings_are_solvable_and_every_outcome_occurs():
    kinds = [expected_outcome(*raw_packing(s)) for s in range(SEEDS)]
    counts = {k: kinds.count(k) for k in set(kinds)}
    assert counts.get("solved", 0) >= SEEDS // 2, counts
    assert set(counts) == {"constructor", "rattler", "unsupported", "mechanism", "solved"}


@pytest.mark.parametrize("seed", range(SEEDS))
def test_random_packings_give_documented_errors_or_correct_answers(seed):
    pos, radii, contacts, G = raw_packing(seed)
    expected = expected_outcome(pos, radii, contacts, G)
    try:
        p = jaxgran.Packing.from_arrays(pos, radii, contacts, gap_tolerance=TOL)
    except JaxgranError:
        assert expected == "constructor"
        return  # documented error (PackingError for NaN, radius, contacts, degenerate volume)
    assert _finite(p.volume) and float(p.volume) > 0
    law = jaxgran.LinearContactLaw(1000.0, 100.0, G)
    rng = np.random.default_rng(0)
    forces = rng.normal(size=(p.num_particles, p.dim))
    cnt = p.contacts_per_particle()
    held = int(np.argmax(cnt > 0))  # a particle with contacts (0 if there is none)
    try:
        sol = jaxgran.solve_discrete(p, law, forces=forces, fixed=[held], solver="direct")
    except SingularSystemError as exc:
        assert exc.kind == expected, str(exc)
        _check_singular(exc, p, law, held)
    else:
        assert expected == "solved"
        assert _finite(sol.u) and _finite(sol.omega) and _finite(sol.contact_forces)
        assert sol.residual < 1e-8
        # equilibrium recomputed with the stiffness matrix: K q = F on the free dofs
        K = _stiffness(p, law)
        q = np.concatenate([sol.u, sol.omega], axis=1).reshape(-1)
        k = q.size // p.num_particles
        F = np.zeros((p.num_particles, k))
        F[:, : p.dim] = forces
        free = np.ones((p.num_particles, k), dtype=bool)
        free[held] = False
        r = (K @ q - F.reshape(-1))[free.reshape(-1)]
        assert np.abs(r).max() <= 1e-9 * np.abs(forces).max()
        assert abs(float(sol.energy_total) - float(sol.external_work)) <= 1e-8 * max(
            abs(float(sol.external_work)), 1e-300
        )
    if p.num_contacts:
        C = np.asarray(jaxgran.constitutive_matrix(p, law))
        assert _finite(C)
        np.testing.assert_allclose(C, C.T, atol=1e-9 * np.abs(C).max())
        assert np.linalg.eigvalsh(C).min() >= -1e-9 * np.abs(C).max()


@SETTINGS
@given(st.sampled_from(["kn", "ks", "G"]), st.sampled_from([np.nan, np.inf, -1.0]))
def test_bad_spring_constants_are_named(name, value):
    kw = {"kn": 1.0, "ks": 1.0, "G": 1.0, name: value}
    try:
        jaxgran.LinearContactLaw(**kw)
    except JaxgranError as exc:
        assert name in str(exc)
    else:
        raise AssertionError("bad constant accepted")
