"""``jaxgran info PACKING``: a packing file's summary (and its plots).

Any format :func:`jaxgran.io.detect_format` recognises, by content; DEM files take the
options of :func:`jaxgran.cli.common.add_dem_options` (frame, radius, gap tolerance,
contact point, ``--contacts FILE``: then the file's contacts are used and their
equilibrium residuals reported)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from ..conventions import float64
from ..fabric import fabric_measures
from ..io.atomic import check_output_folder, staged_folder
from ..packing import Packing
from ..periodic import PeriodicPacking
from .common import add_dem_options, add_figure_options, read_state, source_line


def add_command(sub) -> argparse.ArgumentParser:
    i = sub.add_parser("info", help="summary of a packing file and its plots")
    i.add_argument("packing")
    i.add_argument("--json", action="store_true", help="print JSON")
    i.add_argument(
        "--plots",
        metavar="FOLDER",
        help="save Figure 2/3 style plots there (3D: slices and an equal-area normal rose)",
    )
    add_dem_options(i)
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


_OLD_SOURCE_KEYS = ("format", "frame", "timestep", "boundary", "periodic_axes")


def _read_for_info(args):
    """The DEM state, and where it came from: the format, frame and timestep read, and
    which axes of its box are periodic (``source``; the rest of the report under
    ``dem``)."""
    state = read_state(args)
    src = dict(state.source)
    if src["format"] != "LAMMPS dump":
        src.pop("boundary", None)
    source = {k: src[k] for k in _OLD_SOURCE_KEYS if k in src}
    if source.get("frame") is None:
        source.pop("frame", None)
        source.pop("timestep", None)
    return state, source, {k: v for k, v in src.items() if k not in _OLD_SOURCE_KEYS}


def _source_line(source: dict, dem: dict | None = None) -> str:
    return source_line({**source, **(dem or {})})


def _contact_report(state) -> dict:
    """Contacts from the file: counts, force range and the equilibrium residuals."""
    if not state.contacts_from_file:
        return {}
    out = {"contacts_from_file": int(state.packing.num_contacts)}
    if state.force is not None:
        res = state.equilibrium_residuals()
        fn = np.linalg.norm(state.normal_force, axis=1)
        out["normal_force"] = {"min": float(fn.min(initial=0.0)), "max": float(fn.max(initial=0.0))}
        out["equilibrium"] = {
            "median_relative_residual": float(np.median(res.relative)),
            "worst": [{"particle": i, "relative": round(r, 6)} for i, r in res.worst(3)],
        }
    have = [k for k in ("kn", "ks", "kr", "ktw") if getattr(state, k) is not None]
    if have:
        out["stiffnesses"] = have
    return out


def _print_summary(summary: dict, source: dict, dem: dict, as_json: bool) -> None:
    if as_json:
        print(json.dumps({**summary, "source": source, "dem": dem}, indent=2))
        return
    rows = {**summary, "source": _source_line(source, dem)}
    rows.update({k: v for k, v in dem.items() if k in ("contacts_from_file", "stiffnesses")})
    if "equilibrium" in dem:
        eq = dem["equilibrium"]
        worst = ", ".join(f"{w['particle']} ({w['relative']:.3g})" for w in eq["worst"])
        rows["equilibrium"] = (
            f"median |sum f| / sum |f| = {eq['median_relative_residual']:.3g}; worst {worst}"
        )
    for k, v in rows.items():
        print(f"{k:20s} {format_indices(v) if k == 'rattlers' else v}")


def unfolded(packing):
    """A periodic cell as a plain Packing for the plots: the cell's particles plus, for
    every contact through an image, that image of b (once per particle and image), joined
    to a -- so the contact network and the normal rose hold every contact. A free packing
    is returned as it is."""
    if not isinstance(packing, PeriodicPacking):
        return packing
    pos, rad = np.asarray(packing.positions), np.asarray(packing.radii)
    con, img = np.asarray(packing.contacts), np.asarray(packing.image)
    through = np.nonzero(np.any(img != 0, axis=1))[0]
    keys, ghost_of = np.unique(
        np.column_stack([con[through, 1], img[through]]), axis=0, return_inverse=True
    )
    ghosts = pos[keys[:, 0]] + keys[:, 1:] @ np.asarray(packing.cell)
    b = con[:, 1].copy()
    b[through] = len(pos) + ghost_of.ravel()
    pairs = np.sort(np.column_stack([con[:, 0], b]), axis=1)
    return Packing.from_arrays(
        np.concatenate([pos, ghosts]),
        np.concatenate([rad, rad[keys[:, 0]]]),
        pairs,
        volume=float(packing.volume),
    )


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
    state, source, dem = _read_for_info(args)
    packing = state.packing
    dem.update(_contact_report(state))
    if args.plots:  # before the work: a usable folder, no plot replaced without --overwrite
        from .. import plot

        units = plot.Units.parse(args.units)
        plots = _info_plots(args.format)
        check_output_folder(args.plots, overwrite=args.overwrite, owned=plots)
    summary = float64(packing.summary)()
    # anisotropy and six-fold order of the contacts
    summary["fabric"] = {k: round(v, 4) for k, v in fabric_measures(packing).items()}
    _print_summary(summary, source, dem, args.json)
    if args.plots:
        _save_plots(args, unfolded(packing), plots, units)
    return 0
