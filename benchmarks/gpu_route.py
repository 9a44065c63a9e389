"""The accelerator route, ready to measure (issue 15, item 3): matrix-free block-Jacobi CG
in JAX (:mod:`jaxgran.discrete.gpu`) on whatever device JAX's default backend is.

For each packing: ``prepare(..., solver="block_cg")`` (blocks, block Jacobi inverse, the
spectral probe) and its solves, the Jacobi CG (``"cg"``) on the same operator, the two
operator products (``"blocks"``: the stored contact blocks; ``"hvp"``: the Hessian-vector
product of the energy) timed per product, and on a CPU the AMG route as the reference.
Every solution is checked against a direct solve where one fits (<= ``--direct-max``
unknowns). The JSON records the device (``jax.devices()``) and the backend.

Usage::

    python benchmarks/gpu_route.py                      # 1e4 and 1e5 disks, 1e4 spheres
    python benchmarks/gpu_route.py --sizes 2:1e3,3:1e3 --out /tmp/gpu.json

Writes ``benchmarks/results/gpu_route.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxgran.discrete import contact_blocks, solve_discrete, stiffness_diagonal
from jaxgran.discrete.assembly import _law_arrays
from jaxgran.discrete.gpu import pair_block_operator
from jaxgran.discrete.prepared import prepare
from jaxgran.law import LinearContactLaw
from jaxgran.packings.large import large_random_disks, large_random_spheres

RESULTS = Path(__file__).resolve().parent / "results"
TOL = 1e-8


def _per_product(op, n: int, reps: int = 10) -> float:
    """Median seconds of one jitted operator product (after compilation)."""
    fn, args = op.jax_matvec()
    f = jax.jit(fn)
    x = jnp.asarray(np.random.default_rng(0).standard_normal(n))
    f(args, x).block_until_ready()
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        f(args, x).block_until_ready()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def run_case(dim: int, n: int, direct_max: int, amg: bool) -> dict:
    with jax.enable_x64(True):
        return _run_case(dim, n, direct_max, amg)


def _run_case(dim: int, n: int, direct_max: int, amg: bool) -> dict:
    p = (large_random_disks if dim == 2 else large_random_spheres)(n, seed=0)
    law = LinearContactLaw(kn=1.0, ks=0.5, G=0.05)
    rng = np.random.default_rng(1)
    f = rng.standard_normal((p.num_particles, dim))
    f -= f.mean(axis=0)
    k = 3 if dim == 2 else 6
    size = p.num_particles * k
    row = {"dim": dim, "particles": p.num_particles, "contacts": p.num_contacts, "unknowns": size}
    ref = None
    if size <= direct_max:
        ref = solve_discrete(p, law, forces=f, solver="direct")
    # the two operator products, on the scaled free system of every dof
    blocks = contact_blocks(p, law)
    diag = stiffness_diagonal(p, law, blocks=blocks)
    free = np.ones(size, bool)
    sc = 1.0 / np.sqrt(diag)
    ops = {
        "blocks": pair_block_operator(blocks, p.contacts, free, sc),
        "hvp": pair_block_operator(
            blocks,
            p.contacts,
            free,
            sc,
            matvec="hvp",
            packing=p,
            law=_law_arrays(law, p.num_contacts),
        ),
    }
    row["product_s"] = {name: _per_product(op, size) for name, op in ops.items()}
    for route in ("block_cg", "cg"):
        t = time.perf_counter()
        prep = prepare(p, law, solver=route, tol=TOL)
        t_prep = time.perf_counter() - t
        times, sols = [], []
        for _ in range(2):
            t = time.perf_counter()
            sols.append(prep.solve(f))
            times.append(time.perf_counter() - t)
        s = sols[-1]
        row[route] = {
            "prepare_s": t_prep,
            "prepare_phases_s": prep.phases,
            "solve_s": times,
            "iterations": s.stats.iterations,
            "residual": s.stats.residual,
            "err_vs_direct": None
            if ref is None
            else float(np.abs(s.q - ref.q).max() / np.abs(ref.q).max()),
        }
    if amg:
        t = time.perf_counter()
        s = solve_discrete(p, law, forces=f, solver="amg", tol=TOL)
        row["amg_solve_discrete_s"] = time.perf_counter() - t
        row["amg_iterations"] = s.stats.iterations
    return row


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", default="2:1e4,2:1e5,3:1e4", help="dim:N,...")
    ap.add_argument("--direct-max", type=int, default=400_000)
    ap.add_argument("--no-amg", action="store_true")
    ap.add_argument("--out", default=str(RESULTS / "gpu_route.json"))
    a = ap.parse_args(argv)
    warnings.simplefilter("ignore")
    devices = [str(dv) for dv in jax.devices()]
    backend = jax.default_backend()
    print(f"JAX backend {backend}, devices {devices}, load {os.getloadavg()[0]:.1f}")
    print(
        "| dim | N | blocks product ms | hvp product ms | block_cg it / solve s | "
        "cg it / solve s | err vs direct |"
    )
    print("|---|---|---|---|---|---|---|")
    rows = []
    for item in a.sizes.split(","):
        dim, n = item.split(":")
        r = run_case(int(dim), int(float(n)), a.direct_max, amg=not a.no_amg and backend == "cpu")
        rows.append(r)
        b, c = r["block_cg"], r["cg"]
        err = b["err_vs_direct"]
        print(
            f"| {r['dim']}D | {r['particles']} | {1e3 * r['product_s']['blocks']:.2f} | "
            f"{1e3 * r['product_s']['hvp']:.2f} | {b['iterations']} / {min(b['solve_s']):.2f} | "
            f"{c['iterations']} / {min(c['solve_s']):.2f} | "
            f"{'-' if err is None else f'{err:.1e}'} |",
            flush=True,
        )
    meta = {
        "backend": backend,
        "devices": devices,
        "machine": platform.platform(),
        "cpus": os.cpu_count(),
        "loadavg_end": os.getloadavg(),
        "tol": TOL,
        "jax": jax.__version__,
    }
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(a.out).with_suffix(".tmp")
    tmp.write_text(json.dumps({"meta": meta, "rows": rows}, indent=1, default=str))
    tmp.replace(a.out)


if __name__ == "__main__":
    main()
