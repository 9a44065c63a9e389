"""calibrate_path (issue 13, item 5): mu and the springs from a measured stress-strain curve,
by the calibration package's Levenberg-Marquardt on load_path's forward sensitivities.

Checks: a noise-free synthetic curve (from an independent, unsplit load_path run) is
recovered to 1e-6 from a start a factor 2 off; the Jacobian LM uses equals a central finite
difference of the residuals; with noise the reported standard errors agree with a Monte
Carlo of the linearized estimator and cover the truth; a curve with no sliding leaves mu
non-identifiable; bad curves and options name the row, the column or the option; the CSV
reader round-trips and names the line and column of a bad value.

A small periodic packing (50 jittered disks, 150 contacts, 9 increments) keeps it cheap.
"""

import numpy as np
import pytest

from jaxgran.errors import ContactLawError, LoadError, OptionError, ParseError
from jaxgran.incremental import (
    FrictionalLaw,
    StressStrainCurve,
    biaxial,
    calibrate_path,
    isotropic,
    load_path,
    path_residuals,
)
from jaxgran.incremental.calibration import components
from jaxgran.io.curves import read_curve, write_curve
from jaxgran.periodic_generators import jittered_hexagonal

KN, KS, G, MU, P = 1.0, 0.5, 0.01, 0.3, 0.01
STRAIN, STEPS = -0.008, 8
COMPONENT = "sigma_11-sigma_00"


@pytest.fixture(scope="module")
def packing():
    return jittered_hexagonal(5, 5, jitter=0.02, seed=1)


def _path():
    return [isotropic(P, steps=1), biaxial(STRAIN, -P, steps=STEPS)]


def _curve(packing, law, std=None, rng=None, name="synthetic"):
    """The curve of an unsplit load_path run: q = sigma_yy - sigma_xx at every increment of
    the biaxial target (steps 2..9), the abscissa the increment of E_yy since its start."""
    r = load_path(packing, law, _path(), tangent_steps=())
    steps = np.arange(2, 2 + STEPS)
    eps = r.E[steps, 1, 1] - r.E[1, 1, 1]
    q = r.sigma[steps, 1, 1] - r.sigma[steps, 0, 0]
    if rng is not None:
        q = q + std * rng.standard_normal(q.shape)
    return StressStrainCurve(eps, q, (COMPONENT,), std=None if std is None else np.full(
        q.shape, std), name=name), r  # fmt: skip


@pytest.fixture(scope="module")
def truth(packing):
    law = FrictionalLaw(kn=KN, ks=KS, G=G, mu=MU)
    curve, run = _curve(packing, law)
    return law, curve, run


def test_noise_free_curve_recovers_mu_and_kn(packing, truth, capsys):
    law, curve, run = truth
    assert run.sliding_fraction[2:].min() > 0.1  # friction acts along the curve
    events = []
    start = law.replace(kn=2.0 * KN, mu=2.0 * MU)
    res = calibrate_path(packing, start, _path(), curve, fit=("mu", "kn"), progress=events.append)
    assert res.converged, res.message
    assert abs(res.estimates["mu"] - MU) <= 1e-6 * MU
    assert abs(res.estimates["kn"] - KN) <= 1e-6 * KN
    assert isinstance(res.law, FrictionalLaw) and float(res.law.ks) == KS
    # the split path places its steps at the measured strains and reproduces the run
    pr = res.path_result
    e0 = pr.E[1, 1, 1]
    assert np.abs(pr.E[res.steps, 1, 1] - e0 - curve.strain).max() <= 1e-12 * abs(STRAIN)
    scale = np.abs(curve.stress).max()
    assert np.abs(res.predictions - curve.stress[:, 0]).max() <= 1e-6 * scale
    # progress: one event an LM iteration, then the close; nothing printed
    assert len(events) == res.iterations + 1 and events[-1].finished
    assert events[0].task == "calibrate_path"
    assert capsys.readouterr().err == "" and capsys.readouterr().out == ""
    assert "mu" in res.summary() and res.to_dict()["routes"] == ["load_path"]


