"""Scaling benchmark (issue 5): 2D 1e3..1e6 disks, 3D 1e3..1e5 spheres.

For each size, in a fresh subprocess per task (so that the peak RSS is per size and task):

* ``assembly``: generation (:mod:`jaxgran.packings.large`), the natural stiffness pattern,
  ``assemble`` (jitted blocks + bincount; first call and a second, warm call), the block
  route of the AMG solver (``block_pattern`` + warm ``assemble_bsr``, checked equal), a
  hand-written vectorized numpy/scipy assembly of the same matrix (``numpy_assemble``,
  checked equal to ``assemble`` to 1e-12), and the dense ``jax.hessian`` route
  (``dense_stiffness``) where it fits;
* one task per solver: :func:`jaxgran.discrete.solve_discrete` with that solver (the
  centroid particle held, random self-equilibrated loads), tolerance 1e-8 for the iterative
  solvers, its phases, iterations and relative residual (PARDISO: ``factor_split``, its
  analysis and numerical factorization in wall and CPU seconds, and how long the factor
  waited for the analysis run ahead).

Usage::

    python benchmarks/scaling.py                       # full run
    python benchmarks/scaling.py --max-2d 1e5 --max-3d 1e4 --solvers direct,cholmod
    # issue 15 item 1: 1e6 disks and 1e5 spheres, the routes beside the plain pyamg baseline
    python benchmarks/scaling.py --sizes 2:1e6,3:1e5 --no-assembly \
        --solvers pyamg,amg,pardiso --out benchmarks/results/scaling_item1.json

``pyamg`` is the plain pyamg route (the baseline): the same scaled matrix, pyamg's
``smoothed_aggregation_solver`` defaults with the rigid-body modes, ``accel="cg"``. Every task
records its wall and CPU (``process_time``, all threads) seconds and the load average; each
row the ratios of every route to ``pyamg`` and to ``amg`` (``ratios``).

Writes ``benchmarks/results/scaling.json`` and ``benchmarks/results/scaling.png``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
SIZES_2D = [1_000, 10_000, 100_000, 1_000_000]
SIZES_3D = [1_000, 10_000, 100_000]
DENSE_MAX_UNKNOWNS = 9_000
TOL = 1e-8


# --------------------------------------------------------------------------- numpy baseline


def numpy_assemble(packing, law) -> sp.csr_matrix:
    """K (n, n) of a packing written directly from the kinematics in numpy (no JAX).

    Per contact c (a, b): ``delta = u_b + w_b x r_bc - u_a - w_a x r_ac``,
    ``theta = w_b - w_a`` (eqns 1-2), i.e. ``delta = Bd q_pair``, ``theta = Bt q_pair``
    with ``q_pair = [u_a, w_a, u_b, w_b]`` (2k,); the block is
    ``Bd^T K^c Bd + Bt^T G^c Bt`` (2k, 2k), ``K^c = kn nn + ks ss (+ kt tt)``,
    ``G^c = G`` (2D) or ``Gn nn + Gs ss + Gt tt`` (3D). Blocks are scattered with
    ``scipy.sparse.coo_matrix(...).tocsr()`` (duplicates summed)."""
    from jaxgran.law import local_frame

    X = np.asarray(packing.positions, dtype=np.float64)
    con = np.asarray(packing.contacts)
    cp = np.asarray(packing.contact_points, dtype=np.float64)
    N, d = X.shape
    M = len(con)
    r = 1 if d == 2 else 3
    k = d + r
    a, b = con[:, 0], con[:, 1]
    r_ac, r_bc = cp - X[a], cp - X[b]
    lv = X[b] - X[a]
    n = lv / np.linalg.norm(lv, axis=1, keepdims=True)

    def per(v):
        return np.broadcast_to(np.asarray(v, dtype=np.float64), (M,))[:, None, None]

    s, t = (np.asarray(v) for v in local_frame(n))
    outer = lambda v: v[:, :, None] * v[:, None, :]  # noqa: E731
    if d == 2:
        K = per(law.kn) * outer(n) + per(law.ks) * outer(s)
        G = per(law.Gt)
    else:
        K = per(law.kn) * outer(n) + per(law.ks) * outer(s) + per(law.kt) * outer(t)
        G = per(law.Gn) * outer(n) + per(law.Gs) * outer(s) + per(law.Gt) * outer(t)

    def C(rv):  # d(w x r)/dw: (M, d, r)
        if d == 2:
            return np.stack([-rv[:, 1], rv[:, 0]], 1)[:, :, None]
        z = np.zeros(M)
        x, y, w = rv[:, 0], rv[:, 1], rv[:, 2]
        S = np.stack([z, -w, y, w, z, -x, -y, x, z], 1).reshape(M, 3, 3)  # r x . = S(r)
        return -S  # w x r = -r x w

    eye_d = np.broadcast_to(np.eye(d), (M, d, d))
    Bd = np.concatenate([-eye_d, -C(r_ac), eye_d, C(r_bc)], axis=2)  # (M, d, 2k)
    Bt = np.zeros((M, r, 2 * k))
    Bt[:, :, d:k] = -np.eye(r)
    Bt[:, :, k + d :] = np.eye(r)
    H = np.einsum("mip,mij,mjq->mpq", Bd, K, Bd) + np.einsum("mip,mij,mjq->mpq", Bt, G, Bt)
    dof = (con[:, :, None] * k + np.arange(k)).reshape(M, 2 * k)
    rows = np.broadcast_to(dof[:, :, None], H.shape).reshape(-1)
    cols = np.broadcast_to(dof[:, None, :], H.shape).reshape(-1)
    return sp.coo_matrix((H.reshape(-1), (rows, cols)), shape=(N * k, N * k)).tocsr()


# --------------------------------------------------------------------------- one task


def _peak_rss_gib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20  # KiB on Linux


def _generate(d: int, n: int):
    from jaxgran.packings.large import large_random_disks, large_random_spheres

    t = time.perf_counter()
    p = (large_random_disks if d == 2 else large_random_spheres)(n, seed=0)
    return p, time.perf_counter() - t


def _law(d: int):
    from jaxgran.law import LinearContactLaw

    return LinearContactLaw(kn=1.0, ks=0.5, G=0.05)


def task_assembly(d: int, n: int) -> dict:
    import jax

    jax.config.update("jax_enable_x64", True)
    from jaxgran.discrete import assemble, dense_stiffness, stiffness_pattern

    p, t_gen = _generate(d, n)
    law = _law(d)
    out = dict(
        particles=p.num_particles,
        contacts=p.num_contacts,
        unknowns=p.num_particles * (3 if d == 2 else 6),
        coordination=2 * p.num_contacts / p.num_particles,
        generate_s=t_gen,
    )
    t = time.perf_counter()
    pat = stiffness_pattern(p)
    out["pattern_s"] = time.perf_counter() - t
    t = time.perf_counter()
    K = assemble(pat, p, law)
    out["assemble_first_s"] = time.perf_counter() - t
    t = time.perf_counter()
    K = assemble(pat, p, law)
    out["assemble_s"] = time.perf_counter() - t
    out["pattern_plus_assemble_s"] = out["pattern_s"] + out["assemble_s"]
    out["nnz"] = int(K.nnz)
    # the block (BSR) route that solver="amg" uses: block pattern + assemble_bsr
    from jaxgran.discrete import assemble_bsr, block_pattern

    t = time.perf_counter()
    bpat = block_pattern(p)
    out["block_pattern_s"] = time.perf_counter() - t
    assemble_bsr(bpat, p, law)
    t = time.perf_counter()
    Kb = assemble_bsr(bpat, p, law)
    out["assemble_bsr_s"] = time.perf_counter() - t
    out["block_pattern_plus_assemble_bsr_s"] = out["block_pattern_s"] + out["assemble_bsr_s"]
    out["bsr_vs_assemble_max_rel_diff"] = float(abs(Kb.tocsr() - K).max() / abs(K).max())
    del Kb
    t = time.perf_counter()
    K1 = numpy_assemble(p, law)
    out["numpy_assemble_s"] = time.perf_counter() - t
    out["numpy_vs_assemble_max_rel_diff"] = float(abs(K - K1).max() / abs(K).max())
    del K1
    out["assembly_speedup_vs_numpy"] = out["numpy_assemble_s"] / out["assemble_s"]
    out["bsr_speedup_vs_numpy"] = out["numpy_assemble_s"] / out["assemble_bsr_s"]
    if out["unknowns"] <= DENSE_MAX_UNKNOWNS:
        dense_stiffness(p, law)  # compile
        t = time.perf_counter()
        Kd = dense_stiffness(p, law)
        out["dense_hessian_s"] = time.perf_counter() - t
        out["dense_vs_assemble_max_rel_diff"] = float(np.abs(Kd - K.toarray()).max() / abs(K).max())
    # a size-3 (1e3 particles) pattern computation for 2D 3e3 is not needed
    if out["unknowns"] <= DENSE_MAX_UNKNOWNS and d == 2 and n == 1000:
        p3, _ = _generate(d, 3000)
        dense_stiffness(p3, law)
        t = time.perf_counter()
        dense_stiffness(p3, law)
        out["dense_hessian_3000_s"] = time.perf_counter() - t
    out["peak_rss_gib"] = _peak_rss_gib()
    return out


def balanced_loads(p, rng) -> tuple[np.ndarray, np.ndarray]:
    """Random self-equilibrated loads: forces (N, d) and moments (N, r) with zero net force
    and zero net moment about the origin (so the held centroid particle carries nothing)."""
    N, d = p.num_particles, p.dim
    X = np.asarray(p.positions)
    f = rng.standard_normal((N, d))
    f -= f.mean(axis=0)
    m = rng.standard_normal((N, 1 if d == 2 else 3))
    mom = X[:, 0] * f[:, 1] - X[:, 1] * f[:, 0] if d == 2 else np.cross(X, f)
    net = (m.sum(axis=0) + mom.sum(axis=0).reshape(-1)) / N
    return f, m - net


def task_solver(d: int, n: int, solver: str) -> dict:
    import jax

    jax.config.update("jax_enable_x64", True)
    from jaxgran.discrete import solve_discrete

    p, t_gen = _generate(d, n)
    law = _law(d)
    rng = np.random.default_rng(1)
    f, m = balanced_loads(p, rng)
    load0 = os.getloadavg()[0]
    t, c = time.perf_counter(), time.process_time()
    sol = solve_discrete(p, law, forces=f, moments=m, solver=solver, tol=TOL, warn_imbalance=False)
    wall, cpu = time.perf_counter() - t, time.process_time() - c
    st = sol.stats
    ph = st.phase_times()
    return dict(
        solver=st.solver,
        particles=p.num_particles,
        generate_s=t_gen,
        solve_discrete_s=wall,
        solve_discrete_cpu_s=cpu,
        load_average=(load0, os.getloadavg()[0]),
        assembly_s=ph.get("blocks", 0.0) + ph.get("pattern", 0.0) + ph.get("assembly", 0.0),
        linear_solve_s=ph.get("factor", 0.0) + ph.get("probe", 0.0) + ph.get("solve", 0.0),
        phases_s=ph,
        factor_split=_factor_split(st.info),
        iterations=st.iterations,
        residual=st.residual,
        equilibrium_residual=float(sol.residual),
        status=st.status,
        info=st.info,
        peak_rss_gib=_peak_rss_gib(),
    )


def _factor_split(info: str) -> dict:
    """PARDISO's analysis (ordering + symbolic) and numerical factorization, wall and CPU
    seconds, from its info line (``{}`` for the other routes): what the ``factor`` phase
    holds."""
    out = {}
    for name, wall, cpu in re.findall(r"(analysis|factor) ([\d.]+) s \(([\d.]+) CPU s\)", info):
        out[name] = dict(wall=float(wall), cpu=float(cpu))
    wait = re.search(r"analysis ahead, waited ([\d.]+) s", info)
    if wait:  # the analysis ran in a thread beside the blocks and the assembly
        out["analysis_wait_wall"] = float(wait.group(1))
    return out


def scaled_system(p, law):
    """The system ``solve_discrete``'s matrix routes solve: K (natural order) with the
    particle nearest the centroid held, Jacobi-scaled ``A = S K_ff S`` (1 on the held dofs),
    and the right-hand side ``S F`` of :func:`balanced_loads`. Returns ``(A, b, sc)``."""
    from jaxgran.discrete import assemble, stiffness_pattern

    k = 3 if p.dim == 2 else 6
    K = assemble(stiffness_pattern(p), p, law).tocsr()
    X = np.asarray(p.positions)
    c = int(np.argmin(np.linalg.norm(X - X.mean(axis=0), axis=1)))
    free = np.ones(K.shape[0], bool)
    free[c * k : (c + 1) * k] = False
    dg = K.diagonal()
    sc = np.where(free, 1.0 / np.sqrt(np.where(free, dg, 1.0)), 1.0)
    S = sp.diags(sc * free)
    A = sp.csr_matrix(S @ K @ S + sp.diags((~free).astype(float)))
    A.sort_indices()
    f, m = balanced_loads(p, np.random.default_rng(1))
    F = np.concatenate([f, m], axis=1).reshape(-1)
    return A, sc * np.where(free, F, 0.0), sc


def task_pyamg(d: int, n: int) -> dict:
    """The plain pyamg route (the baseline of issue 15): the same scaled matrix as
    ``solve_discrete``'s matrix routes, ``pyamg.smoothed_aggregation_solver`` with its
    defaults and the rigid-body modes as ``B``, then ``ml.solve(b, tol, accel="cg")``."""
    import jax

    jax.config.update("jax_enable_x64", True)
    import pyamg

    from jaxgran.discrete.amg import rigid_body_modes

    p, t_gen = _generate(d, n)
    law = _law(d)
    load0 = os.getloadavg()[0]
    t, c = time.perf_counter(), time.process_time()
    A, b, sc = scaled_system(p, law)
    t_asm, c_asm = time.perf_counter() - t, time.process_time() - c
    B = rigid_body_modes(np.asarray(p.positions)) / sc[:, None]
    t1, c1 = time.perf_counter(), time.process_time()
    ml = pyamg.smoothed_aggregation_solver(A, B=B)
    t_setup, c_setup = time.perf_counter() - t1, time.process_time() - c1
    t1, c1 = time.perf_counter(), time.process_time()
    res: list[float] = []
    x = ml.solve(b, tol=TOL, accel="cg", maxiter=1000, residuals=res)
    t_solve, c_solve = time.perf_counter() - t1, time.process_time() - c1
    return dict(
        solver="pyamg (plain)",
        particles=p.num_particles,
        generate_s=t_gen,
        solve_discrete_s=t_asm + t_setup + t_solve,
        solve_discrete_cpu_s=c_asm + c_setup + c_solve,
        load_average=(load0, os.getloadavg()[0]),
        assembly_s=t_asm,
        linear_solve_s=t_setup + t_solve,
        phases_s=dict(assembly=t_asm, setup=t_setup, solve=t_solve),
        cpu_s=dict(assembly=c_asm, setup=c_setup, solve=c_solve),
        iterations=len(res) - 1,
        residual=float(np.linalg.norm(A @ x - b) / np.linalg.norm(b)),
        status="converged" if np.linalg.norm(A @ x - b) <= TOL * np.linalg.norm(b) else "failed",
        info=str(ml).splitlines()[0] if str(ml) else "",
        operator_complexity=float(ml.operator_complexity()),
        peak_rss_gib=_peak_rss_gib(),
    )


def _ratios(row: dict) -> None:
    """Each route's wall and CPU seconds over the plain pyamg route's and over
    ``solver="amg"``'s, measured in the same run (``row["ratios"]``)."""
    sv = row["solvers"]
    out = {}
    for base in ("pyamg", "amg"):
        ref = sv.get(base, {})
        if "solve_discrete_s" not in ref:
            continue
        for name, v in sv.items():
            if "solve_discrete_s" in v and name != base:
                out[f"{name}/{base}"] = dict(
                    wall=v["solve_discrete_s"] / ref["solve_discrete_s"],
                    cpu=v.get("solve_discrete_cpu_s", float("nan"))
                    / ref.get("solve_discrete_cpu_s", float("nan")),
                )
    row["ratios"] = out


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


