"""Writes notebooks/03_parameter_sweeps.ipynb (without outputs). Run: python tools/make_notebook_03.py"""

import shutil
import subprocess
import sys
from pathlib import Path

import nbformat as nbf

md = nbf.v4.new_markdown_cell
code = nbf.v4.new_code_cell

cells = [
    md(
        "# Parameter sweeps: moduli against ks/kn and G\n\n"
        "`jaxgran.sweep` evaluates [C], the moduli derived from it and discrete solutions over many "
        "spring constants (or many packings) in one `jit(vmap(...))`, sharded over every JAX device "
        "when there are several (`jax.sharding`: a 1-D mesh over the batch axis). Here: the "
        "paper-like packing of 276 disks for [C] (cheap: a 12 x 12 matrix a point) and 120 disks "
        "for the discrete sweeps and the batch of packings (to run in seconds)."
    ),
    code(
        "import time\n\n"
        "import jax\n"
        "import matplotlib.pyplot as plt\n"
        "import numpy as np\n\n"
        "import jaxgran\n"
        "from jaxgran import sweep\n"
        "from jaxgran.loads import loads_for_stress\n"
        "from jaxgran.packings import random_disks\n"
        "from jaxgran.runtime import configure_xla_cpu\n"
        "from jaxgran.stress import StressMeasures\n\n"
        "configure_xla_cpu()  # before the first JAX computation: see jaxgran.runtime\n"
        "jax.config.update('jax_enable_x64', True)  # float64 for this notebook's own JAX arithmetic\n"
        "gen = random_disks(276, 0.25, target_coordination=5.03, seed=0)\n"
        "packing = gen.packing\n"
        "print(gen.describe())\n"
        "print('JAX devices:', jax.devices())"
    ),
    md(
        "## A grid of 25 x 4 spring constants\n\n"
        "kn = 1000 lb/in, ks/kn from 0.02 to 1, G in {0, 10, 100, 1000} lb-in/rad: 100 matrices [C] "
        "in one call. The moduli come from the symmetric part of the uniform-strain block A of "
        "[C] (bulk K, shear mu as the mean of the two shear modes, 2D Poisson's ratio) and, "
        "'relaxed', from its Schur complement with the higher-order stresses T and M zero."
    ),
    code(
        "grid = sweep.law_grid(kn=1000.0, ks_over_kn=np.linspace(0.02, 1.0, 25), G=[0.0, 10.0, 100.0, 1000.0])\n"
        "t = time.perf_counter()\n"
        "mod, stats = sweep.sweep_moduli(packing, grid, with_stats=True)\n"
        "print(f'{len(grid)} points in {time.perf_counter() - t:.2f} s (compilation included);', stats)\n"
        "shape = grid.shape\n"
        "r = grid.axes['ks_over_kn']\n"
        "Gs = grid.axes['G']"
    ),
    md(
        "For the uniform strain of the A block the moduli have closed forms: an isotropic stretch "
        "only stretches the normal springs, so `K = kn sum_c |l_c|^2 / (4V)` whatever ks; the two "
        "shear modes (simple shear, `shear_xy`, and pure shear, `shear_pure`) depend on the "
        "contact fabric, but their mean is rotation invariant, `mu = K (1 + ks/kn) / 2` for any "
        "fabric (so `nu = (1 - ks/kn) / (3 + ks/kn)`). The A block holds no rotation spring at "
        "all: the A moduli do not depend on G."
    ),
    code(
        "l = np.asarray(packing.branch_vector)\n"
        "K_closed = 1000.0 * np.sum(l**2) / (4 * float(packing.volume))\n"
        "bulk = mod['bulk'].reshape(shape)\n"
        "shear = mod['shear'].reshape(shape)\n"
        "print('bulk, closed form vs sweep:', K_closed, bulk[0, 0], ' max rel. diff',\n"
        "      np.abs(bulk / K_closed - 1).max())\n"
        "print('A moduli independent of G:', np.ptp(bulk, axis=1).max(), np.ptp(shear, axis=1).max())\n"
        "print('mean shear vs K (1 + ks/kn)/2:', np.abs(shear[:, 0] / (K_closed * (1 + r) / 2) - 1).max())\n"
        "print('fabric tensor (isotropic = I/2):', packing.fabric_tensor().round(3).tolist())"
    ),
    code(
        "fig, axes = plt.subplots(1, 3, figsize=(14, 4))\n"
        "ax = axes[0]\n"
        "ax.plot(r, bulk[:, 0] / K_closed, 'k-', label='bulk (A block), any G')\n"
        "ax.plot(r, shear[:, 0] / K_closed, 'b-', label='shear (A block), any G')\n"
        "ax.plot(r, mod['shear_xy'].reshape(shape)[:, 0] / K_closed, 'c--', label='simple shear (xy)')\n"
        "ax.plot(r, mod['shear_pure'].reshape(shape)[:, 0] / K_closed, 'm--', label='pure shear')\n"
        "ax.plot(r, (1 + r) / 2, 'b:', lw=3, alpha=0.4, label='(1 + ks/kn) / 2')\n"
        "ax.set_xlabel('ks / kn')\n"
        "ax.set_ylabel('modulus / K')\n"
        "ax.legend(fontsize=8)\n"
        "ax = axes[1]\n"
        "ax.plot(r, mod['poisson'].reshape(shape)[:, 0], 'k-', label='A block')\n"
        "ax.plot(r, (1 - r) / (3 + r), 'k:', lw=3, alpha=0.4, label='(1 - ks/kn) / (3 + ks/kn)')\n"
        "for j, g in enumerate(Gs):\n"
        "    ax.plot(r, mod['relaxed_poisson'].reshape(shape)[:, j], '--', label=f'relaxed, G={g:g}')\n"
        "ax.set_xlabel('ks / kn')\n"
        "ax.set_ylabel('2D Poisson ratio')\n"
        "ax.legend(fontsize=8)\n"
        "ax = axes[2]\n"
        "for j, g in enumerate(Gs):\n"
        "    rel = mod['relaxed_shear'].reshape(shape)[:, j] / shear[:, j]\n"
        "    ax.plot(r, rel, label=f'G = {g:g}')\n"
        "ax.set_xlabel('ks / kn')\n"
        "ax.set_ylabel('relaxed shear / A-block shear')\n"
        "ax.legend(fontsize=8)\n"
        "fig.tight_layout()\n"
        "plt.show()"
    ),
    md(
        "G works on the higher-order part of [C]: the rotation-gradient stiffness (the kappa block, "
        "the conjugate of the polar stress M) grows linearly with G, on top of what the stretch "
        "springs give through the contact points' moment arms."
    ),
    code(
        "labels = jaxgran.conventions.strain_labels(2)\n"
        "k = labels.index('kappa_zx')\n"
        "C = mod['C'].reshape(shape + (12, 12))\n"
        "fig, ax = plt.subplots(figsize=(6, 3.5))\n"
        "for i in (0, 12, 24):\n"
        "    ax.plot(Gs, C[i, :, k, k], marker='o', label=f'ks/kn = {r[i]:.2f}')\n"
        "ax.set_xlabel('G (lb-in/rad)')\n"
        "ax.set_ylabel('[C] (kappa_zx, kappa_zx)')\n"
        "ax.legend()\n"
        "plt.show()"
    ),
    md(
        "## The discrete method over the same ks/kn\n\n"
        "Under a pure shear stress (sigma_xy = sigma_yx = tau, loads on the boundary particles), "
        "the apparent shear modulus from the strain energy, `mu = tau^2 V / (2 W)`, of the "
        "discrete method against the continuum method (`W = V/2 sigma . [C]^-1 sigma`): the "
        "discrete packing relaxes non-affinely and is softer at every ks/kn, most so at the "
        "softest tangential springs (the ratio is not monotone in between). One vmapped dense solve a law (120 disks: 357 unknowns)."
    ),
    code(
        "small = random_disks(120, 0.25, target_coordination=5.03, seed=0).packing\n"
        "tau = 1.0\n"
        "sig = np.array([[0.0, tau], [tau, 0.0]])\n"
        "target = StressMeasures(sigma=sig, T=np.zeros((2, 2, 2)), M=np.zeros((2, 1)))\n"
        "ld = loads_for_stress(small, target)\n"
        "laws = sweep.law_grid(kn=1000.0, ks_over_kn=np.linspace(0.02, 1.0, 25), G=100.0)\n"
        "t = time.perf_counter()\n"
        "u, w = sweep.sweep_discrete(small, laws, np.asarray(ld.forces), np.asarray(ld.moments))\n"
        "print(f'{len(laws)} discrete solves in {time.perf_counter() - t:.2f} s')\n"
        "F = np.concatenate([np.asarray(ld.forces), np.asarray(ld.moments)], axis=1)\n"
        "W_disc = 0.5 * np.einsum('nk,bnk->b', F, np.concatenate([u, w], axis=2))\n"
        "V = float(small.volume)\n"
        "s = np.asarray(ld.achieved.conjugate_vector())\n"
        "C_small = sweep.sweep_constitutive(small, laws)\n"
        "W_cont = 0.5 * V * np.einsum('i,bi->b', s, np.linalg.solve(C_small, s[None, :, None])[..., 0])\n"
        "mu_disc = tau**2 * V / (2 * W_disc)\n"
        "mu_cont = tau**2 * V / (2 * W_cont)\n"
        "fig, ax = plt.subplots(figsize=(6, 3.5))\n"
        "rr = laws.axes['ks_over_kn']\n"
        "ax.plot(rr, mu_cont, label='continuum method')\n"
        "ax.plot(rr, mu_disc, label='discrete method')\n"
        "ax.set_xlabel('ks / kn')\n"
        "ax.set_ylabel('apparent shear modulus (lb/in)')\n"
        "ax.legend()\n"
        "plt.show()\n"
        "print('discrete / continuum:', np.round(mu_disc / mu_cont, 3)[[0, 6, 12, 24]])"
    ),
    md(
        "## Sample-to-sample scatter: a batch of packings\n\n"
        "Eight packings of 120 disks (seeds 0-7), stacked into one batched `Packing` (the smaller "
        "ones padded with massless dummy contacts) and evaluated in one vmapped call."
    ),
    code(
        "pks = [random_disks(120, 0.25, target_coordination=5.03, seed=s).packing for s in range(8)]\n"
        "law = jaxgran.LinearContactLaw(1000.0, 300.0, 100.0)\n"
        "res = sweep.sweep_packings(pks, law)\n"
        "for name in ('bulk', 'shear', 'poisson', 'relaxed_shear'):\n"
        "    v = res[name]\n"
        "    print(f'{name:14s} mean {v.mean():9.4g}  std {v.std():8.3g}  ({v.std() / abs(v.mean()):.1%})')\n"
        "print('(the 2D Poisson ratio of the A block is (1 - ks/kn)/(3 + ks/kn) for every packing)')"
    ),
    md(
        "On several devices (GPUs, or `XLA_FLAGS=--xla_force_host_platform_device_count=8` on a CPU, "
        "or several hosts after `jax.distributed.initialize()`) the same calls shard the batch "
        "axis over all of them; `with_stats=True` reports how (`sweep.RunStats`). From the command line: "
        "`jaxgran sweep --ks-over-kn 0.05:1:10 --G 0,10,100` writes the table (CSV, JSON) and a plot."
    ),
    md(
        "## Checks\n\n"
        "One grid point of the sweep (ks/kn = 0.51, G = 100) against a direct computation: "
        "`jaxgran.constitutive_matrix` (the autodiff Jacobian route, not the sweep's operator "
        "route), the A block and its Schur complement in NumPy, `jaxgran.moduli.moduli` of each; "
        "[C] and the moduli agree to 1e-10 relative. Then the claims above: the closed forms of "
        "K, mu and nu at every point (1e-10 relative), A moduli independent of G, the kappa "
        "stiffness exactly linear and increasing in G, the relaxed (Schur) moduli never above "
        "the A moduli, the discrete method softer than the continuum method, most so at the "
        "softest tangential springs (the ratio is not monotone: it peaks near ks/kn = 0.5), and "
        "every packing of the batch on its own closed-form K and nu."
    ),
    code(
        "from jaxgran.moduli import block_tensor\n"
        "from jaxgran.moduli import moduli as tensor_moduli\n\n"
        "i, j = 12, 2\n"
        "b = i * shape[1] + j  # the flat index, C order of the grid\n"
        "assert grid.points['ks_over_kn'][b] == r[i] and grid.points['G'][b] == Gs[j], 'grid point order'\n"
        "law_b = jaxgran.LinearContactLaw(kn=1000.0, ks=1000.0 * r[i], G=Gs[j])\n"
        "C_b = np.asarray(jaxgran.constitutive_matrix(packing, law_b), dtype=float)\n"
        "dC = np.abs(mod['C'][b] - C_b).max() / np.abs(C_b).max()\n"
        "assert dC < 1e-10, f'[C] from the sweep vs constitutive_matrix: max rel. diff {dC:.3g}'\n"
        "A_b, X_b, Y_b = C_b[:4, :4], C_b[:4, 4:], C_b[4:, 4:]\n"
        "for prefix, blk in (('', A_b), ('relaxed_', A_b - X_b @ np.linalg.solve(Y_b, X_b.T))):\n"
        "    m_b = tensor_moduli(block_tensor(blk, 2)).as_dict()\n"
        "    for name in ('bulk', 'shear', 'poisson', 'young'):\n"
        "        got, want = float(mod[prefix + name][b]), m_b[name]\n"
        "        assert abs(got - want) <= 1e-10 * abs(want), f'{prefix}{name}: sweep {got!r} vs direct {want!r}'\n"
        "assert np.abs(bulk / K_closed - 1).max() < 1e-10, 'A-block bulk vs kn sum |l|^2 / (4V)'\n"
        "assert np.ptp(bulk, axis=1).max() <= 1e-10 * K_closed and np.ptp(shear, axis=1).max() <= 1e-10 * K_closed, 'A moduli depend on G'\n"
        "assert np.abs(shear / (K_closed * (1 + r[:, None]) / 2) - 1).max() < 1e-10, 'A-block mean shear vs K (1 + ks/kn) / 2'\n"
        "nu_closed = ((1 - r) / (3 + r))[:, None]\n"
        "assert np.abs(mod['poisson'].reshape(shape) - nu_closed).max() < 1e-10, 'A-block nu vs (1 - ks/kn) / (3 + ks/kn)'\n"
        "kk = C[:, :, k, k]\n"
        "slope = (kk[:, -1] - kk[:, 0]) / (Gs[-1] - Gs[0])\n"
        "lin = np.abs(kk - (kk[:, :1] + slope[:, None] * Gs)).max() / np.abs(kk).max()\n"
        "assert lin < 1e-10 and np.all(slope > 0) and np.all(kk[:, 0] > 0), f'kappa_zx stiffness not linear increasing in G (dev. {lin:.3g})'\n"
        "for name in ('bulk', 'shear'):\n"
        "    excess = (mod['relaxed_' + name] - mod[name]).max()\n"
        "    assert excess <= 1e-10 * K_closed, f'relaxed {name} above the A-block {name} by {excess:.3g}'\n"
        "ratio = mu_disc / mu_cont\n"
        "assert np.all(ratio < 1) and ratio.argmin() == 0, f'discrete / continuum shear modulus: {ratio.round(3)}'\n"
        "for s_, pk in enumerate(pks):\n"
        "    lk = np.asarray(pk.branch_vector)\n"
        "    K_s = 1000.0 * np.sum(lk**2) / (4 * float(pk.volume))\n"
        "    assert abs(res['bulk'][s_] / K_s - 1) < 1e-10, f'packing {s_}: bulk {res[\"bulk\"][s_]!r} vs closed form {K_s!r}'\n"
        "assert np.abs(res['poisson'] - 0.7 / 3.3).max() < 1e-10, f'batch nu {res[\"poisson\"]} vs (1 - 0.3) / (3 + 0.3)'\n"
        "print('sweep = direct at (ks/kn, G) =', (r[i], Gs[j]), '-- all checks passed')"
    ),
]
nb = nbf.v4.new_notebook(cells=cells)
nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
out = Path(__file__).resolve().parents[1] / "notebooks" / "03_parameter_sweeps.ipynb"
nbf.write(nb, out)
# the code cells in ruff's style (the project checks notebooks with `ruff format --check`)
ruff = shutil.which("ruff") or str(Path(sys.executable).with_name("ruff"))
if Path(ruff).exists():
    subprocess.run([ruff, "format", "--quiet", str(out)], check=True)
print("wrote", out)
