"""Exact homogenized stiffness of a 1e5-disk periodic packing: assembly and solve timed apart.

Geometry: a jittered periodic hexagonal lattice (``jaxgran.periodic.jittered_hexagonal``),
224 x 224 rectangular units of two disks of radius 0.5 (100 352 disks), each center moved
by up to 0.02 diameters, contacts for gaps up to 0.04 diameters (the six lattice neighbours:
301 056 contacts, about 3 a particle). It is a stand-in with the size and sparsity of a dense
random packing, not a jammed one. Law: kn = 1, ks = 0.3, G = 0.1.

For ``rotations="free"`` (3 unknowns a disk) and ``"held"`` (2 a disk), the first call (JIT
compilation of the per-contact Hessian blocks included) is reported apart from the median
of the repeats:

* ``assembly``: the law's tangent (``jaxgran.operators.tangent``), the per-contact blocks
  over ``[q_a, q_b, vec E]`` (``jaxgran.operators.cell_blocks``), the sparse K scatter
  (``jaxgran.discrete.assembly.assemble`` into the cell's CSR pattern, cached by content
  after the first call) and dense Xi (``d^2`` columns), and the reduction (dropped dofs,
  pinned translation);
* ``order``: a fill-reducing order of the particle blocks (minimum degree on the contact
  graph, expanded to the dofs);
* ``factor`` and ``solve``: the discrete method's direct solver
  (``jaxgran.discrete.solvers.DirectSolver``: SuperLU, symmetric mode, that order) and its
  solve for the d^2 = 4 right-hand sides.

Every run records its wall time and its CPU time (``time.process_time``: all threads of the
process; on a shared machine the CPU time is the steadier measure of the work done).

``--baseline DIR`` (a checkout of other code, e.g. ``git worktree add /tmp/old d3d84d3``)
runs the same cases in fresh processes, alternating this tree and ``DIR`` (``PYTHONPATH``
set to each in turn) for ``--rounds`` rounds, and reports the medians of the repeats of
both and their ratios (``"interleaved"`` in the JSON).

Usage::

    python benchmarks/homogenize.py                   # 224 x 224 units (100 352 disks)
    python benchmarks/homogenize.py --units 50 --repeats 2
    python benchmarks/homogenize.py --rotations held --baseline /tmp/old --rounds 3

Writes ``benchmarks/results/homogenize.json`` and prints a table.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np
import scipy

from jaxgran.homogenize import effective_stiffness, moduli
from jaxgran.law import LinearContactLaw
from jaxgran.periodic import jittered_hexagonal

RESULTS = Path(__file__).resolve().parent / "results" / "homogenize.json"


def run(units: int, repeats: int, rotations=("free", "held"), keep_runs=False) -> dict:
    t0 = time.perf_counter()
    packing = jittered_hexagonal(units, units, jitter=0.02, gap_tolerance=0.04, seed=0)
    geometry_s = time.perf_counter() - t0
    law = LinearContactLaw(1.0, 0.3, 0.1)
    out = {
        "particles": packing.num_particles,
        "contacts": packing.num_contacts,
        "geometry_s": geometry_s,
        "cases": {},
    }
    for rot in rotations:
        runs = []
        for _ in range(repeats + 1):
            t, tc = time.perf_counter(), time.process_time()
            e = effective_stiffness(packing, law, rotations=rot)
            total, cpu = time.perf_counter() - t, time.process_time() - tc
            s = e.stats
            runs.append(
                {
                    "assembly_s": s["assembly_s"] + s["reduce_s"],
                    "order_s": s["order_s"],
                    "factor_s": s["factor_s"],
                    "solve_s": s["solve_s"],
                    "total_s": total,
                    "cpu_s": cpu,
                }
            )
        first, rest = runs[0], runs[1:]
        m, ma = e.moduli(), moduli(e.affine)
        out["cases"][rot] = {
            "ndof": s["ndof"],
            "nnz_K": s["nnz"],
            "nnz_LU": s["nnz_lu"],
            "residual": s["residual"],
            "first_call": first,
            "median": {k: statistics.median(r[k] for r in rest) for k in first},
            "repeats": len(rest),
            **({"runs": rest} if keep_runs else {}),
            "bulk": m.bulk,
            "shear": m.shear,
            "bulk_affine": ma.bulk,
            "shear_affine": ma.shear,
        }
    return out


def _child(tree: Path, args, rotations) -> dict:
    """One run of this script in a fresh process with ``tree`` first on ``PYTHONPATH``."""
    cmd = [sys.executable, __file__, "--child", "--units", str(args.units)]
    cmd += ["--repeats", str(args.repeats), "--rotations", ",".join(rotations)]
    env = {**os.environ, "PYTHONPATH": str(tree)}
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
    return json.loads(res.stdout)


def interleaved(args, rotations) -> dict:
    """This tree and ``args.baseline`` alternately, ``args.rounds`` rounds: every repeat of
    every round pooled, medians and the ratio this / baseline per quantity."""
    here = Path(__file__).resolve().parents[1]
    trees = {"this": here, "baseline": Path(args.baseline).resolve()}
    pooled = {t: {rot: {"first": [], "repeats": []} for rot in rotations} for t in trees}
    for _ in range(args.rounds):
        for tag, tree in trees.items():
            res = _child(tree, args, rotations)
            for rot in rotations:
                pooled[tag][rot]["first"].append(res["cases"][rot]["first_call"])
                pooled[tag][rot]["repeats"] += res["cases"][rot]["runs"]
    out = {"baseline": str(trees["baseline"]), "rounds": args.rounds, "cases": {}}
    for rot in rotations:
        case = {}
        for tag in trees:
            reps, firsts = pooled[tag][rot]["repeats"], pooled[tag][rot]["first"]
            case[tag] = {
                "median": {k: statistics.median(r[k] for r in reps) for k in reps[0]},
                "first_call_median": {
                    k: statistics.median(r[k] for r in firsts) for k in firsts[0]
                },
                "totals": [r["total_s"] for r in reps],
                "cpu": [r["cpu_s"] for r in reps],
            }
        case["ratio_median"] = {
            k: case["this"]["median"][k] / case["baseline"]["median"][k]
            for k in case["this"]["median"]
        }
        out["cases"][rot] = case
    return out


def _print_interleaved(res: dict) -> None:
    print(f"interleaved with {res['baseline']}, {res['rounds']} rounds (medians of the repeats)")
    cols = ("assembly", "order", "factor", "solve", "total", "cpu")
    print(f"{'rotations':10s}{'code':>10s}" + "".join(f"{c:>10s}" for c in cols))
    for rot, c in res["cases"].items():
        for tag in ("baseline", "this", "ratio_median"):
            r = c[tag] if tag == "ratio_median" else c[tag]["median"]
            unit = "" if tag == "ratio_median" else "s"
            lab = {"ratio_median": "ratio"}.get(tag, tag)
            print(
                f"{rot:10s}{lab:>10s}" + "".join(f"{r[k + '_s']:>9.2f}{unit or ' '}" for k in cols)
            )


def main(argv=None) -> int:
    from jaxgran.runtime import configure_xla_cpu

    configure_xla_cpu()  # jaxlib's CPU hang (jaxgran.runtime): before the first computation
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--units", type=int, default=224, help="rectangular units a side (2 disks each)"
    )
    ap.add_argument("--repeats", type=int, default=3, help="timed repeats after the first call")
    ap.add_argument("--out", default=str(RESULTS), help="JSON output path")
    ap.add_argument("--rotations", default="free,held", help="cases: free, held or both")
    ap.add_argument("--baseline", help="a checkout to time beside this one (interleaved)")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds (--baseline)")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    rotations = tuple(args.rotations.split(","))
    if args.child:  # one process of an interleaved comparison: JSON on stdout
        res = run(args.units, args.repeats, rotations, keep_runs=True)
        print(json.dumps(res))
        return 0
    load_before = os.getloadavg()
    res = run(args.units, args.repeats, rotations)
    if args.baseline:
        res["interleaved"] = interleaved(args, rotations)
    res["platform"] = {
        "load_average_1min_before_after": [load_before[0], os.getloadavg()[0]],
        "python": platform.python_version(),
        "jax": jax.__version__,
        "scipy": scipy.__version__,
        "numpy": np.__version__,
        "cpus": os.cpu_count(),
        "machine": platform.machine(),
        "processor": platform.processor() or platform.machine(),
    }
    path = Path(args.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(res, indent=2))
    print(
        f"periodic jittered hexagonal packing: {res['particles']} disks, {res['contacts']} "
        f"contacts (geometry and contact detection {res['geometry_s']:.2f} s)"
    )
    cols = ("assembly", "order", "factor", "solve", "total", "cpu")
    hdr = f"{'rotations':10s}{'unknowns':>10s}{'':>7s}" + "".join(f"{c:>10s}" for c in cols)
    print(hdr)
    for rot, c in res["cases"].items():
        for tag in ("first_call", "median"):
            r = c[tag]
            lab = "first" if tag == "first_call" else f"med{c['repeats']}"
            print(
                f"{rot:10s}{c['ndof']:>10d}{lab:>7s}"
                + "".join(f"{r[c + '_s']:>9.2f}s" for c in cols)
            )
        print(
            f"{'':10s}K nnz {c['nnz_K']:,}, LU nnz {c['nnz_LU']:,}, residual {c['residual']:.1e}, "
            f"bulk {c['bulk']:.5f}, shear {c['shear']:.5f}"
        )
    if "interleaved" in res:
        _print_interleaved(res["interleaved"])
    print(
        "load average (1 min) before/after: "
        + "/".join(f"{v:.1f}" for v in res["platform"]["load_average_1min_before_after"])
        + f" on {res['platform']['cpus']} CPUs"
    )
    print(f"written {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
