"""Reading a 1e6-particle LAMMPS dump and building its packing (issue 12: < 10 s).

The dump: a 100 x 100 x 100 simple-cubic block of spheres of spacing 1, each centre moved
by up to 0.01, radius 0.502 (every lattice neighbour overlaps: about 3 contacts a
particle), ``ITEM: ATOMS id type x y z radius`` with the rows in random order (an unsorted
dump), box ``pp pp pp`` of side 100, two frames (the last is read, the first skipped).

Timed (median of the repeats, the first call apart; wall and process CPU time, the latter
a guide on a shared machine):

* ``new free``: :func:`jaxgran.io.read_lammps_dump` (a free packing, contacts detected);
* ``new periodic``: the same with ``periodic="auto"`` (a periodic packing, contacts through
  the images);
* ``main free``: the reader of ``/work/main`` (``jaxgran/io/dem.py`` before issue 12),
  loaded from that file, when present: the baseline, same machine, same run.

Usage::

    python benchmarks/dem_read.py                 # 100^3 = 1e6 particles
    python benchmarks/dem_read.py --side 40 --repeats 2

Writes ``benchmarks/results/dem_read.json`` and prints a table.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import platform
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

from jaxgran.io import read_lammps_dump

RESULTS = Path(__file__).resolve().parent / "results" / "dem_read.json"
MAIN_READER = Path("/work/main/jaxgran/io/dem.py")


def write_dump(path: Path, side: int, seed: int = 0) -> int:
    rng = np.random.default_rng(seed)
    g = np.stack(np.meshgrid(*[np.arange(side)] * 3, indexing="ij"), -1).reshape(-1, 3)
    pos = 0.5 + g + rng.uniform(-0.01, 0.01, g.shape)
    n = len(pos)
    order = rng.permutation(n)
    ids = np.arange(1, n + 1)
    table = np.column_stack([ids[order], np.ones(n), pos[order], np.full(n, 0.502)])
    head = (
        f"ITEM: TIMESTEP\n{{step}}\nITEM: NUMBER OF ATOMS\n{n}\nITEM: BOX BOUNDS pp pp pp\n"
        + f"0 {side}\n" * 3
        + "ITEM: ATOMS id type x y z radius\n"
    )
    with open(path, "w") as f:
        for step in (0, 1000):
            f.write(head.format(step=step))
            np.savetxt(f, table, fmt=["%d", "%d", "%.10g", "%.10g", "%.10g", "%.6g"])
    return n


def _main_reader():
    if not MAIN_READER.exists():
        return None
    spec = importlib.util.spec_from_file_location("jaxgran.io._main_dem", MAIN_READER)
    mod = importlib.util.module_from_spec(spec)
    try:
        spec.loader.exec_module(mod)
    except ImportError:
        return None
    return mod.read_lammps_dump


def _time(fn, repeats: int) -> dict:
    t0 = time.perf_counter()
    p = fn()
    first = time.perf_counter() - t0
    times, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return {
        "first_s": first,
        "median_s": statistics.median(times) if times else first,
        "median_cpu_s": statistics.median(cpu) if cpu else None,
        "contacts": int(p.num_contacts),
        "particles": int(p.num_particles),
    }


def run(side: int, repeats: int) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        f = Path(tmp) / "big.dump"
        t0 = time.perf_counter()
        n = write_dump(f, side)
        write_s = time.perf_counter() - t0
        cases = {
            "new free": lambda: read_lammps_dump(f),
            "new periodic": lambda: read_lammps_dump(f, periodic="auto"),
        }
        old = _main_reader()
        if old is not None:
            cases["main free"] = lambda: old(f)
        out = {"particles": n, "file_MB": f.stat().st_size / 1e6, "write_s": write_s}
        out["cases"] = {name: _time(fn, repeats) for name, fn in cases.items()}
    base = out["cases"].get("main free")
    for c in out["cases"].values():
        c["ratio_to_main"] = c["median_s"] / base["median_s"] if base else None
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--side", type=int, default=100, help="side of the cubic block (side^3)")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    res = run(args.side, args.repeats)
    res["machine"] = {
        "platform": platform.platform(),
        "cpus": os.cpu_count(),
        "load_average": os.getloadavg()[0],
    }
    print(f"{res['particles']} particles, {res['file_MB']:.0f} MB dump (2 frames)")
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores (wall times)")
    head = f"{'case':14s}{'first s':>10s}{'median s':>10s}{'cpu s':>8s}{'contacts':>10s}"
    print(head + f"{'/ main':>8s}")
    for name, c in res["cases"].items():
        ratio = f"{c['ratio_to_main']:.2f}" if c["ratio_to_main"] else "-"
        cpu = c["median_cpu_s"] or float("nan")
        print(
            f"{name:14s}{c['first_s']:10.2f}{c['median_s']:10.2f}{cpu:8.2f}{c['contacts']:10d}"
            f"{ratio:>8s}"
        )
    RESULTS.parent.mkdir(exist_ok=True)
    RESULTS.write_text(json.dumps(res, indent=2))
    print(f"results in {RESULTS}")


if __name__ == "__main__":
    main()
