"""Command line: ``jaxgran reproduce | info | homogenize | calibrate | sweep``.

Errors that jaxgran raises on purpose (:class:`jaxgran.errors.JaxgranError`) are printed as
one line naming what is wrong, with exit status 2; anything else is a bug and shows its
traceback.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("MPLBACKEND", "Agg")


def add_figure_options(p: argparse.ArgumentParser) -> None:
    """``--format``, ``--dpi`` and ``--units`` for a command that writes figures."""
    from .plot import FIGURE_FORMATS

    g = p.add_argument_group("figures")
    g.add_argument("--format", default="png", choices=FIGURE_FORMATS, help="figure format")
    g.add_argument("--dpi", type=int, default=150, help="figure resolution (default 150)")
    g.add_argument(
        "--units",
        default="in,lb,lb-in",
        help="unit names for the axis labels: LENGTH,FORCE[,MOMENT] (default in,lb,lb-in)",
    )


def _progress(args) -> bool:
    """progress= for the library: a bar on a terminal, nothing on a pipe or with --quiet."""
    from .progress import terminal_progress

    return terminal_progress(getattr(args, "quiet", False))


def _load_packing(path: str):
    from .io import load_any

    return load_any(path)


_VARIANT_OPTIONS = ("polydispersity", "size_ratio", "gap_tolerance", "loads")


def cmd_reproduce(args) -> int:
    from .reproduce import format_tables, reproduce

    packing = _load_packing(args.packing) if args.packing else None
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
        progress=_progress(args),
        figure_format=args.format,
        dpi=args.dpi,
        units=args.units,
        **{k: v for k, v in vars(args).items() if k in _VARIANT_OPTIONS and v is not None},
    )
    print(format_tables(res))
    print(f"results in {Path(args.out).resolve()}")
    return 0


def cmd_info(args) -> int:
    import json

    from .conventions import float64

    packing = _load_packing(args.packing)
    summary = float64(packing.summary)()
    from .fabric import fabric_measures  # anisotropy and six-fold order of the contacts

    summary["fabric"] = {k: round(v, 4) for k, v in fabric_measures(packing).items()}
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        for k, v in summary.items():
            if k == "rattlers":
                v = f"{len(v)} {v[:20]}"
            print(f"{k:20s} {v}")
    if args.plots:
        from . import plot

        out = Path(args.plots)
        out.mkdir(parents=True, exist_ok=True)
        save = dict(overwrite=args.overwrite, dpi=args.dpi, format=args.format)
        units = plot.Units.parse(args.units)
        plot.save_figure(plot.plot_packing(packing, units=units), out / "packing", **save)
        plot.save_figure(plot.plot_normal_rose(packing), out / "contact_normals", **save)
        print(f"plots in {out.resolve()}")
    return 0


def cmd_homogenize(args) -> int:
    import json

    from .homogenize import format_report, homogenize_report
    from .io.atomic import atomic_write
    from .law import LinearContactLaw
    from .periodic import PeriodicPacking, random_jammed
    from .progress import reporter

    progress = _progress(args)
    if args.packing == "random":
        with reporter(progress, "packing") as rep:
            rep.phase(f"jamming {args.particles} particles (dim {args.dim}, seed {args.seed})")
            packing = random_jammed(args.particles, dim=args.dim, seed=args.seed).packing
    else:
        packing = PeriodicPacking.load_npz(args.packing)
    law = LinearContactLaw(args.kn, args.ks, args.G)
    report = homogenize_report(
        packing,
        law,
        rotations=args.rotations,
        mean_rotation=args.mean_rotation,
        polynomial=args.polynomial,
        progress=progress,
    )
    print(format_report(report))
    if args.json:
        atomic_write(args.json, json.dumps(report, indent=2), overwrite=args.overwrite)
        print(f"report in {Path(args.json).resolve()}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    from .paper import EXAMPLE

    p = argparse.ArgumentParser(prog="jaxgran", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)

    r = sub.add_parser("reproduce", help="the paper's example end to end (Tables 1-3, Figures 2-7)")
    r.add_argument("--out", default="jaxgran-out", help="output folder (default ./jaxgran-out)")
    r.add_argument("--packing", help="packing file (.npz, .json, .csv, LAMMPS dump, YADE text)")
    r.add_argument("--particles", type=int, default=EXAMPLE["particles"], help="generated disks")
    r.add_argument("--kn", type=float, default=EXAMPLE["kn"], help="normal spring (lb/in)")
    r.add_argument("--ks", type=float, default=EXAMPLE["ks"], help="shear spring (lb/in)")
    r.add_argument("--G", type=float, default=EXAMPLE["G"], help="rotation spring (lb-in/rad)")
    r.add_argument("--seed", type=int, default=0, help="seed of the generated packing")
    r.add_argument("--size-ratio", type=float, help="generated: bidisperse radius ratio (or 0)")
    r.add_argument("--polydispersity", type=float, help="generated: radii spread +- this")
    r.add_argument("--gap-tolerance", type=float, help="contacts: gap <= this x r, not z=5.03")
    r.add_argument("--loads", choices=("least_norm", "tributary", "forces_only"), help="loads")
    r.add_argument("--overwrite", action="store_true", help="replace files in --out")
    r.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    r.add_argument("--quiet", action="store_true", help="no progress (shown only on a terminal)")
    add_figure_options(r)
    r.set_defaults(func=cmd_reproduce)

    i = sub.add_parser("info", help="summary of a packing file and its plots")
    i.add_argument("packing")
    i.add_argument("--json", action="store_true", help="print JSON")
    i.add_argument(
        "--plots",
        metavar="FOLDER",
        help="save Figure 2/3 style plots there (3D: slices and an equal-area normal rose)",
    )
    i.add_argument("--overwrite", action="store_true")
    add_figure_options(i)
    i.set_defaults(func=cmd_info)

    h = sub.add_parser(
        "homogenize", help="exact homogenized stiffness of a periodic packing, with moduli"
    )
    h.add_argument(
        "packing",
        help="a periodic packing .npz (PeriodicPacking.save_npz), or 'random' for a jammed one",
    )
    h.add_argument("--particles", type=int, default=400, help="with 'random': particles")
    h.add_argument("--dim", type=int, default=2, choices=(2, 3), help="with 'random'")
    h.add_argument("--seed", type=int, default=0, help="with 'random'")
    h.add_argument("--kn", type=float, default=1.0)
    h.add_argument("--ks", type=float, default=0.5)
    h.add_argument("--G", type=float, default=0.1)
    h.add_argument("--rotations", choices=("free", "held"), default="free")
    h.add_argument("--mean-rotation", action="store_true", help="mean rotation as a macro variable")
    h.add_argument("--polynomial", action="store_true", help="also the polynomial-field estimate")
    h.add_argument("--json", metavar="FILE", help="write the report as JSON")
    h.add_argument("--overwrite", action="store_true")
    h.add_argument("--quiet", action="store_true", help="no progress (shown only on a terminal)")
    h.set_defaults(func=cmd_homogenize)

    from .calibrate import add_calibrate_command
    from .sweep import add_sweep_command

    add_calibrate_command(sub)
    add_sweep_command(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    from .errors import JaxgranError
    from .runtime import configure_xla_cpu

    # jaxgran's own process: avoid XLA's intermittent CPU thread-pool hang (jaxgran.runtime)
    configure_xla_cpu(late="skip")

    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except JaxgranError as exc:
        print(f"jaxgran {args.command}: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
