"""Writes notebooks/01_chang_liao_1990.ipynb (without outputs). Run: python tools/make_notebook_01.py"""

import shutil
import subprocess
import sys
from pathlib import Path

import nbformat as nbf

cells = [
    nbf.v4.new_markdown_cell(
        "# Chang & Liao (1990) with jaxgran\n\n"
        "The paper's example, step by step: a random packing of 276 equal disks (r = 0.25 in), "
        "linear stretch and rotation springs (kn = 1000 lb/in, ks = 100 lb/in, G = 100 lb-in/rad), "
        "two loading cases with the stresses of Table 1, the discrete method, the polynomial fit of "
        "its fields (Table 2, 'discrete'), the microstructural continuum method (Table 2, "
        "'continuum') and the energy split of Table 3.\n\n"
        "The photo's coordinates are not available, and 276 such disks cannot fit the stated "
        "7 x 8.1 in box, so the generator jams the disks and chooses a physical box with the same "
        "aspect ratio; pairs with a small gap count as contacts so that z = 5.03."
    ),
    nbf.v4.new_code_cell(
        "import matplotlib.pyplot as plt\n"
        "import numpy as np\n"
        "\n"
        "import jaxgran\n"
        "from jaxgran import plot\n"
        "from jaxgran.loads import loads_for_stress, stress_from_table\n"
        "from jaxgran.packings import random_disks\n"
        "from jaxgran.paper import EXAMPLE, paper_tables\n"
        "from jaxgran.runtime import configure_xla_cpu\n\n"
        "configure_xla_cpu()  # before the first JAX computation: see jaxgran.runtime\n"
        "EXAMPLE"
    ),
    nbf.v4.new_markdown_cell("## The packing (Figures 2 and 3)"),
    nbf.v4.new_code_cell(
        "gen = random_disks(276, 0.25, target_coordination=5.03, aspect=7.0 / 8.1, seed=0)\n"
        "packing = gen.packing\n"
        "print(gen.describe())\n"
        "fig, axes = plt.subplots(1, 2, figsize=(11, 5))\n"
        "plot.plot_packing(packing, ax=axes[0])\n"
        "axes[1].remove()\n"
        "plot.plot_normal_rose(packing, ax=fig.add_subplot(1, 2, 2, projection='polar'))\n"
        "packing.fabric_tensor()"
    ),
    nbf.v4.new_markdown_cell(
        "## Loads for the stresses of Table 1\n\n"
        "Table 1 has sigma_xy != sigma_yx, which forces alone in overall moment equilibrium cannot "
        "produce, so the boundary particles also carry moments (least norm)."
    ),
    nbf.v4.new_code_cell(
        "law = jaxgran.LinearContactLaw(kn=1000.0, ks=100.0, G=100.0)\n"
        "t1 = paper_tables()['table1_applied_stress']\n"
        "# Table 1's rows are labelled (sigma_xx, sigma_yx, ..., M_xz, M_yz, T_xxx, ...)\n"
        "targets = {c: stress_from_table(dict(zip(t1['rows'], t1[f'case_{c}'], strict=True)), 2) for c in ('I', 'II')}\n"
        "loads = {c: loads_for_stress(packing, targets[c], moments=True) for c in ('I', 'II')}\n"
        "{c: len(l.particles) for c, l in loads.items()}"
    ),
    nbf.v4.new_markdown_cell("## Discrete method, fit and continuum method"),
    nbf.v4.new_code_cell(
        "res = {}\n"
        "for c, l in loads.items():\n"
        "    sol = jaxgran.solve_discrete(packing, law, forces=l.forces, moments=l.moments)\n"
        "    fit = jaxgran.fit_polynomial_fields(packing, sol.u, sol.omega)\n"
        "    cont = jaxgran.solve_continuum(packing, law, l.achieved)\n"
        "    res[c] = (sol, fit, cont)\n"
        "    print(c, 'residual', float(sol.residual), 'R', fit.goodness_of_fit)\n"
        "labels = jaxgran.conventions.strain_labels(2)\n"
        "t2 = paper_tables()['table2_strains_times_1e-4']\n"
        "print(f\"{'':10s}{'I cont':>9s}{'I fit':>9s}{'paper C':>9s}{'paper D':>9s}\")\n"
        "for i, lab in enumerate(labels):\n"
        "    sol, fit, cont = res['I']\n"
        "    print(f'{lab:10s}{1e4*float(cont.strain[i]):9.2f}{1e4*float(fit.strain[i]):9.2f}'\n"
        "          f\"{t2['case_I_continuum'][i]:9.2f}{t2['case_I_discrete'][i]:9.2f}\")"
    ),
    nbf.v4.new_markdown_cell("## Energy (Table 3)"),
    nbf.v4.new_code_cell(
        "for c, (sol, _fit, _cont) in res.items():\n"
        "    ws, wr = float(sol.energy_stretch), float(sol.energy_rotation)\n"
        "    print(f'case {c}: stretch {ws:.4f}  rotation {wr:.4f}  total {ws+wr:.4f}  '\n"
        "          f'external work {float(sol.external_work):.4f}  stretch share {ws/(ws+wr):.2%}')"
    ),
    nbf.v4.new_markdown_cell("## Displacement and rotation fields (Figures 5, 6, 7)"),
    nbf.v4.new_code_cell(
        "for c in ('I', 'II'):\n"
        "    sol, fit, cont = res[c]\n"
        "    ref = int(np.flatnonzero(np.asarray(sol.constrained).all(axis=1))[0])\n"
        "    u_c, w_c = cont.fields_relative_to(ref)\n"
        "    plot.plot_displacement_fields(packing, sol.u, u_c, title=f'Loading case {c}')\n"
        "    if c == 'II':\n"
        "        plot.plot_rotation_fields(packing, sol.omega, w_c, title='Loading case II')"
    ),
    nbf.v4.new_markdown_cell(
        "The continuum fields follow the general trend of the discrete ones; the local vortices of "
        "case II are beyond a quadratic displacement and a linear rotation field, as the paper says."
    ),
]
nb = nbf.v4.new_notebook(cells=cells)
nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
out = Path(__file__).resolve().parents[1] / "notebooks" / "01_chang_liao_1990.ipynb"
nbf.write(nb, out)
# the code cells in ruff's style (the project checks notebooks with `ruff format --check`)
ruff = shutil.which("ruff") or str(Path(sys.executable).with_name("ruff"))
if Path(ruff).exists():
    subprocess.run([ruff, "format", "--quiet", str(out)], check=True)
print("wrote", out)
