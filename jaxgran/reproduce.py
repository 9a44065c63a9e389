"""The paper's example end to end (Chang & Liao 1990, section 4): ``jaxgran reproduce``.

Steps: a paper-like random packing (:func:`paper_packing`, or the user's), spring constants
kn, ks, G, loading cases I and II with the stresses of Table 1 (loads on the boundary
particles, :func:`paper_loads`), the discrete method, the polynomial fit of its fields, the
microstructural continuum method (:func:`solve_case`), Tables 1-3 beside the paper's values
with the agreement as numbers (:func:`agreement`), Figures 2, 3, 5, 6, 7 and every number in
one JSON file. :data:`DEFAULTS` is the set-up that ``tools/study_paper_example.py`` found
closest to the paper (README, "The paper's example, and what differs").
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable
from pathlib import Path
from types import MappingProxyType

import numpy as np

from .continuum import solve_continuum
from .conventions import float64, strain_labels, stress_labels
from .discrete import solve_discrete
from .errors import OptionError, PackingError
from .fabric import fabric_measures
from .fit import fit_polynomial_fields
from .io.atomic import atomic_write, check_output_folder, staged_folder
from .law import LinearContactLaw
from .loads import loads_for_stress, stress_from_table, tributary_loads_for_stress
from .packing import Packing
from .packings import random_disks
from .paper import EXAMPLE, paper_tables
from .stress import paper_to_conjugate

__all__ = [
    "agreement",
    "format_tables",
    "paper_loads",
    "paper_packing",
    "paper_work_check",
    "reproduce",
    "solve_case",
]

CASES = ("I", "II")

LOAD_METHODS = ("least_norm", "tributary", "forces_only")
"""How the boundary loads of Table 1 are found: forces and moments, least norm
(:func:`~jaxgran.loads.loads_for_stress`) or least norm weighted by tributary length
(:func:`~jaxgran.loads.tributary_loads_for_stress`); or, as the paper describes its
loading, forces only (tributary-weighted, net force zero), whose net moment ``V (sigma_xy
- sigma_yx)`` the fixed particle nearest the centroid carries."""

TABLE2_GROUPS = {"eps_ij": slice(0, 4), "u_i,jk": slice(4, 10), "kappa_zi": slice(10, 12)}
"""Table 2's rows by kind: first-order strain, second derivatives, rotation gradient."""

TABLE2_ROWS = (
    "eps_xx", "eps_xy", "eps_yx", "eps_yy",
    "u_x,xx", "u_x,xy", "u_x,yy", "u_y,xx", "u_y,xy", "u_y,yy",
    "kappa_zx", "kappa_zy",
)  # fmt: skip
"""Table 2's quantities as the paper's text names them: the micro-strain eps_ij (e.g.
``eps_xy = u_x,y + omega_z``), the second derivatives of the displacement ``u_i,jk``
(obtained from eqns 26-27 -- the text says so) and the rotation gradient."""


@float64
def table2_quantities(eps) -> np.ndarray:
    """The 12 quantities of Table 2 (``TABLE2_ROWS``) from a 2D strain vector (12,):
    ``u_i,jk = eps_ijk - e_ijz kappa_zk - e_ikz kappa_zj`` (true second derivatives; the
    paper's eqn 69 writes the x^2 coefficient as u_x,xx, which may hide a factor 2)."""
    from .kinematics import fields_from_strain

    eps = np.asarray(eps, dtype=np.float64)
    h = np.asarray(fields_from_strain(eps, 2).hess_u)
    second = [h[i, j, k] for i in range(2) for (j, k) in ((0, 0), (0, 1), (1, 1))]
    return np.concatenate([eps[:4], second, eps[10:]])


