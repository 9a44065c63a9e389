"""``jaxgran info PACKING``: a packing file's summary (and its plots)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ..conventions import float64
from ..errors import OptionError
from ..fabric import fabric_measures
from ..io import read_lammps_dump
from ..io.atomic import check_output_folder, staged_folder
from .common import add_figure_options, load_packing


def add_command(sub) -> argparse.ArgumentParser:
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
    i.set_defaults(func=run)
    return i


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
    from .. import plot

    return {
        plot.figure_path(".", "packing", fmt).name: lambda p, u: plot.plot_packing(p, units=u),
        plot.figure_path(".", "contact_normals", fmt).name: lambda p, u: plot.plot_normal_rose(p),
    }


def _read_for_info(args):
    """The packing, and where it came from: a LAMMPS dump's frame and timestep, and which
    axes of its box are periodic (a jaxgran packing has no periodic box)."""
    path = Path(args.packing)
    if path.suffix.lower() in (".dump", ".lammpstrj", ".lmp") or path.name.startswith("dump."):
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
    return load_packing(path), {"format": path.suffix.lower().lstrip("."), "periodic_axes": []}


def _source_line(source: dict) -> str:
    where = source["format"]
    if "frame" in source:
        where += f": frame {source['frame']} (timestep {source['timestep']})"
    axes = source["periodic_axes"]
    box = f"box periodic in {', '.join(axes)}" if axes else "box not periodic"
    if source.get("boundary"):
        box += f" (boundary {' '.join(source['boundary'])})"
    return f"{where}; {box}"


def _print_summary(summary: dict, source: dict, as_json: bool) -> None:
    if as_json:
        print(json.dumps({**summary, "source": source}, indent=2))
        return
    for k, v in {**summary, "source": _source_line(source)}.items():
        print(f"{k:20s} {format_indices(v) if k == 'rattlers' else v}")


def _save_plots(args, packing, plots: dict, units) -> None:
    import matplotlib.pyplot as plt

    from .. import plot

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


def run(args: argparse.Namespace) -> int:
    packing, source = _read_for_info(args)
    if args.plots:  # before the work: a usable folder, no plot replaced without --overwrite
        from .. import plot

        units = plot.Units.parse(args.units)
        plots = _info_plots(args.format)
        check_output_folder(args.plots, overwrite=args.overwrite, owned=plots)
    summary = float64(packing.summary)()
    # anisotropy and six-fold order of the contacts
    summary["fabric"] = {k: round(v, 4) for k, v in fabric_measures(packing).items()}
    _print_summary(summary, source, args.json)
    if args.plots:
        _save_plots(args, packing, plots, units)
    return 0
