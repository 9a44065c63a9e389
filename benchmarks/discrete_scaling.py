"""Scaling of the discrete method (eqns 7-10) on 2D disk packings of 1e3, 1e4 and 1e5 particles.

For each size: the sparsity pattern (nested dissection), the block computation + scatter
(``assemble``), and the whole ``solve_discrete`` (checks, blocks, pattern, assembly, SuperLU
factor and solve, contact forces and energies), first call (with JIT compilation) reported
apart from the median of a few repeats. Baseline, in the same run where memory allows: the
naive dense route, ``jax.hessian`` of the strain energy over all dofs and a dense solve.
Optionally also the matrix-free CG and SuperLU's own orderings.

Packings: a jittered hexagonal lattice of unit-diameter disks, contacts within a 0.1 gap,
thinned at random to a mean coordination of 5 (2.5 contacts a particle, as in the paper;
``--coordination 6`` keeps the full lattice), kn = 1000, ks = 100, G = 100; loads: random self-equilibrated forces on the boundary particles; the
particle nearest the centroid held.

Usage::

    python benchmarks/discrete_scaling.py                 # 1e3, 1e4, 1e5
    python benchmarks/discrete_scaling.py --sizes 1000 10000 --repeats 3 --cg --orderings

Writes ``benchmarks/results/discrete_scaling.json`` and prints a table.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import time
from pathlib import Path

import jax
import numpy as np

from jaxgran.discrete import (
    CGSolver,
    DirectSolver,
    assemble,
    contact_blocks,
    dense_stiffness,
    solve_discrete,
    stiffness_pattern,
)
from jaxgran.discrete import solve as _solve_module
from jaxgran.law import LinearContactLaw
from jaxgran.packing import Packing, detect_contacts

RESULTS = Path(__file__).resolve().parent / "results" / "discrete_scaling.json"


def hex_packing(
    n: int, seed: int = 0, jitter: float = 0.02, coordination: float | None = 5.0
) -> Packing:
    """n disks of radius 0.5 on a jittered hexagonal lattice (nearly square patch), contacts
    within a 0.1 gap (coordination about 6). With ``coordination`` below that, random
    disjoint sets of contacts between particles that keep at least 4 contacts are removed
    (a few vectorized rounds) until the mean coordination ``2 M / N`` is about that value
    (5: about 2.5 contacts a particle, as in the paper's packing)."""
    rng = np.random.default_rng(seed)
    nx = int(np.ceil(np.sqrt(n / (np.sqrt(3) / 2))))
    ny = int(np.ceil(n / nx))
    j, i = np.meshgrid(np.arange(ny), np.arange(nx), indexing="ij")
    pos = np.stack([(i + 0.5 * (j % 2)).ravel(), (j * np.sqrt(3) / 2).ravel()], 1)[:n]
    pos = pos + rng.uniform(-jitter, jitter, pos.shape)
    con = detect_contacts(pos, np.full(n, 0.5), 0.1)
    if coordination is not None:
        target = int(round(coordination * n / 2))
        for _ in range(20):
            excess = len(con) - target
            if excess <= 0:
                break
            deg = np.bincount(con.ravel(), minlength=n)
            perm = rng.permutation(len(con))
            c = con[perm]
            ok = (deg[c[:, 0]] > 4) & (deg[c[:, 1]] > 4)
            # keep a matching: each particle loses at most one contact a round
            ends = np.where(ok[:, None], c, -1 - np.arange(len(c))[:, None] * 2 - [0, 1])
            _, first = np.unique(ends.ravel(), return_index=True)
            firsts = np.zeros(ends.size, bool)
            firsts[first] = True
            drop = ok & firsts.reshape(-1, 2).all(axis=1)
            drop &= np.cumsum(drop) <= excess
            con = c[~drop]
        con = con[np.lexsort((con[:, 1], con[:, 0]))]
    return Packing.from_arrays(pos, 0.5, con)


def boundary_loads(p: Packing, seed: int = 0):
    """Random forces on the particles with fewer than 6 contacts, with zero net force and
    zero net moment (a couple spread over the same particles takes out the moment)."""
    rng = np.random.default_rng(seed)
    N = p.num_particles
    edge = p.contacts_per_particle() < 6
    f = np.zeros((N, 2))
    f[edge] = rng.normal(size=(edge.sum(), 2))
    f[edge] -= f[edge].mean(axis=0)
    X = np.asarray(p.X)
    mom = X[:, 0] * f[:, 1] - X[:, 1] * f[:, 0]
    m = np.zeros((N, 1))
    m[edge, 0] = -mom.sum() / edge.sum()
    return f, m


CPU_TIMES: dict[int, float] = {}


def timed(fn, repeats: int):
    """(first-call seconds, median of `repeats` further calls, last result). The median CPU
    time of this process over the repeats is left in ``CPU_TIMES[id(fn)]``."""
    t = time.perf_counter()
    out = fn()
    first = time.perf_counter() - t
    times, cpu = [], []
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        out = fn()
        times.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    CPU_TIMES[id(fn)] = statistics.median(cpu) if cpu else float("nan")
    return first, (statistics.median(times) if times else float("nan")), out


def dense_baseline(p: Packing, law, f, m, repeats: int) -> dict:
    """jax.hessian of W over all dofs, then a dense solve of K_ff q_f = F_f."""
    n = p.num_particles * 3
    c = int(np.argmin(np.linalg.norm(np.asarray(p.X), axis=1)))
    free = np.ones(n, bool)
    free[3 * c : 3 * c + 3] = False
    F = np.concatenate([f, m], 1).reshape(-1)

    def run():
        K = dense_stiffness(p, law)
        q = np.zeros(n)
        q[free] = np.linalg.solve(K[np.ix_(free, free)], F[free])
        return K, q

    first, med, (K, q) = timed(run, repeats)
    t = time.perf_counter()
    dense_stiffness(p, law)
    hess = time.perf_counter() - t
    return {"first_s": first, "median_s": med, "hessian_s": hess, "q": q}


def bench_size(
    n: int, repeats: int, do_dense: bool, do_cg: bool, orderings: bool, coordination
) -> dict:
    t = time.perf_counter()
    p = hex_packing(n, coordination=coordination)
    gen = time.perf_counter() - t
    law = LinearContactLaw(1000.0, 100.0, 100.0)
    f, m = boundary_loads(p)
    row: dict = {"particles": p.num_particles, "contacts": p.num_contacts, "unknowns": 3 * n}
    row["generate_s"] = gen

    pat_first, pat_med, pat = timed(
        lambda: stiffness_pattern(p, ordering="nested_dissection"), repeats
    )
    row["pattern_first_s"], row["pattern_s"] = pat_first, pat_med
    row["nnz_K"] = pat.nnz
    asm_first, asm_med, _ = timed(lambda: assemble(pat, p, law), repeats)
    row["assemble_first_s"], row["assemble_s"] = asm_first, asm_med
    blk_first, blk_med, _ = timed(lambda: contact_blocks(p, law), repeats)
    row["blocks_s"] = blk_med

    def run():  # the full cost: no pattern cached from the previous call
        _solve_module._LAST_PATTERN.clear()
        return solve_discrete(p, law, forces=f, moments=m)

    sol_first, sol_med, sol = timed(run, repeats)
    row["solve_discrete_first_s"], row["solve_discrete_s"] = sol_first, sol_med
    row["solve_discrete_cpu_s"] = CPU_TIMES[id(run)]
    row["phases_s"] = sol.stats.phase_times()
    row["residual"] = float(sol.residual)
    row["solver_info"] = sol.stats.info
    row["energy_balance"] = float(abs(sol.energy_total - sol.external_work) / sol.energy_total)
    # with a reused pattern (what a sweep over spring constants pays)
    _, reuse, _ = timed(
        lambda: solve_discrete(p, law, forces=f, moments=m, pattern=pat), max(repeats, 1)
    )
    row["solve_discrete_reused_pattern_s"] = reuse

    if do_dense:
        dn = dense_baseline(p, law, f, m, repeats)
        q = np.concatenate([sol.u, sol.omega], 1).reshape(-1)
        row["dense_first_s"], row["dense_s"] = dn["first_s"], dn["median_s"]
        row["dense_hessian_s"] = dn["hessian_s"]
        row["dense_vs_sparse_max_rel_diff"] = float(np.abs(dn["q"] - q).max() / np.abs(q).max())
        row["speedup_vs_dense"] = dn["median_s"] / sol_med
    if do_cg:
        t = time.perf_counter()
        try:
            cg = solve_discrete(p, law, forces=f, moments=m, solver=CGSolver(tol=1e-10))
            row["cg_s"] = time.perf_counter() - t
            row["cg_iterations"] = cg.stats.iterations
            row["cg_vs_direct_max_rel_diff"] = float(
                np.abs(cg.u - sol.u).max() / np.abs(sol.u).max()
            )
        except Exception as exc:  # report, do not stop the benchmark
            row["cg_error"] = f"{type(exc).__name__}: {exc}"[:300]
    if orderings:
        for spec in ("MMD_AT_PLUS_A", "COLAMD"):
            t = time.perf_counter()
            s = solve_discrete(
                p,
                law,
                forces=f,
                moments=m,
                solver=DirectSolver(permc_spec=spec),
                pattern=stiffness_pattern(p),
            )
            row[f"solve_discrete_{spec}_s"] = time.perf_counter() - t
            row[f"factor_{spec}_s"] = s.stats.phase_times().get("factor")
            row[f"info_{spec}"] = s.stats.info
    return row


def main(argv=None) -> int:
    from jaxgran.runtime import configure_xla_cpu

    configure_xla_cpu()  # jaxlib's CPU hang (jaxgran.runtime): before the first computation
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[1000, 10000, 100000])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument(
        "--dense-max", type=int, default=1000, help="largest size for the dense baseline"
    )
    ap.add_argument("--cg", action="store_true", help="also time the matrix-free CG")
    ap.add_argument("--cg-max", type=int, default=10000)
    ap.add_argument("--orderings", action="store_true", help="SuperLU's own orderings too")
    ap.add_argument("--orderings-max", type=int, default=10000)
    ap.add_argument(
        "--coordination", type=float, default=5.0, help="mean coordination (6: full lattice)"
    )
    ap.add_argument("--out", type=Path, default=RESULTS)
    args = ap.parse_args(argv)

    rows = []
    for n in args.sizes:
        print(f"... {n} particles", flush=True)
        rows.append(
            bench_size(
                n,
                args.repeats,
                do_dense=n <= args.dense_max,
                do_cg=args.cg and n <= args.cg_max,
                orderings=args.orderings and n <= args.orderings_max,
                coordination=None if args.coordination >= 6 else args.coordination,
            )
        )

    hdr = (
        f"{'N':>7} {'M':>7} {'pattern':>8} {'assemble':>9} {'solve 1st':>10} {'solve':>8} "
        f"{'cpu':>7} {'reuse':>8} {'factor':>8} {'dense':>8} {'x dense':>8} {'residual':>9}"
    )
    print(hdr)
    for r in rows:
        ph = r["phases_s"]
        dense = r.get("dense_s", float("nan"))
        sp = r.get("speedup_vs_dense", float("nan"))
        print(
            f"{r['particles']:>7} {r['contacts']:>7} {r['pattern_s']:>8.3f} "
            f"{r['assemble_s']:>9.3f} {r['solve_discrete_first_s']:>10.3f} "
            f"{r['solve_discrete_s']:>8.3f} {r['solve_discrete_cpu_s']:>7.3f} "
            f"{r['solve_discrete_reused_pattern_s']:>8.3f} "
            f"{ph.get('factor', float('nan')):>8.3f} {dense:>8.3f} {sp:>8.1f} "
            f"{r['residual']:>9.1e}"
        )
    for r in rows:
        extra = {
            k: v
            for k, v in r.items()
            if k.startswith(("cg_", "solve_discrete_MMD", "solve_discrete_COLAMD"))
        }
        if extra:
            print(r["particles"], json.dumps(extra))
    try:
        load = os.getloadavg()
    except OSError:
        load = None
    meta = {
        "machine": platform.platform(),
        "processor": platform.processor(),
        "cpu_count": os.cpu_count(),
        "load_average_at_end": load,
        "jax": jax.__version__,
        "backend": jax.default_backend(),
        "repeats": args.repeats,
        "coordination": args.coordination,
        "note": (
            "times in seconds; *_first_s include JIT compilation; others are medians of "
            "wall time; solve_discrete_cpu_s is this process's CPU time (SuperLU is single-"
            "threaded, so on a shared, loaded machine it estimates the unloaded wall time "
            "of the factorization; JAX parts may use both cores)"
        ),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"meta": meta, "rows": rows}, indent=2))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
