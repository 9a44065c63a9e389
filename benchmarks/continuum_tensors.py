"""Benchmark: the constitutive matrix [C] and the tensors A-H for about 1e6 contacts.

Packings (physical, built with ``Packing.from_arrays`` and KD-tree contact detection):

* 2D: a jittered triangular lattice of disks (radius 0.5, spacing 1, jitter 0.01), about
  3.4e5 particles and 1.0e6 contacts;
* 3D: a jittered face-centred cubic lattice of spheres (radius 0.5, nearest-neighbour
  spacing 1), about 1.7e5 particles and 1.0e6 contacts.

For each: the default [C] (``method="jacobian"``: per-contact ``B^T H B`` by autodiff, in
chunks), the ``"hessian"`` method (``jax.hessian`` of the total energy, in chunks), a sweep
of chunk sizes, and the tensors A-H by Hessian blocks and by explicit sums. Each timing is
the median of 3 runs after a warm-up; compile time (``jit(...).lower(...).compile()``) is
reported separately. The machine's load average is recorded with the results: the timing
target (< 5 s for [C] of 1e6 contacts on 2 CPU cores) assumes the cores are ours.

Run: ``python benchmarks/continuum_tensors.py [--contacts 1e6] [--quick]``; writes
``benchmarks/results/continuum_tensors.json`` and prints a table.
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

jax.config.update("jax_enable_x64", True)

from jaxgran import continuum  # noqa: E402
from jaxgran.continuum import constitutive_matrix, constitutive_tensors  # noqa: E402
from jaxgran.law import LinearContactLaw  # noqa: E402
from jaxgran.packing import Packing  # noqa: E402

OUT = Path(__file__).resolve().parent / "results" / "continuum_tensors.json"


def hex_packing(contacts: float, seed: int = 0) -> Packing:
    n = int(np.sqrt(contacts / 3.0)) + 1
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    pos = np.c_[(i + 0.5 * (j % 2)).ravel(), (np.sqrt(3) / 2 * j).ravel()]
    pos += np.random.default_rng(seed).normal(scale=0.01, size=pos.shape)
    return Packing.from_arrays(pos, 0.5, gap_tolerance=0.08)


def fcc_packing(contacts: float, seed: int = 0) -> Packing:
    n = int(round((contacts / 24.0) ** (1 / 3))) + 1  # 4 sites a cell, 6 contacts a site
    base = np.array([[0, 0, 0], [0.5, 0.5, 0], [0.5, 0, 0.5], [0, 0.5, 0.5]])
    cells = np.stack(np.meshgrid(*[np.arange(n)] * 3, indexing="ij"), -1).reshape(-1, 1, 3)
    pos = ((cells + base) * np.sqrt(2)).reshape(-1, 3)  # nearest-neighbour distance 1
    pos += np.random.default_rng(seed).normal(scale=0.005, size=pos.shape)
    return Packing.from_arrays(pos, 0.5, gap_tolerance=0.04)


def timed(fn, repeats: int = 3) -> dict:
    t0 = time.perf_counter()
    jax.block_until_ready(fn())
    first = time.perf_counter() - t0
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        runs.append(time.perf_counter() - t0)
    return {"median_s": statistics.median(runs), "runs_s": runs, "first_call_s": first}


def compile_time(p: Packing, law, method: str, chunk: int) -> float:
    t0 = time.perf_counter()
    with jax.enable_x64(True):
        continuum._constitutive_matrix.lower(p, law, method=method, chunk=chunk).compile()
    return time.perf_counter() - t0


def bench(d: int, contacts: float, quick: bool) -> dict:
    t0 = time.perf_counter()
    p = hex_packing(contacts) if d == 2 else fcc_packing(contacts)
    build = time.perf_counter() - t0
    law = (
        LinearContactLaw(1000.0, 100.0, 100.0)
        if d == 2
        else LinearContactLaw(1000.0, 100.0, 100.0, kt=100.0, Gn=50.0)
    )
    res = {
        "dimension": d,
        "particles": p.num_particles,
        "contacts": p.num_contacts,
        "build_s": build,
        "cases": {},
    }
    cases = {
        "C jacobian (default, chunk 1024)": (
            lambda: constitutive_matrix(p, law),
            ("jacobian", continuum.DEFAULT_CHUNK),
        ),
        "C hessian (chunk 1024)": (
            lambda: constitutive_matrix(p, law, method="hessian"),
            ("hessian", continuum.DEFAULT_CHUNK),
        ),
        "A-H hessian blocks (incl. C)": (lambda: constitutive_tensors(p, law, "hessian"), None),
        "A-H explicit sums": (lambda: constitutive_tensors(p, law, "sums"), None),
    }
    if not quick:
        for c in (256, 4096, 16384):
            cases[f"C jacobian (chunk {c})"] = (
                lambda c=c: constitutive_matrix(p, law, chunk=c),
                ("jacobian", c),
            )
    for name, (fn, ct) in cases.items():
        entry = {}
        if ct is not None:
            entry["compile_s"] = compile_time(p, law, *ct)
        entry.update(timed(fn, repeats=1 if quick else 3))
        res["cases"][name] = entry
        print(
            f"  {d}D {name:36s} median {entry['median_s']:7.3f} s"
            + (f"   compile {entry['compile_s']:6.2f} s" if "compile_s" in entry else "")
            + f"   first call {entry['first_call_s']:7.2f} s",
            flush=True,
        )
    # agreement of the methods (relative, max abs)
    Cj = np.asarray(constitutive_matrix(p, law))
    Ch = np.asarray(constitutive_matrix(p, law, method="hessian"))
    res["C_methods_rel_diff"] = float(np.abs(Cj - Ch).max() / np.abs(Cj).max())
    th, ts = constitutive_tensors(p, law, "hessian"), constitutive_tensors(p, law, "sums")
    res["tensor_methods_rel_diff"] = {
        k: float(
            np.abs(np.asarray(getattr(th, k)) - np.asarray(getattr(ts, k))).max()
            / np.abs(np.asarray(getattr(ts, k))).max()
        )
        for k in "ABCEFH"
    }
    return res


def main() -> None:
    from jaxgran.runtime import configure_xla_cpu

    configure_xla_cpu()  # jaxlib's CPU hang (jaxgran.runtime): before the first computation
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--contacts", type=float, default=1e6)
    ap.add_argument("--dims", default="2,3")
    ap.add_argument("--quick", action="store_true", help="1 timed run, no chunk sweep")
    ap.add_argument("--out", default=str(OUT))
    a = ap.parse_args()
    info = {
        "benchmark": "continuum_tensors",
        "jax": jax.__version__,
        "backend": jax.default_backend(),
        "devices": [str(x) for x in jax.devices()],
        "cpu_count": os.cpu_count(),
        "platform": platform.platform(),
        "load_average_before": list(os.getloadavg()),
        "target": "[C] of 1e6 contacts in < 5 s on 2 CPU cores",
        "results": [],
    }
    print(f"jaxgran continuum benchmark: {a.contacts:.0e} contacts, {jax.default_backend()}")
    for d in (int(x) for x in a.dims.split(",")):
        info["results"].append(bench(d, a.contacts, a.quick))
    info["load_average_after"] = list(os.getloadavg())
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(info, indent=2))
    print()
    print(f"{'case':44s}{'particles':>11s}{'contacts':>10s}{'median s':>10s}{'compile s':>11s}")
    for r in info["results"]:
        for name, e in r["cases"].items():
            comp = f"{e['compile_s']:11.2f}" if "compile_s" in e else f"{'':11s}"
            print(
                f"{r['dimension']}D {name:41s}{r['particles']:11d}{r['contacts']:10d}"
                f"{e['median_s']:10.3f}{comp}"
            )
        print(f"   [C] methods agree to {r['C_methods_rel_diff']:.1e} (relative)")
    print(
        f"load average before/after: {info['load_average_before']} / {info['load_average_after']}"
    )
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
