"""The reuse handle (issue 15, item 2): prepare once, solve for many loads and spring
magnitudes; every reuse path gives solve_discrete's answer, changed contacts are caught, and
singular systems raise SingularSystemError through the handle on every route."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from jaxgran.discrete import dense_stiffness, solve_discrete
from jaxgran.discrete.amg import AMGSolver
from jaxgran.discrete.prepared import REUSE_SPREAD, law_spread, prepare, stiffness_spread
from jaxgran.errors import LoadError, OptionError, PackingError, SingularSystemError
from jaxgran.law import LinearContactLaw
from jaxgran.operators import tangent
from jaxgran.packings import hexagonal_disks, simple_cubic
from jaxgran.packings.large import large_random_disks, large_random_spheres

#: the small-packing AMG: a low max_coarse gives a real hierarchy (aggregates to reuse)
AMG = AMGSolver(max_coarse=20)
ROUTES = ["direct", "cholmod", AMG, "cg", "block_cg"]
TOL = 1e-10


def _name(route):
    return route if isinstance(route, str) else "amg"


def _case(d: int):
    if d == 2:
        p = large_random_disks(120, seed=3)
    else:
        p = large_random_spheres(60, seed=3)
    rng = np.random.default_rng(1)
    f = rng.standard_normal((p.num_particles, d))
    f -= f.mean(axis=0)
    r = 1 if d == 2 else 3
    m = 0.1 * rng.standard_normal((p.num_particles, r))
    return p, LinearContactLaw(kn=1.0, ks=0.4, G=0.05), f, m


def _close(sol, ref, what):
    """Displacements and rotations equal to ``ref`` relative to ref's largest dof motion
    (scaled by the mean radius for rotations), to 1e3 x the solver tolerance."""
    L = float(np.mean(np.asarray(ref.packing.radii)))
    scale = max(np.abs(ref.u).max(), L * np.abs(ref.omega).max())
    err = max(np.abs(sol.u - ref.u).max(), L * np.abs(sol.omega - ref.omega).max())
    assert err <= 1e3 * TOL * scale, (what, err / scale)


def _fresh(p, law, **kw):
    return solve_discrete(p, law, solver="direct", warn_imbalance=False, **kw)


@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("route", ROUTES, ids=_name)
def test_loads_only_reuse_equals_a_fresh_solve(d, route):
    p, law, f, m = _case(d)
    prep = prepare(p, law, solver=route, tol=TOL)
    assert prep.route == _name(route)
    for i, (ff, mm) in enumerate([(f, m), (-2.0 * f, 0.5 * m), (f[::-1] - f[::-1].mean(0), m)]):
        sol = prep.solve(ff, mm, warn_imbalance=False)
        _close(sol, _fresh(p, law, forces=ff, moments=mm), (d, _name(route), i))
        # the first solve reports the preparation's phases, the later ones reuse it
        assert ("prepared" in sol.stats.reused) == (i > 0)
        assert ("factor" in sol.stats.phase_times() or "setup" in sol.stats.phase_times()) == (
            i == 0 and _name(route) not in ("cg", "block_cg")
        )
        assert sol.stats.converged
        # equilibrium and energy balance hold for the handle's solution too
        assert float(sol.residual) <= 1e-6
        assert abs(float(sol.energy_total) - float(sol.external_work)) <= 1e-6 * abs(
            float(sol.external_work)
        )


@pytest.mark.parametrize("d", [2, 3])
def test_prescribed_values_change_on_the_same_dofs(d):
    p, law, f, m = _case(d)
    fixed = [0, 1]
    pr = {(5, 0): 0.01, (7, 1): -0.02}
    prep = prepare(p, law, fixed=fixed, prescribed=pr, solver="direct")
    for vals in [pr, {(5, 0): -0.03, (7, 1): 0.05}]:
        sol = prep.solve(f, m, prescribed=vals, warn_imbalance=False)
        ref = _fresh(p, law, forces=f, moments=m, fixed=fixed, prescribed=vals)
        _close(sol, ref, vals)
        np.testing.assert_allclose(
            sol.reactions, ref.reactions, atol=1e-8 * np.abs(ref.reactions).max()
        )
    with pytest.raises(LoadError, match="other dofs than were prepared"):
        prep.solve(f, m, prescribed={(5, 1): 0.0})


@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("route", ROUTES, ids=_name)
def test_law_update_equals_a_fresh_solve(d, route):
    p, law, f, m = _case(d)
    prep = prepare(p, law, solver=route, tol=TOL)
    prep.solve(f, m, warn_imbalance=False)  # an iterative route probes at its first solve
    M = p.num_contacts
    rng = np.random.default_rng(2)
    near = LinearContactLaw(kn=1.3 * rng.uniform(0.8, 1.2, M), ks=0.35, G=0.06)  # spread < 4
    far = LinearContactLaw(kn=20.0, ks=0.4, G=0.5)  # spread 20: refactor
    for new, keeps in [(near, True), (far, False)]:
        up = prep.update(new)
        lo, hi = up.spread
        assert (hi / lo <= REUSE_SPREAD) == keeps
        reused = set(up.reused)
        assert "pattern" in reused or _name(route) in ("cg", "block_cg")
        if _name(route) in ("direct", "cholmod"):
            assert ("factor" in reused) == keeps
        if _name(route) == "amg":  # the whole hierarchy preconditions CG, or P re-smoothed
            assert ("hierarchy" in reused) == keeps and ("aggregation" in reused) != keeps
        # a certified update skips the probe: the Loewner bound K_new >= rho_min K_old
        assert "probe" in reused
        sol = up.solve(f, m, warn_imbalance=False)
        _close(sol, _fresh(p, new, forces=f, moments=m), (d, _name(route), keeps))
        # and an update of an update still has the answer
        sol2 = up.update(law).solve(f, m, warn_imbalance=False)
        _close(sol2, _fresh(p, law, forces=f, moments=m), (d, _name(route), "back"))


def test_stiffness_spread_is_the_generalized_eigenvalue_range():
    rng = np.random.default_rng(0)
    A = rng.standard_normal((5, 3, 3))
    S0 = A @ np.swapaxes(A, 1, 2) + 0.5 * np.eye(3)
    S1 = 2.5 * S0
    lo, hi = stiffness_spread(S0, S1)
    assert abs(lo - 2.5) <= 1e-12 and abs(hi - 2.5) <= 1e-12
    B = rng.standard_normal((5, 3, 3))
    S2 = B @ np.swapaxes(B, 1, 2) + 0.1 * np.eye(3)
    lo, hi = stiffness_spread(S0, S2)
    for c in range(5):  # against scipy's generalized eigensolver, contact by contact
        import scipy.linalg as sla

        ev = sla.eigh(S2[c], S0[c], eigvals_only=True)
        assert lo <= ev.min() * (1 + 1e-12) and hi >= ev.max() * (1 - 1e-12)
    lo, hi = stiffness_spread(np.zeros((2, 3, 3)), S1[:2])  # S_old singular: no bound
    assert np.isnan(lo) and np.isnan(hi)


@pytest.mark.parametrize("d", [2, 3])
def test_changed_contacts_are_detected(d):
    """A packing whose contacts changed is refused by solve and re-prepared by update; the
    re-prepared answer is the fresh answer of the new packing (not the old one's)."""
    p, law, f, m = _case(d)
    prep = prepare(p, law, solver="direct")
    old = prep.solve(f, m, warn_imbalance=False)
    # drop 10 contacts that leave every particle with enough contacts
    con = np.asarray(p.contacts)
    deg = np.bincount(con.reshape(-1), minlength=p.num_particles)
    drop = [c for c in range(len(con)) if (deg[con[c]] > 5).all()][:10]
    keep = np.setdiff1d(np.arange(len(con)), drop)
    q = p.replace(contacts=p.contacts[keep], contact_points=p.contact_points[keep])
    law_q = LinearContactLaw(kn=1.0, ks=0.4, G=0.05)
    assert not prep.matches(q) and prep.matches(p)
    with pytest.raises(PackingError, match="another packing"):
        prep.solve(f, m, packing=q)
    new = prep.update(law_q, packing=q)
    assert new.reused == ()
    sol = new.solve(f, m, packing=q, warn_imbalance=False)
    ref = _fresh(q, law_q, forces=f, moments=m)
    _close(sol, ref, "re-prepared")
    scale = np.abs(ref.u).max()
    assert np.abs(old.u - ref.u).max() > 1e-6 * scale  # the change matters


def _hex_loads():
    F = np.zeros((16, 2))
    F[0], F[3] = (1.0, 0.0), (-1.0, 0.0)
    return F


def _cubic_loads():
    F = np.zeros((27, 3))
    F[0], F[18] = (1.0, 0.0, 0.0), (-1.0, 0.0, 0.0)
    return F


SINGULAR = {
    "mechanism-2d": (lambda: hexagonal_disks(4, 4), LinearContactLaw(1000.0, 0.0, 100.0)),
    "mechanism-3d": (lambda: simple_cubic(3, 3, 3), LinearContactLaw(1000.0, 0.0, 10.0)),
}


@pytest.mark.parametrize("name", sorted(SINGULAR))
@pytest.mark.parametrize("route", ROUTES, ids=_name)
def test_singular_systems_raise_through_the_handle(name, route):
    make, law = SINGULAR[name]
    p = make()
    with pytest.raises(SingularSystemError) as info:
        prepare(p, law, solver=route).solve(_hex_loads() if p.dim == 2 else _cubic_loads())
    assert info.value.kind == "mechanism"
    assert 0 < len(info.value.particles) <= p.num_particles


@pytest.mark.parametrize("route", ROUTES, ids=_name)
def test_an_update_to_a_singular_law_raises(route):
    """ks > 0 -> ks = 0 on the hexagonal lattice: a mechanism appears; the spread bound
    cannot certify it (rho_min = 0), so the update probes and raises."""
    p = hexagonal_disks(4, 4)
    prep = prepare(p, LinearContactLaw(1000.0, 50.0, 100.0), solver=route)
    prep.solve(_hex_loads())
    with pytest.raises(SingularSystemError):
        prep.update(LinearContactLaw(1000.0, 0.0, 100.0)).solve(_hex_loads())


def test_nearly_singular_but_regular_update_solves():
    p = hexagonal_disks(4, 4)
    prep = prepare(p, LinearContactLaw(1000.0, 50.0, 100.0), solver="direct")
    law = LinearContactLaw(1000.0, 1e-3, 100.0)  # ks / kn = 1e-6: ill conditioned
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sol = prep.update(law).solve(_hex_loads())
    ref = _fresh(p, law, forces=_hex_loads())
    np.testing.assert_allclose(sol.u, ref.u, atol=1e-8 * np.abs(ref.u).max())


def test_bad_options():
    p, law, f, m = _case(2)
    with pytest.raises(OptionError, match="unknown solver"):
        prepare(p, law, solver="bogus")
    with pytest.raises(OptionError, match="refactor"):
        prepare(p, law).update(law, refactor="sometimes")


@pytest.mark.parametrize("d", [2, 3])
def test_law_spread_of_linear_laws_equals_the_eigenvalue_bound(d):
    """The ratio shortcut for two LinearContactLaws equals stiffness_spread of their
    autodiff contact stiffnesses (the same local frames)."""
    p, law, _, _ = _case(d)
    M = p.num_contacts
    rng = np.random.default_rng(4)
    kw = dict(kn=rng.uniform(0.5, 2.0, M), ks=0.3, G=rng.uniform(0.01, 0.1, M))
    if d == 3:
        kw |= dict(kt=0.35, Gn=0.02, Gs=0.03)
    new = LinearContactLaw(**kw)
    lo, hi = law_spread(law, new, p)
    S0, _ = tangent(law, p)
    S1, _ = tangent(new, p)
    lo2, hi2 = stiffness_spread(np.asarray(S0), np.asarray(S1))
    assert abs(lo - lo2) <= 1e-10 * hi2 and abs(hi - hi2) <= 1e-10 * hi2
    assert np.isnan(law_spread(LinearContactLaw(1.0, 0.0, 0.1), new, p)[0])  # ks = 0: none


# --------------------------------------------------------------------------- solve_discrete


def _dense_dofs(p, law, f, m, constrained):
    """q (N, k) of K_ff q_f = F_f, q_c = 0, by a dense solve of the energy's Hessian
    (jax.hessian of the strain energy: independent of the sparse assembly and the routes)."""
    K = dense_stiffness(p, law)
    F = np.concatenate([f, m], axis=1).reshape(-1)
    free = ~np.asarray(constrained).reshape(-1)
    q = np.zeros_like(F)
    q[free] = np.linalg.solve(K[np.ix_(free, free)], F[free])
    return q.reshape(p.num_particles, -1)


def _rel_to_norm(sol, q_ref) -> float:
    """Largest dof difference relative to the norm of the reference solution."""
    return float(np.abs(sol.q - q_ref).max() / np.linalg.norm(q_ref))


@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("route", ["direct", "cholmod", AMG, "cg"], ids=_name)
def test_solve_discrete_equals_the_handle_and_a_dense_solve(d, route):
    """solve_discrete runs through the reuse handle: the same solution as
    prepare().solve on every route, both equal to a dense solve, to the solver's
    tolerance relative to the solution's norm; its stats name the same phases."""
    p, law, f, m = _case(d)
    sol = solve_discrete(p, law, forces=f, moments=m, solver=route, tol=TOL, warn_imbalance=False)
    prep = prepare(p, law, solver=route, tol=TOL)
    via = prep.solve(f, m, warn_imbalance=False)
    q_ref = _dense_dofs(p, law, f, m, sol.constrained)
    assert _rel_to_norm(sol, via.q) <= 1e3 * TOL
    assert _rel_to_norm(sol, q_ref) <= 1e3 * TOL
    assert _rel_to_norm(via, q_ref) <= 1e3 * TOL
    ph = [k for k, _ in sol.stats.phases]
    assert ph[:2] == ["checks", "blocks"] and ph[-1] == "post"
    assert ph == [k for k, _ in via.stats.phases]
    assert sol.stats.reused == via.stats.reused


@pytest.mark.parametrize("d", [2, 3])
def test_a_changed_packing_invalidates_the_reuse(d):
    """After a solve of packing p, a packing with other contacts, or the same contacts at
    moved positions, is not solved with p's cached pattern, ordering or factor: the answers
    of solve_discrete and of the handle's update are a fresh dense solve's."""
    p, law, f, m = _case(d)
    prep = prepare(p, law, solver="direct", tol=TOL)
    first = solve_discrete(p, law, forces=f, moments=m, solver="direct", warn_imbalance=False)
    con = np.asarray(p.contacts)
    deg = np.bincount(con.reshape(-1), minlength=p.num_particles)
    drop = [c for c in range(len(con)) if (deg[con[c]] > 5).all()][:10]
    keep = np.setdiff1d(np.arange(len(con)), drop)
    fewer = p.replace(contacts=p.contacts[keep], contact_points=p.contact_points[keep])
    R = float(np.mean(np.asarray(p.radii)))
    shift = 0.05 * R * np.random.default_rng(2).standard_normal(np.shape(p.positions))
    moved = p.replace(
        positions=np.asarray(p.positions) + shift,
        contact_points=np.asarray(p.contact_points) + 0.5 * (shift[con[:, 0]] + shift[con[:, 1]]),
    )
    for name, q in (("other contacts", fewer), ("moved", moved)):
        assert not prep.matches(q)
        q_ref = _dense_dofs(q, law, f, m, first.constrained)
        assert np.abs(first.q - q_ref).max() > 1e-6 * np.abs(q_ref).max()  # it matters
        sol = solve_discrete(q, law, forces=f, moments=m, solver="direct", warn_imbalance=False)
        assert _rel_to_norm(sol, q_ref) <= 1e3 * TOL, name
        up = prep.update(law, packing=q)
        assert up.reused == ()
        assert _rel_to_norm(up.solve(f, m, packing=q, warn_imbalance=False), q_ref) <= 1e3 * TOL, (
            name
        )


def test_progress_runs_through_the_handle():
    """prepare(progress=...) reports the preparation's and the first solve's phases and
    ends the report; a later solve reports nothing."""
    p, law, f, m = _case(2)
    seen = []
    prep = prepare(p, law, solver="direct", progress=seen.append)
    prep.solve(f, m, warn_imbalance=False)
    msgs = [e.message for e in seen]
    assert msgs[0] == "checks" and msgs[-1] == "done" and seen[-1].finished
    assert {"blocks", "factor / solve", "solve", "post"} <= set(msgs)
    n = len(seen)
    prep.solve(-f, m, warn_imbalance=False)
    assert len(seen) == n


def test_the_post_processing_compiled_ahead_is_the_one_the_solution_uses(monkeypatch, caplog):
    # the thread started beside the factor compiles exactly what host_solution calls: the
    # call then compiles no post-processing, and the answers are those of the compile-at-call
    import logging

    import jax

    from jaxgran.discrete import routes
    from jaxgran.discrete.assembly import _law_arrays

    p = large_random_disks(57, seed=5)  # a shape no other test compiles
    law = LinearContactLaw(kn=1.0, ks=0.4, G=0.05)
    f = np.random.default_rng(3).standard_normal((p.num_particles, 2))
    f -= f.mean(axis=0)
    kw = dict(forces=f, solver="direct", warn_imbalance=False)

    def post_compiles(run):
        caplog.clear()
        with caplog.at_level(logging.WARNING), jax.log_compiles(True):
            out = run()
        return out, sum("Compiling jit(_post_impl)" in r.getMessage() for r in caplog.records)

    monkeypatch.setattr(routes, "POST_AHEAD_MIN", 10**12)
    assert routes.compile_post_ahead(p, _law_arrays(law, p.num_contacts)) is None
    ref, n = post_compiles(lambda: solve_discrete(p, law, **kw))  # compiled at the call
    assert n == 1
    jax.clear_caches()
    monkeypatch.setattr(routes, "POST_AHEAD_MIN", 0)
    thread = routes.compile_post_ahead(p, _law_arrays(law, p.num_contacts))
    thread.join()
    sol, n = post_compiles(lambda: solve_discrete(p, law, **kw))
    assert n == 0  # (its own thread's compile hits the cache too)
    assert np.array_equal(sol.contact_forces, ref.contact_forces)
    assert float(sol.energy_total) == float(ref.energy_total)
    # a traced law (the differentiable route's tracing) is not compiled ahead
    traced = jax.jit(lambda kn: routes.compile_post_ahead(p, law.replace(kn=kn)) is None)
    assert traced(1.0)
