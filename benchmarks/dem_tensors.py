"""Benchmark: [C] and the moduli of a 1e5-particle Hertz-Mindlin state, with prestress.

The state: :func:`jaxgran.packings.large_random_spheres` (or ``--dim 2``: disks) sets the
centres; the radii are scaled by the smallest factor that makes every contact of the
generator overlap, and contacts are detected again from the geometry, so every contact has
an overlap ``delta_0 > 0``. The law: :class:`jaxgran.laws.HertzMindlin` from glass-like
materials (E = 70 GPa, nu = 0.22, per particle: two materials at random) with small
rolling springs, and :func:`jaxgran.laws.prestressed` (the state's Hertz forces, so the
geometric stiffness enters).

Timed (median of ``--repeats`` after a warm-up; compile time reported apart):

* ``law``: ``[C] = (1/V) sum_c (B_c^T S_c B_c + B^l_c^T Kg_c B^l_c)`` through the operator
  layer (:func:`jaxgran.operators.tangent`, ``strain_operator``, ``branch_strain_operator``,
  ``constitutive_from_blocks``) in jitted chunks of contacts, then the relaxed moduli
  (:func:`jaxgran.moduli.moduli_from_C`) -- the prestressed law end to end;
* ``law_no_prestress``: the same without the geometric term;
* ``baseline``: :func:`jaxgran.constitutive_matrix` of the :class:`~jaxgran.LinearContactLaw`
  with the same per-contact constants (today's [C] path, equal to ``law_no_prestress``: the
  largest relative difference is reported).

Target: < 30 s for 1e5 particles on 2 CPU cores. Run ``python benchmarks/dem_tensors.py
[--n 100000] [--dim 3] [--repeats 3] [--chunk 16384]``; writes
``benchmarks/results/dem_tensors.json`` and prints a table.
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

jax.config.update("jax_enable_x64", True)

from jaxgran import constitutive_matrix  # noqa: E402
from jaxgran.law import LinearContactLaw, take_contacts  # noqa: E402
from jaxgran.laws import HertzMindlin, prestressed  # noqa: E402
from jaxgran.moduli import moduli_from_C  # noqa: E402
from jaxgran.operators import (  # noqa: E402
    branch_strain_operator,
    constitutive_from_blocks,
    strain_operator,
    tangent,
)
from jaxgran.packing import Packing  # noqa: E402
from jaxgran.packings import large_random_disks, large_random_spheres  # noqa: E402

OUT = Path(__file__).resolve().parent / "results" / "dem_tensors.json"


def hertz_state(n: int, dim: int, seed: int = 0) -> Packing:
    """Centres of the large generator, radii scaled so that its contacts all overlap."""
    gen = (large_random_spheres if dim == 3 else large_random_disks)(n, 1e-3, seed=seed)
    x, rad = np.asarray(gen.positions), np.asarray(gen.radii)
    a, b = np.asarray(gen.contacts).T
    ratio = np.linalg.norm(x[b] - x[a], axis=1) / (rad[a] + rad[b])
    return Packing.from_arrays(x, rad * 1.001 * ratio.max(), volume=float(gen.volume))


def chunked(pk: Packing, law, chunk: int):
    """(index, weight) arrays of fixed size ``chunk`` covering the contacts (the last padded
    with contact 0 at weight 0): every chunk has the same shapes, one compilation."""
    m = pk.num_contacts
    nch = -(-m // chunk)
    idx = np.zeros(nch * chunk, np.int64)
    idx[:m] = np.arange(m)
    w = np.zeros(nch * chunk)
    w[:m] = 1.0
    return idx.reshape(nch, chunk), w.reshape(nch, chunk)


def _sub_packing(pk: Packing, index):
    leaves, tree = jax.tree_util.tree_flatten(pk)  # positions, radii, contacts, points, V, O
    leaves[2], leaves[3] = leaves[2][index], leaves[3][index]
    return jax.tree_util.tree_unflatten(tree, leaves)


@jax.jit
def _chunk_C(pk, law, index, weight):
    sub, lw = _sub_packing(pk, index), take_contacts(law, index)
    S, Kg = tangent(lw, sub)
    S = S * weight[:, None, None]
    if Kg is None:
        return constitutive_from_blocks(strain_operator(sub), S, 1.0)
    Kg = Kg * weight[:, None, None]
    return constitutive_from_blocks(strain_operator(sub), S, 1.0, branch_strain_operator(sub), Kg)


def law_C_and_moduli(pk: Packing, law, chunk: int):
    idx, w = chunked(pk, law, chunk)
    C = sum(_chunk_C(pk, law, jnp.asarray(i), jnp.asarray(v)) for i, v in zip(idx, w, strict=True))
    C = np.asarray(C) / float(pk.volume)
    mod = {
        k: float(v) for k, v in moduli_from_C(jnp.asarray(C), pk.dim).items() if "voigt" not in k
    }
    return C, mod


def linear_equivalent(law: HertzMindlin, pk: Packing) -> LinearContactLaw:
    kn, kt = law.tangent_constants(pk)
    return LinearContactLaw(np.asarray(kn), np.asarray(kt), law.rolling, Gn=law.twisting)


def timed(fn, repeats: int):
    t0 = time.perf_counter()
    out = fn()
    first = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return out, first, statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=float, default=1e5)
    ap.add_argument("--dim", type=int, default=3)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--chunk", type=int, default=16384)
    ap.add_argument("--out", default=str(OUT))
    args = ap.parse_args()
    t0 = time.perf_counter()
    pk = hertz_state(int(args.n), args.dim)
    build_s = time.perf_counter() - t0
    rng = np.random.default_rng(1)
    mat = rng.integers(0, 2, pk.num_particles)
    E, nu = np.array([70e9, 60e9]), np.array([0.22, 0.25])
    t0 = time.perf_counter()
    hm = HertzMindlin.from_materials(pk, E, nu, material=mat, rolling=1e-3 * 70e9 * 1e-9)
    law = prestressed(hm, pk)
    law_s = time.perf_counter() - t0
    rows = {}
    (C, mod), first, med = timed(lambda: law_C_and_moduli(pk, law, args.chunk), args.repeats)
    rows["law"] = {"first_s": first, "median_s": med, "moduli": mod}
    (C0, mod0), first, med = timed(lambda: law_C_and_moduli(pk, hm, args.chunk), args.repeats)
    rows["law_no_prestress"] = {"first_s": first, "median_s": med, "moduli": mod0}
    lin = linear_equivalent(hm, pk)
    Cb, first, med = timed(lambda: np.asarray(constitutive_matrix(pk, lin)), args.repeats)
    rows["baseline"] = {"first_s": first, "median_s": med}
    diff = float(np.abs(C0 - Cb).max() / np.abs(Cb).max())
    prestress_effect = float(np.abs(C - C0).max() / np.abs(C0).max())
    a = np.asarray(pk.contacts)[:, 0]
    result = {
        "machine": {
            "platform": platform.platform(),
            "cpus": os.cpu_count(),
            "loadavg_after": os.getloadavg(),
            "jax": jax.__version__,
        },
        "particles": pk.num_particles,
        "contacts": pk.num_contacts,
        "dim": pk.dim,
        "overlap_over_radius": {
            "median": float(np.median(-np.asarray(pk.gaps) / np.asarray(pk.radii)[a])),
            "max": float(np.max(-np.asarray(pk.gaps) / np.asarray(pk.radii)[a])),
        },
        "build_state_s": build_s,
        "law_and_forces_s": law_s,
        "rows": rows,
        "no_prestress_vs_baseline_max_rel_diff": diff,
        "prestress_change_of_C_rel": prestress_effect,
        "law_over_baseline": rows["law"]["median_s"] / rows["baseline"]["median_s"],
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2))
    print(f"{pk.num_particles} particles, {pk.num_contacts} contacts ({pk.dim}D)")
    print("| case | first s (incl. compile) | median s |")
    print("|---|---|---|")
    for k, r in rows.items():
        print(f"| {k} | {r['first_s']:.2f} | {r['median_s']:.2f} |")
    print(f"no-prestress law vs baseline [C]: max rel diff {diff:.2e}")
    print(f"prestress changes [C] by {prestress_effect:.2e} (relative)")
    print(f"moduli (prestressed): {mod}")
    print(f"(load average after: {os.getloadavg()})")


if __name__ == "__main__":
    main()
