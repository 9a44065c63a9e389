"""A lever of issue 15, item 1: AMG-CG with its large sparse products in two threads.

On one assembled, scaled 2D packing matrix (what ``solve_discrete(solver="amg")`` solves),
one hierarchy; then, alternating, ``AMGSolver(threads=1)`` and ``AMGSolver(threads=2)``
solves of the same load (``--reps`` each), and the plain fine-level product ``A @ x``
serial against :class:`jaxgran.discrete.amg.RowSplit` in two threads. Reports medians,
iterations (must be equal) and the largest difference of the two solutions.

Usage::

    python benchmarks/amg_threads.py --n 1e5

Writes ``benchmarks/results/amg_threads.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from jaxgran.discrete import SparseOperator, assemble_bsr, block_pattern
from jaxgran.discrete.amg import AMGSolver, RowSplit
from jaxgran.law import LinearContactLaw
from jaxgran.packings.large import large_random_disks

RESULTS = Path(__file__).resolve().parent / "results"


def _median_time(fn, reps):
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts)), ts


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=float, default=1e5)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--out", default=str(RESULTS / "amg_threads.json"))
    a = ap.parse_args(argv)
    p = large_random_disks(int(a.n), seed=0)
    law = LinearContactLaw(kn=1.0, ks=0.5, G=0.05)
    K = assemble_bsr(block_pattern(p), p, law)
    N, k = p.num_particles, 3
    # hold particle 0; Jacobi-scale as solve_discrete does
    free = np.ones(N * k, bool)
    free[:k] = False
    d = K.diagonal()
    sc = np.where(free, 1.0 / np.sqrt(np.where(free, d, 1.0)), 1.0)
    S = sp.diags(sc * free)
    A = sp.bsr_matrix(S @ K @ S + sp.diags((~free).astype(float)), blocksize=(3, 3))
    rng = np.random.default_rng(1)
    b = A @ np.where(free, rng.standard_normal(N * k), 0.0)  # a consistent, smooth-enough load
    base = AMGSolver(tol=1e-8).with_packing(np.asarray(p.X), 2)
    base = AMGSolver(tol=1e-8, block_size=3, near_null_space=base.near_null_space / sc[:, None])
    t = time.perf_counter()
    ml = base.setup(A)
    t_setup = time.perf_counter() - t
    op = SparseOperator(A)
    base.solve(op, b, hierarchy=ml)  # warm-up: pyamg builds the coarse solver lazily
    res = {1: [], 2: []}
    sols, its = {}, {}
    for _ in range(a.reps):
        for th in (1, 2):
            slv = AMGSolver(**{**base.__dict__, "threads": th})
            t = time.perf_counter()
            x, st = slv.solve(op, b, hierarchy=ml)
            res[th].append(time.perf_counter() - t)
            sols[th], its[th] = x, st.iterations
    x = np.random.default_rng(2).standard_normal(A.shape[0])
    split = RowSplit(A, 2)
    with ThreadPoolExecutor(2) as ex:
        assert np.allclose(split.dot(x, ex), A @ x, rtol=1e-13, atol=0)
        t_serial, _ = _median_time(lambda: A @ x, 5 * a.reps)
        t_two, _ = _median_time(lambda: split.dot(x, ex), 5 * a.reps)
    diff = float(np.abs(sols[1] - sols[2]).max() / np.abs(sols[1]).max())
    row = {
        "particles": N,
        "setup_s": t_setup,
        "solve_threads1_s": res[1],
        "solve_threads2_s": res[2],
        "iterations": its,
        "solution_rel_diff": diff,
        "product_serial_s": t_serial,
        "product_two_threads_s": t_two,
    }
    m1, m2 = float(np.median(res[1])), float(np.median(res[2]))
    print(
        f"{N} disks, load {os.getloadavg()[0]:.1f}: AMG-CG threads=1 {m1:.2f} s, threads=2 "
        f"{m2:.2f} s ({m2 / m1:.2f}x), iterations {its[1]}/{its[2]}, diff {diff:.1e}; "
        f"A @ x serial {1e3 * t_serial:.1f} ms, two threads {1e3 * t_two:.1f} ms"
    )
    meta = {"machine": platform.platform(), "cpus": os.cpu_count(), "loadavg": os.getloadavg()}
    RESULTS.mkdir(exist_ok=True)
    tmp = Path(a.out).with_suffix(".tmp")
    tmp.write_text(json.dumps({"meta": meta, "row": row}, indent=1, default=str))
    tmp.replace(a.out)


if __name__ == "__main__":
    main()
