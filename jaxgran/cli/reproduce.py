"""``jaxgran reproduce``: the paper's example end to end (Tables 1-3, Figures 2-7)."""

from __future__ import annotations

import argparse
from pathlib import Path

from ..paper import EXAMPLE
from ..reproduce import format_tables, reproduce
from .common import add_figure_options, add_quiet_option, load_packing, progress, seed_type

_VARIANT_OPTIONS = ("polydispersity", "size_ratio", "gap_tolerance", "loads")


def add_command(sub) -> argparse.ArgumentParser:
    r = sub.add_parser("reproduce", help="the paper's example end to end (Tables 1-3, Figures 2-7)")
    r.add_argument("--out", default="jaxgran-out", help="output folder (default ./jaxgran-out)")
    r.add_argument("--packing", help="packing file (.npz, .json, .csv, LAMMPS dump, YADE text)")
    r.add_argument("--particles", type=int, default=EXAMPLE["particles"], help="generated disks")
    r.add_argument("--kn", type=float, default=EXAMPLE["kn"], help="normal spring (lb/in)")
    r.add_argument("--ks", type=float, default=EXAMPLE["ks"], help="shear spring (lb/in)")
    r.add_argument("--G", type=float, default=EXAMPLE["G"], help="rotation spring (lb-in/rad)")
    r.add_argument("--seed", type=seed_type, default=0, help="seed of the generated packing")
    r.add_argument("--size-ratio", type=float, help="generated: bidisperse radius ratio (or 0)")
    r.add_argument("--polydispersity", type=float, help="generated: radii spread +- this")
    r.add_argument("--gap-tolerance", type=float, help="contacts: gap <= this x r, not z=5.03")
    r.add_argument("--loads", choices=("least_norm", "tributary", "forces_only"), help="loads")
    r.add_argument("--overwrite", action="store_true", help="replace files in --out")
    r.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    add_quiet_option(r)
    add_figure_options(r)
    r.set_defaults(func=run)
    return r


def run(args: argparse.Namespace) -> int:
    packing = load_packing(args.packing) if args.packing else None
    res = reproduce(
        args.out,
        packing=packing,
        n_particles=args.particles,
        kn=args.kn,
        ks=args.ks,
        G=args.G,
        seed=args.seed,
        overwrite=args.overwrite,
        figures=not args.no_figures,
        progress=progress(args),
        figure_format=args.format,
        dpi=args.dpi,
        units=args.units,
        **{k: v for k, v in vars(args).items() if k in _VARIANT_OPTIONS and v is not None},
    )
    print(format_tables(res))
    print(f"results in {Path(args.out).resolve()}")
    return 0
