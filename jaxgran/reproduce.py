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

import functools
import json
import time
from collections.abc import Callable
from pathlib import Path
from types import MappingProxyType

import numpy as np

from . import plot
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
from .progress import LinePrinter, ProgressEvent, Reporter, reporter
from .reproduce_tables import (
    CASES,
    TABLE2_GROUPS,
    TABLE2_ROWS,
    agreement,
    format_tables,
    paper_work_check,
    table2_quantities,
)

__all__ = [
    "CASES",
    "DEFAULTS",
    "LOAD_METHODS",
    "TABLE2_GROUPS",
    "TABLE2_ROWS",
    "agreement",
    "format_tables",
    "paper_loads",
    "paper_packing",
    "paper_work_check",
    "reproduce",
    "solve_case",
    "table2_quantities",
]

LOAD_METHODS = ("least_norm", "tributary", "forces_only")
"""How the boundary loads of Table 1 are found: forces and moments, least norm
(:func:`~jaxgran.loads.loads_for_stress`) or least norm weighted by tributary length
(:func:`~jaxgran.loads.tributary_loads_for_stress`); or, as the paper describes its
loading, forces only (tributary-weighted, net force zero), whose net moment ``V (sigma_xy
- sigma_yx)`` the fixed particle nearest the centroid carries."""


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


def _steps(progress, total: int) -> Reporter:
    """The reporter of reproduce's ``total`` steps: ``progress=True`` writes the step lines
    ``[3/7]    1.2 s  case I: ...`` (:class:`jaxgran.progress.LinePrinter`, on stderr); a
    callable receives a :class:`jaxgran.progress.ProgressEvent` a step (task
    ``"reproduce"``, ``message`` the step, ``done`` of ``total``)."""
    return reporter(LinePrinter() if progress is True else progress, "reproduce", total)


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


def _packing_and_info(packing, tick, **generator) -> tuple[Packing, dict]:
    """The user's packing or the generated one (:func:`paper_packing` with ``generator``),
    and its description for ``results.json``."""
    if packing is None:
        gen = paper_packing(**generator)
        packing = gen.packing
        info = {"source": "generated", "generator": gen.describe()}
        info["box"] = np.asarray(gen.box).tolist()
        info["gap_tolerance"] = float(gen.gap_tolerance)
        info["gap_tolerance_over_radius"] = float(gen.gap_tolerance_over_radius)
        info["removed_rattlers"] = list(map(int, gen.removed_rattlers))
        tick(gen.describe())
    else:
        info = {"source": "user"}
        tick(f"packing given: {packing.num_particles} particles, {packing.num_contacts} contacts")
    info.update(packing.summary())
    info["fabric"] = fabric_measures(packing)
    return packing, info


def _results_header(packing_info: dict, springs: dict, loads: str) -> dict:
    """The start of ``results.json``: the set-up and the labels; ``"cases"`` to be filled."""
    return {
        "paper": "Chang & Liao (1990), section 4",
        "packing": packing_info,
        "spring_constants": springs,
        "loads_method": loads,
        "strain_labels": list(strain_labels(2)),
        "table2_rows": list(TABLE2_ROWS),
        "stress_labels": list(stress_labels(2)),
        "cases": {},
    }


def _table1(case_loads, sol, paper_t1: dict) -> dict:
    """Table 1 of one case: the applied stress, that of the contact forces, the paper's."""
    applied = case_loads.achieved.table()
    from_contacts = sol.stress_measures().table()
    return {
        lab: {
            "jaxgran_applied": applied[lab],
            "jaxgran_from_contact_forces": from_contacts[lab],
            "paper": paper_t1[lab],
        }
        for lab in stress_labels(2)
    }


def _table2(fit, cont, paper_t2: dict, case: str) -> dict:
    """Table 2 of one case (strains x 1e-4): continuum and discrete fit beside the paper's."""
    eps_d = table2_quantities(fit.strain) * 1e4
    eps_c = table2_quantities(cont.strain) * 1e4
    vec_d = np.asarray(fit.strain) * 1e4
    vec_c = np.asarray(cont.strain) * 1e4
    return {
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
    }


def _table3(fit, sol, paper_t3: dict, case: str) -> dict:
    """Table 3 of one case: goodness of fit R and the work, beside the paper's."""
    R = {k: float(v) for k, v in fit.goodness_of_fit.items()}
    ws, wr = float(sol.energy_stretch), float(sol.energy_rotation)
    work = paper_t3["work_lb_in"][f"case_{case}"]
    return {
        "goodness_of_fit_R": {
            k: {"jaxgran": R[k], "paper": paper_t3["goodness_of_fit_R"][f"case_{case}"][i]}
            for i, k in enumerate(("u_x", "u_y", "omega_z"))
        },
        "work": {
            "stretch_springs": {"jaxgran": ws, "paper": work[0]},
            "rotation_springs": {"jaxgran": wr, "paper": work[1]},
            "total": {"jaxgran": ws + wr, "paper": work[2]},
            "external_work": {"jaxgran": float(sol.external_work)},
            "stretch_fraction": {"jaxgran": ws / (ws + wr)},
        },
    }


