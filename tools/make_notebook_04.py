"""Writes notebooks/04_periodic_homogenization.ipynb (without outputs).

Run from the repository root: python tools/make_notebook_04.py (then ruff format the notebook)
"""

from pathlib import Path

import nbformat as nbf

cells = [
    nbf.v4.new_markdown_cell(
        "# Periodic homogenization: how good is the continuum approximation?\n\n"
        "For a periodic cell the effective stiffness is known exactly: apply a macroscopic "
        "displacement gradient `E` affinely, let every particle find its periodic fluctuation "
        "`(v, phi)` of translation and rotation, and take the energy's second derivative,\n\n"
        "`C = (1/V) [d2W/dE2 - Xi^T K^-1 Xi]`,\n\n"
        "where the first term is the affine (Born) part -- exactly the uniform-strain tensor "
        "`A_ijkl = (1/V) sum_c l_i K_jk l_l` of eqn 62 of Chang & Liao (1990) -- and the second "
        "is the non-affine relaxation (`jaxgran.homogenize.effective_stiffness`).\n\n"
        "This notebook follows a hexagonal lattice as it is made more and more disordered "
        "(random jitter of the centers and polydispersity of the radii, then re-jammed by FIRE "
        "in the same periodic box) and compares the exact moduli with two continuum estimates: "
        "the uniform-strain tensor A and the polynomial-field (microstructural continuum) "
        "estimate with its higher-order strains condensed out "
        "(`jaxgran.homogenize.polynomial_estimate`). Rotations are free (micropolar "
        "fluctuations); the law is linear, kn = 1, ks = 0.5, G = 0.1."
    ),
    nbf.v4.new_code_cell(
        "import matplotlib.pyplot as plt\n"
        "import numpy as np\n"
        "from matplotlib.collections import PatchCollection\n"
        "from matplotlib.patches import Circle\n"
        "\n"
        "from jaxgran.homogenize import compare_with_continuum, effective_stiffness, moduli, sweep\n"
        "from jaxgran.law import LinearContactLaw\n"
        "from jaxgran.periodic import hexagonal_lattice, jam, jittered_hexagonal\n"
        "from jaxgran.runtime import configure_xla_cpu\n"
        "\n"
        "configure_xla_cpu()  # before the first JAX computation: see jaxgran.runtime\n"
        "law = LinearContactLaw(kn=1.0, ks=0.5, G=0.1)"
    ),
    nbf.v4.new_markdown_cell(
        "## The lattice: exact = affine = closed form\n\n"
        "For a triangular lattice every particle is a centre of inversion, so the affine field "
        "is already in equilibrium: `K = sqrt(3) kn / 2`, `G = sqrt(3) (kn + ks) / 4`, "
        "`nu = (kn - ks) / (3 kn + ks)` (derived in `tests/test_homogenize.py`)."
    ),
    nbf.v4.new_code_cell(
        "lat = hexagonal_lattice(4, 3)\n"
        "ex = effective_stiffness(lat, law)\n"
        "m, ma = ex.moduli(), moduli(ex.affine)\n"
        "kn, ks = 1.0, 0.5\n"
        "print(f'exact : K = {m.bulk:.6f}  G = {m.shear:.6f}  nu = {m.poisson:.6f}')\n"
        "print(f'affine: K = {ma.bulk:.6f}  G = {ma.shear:.6f}  nu = {ma.poisson:.6f}')\n"
        "print(f'closed: K = {np.sqrt(3) * kn / 2:.6f}  G = {np.sqrt(3) * (kn + ks) / 4:.6f}  '\n"
        "      f'nu = {(kn - ks) / (3 * kn + ks):.6f}')"
    ),
    nbf.v4.new_markdown_cell(
        "## Disorder series\n\n"
        "Level `s`: each center moves by up to `s` diameters, each radius is scaled by a factor "
        "in `[1 - s, 1]`; then all radii are scaled to a packing fraction of 0.92 and the "
        "harmonic soft disks relax by FIRE (`jaxgran.periodic.jam`). The contacts are the "
        "overlaps (contact points in the middle of each overlap), rattlers' contacts dropped. "
        "80 disks a cell, two seeds a level. The linear law above then replaces the soft "
        "potential on that contact network (no prestress)."
    ),
    nbf.v4.new_code_cell(
        "levels = [0.0, 0.02, 0.05, 0.1, 0.15, 0.2, 0.3]\n"
        "rows, kept = [], {}\n"
        "for s in levels:\n"
        "    for seed in (0, 1):\n"
        "        base = jittered_hexagonal(8, 5, jitter=s, polydispersity=s, seed=seed)\n"
        "        rad, cell = np.asarray(base.radii), np.asarray(base.cell)\n"
        "        scale = np.sqrt(0.92 * abs(np.linalg.det(cell)) / np.sum(np.pi * rad**2))\n"
        "        res = jam(np.asarray(base.positions), rad * scale, np.diag(cell))\n"
        "        p = res.packing\n"
        "        c = compare_with_continuum(p, law)\n"
        "        rows.append([s, seed, p.coordination_number(), len(res.rattlers),\n"
        "                     c['exact']['bulk'], c['exact']['shear'],\n"
        "                     c['ratio_uniform_strain']['bulk'], c['ratio_uniform_strain']['shear'],\n"
        "                     c['ratio_polynomial']['bulk'], c['ratio_polynomial']['shear']])\n"
        "        kept[(s, seed)] = p\n"
        "rows = np.array(rows)\n"
        "print(' level  seed     z  ratt   K_exact  G_exact   A/ex K  A/ex G  poly/ex K  poly/ex G')\n"
        "for r in rows:\n"
        "    print(f'{r[0]:6.2f} {r[1]:5.0f} {r[2]:6.3f} {r[3]:5.0f} {r[4]:9.4f} {r[5]:8.4f} '\n"
        "          f'{r[6]:8.4f} {r[7]:7.4f} {r[8]:10.4f} {r[9]:10.4f}')"
    ),
    nbf.v4.new_code_cell(
        "fig, axes = plt.subplots(1, 3, figsize=(14, 4))\n"
        "for col, name, ax in ((6, 'bulk K', axes[0]), (7, 'shear G', axes[1])):\n"
        "    ax.plot(rows[:, 0], rows[:, col], 'o', label='uniform strain A (eqn 62)')\n"
        "    ax.plot(rows[:, 0], rows[:, col + 2], 'x', label='polynomial fields, condensed')\n"
        "    ax.axhline(1.0, color='k', lw=0.8, label='exact')\n"
        "    ax.set_xlabel('disorder level s'); ax.set_ylabel(f'{name}: estimate / exact')\n"
        "    ax.legend()\n"
        "axes[2].plot(rows[:, 2], rows[:, 7], 'o', label='A / exact, shear')\n"
        "axes[2].plot(rows[:, 2], rows[:, 6], 's', label='A / exact, bulk')\n"
        "axes[2].set_xlabel('mean coordination z'); axes[2].legend()\n"
        "fig.tight_layout()"
    ),
    nbf.v4.new_markdown_cell(
        "## Where the relaxation happens: the non-affine field\n\n"
        "The fluctuation `v` that a pure shear `E_xy = E_yx = 1` produces, for the lattice "
        "(zero) and for the most disordered packing (arrows scaled alike)."
    ),
    nbf.v4.new_code_cell(
        "fig, axes = plt.subplots(1, 2, figsize=(12, 5))\n"
        "E = np.array([[0.0, 1.0], [1.0, 0.0]])\n"
        "for ax, key in zip(axes, [(0.0, 0), (0.3, 0)], strict=True):\n"
        "    p = kept[key]\n"
        "    e = effective_stiffness(p, law)\n"
        "    q = np.einsum('kl,klpj->pj', E, e.fluctuation)\n"
        "    pos = np.asarray(p.positions)\n"
        "    ax.add_collection(PatchCollection([Circle(x, r) for x, r in zip(pos, np.asarray(p.radii), strict=True)],\n"
        "                                      facecolor='0.9', edgecolor='0.5'))\n"
        "    ax.quiver(pos[:, 0], pos[:, 1], q[:, 0], q[:, 1], color='C3', scale=10, angles='xy')\n"
        "    L = np.diag(np.asarray(p.cell))\n"
        "    ax.set_xlim(0, L[0]); ax.set_ylim(0, L[1]); ax.set_aspect('equal')\n"
        "    ax.set_title(f'level {key[0]}: |v| rms = {np.sqrt(np.mean(q[:, :2]**2)):.3f}')\n"
        "fig.tight_layout()"
    ),
    nbf.v4.new_markdown_cell(
        "## Dependence on ks/kn\n\n"
        "For the most disordered packing, the exact and uniform-strain moduli as the tangential "
        "spring varies (each unit spring assembled once; `jaxgran.homogenize.sweep`). With "
        "`ks -> 0` the network approaches a frictionless one, whose relaxation is strongest."
    ),
    nbf.v4.new_code_cell(
        "p = kept[(0.3, 0)]\n"
        "ratios = np.geomspace(0.01, 1.0, 9)\n"
        "sw = sweep(p, ratios, [0.1])\n"
        "fig, axes = plt.subplots(1, 2, figsize=(11, 4))\n"
        "for ax, k in zip(axes, ('bulk', 'shear'), strict=True):\n"
        "    ax.semilogx(ratios, sw[k][:, 0], 'o-', label='exact')\n"
        "    ax.semilogx(ratios, sw[k + '_affine'][:, 0], 's--', label='uniform strain A')\n"
        "    ax.set_xlabel('ks / kn'); ax.set_ylabel(k + ' modulus / kn'); ax.legend()\n"
        "fig.tight_layout()\n"
        "print('A / exact, shear:', np.round(sw['shear_affine'][:, 0] / sw['shear'][:, 0], 3))"
    ),
    nbf.v4.new_markdown_cell(
        "## Reading the plots\n\n"
        "* The lattice is the one case where the continuum approximation is exact: the affine "
        "field is in equilibrium.\n"
        "* Disorder lowers the coordination and makes the affine field unbalanced; the "
        "particles relax, and the uniform-strain tensor A overestimates -- more for shear than "
        "for bulk once the disorder is appreciable (s >= 0.1), and more as z decreases (A is an upper bound on symmetric strains: "
        "`affine - exact` is positive semi-definite).\n"
        "* The condensed polynomial estimate hardly moves from A in a cell of this size: "
        "quadratic displacement and linear rotation fields cannot represent particle-scale "
        "fluctuations, which carry the relaxation. (The quadratic fields are not periodic, so "
        "on a periodic cell the estimate depends on where the contacts are placed; it is not a "
        "bound either way.)\n"
        "* The gap grows strongly as ks/kn falls below about 0.5: with weak tangential "
        "springs the energy sits in the normal springs, and a network with z well above the "
        "frictionless isostatic value 4 still has enough freedom to relax much of the affine "
        "stretching by non-affine motions. Above ks/kn of about 0.5 the overestimate "
        "of shear levels off."
    ),
    nbf.v4.new_markdown_cell(
        "## Checks\n\n"
        "What the tables and the text above claim, asserted: for the lattice, exact, affine and "
        "closed-form K, G and nu agree to 1e-10 relative (far below the six printed digits, far "
        "above round-off), K and G also from the components of C directly, and nu = (K - G) / "
        "(K + G) (2D) in each; the relaxation only softens (every ratio A / exact >= 1, and "
        "`affine - exact` positive semi-definite on symmetric strains for every packing); from "
        "s = 0.1 on, A overestimates shear more than bulk (at s <= 0.05 the order depends on "
        "the seed, bulk ahead by at most 0.2 %); the overestimate grows as z falls; the condensed "
        "polynomial estimate stays within 1 % of A; in the ks/kn sweep A >= exact and the "
        "shear overestimate grows as ks/kn falls below 0.5."
    ),
    nbf.v4.new_code_cell(
        "from jaxgran.moduli import mandel, symmetrize\n"
        "\n"
        "kn, ks = float(law.kn), float(law.ks)\n"
        "closed = {'bulk': np.sqrt(3) * kn / 2, 'shear': np.sqrt(3) * (kn + ks) / 4,\n"
        "          'poisson': (kn - ks) / (3 * kn + ks)}\n"
        "lat_ex = effective_stiffness(lat, law)\n"
        "S = np.asarray(symmetrize(lat_ex.C))  # K and G from the components (2D angle averages)\n"
        "direct = {'bulk': (S[0, 0, 0, 0] + S[1, 1, 1, 1] + S[0, 0, 1, 1] + S[1, 1, 0, 0]) / 4,\n"
        "          'shear': (S[0, 0, 0, 0] + S[1, 1, 1, 1] - 2 * S[0, 0, 1, 1] + 4 * S[0, 1, 0, 1]) / 8}\n"
        "for name, mod_ in (('exact', lat_ex.moduli()), ('affine', moduli(lat_ex.affine)), ('direct', None)):\n"
        "    got = direct if mod_ is None else mod_.as_dict()\n"
        "    for k in got.keys() & closed.keys():\n"
        "        assert abs(got[k] - closed[k]) <= 1e-10 * abs(closed[k]), f'lattice {k}: {name} {got[k]!r} vs closed form {closed[k]!r}'\n"
        "    if mod_ is not None:\n"
        "        K, G, nu = mod_.bulk, mod_.shear, mod_.poisson\n"
        "        assert abs(nu - (K - G) / (K + G)) <= 1e-10, f'lattice {name}: nu {nu!r} vs (K - G)/(K + G) {(K - G) / (K + G)!r}'\n"
        "assert np.all(rows[:, 6:8] >= 1 - 1e-10), f'A / exact (K, G) below 1: {rows[:, 6:8].min()!r}'\n"
        "assert np.all(np.abs(rows[rows[:, 0] == 0, 6:8] - 1) <= 1e-10), 'lattice rows: A / exact differs from 1'\n"
        "for key, pk in kept.items():\n"
        "    e = effective_stiffness(pk, law)\n"
        "    ev = np.linalg.eigvalsh(mandel(np.asarray(e.affine) - np.asarray(e.C)))\n"
        "    scale = np.abs(mandel(e.affine)).max()\n"
        "    assert ev.min() >= -1e-10 * scale, f'{key}: affine - exact has eigenvalue {ev.min()!r} (scale {scale:.3g})'\n"
        "big = rows[:, 0] >= 0.1\n"
        "assert np.all(rows[big, 7] > rows[big, 6]), f'A / exact, shear vs bulk at s >= 0.1: {rows[big][:, 6:8]}'\n"
        "rz = np.corrcoef(rows[:, 2], rows[:, 7])[0, 1]\n"
        "assert rz < -0.8, f'correlation of z with A / exact (shear): {rz:.3f}, expected strongly negative'\n"
        "dpoly = np.abs(rows[:, 8:10] / rows[:, 6:8] - 1).max()\n"
        "assert dpoly < 0.01, f'polynomial estimate vs A: max relative difference {dpoly:.3g}'\n"
        "over = sw['shear_affine'][:, 0] / sw['shear'][:, 0]\n"
        "assert np.all(sw['bulk_affine'] >= sw['bulk'] * (1 - 1e-10)) and np.all(over >= 1 - 1e-10), 'sweep: A below exact'\n"
        "low = ratios <= 0.5\n"
        "assert np.all(np.diff(over[low]) < 0) and over[0] > 1.3 * over[-1], f'sweep: A / exact shear {over.round(3)} does not grow as ks/kn falls'\n"
        "print('lattice: exact = affine = closed form; relaxation only softens; all checks passed')"
    ),
]

nb = nbf.v4.new_notebook(cells=cells)
nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
out = Path("notebooks/04_periodic_homogenization.ipynb")
nbf.write(nb, out)
print(f"wrote {out}")