# --------------------------------------------------------------------------- driver


def _run_sub(args: list[str], timeout: float) -> dict:
    cmd = [sys.executable, __file__, "--task", *args]
    t = time.perf_counter()
    try:
        cp = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return dict(status="timeout", timeout_s=timeout)
    if cp.returncode != 0:
        return dict(status="error", stderr=cp.stderr[-2000:], wall_s=time.perf_counter() - t)
    return json.loads(cp.stdout.strip().splitlines()[-1])


def _fit_exponent(ns, ts):
    ns, ts = np.asarray(ns, float), np.asarray(ts, float)
    ok = np.isfinite(ts) & (ts > 0)
    if ok.sum() < 2:
        return float("nan")
    return float(np.polyfit(np.log(ns[ok]), np.log(ts[ok]), 1)[0])


def plot(res: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5))
    for ax, dim in zip(axes, ("2", "3"), strict=True):
        rows = [r for r in res["rows"] if str(r["dim"]) == dim]
        series = {"assemble": [], "assemble_bsr": [], "numpy assembly": [], "dense hessian": []}
        for r in rows:
            a = r.get("assembly", {})
            N = a.get("particles")
            if N is None:
                continue
            series["assemble"].append((N, a.get("pattern_plus_assemble_s")))
            series["assemble_bsr"].append((N, a.get("block_pattern_plus_assemble_bsr_s")))
            series["numpy assembly"].append((N, a.get("numpy_assemble_s")))
            if "dense_hessian_s" in a:
                series["dense hessian"].append((N, a["dense_hessian_s"]))
            for s, v in r.get("solvers", {}).items():
                if v.get("status") == "converged":
                    series.setdefault(f"solve_discrete[{s}]", []).append(
                        (v["particles"], v["solve_discrete_s"])
                    )
        for name, pts in series.items():
            pts = [(x, y) for x, y in pts if y]
            if not pts:
                continue
            x, y = zip(*pts, strict=True)
            e = _fit_exponent(x, y)
            lab = f"{name} (N^{e:.2f})" if np.isfinite(e) else name
            ax.loglog(x, y, "o-", label=lab)
        ax.set_xlabel("particles N")
        ax.set_ylabel("time (s)")
        ax.set_title(f"{dim}D")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main(argv=None) -> None:
    from jaxgran.runtime import configure_xla_cpu

    configure_xla_cpu()  # jaxlib's CPU hang (jaxgran.runtime): before the first computation
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--max-2d", type=float, default=1e6)
    ap.add_argument("--max-3d", type=float, default=1e5)
    ap.add_argument(
        "--solvers",
        default="direct,cholmod,amg,cg",
        help="comma-separated: direct, cholmod, pardiso, amg, cg, and pyamg (the plain "
        "pyamg baseline on the same matrix)",
    )
    ap.add_argument(
        "--sizes",
        default=None,
        help="only these cases, e.g. 2:1e6,3:1e5 (dim:particles); overrides --max-2d/--max-3d",
    )
    ap.add_argument("--no-assembly", action="store_true", help="skip the assembly task")
    ap.add_argument("--cg-max", type=float, default=1e5, help="largest N for CPU cg")
    ap.add_argument("--timeout", type=float, default=600.0, help="per task, seconds")
    ap.add_argument("--out", default=str(RESULTS / "scaling.json"))
    ap.add_argument("--task", nargs="+", help=argparse.SUPPRESS)
    a = ap.parse_args(argv)
    if a.task:
        kind, d, n = a.task[0], int(a.task[1]), int(a.task[2])
        if kind == "assembly":
            out = task_assembly(d, n)
        elif a.task[3] == "pyamg":
            out = task_pyamg(d, n)
        else:
            out = task_solver(d, n, a.task[3])
        print(json.dumps(out))
        return
    solvers = [s for s in a.solvers.split(",") if s]
    rows = []
    plan = [(2, n) for n in SIZES_2D if n <= a.max_2d] + [(3, n) for n in SIZES_3D if n <= a.max_3d]
    if a.sizes:
        plan = [(int(c.split(":")[0]), int(float(c.split(":")[1]))) for c in a.sizes.split(",")]
    for d, n in plan:
        asm = {} if a.no_assembly else _run_sub(["assembly", str(d), str(n)], a.timeout)
        row = dict(dim=d, n=n, assembly=asm)
        row["solvers"] = {}
        for s in solvers:
            if s == "cg" and n > a.cg_max:
                row["solvers"][s] = dict(status="skipped", why=f"N > --cg-max {a.cg_max:g}")
                continue
            row["solvers"][s] = _run_sub(["solver", str(d), str(n), s], a.timeout)
        _ratios(row)
        rows.append(row)
        _print_row(row)
    import jax

    res = dict(
        meta=dict(
            machine=platform.platform(),
            processor=platform.processor(),
            cpu_model=_cpu_model(),
            affinity=len(os.sched_getaffinity(0)),
            argv=sys.argv[1:],
            cpu_count=os.cpu_count(),
            mem_total_gib=os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30,
            load_average_at_end=os.getloadavg(),
            jax=jax.__version__,
            backend=jax.default_backend(),
            tol=TOL,
            pypardiso=_version("pypardiso"),
            mkl=_version("mkl"),
            pyamg=_version("pyamg"),
            note="seconds; peak_rss_gib per subprocess (ru_maxrss); assemble_s is a warm "
            "call (assemble_first_s includes JIT); solve_discrete_s includes JIT of blocks "
            "and post-processing (one call per fresh process)",
        ),
        rows=rows,
    )
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps(res, indent=1))
    try:
        plot(res, Path(a.out).with_suffix(".png"))
    except Exception as exc:  # noqa: BLE001
        print("plot failed:", exc)


