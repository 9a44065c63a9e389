"""Gradients along a load path by the adjoint sweep (issue 13, item 5): equal to the forward
(tangent-linear) sweep, to central finite differences, for the peak stress, per contact,
with sliding (a non-symmetric tangent: the transpose matters), with strain- and
stress-controlled entries and a change of control, on free packings (T, M) and in 3D."""

import numpy as np
import pytest

import jaxgran
from jaxgran.errors import OptionError
from jaxgran.incremental import (
    CellTarget,
    FrictionalLaw,
    Objective,
    ParticleTarget,
    PathTape,
    biaxial,
    isotropic,
    load_path,
    path_gradient,
    simple_shear,
)
from jaxgran.incremental.newton import LinearSolver
from jaxgran.incremental.system import evaluate, internal_force
from jaxgran.periodic import PeriodicPacking, cubic_lattice, jittered_hexagonal

P = 0.01
NAMES = ("mu", "kn", "ks", "G", "mu_r")


def _rel(a, b):
    return abs(a - b) / abs(b)


# ------------------------------------------------------------------ 2D periodic cell


@pytest.fixture(scope="module")
def cell():
    return jittered_hexagonal(2, 2, jitter=0.08, gap_tolerance=0.24, seed=3)


def _cell_law(pk, kn=1.0):
    rng = np.random.default_rng(0)
    M = pk.num_contacts
    return FrictionalLaw(kn=kn * rng.uniform(0.5, 1.5, M), ks=0.5 * rng.uniform(0.5, 1.5, M),
                         G=0.05, mu=0.15, mu_r=0.1)  # fmt: skip


def _scalar_law():
    return FrictionalLaw(kn=1.0, ks=0.5, G=0.05, mu=0.15, mu_r=0.1)


# isotropic (stress control from the held start), biaxial (axial strain control, lateral
# stress control; contacts slide), then sigma_yy stress-controlled again (the load starts
# from the internal force: unloading, every contact sticks)
CELL_PATH = [isotropic(P, steps=1), biaxial(-0.006, -P, steps=3),
             CellTarget(stress={(1, 1): -1.5 * P}, steps=2)]  # fmt: skip


def _run(pk, law, path, **kw):
    tape = PathTape()
    r = load_path(pk, law, path, gaps="zero", tangent_steps=(), tape=tape, **kw)
    return r, tape


@pytest.fixture(scope="module")
def cell_run(cell):
    law = _scalar_law()
    return law, *_run(cell, law, CELL_PATH, sensitivities=NAMES)


def test_path_has_sliding_a_nonsymmetric_tangent_and_a_change_of_control(cell_run):
    law, r, tape = cell_run
    assert (
        r.sliding_fraction[2] > 0 and r.sliding_fraction[4] > 0.2 and r.sliding_fraction[-1] == 0.0
    )
    # sigma_xx holds the lateral stress, sigma_yy ends at the last target's load
    assert _rel(r.sigma[-1, 0, 0], -P) < 1e-10 and _rel(r.sigma[-1, 1, 1], -1.5 * P) < 1e-10
    out = evaluate(tape.system, law, tape.states[3], tape.xs[4] - tape.xs[3])
    K = out["K"].toarray()
    assert np.abs(K - K.T).max() > 1e-3 * np.abs(K).max()


def _weights(S, d, seed=0):
    return np.random.default_rng(seed).normal(size=(S, d, d))


def test_adjoint_equals_forward_sweep_weighted_over_steps(cell_run):
    law, r, tape = cell_run
    W = _weights(r.steps, 2)
    got = path_gradient(tape, Objective.over_steps(sigma=W), NAMES)
    for p in NAMES:
        fwd = float(np.einsum("sij,sij->", W, r.dsigma[p]))
        scale = max(abs(fwd), np.abs(np.einsum("sij,sij->s", np.abs(W), np.abs(r.dsigma[p]))).max())
        assert abs(got[p] - fwd) <= 1e-8 * scale, p
    assert abs(got["G"]) > 1e-4 * abs(got["kn"])  # rotations matter in the jittered cell


def test_adjoint_at_one_step_and_peak_equal_forward(cell_run):
    law, r, tape = cell_run
    for step in (2, 4, -1):
        got = path_gradient(tape, Objective.at(step, sigma=[[0.0, 0.3], [0.0, 1.0]]), NAMES)
        for p in NAMES:
            fwd = 0.3 * r.dsigma[p][step, 0, 1] + r.dsigma[p][step, 1, 1]
            assert abs(got[p] - fwd) <= 1e-8 * np.abs(r.dsigma[p][step]).max(), (step, p)
    k, peak = r.peak_sensitivity(1, 1)
    assert k == 4  # the peak axial stress is at the end of the biaxial target
    got = path_gradient(tape, Objective.peak_stress(1, 1), NAMES)
    for p in NAMES:
        assert abs(got[p] - peak[p]) <= 1e-8 * np.abs(r.dsigma[p][k]).max(), p


