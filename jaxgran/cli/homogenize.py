"""``jaxgran homogenize PACKING``: exact homogenized stiffness of a periodic packing."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from .. import homogenize
from ..errors import OptionError
from ..io.atomic import atomic_write, check_writable
from ..law import LinearContactLaw
from ..periodic import PeriodicPacking, random_jammed
from ..progress import reporter
from .common import (
    add_dem_options,
    add_law_options,
    add_quiet_option,
    as_linear,
    build_law,
    progress,
    read_state,
    seed_type,
)


def add_command(sub) -> argparse.ArgumentParser:
    h = sub.add_parser(
        "homogenize", help="exact homogenized stiffness of a periodic packing, with moduli"
    )
    h.add_argument(
        "packing",
        help="a periodic packing: .npz (PeriodicPacking.save_npz), a DEM file whose box is "
        "periodic (LAMMPS pp dump, YADE PERIODIC::), or 'random' for a jammed one",
    )
    h.add_argument("--particles", type=int, default=400, help="with 'random': particles")
    h.add_argument("--dim", type=int, default=2, choices=(2, 3), help="with 'random'")
    h.add_argument("--seed", type=seed_type, default=0, help="with 'random' (>= 0)")
    h.add_argument("--kn", type=float, default=1.0)
    h.add_argument("--ks", type=float, default=0.5)
    h.add_argument("--G", type=float, default=0.1)
    h.add_argument("--rotations", choices=("free", "held"), default="free")
    h.add_argument("--mean-rotation", action="store_true", help="mean rotation as a macro variable")
    h.add_argument("--polynomial", action="store_true", help="also the polynomial-field estimate")
    h.add_argument("--json", metavar="FILE", help="write the report as JSON")
    h.add_argument("--overwrite", action="store_true")
    add_dem_options(h)
    add_law_options(h, springs=False)
    add_quiet_option(h)
    h.set_defaults(func=run)
    return h


def format_report(report: dict) -> str:
    """A plain-text table of :func:`jaxgran.homogenize.homogenize_report`'s dict."""
    p = report["packing"]
    lines = [
        f"periodic packing: {p['particles']} particles, {p['contacts']} contacts "
        f"(z = {p['mean_coordination']:.3f}), {p['dimension']}D, V = {p['volume']:.6g}, "
        f"phi = {p['packing_fraction']:.4f}, {p['rattlers']} rattlers",
        "law: "
        + ", ".join(
            f"{k}={v:g}" if isinstance(v, float) else f"{k}=[{v['min']:g}..{v['max']:g}]"
            for k, v in report["law"].items()
        ),
        f"rotations: {report['rotations']}"
        + (", mean rotation macroscopic" if report["mean_rotation"] else ""),
        "",
    ]
    return "\n".join(lines + _moduli_lines(report) + _solve_lines(report["stats"]))


def _moduli_lines(report: dict) -> list[str]:
    mods = report["moduli"]
    cols = [c for c in ("exact", "uniform_strain", "polynomial") if c in mods]
    keys = ("bulk", "shear", "poisson", "young", "longitudinal", "zener", "anisotropy")
    lines = [f"{'modulus':14s}" + "".join(f"{c:>18s}" for c in cols)]
    for k in keys:
        lines.append(f"{k:14s}" + "".join(f"{mods[c][k]:18.6g}" for c in cols))
    for c in cols[1:]:
        r = mods[f"ratio_{c}"]
        lines.append(
            f"{c} / exact: bulk {r['bulk']:.4f}, shear {r['shear']:.4f}; "
            f"tensor distance {mods[f'distance_{c}']:.3%}"
        )
    lines += ["", "Mandel matrix (exact, symmetric part):"]
    lines += ["  " + " ".join(f"{v:14.6g}" for v in row) for row in report["mandel"]]
    return lines


def _solve_lines(s: dict) -> list[str]:
    return [
        "",
        f"solve: {s['ndof']} unknowns, {s.get('nnz', 0)} nonzeros, {s['dropped']} zero-stiffness "
        f"dofs dropped, {len(s['pinned'])} cluster(s) pinned, "
        f"residual {s.get('residual', 0.0):.2g}; "
        f"assembly {s.get('assembly_s', 0.0):.3f} s, factor {s.get('factor_s', 0.0):.3f} s, "
        f"solve {s.get('solve_s', 0.0):.3f} s",
    ]


def _dem_packing_and_law(args):
    """A periodic packing file (any format, jaxgran.io.read_dem) and the --law on it."""
    state = read_state(args)
    if not isinstance(state.packing, PeriodicPacking):
        axes = state.source.get("periodic_axes") or []
        raise OptionError(
            f"{args.packing}: homogenize needs a periodic packing, but the box is periodic in "
            f"{', '.join(axes) if axes else 'no axis'} (a cell must repeat in every axis; "
            "a data file takes --periodic yes)"
        )
    return state.packing, as_linear(build_law(args, state), state.packing)


def run(args: argparse.Namespace) -> int:
    if args.json:  # before the work
        check_writable(args.json, args.overwrite)
    prog = progress(args)
    if args.packing == "random":
        with reporter(prog, "packing") as rep:
            rep.phase(f"jamming {args.particles} particles (dim {args.dim}, seed {args.seed})")
            packing = random_jammed(args.particles, dim=args.dim, seed=args.seed).packing
        law = LinearContactLaw(args.kn, args.ks, args.G)
    else:
        packing, law = _dem_packing_and_law(args)
    report = homogenize.homogenize_report(
        packing,
        law,
        rotations=args.rotations,
        mean_rotation=args.mean_rotation,
        polynomial=args.polynomial,
        progress=prog,
    )
    print(format_report(report))
    if args.json:
        atomic_write(args.json, json.dumps(report, indent=2), overwrite=args.overwrite)
        print(f"report in {Path(args.json).resolve()}")
    return 0
