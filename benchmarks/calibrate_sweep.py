"""Benchmark: a 1000-point sweep of [C] against a Python loop, and the calibration routes.

On the reproduce example's packing (``random_disks(276, 0.25, target_coordination=5.03,
seed=0)``: 275 disks after one rattler, 692 contacts):

1. **Sweep.** [C] at 1000 points (kn = 1000, 25 values of ks/kn x 40 values of G), by
   :func:`jaxgran.sweep.sweep_constitutive` (one ``jit(vmap)``, sharded when there are several
   devices) against a Python loop over the same points of (i) the same single-point model,
   jitted once (``ConstitutiveModel``), and (ii) the public
   :func:`jaxgran.continuum.constitutive_matrix` (its own jit). Medians of repeats after a
   warm-up; compile time reported apart.
2. **Calibration** of kn, ks, G (truth 700, 230, 35) by each route: (a) strains of Table 1's
   cases I and II (continuum forward model); (b) displacements and rotations of all
   particles under the loads of Table 1 (discrete forward model, dense Cholesky inside
   ``custom_linear_solve``), and of every fourth particle with 1% noise in a free frame;
   (c) two macroscopic stress-strain pairs. First call (with compilation) and the median of
   warm repeats; the relative error of the estimates.
3. **Refinement** (the LM phase), on the test problem of tests/test_calibrate.py (40 disks;
   strains of three stresses, motions under two loads; clean and with 1% noise), from the
   same start (the scaled initial guess moved by factors e^0.3, e^-0.4, e^0.5): the in-house
   Levenberg-Marquardt of :mod:`jaxgran.calibrate.phases` against
   ``scipy.optimize.least_squares(method="lm")`` on the same compiled residual and Jacobian,
   and ``optimistix.LevenbergMarquardt`` (jitted whole, if optimistix is installed):
   iterations, warm time (median), first-call time, the relative error and the objective.

Run: ``python benchmarks/calibrate_sweep.py [--quick] [--refinement-only]``; prints a table
and writes ``benchmarks/results/calibrate_sweep.json`` (``calibrate_refinement.json`` with
``--refinement-only``). The machine's load average is recorded: the
timings assume the cores are ours.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import statistics
import time
from pathlib import Path

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

from jaxgran import LinearContactLaw, sweep  # noqa: E402
from jaxgran.calibrate import ConstitutiveModel, calibrate, perturb, synthetic_cases  # noqa: E402
from jaxgran.io.atomic import atomic_write  # noqa: E402
from jaxgran.loads import loads_for_stress, stress_from_table  # noqa: E402
from jaxgran.packings import random_disks  # noqa: E402
from jaxgran.paper import paper_tables  # noqa: E402

OUT = Path(__file__).resolve().parent / "results" / "calibrate_sweep.json"
TRUE = {"kn": 700.0, "ks": 230.0, "G": 35.0}


def timed(fn, repeats: int) -> tuple[float, list[float]]:
    """(first call, [warm calls]) in seconds."""
    t = time.perf_counter()
    fn()
    first = time.perf_counter() - t
    warm = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        warm.append(time.perf_counter() - t)
    return first, warm


def bench_sweep(packing, n_ratio: int, n_G: int, repeats: int, loop_repeats: int) -> dict:
    grid = sweep.law_grid(
        kn=1000.0, ks_over_kn=np.linspace(0.02, 1.0, n_ratio), G=np.geomspace(1.0, 1000.0, n_G)
    )
    B = len(grid)
    first, warm = timed(lambda: sweep.sweep_constitutive(packing, grid), repeats)
    C_sweep, stats = sweep.sweep_constitutive(packing, grid, with_stats=True)
    info = dataclasses.asdict(stats)
    pts = grid.points
    laws = [LinearContactLaw(pts["kn"][b], pts["ks"][b], pts["G"][b]) for b in range(B)]

    model = ConstitutiveModel(packing)
    one = jax.jit(model.__call__)

    def loop_model():
        return [one(law).block_until_ready() for law in laws]

    lfirst, lwarm = timed(loop_model, loop_repeats)
    C_loop = np.stack([np.asarray(c) for c in loop_model()])

    from jaxgran.continuum import constitutive_matrix

    def loop_public():
        return [np.asarray(constitutive_matrix(packing, law)) for law in laws]

    pfirst, pwarm = timed(loop_public, max(1, loop_repeats - 1))
    C_pub = np.stack(loop_public())
    scale = np.abs(C_loop).max()
    return {
        "points": B,
        "grid": list(grid.shape),
        "vmapped_first_call_s": first,
        "vmapped_median_s": statistics.median(warm),
        "vmapped_runs_s": warm,
        "loop_jitted_model_first_s": lfirst,
        "loop_jitted_model_median_s": statistics.median(lwarm),
        "loop_public_constitutive_matrix_first_s": pfirst,
        "loop_public_constitutive_matrix_median_s": statistics.median(pwarm),
        "ratio_loop_jitted_over_vmapped": statistics.median(lwarm) / statistics.median(warm),
        "ratio_loop_public_over_vmapped": statistics.median(pwarm) / statistics.median(warm),
        "max_rel_diff_vmapped_vs_loop": float(np.abs(C_sweep - C_loop).max() / scale),
        "max_rel_diff_vmapped_vs_public": float(np.abs(C_sweep - C_pub).max() / scale),
        "sharding": info,
    }


def bench_calibration(packing, repeats: int) -> dict:
    law = LinearContactLaw(TRUE["kn"], TRUE["ks"], TRUE["G"])
    t1 = paper_tables()["table1_applied_stress"]
    loads = []
    for c in ("I", "II"):
        target = stress_from_table(dict(zip(t1["rows"], t1[f"case_{c}"], strict=True)), 2)
        ld = loads_for_stress(packing, target, moments=True)
        loads.append((np.asarray(ld.forces), np.asarray(ld.moments)))
        loads[-1] = loads[-1] + (np.asarray(ld.achieved.conjugate_vector()),)
    stresses = [s for _, _, s in loads]
    rng = np.random.default_rng(0)
    N = packing.num_particles
    routes = {
        "a_strains_cases_I_II": synthetic_cases(packing, law, stresses=stresses),
        "b_displacements_all_particles": synthetic_cases(
            packing, law, loads=[(f, m) for f, m, _ in loads]
        ),
        "b_markers_every_4th_1pct_noise_free_frame": perturb(
            synthetic_cases(
                packing,
                law,
                loads=[(f, m) for f, m, _ in loads],
                observed=np.arange(0, N, 4),
                frame="free",
            ),
            0.01,
            seed=0,
        ),
        "c_stress_strain_pairs": synthetic_cases(
            packing, law, strains=[1e-3 * rng.standard_normal(12) for _ in range(2)]
        ),
    }
    out = {}
    for name, cases in routes.items():
        res = {}

        def run(cases=cases, res=res):
            res["r"] = calibrate(packing, cases)

        first, warm = timed(run, repeats)
        r = res["r"]
        out[name] = {
            "first_call_s": first,
            "median_s": statistics.median(warm),
            "runs_s": warm,
            "estimates": r.estimates,
            "max_rel_error": max(abs(r.estimates[k] / v - 1) for k, v in TRUE.items()),
            "relative_standard_errors": dict(
                zip(r.parameter_names, map(float, r.relative_standard_errors), strict=True)
            ),
            "steps": len(r.loss_history),
            "phases": r.phases,
            "message": r.message,
            "poorly_determined": list(r.poorly_determined),
        }
    return out


def _refinement_problems():
    p = random_disks(40, 0.5, target_coordination=4.8, seed=3).packing
    law = LinearContactLaw(TRUE["kn"], TRUE["ks"], TRUE["G"])
    rng = np.random.default_rng(7)
    stresses = [rng.standard_normal(12) for _ in range(3)]
    rng = np.random.default_rng(8)
    loads = []
    for _ in range(2):
        f = rng.standard_normal((p.num_particles, 2))
        loads.append((f - f.mean(0), 0.2 * rng.standard_normal((p.num_particles, 1))))
    strains = synthetic_cases(p, law, stresses=stresses)
    motions = synthetic_cases(p, law, loads=loads)
    return p, {
        "strain, clean": strains,
        "strain, 1% noise": perturb(strains, 0.01, seed=1),
        "displacement, clean": motions,
        "displacement, 1% noise": perturb(motions, 0.01, seed=1),
    }


def _silent(*args, **kwargs):
    return None


def bench_refinement(repeats: int) -> dict:
    """In-house LM vs scipy.optimize.least_squares vs optimistix (section 3)."""
    import scipy.optimize as so

    from jaxgran.calibrate.api import _evaluator_for, _start
    from jaxgran.calibrate.config import Priors
    from jaxgran.calibrate.parameters import make_spec
    from jaxgran.calibrate.phases import levenberg_marquardt
    from jaxgran.calibrate.problem import Problem

    try:
        import optimistix as optx
    except ImportError:
        optx = None
    p, problems = _refinement_problems()
    truth = np.array([TRUE["kn"], TRUE["ks"], TRUE["G"]])
    out = {}
    for name, cases in problems.items():
        spec = make_spec(("kn", "ks", "G"), None, None, 2, p.num_contacts)
        prob = Problem(p, cases, fixed="centroid", solver="auto")
        ev = _evaluator_for(prob, spec, Priors())
        th0 = _start(prob, spec, ev, None) + np.array([0.3, -0.4, 0.5])

        def cost(th, ev=ev):
            r = ev.residual(th)
            return 0.5 * float(r @ r)

        def err(th):
            return float(np.max(np.abs(np.exp(np.asarray(th)) / truth - 1)))

        row = {}
        res = {}

        def inhouse(ev=ev, th0=th0, res=res):
            res["lm"] = levenberg_marquardt(
                ev, th0, max_iter=60, xtol=1e-12, printer=_silent, history=[]
            )

        first, warm = timed(inhouse, repeats)
        th, _, it, _ = res["lm"]
        row["in_house_lm"] = dict(
            iterations=it,
            first_s=first,
            median_s=statistics.median(warm),
            error=err(th),
            objective=cost(th),
        )

        def scipy_lm(ev=ev, th0=th0, res=res):
            res["sp"] = so.least_squares(
                ev.residual,
                th0,
                jac=lambda x: ev.full(x)[1],
                method="lm",
                xtol=1e-15,
                ftol=1e-15,
                gtol=1e-15,
                x_scale="jac",
            )

        first, warm = timed(scipy_lm, repeats)
        sol = res["sp"]
        row["scipy_least_squares_lm"] = dict(
            iterations=int(sol.njev),
            function_evaluations=int(sol.nfev),
            first_s=first,
            median_s=statistics.median(warm),
            error=err(sol.x),
            objective=cost(sol.x),
        )
        if optx is not None:
            solver = optx.LevenbergMarquardt(rtol=1e-12, atol=1e-14)

            def resid(y, data, ev=ev):
                return ev._evaluate(y, data)[0]

            @jax.jit
            def run_ox(y0, data, resid=resid, solver=solver):
                o = optx.least_squares(resid, solver, y0, args=data, max_steps=200, throw=False)
                return o.value, o.stats["num_steps"]

            def ox(th0=th0, ev=ev, res=res, run_ox=run_ox):
                res["ox"] = jax.block_until_ready(run_ox(jax.numpy.asarray(th0), ev.data))

            first, warm = timed(ox, repeats)
            y, steps = res["ox"]
            row["optimistix_lm"] = dict(
                iterations=int(steps),
                first_s=first,
                median_s=statistics.median(warm),
                error=err(y),
                objective=cost(np.asarray(y)),
            )
        out[name] = row
    return out


def print_refinement(ref: dict) -> None:
    print("\nrefinement (LM phase) on the test problem, same start")
    print(
        f"{'problem':24s}{'method':26s}{'iter':>6s}{'first (s)':>11s}{'median (s)':>12s}"
        f"{'rel err':>10s}{'objective':>12s}"
    )
    for name, row in ref.items():
        for meth, r in row.items():
            print(
                f"{name:24s}{meth:26s}{r['iterations']:6d}{r['first_s']:11.3f}"
                f"{r['median_s']:12.4f}{r['error']:10.1e}{r['objective']:12.4e}"
            )


def main() -> None:
    from jaxgran.runtime import configure_xla_cpu

    configure_xla_cpu()  # jaxlib's CPU hang (jaxgran.runtime): before the first computation
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repeats")
    ap.add_argument("--refinement-only", action="store_true", help="only section 3")
    args = ap.parse_args()
    repeats = 2 if args.quick else 5
    if args.refinement_only:
        ref = bench_refinement(repeats)
        print_refinement(ref)
        path = OUT.with_name("calibrate_refinement.json")
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write(path, json.dumps({"refinement": ref}, indent=2, default=float), overwrite=True)
        print(f"\nwrote {path}")
        return
    gen = random_disks(276, 0.25, target_coordination=5.03, seed=0)
    packing = gen.packing
    results = {
        "machine": {
            "platform": platform.platform(),
            "cpu_count": os.cpu_count(),
            "load_average_before": os.getloadavg(),
            "jax": jax.__version__,
            "devices": [str(d) for d in jax.devices()],
        },
        "packing": {"particles": packing.num_particles, "contacts": packing.num_contacts},
    }
    results["sweep"] = bench_sweep(packing, 25, 40, repeats, 2 if args.quick else 3)
    results["calibration"] = bench_calibration(packing, 1 if args.quick else 3)
    results["refinement"] = bench_refinement(repeats)
    results["machine"]["load_average_after"] = os.getloadavg()

    s = results["sweep"]
    print(
        f"packing: {packing.num_particles} disks, {packing.num_contacts} contacts; devices {jax.device_count()}"
    )
    print(f"\n[C] sweep over {s['points']} points {tuple(s['grid'])}")
    print(f"{'':44s}{'first call (s)':>16s}{'median (s)':>12s}{'per point (ms)':>16s}")
    rows = [
        ("vmapped sweep_constitutive", s["vmapped_first_call_s"], s["vmapped_median_s"]),
        (
            "loop: jitted ConstitutiveModel",
            s["loop_jitted_model_first_s"],
            s["loop_jitted_model_median_s"],
        ),
        (
            "loop: continuum.constitutive_matrix",
            s["loop_public_constitutive_matrix_first_s"],
            s["loop_public_constitutive_matrix_median_s"],
        ),
    ]
    for lab, f, m in rows:
        print(f"{lab:44s}{f:16.3f}{m:12.4f}{1e3 * m / s['points']:16.4f}")
    print(
        f"ratio loop / vmapped: {s['ratio_loop_jitted_over_vmapped']:.1f} (jitted model), "
        f"{s['ratio_loop_public_over_vmapped']:.1f} (public function); max rel. diff "
        f"{s['max_rel_diff_vmapped_vs_loop']:.1e}"
    )
    print("\ncalibration of kn, ks, G (truth 700, 230, 35)")
    print(f"{'route':48s}{'first (s)':>10s}{'median (s)':>12s}{'max rel err':>13s}{'steps':>7s}")
    for name, r in results["calibration"].items():
        print(
            f"{name:48s}{r['first_call_s']:10.2f}{r['median_s']:12.3f}{r['max_rel_error']:13.1e}{r['steps']:7d}"
        )
    print_refinement(results["refinement"])
    OUT.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(results, indent=2, default=float)
    atomic_write(OUT, text, overwrite=True)
    print(f"\nwrote {OUT}")


if __name__ == "__main__":
    main()
