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


def format_indices(indices, noun: str = "particles", head: int = 3, tail: int = 2) -> str:
    """``"216 particles: 0, 1, 2, …, 214, 215"``: the count, then the first ``head`` and
    last ``tail`` indices around an ellipsis (all of them when they are few)."""
    idx = [int(i) for i in indices]
    if not idx:
        return f"no {noun}"
    shown = [str(i) for i in idx]
    if len(idx) > head + tail + 1:
        shown = shown[:head] + ["…"] + shown[-tail:]
    word = noun[:-1] if len(idx) == 1 and noun.endswith("s") else noun
    return f"{len(idx)} {word}: " + ", ".join(shown)


def _info_plots(fmt: str) -> dict:
    """The figures of ``info --plots``: file name -> ``f(packing, units)``."""
    from . import plot

    return {
        plot.figure_path(".", "packing", fmt).name: lambda p, u: plot.plot_packing(p, units=u),
        plot.figure_path(".", "contact_normals", fmt).name: lambda p, u: plot.plot_normal_rose(p),
    }


def _read_for_info(args):
    """The packing, and where it came from: a LAMMPS dump's frame and timestep, and which
    axes of its box are periodic (a jaxgran packing has no periodic box)."""
    from .errors import OptionError

    path = Path(args.packing)
    if path.suffix.lower() in (".dump", ".lammpstrj", ".lmp") or path.name.startswith("dump."):
        from .io import read_lammps_dump

        packing, meta = read_lammps_dump(
            path, frame=args.frame, timestep=args.timestep, return_info=True
        )
        bounds = list(meta.get("boundary") or [])
        periodic = [ax for ax, b in zip("xyz", bounds[: packing.dim], strict=False) if b == "pp"]
        source = {
            "format": "LAMMPS dump",
            "frame": int(meta["frame"]),
            "timestep": int(meta["timestep"]),
            "boundary": bounds,
            "periodic_axes": periodic,
        }
        return packing, source
    if args.frame is not None or args.timestep is not None:
        raise OptionError("--frame and --timestep choose a frame of a LAMMPS dump only")
    return _load_packing(path), {"format": path.suffix.lower().lstrip("."), "periodic_axes": []}


def _source_line(source: dict) -> str:
    where = source["format"]
    if "frame" in source:
        where += f": frame {source['frame']} (timestep {source['timestep']})"
    axes = source["periodic_axes"]
    box = f"box periodic in {', '.join(axes)}" if axes else "box not periodic"
    if source.get("boundary"):
        box += f" (boundary {' '.join(source['boundary'])})"
    return f"{where}; {box}"


def cmd_info(args) -> int:
    import json

    from .conventions import float64

    packing, source = _read_for_info(args)
    if args.plots:  # before the work: a usable folder, no plot replaced without --overwrite
        from . import plot
        from .io.atomic import check_output_folder

        units = plot.Units.parse(args.units)
        plots = _info_plots(args.format)
        check_output_folder(args.plots, overwrite=args.overwrite, owned=plots)
    summary = float64(packing.summary)()
    from .fabric import fabric_measures  # anisotropy and six-fold order of the contacts

    summary["fabric"] = {k: round(v, 4) for k, v in fabric_measures(packing).items()}
    summary["source"] = source
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        summary["source"] = _source_line(source)
        for k, v in summary.items():
            if k == "rattlers":
                v = format_indices(v)
            print(f"{k:20s} {v}")
    if args.plots:
        import matplotlib.pyplot as plt

        from .io.atomic import staged_folder

        # the user's folder: plots renamed in one by one (all or none), the folder kept
        with staged_folder(args.plots, overwrite=args.overwrite, owned=plots, swap=False) as st:
            for name, make in plots.items():
                fig = make(packing, units)
                try:
                    save = dict(overwrite=True, dpi=args.dpi, format=args.format)
                    plot.save_figure(fig, st / name, **save)
                finally:
                    plt.close(fig)
        print(f"plots in {Path(args.plots).resolve()}")
    return 0


def cmd_homogenize(args) -> int:
    import json

    from .homogenize import format_report, homogenize_report
    from .io.atomic import atomic_write, check_writable
    from .law import LinearContactLaw
    from .periodic import PeriodicPacking, random_jammed
    from .progress import reporter

    if args.json:  # before the work
        check_writable(args.json, args.overwrite)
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


def seed_type(text: str) -> int:
    """argparse type of a ``--seed``: an integer >= 0."""
    try:
        v = int(text)
    except ValueError:
        v = -1
    if v < 0:
        raise argparse.ArgumentTypeError(f"a seed is an integer >= 0, got {text!r}")
    return v


class _Parser(argparse.ArgumentParser):
    """A bad option is one line too (and exit status 2), like every other jaxgran error."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    from .paper import EXAMPLE

    p = _Parser(prog="jaxgran", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)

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
    i.add_argument("--frame", type=int, help="LAMMPS dump: the frame to read (default: last)")
    i.add_argument("--timestep", type=int, help="LAMMPS dump: the frame of this timestep")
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
    h.add_argument("--seed", type=seed_type, default=0, help="with 'random' (>= 0)")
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
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help (0) or a bad option (2, one line printed)
        return 0 if exc.code is None else int(exc.code)
    try:
        return int(args.func(args) or 0)
    except BrokenPipeError:  # e.g. `jaxgran info F | head`: stop quietly (Python's recipe)
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1
    except JaxgranError as exc:
        # the library's advice names its argument; on the command line it is the flag
        msg = str(exc).replace("pass overwrite=True", "pass --overwrite")
        print(f"jaxgran {args.command}: error: {msg}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