def test_jacobian_equals_central_difference_of_residuals(packing, truth):
    _, curve, _ = truth
    at = FrictionalLaw(kn=1.3 * KN, ks=0.8 * KS, G=G, mu=1.4 * MU)
    fit = ("mu", "kn", "ks")
    r, J = path_residuals(packing, at, _path(), curve, fit=fit)
    assert J.shape == (len(curve.strain), 3)
    h = 1e-6  # in log p: a relative change of the parameter
    for i, p in enumerate(fit):
        v = float(getattr(at, p))
        rp, _ = path_residuals(packing, at.replace(**{p: v * np.exp(h)}), _path(), curve, fit=p)
        rm, _ = path_residuals(packing, at.replace(**{p: v * np.exp(-h)}), _path(), curve, fit=p)
        fd = (rp - rm) / (2 * h)
        assert np.abs(J[:, i] - fd).max() <= 1e-5 * np.abs(J).max(), p
        assert np.abs(fd).max() > 1e-3 * np.abs(J).max(), p  # every column matters here
    # residuals are (measured - predicted) / column RMS
    q = np.sqrt(np.mean(curve.stress**2))
    pred = load_path(packing, at, _path(), tangent_steps=()).sigma[2:]
    pred = pred[:, 1, 1] - pred[:, 0, 0]
    assert np.abs(r - (curve.stress[:, 0] - pred) / q).max() <= 1e-8 * np.abs(r).max()


def test_noisy_curve_standard_errors_cover_the_truth(packing, truth):
    law, clean, _ = truth
    std = 1e-3 * float(np.sqrt(np.mean(clean.stress**2)))  # mu acts on a small part of q
    curve, _ = _curve(packing, law, std=std, rng=np.random.default_rng(7), name="noisy")
    start = law.replace(kn=2.0 * KN, mu=0.5 * MU)
    # with noise the optimum sits on a kink of the piecewise-linear law (a contact at the
    # onset of sliding), where LM creeps: by 8 iterations the objective is within 1e-3 of
    # its limit (30 iterations), which is all the coverage needs
    res = calibrate_path(packing, start, _path(), curve, fit=("mu", "kn"), max_iter=8)
    assert res.residual_variance == 1.0  # every datum has a std
    assert res.chi2 < 4 * len(curve.strain)
    for p, true in (("mu", MU), ("kn", KN)):
        se = res.standard_error(p)
        assert 0 < se < 0.2 * true
        assert abs(res.estimates[p] - true) <= 3 * se, (p, res.estimates[p], se)
    # against a Monte Carlo of the linearized estimator at the truth: the same order (the
    # Jacobian in mu changes between the truth and the estimate as contacts change status)
    _, J = path_residuals(packing, law, _path(), clean, fit=("mu", "kn"))
    Js = J * np.sqrt(np.mean(clean.stress**2)) / std  # residuals per unit std
    noise = np.random.default_rng(3).standard_normal((4000, len(clean.strain)))
    dtheta = np.linalg.lstsq(Js, noise.T, rcond=None)[0]  # (2, trials) in log p
    mc = np.std(dtheta, axis=1) * np.array([MU, KN])
    got = np.array([res.standard_error("mu"), res.standard_error("kn")])
    assert np.all((got > 0.5 * mc) & (got < 2.0 * mc)), (got, mc)
    assert -1.0 < res.correlation[0, 1] < 1.0


def test_no_sliding_leaves_mu_not_identifiable(packing):
    law = FrictionalLaw(kn=KN, ks=KS, G=G, mu=1e3)  # no contact ever slides
    curve, run = _curve(packing, law)
    assert run.sliding_fraction.max() == 0.0
    start = law.replace(kn=1.5 * KN, mu=500.0)
    res = calibrate_path(packing, start, _path(), curve, fit=("mu", "kn"))
    assert abs(res.estimates["kn"] - KN) <= 1e-6 * KN
    assert "mu" in res.poorly_determined and "kn" not in res.poorly_determined
    assert "no information" in res.reasons["mu"]
    assert np.isinf(res.standard_error("mu"))
    # LM's trials may move mu (a contact near opening slides on the way), but never to where
    # anything slides at the estimate: the curve bounds mu only from below
    assert res.path_result.sliding_fraction.max() == 0.0


