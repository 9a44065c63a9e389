"""Jamming random periodic disks: the old dense FIRE against the neighbour-list jammer.

Start (both jammers): :func:`jaxgran.periodic.random_jammed`'s, a 50:50 mixture of radii 0.5
and 0.7 placed uniformly at random (by seed) in a square periodic box at packing fraction
0.88; relaxed until every force is below 1e-12 (times eps / sigma). Wall and CPU seconds (all
threads) are both reported: the machine is shared.

* ``old``: the jammer ``jaxgran.periodic.jam`` used up to commit ba8ab7c, kept here as
  ``_old_jam``: FIRE (velocity Verlet, dt_max 0.2) in a ``lax.while_loop`` on the dense
  all-pairs JAX energy (O(N^2) a step); run only up to ``--old-max`` particles.
* ``new``: :func:`jaxgran.periodic.random_jammed` (:mod:`jaxgran.packings.jam`: FIRE over a
  KD-tree neighbour list with ``boxsize``, numpy, O(N) a step).
* ``fast``: ``random_jammed(..., method="fast")`` (:mod:`jaxgran.packings.periodic_fire`: the
  same FIRE and energy, positions by components, ``np.bincount`` scatter, lighter rebuilds,
  the particles sorted by cells for the cache).
* ``newton``: ``random_jammed(..., method="newton")`` (``fast``'s FIRE to max force 1e-6
  eps / sigma, then :mod:`jaxgran.packings.newton_tail`'s Newton tail on the sparse Hessian;
  the row's ``newton_iterations`` counts its steps, ``steps`` FIRE's).
* ``tail``: the Newton tail alone, before and after in one process (``_tail``: from
  ``fast``'s FIRE state at the hand-over, the tail factoring afresh every step against the
  tail with CHOLMOD's analysis kept and inexact steps; CPU seconds of each).
* ``fast_unsorted``: ``fast`` with the particles in the order given (``spatial_order``
  replaced by the identity in its subprocess): the baseline of that sorting.
* ``fast_numpy``: ``fast`` with the numpy force step (``PeriodicHarmonic``'s ``kernel``
  default set to ``"numpy"`` in its subprocess): the baseline of the compiled (numba) step
  that ``fast`` takes where numba imports (the same forces bit for bit, so the same steps).

Each row records FIRE steps, force evaluations (steps + 1), the largest residual force and
it relative to the mean contact force, z, phi, rattlers, wall and CPU seconds and the CPU
milliseconds a step (the robust comparison: step counts of two routes differ by chance,
FIRE trajectories being chaotic at round-off).

Every case runs in its own subprocess with a wall-clock limit (``--timeout``, default
120 s, for the old jammer; ``--new-timeout``, default 1200 s, for the new); a case over it
is reported as such. Usage::

    python benchmarks/jamming.py                        # 512, 2048 (old and new), 1e4, 1e5
    python benchmarks/jamming.py --sizes 512 --old-max 512
    python benchmarks/jamming.py --sizes 100000 --seeds 0   # the lead's 1e5 check
    python benchmarks/jamming.py --sizes 10000 --seeds 0,1,2 --kinds fast,newton
    python benchmarks/jamming.py --sizes 100000 --kinds newton,fast   # the Newton tail at 1e5
    python benchmarks/jamming.py --sizes 10000 --seeds 0,1,2 --kinds tail  # tail before/after
    python benchmarks/jamming.py --sizes 10000 --kinds fast,fast_numpy   # numba vs numpy step

Writes ``benchmarks/results/jamming.json`` (rows of earlier runs that this one does not
measure again are kept) and prints a table. The force-step rows also time the fast route's
step on one thread and on two (the pair list in two halves, ``PeriodicHarmonic.forces``'s
``workers``), numpy's and numba's (``kernel=``) in the same run.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import os
import platform
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jaxgran.packings import fire_kernels, newton_tail, periodic_fire
from jaxgran.packings.jam import SoftSpheres
from jaxgran.packings.periodic_fire import PeriodicHarmonic
from jaxgran.periodic import random_jammed
from jaxgran.periodic_generators import _JAM_SKIN, _NEWTON_SWITCH

RESULTS = Path(__file__).resolve().parent / "results" / "jamming.json"


def _start(n: int, seed: int) -> tuple[np.ndarray, np.ndarray, float]:
    """random_jammed's start: positions (n, 2), radii (n,), box edge."""
    rng = np.random.default_rng(seed)
    rad = np.where(np.arange(n) < n // 2, 0.5, 0.7)
    L = float(np.sqrt(np.sum(np.pi * rad**2) / 0.88))
    return rng.uniform(0.0, L, (n, 2)), rad, L


@functools.partial(jax.jit, static_argnames=("max_steps",))
def _old_fire(x0, radii, box, ftol, *, max_steps: int):
    """The former ``periodic._fire_harmonic`` (eps = 1): dense all-pairs energy and FIRE."""
    sig = radii[:, None] + radii[None, :]
    offdiag = ~jnp.eye(radii.shape[0], dtype=bool)

    def energy(x):
        dx = x[None, :, :] - x[:, None, :]
        dx = dx - box * jnp.round(dx / box)
        r = jnp.sqrt(jnp.where(offdiag, jnp.sum(dx**2, axis=-1), 1.0))
        ov = jnp.where(offdiag & (r < sig), 1.0 - r / sig, 0.0)
        return 0.25 * jnp.sum(ov**2)

    force = jax.grad(lambda x: -energy(x))

    def cond(s):
        return (s[6] < max_steps) & (jnp.max(jnp.abs(s[2])) > ftol)

    def body(s):
        x, v, f, dt, a, npos, it = s
        v = v + 0.5 * dt * f
        x = x + dt * v
        f = force(x)
        v = v + 0.5 * dt * f
        vn, fn = jnp.linalg.norm(v), jnp.linalg.norm(f)
        v_mix = (1.0 - a) * v + a * vn * f / jnp.where(fn > 0, fn, 1.0)
        up = jnp.sum(v * f) > 0
        grow = up & (npos > 5)
        v = jnp.where(up, v_mix, jnp.zeros_like(v))
        dt = jnp.where(grow, jnp.minimum(dt * 1.1, 0.2), jnp.where(up, dt, dt * 0.5))
        a = jnp.where(grow, a * 0.99, jnp.where(up, a, 0.1))
        return x, v, f, dt, a, jnp.where(up, npos + 1, 0), it + 1

    s = (x0, jnp.zeros_like(x0), force(x0), 0.05, 0.1, 0, 0)
    s = jax.lax.while_loop(cond, body, jax.tree.map(jnp.asarray, s))
    return s[0], s[2], s[6]


def _old_jam(n: int, seed: int) -> dict:
    pos, rad, L = _start(n, seed)
    with jax.enable_x64(True):
        x, f, steps = _old_fire(
            jnp.asarray(pos), jnp.asarray(rad), jnp.asarray([L, L]), 1e-12, max_steps=50000
        )
        x, f = np.mod(np.asarray(x), L), np.asarray(f)
    return {"steps": int(steps), "max_force": float(np.abs(f).max()), "x": x}


def _new_jam(n: int, seed: int, method: str = "fire") -> dict:
    res = random_jammed(n, seed=seed, method=method)
    p = res.packing
    a, b = np.asarray(p.contacts).T
    x, rad, cell = np.asarray(p.positions), np.asarray(p.radii), np.asarray(p.cell)
    r = np.linalg.norm(x[b] + np.asarray(p.image) @ cell - x[a], axis=1)
    sig = rad[a] + rad[b]
    typical = float(np.mean(res.energy_scale / sig * (1.0 - r / sig)))  # mean contact force
    return {
        "steps": res.steps,
        "newton_iterations": res.newton_iterations,
        "evaluations": res.steps + 1,
        "max_force": res.max_force,
        "max_relative_force": res.max_force / typical,
        "mean_contact_force": typical,
        "x": np.asarray(p.positions),
        "z": float(p.coordination_number()),
        "phi": float(p.packing_fraction()),
        "rattlers": len(res.rattlers),
    }


def _tail(n: int, seed: int, repeats: int = 3) -> dict:
    """The Newton tail alone, before and after in the same process: ``fast``'s FIRE to the
    hand-over (as ``method="newton"`` starts), then :func:`newton_tail.newton_tail` from
    that state twice, factoring afresh every step (``near=None, cg_iterations=0``: the
    tail as first committed) and with the kept analysis and inexact steps (the default);
    the least CPU seconds (all threads) of ``repeats`` alternating runs of each."""
    pos, rad, L = _start(n, seed)
    Lv = np.array([L, L])
    order = periodic_fire.spatial_order(pos, Lv, 4.0 * float(rad.mean()))
    system = PeriodicHarmonic(rad[order], Lv, _JAM_SKIN * float(rad.mean()), 1.0)
    switch = _NEWTON_SWITCH / (2.0 * float(rad.mean()))
    X, _, steps = periodic_fire.fire(system, pos[order].T.copy(), ftol=switch, max_steps=10**6)
    r = {"steps": steps, "newton_iterations": 0}
    for _ in range(repeats):  # alternating, the least CPU time of each (the machine is shared)
        for name, options in (("fresh", dict(near=None, cg_iterations=0)), ("kept", {})):
            c0, w0 = time.process_time(), time.perf_counter()
            Y, F, ok, st = newton_tail.newton_tail(system, X, ftol=1e-12, **options)
            c, w = time.process_time() - c0, time.perf_counter() - w0
            r[f"tail_{name}_wall_s"] = min(w, r.get(f"tail_{name}_wall_s", w))
            r[f"tail_{name}_cpu_s"] = min(c, r.get(f"tail_{name}_cpu_s", c))
            r[f"tail_{name}"] = {**dataclasses.asdict(st), "converged": ok}
            r["newton_iterations"] = st.iterations
    r["tail_fresh_over_kept"] = r["tail_fresh_cpu_s"] / r["tail_kept_cpu_s"]
    r["x"] = Y.T
    return r


def _case(kind: str, n: int, seed: int, out: str) -> None:
    """One timed case (in a subprocess); writes its JSON (and positions) to ``out``."""
    t0, c0 = time.perf_counter(), time.process_time()
    if kind == "old":
        r = _old_jam(n, seed)
    elif kind == "tail":
        r = _tail(n, seed)
    elif kind == "fast_numpy":  # the fast route with the numpy force step
        PeriodicHarmonic.__init__.__defaults__ = ("numpy",)
        r = _new_jam(n, seed, "fast")
    elif kind == "fast_unsorted":  # the fast route in the given particle order (as before)
        periodic_fire.spatial_order = lambda x, L, cell: np.arange(len(x))
        r = _new_jam(n, seed, "fast")
    else:
        r = _new_jam(n, seed, {"fast": "fast", "newton": "newton"}.get(kind, "fire"))
    r["seconds"] = time.perf_counter() - t0
    r["cpu_seconds"] = time.process_time() - c0  # all threads: the machine is shared
    r["cpu_ms_per_step"] = 1e3 * r["cpu_seconds"] / max(r["steps"], 1)
    r["loadavg_after"] = os.getloadavg()[0]
    r["kernel"] = PeriodicHarmonic(np.ones(2), np.full(2, 9.0), 0.1, 1.0).kernel
    np.save(out + ".npy", r.pop("x"))
    Path(out).write_text(json.dumps(r))


def _run(kind: str, n: int, seed: int, timeout: float, tmp: Path) -> dict:
    out = str(tmp / f"{kind}_{n}_{seed}.json")
    cmd = [sys.executable, __file__, "--case", kind, str(n), str(seed), out]
    try:
        proc = subprocess.run(cmd, timeout=timeout, capture_output=True, text=True)
    except subprocess.TimeoutExpired:
        return {"kind": kind, "n": n, "seed": seed, "seconds": None, "timed_out_after_s": timeout}
    if proc.returncode:  # e.g. ConvergenceError: FIRE ran out of steps
        err = (proc.stderr.strip().splitlines() or ["?"])[-1]
        return {"kind": kind, "n": n, "seed": seed, "seconds": None, "failed": err}
    r = json.loads(Path(out).read_text())
    return {"kind": kind, "n": n, "seed": seed, **r}


def _agreement(tmp: Path, n: int, rad_max: float = 0.7) -> float | None:
    """Largest distance (in diameters of the large disks) between the old and new jammed
    positions, the common translation removed (the minima may differ: FIRE variants)."""
    try:
        a, b = (np.load(tmp / f"{k}_{n}_0.json.npy") for k in ("old", "new"))
    except FileNotFoundError:
        return None
    _, _, L = _start(n, 0)
    d = b - a
    d -= L * np.round(d / L)
    d -= d.mean(axis=0)
    d -= L * np.round(d / L)
    return float(np.abs(d).max() / (2 * rad_max))


def _force_step(n: int, repeats: int = 15) -> dict:
    """One force evaluation over the same neighbour list: numpy (the jammer's) against a
    jitted JAX version (gather, ``segment_sum``); medians, and their largest difference."""
    pos, rad, L = _start(n, 0)
    system = SoftSpheres(rad, np.array([L, L]), 0.48, periodic=True, energy_scale=1.0)
    F_np = system.forces(pos)

    @jax.jit
    def forces(x, i, j, shift, sig, k):
        dx = x[j] - x[i] - shift
        dist = jnp.sqrt(jnp.sum(dx * dx, axis=1))
        f = (k * jnp.maximum(sig - dist, 0.0) / dist)[:, None] * dx
        return jax.ops.segment_sum(f, j, n) - jax.ops.segment_sum(f, i, n)

    with jax.enable_x64(True):
        args = [jnp.asarray(a) for a in (pos, system.i, system.j, system.shift, system.sig)]
        args.append(jnp.asarray(system.k))
        F_jax = np.asarray(forces(*args))
        t_jax = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            forces(*args).block_until_ready()
            t_jax.append(time.perf_counter() - t0)
    t_np = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        system.forces(pos)
        t_np.append(time.perf_counter() - t0)
    med_np, med_jax = float(np.median(t_np)), float(np.median(t_jax))
    return {
        "kind": "force_step",
        "n": n,
        "pairs": len(system.i),
        "numpy_ms": 1e3 * med_np,
        "jax_ms": 1e3 * med_jax,
        "numpy_over_jax": med_np / med_jax,
        "max_rel_diff": float(np.abs(F_jax - F_np).max() / np.abs(F_np).max()),
        **_fast_step(pos, rad, L, repeats),
        **{f"sorted_{k}": v for k, v in _fast_step(*_sorted(pos, rad, L), repeats).items()},
    }


def _sorted(pos, rad, L):
    """The particles in the cell order the jammer relaxes them in (``spatial_order``)."""
    order = periodic_fire.spatial_order(pos, np.array([L, L]), 4.0 * float(rad.mean()))
    return pos[order], rad[order], L


def _fast_step(pos, rad, L, repeats: int) -> dict:
    """The fast route's force step (:class:`PeriodicHarmonic`) on one thread and with the
    pair list cut in two halves on two threads (``workers``), with the numpy step and (where
    numba imports) the compiled one, interleaved; medians (ms), the largest difference of
    one and two threads relative to the largest force, whether numba's forces are numpy's
    bit for bit, and numba's first call (compiling, or loading numba's cache)."""
    kernels = ("numpy", "numba") if fire_kernels.available() else ("numpy",)
    systems = {
        kernel: PeriodicHarmonic(rad, np.array([L, L]), 0.48, 1.0, kernel=kernel)
        for kernel in kernels
    }
    X = pos.T.copy()
    t = {(kernel, w): [] for kernel in kernels for w in ("one", "two")}
    F, first = {}, {}
    with ThreadPoolExecutor(1) as workers:
        for kernel, system in systems.items():
            t0 = time.perf_counter()
            F[kernel] = system.forces(X), system.forces(X, workers)
            first[kernel] = time.perf_counter() - t0
        for _ in range(repeats):
            for kernel in kernels:
                for key, w in (("one", None), ("two", workers)):
                    t0 = time.perf_counter()
                    systems[kernel].forces(X, w)
                    t[kernel, key].append(time.perf_counter() - t0)
    one, two = float(np.median(t["numpy", "one"])), float(np.median(t["numpy", "two"]))
    F1, F2 = F["numpy"]
    r = {
        "fast_one_thread_ms": 1e3 * one,
        "fast_two_threads_ms": 1e3 * two,
        "one_over_two_threads": one / two,
        "two_threads_max_rel_diff": float(np.abs(F2 - F1).max() / np.abs(F1).max()),
        "loadavg": os.getloadavg()[0],
    }
    if "numba" in F:
        nb1, nb2 = float(np.median(t["numba", "one"])), float(np.median(t["numba", "two"]))
        r |= {
            "numba_one_thread_ms": 1e3 * nb1,
            "numba_two_threads_ms": 1e3 * nb2,
            "numpy_over_numba": one / nb1,
            "numba_bitwise": all(map(np.array_equal, F["numba"], F["numpy"])),
            "numba_first_call_s": first["numba"],
        }
    return r


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="512,2048,10000,100000")
    ap.add_argument("--old-max", type=int, default=2048)
    ap.add_argument("--timeout", type=float, default=120.0, help="old jammer's limit, s")
    ap.add_argument("--new-timeout", type=float, default=1200.0, help="new jammer's limit, s")
    ap.add_argument("--seeds", default="0", help="comma-separated seeds of the new routes")
    ap.add_argument("--kinds", default="old,new,fast", help="which jammers to run")
    ap.add_argument("--steps-only", action="store_true", help="only the force-step timings")
    ap.add_argument("--case", nargs=4, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.case:
        kind, n, seed, out = args.case
        return _case(kind, int(n), int(seed), out)
    tmp = RESULTS.parent / "_jamming_tmp"
    tmp.mkdir(parents=True, exist_ok=True)
    rows = []
    seeds = [int(s) for s in args.seeds.split(",")]
    kinds = args.kinds.split(",")
    for n in (int(float(s)) for s in args.sizes.split(",")) if not args.steps_only else ():
        if "old" in kinds and n <= args.old_max:
            rows.append(_run("old", n, 0, args.timeout, tmp))
            print(rows[-1], flush=True)
        for seed in seeds:
            for kind in [k for k in kinds if k != "old"]:
                rows.append(_run(kind, n, seed, args.new_timeout, tmp))
                print(rows[-1], flush=True)
        if "old" in kinds and n <= args.old_max:
            rows.append({"kind": "agreement", "n": n, "max_shift_diameters": _agreement(tmp, n)})
    if RESULTS.exists():  # keep the rows of earlier runs not measured again
        done = {(r["kind"], r["n"], r.get("seed")) for r in rows}
        old = json.loads(RESULTS.read_text())["rows"]
        keep = [r for r in old if (r["kind"], r["n"], r.get("seed")) not in done]
        rows = [r for r in keep if r["kind"] != "force_step"] + rows
    rows += [_force_step(n) for n in (10_000, 100_000)]
    print(rows[-2:], flush=True)
    for f in tmp.iterdir():
        f.unlink()
    tmp.rmdir()
    result = {
        "machine": {
            "platform": platform.platform(),
            "cpus": os.cpu_count(),
            "loadavg_after": os.getloadavg(),
            "jax": jax.__version__,
            "numpy": np.__version__,
        },
        "seeds": seeds,
        "timeout_s": {"old": args.timeout, "new": args.new_timeout},
        "rows": rows,
    }
    RESULTS.write_text(json.dumps(result, indent=2))
    print(
        "\n| N | seed | jammer | wall s | CPU s | FIRE steps | CPU ms/step | max force | "
        "max force / mean contact force | z | phi | rattlers | Newton steps |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        if r["kind"] in ("agreement", "force_step"):
            continue
        if r["seconds"] is not None:
            s = f"{r['seconds']:.1f}"
        else:
            s = f"> {r['timed_out_after_s']:g}" if "failed" not in r else f"failed: {r['failed']}"
        keys = ("cpu_seconds", "steps", "cpu_ms_per_step", "max_force", "max_relative_force")
        keys += ("z", "phi", "rattlers", "newton_iterations")
        cells = [r.get(k) for k in keys]
        cells = ["–" if c is None else (f"{c:.3g}" if isinstance(c, float) else c) for c in cells]
        head = f"| {r['n']} | {r.get('seed', 0)} | {r['kind']} | {s} | "
        print(head + " | ".join(map(str, cells)) + " |")
    for r in rows:
        if r["kind"] == "tail" and r.get("seconds") is not None:
            a, b = r["tail_fresh"], r["tail_kept"]
            print(
                f"Newton tail, {r['n']} disks, seed {r['seed']}: factoring afresh "
                f"{r['tail_fresh_cpu_s']:.3f} CPU s / {r['tail_fresh_wall_s']:.3f} wall s "
                f"({a['iterations']} steps, "
                f"{a['factorizations']} factorizations), analysis kept + inexact steps "
                f"{r['tail_kept_cpu_s']:.3f} CPU s / {r['tail_kept_wall_s']:.3f} wall s "
                f"({b['iterations']} steps, "
                f"{b['factorizations']} factorizations, {b['analyses']} analyses, "
                f"{b['inexact']} inexact / {b['cg']} CG): x{r['tail_fresh_over_kept']:.2f}"
            )
        if r["kind"] == "force_step":
            print(
                f"force step, {r['n']} disks ({r['pairs']} pairs): numpy {r['numpy_ms']:.1f} ms, "
                f"jitted JAX {r['jax_ms']:.1f} ms (numpy / JAX {r['numpy_over_jax']:.2f}); "
                f"fast route one thread {r['fast_one_thread_ms']:.2f} ms, two threads "
                f"{r['fast_two_threads_ms']:.2f} ms (x{r['one_over_two_threads']:.2f}, "
                f"load {r['loadavg']:.1f})"
            )
            if "numba_one_thread_ms" in r:
                print(
                    f"  numba step one thread {r['numba_one_thread_ms']:.2f} ms, two threads "
                    f"{r['numba_two_threads_ms']:.2f} ms (numpy / numba one thread "
                    f"x{r['numpy_over_numba']:.2f}; bit for bit {r['numba_bitwise']}; first "
                    f"call {r['numba_first_call_s']:.2f} s)"
                )
            if "sorted_numba_one_thread_ms" in r:
                print(
                    f"  particles in cell order (the jammer's): numpy one thread "
                    f"{r['sorted_fast_one_thread_ms']:.2f} ms, two threads "
                    f"{r['sorted_fast_two_threads_ms']:.2f} ms; numba one thread "
                    f"{r['sorted_numba_one_thread_ms']:.2f} ms, two threads "
                    f"{r['sorted_numba_two_threads_ms']:.2f} ms (numpy / numba one thread "
                    f"x{r['sorted_numpy_over_numba']:.2f}; bit for bit "
                    f"{r['sorted_numba_bitwise']})"
                )
        elif r["kind"] == "agreement":
            print(f"old vs new, {r['n']} disks: largest shift {r['max_shift_diameters']} diameters")
    print(f"\n(load average after: {os.getloadavg()})")


if __name__ == "__main__":
    main()
