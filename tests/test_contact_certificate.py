"""The contact-stiffness certificate of every route (issue 15): where every contact's
S_c is positive definite (ratio CERTIFY_RATIO) and no geometric stiffness enters, the exact
support checks certify K_ff regular and the spectral probe (a second solve of an iterative
route, one more right-hand side of a factor) is skipped; a
law with ks = 0, G = 0 or a spring just under the ratio still runs the probe, and singular
systems still raise SingularSystemError on every route, the pure-JAX CG of
solve_displacements included."""

from __future__ import annotations

import jax
import numpy as np
import pytest
from coupled_law import CoupledLaw

from jaxgran.discrete import (
    differentiable,
    prepare,
    prepared_system,
    solve_discrete,
    solve_displacements,
)
from jaxgran.discrete.amg import AMGSolver
from jaxgran.discrete.assembly import contact_blocks
from jaxgran.discrete.checks import (
    CERTIFY_RATIO,
    MAX_GAIN,
    contact_certificate,
    law_certificate,
    linear_law_certificate,
    pair_stiffness,
)
from jaxgran.errors import SingularSystemError
from jaxgran.law import LinearContactLaw, Prestressed
from jaxgran.operators import pair_operator, tangent
from jaxgran.packings import hexagonal_disks
from jaxgran.packings.large import large_random_disks, large_random_spheres

ITERATIVE = [AMGSolver(max_coarse=20), "cg", "block_cg"]
FACTORS = ["direct", "cholmod", "pardiso"]
TOL = 1e-10


def _name(route):
    return route if isinstance(route, str) else "amg"


def _case(d: int):
    p = large_random_disks(120, seed=3) if d == 2 else large_random_spheres(60, seed=3)
    rng = np.random.default_rng(1)
    f = rng.standard_normal((p.num_particles, d))
    f -= f.mean(axis=0)
    return p, f


def _solve(p, law, f, route):
    return solve_discrete(p, law, forces=f, solver=route, tol=TOL, warn_imbalance=False)


def _close(sol, ref):
    """u and omega (lengths of the mean radius) equal to ref's to 1e3 x the tolerance,
    relative to ref's largest motion."""
    L = float(np.mean(np.asarray(ref.packing.radii)))
    scale = max(np.abs(ref.u).max(), L * np.abs(ref.omega).max())
    err = max(np.abs(sol.u - ref.u).max(), L * np.abs(sol.omega - ref.omega).max())
    return err / scale


@pytest.fixture
def probes(monkeypatch):
    """The number of spectral probes (an iterative route's, a factor's) run while the test
    runs."""
    count = [0]
    for name in ("_probe_iterative", "_probe_load"):
        real = getattr(prepared_system, name)

        def counted(*args, _real=real, **kwargs):
            count[0] += 1
            return _real(*args, **kwargs)

        monkeypatch.setattr(prepared_system, name, counted)
    return count


def _rotate(w, x):
    """``w x x`` (2D: w the z-component)."""
    return w[0] * np.array([-x[1], x[0]]) if len(x) == 2 else np.cross(w, x)


def test_pair_operator_has_rank_k_and_the_pair_rigid_motions_as_kernel():
    # the certificate's premise, checked on the pair operator itself (eqns 1-2)
    for p in (large_random_disks(30, seed=0), large_random_spheres(30, seed=0)):
        d = p.dim
        k = 3 if d == 2 else 6
        D = np.asarray(pair_operator(p.r_ac, p.r_bc))  # (M, k, 2k)
        sv = np.linalg.svd(D, compute_uv=False)
        assert (sv[:, k - 1] > 1e-3 * sv[:, 0]).all()  # rank k (theta in radians, r ~ 1)
        X = np.asarray(p.X)
        con = np.asarray(p.contacts)
        rng = np.random.default_rng(0)
        for c in range(5):  # a rigid motion of the pair: w, u_b - u_a = w x (X_b - X_a)
            xa, xb = X[con[c, 0]], X[con[c, 1]]
            t, w = rng.standard_normal(d), rng.standard_normal(k - d)
            ua, ub = (t + _rotate(w, x) for x in (xa, xb))
            q = np.concatenate([ua, w, ub, w])
            assert np.abs(D[c] @ q).max() <= 1e-12 * np.abs(q).max()


@pytest.mark.parametrize("d", [2, 3])
def test_pair_stiffness_recovers_the_law_hessian_from_the_blocks(d):
    # S_c back from the assembled blocks D^T S D, against the law's own Hessian
    p, _ = _case(d)
    for law in (LinearContactLaw(kn=1.0, ks=0.4, G=0.05), CoupledLaw(1.0, 0.4, 0.05, 0.3)):
        S = np.asarray(tangent(law, p)[0])
        err = np.abs(pair_stiffness(contact_blocks(p, law), p) - S).max()
        assert err <= 1e-12 * np.abs(S).max()