def _run_case(packing: Packing, law, case: str, loads: str, tables: dict, tick):
    """One loading case solved and tabulated: ``(results entry, (discrete solution,
    continuum u and omega relative to the reference particle), seconds)``."""
    t = time.perf_counter()
    table1 = tables["table1_applied_stress"]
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
    elapsed = time.perf_counter() - t
    u_d = np.asarray(sol.u)
    entry = {
        "table1_applied_stress": _table1(case_loads, sol, paper_t1),
        "table2_strains_times_1e-4": _table2(fit, cont, tables["table2_strains_times_1e-4"], case),
        "table3": _table3(fit, sol, tables["table3"], case),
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
                np.linalg.norm(np.asarray(u_c) - u_d) / max(np.linalg.norm(u_d), 1e-300)
            ),
        },
    }
    return entry, (sol, u_c, w_c), elapsed


def _make_figures(packing: Packing, solutions: dict, ext: str, units) -> dict:
    """Figures 2, 3, 5, 6, 7 by file name."""
    (sol1, u1, _), (sol2, u2, w2) = solutions["I"], solutions["II"]
    return {
        f"figure2_packing.{ext}": plot.plot_packing(packing, units=units),
        f"figure3_contact_normals.{ext}": plot.plot_normal_rose(packing),
        f"figure5_displacements_case_I.{ext}": plot.plot_displacement_fields(
            packing, sol1.u, u1, title="Loading case I", units=units
        ),
        f"figure6_displacements_case_II.{ext}": plot.plot_displacement_fields(
            packing, sol2.u, u2, title="Loading case II", units=units
        ),
        f"figure7_rotations_case_II.{ext}": plot.plot_rotation_fields(
            packing, sol2.omega, w2, title="Loading case II", units=units
        ),
    }


def _write_outputs(out: Path, results: dict, figs: dict, *, overwrite, dpi, fmt, tick, t0):
    """Figures, ``tables.txt`` and ``results.json``, staged next to ``out`` and the folder
    swapped in at the end: complete or absent, never new figures beside old results
    (:func:`jaxgran.io.atomic.staged_folder`). The figures are closed whatever happens."""
    last = ("tables.txt", "results.json")
    try:
        with staged_folder(out, overwrite=overwrite, owned=_is_output, last=last) as stage:
            for name, fig in figs.items():
                plot.save_figure(fig, stage / name, overwrite=True, dpi=dpi, format=fmt)
            if figs:
                results["timings_s"]["figures"] = time.perf_counter() - t0
                tick(f"figures: {', '.join(sorted(figs))}")
            text = format_tables(results)
            atomic_write(stage / "tables.txt", text, overwrite=True)
            atomic_write(stage / "results.json", json.dumps(results, indent=2), overwrite=True)
    finally:  # also those a failed write left unsaved
        if figs:
            plot.close_figures(figs.values())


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
    progress: bool | None | Callable[[ProgressEvent], object] = False,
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
    (:data:`LOAD_METHODS`). ``progress``: False or None (default, silent), True (a line a
    step on stderr, what ``jaxgran reproduce`` shows on a terminal) or a callable receiving
    a :class:`jaxgran.progress.ProgressEvent` a step (``message``: the step's description).

    The folder is checked before the work (:func:`jaxgran.io.atomic.check_output_folder`);
    the files are staged beside it and swapped in at the end
    (:func:`jaxgran.io.atomic.staged_folder`), so a failure or a kill leaves the folder as it
    was, and files in it that ``reproduce`` does not write are kept."""
    if loads not in LOAD_METHODS:
        raise OptionError(f"loads must be one of {sorted(LOAD_METHODS)}, got {loads!r}")
    out = Path(out)
    _check_inputs(packing, seed)
    if figures:
        figure_format = plot.figure_path(out, "figure", figure_format).suffix[1:]
    # before the work: a usable folder, and no earlier results replaced without `overwrite`
    check_output_folder(out, overwrite=overwrite)
    steps = _steps(progress, 7 if figures else 6)
    tick = functools.partial(steps.advance, 1)
    tables = paper_tables()
    timings: dict[str, float] = {}
    t = time.perf_counter()
    packing, packing_info = _packing_and_info(
        packing, tick, n_particles=n_particles, radius=radius, seed=seed,
        polydispersity=polydispersity, size_ratio=size_ratio, gap_tolerance=gap_tolerance,
    )  # fmt: skip
    timings["packing"] = time.perf_counter() - t

    law = LinearContactLaw(kn, ks, G)
    results = _results_header(packing_info, {"kn": kn, "ks": ks, "G": G}, loads)
    solutions = {}
    for case in CASES:
        entry, solutions[case], timings[f"case_{case}"] = _run_case(
            packing, law, case, loads, tables, tick
        )
        results["cases"][case] = entry

    results["agreement"] = agreement(results)
    results["timings_s"] = timings
    t = time.perf_counter()
    figs = _make_figures(packing, solutions, figure_format, units) if figures else {}
    if figures:
        results["figures"] = sorted(figs)
    _write_outputs(
        out, results, figs, overwrite=overwrite, dpi=dpi, fmt=figure_format, tick=tick, t0=t
    )
    tick(f"wrote {out / 'results.json'} and {out / 'tables.txt'}")
    steps.close()
    return results