def _version(dist: str) -> str | None:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version(dist)
    except PackageNotFoundError:
        return None


def _print_row(row: dict) -> None:
    a = row["assembly"]
    print(
        f"  load {os.getloadavg()[0]:.1f}; ratios: "
        + ", ".join(
            f"{k} wall {v['wall']:.2f} cpu {v['cpu']:.2f}" for k, v in row["ratios"].items()
        ),
        flush=True,
    )
    print(
        f"{row['dim']}D n={row['n']:>8}: N={a.get('particles')} M={a.get('contacts')} "
        f"gen {a.get('generate_s', float('nan')):.2f}s pattern+assemble "
        f"{a.get('pattern_plus_assemble_s', float('nan')):.2f}s numpy "
        f"{a.get('numpy_assemble_s', float('nan')):.2f}s dense "
        f"{a.get('dense_hessian_s', float('nan')):.2f}s rss {a.get('peak_rss_gib', 0):.2f}GiB",
        flush=True,
    )
    for s, v in row["solvers"].items():
        if "solve_discrete_s" in v:
            print(
                f"    {s:8s} total {v['solve_discrete_s']:7.2f}s asm {v['assembly_s']:6.2f}s "
                f"solve {v['linear_solve_s']:7.2f}s it {v['iterations']:5d} res "
                f"{v['residual']:.2e} rss {v['peak_rss_gib']:.2f}GiB {v['status']} cpu "
                f"{v.get('solve_discrete_cpu_s', float('nan')):.1f}s",
                flush=True,
            )
        else:
            print(f"    {s:8s} {v.get('status')} {v.get('why', '')}{v.get('stderr', '')[-300:]}")


if __name__ == "__main__":
    main()
