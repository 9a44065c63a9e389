"""A lever of issue 15, item 1: AMG-CG with its large sparse products in two threads.

On one assembled, scaled 2D packing matrix (what ``solve_discrete(solver="amg")`` solves),
one hierarchy; then, alternating, ``AMGSolver(threads=1)`` and ``AMGSolver(threads=2)``
solves of the same load (``--reps`` each), and the plain fine-level product ``A @ x``
serial against :class:`jaxgran.discrete.amg.RowSplit` in two threads. Reports medians,
iterations (must be equal) and the largest difference of the two solutions.

With ``--spheres N`` instead (issue 15: the iterative route's certificate): whole
``solve_discrete(solver="amg", tol=1e-8)`` calls on ``large_random_spheres(N)`` (the
centroid held, random self-equilibrated forces), alternating the contact-stiffness
certificate (the default: no probe) with the spectral probe forced (the old route), and
with ``AMGSolver(threads=2)``, all three with pyamg's smoother; CPU seconds
(``time.process_time``, all threads) beside the wall, the phases, iterations and the
largest difference of the answers. The variants ``compiled``
(``AMGSolver(smoother="compiled")``: the numba block Gauss-Seidel and BSR products in two
threads, numba's ``prange``), ``compiled_threads`` (the same, two Python threads a phase)
and ``compiled_t2`` (``compiled`` with ``threads=2``) are the third pass of item 1; ``--disks N`` runs the same on ``large_random_disks(N)`` (2D). Every variant runs
once first (numba's compile or cache load, the jitted pieces), then ``--reps`` times,
alternating.

Usage::

    python benchmarks/amg_threads.py --n 1e5
    OPENBLAS_NUM_THREADS=1 python benchmarks/amg_threads.py --n 1e6 --reps 1 --smoother compiled
    OPENBLAS_NUM_THREADS=1 python benchmarks/amg_threads.py --spheres 1e5 --reps 1
    OPENBLAS_NUM_THREADS=1 python benchmarks/amg_threads.py --spheres 1e5 --reps 2 \
        --variants certificate,compiled,compiled_threads

Writes ``benchmarks/results/amg_threads.json`` (``amg_spheres.json`` with ``--spheres``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from jaxgran.discrete import SparseOperator, assemble_bsr, block_pattern, solve_discrete
from jaxgran.discrete import prepared_system as _prepared_system
from jaxgran.discrete.amg import AMGSolver, RowSplit
from jaxgran.law import LinearContactLaw
from jaxgran.packings.large import large_random_disks, large_random_spheres

RESULTS = Path(__file__).resolve().parent / "results"


def _median_time(fn, reps):
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts)), ts


#: the AMGSolver options of each variant of the --spheres benchmark (module docstring)
VARIANTS = {
    "certificate": {"smoother": "pyamg"},
    "probe": {"smoother": "pyamg"},
    "threads2": {"threads": 2, "smoother": "pyamg"},
    "compiled": {"smoother": "compiled"},
    "compiled_threads": {"smoother": "compiled", "smoother_mode": "threads"},
    "compiled_t2": {"smoother": "compiled", "threads": 2},
}


def _sphere_run(p, law, f, variant: str) -> dict:
    """One whole ``solve_discrete(solver="amg")``; variant ``"certificate"``, ``"probe"``
    (the certificate switched off: the old route), ``"threads2"`` (certificate, two
    threads) or a compiled smoother (:data:`VARIANTS`)."""
    real = _prepared_system.law_certificate
    if variant == "probe":
        _prepared_system.law_certificate = lambda *a: "switched off (benchmark baseline)"
    slv = AMGSolver(tol=1e-8, **VARIANTS[variant])
    marks = []  # (the phase reported next, CPU s): the CPU between two progress events

    def mark(ev):
        marks.append((ev.message, time.process_time()))

    try:
        c, t = time.process_time(), time.perf_counter()
        sol = solve_discrete(
            p, law, forces=f, solver=slv, tol=1e-8, warn_imbalance=False, progress=mark
        )
        cpu, wall = time.process_time() - c, time.perf_counter() - t
    finally:
        _prepared_system.law_certificate = real
    st = sol.stats
    # CPU segments: each starts at an event; the probe runs after the "solve" phase's end,
    # i.e. in the segment the progress report labels "post" (its end reports "solve")
    seg = [(m, b - a) for (m, a), (_, b) in zip(marks, marks[1:], strict=False)]
    cpu_phases = {}
    for m, dt in seg:
        cpu_phases[m] = cpu_phases.get(m, 0.0) + dt
    return {
        "cpu_segments_s": seg,
        "cpu_probe_s": dict(seg).get("post", 0.0),
        "variant": variant,
        "cpu_s": cpu,
        "wall_s": wall,
        "iterations": st.iterations,
        "residual": st.residual,
        "phases_s": st.phase_times(),
        "info": st.info,
        "u": np.asarray(sol.u),
    }


def spheres(
    n: int, reps: int, out: str, variants=("certificate", "probe", "threads2"), dim: int = 3
) -> None:
    """The ``--spheres`` benchmark (module docstring); ``dim=2``: disks."""
    p = large_random_spheres(n, seed=0) if dim == 3 else large_random_disks(n, seed=0)
    law = LinearContactLaw(kn=1.0, ks=0.5, G=0.05)
    f = np.random.default_rng(1).standard_normal((p.num_particles, dim))
    f -= f.mean(axis=0)
    warm = {}
    for v in variants:  # warm-up: the jitted pieces compile per shape, numba loads its cache
        t = time.perf_counter()
        _sphere_run(p, law, f, v)
        warm[v] = time.perf_counter() - t
        print(f"warm-up {v}: {warm[v]:.1f} s wall")
    rows = [_sphere_run(p, law, f, v) for _ in range(reps) for v in variants]
    u0 = rows[0]["u"]
    for r in rows:
        r["u_rel_diff"] = float(np.abs(r.pop("u") - u0).max() / np.abs(u0).max())
    med = {v: float(np.median([r["cpu_s"] for r in rows if r["variant"] == v])) for v in variants}
    load = os.getloadavg()
    what = "spheres" if dim == 3 else "disks"
    for r in rows:
        ph = r["phases_s"]
        print(
            f"{p.num_particles} {what} {r['variant']:>16}: CPU {r['cpu_s']:6.1f} s, wall "
            f"{r['wall_s']:6.1f} s, {r['iterations']} it, setup {ph.get('setup', 0):.1f} s, "
            f"solve {ph.get('solve', 0):.1f} s, probe {ph.get('probe', 0):.2f} s, "
            f"certificate {ph.get('certificate', 0):.2f} s, diff {r['u_rel_diff']:.1e}; "
            f"probe CPU {r['cpu_probe_s']:.2f} s"
        )
    ratio = med["certificate"] / med["probe"] if {"certificate", "probe"} <= set(med) else None
    wmed = {v: float(np.median([r["wall_s"] for r in rows if r["variant"] == v])) for v in med}
    print(
        "median CPU: "
        + ", ".join(f"{v} {t:.1f} s" for v, t in med.items())
        + (f" (certificate / probe {ratio:.2f}x)" if ratio else "")
        + "; median wall: "
        + ", ".join(f"{v} {t:.1f} s" for v, t in wmed.items())
        + f"; load {load[0]:.1f}"
    )
    meta = {"machine": platform.platform(), "cpus": os.cpu_count(), "loadavg": load}
    data = {"meta": meta, "particles": p.num_particles, "contacts": p.num_contacts, "dim": dim}
    data["warmup_wall_s"] = warm
    data["median_wall_s"] = wmed
    RESULTS.mkdir(exist_ok=True)
    tmp = Path(out).with_suffix(".tmp")
    tmp.write_text(json.dumps({**data, "median_cpu_s": med, "rows": rows}, indent=1))
    tmp.replace(out)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=float, default=1e5)
    ap.add_argument("--spheres", type=float, default=None)
    ap.add_argument("--disks", type=float, default=None, help="as --spheres, in 2D")
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--out", default=None)
    ap.add_argument(
        "--smoother", default="pyamg", help="without --spheres: also time AMGSolver(smoother=)"
    )
    ap.add_argument(
        "--variants", default="certificate,probe,threads2", help="with --spheres: which runs"
    )
    a = ap.parse_args(argv)
    if a.spheres is not None or a.disks is not None:
        dim = 3 if a.spheres is not None else 2
        name = "amg_spheres.json" if dim == 3 else "amg_disks.json"
        out = a.out or str(RESULTS / name)
        n = int(a.spheres if dim == 3 else a.disks)
        return spheres(n, a.reps, out, tuple(a.variants.split(",")), dim)
    a.out = a.out or str(RESULTS / "amg_threads.json")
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
    x_true = np.where(free, rng.standard_normal(N * k), 0.0)
    b = A @ x_true  # a consistent, smooth-enough load
    base = AMGSolver(tol=1e-8).with_packing(np.asarray(p.X), 2)
    nns = base.near_null_space / sc[:, None]
    base = AMGSolver(tol=1e-8, block_size=3, near_null_space=nns, smoother="pyamg")
    t = time.perf_counter()
    ml = base.setup(A)
    t_setup = time.perf_counter() - t
    op = SparseOperator(A)
    base.solve(op, b, hierarchy=ml)  # warm-up: pyamg builds the coarse solver lazily
    runs = {1: (base, ml), 2: (dataclasses.replace(base, threads=2), ml)}
    if a.smoother != "pyamg":  # the compiled smoother on its own hierarchy (same aggregates)
        comp = dataclasses.replace(base, smoother=a.smoother)
        t = time.perf_counter()
        ml_c = comp.setup(A)
        t_setup_c = time.perf_counter() - t
        comp.solve(op, b, hierarchy=ml_c)  # warm-up: numba's cache, the coarse factor
        runs[a.smoother] = (comp, ml_c)
    res = {th: [] for th in runs}
    sols, its = {}, {}
    for _ in range(a.reps):
        for th, (slv, hier) in runs.items():
            t = time.perf_counter()
            x, st = slv.solve(op, b, hierarchy=hier)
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
    if a.smoother != "pyamg":
        mc = float(np.median(res[a.smoother]))
        dc = float(np.abs(sols[a.smoother] - sols[1]).max() / np.abs(sols[1]).max())
        err = {
            v: float(np.abs(sols[v] - x_true).max() / np.abs(x_true).max()) for v in (1, a.smoother)
        }
        row.update(setup_compiled_s=t_setup_c, solve_compiled_s=res[a.smoother], diff_c=dc)
        row["error_vs_x_true"] = err
        print(
            f"smoother={a.smoother}: setup {t_setup_c:.2f} s (pyamg's {t_setup:.2f} s), AMG-CG "
            f"{mc:.2f} s ({mc / m1:.2f}x threads=1), {its[a.smoother]} iterations, diff {dc:.1e}; "
            f"error against the exact x: pyamg's {err[1]:.1e}, {a.smoother} {err[a.smoother]:.1e}"
        )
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
