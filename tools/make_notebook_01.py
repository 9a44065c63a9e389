"""Writes notebooks/01_chang_liao_1990.ipynb (without outputs). Run: python tools/make_notebook_01.py"""

import shutil
import subprocess
import sys
from pathlib import Path

import nbformat as nbf

cells = [
    nbf.v4.new_markdown_cell(
        "# Chang & Liao (1990) with jaxgran\n\n"
        "The paper's example, step by step, as `jaxgran reproduce` runs it (the same library "
        "functions, the same definitions): a random packing of 276 disks (r = 0.25 in), linear "
        "stretch and rotation springs (kn = 1000 lb/in, ks = 100 lb/in, G = 100 lb-in/rad), two "
        "loading cases with the stresses of Table 1, the discrete method, the polynomial fit of "
        "its fields (Table 2, 'discrete'), the microstructural continuum method (Table 2, "
        "'continuum') and the energy split of Table 3.\n\n"
        "The photo's coordinates are not available, and 276 such disks cannot fit the stated "
        "7 x 8.1 in box, so the generator jams the disks and chooses a physical box with the same "
        "aspect ratio; the closest pairs count as contacts so that z = 5.03. Equal disks jam "
        "nearly crystalline, so the default radii spread by +-20 % (a random, isotropic "
        "network); see the README, 'The paper's example, and what differs', for the study "
        "behind the defaults."
    ),
    nbf.v4.new_code_cell(
        "import tempfile\n"
        "\n"
        "import matplotlib.pyplot as plt\n"
        "import numpy as np\n"
        "\n"
        "import jaxgran\n"
        "from jaxgran import plot\n"
        "from jaxgran.fabric import fabric_measures\n"
        "from jaxgran.paper import EXAMPLE, paper_tables\n"
        "from jaxgran.reproduce import (\n"
        "    CASES, DEFAULTS, TABLE2_ROWS, paper_loads, paper_packing, reproduce, solve_case,\n"
        "    table2_quantities,\n"
        ")\n"
        "from jaxgran.runtime import configure_xla_cpu\n\n"
        "configure_xla_cpu()  # before the first JAX computation: see jaxgran.runtime\n"
        "EXAMPLE, dict(DEFAULTS)"
    ),
    nbf.v4.new_markdown_cell(
        "## The packing (Figures 2 and 3) and its fabric\n\n"
        "The fabric anisotropy `a` (second-order Fourier fit of the contact-normal density, 0 "
        "isotropic) and the six-fold order `psi6` (1 for a hexagonal lattice, 0 for a square "
        "one; of order 1/sqrt(M) for random normals) are those `jaxgran info` prints."
    ),
    nbf.v4.new_code_cell(
        "gen = paper_packing(seed=0)\n"
        "packing = gen.packing\n"
        "print(gen.describe())\n"
        "fabric = fabric_measures(packing)\n"
        "print({k: round(v, 3) for k, v in fabric.items()}, '1/sqrt(M) =', round(packing.num_contacts ** -0.5, 3))\n"
        "fig, axes = plt.subplots(1, 2, figsize=(11, 5))\n"
        "plot.plot_packing(packing, ax=axes[0])\n"
        "axes[1].remove()\n"
        "plot.plot_normal_rose(packing, ax=fig.add_subplot(1, 2, 2, projection='polar'));"
    ),
    nbf.v4.new_markdown_cell(
        "## Loads for the stresses of Table 1\n\n"
        "The paper deforms the packing 'through external forces applied to the boundary "
        "particles', and its Table 1 obeys M_xz = T_xxy - T_xyx and M_yz = T_xyy - T_yyx, as "
        "forces alone give (eqn 56). But sigma_xy != sigma_yx: such forces carry a net moment "
        "V (sigma_xy - sigma_yx), which a support must take. The default loads are forces only "
        "on the boundary particles (least norm weighted by each particle's tributary length of "
        "the boundary, net force zero), and the particle nearest the centroid, held fixed, "
        "carries their net moment. They reproduce Table 1 exactly."
    ),
    nbf.v4.new_code_cell(
        "law = jaxgran.LinearContactLaw(kn=EXAMPLE['kn'], ks=EXAMPLE['ks'], G=EXAMPLE['G'])\n"
        "loads = {c: paper_loads(packing, c) for c in CASES}\n"
        "t1 = paper_tables()['table1_applied_stress']\n"
        "for c, l in loads.items():\n"
        "    got = l.achieved.table()\n"
        "    err = max(abs(got[k] - v) for k, v in zip(t1['rows'], t1[f'case_{c}'], strict=True))\n"
        "    print(f'case {c}: {len(l.particles)} loaded particles, max |stress - Table 1| = {err:.1e}, '\n"
        "          f'net moment {float(l.net_moment[0]):.3f} lb-in')"
    ),
    nbf.v4.new_markdown_cell(
        "## Discrete method, fit and continuum method (Table 2)\n\n"
        "Table 2's second-order rows are the true second derivatives `u_i,jk` (the paper's text "
        "says it lists them), from the strain vector by `table2_quantities` -- the rows "
        "`jaxgran reproduce` prints."
    ),
    nbf.v4.new_code_cell(
        "res = {c: solve_case(packing, law, loads[c]) for c in CASES}\n"
        "t2 = paper_tables()['table2_strains_times_1e-4']\n"
        "table2 = {}\n"
        "for c, (_sol, fit, cont) in res.items():\n"
        "    table2[c] = {'C': 1e4 * table2_quantities(cont.strain), 'D': 1e4 * table2_quantities(fit.strain)}\n"
        'print(f"{\'\':10s}" + \'\'.join(f\'{c + " C":>8s}{"[paper]":>8s}{c + " D":>8s}{"[paper]":>8s}\' for c in CASES))\n'
        "for i, lab in enumerate(TABLE2_ROWS):\n"
        "    row = f'{lab:10s}'\n"
        "    for c in CASES:\n"
        "        row += f\"{table2[c]['C'][i]:8.2f}{t2[f'case_{c}_continuum'][i]:8.2f}\"\n"
        "        row += f\"{table2[c]['D'][i]:8.2f}{t2[f'case_{c}_discrete'][i]:8.2f}\"\n"
        "    print(row)\n"
        "for c in CASES:\n"
        "    print(c, 'R', {k: round(float(v), 4) for k, v in res[c][1].goodness_of_fit.items()})"
    ),
    nbf.v4.new_markdown_cell("## Energy (Table 3)"),
    nbf.v4.new_code_cell(
        "w3 = paper_tables()['table3']['work_lb_in']\n"
        "for c, (sol, _fit, _cont) in res.items():\n"
        "    ws, wr = float(sol.energy_stretch), float(sol.energy_rotation)\n"
        "    print(f'case {c}: stretch {ws:.4f}  rotation {wr:.4f}  total {ws + wr:.4f} '\n"
        "          f'(paper {w3[f\"case_{c}\"][2]})  stretch share {ws / (ws + wr):.2%}')"
    ),
    nbf.v4.new_markdown_cell("## Displacement and rotation fields (Figures 5, 6, 7)"),
    nbf.v4.new_code_cell(
        "for c in CASES:\n"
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
    nbf.v4.new_markdown_cell(
        "## Checks\n\n"
        "The numbers above are those `jaxgran reproduce` stores (same definitions), and they "
        "hold what the README states of the default run (bounds that hold for seeds 0-4)."
    ),
    nbf.v4.new_code_cell(
        "with tempfile.TemporaryDirectory() as tmp:\n"
        "    cli = reproduce(tmp, figures=False, progress=False)\n"
        "for c in CASES:\n"
        "    rows = cli['cases'][c]['table2_strains_times_1e-4']\n"
        "    for i, lab in enumerate(TABLE2_ROWS):\n"
        "        assert np.isclose(rows[lab]['jaxgran_continuum'], table2[c]['C'][i], rtol=1e-8, atol=1e-10), (c, lab)\n"
        "        assert np.isclose(rows[lab]['jaxgran_discrete_fit'], table2[c]['D'][i], rtol=1e-8, atol=1e-10), (c, lab)\n"
        "ag = cli['agreement']\n"
        "M = packing.num_contacts\n"
        "assert fabric['psi6_contacts'] < 6 / np.sqrt(M) and fabric['anisotropy_a'] < 12 / np.sqrt(M)\n"
        "assert ag['sign_agreements'] >= 40, ag['sign_agreements']  # of 48\n"
        "I, II = ag['cases']['I'], ag['cases']['II']\n"
        "assert I['table1_max_abs_difference'] < 1e-9 and II['table1_max_abs_difference'] < 1e-9\n"
        "assert 0.6 < I['table3']['work_total_ratio_to_paper'] < 0.85\n"
        "assert 0.8 < II['table3']['work_total_ratio_to_paper'] < 1.2\n"
        "assert I['table3']['stretch_fraction']['jaxgran'] > 0.98\n"
        "assert 0.75 < II['table3']['stretch_fraction']['jaxgran'] < 0.9\n"
        "R = {c: {k: float(v) for k, v in res[c][1].goodness_of_fit.items()} for c in CASES}\n"
        "assert all(0.95 < R['I'][k] < 1 for k in ('u_x', 'u_y'))\n"
        "assert all(0.995 < R['II'][k] <= 1 for k in ('u_x', 'u_y'))\n"
        "assert I['discrete_vs_continuum']['eps_ij']['jaxgran'] < 0.25\n"
        "print('signs as the paper:', ag['sign_agreements'], 'of', ag['of'], '-- all checks passed')"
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