def test_transposed_solve_matters(cell_run, monkeypatch):
    """With K instead of K^T in the backward solves the sliding increments give a wrong
    gradient: the check above would fail."""
    law, r, tape = cell_run
    W = _weights(r.steps, 2)
    fwd = float(np.einsum("sij,sij->", W, r.dsigma["mu"]))

    def untransposed(self, out, free, rhs, factorization=None):
        return self.solve(out, free, rhs), factorization

    monkeypatch.setattr(LinearSolver, "solve_transposed", untransposed)
    wrong = path_gradient(tape, Objective.over_steps(sigma=W), ("mu",))["mu"]
    assert abs(wrong - fwd) > 1e-3 * abs(fwd)


def test_adjoint_equals_central_differences(cell, cell_run):
    law, r, tape = cell_run
    obj = Objective.at(-1, sigma=[[1.0, 0.5], [0.5, 0.0]]) + Objective.peak_stress(1, 1)
    obj = obj + Objective.at(-1, E=[[0.0, 0.0], [0.0, 1.0 / 0.006]])  # strain where stress holds
    got = path_gradient(tape, obj, NAMES)
    for p in NAMES:
        v = getattr(law, p)
        h = 1e-6 * v
        jp = obj.value(load_path(cell, law.replace(**{p: v + h}), CELL_PATH, gaps="zero",
                                 tangent_steps=()))  # fmt: skip
        jm = obj.value(load_path(cell, law.replace(**{p: v - h}), CELL_PATH, gaps="zero",
                                 tangent_steps=()))  # fmt: skip
        fd = (jp - jm) / (2 * h)
        assert abs(got[p] - fd) <= 1e-5 * max(abs(fd), abs(obj.value(r)) / v), p


def test_per_contact_gradient_sums_to_scalar_and_matches_differences(cell, cell_run):
    law, r, tape = cell_run
    obj = Objective.at(4, sigma=np.eye(2))
    per = path_gradient(tape, obj, ("kn", "ks"), per_contact=True)
    scal = path_gradient(tape, obj, ("kn", "ks"))
    for p in ("kn", "ks"):
        assert per[p].shape == (tape.system.M,)
        assert abs(per[p].sum() - scal[p]) <= 1e-10 * np.abs(per[p]).sum()
    J0 = obj.value(r)
    for c in np.argsort(-np.abs(per["kn"]))[:2]:
        kn = np.full(tape.system.M, law.kn)
        h = 1e-6
        kn[c] += h
        jp = obj.value(load_path(cell, law.replace(kn=kn.copy()), CELL_PATH, gaps="zero",
                                 tangent_steps=()))  # fmt: skip
        kn[c] -= 2 * h
        jm = obj.value(load_path(cell, law.replace(kn=kn), CELL_PATH, gaps="zero",
                                 tangent_steps=()))  # fmt: skip
        fd = (jp - jm) / (2 * h)
        assert abs(per["kn"][c] - fd) <= 1e-5 * max(abs(fd), abs(J0)), c
        assert abs(fd) > 1e-3 * abs(J0) / tape.system.M  # the contact matters


def test_per_contact_law_gradient_and_no_kept_factorizations(cell):
    law = _cell_law(cell)
    r, tape = _run(cell, law, CELL_PATH)
    obj = Objective.at(-2, sigma=np.eye(2))
    got = path_gradient(tape, obj, ("kn", "mu"))
    assert got["kn"].shape == (cell.num_contacts,) and isinstance(got["mu"], float)
    tape_nf = PathTape(keep_factorizations=False)
    load_path(cell, law, CELL_PATH, gaps="zero", tangent_steps=(), tape=tape_nf)
    nf = path_gradient(tape_nf, obj, ("kn", "mu"))
    assert np.abs(nf["kn"] - got["kn"]).max() <= 1e-10 * np.abs(got["kn"]).max()
    assert _rel(nf["mu"], got["mu"]) < 1e-10


def test_no_sliding_limit_mu_infinite_gives_finite_gradients(cell):
    """mu = mu_r = inf (the unused branch of the Coulomb cap must not give 0 * inf)."""
    law = FrictionalLaw(kn=1.0, ks=0.5, G=0.05)
    r, tape = _run(cell, law, CELL_PATH, sensitivities=("kn", "ks", "G"))
    got = path_gradient(tape, Objective.at(-1, sigma=np.eye(2)), NAMES)
    assert got["mu"] == 0.0 and got["mu_r"] == 0.0
    for p in ("kn", "ks", "G"):
        assert abs(got[p] - np.trace(r.dsigma[p][-1])) <= 1e-8 * np.abs(r.dsigma[p][-1]).max()


# ------------------------------------------------------------------ free packing (T, M)


def _free_patch():
    pos = [[i + 0.5 * (j % 2), j * np.sqrt(3) / 2] for i in range(3) for j in range(3)]
    pk = jaxgran.Packing.from_arrays(np.array(pos), 0.5, gap_tolerance=1e-6)
    return pk, -0.01 * np.asarray(pk.normals)  # every contact carries a compression


