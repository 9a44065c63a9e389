"""The paper's example end to end (Chang & Liao 1990, section 4): ``jaxgran reproduce``.

Steps: a paper-like random packing (or the user's), spring constants kn, ks, G, loading
cases I and II with the stresses of Table 1 (loads on the boundary particles found by
:func:`jaxgran.loads.loads_for_stress`), the discrete method, the polynomial fit of its
fields, the microstructural continuum method, and Tables 1-3 beside the paper's values,
Figures 2, 3, 5, 6, 7 and every number in one JSON file.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .continuum import solve_continuum
from .conventions import float64, strain_labels, stress_labels
from .discrete import solve_discrete
from .errors import OptionError, PackingError
from .fit import fit_polynomial_fields
from .io.atomic import atomic_write, check_output_folder, staged_folder
from .law import LinearContactLaw
from .loads import loads_for_stress, stress_from_table
from .packing import Packing
from .packings import random_disks
from .paper import EXAMPLE, paper_tables

__all__ = ["reproduce", "format_tables"]

CASES = ("I", "II")

TABLE2_ROWS = (
    "eps_xx", "eps_xy", "eps_yx", "eps_yy",
    "u_x,xx", "u_x,xy", "u_x,yy", "u_y,xx", "u_y,xy", "u_y,yy",
    "kappa_zx", "kappa_zy",
)  # fmt: skip
"""Table 2's quantities as the paper's text names them: the micro-strain eps_ij (e.g.
``eps_xy = u_x,y + omega_z``), the second derivatives of the displacement ``u_i,jk``
(obtained from eqns 26-27 -- the text says so) and the rotation gradient."""


def table2_quantities(eps) -> np.ndarray:
    """The 12 quantities of Table 2 (``TABLE2_ROWS``) from a 2D strain vector (12,):
    ``u_i,jk = eps_ijk - e_ijz kappa_zk - e_ikz kappa_zj`` (true second derivatives; the
    paper's eqn 69 writes the x^2 coefficient as u_x,xx, which may hide a factor 2)."""
    from .kinematics import fields_from_strain

    eps = np.asarray(eps, dtype=np.float64)
    h = np.asarray(fields_from_strain(eps, 2).hess_u)
    second = [h[i, j, k] for i in range(2) for (j, k) in ((0, 0), (0, 1), (1, 1))]
    return np.concatenate([eps[:4], second, eps[10:]])


class _Progress:
    def __init__(self, total: int, stream=None, enabled: bool = True):
        self.total, self.step, self.t0 = total, 0, time.perf_counter()
        self.stream = stream or sys.stderr
        self.enabled = enabled

    def __call__(self, msg: str) -> None:
        self.step += 1
        if self.enabled:
            dt = time.perf_counter() - self.t0
            print(f"[{self.step}/{self.total}] {dt:6.1f} s  {msg}", file=self.stream, flush=True)


_FIGURE_STEMS = frozenset(
    ("figure2_packing", "figure3_contact_normals", "figure5_displacements_case_I",
     "figure6_displacements_case_II", "figure7_rotations_case_II")
)  # fmt: skip


def _is_output(name: str) -> bool:
    """A file that ``reproduce`` writes (a figure in any of the formats offered)."""
    p = Path(name)
    return name in ("results.json", "tables.txt") or (
        p.stem in _FIGURE_STEMS and p.suffix in (".png", ".pdf", ".svg")
    )


def _check_inputs(packing: Packing | None, seed) -> None:
    if packing is not None and packing.dim != 2:
        raise PackingError(
            f"the paper's example is 2D (disks, Table 1's 2D stress measures); this packing "
            f"is {packing.dim}D: give a 2D packing file, or none to generate one"
        )
    if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
        raise OptionError(f"seed must be an integer >= 0, got {seed!r}")


@float64
def reproduce(
    out: str | Path = "jaxgran-out",
    *,
    packing: Packing | None = None,
    n_particles: int = EXAMPLE["particles"],
    radius: float = EXAMPLE["radius"],
    kn: float = EXAMPLE["kn"],
    ks: float = EXAMPLE["ks"],
    G: float = EXAMPLE["G"],
    seed: int = 0,
    overwrite: bool = False,
    figures: bool = True,
    progress: bool | Callable[[str], None] = True,
    figure_format: str = "png",
    dpi: int = 150,
    units=None,
) -> dict:
    """Run the paper's example and write Tables 1-3, Figures 2, 3, 5, 6, 7 and
    ``results.json`` into ``out`` (never overwriting an existing non-empty folder unless
    ``overwrite``). Figures: ``figure_format`` png, pdf or svg, ``dpi``, axis ``units``
    (:class:`jaxgran.plot.Units`; default in, lb, lb-in). Returns the results dictionary
    that the JSON holds.

    The folder is checked before the work (:func:`jaxgran.io.atomic.check_output_folder`);
    the files are staged beside it and swapped in at the end
    (:func:`jaxgran.io.atomic.staged_folder`), so a failure or a kill leaves the folder as it
    was, and files in it that ``reproduce`` does not write are kept."""
    from . import plot

    out = Path(out)
    _check_inputs(packing, seed)
    if figures:
        figure_format = plot.figure_path(out, "figure", figure_format).suffix[1:]
    # before the work: a usable folder, and no earlier results replaced without `overwrite`
    check_output_folder(out, overwrite=overwrite)
    tick = (
        progress if callable(progress) else _Progress(7 if figures else 6, enabled=bool(progress))
    )
    tables = paper_tables()
    timings: dict[str, float] = {}
    t = time.perf_counter()

    if packing is None:
        gen = random_disks(
            n_particles,
            radius,
            target_coordination=EXAMPLE["mean_coordination"],
            aspect=EXAMPLE["box"][0] / EXAMPLE["box"][1],
            seed=seed,
        )
        packing = gen.packing
        packing_info = {"source": "generated", "generator": gen.describe()}
        packing_info["box"] = np.asarray(gen.box).tolist()
        packing_info["gap_tolerance"] = float(gen.gap_tolerance)
        packing_info["gap_tolerance_over_radius"] = float(gen.gap_tolerance_over_radius)
        packing_info["removed_rattlers"] = list(map(int, gen.removed_rattlers))
        tick(gen.describe())
    else:
        packing_info = {"source": "user"}
        tick(f"packing given: {packing.num_particles} particles, {packing.num_contacts} contacts")
    packing_info.update(packing.summary())
    timings["packing"] = time.perf_counter() - t

    law = LinearContactLaw(kn, ks, G)
    table1 = tables["table1_applied_stress"]
    results: dict = {
        "paper": "Chang & Liao (1990), section 4",
        "packing": packing_info,
        "spring_constants": {"kn": kn, "ks": ks, "G": G},
        "strain_labels": list(strain_labels(2)),
        "table2_rows": list(TABLE2_ROWS),
        "stress_labels": list(stress_labels(2)),
        "cases": {},
    }
    solutions = {}
    for case in CASES:
        t = time.perf_counter()
        paper_t1 = dict(zip(table1["rows"], table1[f"case_{case}"], strict=True))
        target = stress_from_table(paper_t1, 2)
        loads = loads_for_stress(packing, target, moments=True)
        tick(
            f"case {case}: loads on {len(loads.particles)} boundary particles "
            f"(stress residual {loads.residual:.1e})"
        )
        sol = solve_discrete(packing, law, forces=loads.forces, moments=loads.moments)
        fit = fit_polynomial_fields(packing, sol.u, sol.omega)
        cont = solve_continuum(packing, law, loads.achieved)
        ref = int(np.flatnonzero(np.asarray(sol.constrained).all(axis=1))[0])
        u_c, w_c = cont.fields_relative_to(ref)
        tick(
            f"case {case}: discrete solve ({sol.stats.solver}, residual {sol.residual:.1e}), "
            "fit and continuum solve"
        )
        timings[f"case_{case}"] = time.perf_counter() - t
        applied = loads.achieved.table()
        from_contacts = sol.stress_measures().table()
        paper_t2 = tables["table2_strains_times_1e-4"]
        eps_d = table2_quantities(fit.strain) * 1e4
        eps_c = table2_quantities(cont.strain) * 1e4
        vec_d = np.asarray(fit.strain) * 1e4
        vec_c = np.asarray(cont.strain) * 1e4
        R = {k: float(v) for k, v in fit.goodness_of_fit.items()}
        ws, wr = float(sol.energy_stretch), float(sol.energy_rotation)
        results["cases"][case] = {
            "table1_applied_stress": {
                lab: {
                    "jaxgran_applied": applied[lab],
                    "jaxgran_from_contact_forces": from_contacts[lab],
                    "paper": paper_t1[lab],
                }
                for lab in stress_labels(2)
            },
            "table2_strains_times_1e-4": {
                qlab: {
                    "jaxgran_continuum": float(eps_c[i]),
                    "jaxgran_discrete_fit": float(eps_d[i]),
                    "strain_vector_entry": lab,
                    "strain_vector_continuum": float(vec_c[i]),
                    "strain_vector_discrete_fit": float(vec_d[i]),
                    "paper_continuum": paper_t2[f"case_{case}_continuum"][i],
                    "paper_discrete": paper_t2[f"case_{case}_discrete"][i],
                    "paper_label": paper_t2["rows"][i],
                }
                for i, (lab, qlab) in enumerate(zip(strain_labels(2), TABLE2_ROWS, strict=True))
            },
            "table3": {
                "goodness_of_fit_R": {
                    k: {
                        "jaxgran": R[k],
                        "paper": tables["table3"]["goodness_of_fit_R"][f"case_{case}"][i],
                    }
                    for i, k in enumerate(("u_x", "u_y", "omega_z"))
                },
                "work": {
                    "stretch_springs": {
                        "jaxgran": ws,
                        "paper": tables["table3"]["work_lb_in"][f"case_{case}"][0],
                    },
                    "rotation_springs": {
                        "jaxgran": wr,
                        "paper": tables["table3"]["work_lb_in"][f"case_{case}"][1],
                    },
                    "total": {
                        "jaxgran": ws + wr,
                        "paper": tables["table3"]["work_lb_in"][f"case_{case}"][2],
                    },
                    "external_work": {"jaxgran": float(sol.external_work)},
                    "stretch_fraction": {"jaxgran": ws / (ws + wr)},
                },
            },
            "discrete": {
                "solver": sol.stats.solver,
                "relative_residual": float(sol.residual),
                "reference_particle": ref,
                "reaction_at_reference": np.asarray(sol.reactions)[ref].tolist(),
                "loaded_particles": list(map(int, loads.particles)),
            },
            "continuum": {
                "energy": float(cont.energy),
                "relative_displacement_difference": float(
                    np.linalg.norm(np.asarray(u_c) - np.asarray(sol.u))
                    / max(np.linalg.norm(np.asarray(sol.u)), 1e-300)
                ),
            },
        }
        solutions[case] = (sol, u_c, w_c)

    results["timings_s"] = timings
    figs = {}
    if figures:
        t = time.perf_counter()
        ext, u = figure_format, units
        figs = {
            f"figure2_packing.{ext}": plot.plot_packing(packing, units=u),
            f"figure3_contact_normals.{ext}": plot.plot_normal_rose(packing),
            f"figure5_displacements_case_I.{ext}": plot.plot_displacement_fields(
                packing, solutions["I"][0].u, solutions["I"][1], title="Loading case I", units=u
            ),
            f"figure6_displacements_case_II.{ext}": plot.plot_displacement_fields(
                packing, solutions["II"][0].u, solutions["II"][1], title="Loading case II", units=u
            ),
            f"figure7_rotations_case_II.{ext}": plot.plot_rotation_fields(
                packing,
                solutions["II"][0].omega,
                solutions["II"][2],
                title="Loading case II",
                units=u,
            ),
        }
        results["figures"] = sorted(figs)
    # every file is staged next to `out` and the folder swapped in at the end: complete or
    # absent, never new figures beside old results (jaxgran.io.atomic.staged_folder)
    last = ("tables.txt", "results.json")
    try:
        with staged_folder(out, overwrite=overwrite, owned=_is_output, last=last) as stage:
            for name, fig in figs.items():
                plot.save_figure(fig, stage / name, overwrite=True, dpi=dpi, format=figure_format)
            if figures:
                timings["figures"] = time.perf_counter() - t
                tick(f"figures: {', '.join(sorted(figs))}")
            text = format_tables(results)
            atomic_write(stage / "tables.txt", text, overwrite=True)
            atomic_write(stage / "results.json", json.dumps(results, indent=2), overwrite=True)
    finally:  # also those a failed write left unsaved
        import matplotlib.pyplot as plt

        for fig in figs.values():
            plt.close(fig)
    tick(f"wrote {out / 'results.json'} and {out / 'tables.txt'}")
    return results


def format_tables(results: dict) -> str:
    """Tables 1, 2 and 3 of the run beside the paper's values, as text."""
    lines = []
    pk = results["packing"]
    lines.append("jaxgran reproduce: Chang & Liao (1990), section 4")
    if "generator" in pk:
        lines.append(pk["generator"])
    lines.append(
        f"packing: {pk['particles']} particles, {pk['contacts']} contacts, "
        f"z = {pk['mean_coordination']:.3f}, V = {pk['volume']:.4g}"
    )
    sc = results["spring_constants"]
    lines.append(f"springs: kn = {sc['kn']:g}, ks = {sc['ks']:g}, G = {sc['G']:g}")
    lines.append("")
    lines.append("Table 1. Applied stress (applied = this run's loads; paper = Table 1)")
    lines.append(
        f"{'':10s}" + "".join(f"{'case ' + c + ' applied':>16s}{'paper':>10s}" for c in CASES)
    )
    for lab in results["stress_labels"]:
        row = f"{lab:10s}"
        for c in CASES:
            e = results["cases"][c]["table1_applied_stress"][lab]
            row += f"{e['jaxgran_applied']:16.4f}{e['paper']:10.4f}"
        lines.append(row)
    lines.append("")
    lines.append(
        "Table 2. Strains x 1e-4: continuum (C) and discrete fit (D); paper values in brackets"
    )
    lines.append(
        f"{'':10s}{'paper row':>18s}"
        + "".join(f"{c + ' C':>9s}{'[paper]':>9s}{c + ' D':>9s}{'[paper]':>9s}" for c in CASES)
    )
    for lab in TABLE2_ROWS:
        e0 = results["cases"]["I"]["table2_strains_times_1e-4"][lab]
        row = f"{lab:10s}{e0['paper_label']:>18s}"
        for c in CASES:
            e = results["cases"][c]["table2_strains_times_1e-4"][lab]
            row += (
                f"{e['jaxgran_continuum']:9.2f}{e['paper_continuum']:9.2f}"
                f"{e['jaxgran_discrete_fit']:9.2f}{e['paper_discrete']:9.2f}"
            )
        lines.append(row)
    lines.append("")
    lines.append("Table 3. Goodness of fit R and work done")
    lines.append(f"{'':18s}" + "".join(f"{'case ' + c:>12s}{'paper':>10s}" for c in CASES))
    for k in ("u_x", "u_y", "omega_z"):
        row = f"R {k:16s}"
        for c in CASES:
            e = results["cases"][c]["table3"]["goodness_of_fit_R"][k]
            row += f"{e['jaxgran']:12.4f}{e['paper']:10.4f}"
        lines.append(row)
    for k in ("stretch_springs", "rotation_springs", "total"):
        row = f"W {k:16s}"
        for c in CASES:
            e = results["cases"][c]["table3"]["work"][k]
            row += f"{e['jaxgran']:12.4f}{e['paper']:10.4f}"
        lines.append(row)
    row = f"{'external work':18s}"
    for c in CASES:
        row += f"{results['cases'][c]['table3']['work']['external_work']['jaxgran']:12.4f}{'':10s}"
    lines.append(row)
    return "\n".join(lines) + "\n"
