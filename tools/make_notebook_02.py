"""Writes notebooks/02_calibration.ipynb (without outputs). Run: python tools/make_notebook_02.py"""

import shutil
import subprocess
import sys
from pathlib import Path

import nbformat as nbf

md = nbf.v4.new_markdown_cell
code = nbf.v4.new_code_cell

cells = [
    md(
        "# Calibrating the spring constants\n\n"
        "`jaxgran.calibrate` infers kn, ks and G from measurements by gradient-based optimisation "
        "(optax Adam, then Levenberg-Marquardt), with jaxgran's own differentiable mechanics as the "
        "forward model:\n\n"
        "* **(a) strains** under applied stresses (Table 2-like data): the continuum method, "
        "`{eps} = [C]^-1 {sigma}`;\n"
        "* **(b) particle displacements and rotations** under known loads (e.g. tracked markers): the "
        "discrete method, differentiated by implicit differentiation through the linear solve "
        "(`jax.lax.custom_linear_solve`);\n"
        "* **(c) macroscopic stress-strain pairs**: `{sigma} = [C] {eps}` or the uniform-strain block A.\n\n"
        "Every result carries a Gauss-Newton covariance, standard errors and an identifiability "
        "report. Here: the paper's example with the paper's constants (kn = 1000 lb/in, ks = 100 lb/in, "
        "G = 100 lb-in/rad) as the truth. **To run in seconds this notebook uses 120 disks instead of "
        "the paper's 276** (same radius, same coordination z = 5.03)."
    ),
    code(
        "import matplotlib.pyplot as plt\n"
        "import numpy as np\n\n"
        "import jaxgran\n"
        "from jaxgran.calibrate import calibrate, perturb, synthetic_cases\n"
        "from jaxgran.loads import loads_for_stress, stress_from_table\n"
        "from jaxgran.measurements import DisplacementCase, StrainCase\n"
        "from jaxgran.packings import random_disks\n"
        "from jaxgran.paper import paper_tables\n"
        "from jaxgran.runtime import configure_xla_cpu\n\n"
        "configure_xla_cpu()  # before the first JAX computation: see jaxgran.runtime\n"
        "gen = random_disks(120, 0.25, target_coordination=5.03, seed=0)\n"
        "packing = gen.packing\n"
        "truth = jaxgran.LinearContactLaw(kn=1000.0, ks=100.0, G=100.0)\n"
        "print(gen.describe())"
    ),
    md(
        "## The measurements: the discrete method under the loads of Table 1\n\n"
        "Loads on the boundary particles that produce the stresses of Table 1 (cases I and II), the "
        "discrete solution, and the least-squares polynomial fit of its fields give the 'discrete' "
        "strains of Table 2 — the data an experimenter would measure on a specimen."
    ),
    code(
        "t1 = paper_tables()['table1_applied_stress']\n"
        "loads, sols, fits = {}, {}, {}\n"
        "for c in ('I', 'II'):\n"
        "    target = stress_from_table(dict(zip(t1['rows'], t1[f'case_{c}'], strict=True)), 2)\n"
        "    loads[c] = loads_for_stress(packing, target, moments=True)\n"
        "    sols[c] = jaxgran.solve_discrete(packing, truth, forces=loads[c].forces, moments=loads[c].moments)\n"
        "    fits[c] = jaxgran.fit_polynomial_fields(packing, sols[c].u, sols[c].omega)\n"
        "    ws, wr = float(sols[c].energy_stretch), float(sols[c].energy_rotation)\n"
        "    print(f'case {c}: rotation springs store {wr / (ws + wr):.2%} of the energy')\n"
        "strain_cases = [StrainCase.make(loads[c].achieved, np.asarray(fits[c].strain), name=f'case {c}')\n"
        "                for c in ('I', 'II')]"
    ),
    md(
        "## Route (a): the constants from the discrete strains\n\n"
        "The forward model is the continuum method. Its strains are not the discrete ones (Table 2 of "
        "the paper shows the same gap), so the calibration returns the *effective* constants with "
        "which the continuum method best reproduces the discrete packing — not the springs of the "
        "discrete model. The residual variance (no stds given: estimated from the misfit) measures "
        "that model error, and the standard errors include it."
    ),
    code(
        "res_a = calibrate(packing, strain_cases, steps=100, progress=True, progress_every=50)\n"
        "print(res_a.summary())"
    ),
    md(
        "As a check, the same route on strains that the continuum method itself produces recovers "
        "the truth to round-off:"
    ),
    code(
        "own = synthetic_cases(packing, truth, stresses=[c.stress for c in strain_cases])\n"
        "res_own = calibrate(packing, own, steps=0)\n"
        "{k: f'{v:.10g}' for k, v in res_own.estimates.items()}"
    ),
    md(
        "## Route (b): the constants from noisy marker displacements\n\n"
        "Now the measurements are the motions of every fourth particle (tracked markers: 30 of the "
        "120), with 2% Gaussian noise, in an unknown frame (the rigid-body part of the mismatch is "
        "projected out). The forward model is the discrete method itself, so the truth should lie "
        "within the reported uncertainty."
    ),
    code(
        "N = packing.num_particles\n"
        "markers = np.arange(0, N, 4)\n"
        "disp = [DisplacementCase(forces=np.asarray(loads[c].forces), moments=np.asarray(loads[c].moments),\n"
        "                         particles=markers, u=np.asarray(sols[c].u)[markers],\n"
        "                         omega=np.asarray(sols[c].omega)[markers], frame='free', name=f'markers {c}')\n"
        "        for c in ('I', 'II')]\n"
        "res_b = calibrate(packing, perturb(disp, 0.02, seed=0), steps=50, progress=True, progress_every=25)\n"
        "print(res_b.summary())\n"
        "for k, v in {'kn': 1000.0, 'ks': 100.0, 'G': 100.0}.items():\n"
        "    lo, hi = res_b.interval(k, 2.0)\n"
        "    print(f'{k}: truth {v:g} in [{lo:.4g}, {hi:.4g}]: {lo <= v <= hi}')"
    ),
    md("## The loss curves (Adam, then Levenberg-Marquardt)"),
    code(
        "fig, ax = plt.subplots(figsize=(6, 3.5))\n"
        "for res, lab in ((res_a, '(a) discrete strains'), (res_b, '(b) noisy markers')):\n"
        "    ax.semilogy(res.loss_history, label=lab)\n"
        "    start_lm = dict(res.phases)['lm']\n"
        "    ax.axvline(start_lm, color='0.7', lw=0.8)\n"
        "ax.set_xlabel('step (Adam, then LM after the grey line)')\n"
        "ax.set_ylabel('objective 1/2 sum e^2')\n"
        "ax.legend()\n"
        "plt.show()"
    ),
    md(
        "## Why loading case I alone does not determine G\n\n"
        "Under case I (a symmetric shear and a normal stress) the particles hardly rotate relative to "
        "each other: the rotation springs store a tiny share of the energy (the paper's Table 3: "
        "0.45% in the discrete method; the continuum method stores even less). The strains then "
        "barely depend on G. The report says so in three ways: the energy share, the *error "
        "amplification* (the worst relative error of a constant that a 1% data error can cause; "
        "it grows as the energy share falls, though not as fast as 1 / share) and the Fisher matrix, whose smallest eigenvector is almost "
        "pure G."
    ),
    code(
        "res_I = calibrate(packing, own[:1], steps=0)   # case I, continuum strains, noise free\n"
        "print(res_I.summary())\n"
        "print('smallest eigenvector (kn, ks, G):', np.round(res_I.smallest_eigenvector, 3))"
    ),
    md(
        "The same with 1% noise on the strains: the objective (chi2) along G, with kn and ks "
        "re-fitted at each G. A rise of 4 above the minimum marks the 2-sigma interval: wide for "
        "case I, narrow once case II (the polar stress M_xz, which rotates the particles) is added."
    ),
    code(
        "G_values = np.geomspace(10.0, 1000.0, 15)\n"
        "noisy_own = perturb(own, 0.01, seed=1)\n"
        "profiles = {}\n"
        "for lab, data in (('case I', noisy_own[:1]), ('cases I + II', noisy_own)):\n"
        "    profiles[lab] = [calibrate(packing, data, params=('kn', 'ks'), fixed={'G': g}, steps=0).chi2\n"
        "                     for g in G_values]\n"
        "fig, ax = plt.subplots(figsize=(6, 3.5))\n"
        "for lab, chi2 in profiles.items():\n"
        "    ax.semilogx(G_values, np.asarray(chi2) - min(chi2), marker='o', ms=3, label=lab)\n"
        "ax.axvline(100.0, color='k', lw=0.8, ls=':')\n"
        "ax.set_xlabel('G (lb-in/rad)')\n"
        "ax.axhline(4.0, color='0.5', lw=0.8, ls='--')\n"
        "ax.set_ylabel('chi2 - min (1% noise)')\n"
        "ax.set_ylim(0, 30)\n"
        "ax.legend()\n"
        "plt.show()\n"
        "rse = {}\n"
        "for lab, data in (('case I', noisy_own[:1]), ('cases I + II', noisy_own)):\n"
        "    res = calibrate(packing, data, steps=0)\n"
        "    rse[lab] = {k: res.relative_standard_error(k) for k in ('kn', 'ks', 'G')}\n"
        "    print(f'{lab}: relative standard errors', {k: f'{v:.1%}' for k, v in rse[lab].items()})"
    ),
    md(
        "With the *discrete* strains of case I alone the best-fitting G even runs off to zero: the "
        "data hold no information on it, and the report marks it so. A log-normal prior (here a "
        "median of 100 and a log-std of 1, i.e. 'within a factor e') keeps the estimate finite, and "
        "its standard error is then about the prior's own width: the prior, not the data, sets it."
    ),
    code(
        "res_d = calibrate(packing, strain_cases[:1], steps=0)\n"
        "print(res_d.summary())\n"
        "print()\n"
        "res_p = calibrate(packing, strain_cases[:1], steps=0, prior={'G': (100.0, 1.0)})\n"
        "print(res_p.summary())"
    ),
    md(
        "**Summary.** Case I determines kn well, ks weakly and G not at all; case II's polar stress "
        "makes the rotation springs work and determines G. Marker displacements under the same two "
        "loads, even noisy and partial, determine all three constants to about 1-2% (G is still "
        "flagged poorly determined: a 1% data error can move it by about 12%). Calibrating the "
        "continuum method against the discrete packing returns effective constants: the gap between "
        "them and the springs is the continuum method's model error."
    ),
    md(
        "## Checks\n\n"
        "The numbers above against the constants that generated the data (kn = 1000, ks = 100, "
        "G = 100): the continuum method's own strains give them back to 1e-8 relative (noise "
        "free, also case I alone); from the noisy markers every estimate lies within 4 of its "
        "standard errors of the truth, within 2 % of it, with relative standard errors below 2 "
        "%, kn and ks not flagged. The identifiability verdicts as the text states them: under "
        "case I the rotation springs store under 1 % of the energy, less in the continuum method "
        "than in the discrete one; G is flagged, and the Fisher matrix's smallest eigenvector is "
        "almost pure G (squared component above 0.9); adding case II shrinks G's relative "
        "standard error at least five-fold and narrows its chi2 profile (the truth inside the "
        "rise of 4); the effective constants of route (a) flag ks and G but not kn; with the "
        "discrete strains of case I alone G diverges, and with the prior its relative standard "
        "error is the prior's width (log-std 1, within 20 %)."
    ),
    code(
        "true = {'kn': 1000.0, 'ks': 100.0, 'G': 100.0}\n"
        "for name, r_ in (('continuum strains, I + II', res_own), ('continuum strains, case I', res_I)):\n"
        "    for k, v in true.items():\n"
        "        assert abs(r_.estimates[k] / v - 1) < 1e-8, f'{name}: {k} {r_.estimates[k]!r} vs truth {v}'\n"
        "for k, v in true.items():\n"
        "    est, se = res_b.estimates[k], res_b.standard_error(k)\n"
        "    assert abs(est - v) < 4 * se, f'markers: {k} = {est:.6g} is {abs(est - v) / se:.2f} standard errors ({se:.3g}) from the truth {v}'\n"
        "    assert abs(est / v - 1) < 0.02, f'markers: {k} = {est:.6g}, relative error {est / v - 1:.2%} vs truth {v}'\n"
        "    assert res_b.relative_standard_error(k) < 0.02, f'markers: relative standard error of {k} {res_b.relative_standard_error(k):.2%}'\n"
        "assert res_b.converged and {'kn', 'ks'}.isdisjoint(res_b.poorly_determined), f'markers: flagged {res_b.poorly_determined}'\n"
        "ws, wr = float(sols['I'].energy_stretch), float(sols['I'].energy_rotation)\n"
        "share_disc, share_cont = wr / (ws + wr), res_I.energy_fraction[0]['G']\n"
        "assert share_cont < share_disc < 0.01, f'case I rotation-spring share: continuum {share_cont:.3%}, discrete {share_disc:.3%}'\n"
        "v = np.asarray(res_I.smallest_eigenvector)\n"
        "assert 'G' in res_I.poorly_determined and v[2] ** 2 > 0.9, f'case I: flagged {res_I.poorly_determined}, smallest eigenvector {v}'\n"
        "assert rse['case I']['G'] > 5 * rse['cases I + II']['G'], f'relative standard error of G: {rse}'\n"
        "within = {lab: G_values[np.asarray(c2) - min(c2) < 4.0] for lab, c2 in profiles.items()}\n"
        "assert len(within['case I']) > len(within['cases I + II']), f'2-sigma profile sets: {within}'\n"
        "assert within['cases I + II'].min() <= 100.0 <= within['cases I + II'].max(), f'truth outside the I + II profile: {within}'\n"
        "assert res_a.converged and set(res_a.poorly_determined) == {'ks', 'G'}, f'route (a): flagged {res_a.poorly_determined}'\n"
        "assert 'G' in res_d.diverged and 'G' not in res_p.diverged, f'case I discrete: diverged {res_d.diverged}, with prior {res_p.diverged}'\n"
        "assert abs(res_p.relative_standard_error('G') - 1.0) < 0.2, f'with the prior: relative SE of G {res_p.relative_standard_error(\"G\"):.3f} vs the prior log-std 1'\n"
        "print('truth recovered within', {k: f'{abs(res_b.estimates[k] - v) / res_b.standard_error(k):.2f} SE' for k, v in true.items()},\n"
        "      '-- all checks passed')"
    ),
]
nb = nbf.v4.new_notebook(cells=cells)
nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
out = Path(__file__).resolve().parents[1] / "notebooks" / "02_calibration.ipynb"
nbf.write(nb, out)
# the code cells in ruff's style (the project checks notebooks with `ruff format --check`)
ruff = shutil.which("ruff") or str(Path(sys.executable).with_name("ruff"))
if Path(ruff).exists():
    subprocess.run([ruff, "format", "--quiet", str(out)], check=True)
print("wrote", out)