DEFAULTS = MappingProxyType(
    {"polydispersity": 0.2, "size_ratio": None, "gap_tolerance": None, "loads": "forces_only"}
)
"""The set-up of the generated example that ``reproduce`` uses unless told otherwise: radii
spread by +-20 % (a random, isotropic contact network; equal disks jam nearly crystalline),
the closest pairs as contacts (z = 5.03), forces only on the boundary particles. Of the
variants of ``tools/study_paper_example.py`` it has the most Table 2 entries with the
paper's sign over seeds 0-4 (tied with tributary forces and moments) and the energies
closest to the paper's (see the README)."""


def paper_packing(
    n_particles: int = EXAMPLE["particles"],
    radius: float = EXAMPLE["radius"],
    *,
    seed: int = 0,
    polydispersity: float = DEFAULTS["polydispersity"],
    size_ratio: float | None = DEFAULTS["size_ratio"],
    gap_tolerance: float | None = DEFAULTS["gap_tolerance"],
):
    """The generated packing of the paper's example (:func:`jaxgran.packings.random_disks`,
    box of the paper's aspect ratio): contacts the closest pairs at the paper's z = 5.03,
    or (``gap_tolerance``, in radii) the pairs with a gap up to that; ``size_ratio`` of 1
    (or None) for one size. Returns the :class:`~jaxgran.packings.random.GeneratedPacking`."""
    contacts = (
        {"target_coordination": EXAMPLE["mean_coordination"]}
        if gap_tolerance is None
        else {"gap_tolerance": gap_tolerance * radius}
    )
    return random_disks(
        n_particles,
        radius,
        aspect=EXAMPLE["box"][0] / EXAMPLE["box"][1],
        seed=seed,
        polydispersity=polydispersity,
        size_ratio=None if size_ratio in (None, 1.0) else size_ratio,
        **contacts,
    )


def paper_loads(packing: Packing, case: str, loads: str = DEFAULTS["loads"]):
    """Loads (forces and moments on the boundary particles) that produce exactly Table 1's
    stresses of loading ``case`` ("I" or "II") in equilibrium, by ``loads``
    (:data:`LOAD_METHODS`)."""
    if loads not in LOAD_METHODS:
        raise OptionError(f"loads must be one of {sorted(LOAD_METHODS)}, got {loads!r}")
    if case not in CASES:
        raise OptionError(f"case must be one of {CASES}, got {case!r}")
    t1 = paper_tables()["table1_applied_stress"]
    target = stress_from_table(dict(zip(t1["rows"], t1[f"case_{case}"], strict=True)), 2)
    if loads == "least_norm":
        return loads_for_stress(packing, target, moments=True)
    if loads == "tributary":
        return tributary_loads_for_stress(packing, target, moments=True)
    return tributary_loads_for_stress(packing, target, moments=False, moment_equilibrium=False)


def _relative_difference(cont, disc) -> float:
    """``||C - D|| / ||D||``: the continuum strains against the discrete fit's."""
    c, d = np.asarray(cont, dtype=np.float64), np.asarray(disc, dtype=np.float64)
    return float(np.linalg.norm(c - d) / max(np.linalg.norm(d), 1e-300))


def _sign_agreements(ours, paper) -> int:
    """How many entries have the paper's sign."""
    return int(np.sum(np.sign(np.asarray(ours)) == np.sign(np.asarray(paper))))


