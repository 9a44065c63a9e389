"""Gradients along a load path (issue 13, item 5): the adjoint sweep against the forward one.

Geometry: a jittered periodic hexagonal lattice (``jaxgran.periodic.jittered_hexagonal``,
jitter 0.02 diameters, contacts taken as touching: ``gaps="zero"``), ``--units`` 39: 3042
disks, as ``benchmarks/incremental.py``. Law: kn = 1, ks = 0.5, G = 0.05, mu = 0.2, mu_r =
0.1 (scalars: the forward sweep takes scalar parameters only). Path: isotropic compression
to p = 1e-3 kn (one increment, not timed), then biaxial compression along y at constant
lateral stress, ``--steps`` increments (default 20) to an axial strain of -4e-3 (``--strain``;
from the 6th increment on 15-75 % of the contacts slide: the tangent is not symmetric).

Timed, in the same run, after a warm-up path of one increment (JIT compilation excluded):
one path carries both the forward sweep for mu, kn, ks, G (``sensitivities=``: one solve per
parameter per increment) and a :class:`~jaxgran.incremental.PathTape`; the time spent inside
each (their ``start_segment``/``advance``, clocked around the calls: on a loaded machine the
path's own time varies by more than the sweeps cost, so differences of whole paths are
useless) and then :func:`~jaxgran.incremental.path_gradient` for the same four parameters
(one transposed solve per increment, backward) and with ``per_contact=True`` (dJ/dkn_c for
every contact: one backward pass; the forward sweep would need one solve per contact per
increment -- its cost is estimated from the measured per-parameter cost, not run).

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
from jaxgran.incremental.sensitivity import Sensitivity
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


class _Clock:
    """Adds up the time spent in the wrapped methods (of the classes, process-local)."""

    def __init__(self, cls, names):
        self.seconds = 0.0
        for name in names:
            setattr(cls, name, self._wrap(getattr(cls, name)))

    def _wrap(self, f):
        def timed(*args, **kwargs):
            t0 = time.perf_counter()
            try:
                return f(*args, **kwargs)
            finally:
                self.seconds += time.perf_counter() - t0

        return timed


def run(units: int, steps: int, repeats: int, strain: float = 4e-3) -> dict:
    pk = jittered_hexagonal(units, units, jitter=0.02, gap_tolerance=0.04, seed=0)
    law = FrictionalLaw(kn=1.0, ks=0.5, G=0.05, mu=0.2, mu_r=0.1)
    p = 1e-3
    kw = dict(gaps="zero", tangent_steps=())
    pre = load_path(pk, law, [isotropic(p, steps=1)], **kw)
    kw["state"] = pre.final_state
    obj = _objective()
    fclock = _Clock(Sensitivity, ("start_segment", "advance"))
    tclock = _Clock(PathTape, ("start_segment", "advance"))
    # warm-up: one increment (compilation)
    tape = PathTape()
    load_path(
        pk, law, [biaxial(-strain / steps, -p, steps=1)], sensitivities=NAMES, tape=tape, **kw
    )
    path_gradient(tape, obj, NAMES)
    path_gradient(tape, obj, ("kn",), per_contact=True)
    path = [biaxial(-strain, -p, steps=steps)]
    keys = ("path", "forward_sweep", "record", "backward", "backward_per_contact")
    rows = {k: [] for k in keys}
    for _ in range(repeats):
        tape = PathTape()
        fclock.seconds = tclock.seconds = 0.0
        t, r = _timed(lambda tp=tape: load_path(pk, law, path, sensitivities=NAMES, tape=tp, **kw))
        rows["path"].append(t - fclock.seconds - tclock.seconds)
        rows["forward_sweep"].append(fclock.seconds)
        rows["record"].append(tclock.seconds)
        t, ga = _timed(lambda tp=tape: path_gradient(tp, obj, NAMES))
        rows["backward"].append(t)
        t, gc = _timed(lambda tp=tape: path_gradient(tp, obj, ("kn",), per_contact=True))
        rows["backward_per_contact"].append(t)
    med = {k: float(np.median(v)) for k, v in rows.items()}
    fwd = _forward_value(r, obj)
    rel = {q: abs(ga[q] - fwd[q]) / max(abs(fwd[q]), 1e-300) for q in NAMES}
    adjoint = med["record"] + med["backward"]
    adjoint_pc = med["record"] + med["backward_per_contact"]
    per_param = med["forward_sweep"] / len(NAMES)
    M = pk.num_contacts
    return {
        "particles": pk.num_particles,
        "contacts": M,
        "increments": steps,
        "axial_strain": -strain,
        "recorded_steps": int(r.steps),
        "final_sliding_fraction": float(r.sliding_fraction[-1]),
        "newton_iterations": int(np.sum(r.iterations)),
        "repeats": repeats,
        "median_s": med,
        "all_s": rows,
        "adjoint_s": adjoint,
        "ratio_forward_over_adjoint_4_parameters": med["forward_sweep"] / adjoint,
        "per_contact_kn": {
            "adjoint_s": adjoint_pc,
            "forward_estimate_s": per_param * M,
            "ratio_forward_estimate_over_adjoint": per_param * M / adjoint_pc,
            "sum_over_contacts_minus_scalar_rel": abs(float(np.sum(gc["kn"])) - ga["kn"])
            / abs(ga["kn"]),
        },
        "gradient_adjoint": ga,
        "gradient_forward": fwd,
        "relative_difference": rel,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--units", type=int, default=39)
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--strain", type=float, default=4e-3)
    args = ap.parse_args()
    res = run(args.units, args.steps, args.repeats, args.strain)
    res["machine"] = {"platform": platform.platform(), "cpus": os.cpu_count(),
                      "load_average": os.getloadavg()}  # fmt: skip
    m = res["median_s"]
    print(f"{res['particles']} disks, {res['contacts']} contacts, {res['increments']} increments, "
          f"sliding fraction {res['final_sliding_fraction']:.3f}")  # fmt: skip
    print(f"{'case (median s)':40s} {'s':>8s}")
    for k, v in m.items():
        print(f"{k:40s} {v:8.2f}")
    print(f"{'adjoint (record + backward)':40s} {res['adjoint_s']:8.2f}")
    print(f"{'ratio forward / adjoint (4 parameters)':40s} "
          f"{res['ratio_forward_over_adjoint_4_parameters']:8.2f}")  # fmt: skip
    pc = res["per_contact_kn"]
    print(f"per-contact kn: adjoint {pc['adjoint_s']:.2f} s, forward (estimate) "
          f"{pc['forward_estimate_s']:.0f} s, ratio {pc['ratio_forward_estimate_over_adjoint']:.0f}")  # fmt: skip
    print("relative difference adjoint vs forward:",
          {k: f"{v:.1e}" for k, v in res["relative_difference"].items()})  # fmt: skip
    name = "path_gradient.json" if args.units == 39 else f"path_gradient_{args.units}.json"
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / name).write_text(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
