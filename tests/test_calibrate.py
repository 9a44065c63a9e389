"""jaxgran.calibrate and jaxgran.measurements: recovery of known spring constants through the
three routes, uncertainty coverage, identifiability, gradients through the discrete solve,
the measurement file format and the CLI command.

The constants are not the paper's: kn = 700, ks = 230, G = 35 (the identifiability test of
loading case I uses the paper's Table 1 stresses)."""

import argparse
import dataclasses
import json
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxgran import LinearContactLaw
from jaxgran.calibrate import (
    ConstitutiveModel,
    DiscreteModel,
    calibrate,
    constitutive_matrix_jax,
    contact_adjacency,
    perturb,
    reference_particle,
    synthetic_cases,
)
from jaxgran.cli.calibrate import add_command as add_calibrate_command
from jaxgran.energy import strain_energy
from jaxgran.errors import LoadError, OptionError, OutputExistsError, ParseError
from jaxgran.measurements import (
    DisplacementCase,
    StrainCase,
    StressStrainCase,
    read_measurements,
    write_measurements,
)
from jaxgran.packings import random_disks

TRUE = {"kn": 700.0, "ks": 230.0, "G": 35.0}
LAW = LinearContactLaw(TRUE["kn"], TRUE["ks"], TRUE["G"])


def marker_cases(packing, loads):
    """Displacements of every third particle (no rotations) in a translated frame."""
    N = packing.num_particles
    cases = synthetic_cases(
        packing, LAW, loads=loads, observed=np.arange(0, N, 3), frame="free", seed=4
    )
    return [dataclasses.replace(c, omega=None) for c in cases]


def rel_err(est: dict) -> float:
    return max(abs(est[k] / v - 1.0) for k, v in TRUE.items() if k in est)


@pytest.fixture(scope="module")
def gen():
    return random_disks(40, 0.5, target_coordination=4.8, seed=3)


@pytest.fixture(scope="module")
def packing(gen):
    return gen.packing


@pytest.fixture(scope="module")
def stresses():
    rng = np.random.default_rng(7)
    return [rng.standard_normal(12) for _ in range(3)]


@pytest.fixture(scope="module")
def loads(packing):
    rng = np.random.default_rng(8)
    N = packing.num_particles
    out = []
    for _ in range(2):
        f = rng.standard_normal((N, 2))
        f -= f.mean(axis=0)
        out.append((f, 0.2 * rng.standard_normal((N, 1))))
    return out


# --------------------------------------------------------------------------- forward models


def test_forward_models_match_the_energy(packing):
    rng = np.random.default_rng(0)
    law = LinearContactLaw(
        700.0 * np.exp(0.2 * rng.standard_normal(packing.num_contacts)), 230.0, 35.0
    )
    model = DiscreteModel(packing)
    cmodel = ConstitutiveModel(packing)
    k, N = 3, packing.num_particles
    x = jnp.asarray(rng.standard_normal(model.n_free))

    def W(q, law):
        q = q.reshape(N, k)
        return strain_energy(packing, law, q[:, :2], q[:, 2:])

    @jax.jit
    def everything(law, x):
        H = jax.hessian(W)(jnp.zeros(N * k), law)
        return (
            cmodel(law),
            constitutive_matrix_jax(packing, law),
            H,
            model.stiffness(law),
            model.matvec(law, x),
        )

    C_op, C_hess, H, Kf, Kx = (np.asarray(a) for a in everything(law, x))
    assert np.max(np.abs(C_op - C_hess)) <= 1e-12 * np.max(np.abs(C_hess))
    H = H[np.ix_(model.free, model.free)]
    assert np.max(np.abs(Kf - H)) <= 1e-12 * np.max(np.abs(H))
    assert np.allclose(
        Kx, H @ np.asarray(x), rtol=0, atol=1e-12 * (np.abs(H) @ np.abs(np.asarray(x))).max()
    )
    assert model.fixed_particles.tolist() == [reference_particle(packing)]
    from jaxgran import continuum

    C_lib = np.asarray(continuum.constitutive_matrix(packing, law))
    assert np.max(np.abs(C_op - C_lib)) <= 1e-12 * np.max(np.abs(C_lib))