def _free_path(pk, force):
    """Bottom row held; the top row pressed down (prescribed) while sideways loads (stress
    control, about the reference's own) shear the patch (contacts slide and open); the top
    held sideways (a change of control), then loaded back (loads from the internal force)."""
    s = jaxgran.incremental.system.build_system(pk)
    F0 = internal_force(s, np.concatenate([force, np.zeros((s.M, 1))], 1)).reshape(-1, 3)
    bottom, top = (0, 3, 6), (2, 5, 8)
    hold = {(p, c): 0.0 for p in bottom for c in range(3)}
    return [ParticleTarget(motions={**hold, **{(p, 1): -0.005 for p in top}}, steps=2),
            ParticleTarget(loads={(p, 0): F0[p, 0] + 0.01 for p in top}, steps=3),
            ParticleTarget(motions={(p, 0): 0.0 for p in top}, steps=1),
            ParticleTarget(loads={(p, 0): F0[p, 0] - 0.005 for p in top}, steps=2)]  # fmt: skip


def test_free_packing_T_and_M_objectives_forward_and_differences():
    pk, force = _free_patch()
    path = _free_path(pk, force)
    law = FrictionalLaw(kn=1.0, ks=0.4, G=0.02, mu=0.25, mu_r=0.05)
    tape = PathTape()
    r = load_path(pk, law, path, force=force, tangent_steps=(), tape=tape,
                  sensitivities=("kn", "mu"))  # fmt: skip
    assert r.sliding_fraction[4] > 0.2 and r.open_fraction[5] > 0
    rng = np.random.default_rng(2)
    obj = Objective.at(-1, sigma=rng.normal(size=(2, 2)), T=rng.normal(size=(2, 2, 2)),
                       M=rng.normal(size=(2, 1)))  # fmt: skip
    got = path_gradient(tape, obj, NAMES)
    gs = path_gradient(tape, Objective.over_steps(sigma=_weights(r.steps, 2)), ("kn", "mu"))
    for p in ("kn", "mu"):
        fwd = float(np.einsum("sij,sij->", _weights(r.steps, 2), r.dsigma[p]))
        assert _rel(gs[p], fwd) < 1e-8, p
    for p in NAMES:
        v = getattr(law, p)
        h = 1e-6 * v
        run = [load_path(pk, law.replace(**{p: v + e * h}), path, force=force, tangent_steps=())
               for e in (1, -1)]  # fmt: skip
        fd = (obj.value(run[0]) - obj.value(run[1])) / (2 * h)
        assert abs(got[p] - fd) <= 1e-5 * max(abs(fd), abs(obj.value(r)) / v), p


# ------------------------------------------------------------------ 3D periodic cell


def test_3d_simple_shear_with_sliding_forward_and_differences():
    lat = cubic_lattice(2)
    pos = np.asarray(lat.positions) + 0.02 * np.random.default_rng(1).uniform(-1, 1, (8, 3))
    pk = PeriodicPacking.from_arrays(pos, 0.5, np.asarray(lat.cell), gap_tolerance=0.1)
    law = FrictionalLaw(kn=1.0, ks=0.5, G=0.05, mu=0.3, mu_r=0.1)
    path = [isotropic(P, d=3, steps=1), simple_shear(0.03, d=3, pressure=P, steps=3)]
    r, tape = _run(pk, law, path, sensitivities=NAMES)
    assert r.sliding_fraction[-1] > 0.2
    obj = Objective.at(-1, sigma=np.diag([0.0, 0.0, 0.0]) + np.eye(3)[0:1].T @ np.eye(3)[1:2])
    got = path_gradient(tape, obj, NAMES)
    for p in NAMES:
        assert abs(got[p] - r.dsigma[p][-1, 0, 1]) <= 1e-8 * np.abs(r.dsigma[p][-1]).max(), p
    for p in ("mu", "ks"):
        v = getattr(law, p)
        h = 1e-6 * v
        run = [load_path(pk, law.replace(**{p: v + s * h}), path, gaps="zero", tangent_steps=())
               for s in (1, -1)]  # fmt: skip
        fd = (obj.value(run[0]) - obj.value(run[1])) / (2 * h)
        assert abs(got[p] - fd) <= 1e-5 * max(abs(fd), abs(obj.value(r)) / v), p


# ------------------------------------------------------------------ bad input


def test_bad_input(cell_run):
    law, r, tape = cell_run
    with pytest.raises(OptionError, match="unknown parameter"):
        path_gradient(tape, Objective.at(1, sigma=np.eye(2)), ("nope",))
    with pytest.raises(OptionError, match="PathTape that recorded"):
        path_gradient(PathTape(), Objective.at(1, sigma=np.eye(2)))
    with pytest.raises(OptionError, match="outside the 7 recorded steps"):
        path_gradient(tape, Objective.at(9, sigma=np.eye(2)))
    with pytest.raises(OptionError, match="T is not defined"):
        path_gradient(tape, Objective.at(1, T=np.zeros((2, 2, 2))))
    with pytest.raises(OptionError, match="give at least one"):
        Objective.at(1)
    with pytest.raises(OptionError, match="records one load path"):
        load_path(tape.system.packing, law, CELL_PATH[:1], gaps="zero", tape=tape)