def test_contact_certificate_on_hand_made_stiffnesses():
    p = large_random_disks(30, seed=0)
    M = p.num_contacts
    L = float(np.mean(np.asarray(p.radii)))
    S = np.zeros((M, 3, 3))
    S[:, 0, 0], S[:, 1, 1], S[:, 2, 2] = 2.0, 1.0, 0.5 * L * L  # ||S~||_inf = 2
    assert contact_certificate(p, S, None) == ""
    soft = S.copy()
    soft[4, 1, 1] = 0.9 * CERTIFY_RATIO * 2.0  # just under the ratio
    why = contact_certificate(p, soft, None)
    assert "contact 4" in why and "9e-09" in why
    soft[4, 1, 1] = 1.1 * CERTIFY_RATIO * 2.0  # just over
    assert contact_certificate(p, soft, None) == ""
    assert "geometric" in contact_certificate(p, S, np.zeros((M, 2, 2)))
    S[:, 2, 2] = 0.0  # G = 0
    assert "contact 0" in contact_certificate(p, S, None)


@pytest.mark.parametrize("d", [2, 3])
def test_the_linear_law_certificate_is_never_looser_than_the_matrix_one(d):
    # from the constants alone (O(M)) against S_c read back from the blocks and Cholesky:
    # the same verdict away from the ratio, and never a certificate the matrix test refuses
    p, _ = _case(d)
    M = p.num_contacts
    rng = np.random.default_rng(2)
    L2 = float(np.mean(np.asarray(p.radii))) ** 2
    base = dict(kn=rng.uniform(0.5, 2.0, M), ks=rng.uniform(0.2, 1.0, M), G=0.05 * L2)
    if d == 3:
        base.update(kt=rng.uniform(0.2, 1.0, M), Gn=rng.uniform(0.02, 0.08, M) * L2)
    top = (3 if d == 2 else 6) * float(base["kn"].max())  # k lambda_max: kn is the largest
    verdicts = []
    for mult in (0.05, 0.9, 1.1, 3.0, 1e3, 1e8):  # 0.05 k < 1: both refuse
        ks = base["ks"].copy()
        ks[5] = mult * CERTIFY_RATIO * top
        law = LinearContactLaw(**{**base, "ks": ks})
        blocks = contact_blocks(p, law)
        fast = linear_law_certificate(p, law)
        full = contact_certificate(p, pair_stiffness(blocks, p), None)
        assert fast == law_certificate(p, law, blocks, None)
        assert (fast == "") == (mult >= 1.0)  # the bound k lambda_max is the test's scale
        assert fast == "" or "contact 5" in fast
        assert full == "" or fast != ""  # never looser
        verdicts.append((fast == "", full == ""))
    assert verdicts[0] == (False, False) and verdicts[-1] == (True, True)


@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("route", ITERATIVE + FACTORS[1:], ids=_name)
def test_certified_systems_skip_the_probe_and_keep_the_answer(d, route, probes, monkeypatch):
    p, f = _case(d)
    for law in (LinearContactLaw(kn=1.0, ks=0.4, G=0.05), CoupledLaw(1.0, 0.4, 0.05, 0.1)):
        sol = _solve(p, law, f, route)
        assert sol.stats.info.endswith("regular by: contacts")
        assert probes[0] == 0
        with monkeypatch.context() as m:  # the reference: SuperLU with the probe forced
            m.setattr(prepared_system, "law_certificate", lambda *a: "forced")
            ref = _solve(p, law, f, "direct")
        assert ref.stats.info.endswith("regular by: probe") and probes[0] == 1
        probes[0] = 0
        assert _close(sol, ref) <= 1e3 * TOL


@pytest.mark.parametrize("route", FACTORS)
def test_a_certified_factor_takes_its_gain_from_the_load_solve(route, probes):
    # no probe at prepare; the first load solve gives the gain an update's bound carries on
    p, f = _case(2)
    law = LinearContactLaw(kn=1.0, ks=0.4, G=0.05)
    ps = prepare(p, law, solver=route, tol=TOL)
    assert np.isnan(ps.gain) and "probe" not in ps.phases
    sol = ps.solve(forces=f, warn_imbalance=False)
    assert sol.stats.info.endswith("regular by: contacts") and probes[0] == 0
    assert 1.0 <= ps.gain < MAX_GAIN
    up = ps.update(law.replace(kn=1.2, ks=0.5))  # spread 1.25: the old factor and bound kept
    again = up.solve(forces=f, warn_imbalance=False)
    assert again.stats.info.endswith("regular by: update") and probes[0] == 0
    assert up.gain == pytest.approx(ps.gain * 1.25, rel=1e-12)
    ref = _solve(p, law.replace(kn=1.2, ks=0.5), f, "direct")
    assert _close(again, ref) <= 1e3 * TOL