def test_bad_curves_and_options_name_what_is_wrong(packing, truth):
    law, curve, _ = truth
    eps, q = curve.strain, curve.stress
    with pytest.raises(LoadError, match="not strictly monotone at row 3"):
        StressStrainCurve(eps[[0, 1, 2, 2, 4]], q[:5], (COMPONENT,))
    bad = q.copy()
    bad[4, 0] = np.nan
    with pytest.raises(LoadError, match=r"row 4, column 'sigma_11-sigma_00' must be finite"):
        StressStrainCurve(eps, bad, (COMPONENT,))
    with pytest.raises(LoadError, match="strain at row 2"):
        StressStrainCurve(np.where(np.arange(len(eps)) == 2, np.inf, eps), q, (COMPONENT,))
    beyond = StressStrainCurve(np.append(eps, 1.5 * STRAIN), np.append(q, q[-1]), (COMPONENT,))
    with pytest.raises(LoadError, match="row 8 is beyond the loading target"):
        calibrate_path(packing, law, _path(), beyond)
    backwards = StressStrainCurve(-eps, q, (COMPONENT,))
    with pytest.raises(LoadError, match="beyond the loading target"):
        calibrate_path(packing, law, _path(), backwards)
    with pytest.raises(OptionError, match="unknown parameter 'c'"):
        calibrate_path(packing, law, _path(), curve, fit=("mu", "c"))
    with pytest.raises(OptionError, match="finite positive start"):
        calibrate_path(packing, law.replace(mu=float("inf")), _path(), curve, fit=("mu",))
    with pytest.raises(OptionError, match="stress component"):
        calibrate_path(packing, law, _path(), StressStrainCurve(eps, q, ("tau",)))
    with pytest.raises(OptionError, match="unknown option"):
        calibrate_path(packing, law, _path(), curve, steps=3)
    with pytest.raises(OptionError, match="strain_entry"):
        calibrate_path(packing, law, _path(), curve, strain_entry=(0, 0))
    with pytest.raises(ContactLawError):
        calibrate_path(packing, law.linear(), _path(), curve)


def test_components_are_the_signed_sums_they_name():
    W = components(["sigma_11-sigma_00", "sigma_01", "0.5*sigma_00+0.5*sigma_11"], 2)
    s = np.array([[3.0, 5.0], [7.0, 11.0]])
    assert np.einsum("cij,ij->c", W, s).tolist() == [8.0, 5.0, 7.0]
    with pytest.raises(OptionError, match="index outside"):
        components(["sigma_22"], 2)


def test_curve_csv_round_trip_and_errors(tmp_path, truth):
    _, curve, _ = truth
    noisy = StressStrainCurve(curve.strain, curve.stress, curve.components,
                              std=np.full(curve.stress.shape, 1e-5), name="test 3")  # fmt: skip
    path = write_curve(tmp_path / "c.csv", noisy)
    back = read_curve(path)
    assert back.name == "test 3" and back.components == (COMPONENT,)
    assert np.array_equal(back.strain, noisy.strain) and np.array_equal(back.stress, noisy.stress)
    assert np.array_equal(back.std, noisy.std)
    lines = path.read_text().splitlines()
    lines[4] = lines[4].replace(lines[4].split(",")[1], " nan", 1)
    (tmp_path / "nan.csv").write_text("\n".join(lines) + "\n")
    with pytest.raises(ParseError, match=r"line 5: column 'sigma_11-sigma_00'.*not a finite"):
        read_curve(tmp_path / "nan.csv")
    lines = path.read_text().splitlines()
    lines[3], lines[4] = lines[4], lines[3]
    (tmp_path / "swap.csv").write_text("\n".join(lines) + "\n")
    with pytest.raises(ParseError, match=r"row 2 \(line 5 of .*swap.csv\)"):
        read_curve(tmp_path / "swap.csv")
    (tmp_path / "hdr.csv").write_text("eps, sigma_01\n0.1, 2\n")
    with pytest.raises(ParseError, match="line 1: the first column must be 'strain'"):
        read_curve(tmp_path / "hdr.csv")


def test_split_target_follows_the_unsplit_ramp_of_a_changing_stress(packing, truth):
    law = truth[0]
    path = [isotropic(P, steps=1), biaxial(STRAIN, -2 * P, steps=4)]  # lateral -P -> -2P
    run = load_path(packing, law, path, tangent_steps=())
    steps = np.array([1, 3, 5])  # strain 0 (the consolidated state), half way, the end
    eps = run.E[steps, 1, 1] - run.E[1, 1, 1]
    comps = ("sigma_11-sigma_00", "sigma_00")
    stress = np.stack([run.sigma[steps, 1, 1] - run.sigma[steps, 0, 0],
                       run.sigma[steps, 0, 0]], axis=1)  # fmt: skip
    curve = StressStrainCurve(eps, stress, comps)
    r, J = path_residuals(packing, law, path, curve, fit=("kn",))
    assert np.abs(r).max() <= 1e-8  # residuals are relative to each column's RMS
    assert stress[1, 1] == pytest.approx(-1.5 * P, rel=1e-9)  # the ramp, half way
    # sigma_00 is prescribed: no sensitivity (to round-off of the equilibrium solves)
    assert np.abs(J[1::2, 0]).max() <= 1e-10 * np.abs(J).max()
    # a stress entry the loading target takes over from strain control: start unknown
    moved_first = [isotropic(strain=-0.004, steps=1), biaxial(STRAIN, -P, steps=4)]
    with pytest.raises(OptionError, match=r"stress entry \(0, 0\) is not set"):
        path_residuals(packing, law, moved_first, curve, fit=("kn",))
