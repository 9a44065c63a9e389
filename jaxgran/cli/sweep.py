"""``jaxgran sweep``: moduli over a grid of spring constants, as CSV, JSON and a plot."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import numpy as np

from ..errors import OptionError
from ..io.atomic import atomic_write, check_output_folder, staged_folder
from ..packings import random_disks
from ..sweep import law_grid, moduli_table, sweep_moduli
from .common import add_figure_options, add_quiet_option, load_packing, progress, seed_type

_OWNED = {"sweep.csv", "sweep.json", "sweep.png", "sweep.pdf", "sweep.svg"}


def add_command(sub) -> argparse.ArgumentParser:
    s = sub.add_parser(
        "sweep",
        help="moduli over a grid of spring constants (CSV, JSON, PNG)",
        description="Evaluate [C] and the bulk/shear moduli (A block and relaxed) over a grid "
        "of spring constants, vmapped and sharded over all JAX devices. Ranges: a:b:n "
        "(linear), log:a:b:n (geometric) or a,b,c.",
    )
    s.add_argument("--packing", help="packing file (default: a generated random packing)")
    s.add_argument("--particles", type=int, default=276, help="generated disks (default 276)")
    s.add_argument("--radius", type=float, default=0.25, help="their radius (default 0.25)")
    s.add_argument("--coordination", type=float, default=5.03, help="target z (default 5.03)")
    s.add_argument("--seed", type=seed_type, default=0, help="seed of the generated packing")
    s.add_argument("--kn", default="1000", help="kn values (default 1000)")
    s.add_argument("--ks", help="ks values (instead of --ks-over-kn)")
    s.add_argument("--ks-over-kn", default="0.05:1:10", help="ks/kn values (default 0.05:1:10)")
    s.add_argument("--G", default="0,10,100", help="G values (default 0,10,100)")
    s.add_argument("--chunk", type=int, default=None, help="points evaluated at a time")
    s.add_argument("--with-C", action="store_true", help="also write every [C] to the JSON")
    s.add_argument("--out", default="jaxgran-sweep", help="output folder (default ./jaxgran-sweep)")
    s.add_argument("--overwrite", action="store_true", help="replace existing outputs")
    s.add_argument("--no-plot", action="store_true", help="skip the figure")
    add_quiet_option(s)
    add_figure_options(s)
    s.set_defaults(func=run)
    return s


def parse_range(text: str) -> np.ndarray:
    """Values from ``"a:b:n"`` (n points from a to b), ``"log:a:b:n"`` (geometric),
    ``"a,b,c"`` (a list) or ``"a"`` (one value)."""
    t = text.strip()
    try:
        if t.startswith("log:"):
            a, b, n = t[4:].split(":")
            if float(a) <= 0 or float(b) <= 0:
                raise OptionError(f"{text!r}: a geometric range needs positive ends")
            return np.geomspace(float(a), float(b), int(n))
        if ":" in t:
            a, b, n = t.split(":")
            return np.linspace(float(a), float(b), int(n))
        return np.asarray([float(v) for v in t.split(",") if v.strip()])
    except ValueError as exc:
        raise OptionError(f"cannot read the range {text!r}: use a:b:n, log:a:b:n or a,b,c") from exc


def _json_numbers(a: np.ndarray) -> list:
    """Nested lists of floats with ``None`` (JSON null) for NaN and infinity, which JSON
    has no token for."""
    a = np.asarray(a, dtype=float)
    return np.where(np.isfinite(a), a, None).tolist()


def _packing(args):
    """The packing of the options, and a description of where it came from."""
    if args.packing:
        return load_packing(args.packing), {"file": str(Path(args.packing).resolve())}
    gen = random_disks(
        args.particles, args.radius, target_coordination=args.coordination, seed=args.seed
    )
    return gen.packing, {"generator": gen.describe()}


def _grid(args, d: int):
    values: dict = {"kn": parse_range(args.kn)}
    if args.ks is not None:
        values["ks"] = parse_range(args.ks)
    else:
        values["ks_over_kn"] = parse_range(args.ks_over_kn)
    values["G"] = parse_range(args.G)
    return law_grid(d=d, **values)


def _document(packing, source, grid, mod, cols, table, with_C: bool, t0: float) -> dict:
    """sweep.json."""
    return {
        "packing": {**source, **packing.summary()},
        "grid": {"shape": list(grid.shape), "axes": {k: v.tolist() for k, v in grid.axes.items()}},
        "columns": cols,
        "rows": _json_numbers(table),
        "undefined": {  # null in "rows": moduli this packing does not define
            c: int(k) for c, k in zip(cols, (~np.isfinite(table)).sum(axis=0), strict=True) if k
        },
        "constitutive_matrices": _json_numbers(np.asarray(mod["C"])) if with_C else None,
        "devices": jax.device_count(),
        "seconds": time.perf_counter() - t0,
    }


def _warn_undefined(table: np.ndarray, undefined: dict) -> None:
    n = int(np.count_nonzero(~np.isfinite(table[:, 4:]).all(axis=1)))
    if n:  # said even with --quiet: NaN moduli are no result
        print(
            f"sweep: warning: {n} of {len(table)} points have undefined moduli ("
            + ", ".join(f"{c} at {k}" for c, k in undefined.items())
            + "); they are nan in sweep.csv and null in sweep.json",
            file=sys.stderr,
        )


def _figure(args, packing, grid, mod):
    if args.no_plot:
        return None
    from .. import plot

    title = f"{packing.num_particles} particles, z = {packing.coordination_number():.2f}"
    return plot.plot_sweep(grid, mod, dim=packing.dim, title=title, units=args.units)


def _write(args, out: Path, lines: list[str], doc: dict, fig) -> None:
    """CSV, JSON and figure together or not at all: staged, then the folder swapped in."""
    try:
        with staged_folder(out, overwrite=args.overwrite, owned=_OWNED) as stage:
            atomic_write(stage / "sweep.csv", "\n".join(lines) + "\n", overwrite=True)
            text = json.dumps(doc, indent=1, allow_nan=False)
            atomic_write(stage / "sweep.json", text, overwrite=True)
            if fig is not None:
                from .. import plot

                path = stage / f"sweep.{args.format}"
                plot.save_figure(fig, path, overwrite=True, dpi=args.dpi, format=args.format)
    finally:
        if fig is not None:
            import matplotlib.pyplot as plt

            plt.close(fig)


def _print_table(cols: list[str], table: np.ndarray) -> None:
    shown = ["kn", "ks_over_kn", "G", "bulk", "shear", "relaxed_bulk", "relaxed_shear"]
    shown += ["poisson"] if "poisson" in cols else []
    idx = [cols.index(c) for c in shown]
    rows = table if len(table) <= 30 else np.concatenate([table[:15], table[-15:]])
    print(
        "".join(f"{c:>14s}" for c in shown)
        + ("   (first and last 15 rows)" if len(table) > 30 else "")
    )
    for row in rows:
        print("".join(f"{row[i]:>14.6g}" for i in idx))


def run(args: argparse.Namespace) -> int:
    """``jaxgran sweep``: moduli over a grid of spring constants; CSV, JSON and PNG."""
    out = Path(args.out)
    names = ["sweep.csv", "sweep.json"] + ([] if args.no_plot else [f"sweep.{args.format}"])
    # before the work: a usable folder, and none of its files replaced without --overwrite
    check_output_folder(out, overwrite=args.overwrite, owned=_OWNED)
    t0 = time.perf_counter()
    packing, source = _packing(args)
    grid = _grid(args, packing.dim)
    if not args.quiet:
        print(
            f"sweep: {len(grid)} points {grid.shape} over {list(grid.axes) or 'one point'} on "
            f"{packing.num_particles} particles, {packing.num_contacts} contacts; "
            f"{jax.device_count()} device(s)",
            file=sys.stderr,
        )
    mod = sweep_moduli(packing, grid, chunk_size=args.chunk, progress=progress(args))
    cols, table = moduli_table(grid, mod, packing.dim)
    lines = [",".join(cols)] + [",".join(f"{v:.10g}" for v in row) for row in table]
    doc = _document(packing, source, grid, mod, cols, table, args.with_C, t0)
    _warn_undefined(table, doc["undefined"])
    _write(args, out, lines, doc, _figure(args, packing, grid, mod))
    if not args.quiet:
        _print_table(cols, table)
        print(f"wrote {', '.join(str((out / n).resolve()) for n in names)}")
    return 0