@pytest.mark.parametrize("route", ITERATIVE + FACTORS, ids=_name)
def test_singular_contact_stiffness_runs_the_probe(route, probes):
    p, f = _case(2)
    # G = 0: regular (the stretch springs' lever arms hold the rotations), S_c singular
    sol = _solve(p, LinearContactLaw(kn=1.0, ks=0.4, G=0.0), f, route)
    assert sol.stats.info.endswith("regular by: probe") and probes[0] == 1
    # ks = 0 on the hexagonal lattice: singular, and the probe says so on every route
    hexp = hexagonal_disks(4, 4, 1.0)
    fh = np.zeros((hexp.num_particles, 2))
    with pytest.raises(SingularSystemError):
        _solve(hexp, LinearContactLaw(kn=1.0, ks=0.0, G=0.0), fh + 1e-3, route)
    # carried forces (geometric stiffness): the probe, whatever S_c
    law = Prestressed(LinearContactLaw(kn=1.0, ks=0.4, G=0.05), force=1e-3 * p.normals)
    before = probes[0]
    sol = _solve(p, law, f, route)
    assert sol.stats.info.endswith("regular by: probe") and probes[0] == before + 1


@pytest.mark.parametrize("route", ITERATIVE, ids=_name)
def test_a_spring_just_under_the_ratio_falls_back_to_the_probe(route, probes):
    p, f = _case(2)
    M = p.num_contacts
    base = LinearContactLaw(kn=1.0, ks=0.4, G=0.05)
    S, _ = tangent(base, p)
    L = float(np.mean(np.asarray(p.radii)))
    t = np.array([1.0, 1.0, L])
    lam_max = float(np.linalg.eigvalsh(np.asarray(S) / t[:, None] / t[None, :])[:, -1].max())
    # lambda_max <= ||S~||_inf <= k lambda_max: just under / over the certificate's bound
    for ks0, certified in ((0.5 * CERTIFY_RATIO * lam_max, False), (3.5e-8 * lam_max, True)):
        ks = np.full(M, 0.4)
        ks[7] = ks0
        before = probes[0]
        sol = _solve(p, LinearContactLaw(kn=1.0, ks=ks, G=0.05), f, route)
        which = "contacts" if certified else "probe"
        assert sol.stats.info.endswith(f"regular by: {which}")
        assert probes[0] == before + (not certified)
        ref = _solve(p, LinearContactLaw(kn=1.0, ks=ks, G=0.05), f, "direct")
        assert _close(sol, ref) <= 1e3 * TOL


# --------------------------------------------------------------------------- solve_displacements


@pytest.fixture
def jax_probes(monkeypatch):
    """The number of spectral probes solve_displacements runs while the test runs."""
    count = [0]
    real = differentiable._certify_iterative

    def counted(*args, **kwargs):
        count[0] += 1
        return real(*args, **kwargs)

    monkeypatch.setattr(differentiable, "_certify_iterative", counted)
    return count


def _jax_solve(p, law, f, constrained):
    N, d = p.num_particles, p.dim
    with jax.enable_x64(True):
        u, om = solve_displacements(
            p, law, f, np.zeros((N, d * (d - 1) // 2)), constrained, tol=TOL
        )
    return np.asarray(u), np.asarray(om).reshape(N, -1)


@pytest.mark.parametrize("d", [2, 3])
def test_solve_displacements_certified_skips_the_probe_and_keeps_the_answer(d, jax_probes):
    p, f = _case(d)
    law = LinearContactLaw(kn=1.0, ks=0.4, G=0.05)
    ref = _solve(p, law, f, "direct")
    u, om = _jax_solve(p, law, f, ref.constrained)
    assert jax_probes[0] == 0
    L = float(np.mean(np.asarray(p.radii)))
    scale = max(np.abs(ref.u).max(), L * np.abs(ref.omega).max())
    err = max(np.abs(u - ref.u).max(), L * np.abs(om - ref.omega.reshape(om.shape)).max())
    assert err <= 1e3 * TOL * scale
    if d == 2:  # G = 0 (S_c singular, the disks regular; spheres go floppy): the probe runs
        _jax_solve(p, LinearContactLaw(kn=1.0, ks=0.4, G=0.0), f, ref.constrained)
        assert jax_probes[0] == 1


def test_solve_displacements_with_ks_zero_still_raises(jax_probes):
    # ks = 0 on the hexagonal lattice: every dof has stiffness (G > 0), no particle is
    # floppy alone, yet the disks can rotate together: only the probe can tell
    hexp = hexagonal_disks(4, 4, 1.0)
    N = hexp.num_particles
    held = np.zeros((N, 3), bool)
    held[0] = True
    law = LinearContactLaw(kn=1.0, ks=0.0, G=0.05)
    assert contact_certificate(hexp, tangent(law, hexp)[0], None) != ""
    with pytest.raises(SingularSystemError) as e:
        _jax_solve(hexp, law, np.full((N, 2), 1e-3), held)
    assert e.value.kind == "mechanism" and jax_probes[0] == 1
