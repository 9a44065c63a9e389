"""Many solves for the price of one (issue 15, item 2): the reuse handle
:func:`jaxgran.discrete.prepared.prepare` on a 1e5-disk packing.

For each route (``direct``: SuperLU with nested dissection, what ``"auto"`` picks at 1e5
disks; ``amg``), in one process, after a warm-up run that compiles the JAX kernels:

* ``first``: ``prepare(packing, law)`` + one ``solve`` (what one ``solve_discrete`` does),
  and ``solve_discrete`` itself in the same run as the baseline;
* ``loads``: later ``solve`` s with new random self-equilibrated loads (median of 3);
* ``springs``: ``update(new_law)`` + ``solve`` of the first loads for new spring magnitudes
  (median of 3 laws: per-contact kn within +-20 %, ks and G scaled; spread < 4: the old
  factor, or the old AMG hierarchy, stays as CG's preconditioner, and CG starts from the last
  solution), ``springs_cold`` the same from a zero start, and ``springs_refactor`` with
  ``refactor=True`` (a new SuperLU factor; AMG: the aggregates kept, P re-smoothed);

each checked against a fresh ``solve_discrete`` (largest dof difference relative to the
largest dof). Targets: loads <= 20 % and springs <= 50 % of first.

Usage::

    OPENBLAS_NUM_THREADS=1 python benchmarks/reuse.py   # 1e5 disks, direct and amg
    (one BLAS thread: pyamg's dense coarse-level pinv is pathologically slow with two
    threads on a loaded machine; benchmarks/README.md)
    python benchmarks/reuse.py --n 1e4 --routes direct

Writes ``benchmarks/results/reuse.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
import warnings
from pathlib import Path

import numpy as np

from jaxgran.discrete import solve_discrete
from jaxgran.discrete.prepared import prepare
from jaxgran.law import LinearContactLaw
from jaxgran.packings.large import large_random_disks, large_random_spheres

RESULTS = Path(__file__).resolve().parent / "results"
TOL = 1e-8


def _loads(p, rng):
    f = rng.standard_normal((p.num_particles, p.dim))
    return f - f.mean(axis=0)


def _err(sol, ref) -> float:
    return float(np.abs(sol.q - ref.q).max() / np.abs(ref.q).max())


def _timed(fn):
    t = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t


def run_route(p, route: str, reps: int) -> dict:
    law = LinearContactLaw(kn=1.0, ks=0.5, G=0.05)
    rng = np.random.default_rng(0)
    f0 = _loads(p, rng)
    # warm-up: JIT compilation of the blocks, the post-processing and the contact
    # stiffnesses of scalar and per-contact laws (both update paths)
    warm = prepare(p, law, solver=route, tol=TOL)
    warm.solve(f0)
    kn = np.full(p.num_contacts, 1.1)
    warm.update(LinearContactLaw(kn=kn, ks=0.5, G=0.05), refactor=False).solve(f0)
    del warm
    base, t_base = _timed(lambda: solve_discrete(p, law, forces=f0, solver=route, tol=TOL))
    prep, t_prep = _timed(lambda: prepare(p, law, solver=route, tol=TOL))
    sol, t_sol = _timed(lambda: prep.solve(f0))
    first = t_prep + t_sol
    out = {
        "route": route,
        "solve_discrete_s": t_base,
        "first_s": first,
        "prepare_s": t_prep,
        "prepare_phases_s": prep.phases,
        "first_solve_s": t_sol,
        "first_err_vs_solve_discrete": _err(sol, base),
    }
    loads, errs = [], []
    for _ in range(reps):
        f = _loads(p, rng)
        s, t = _timed(lambda f=f: prep.solve(f))
        loads.append(t)
        if not errs:  # one check against a fresh solve (each costs a factorization)
            errs.append(_err(s, solve_discrete(p, law, forces=f, solver="direct")))
    out |= {"loads_s": loads, "loads_median_s": float(np.median(loads)), "loads_err": errs}
    M = p.num_contacts
    prep.solve(f0)  # the springs-only updates solve the first loads again (a calibration)
    variants = (
        ("springs", "auto", True),
        ("springs_cold", "auto", False),
        ("springs_refactor", True, False),
    )
    for key, refactor, warm in variants:
        times, errs, info = [], [], []
        for i in range(reps):
            kn = rng.uniform(0.8, 1.2, M) * (1.0 + 0.1 * i)
            new = LinearContactLaw(kn=kn, ks=0.5 * (0.9 + 0.1 * i), G=0.05 * (1.1 + 0.1 * i))
            run = lambda new=new, r=refactor, w=warm: _update_solve(prep, new, f0, r, w)  # noqa: E731
            (up, s), t = _timed(run)
            times.append(t)
            if not errs:
                errs.append(_err(s, solve_discrete(p, new, forces=f0, solver="direct")))
            info.append(
                {
                    "reused": up.reused,
                    "spread": up.spread,
                    "iterations": s.stats.iterations,
                    "phases_s": dict(s.stats.phases),
                }
            )
        out |= {
            f"{key}_s": times,
            f"{key}_median_s": float(np.median(times)),
            f"{key}_err": errs,
            f"{key}_info": info,
            f"{key}_ratio": float(np.median(times)) / first,
            f"{key}_iterations": [x["iterations"] for x in info],
        }
    out["loads_ratio"] = out["loads_median_s"] / first
    return out


def _update_solve(prep, law, f, refactor, warm: bool):
    """update + solve; ``warm=False`` drops the last solution, so the iterations start
    from zero (what the springs-only solve cost before the warm start)."""
    up = prep.update(law, refactor=refactor)
    if not warm:
        up._last = None  # private: what the handle keeps of the last solve
    return up, up.solve(f)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=float, default=1e5)
    ap.add_argument("--dim", type=int, default=2)
    ap.add_argument("--routes", default="direct,amg")
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--out", default=str(RESULTS / "reuse.json"))
    a = ap.parse_args(argv)
    warnings.simplefilter("ignore")
    make = large_random_disks if a.dim == 2 else large_random_spheres
    p = make(int(a.n), seed=0)
    rows = []
    print(
        f"{a.dim}D, {p.num_particles} particles, {p.num_contacts} contacts, load "
        f"{os.getloadavg()[0]:.1f}"
    )
    print(
        "| route | solve_discrete s | first s | loads s (ratio) | springs s (ratio) | "
        "springs, cold start s (ratio) | springs, refactor s (ratio) | max err |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for route in a.routes.split(","):
        r = run_route(p, route, a.reps)
        rows.append(r)
        err = max(r["loads_err"] + r["springs_err"] + r["springs_cold_err"])
        err = max(err, *r["springs_refactor_err"])
        cells = [
            f"{r[k + '_median_s']:.2f} ({r[k + '_ratio']:.2f})"
            for k in ("loads", "springs", "springs_cold", "springs_refactor")
        ]
        print(
            f"| {route} | {r['solve_discrete_s']:.2f} | {r['first_s']:.2f} | "
            + " | ".join(cells)
            + f" | {err:.1e} |",
            flush=True,
        )
        its = {k: r[k + "_iterations"] for k in ("springs", "springs_cold", "springs_refactor")}
        print(f"  {route} CG iterations: {its}", flush=True)
    meta = {
        "machine": platform.platform(),
        "cpus": os.cpu_count(),
        "loadavg_end": os.getloadavg(),
        "dim": a.dim,
        "particles": p.num_particles,
        "contacts": p.num_contacts,
        "tol": TOL,
    }
    RESULTS.mkdir(exist_ok=True)
    tmp = Path(a.out).with_suffix(".tmp")
    tmp.write_text(json.dumps({"meta": meta, "rows": rows}, indent=1, default=str))
    tmp.replace(a.out)


if __name__ == "__main__":
    main()