def _case_agreement(case: dict) -> dict:
    """Agreement of one loading case with the paper (see :func:`agreement`)."""
    t1 = case["table1_applied_stress"]
    t2 = case["table2_strains_times_1e-4"]
    rows = list(t2)
    keys = ("jaxgran_continuum", "jaxgran_discrete_fit", "paper_continuum", "paper_discrete")
    C, D, PC, PD = (np.array([t2[r][k] for r in rows]) for k in keys)
    table2 = {}
    for name, ours, paper in (("continuum", C, PC), ("discrete_fit", D, PD)):
        table2[name] = {
            "sign_agreements": _sign_agreements(ours, paper),
            "of": len(rows),
            "ratio_to_paper": {r: float(o / p) for r, o, p in zip(rows, ours, paper, strict=True)},
            "median_ratio_eps_ij": float(np.median(ours[:4] / paper[:4])),
        }
    groups = dict(TABLE2_GROUPS, all=slice(0, len(rows)))
    dvc = {
        g: {
            "jaxgran": _relative_difference(C[sl], D[sl]),
            "paper": _relative_difference(PC[sl], PD[sl]),
        }
        for g, sl in groups.items()
    }
    dvc["rows"] = {
        r: {
            "jaxgran": float(abs(C[i] - D[i]) / max(abs(D[i]), 1e-300)),
            "paper": float(abs(PC[i] - PD[i]) / max(abs(PD[i]), 1e-300)),
        }
        for i, r in enumerate(rows)
    }
    t3 = case["table3"]
    w = t3["work"]
    return {
        "table1_max_abs_difference": max(
            abs(e["jaxgran_applied"] - e["paper"]) for e in t1.values()
        ),
        "table2": table2,
        "discrete_vs_continuum": dvc,
        "table3": {
            "R_ratio_to_paper": {
                k: e["jaxgran"] / e["paper"] for k, e in t3["goodness_of_fit_R"].items()
            },
            "work_total_ratio_to_paper": w["total"]["jaxgran"] / w["total"]["paper"],
            "stretch_fraction": {
                "jaxgran": w["stretch_springs"]["jaxgran"] / w["total"]["jaxgran"],
                "paper": w["stretch_springs"]["paper"] / w["total"]["paper"],
            },
        },
    }


def solve_case(packing: Packing, law: LinearContactLaw, loads):
    """One loading case: the discrete method under ``loads`` (:func:`paper_loads`; the
    particle nearest the centroid held, which carries the net moment of ``"forces_only"``
    loads), the polynomial fit of its fields (eqns 69-71) and the continuum method under
    the loads' stress measures (eqn 68). Returns ``(discrete, fit, continuum)``."""
    # by design (no warning): a net moment of the loads (forces_only) is the support's
    sol = solve_discrete(
        packing, law, forces=loads.forces, moments=loads.moments, warn_imbalance=False
    )
    fit = fit_polynomial_fields(packing, sol.u, sol.omega)
    cont = solve_continuum(packing, law, loads.achieved)
    return sol, fit, cont


@float64
def paper_work_check() -> dict:
    """The paper's own Tables 1-3 against each other: for each case, ``V {sigma}.{eps}``
    with Table 1's stresses (conjugate vector), Table 2's strains (continuum and discrete
    columns, read as :data:`TABLE2_ROWS`) and V the stated 7 x 8.1 in box, beside Table 3's
    total work. The strain energy of linear springs is half of it, ``W = V {sigma}.{eps} /
    2`` (eqn 68; ``W = 1/2 sum f.u`` of the loads)."""
    tables = paper_tables()
    t1, t2 = tables["table1_applied_stress"], tables["table2_strains_times_1e-4"]
    V = float(np.prod(EXAMPLE["box"]))
    # table2_quantities is linear in the strain vector: invert it column by column
    A = np.stack([table2_quantities(e) for e in np.eye(len(TABLE2_ROWS))], axis=1)
    out = {}
    for c in CASES:
        target = stress_from_table(dict(zip(t1["rows"], t1[f"case_{c}"], strict=True)), 2)
        sig = np.asarray(paper_to_conjugate(target))
        row = {"V": V, "work_total": tables["table3"]["work_lb_in"][f"case_{c}"][2]}
        for col in ("continuum", "discrete"):
            eps = np.linalg.solve(A, 1e-4 * np.asarray(t2[f"case_{c}_{col}"]))
            row[f"V_sigma_eps_{col}"] = float(V * sig @ eps)
        out[c] = row
    return out


