"""Quasi-static incremental loading (issue 13): 100 increments of a periodic biaxial test.

Geometry: a jittered periodic hexagonal lattice (``jaxgran.periodic.jittered_hexagonal``,
jitter 0.02 diameters, the six lattice neighbours as contacts, taken as touching:
``gaps="zero"``), the stand-in of ``benchmarks/homogenize.py``. Law: kn, ks uniform in
[0.5, 1.5] x (1, 0.5) per contact, G = 0.05, mu = 0.3 (sliding spreads through the cell).
Path: isotropic compression to p = 1e-3 kn (one increment, not timed), then biaxial
compression along y at constant lateral stress, ``--steps`` increments (default 100) to an
axial strain of -2e-3. Timed: the whole biaxial path with ``tangent_steps=()`` (Newton,
status iterations, assembly, SuperLU) and, apart, with the tangent, [C] and stability
measures at every step (``tangent_steps="all"``). First call (JIT compilation) excluded:
a one-increment warm-up on the same packing runs first.

``--factor`` picks the sparse LU of the tangent (``load_path(factor=...)``: ``auto``,
``superlu``, ``pardiso``, ``pardiso32``; ``both`` runs SuperLU then PARDISO in one
process, ``all`` the three, the ratios measured in the same run). ``--increments n`` runs
only the first n increments of the ``--steps``-step path (the same increment size; for
profiling the large cells). Reported:
wall and CPU seconds (``time.process_time``: all threads), Newton iterations, and the
linear solver's counters (factorizations, solves, GMRES calls and iterations).

Targets (the issue): 1e4 disks < 60 s, 1e5 disks < 10 min, on 2 cores.

Usage::

    python benchmarks/incremental.py                 # ~1e4 disks (71 x 71 units)
    python benchmarks/incremental.py --units 224     # ~1e5 disks
    python benchmarks/incremental.py --factor both --no-tangents   # SuperLU vs PARDISO

Writes ``benchmarks/results/incremental.json`` (``incremental_<units>.json`` for other
sizes) and prints a table.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp

import jaxgran.incremental.driver as driver
from jaxgran.incremental import FrictionalLaw, biaxial, isotropic, load_path
from jaxgran.incremental.lu import PardisoLUFactor
from jaxgran.incremental.newton import LinearSolver
from jaxgran.periodic import jittered_hexagonal

RESULTS = Path(__file__).resolve().parent / "results"


class _Counted(LinearSolver):
    """The driver's LinearSolver, its instances kept to read their counters."""

    made: list = []

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        _Counted.made.append(self)


def _counters() -> dict:
    keys = ("factorizations", "solves", "gmres_calls", "gmres_steps")
    out = {k: sum(getattr(ls, k) for ls in _Counted.made) for k in keys}
    _Counted.made.clear()
    return out


def run(units: int, steps: int, with_tangents: bool, factors=("auto",), increments=None) -> dict:
    t0 = time.perf_counter()
    pk = jittered_hexagonal(units, units, jitter=0.02, gap_tolerance=0.04, seed=0)
    geometry_s = time.perf_counter() - t0
    rng = np.random.default_rng(0)
    M = pk.num_contacts
    law = FrictionalLaw(kn=rng.uniform(0.5, 1.5, M), ks=0.5 * rng.uniform(0.5, 1.5, M),
                        G=0.05, mu=0.3)  # fmt: skip
    p = 1e-3
    t0 = time.perf_counter()
    pre = load_path(pk, law, [isotropic(p, steps=1)], gaps="zero", tangent_steps=())
    warm_s = time.perf_counter() - t0
    n = steps if increments is None else min(increments, steps)
    path = [biaxial(-2e-3 * n / steps, -p, steps=n)]
    out = {"particles": pk.num_particles, "contacts": M, "geometry_s": geometry_s,
           "warmup_s": warm_s, "increments": n, "steps": steps}  # fmt: skip
    cases = [("no tangents", ())] + ([("tangents every step", "all")] if with_tangents else [])
    driver.LinearSolver = _Counted
    for factor in factors:
        for name, ts in cases:
            key = name if factors == ("auto",) else f"{name}, {factor}"
            out[key] = _case(pk, law, path, pre, ts, factor, n)
    driver.LinearSolver = LinearSolver
    return out


def _case(pk, law, path, pre, ts, factor, n) -> dict:
    p = 1e-3
    if factor.startswith("pardiso"):  # the first PARDISO call loads MKL: not timed
        PardisoLUFactor(sp.identity(4, format="csr"))
    _counters()
    t0, c0 = time.perf_counter(), time.process_time()
    r = load_path(pk, law, path, state=pre.final_state, gaps="zero", tangent_steps=ts,
                  factor=factor)  # fmt: skip
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    return {
        "factor": factor,
        "wall_s": wall,
        "cpu_s": cpu,
        "per_increment_s": wall / n,
        **_counters(),
        "newton_iterations": int(np.sum(r.iterations)),
        "final_sliding_fraction": float(r.sliding_fraction[-1]),
        "max_balance_error": float(np.max(r.balance[1:])),
        "final_sigma_yy_over_p": float(r.sigma[-1, 1, 1] / -p),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--units", type=int, default=71)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--no-tangents", action="store_true")
    ap.add_argument("--increments", type=int, default=None)
    ap.add_argument("--factor", default="auto",
                    choices=("auto", "superlu", "pardiso", "pardiso32", "both", "all"))  # fmt: skip
    args = ap.parse_args()
    factors = {"both": ("superlu", "pardiso"), "all": ("superlu", "pardiso", "pardiso32")}.get(
        args.factor, (args.factor,)
    )
    res = run(args.units, args.steps, not args.no_tangents, factors, args.increments)
    res["machine"] = {"platform": platform.platform(), "cpus": os.cpu_count(),
                      "load_average": os.getloadavg()}  # fmt: skip
    print(f"{res['particles']} disks, {res['contacts']} contacts, {res['increments']} increments")
    print(f"{'case':36s} {'wall s':>8s} {'CPU s':>8s} {'s/incr':>7s} {'Newton':>6s} {'fact':>4s} "
          f"{'GMRES it':>8s} {'sliding':>7s} {'balance':>8s} {'sigma_yy/p':>14s}")  # fmt: skip
    for name, c in res.items():
        if isinstance(c, dict) and "wall_s" in c:
            print(f"{name:36s} {c['wall_s']:8.2f} {c['cpu_s']:8.2f} {c['per_increment_s']:7.3f} "
                  f"{c['newton_iterations']:6d} {c['factorizations']:4d} {c['gmres_steps']:8d} "
                  f"{c['final_sliding_fraction']:7.3f} {c['max_balance_error']:8.1e} "
                  f"{c['final_sigma_yy_over_p']:14.11f}")  # fmt: skip
    name = "incremental.json" if args.units == 71 else f"incremental_{args.units}.json"
    if args.factor != "auto" or args.increments is not None:
        name = name.replace(".json", f"_{args.factor}_{res['increments']}.json")
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / name).write_text(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
