"""Cost of a gradient through the discrete solve against the forward solve (issue 11 item 6).

For each size (2D disks, :func:`jaxgran.packings.large_random_disks`) and each CPU
factorization solver: the median wall time of the forward ``solve_discrete`` (concrete
inputs, every check and the probe included) and of ``jax.value_and_grad`` of the sum of
squared displacements and rotations with respect to ``(kn, ks, G)`` (the forward through the
custom VJP plus the backward pass, which reuses the factor: one more solve and the VJP of the
contact blocks), and their ratio (target: at most 2). First calls (JIT compilation) are
reported apart.

Law ``LinearContactLaw(1000, 100, 100)``; loads: random forces and moments on every
particle (seed 0); the particle nearest the centroid held.

Usage::

    python benchmarks/grad_solve.py                      # 1e4 and 1e5 disks
    python benchmarks/grad_solve.py --sizes 10000 --repeats 5 --solvers direct
    python benchmarks/grad_solve.py --sizes 10000 --solvers --cg-compare   # lineax vs ours

``--cg-compare``: the differentiable CG route (the Jacobi-scaled, masked Hessian-vector
product of :func:`jaxgran.discrete.solve_displacements`) solved by the in-house
:func:`jaxgran.discrete.differentiable_cg` and by ``lineax.CG`` (implicit differentiation,
``pip install lineax``), jitted forward and ``value_and_grad`` over ``(kn, ks, G)``, with
the iterations and the agreement of the two answers.

Writes ``benchmarks/results/grad_solve.json`` and prints a table.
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
import jax.numpy as jnp
import numpy as np

from jaxgran.discrete import differentiable_cg, solve_discrete
from jaxgran.discrete.solvers import available
from jaxgran.io.atomic import atomic_write
from jaxgran.law import LinearContactLaw
from jaxgran.packings import large_random_disks

RESULTS = Path(__file__).resolve().parent / "results" / "grad_solve.json"
LAW = (1000.0, 100.0, 100.0)


def _timed(fn, repeats: int) -> tuple[float, float, object]:
    """(first call, median of ``repeats`` more, last result)."""
    t = time.perf_counter()
    out = fn()
    first = time.perf_counter() - t
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return first, statistics.median(times), out


def run(n: int, solver: str, repeats: int) -> dict:
    p = large_random_disks(n, seed=0)
    N = p.num_particles
    rng = np.random.default_rng(0)
    f, m = rng.normal(size=(N, 2)), rng.normal(size=(N, 1))

    def solve(kn, ks, G):
        return solve_discrete(
            p,
            LinearContactLaw(kn, ks, G),
            forces=f,
            moments=m,
            solver=solver,
            warn_imbalance=False,
        )

    def loss(kn, ks, G):
        s = solve(kn, ks, G)
        return jnp.sum(s.u**2) + jnp.sum(s.omega**2)

    f_first, f_med, sol = _timed(lambda: solve(*LAW), repeats)
    vg = jax.value_and_grad(loss, argnums=(0, 1, 2))

    def grad():
        v, g = vg(*LAW)
        return float(v), [float(x) for x in g]

    with jax.enable_x64(True):
        g_first, g_med, (value, g) = _timed(grad, repeats)
    return dict(
        particles=N,
        contacts=p.num_contacts,
        unknowns=3 * N,
        solver=solver,
        forward_first_s=f_first,
        forward_median_s=f_med,
        grad_first_s=g_first,
        grad_median_s=g_med,
        ratio=g_med / f_med,
        forward_phases=dict(sol.stats.phases),
        loss=value,
        grad=g,
    )


def cg_compare(n: int, repeats: int) -> dict:
    """The in-house differentiable CG against lineax's CG on the same operator (module doc)."""
    import lineax as lx

    from jaxgran.discrete.differentiable import _diag_jax
    from jaxgran.discrete.routes import _hvp, _scaled_masked_hvp

    p = large_random_disks(n, seed=0)
    N = p.num_particles
    rng = np.random.default_rng(0)
    F0 = jnp.asarray(rng.normal(size=3 * N))
    held = np.zeros(3 * N, bool)
    held[:3] = True
    free = jnp.asarray(~held)
    tol = 1e-10

    def system(kn, ks, G):
        law = LinearContactLaw(kn, ks, G)
        args = (p, law, free)
        diag = jax.lax.stop_gradient(_diag_jax(p, law))
        sc = jnp.where(free, 1.0 / jnp.sqrt(jnp.where(diag > 0, diag, 1.0)), 1.0)
        b = sc * jnp.where(free, F0 - _hvp(args, jnp.zeros(3 * N)), 0.0)
        return (lambda v: _scaled_masked_hvp((args, sc), v)), b, sc

    def ours(kn, ks, G):
        A, b, sc = system(kn, ks, G)
        y, (k, rel) = differentiable_cg(A, b, tol=tol, maxiter=30 * N, return_info=True)
        return sc * y, k

    def theirs(kn, ks, G):
        A, b, sc = system(kn, ks, G)
        op = lx.FunctionLinearOperator(
            A, jax.ShapeDtypeStruct(b.shape, b.dtype), tags=lx.positive_semidefinite_tag
        )
        # lineax stops on |r / (atol + rtol |b|)| <= 1 (and the same for the step in y),
        # elementwise; the masked rows have b_i = 0, so rtol alone reads 0/0 as converged:
        # rtol = 0, atol = tol |b|_2 with the 2-norm is the in-house |r|_2 <= tol |b|_2
        atol = jax.lax.stop_gradient(tol * jnp.linalg.norm(b))
        cg = lx.CG(rtol=0.0, atol=atol, norm=jnp.linalg.norm, max_steps=30 * N)
        sol = lx.linear_solve(op, b, cg, throw=False)
        return sc * sol.value, sol.stats["num_steps"]

    row = dict(particles=N, tol=tol)
    for name, fn in (("inhouse", ours), ("lineax", theirs)):
        fwd = jax.jit(fn)
        vg = jax.jit(jax.value_and_grad(lambda *a, fn=fn: jnp.sum(fn(*a)[0] ** 2), (0, 1, 2)))
        with jax.enable_x64(True):
            first, med, (q, it) = _timed(lambda fwd=fwd: jax.block_until_ready(fwd(*LAW)), repeats)
            A, b, sc = system(*LAW)
            y = np.asarray(q) / np.asarray(sc)
            res = float(np.linalg.norm(np.asarray(A(jnp.asarray(y))) - b) / np.linalg.norm(b))
            row.update(
                {
                    f"{name}_forward_s": med,
                    f"{name}_iterations": int(it),
                    f"{name}_relative_residual": res,
                }
            )
            try:
                _, gmed, _ = _timed(lambda vg=vg: jax.block_until_ready(vg(*LAW)), repeats)
                row[f"{name}_grad_s"] = gmed
            except Exception as exc:  # lineax's adjoint solve may not converge (report)
                lines = [ln for ln in str(exc).splitlines() if "Error:" in ln] or [str(exc)]
                row[f"{name}_grad_error"] = lines[-1].strip()[:300]
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[10_000, 100_000])
    ap.add_argument("--solvers", nargs="*", default=["direct", "cholmod"])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", type=Path, default=RESULTS)
    ap.add_argument("--cg-compare", action="store_true", help="lineax CG vs in-house CG")
    args = ap.parse_args(argv)
    solvers = [s for s in args.solvers if available(s)]
    rows = []
    print(f"{'disks':>8} {'solver':>8} {'forward s':>10} {'grad s':>10} {'ratio':>6}")
    for n in args.sizes:
        for s in solvers:
            r = run(n, s, args.repeats)
            rows.append(r)
            print(
                f"{r['particles']:>8} {s:>8} {r['forward_median_s']:>10.3f} "
                f"{r['grad_median_s']:>10.3f} {r['ratio']:>6.2f}",
                flush=True,
            )
    cg_rows = []
    if args.cg_compare:
        for n in args.sizes:
            r = cg_compare(n, args.repeats)
            cg_rows.append(r)
            print(json.dumps(r), flush=True)
    meta = dict(
        jax=jax.__version__,
        backend=jax.default_backend(),
        machine=platform.machine(),
        processor=platform.processor(),
        cpus=os.cpu_count(),
        repeats=args.repeats,
        date=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    )
    args.out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(
        args.out,
        json.dumps({"meta": meta, "rows": rows, "cg_compare": cg_rows}, indent=2),
        overwrite=True,
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