def test_discrete_model_equals_solve_discrete(packing, loads):
    from jaxgran import discrete

    f, m = loads[0]
    sol = discrete.solve_discrete(packing, LAW, forces=f, moments=m, warn_imbalance=False)
    for solver in ("dense", "cg"):
        u, w = jax.jit(DiscreteModel(packing, solver=solver).solve_motions)(LAW, f, m)
        scale = np.abs(np.asarray(sol.u)).max()
        assert np.abs(np.asarray(u) - np.asarray(sol.u)).max() <= 1e-9 * scale
        assert np.abs(np.asarray(w) - np.asarray(sol.omega)).max() <= 1e-9 * np.abs(sol.omega).max()
    held = np.flatnonzero(np.asarray(sol.constrained).all(axis=1))
    assert held.tolist() == [reference_particle(packing)]


@pytest.mark.parametrize("solver", ["dense", "cg"])
def test_gradient_through_the_discrete_solve_equals_finite_differences(packing, loads, solver):
    """Reverse and forward mode through ``custom_linear_solve`` (implicit differentiation)
    against central differences, for one kn a contact plus scalar ks and G."""
    model = DiscreteModel(packing, solver=solver, tol=1e-13)
    f, m = loads[0]
    b = jnp.asarray(model.free_loads(f, m))
    w = jnp.asarray(np.random.default_rng(1).standard_normal(model.n_free))
    M = packing.num_contacts

    def J(logp):  # logp = (log kn_1..kn_M, log ks, log G)
        law = LinearContactLaw(jnp.exp(logp[:M]), jnp.exp(logp[M]), jnp.exp(logp[M + 1]))
        return jnp.dot(w, model.solve(law, b))

    h = 1e-5
    idx = np.array([0, 3, M // 2, M, M + 1])
    steps = np.zeros((len(idx), M + 2))
    steps[np.arange(len(idx)), idx] = h

    @jax.jit
    def derivatives(p0):
        fd = (jax.vmap(J)(p0 + steps) - jax.vmap(J)(p0 - steps)) / (2 * h)
        tangent = jnp.zeros_like(p0).at[idx].set(1.0)
        return jax.grad(J)(p0), jax.jvp(J, (p0,), (tangent,))[1], fd

    p0 = jnp.concatenate([jnp.full(M, np.log(700.0)), jnp.log(jnp.array([230.0, 35.0]))])
    g, jvp, fd = (np.asarray(a) for a in derivatives(p0))
    scale = np.abs(g).max()
    assert np.all(np.abs(g[idx] - fd) <= 1e-6 * scale), (g[idx], fd)
    assert abs(jvp - g[idx].sum()) <= 1e-9 * scale


# --------------------------------------------------------------------------- routes, noise free


def test_route_a_strains_recovers_the_constants(packing, stresses):
    cases = synthetic_cases(packing, LAW, stresses=stresses)
    res = calibrate(packing, cases)
    assert res.routes == ("strain",)
    assert rel_err(res.estimates) < 1e-6
    assert res.converged
    assert res.loss_history[-1] < 1e-20 * res.loss_history[0]
    assert [p[0] for p in res.phases] == ["adam", "lm"]
    assert isinstance(res.law, LinearContactLaw)
    assert float(res.law.kn) == pytest.approx(700.0, rel=1e-6)
    # energy shares add up to one and the summary names every constant
    for fr in res.energy_fraction:
        assert sum(fr.values()) == pytest.approx(1.0, abs=1e-9)
        assert fr["fixed constants"] == pytest.approx(0.0, abs=1e-9)
    text = res.summary()
    assert "kn" in text and "G" in text
    json.dumps(res.to_dict())


def test_route_b_displacements_recovers_the_constants(packing, loads):
    cases = synthetic_cases(packing, LAW, loads=loads)
    res = calibrate(packing, cases, steps=20)
    assert res.routes == ("displacement",)
    assert rel_err(res.estimates) < 1e-6
    # tracked markers: a third of the particles, displacements only, in a translated frame
    N = packing.num_particles
    markers = np.arange(0, N, 3)
    cases = marker_cases(packing, loads)
    res = calibrate(packing, cases, steps=0)
    assert rel_err(res.estimates) < 1e-6
    assert res.dof == pytest.approx(2 * 2 * len(markers) - 3 - 2 * 3)


def test_route_c_stress_strain_recovers_the_constants(packing):
    rng = np.random.default_rng(2)
    strains = [1e-3 * rng.standard_normal(12) for _ in range(2)]
    res = calibrate(packing, synthetic_cases(packing, LAW, strains=strains))
    assert res.routes == ("stress_strain",)
    assert rel_err(res.estimates) < 1e-6
    # the uniform-strain block A holds no rotation spring: G is not determined at all
    res = calibrate(packing, synthetic_cases(packing, LAW, strains=strains, block="A"), steps=0)
    assert abs(res.estimates["kn"] / 700.0 - 1) < 1e-6
    assert abs(res.estimates["ks"] / 230.0 - 1) < 1e-6
    assert res.poorly_determined == ("G",)
    assert "no information" in res.reasons["G"]
    assert np.isinf(res.standard_error("G"))
    assert res.energy_fraction[0]["G"] == pytest.approx(0.0, abs=1e-12)


def test_fixed_constants_and_init(packing, stresses):
    cases = synthetic_cases(packing, LAW, stresses=stresses[:1])
    res = calibrate(
        packing, cases, params=("kn", "ks"), fixed={"G": 35.0}, init={"kn": 100.0, "ks": 10.0}
    )
    assert rel_err(res.estimates) < 1e-6
    assert set(res.estimates) == {"kn", "ks"}
    frac = res.energy_fraction[0]
    assert frac["fixed constants"] > 0
    assert frac["kn"] + frac["ks"] + frac["fixed constants"] == pytest.approx(1.0)


# --------------------------------------------------------------------------- noise, uncertainty


def _check_calibrated(trials):
    """Over noisy trials (estimates, standard errors), the scatter of the estimates is what
    the standard errors say: the ratio of the empirical std to the mean reported standard
    error lies in [0.55, 1.7] for every constant (20 trials: the ratio's own sampling error
    is ~16 %; measured 0.63 to 1.26), so standard errors off by 2x fail; and the estimates
    are unbiased (their mean within 3 standard errors of the mean of the truth).
    The noise is small enough for the linearization behind the standard errors to hold (at
    2 % on the markers G is sometimes estimated at its bound 0, with an infinite error)."""
    n = len(trials)
    for k, v in TRUE.items():
        est = np.array([t[0][k] for t in trials])
        se = np.array([t[1][k] for t in trials])
        ratio = est.std(ddof=1) / se.mean()
        assert 0.55 <= ratio <= 1.7, (k, ratio)
        assert abs(est.mean() - v) <= 3.0 * se.mean() / np.sqrt(n), (k, est.mean(), v)
        assert se.std() <= 0.5 * se.mean()  # the standard errors themselves are stable


def _trial(res):
    return res.estimates, {k: res.standard_error(k) for k in TRUE}


def test_standard_errors_match_the_scatter_of_noisy_estimates(packing, stresses, loads):
    clean = synthetic_cases(packing, LAW, stresses=stresses)
    trials = [
        _trial(calibrate(packing, perturb(clean, 0.01, seed=seed), steps=0)) for seed in range(20)
    ]
    _check_calibrated(trials)
    # without stds the residual variance is estimated: still calibrated
    trials = []
    for seed in range(20):
        noisy = [dataclasses.replace(c, std=None) for c in perturb(clean, 0.01, seed=100 + seed)]
        res = calibrate(packing, noisy, steps=0)
        assert res.residual_variance < 1.0  # relative units: ~ (1% of the RMS)^2 / RMS^2
        trials.append(_trial(res))
    _check_calibrated(trials)
    # route (b), markers in a free frame (0.2 % noise: see _check_calibrated)
    clean_b = marker_cases(packing, loads)
    trials = [
        _trial(calibrate(packing, perturb(clean_b, 0.002, seed=seed), steps=0))
        for seed in range(20)
    ]
    _check_calibrated(trials)


def test_case_I_alone_does_not_determine_G(packing):
    """Table 1 case I: the rotation springs store a tiny share of the energy, so G is
    flagged; cases I and II together determine kn, ks and G."""
    from jaxgran.measurements import _stress_from_mapping
    from jaxgran.paper import paper_tables

    t1 = paper_tables()["table1_applied_stress"]
    p = packing
    S = {c: _stress_from_mapping({"table1": t1[f"case_{c}"]}, 2, what="t")[0] for c in ("I", "II")}
    res = calibrate(p, synthetic_cases(p, LAW, stresses=[S["I"]]), steps=0)
    assert rel_err(res.estimates) < 1e-6  # noise free: still recovered ...
    assert "G" in res.poorly_determined and "kn" not in res.poorly_determined
    assert res.energy_fraction[0]["G"] < 0.01
    assert res.error_amplification[2] > 10 * res.error_amplification[0]
    assert res.smallest_eigenvector[2] ** 2 > 0.5
    both = calibrate(p, synthetic_cases(p, LAW, stresses=[S["I"], S["II"]]), steps=0)
    assert both.fisher_condition_number < res.fisher_condition_number
    assert both.error_amplification[2] < res.error_amplification[2] / 3
    # ... but with 1% noise case I alone leaves G uncertain by far more than kn
    noisy = calibrate(p, perturb(synthetic_cases(p, LAW, stresses=[S["I"]]), 0.01, seed=0), steps=0)
    assert noisy.relative_standard_error("G") > 20 * noisy.relative_standard_error("kn")


def test_3d_recovers_all_six_constants():
    from jaxgran.packings import random_spheres

    p = random_spheres(30, 0.5, target_coordination=6.5, seed=0).packing
    law = LinearContactLaw(700.0, 230.0, kt=150.0, Gn=10.0, Gs=35.0, Gt=50.0)
    rng = np.random.default_rng(0)
    N = p.num_particles
    f = rng.standard_normal((N, 3))
    loads = [(f - f.mean(0), 0.1 * rng.standard_normal((N, 3)))]
    cases = synthetic_cases(
        p, law, loads=loads, stresses=[rng.standard_normal(36) for _ in range(3)]
    )
    names = ("kn", "ks", "kt", "Gn", "Gs", "Gt")
    res = calibrate(p, cases, params=names, steps=0)
    truth = dict(kn=700.0, ks=230.0, kt=150.0, Gn=10.0, Gs=35.0, Gt=50.0)
    assert max(abs(res.estimates[k] / v - 1) for k, v in truth.items()) < 1e-6
    assert [sum(fr[k] for k in names) for fr in res.energy_fraction] == pytest.approx([1.0] * 4)


# --------------------------------------------------------------------------- per contact, priors


def test_per_contact_kn_recovered_from_displacements():
    p = random_disks(16, 0.5, target_coordination=4.6, seed=1).packing
    rng = np.random.default_rng(5)
    kn = 700.0 * np.exp(0.3 * rng.standard_normal(p.num_contacts))
    law = LinearContactLaw(kn, 230.0, 35.0)
    N = p.num_particles
    loads = []
    for _ in range(3):
        f = rng.standard_normal((N, 2))
        loads.append((f - f.mean(0), 0.2 * rng.standard_normal((N, 1))))
    cases = synthetic_cases(p, law, loads=loads)
    res = calibrate(
        p, cases, params=("kn",), per_contact=("kn",), fixed={"ks": 230.0, "G": 35.0}, steps=0
    )
    assert res.estimates["kn"].shape == (p.num_contacts,)
    assert np.max(np.abs(res.estimates["kn"] / kn - 1)) < 1e-6
    assert res.parameter_names[0] == "kn[0]"
    assert res.standard_error("kn").shape == (p.num_contacts,)


def test_per_contact_smoothness_and_prior(packing, stresses):
    cases = synthetic_cases(packing, LAW, stresses=stresses)
    cases = [
        dataclasses.replace(c, std=np.full(12, 0.01 * np.sqrt(np.mean(c.strain**2)))) for c in cases
    ]
    res = calibrate(packing, cases, per_contact=("kn",), smoothness=10.0, steps=0)
    assert np.max(np.abs(res.estimates["kn"] / 700.0 - 1)) < 1e-6  # uniform truth
    assert rel_err({k: res.estimates[k] for k in ("ks", "G")}) < 1e-6
    assert any("prior or smoothness" in why for why in res.reasons.values())
    assert 0 < res.dof < 36 - 3  # the smoothness leaves more than 3 effective parameters
    edges = contact_adjacency(packing)
    con = np.asarray(packing.contacts)
    shared = [len(set(con[i]) & set(con[j])) for i, j in edges[:50]]
    assert all(s == 1 for s in shared)
    # a log-normal prior pulls an undetermined G to its median
    pairs = synthetic_cases(
        packing, LAW, strains=[1e-3 * np.eye(12)[0], 1e-3 * np.eye(12)[3]], block="A"
    )
    res = calibrate(packing, pairs, prior={"G": (50.0, 0.1)}, steps=0)
    assert res.estimates["G"] == pytest.approx(50.0, rel=1e-6)
    assert res.relative_standard_error("G") == pytest.approx(0.1, rel=1e-3)


# --------------------------------------------------------------------------- behaviour


def test_progress_determinism_and_lbfgs(packing, stresses, capsys):
    cases = synthetic_cases(packing, LAW, stresses=stresses)
    seen = []
    a = calibrate(packing, cases, steps=30, progress=seen.append)
    assert len(seen) == len(a.loss_history) and {s["phase"] for s in seen} == {"adam", "lm"}
    assert [s["loss"] for s in seen] == pytest.approx(list(a.loss_history), rel=1e-12)
    assert capsys.readouterr() == ("", "")  # a callback: the library writes nothing
    b = calibrate(packing, cases, steps=30)
    assert np.array_equal(a.values, b.values) and np.array_equal(a.loss_history, b.loss_history)
    calibrate(packing, cases, steps=20, progress=True, progress_every=10)
    out, err = capsys.readouterr()
    assert out == "" and "calibrate [adam]   10/20" in err and "calibrate [lm]" in err
    line = r"calibrate \[(adam|lm)\] +\d+/\d+ +\d+\.\d\d s  loss \d\.\d{6}e[+-]\d\d  kn=\S+, ks="
    assert all(re.match(line, ln) for ln in err.splitlines()), err
    c = calibrate(packing, cases, optimizer="lbfgs", steps=5, restarts=1, seed=3)
    assert rel_err(c.estimates) < 1e-6 and len(c.loss_history) >= 5


def test_bad_input_is_named(packing, stresses):
    cases = synthetic_cases(packing, LAW, stresses=stresses[:1])
    with pytest.raises(OptionError, match="unknown constant"):
        calibrate(packing, cases, params=("kn", "kx"))
    with pytest.raises(OptionError, match="neither calibrated nor given"):
        calibrate(packing, cases, params=("kn",))
    with pytest.raises(LoadError, match="no case of route"):
        calibrate(packing, cases, route="displacement")
    with pytest.raises(LoadError, match="shape"):
        StrainCase(stress=np.zeros(12), strain=np.zeros(11))
    with pytest.raises(LoadError, match="no strain component"):
        StrainCase(stress=np.zeros(12), strain=np.full(12, np.nan))
    with pytest.raises(LoadError, match="out of range"):
        DisplacementCase(
            forces=np.zeros((3, 2)),
            moments=np.zeros((3, 1)),
            particles=np.array([5]),
            u=np.zeros((1, 2)),
        )
    with pytest.raises(LoadError, match="block"):
        StressStrainCase(strain=np.zeros(12), stress=np.zeros(12), block="B")


# --------------------------------------------------------------------------- files and CLI


def test_measurement_files_round_trip_and_cli(tmp_path, gen, packing, stresses, loads, capsys):
    from jaxgran.io.native import save_packing

    save_packing(packing, tmp_path / "pk.npz")
    cases = synthetic_cases(packing, LAW, stresses=stresses, loads=loads)
    cases.append(synthetic_cases(packing, LAW, strains=[1e-3 * np.ones(12)], block="A")[0])
    path = write_measurements(cases, tmp_path / "m.json", packing_source={"file": "pk.npz"})
    with pytest.raises(OutputExistsError):
        write_measurements(cases, path)
    meas = read_measurements(path)
    assert [c.route for c in meas.cases] == ["strain"] * 3 + ["displacement"] * 2 + [
        "stress_strain"
    ]
    assert np.allclose(meas.cases[0].strain, cases[0].strain, rtol=1e-15)
    assert np.allclose(meas.cases[3].u, cases[3].u)
    res = calibrate(None, meas, steps=0)  # three routes together
    assert res.routes == ("displacement", "strain", "stress_strain")
    assert rel_err(res.estimates) < 1e-6
    only = calibrate(None, meas, route="strain", steps=0)
    assert only.routes == ("strain",) and len(only.cases) == 3

    parser = argparse.ArgumentParser()
    add_calibrate_command(parser.add_subparsers(dest="command"))
    args = parser.parse_args(
        ["calibrate", str(path), "--steps", "0", "--quiet", "--out", str(tmp_path / "r.json")]
    )
    assert args.func(args) == 0
    out = capsys.readouterr().out
    assert "kn" in out and "700" in out
    doc = json.loads((tmp_path / "r.json").read_text())
    assert abs(doc["estimates"]["G"] / 35.0 - 1) < 1e-6
    with pytest.raises(OutputExistsError):
        args.func(args)


def test_json_stress_forms_and_csv(tmp_path, packing):
    from jaxgran.measurements import _stress_from_mapping

    table1 = [
        -0.064,
        1.087,
        1.081,
        1.638,
        0.1637,
        0.1639,
        -0.0003,
        -0.0468,
        0.0452,
        0.1169,
        0.2091,
        0.0330,
    ]
    a = _stress_from_mapping({"table1": table1}, 2, what="x")[0]
    labels = dict(
        zip(
            [
                "sigma_xx",
                "sigma_yx",
                "sigma_xy",
                "sigma_yy",
                "M_xz",
                "M_yz",
                "T_xxx",
                "T_xyx",
                "T_yyx",
                "T_xxy",
                "T_xyy",
                "T_yyy",
            ],
            table1,
            strict=True,
        )
    )
    b = _stress_from_mapping(labels, 2, what="x")[0]
    assert np.array_equal(a, b)
    from jaxgran import loads as loads_mod
    from jaxgran.stress import paper_to_conjugate

    sm = loads_mod.stress_from_table(labels, 2)
    assert np.allclose(np.asarray(paper_to_conjugate(sm)), a)

    clean = synthetic_cases(packing, LAW, stresses=[a])[0]
    from jaxgran.conventions import strain_labels, stress_labels
    from jaxgran.measurements import conjugate_from_paper_table

    paper = np.asarray(clean.stress) / conjugate_from_paper_table(np.ones(12), 2)
    rows = [
        "# generate: random_disks n=40 radius=0.5 target_coordination=4.8 seed=3",
        "case,route,quantity,particle,component,value,std",
    ]
    rows += [
        f"I,strain,stress,,{lab},{float(v)!r},"
        for lab, v in zip(stress_labels(2), paper, strict=True)
    ]
    rows += [
        f"I,strain,strain,,{lab},{float(v)!r},1e-9"
        for lab, v in zip(strain_labels(2), clean.strain, strict=True)
    ]
    (tmp_path / "m.csv").write_text("\n".join(rows) + "\n")
    meas = read_measurements(tmp_path / "m.csv")
    assert meas.packing.num_particles == packing.num_particles
    assert np.allclose(meas.cases[0].stress, clean.stress)
    assert np.allclose(meas.cases[0].std, 1e-9)
    rows = ["case,route,quantity,particle,component,value,std"]
    rows += ["m,displacement:free,force,3,x,1.5,", "m,displacement:free,moment,4,z,0.25,"]
    rows += ["m,displacement:free,u,7,x,1e-3,1e-5", "m,displacement:free,u,7,y,2e-3,1e-5"]
    rows += ["m,displacement:free,u,2,y,-1e-3,1e-5"]
    (tmp_path / "d.csv").write_text("\n".join(rows) + "\n")
    c = read_measurements(tmp_path / "d.csv", packing=packing).cases[0]
    assert isinstance(c, DisplacementCase) and c.frame == "free" and c.omega is None
    assert c.forces[3].tolist() == [1.5, 0.0] and c.moments[4, 0] == 0.25
    assert c.particles.tolist() == [2, 7]
    assert np.isnan(c.u[0, 0]) and c.u[1].tolist() == [1e-3, 2e-3]
    assert np.allclose(c.std_u[np.isfinite(c.u)], 1e-5)
    (tmp_path / "bad.csv").write_text(
        "case,route,quantity,particle,component,value,std\nI,strain,strain,,eps_qq,1,\n"
    )
    with pytest.raises(ParseError, match="line 2"):
        read_measurements(tmp_path / "bad.csv", packing=packing)
    (tmp_path / "bad.json").write_text('{"cases": [}')
    with pytest.raises(ParseError, match="bad.json"):
        read_measurements(tmp_path / "bad.json")