def agreement(results: dict) -> dict:
    """The run's agreement with the paper, as numbers, from ``results`` (Tables 1-3 beside
    the paper's values, as :func:`reproduce` stores them):

    * Table 1: the largest ``|applied - paper|`` (the loads reproduce it exactly);
    * Table 2, continuum and discrete fit: how many of the 12 entries have the paper's sign,
      each entry's ratio to the paper's, and the median ratio of the four ``eps_ij``;
    * discrete vs continuum: ``||C - D|| / ||D||`` over each kind of row
      (:data:`TABLE2_GROUPS`) and all rows, and ``|C - D| / |D|`` row by row, beside the
      same numbers of the paper's Table 2 (e.g. case I ``eps_yy``: the paper's 13.96 vs
      15.84 differ by 12 %);
    * Table 3: ``R`` over the paper's, total work over the paper's, the stretch springs'
      share of the work beside the paper's;
    * ``sign_agreements``: the total over both cases and both columns, ``of`` 48.
    """
    cases = {c: _case_agreement(results["cases"][c]) for c in results["cases"]}
    total = sum(a["table2"][k]["sign_agreements"] for a in cases.values() for k in a["table2"])
    of = sum(a["table2"][k]["of"] for a in cases.values() for k in a["table2"])
    return {
        "cases": cases,
        "sign_agreements": total,
        "of": of,
        "paper_work_check": paper_work_check(),
    }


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
    polydispersity: float = DEFAULTS["polydispersity"],
    size_ratio: float | None = DEFAULTS["size_ratio"],
    gap_tolerance: float | None = DEFAULTS["gap_tolerance"],
    loads: str = DEFAULTS["loads"],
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
    that the JSON holds, with the agreement with the paper (:func:`agreement`) under
    ``"agreement"``.

    The generated packing (when ``packing`` is None): ``n_particles`` disks of mean radius
    ``radius`` (``polydispersity``, ``size_ratio`` as :func:`jaxgran.packings.random_disks`),
    contacts the closest pairs at the paper's z = 5.03, or (``gap_tolerance``, in radii) the
    pairs with a gap up to that. ``loads``: ``"least_norm"`` or ``"tributary"``
    (:data:`LOAD_METHODS`).

    The folder is checked before the work (:func:`jaxgran.io.atomic.check_output_folder`);
    the files are staged beside it and swapped in at the end
    (:func:`jaxgran.io.atomic.staged_folder`), so a failure or a kill leaves the folder as it
    was, and files in it that ``reproduce`` does not write are kept."""
    from . import plot

    if loads not in LOAD_METHODS:
        raise OptionError(f"loads must be one of {sorted(LOAD_METHODS)}, got {loads!r}")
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
        gen = paper_packing(
            n_particles,
            radius,
            seed=seed,
            polydispersity=polydispersity,
            size_ratio=size_ratio,
            gap_tolerance=gap_tolerance,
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
    packing_info["fabric"] = fabric_measures(packing)
    timings["packing"] = time.perf_counter() - t

    law = LinearContactLaw(kn, ks, G)
    table1 = tables["table1_applied_stress"]
    results: dict = {
        "paper": "Chang & Liao (1990), section 4",
        "packing": packing_info,
        "spring_constants": {"kn": kn, "ks": ks, "G": G},
        "loads_method": loads,
        "strain_labels": list(strain_labels(2)),
        "table2_rows": list(TABLE2_ROWS),
        "stress_labels": list(stress_labels(2)),
        "cases": {},
    }
    solutions = {}
    for case in CASES:
        t = time.perf_counter()
        paper_t1 = dict(zip(table1["rows"], table1[f"case_{case}"], strict=True))
        case_loads = paper_loads(packing, case, loads)
        tick(
            f"case {case}: {loads} loads on {len(case_loads.particles)} boundary particles "
            f"(stress residual {case_loads.residual:.1e})"
        )
        sol, fit, cont = solve_case(packing, law, case_loads)
        ref = int(np.flatnonzero(np.asarray(sol.constrained).all(axis=1))[0])
        u_c, w_c = cont.fields_relative_to(ref)
        tick(
            f"case {case}: discrete solve ({sol.stats.solver}, residual {sol.residual:.1e}), "
            "fit and continuum solve"
        )
        timings[f"case_{case}"] = time.perf_counter() - t
        applied = case_loads.achieved.table()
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
                "loaded_particles": list(map(int, case_loads.particles)),
                "loads_net_moment": np.asarray(case_loads.net_moment).tolist(),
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

    results["agreement"] = agreement(results)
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
    if "fabric" in pk:
        fb = pk["fabric"]
        lines.append(
            f"fabric: anisotropy a = {fb['anisotropy_a']:.3f} (0 isotropic), six-fold order "
            f"psi6 = {fb['psi6_contacts']:.3f} over contacts, {fb['psi6_particles']:.3f} per "
            "particle (1 hexagonal, 0 square)"
        )
    sc = results["spring_constants"]
    lines.append(f"springs: kn = {sc['kn']:g}, ks = {sc['ks']:g}, G = {sc['G']:g}")
    if "loads_method" in results:
        lines.append(f"loads: {results['loads_method']}")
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
    if "agreement" in results:
        lines.append("")
        lines.extend(_format_agreement(results["agreement"]))
    return "\n".join(lines) + "\n"


def _format_agreement(ag: dict) -> list[str]:
    """The agreement section of :func:`format_tables`."""
    cs = ag["cases"]
    lines = [
        f"Agreement with the paper (signs of Table 2: {ag['sign_agreements']} of {ag['of']})",
        f"{'':48s}" + "".join(f"{'case ' + c:>16s}" for c in cs),
    ]

    def row(label, fn):
        lines.append(f"{label:48s}" + "".join(f"{fn(a):>16s}" for a in cs.values()))

    row("Table 1: max |applied - paper|", lambda a: f"{a['table1_max_abs_difference']:.1e}")
    for k, name in (("continuum", "continuum"), ("discrete_fit", "discrete fit")):
        row(
            f"Table 2: signs as the paper's, {name}",
            lambda a, k=k: f"{a['table2'][k]['sign_agreements']}/{a['table2'][k]['of']}",
        )
        row(
            f"Table 2: median ratio to paper, eps_ij, {name}",
            lambda a, k=k: f"{a['table2'][k]['median_ratio_eps_ij']:.2f}",
        )
    for g in (*TABLE2_GROUPS, "all"):
        row(
            f"||C - D|| / ||D||, {g} [paper]",
            lambda a, g=g: (
                f"{a['discrete_vs_continuum'][g]['jaxgran']:.2f} "
                f"[{a['discrete_vs_continuum'][g]['paper']:.2f}]"
            ),
        )
    row(
        "|C - D| / |D|, eps_yy [paper]",
        lambda a: (
            f"{a['discrete_vs_continuum']['rows']['eps_yy']['jaxgran']:.2f} "
            f"[{a['discrete_vs_continuum']['rows']['eps_yy']['paper']:.2f}]"
        ),
    )
    for k in ("u_x", "u_y", "omega_z"):
        row(f"Table 3: R {k} / paper", lambda a, k=k: f"{a['table3']['R_ratio_to_paper'][k]:.3f}")
    row("Table 3: total work / paper", lambda a: f"{a['table3']['work_total_ratio_to_paper']:.3f}")
    row(
        "Table 3: stretch share of work [paper]",
        lambda a: (
            f"{a['table3']['stretch_fraction']['jaxgran']:.3f} "
            f"[{a['table3']['stretch_fraction']['paper']:.3f}]"
        ),
    )
    pw = ag["paper_work_check"]
    label = "paper's own V {sigma}.{eps} (D) / its work"
    ratios = [pw[c]["V_sigma_eps_discrete"] / pw[c]["work_total"] for c in cs]
    lines.append(f"{label:48s}" + "".join(f"{v:>16.3f}" for v in ratios))
    return lines
