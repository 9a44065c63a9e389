"""Gradients along a load path (issue 13, item 5): the adjoint sweep against the forward one.

Geometry: a jittered periodic hexagonal lattice (``jaxgran.periodic.jittered_hexagonal``,
jitter 0.02 diameters, contacts taken as touching: ``gaps="zero"``), ``--units`` 39: 3042
disks, as ``benchmarks/incremental.py``. Law: kn = 1, ks = 0.5, G = 0.05, mu = 0.2, mu_r =
0.1 (scalars: the forward sweep takes scalar parameters only). Path: isotropic compression
to p = 1e-3 kn (one increment, not timed), then biaxial compression along y at constant
lateral stress, ``--steps`` increments (default 20) to an axial strain of -4e-3 (``--strain``;
from the 6th increment on 15-75 % of the contacts slide: the tangent is not symmetric).

Timed, in the same run, after a warm-up path of one increment in every mode (JIT
compilation excluded):

* ``plain``: the path alone (``tangent_steps=()``), the baseline;
* ``forward``: the path carrying the forward sweep for mu, kn, ks, G
  (``sensitivities=``: one solve per parameter per increment); its overhead is the time
  beyond ``plain``;
* ``adjoint``: the path recorded on a :class:`~jaxgran.incremental.PathTape` (the
  overhead of recording beyond ``plain``) plus :func:`~jaxgran.incremental.path_gradient`
  for the same four parameters (one transposed solve per increment), and again with
  ``per_contact=True`` (dJ/dkn_c for every contact: one backward pass; the forward sweep
  would need one solve per contact per increment -- its cost is estimated from the measured
  per-parameter cost, not run).

Objective: sigma_yy at the last step plus the peak sigma_xy. The gradients of the two
sweeps are compared (relative difference). Medians of ``--repeats`` runs.

Usage::

    python benchmarks/path_gradient.py              # ~3000 disks, 20 increments
    python benchmarks/path_gradient.py --units 71   # ~1e4 disks

Writes ``benchmarks/results/path_gradient.json`` (``path_gradient_<units>.json`` for other
sizes) and prints a table.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import numpy as np

from jaxgran.incremental import (
    FrictionalLaw,
    Objective,
    PathTape,
    biaxial,
    isotropic,
    load_path,
    path_gradient,
)
from jaxgran.periodic import jittered_hexagonal

RESULTS = Path(__file__).resolve().parent / "results"
NAMES = ("mu", "kn", "ks", "G")


def _objective(d: int = 2):
    w = np.zeros((d, d))
    w[1, 1] = 1.0
    return Objective.at(-1, sigma=w) + Objective.peak_stress(0, 1)


def _forward_value(r, obj) -> dict:
    """J's derivatives from the forward sweep's dsigma (the same terms as ``obj``)."""
    terms = obj.resolved(r.sigma)
    return {p: float(sum(np.sum(w * r.dsigma[p][s]) for s, _, w in terms)) for p in NAMES}


def _timed(fn):
    t0 = time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, out


def run(units: int, steps: int, repeats: int, strain: float = 4e-3) -> dict:
    pk = jittered_hexagonal(units, units, jitter=0.02, gap_tolerance=0.04, seed=0)
    law = FrictionalLaw(kn=1.0, ks=0.5, G=0.05, mu=0.2, mu_r=0.1)
    p = 1e-3
    kw = dict(gaps="zero", tangent_steps=())
    pre = load_path(pk, law, [isotropic(p, steps=1)], **kw)
    kw["state"] = pre.final_state
    obj = _objective()
    # warm-up: one increment in every mode (compilation)
    warm = [biaxial(-strain / steps, -p, steps=1)]
    load_path(pk, law, warm, sensitivities=NAMES, **kw)
    tape = PathTape()
    load_path(pk, law, warm, tape=tape, **kw)
    path_gradient(tape, obj, NAMES)
    path_gradient(tape, obj, ("kn",), per_contact=True)
    path = [biaxial(-strain, -p, steps=steps)]
    rows = {k: [] for k in ("plain", "forward", "record", "backward", "backward_per_contact")}
    for _ in range(repeats):
        t, r0 = _timed(lambda: load_path(pk, law, path, **kw))
        rows["plain"].append(t)
        t, rf = _timed(lambda: load_path(pk, law, path, sensitivities=NAMES, **kw))
        rows["forward"].append(t)
        tape = PathTape()
        t, ra = _timed(lambda tp=tape: load_path(pk, law, path, tape=tp, **kw))
        rows["record"].append(t)
        t, ga = _timed(lambda tp=tape: path_gradient(tp, obj, NAMES))
        rows["backward"].append(t)
        t, gc = _timed(lambda tp=tape: path_gradient(tp, obj, ("kn",), per_contact=True))
        rows["backward_per_contact"].append(t)
    med = {k: float(np.median(v)) for k, v in rows.items()}
    fwd = _forward_value(rf, obj)
    rel = {q: abs(ga[q] - fwd[q]) / max(abs(fwd[q]), 1e-300) for q in NAMES}
    forward_over = med["forward"] - med["plain"]
    adjoint_over = med["record"] - med["plain"] + med["backward"]
    per_param = forward_over / len(NAMES)
    M = pk.num_contacts
    return {
        "particles": pk.num_particles,
        "contacts": M,
        "increments": steps,
        "repeats": repeats,
        "axial_strain": -strain,
        "final_sliding_fraction": float(r0.sliding_fraction[-1]),
        "recorded_steps": int(r0.steps),
        "newton_iterations": int(np.sum(r0.iterations)),
        "median_s": med,
        "all_s": rows,
        "forward_overhead_s": forward_over,
        "adjoint_overhead_s": adjoint_over,
        "ratio_forward_over_adjoint_4_parameters": forward_over / adjoint_over,
        "per_contact_kn": {
            "adjoint_overhead_s": med["record"] - med["plain"] + med["backward_per_contact"],
            "forward_estimate_s": per_param * M,
            "ratio_forward_estimate_over_adjoint": per_param
            * M
            / (med["record"] - med["plain"] + med["backward_per_contact"]),
            "sum_over_contacts_minus_scalar_rel": abs(float(np.sum(gc["kn"])) - ga["kn"])
            / abs(ga["kn"]),
        },
        "gradient_adjoint": ga,
        "gradient_forward": fwd,
        "relative_difference": rel,
        "same_path": bool(
            np.array_equal(r0.sigma, ra.sigma) and np.array_equal(r0.sigma, rf.sigma)
        ),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--units", type=int, default=39)
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--strain", type=float, default=4e-3)
    args = ap.parse_args()
    res = run(args.units, args.steps, args.repeats, args.strain)
    res["machine"] = {"platform": platform.platform(), "cpus": os.cpu_count(),
                      "load_average": os.getloadavg()}  # fmt: skip
    m = res["median_s"]
    print(f"{res['particles']} disks, {res['contacts']} contacts, {res['increments']} increments, "
          f"sliding fraction {res['final_sliding_fraction']:.3f}")  # fmt: skip
    print(f"{'case':36s} {'median s':>9s}")
    for k, v in m.items():
        print(f"{k:36s} {v:9.2f}")
    print(f"forward sweep overhead (4 parameters)  {res['forward_overhead_s']:9.2f} s")
    print(f"adjoint overhead (record + backward)   {res['adjoint_overhead_s']:9.2f} s")
    print(
        f"ratio forward / adjoint                {res['ratio_forward_over_adjoint_4_parameters']:9.2f}"
    )
    pc = res["per_contact_kn"]
    print(f"per-contact kn: adjoint {pc['adjoint_overhead_s']:.2f} s, forward (estimate) "
          f"{pc['forward_estimate_s']:.0f} s, ratio {pc['ratio_forward_estimate_over_adjoint']:.0f}")  # fmt: skip
    print("relative difference adjoint vs forward:",
          {k: f"{v:.1e}" for k, v in res["relative_difference"].items()})  # fmt: skip
    name = "path_gradient.json" if args.units == 39 else f"path_gradient_{args.units}.json"
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / name).write_text(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
