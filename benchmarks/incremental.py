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

Targets (the issue): 1e4 disks < 60 s, 1e5 disks < 10 min, on 2 cores.

Usage::

    python benchmarks/incremental.py                 # ~1e4 disks (71 x 71 units)
    python benchmarks/incremental.py --units 224     # ~1e5 disks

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

from jaxgran.incremental import FrictionalLaw, biaxial, isotropic, load_path
from jaxgran.periodic import jittered_hexagonal

RESULTS = Path(__file__).resolve().parent / "results"


def run(units: int, steps: int, with_tangents: bool) -> dict:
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
    path = [biaxial(-2e-3, -p, steps=steps)]
    out = {"particles": pk.num_particles, "contacts": M, "geometry_s": geometry_s,
           "warmup_s": warm_s, "increments": steps}  # fmt: skip
    cases = [("no tangents", ())] + ([("tangents every step", "all")] if with_tangents else [])
    for name, ts in cases:
        t0 = time.perf_counter()
        r = load_path(pk, law, path, state=pre.final_state, gaps="zero", tangent_steps=ts)
        wall = time.perf_counter() - t0
        out[name] = {
            "wall_s": wall,
            "per_increment_s": wall / steps,
            "newton_iterations": int(np.sum(r.iterations)),
            "final_sliding_fraction": float(r.sliding_fraction[-1]),
            "max_balance_error": float(np.max(r.balance[1:])),
            "final_sigma_yy_over_p": float(r.sigma[-1, 1, 1] / -p),
        }
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--units", type=int, default=71)
    ap.add_argument("--steps", type=int, default=100)
    ap.add_argument("--no-tangents", action="store_true")
    args = ap.parse_args()
    res = run(args.units, args.steps, not args.no_tangents)
    res["machine"] = {"platform": platform.platform(), "cpus": os.cpu_count(),
                      "load_average": os.getloadavg()}  # fmt: skip
    print(f"{res['particles']} disks, {res['contacts']} contacts, {args.steps} increments")
    print(
        f"{'case':24s} {'wall s':>9s} {'s/incr':>8s} {'Newton it':>9s} {'sliding':>8s} {'balance':>9s}"
    )
    for name in ("no tangents", "tangents every step"):
        if name in res:
            c = res[name]
            print(f"{name:24s} {c['wall_s']:9.2f} {c['per_increment_s']:8.3f} "
                  f"{c['newton_iterations']:9d} {c['final_sliding_fraction']:8.3f} "
                  f"{c['max_balance_error']:9.1e}")  # fmt: skip
    name = "incremental.json" if args.units == 71 else f"incremental_{args.units}.json"
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / name).write_text(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
