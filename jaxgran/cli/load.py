"""``jaxgran load PACKING --path ... --mu ... --steps ...``: quasi-static load path of a
periodic cell with Coulomb sliding and contact opening (:mod:`jaxgran.incremental`).

PACKING is any file :func:`jaxgran.io.read_dem` reads (jaxgran's own, or a DEM code's,
recognised by its content; the DEM options of :func:`jaxgran.cli.common.add_dem_options`),
or ``hexagonal``. With ``--contacts FILE`` the file's contacts and forces are the reference
state (:mod:`jaxgran.incremental.dem`) and, when it carries kn and ks, the springs are the
file's (``--law file``, the default then; ``--law linear`` takes ``--kn --ks --G``).

The path is a comma-separated list of targets, each reached in ``--steps`` increments::

    isotropic:P          isotropic compression to the pressure P (stress control)
    biaxial:EPS[:P]      axial (y) strain increment EPS at lateral stress -P (2D)
    triaxial:EPS[:P]     the same in 3D (axial z)
    shear:GAMMA[:P]      simple shear E_01 += GAMMA (normal stress -P held if given)

P defaults to the last isotropic pressure. Writes ``path.csv`` (one row a step),
``path.json`` (summary, [C] at the tangent steps) and ``path.png`` (the panels of
:func:`jaxgran.plot_paths.plot_path`) into ``--out``.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ..errors import LoadError, OptionError
from ..incremental import FrictionalLaw, biaxial, isotropic, load_path, simple_shear, triaxial
from ..incremental.dem import frictional_law_from_dem
from ..io.atomic import atomic_write
from ..periodic import PeriodicPacking, hexagonal_lattice
from .common import add_dem_options, add_quiet_option, progress, read_state

__all__ = ["add_command", "parse_path", "run"]


def add_command(sub) -> argparse.ArgumentParser:
    h = sub.add_parser("load", help="quasi-static load path with sliding and opening contacts")
    h.add_argument(
        "packing",
        help="a periodic packing file (jaxgran's .npz, or a DEM file), or 'hexagonal'",
    )
    h.add_argument("--cells", type=int, default=4, help="with 'hexagonal': units a side")
    h.add_argument("--path", required=True, help="targets, e.g. isotropic:0.01,biaxial:-0.01")
    h.add_argument("--steps", type=int, default=10, help="increments a target (default 10)")
    h.add_argument("--mu", type=float, default=0.5, help="friction coefficient (inf: none)")
    h.add_argument("--mu-r", type=float, default=float("inf"), help="rolling resistance")
    h.add_argument("--kn", type=float, default=1.0)
    h.add_argument("--ks", type=float, default=0.5)
    h.add_argument("--G", type=float,
                   help="rotation spring (default 0.1 with --law linear; with --law file the "
                   "file's kr, else 0)")  # fmt: skip
    h.add_argument("--law", choices=("linear", "file"),
                   help="springs: linear (--kn --ks --G) or file (the kn, ks of --contacts); "
                   "default file when --contacts carries them")  # fmt: skip
    h.add_argument("--dim", type=int, choices=(2, 3), help="DEM file: read it as 2D or 3D")
    h.add_argument("--gaps", choices=("packing", "zero"), default="packing",
                   help="'zero': every listed contact touches at the reference")  # fmt: skip
    h.add_argument("--out", default="load_path", help="output folder (default ./load_path)")
    h.add_argument("--overwrite", action="store_true")
    add_dem_options(h)
    add_quiet_option(h)
    h.set_defaults(func=run)
    return h


def _numbers(item: str, parts: list[str], lo: int, hi: int) -> list[float]:
    if not lo <= len(parts) <= hi:
        raise LoadError(f"path target {item!r}: expected {lo} to {hi} numbers after the name")
    try:
        return [float(p) for p in parts]
    except ValueError as exc:
        raise LoadError(f"path target {item!r}: {exc}") from exc


def parse_path(text: str, d: int, steps: int) -> list:
    """The targets of a ``--path`` string (module docstring)."""
    targets, pressure = [], 0.0
    for item in [t.strip() for t in text.split(",") if t.strip()]:
        name, *parts = item.split(":")
        if name == "isotropic":
            (pressure,) = _numbers(item, parts, 1, 1)
            targets.append(isotropic(pressure, d=d, steps=steps))
        elif name in ("biaxial", "triaxial"):
            v = _numbers(item, parts, 1, 2)
            p = v[1] if len(v) > 1 else pressure
            if (name == "biaxial") != (d == 2):
                raise LoadError(f"{name} is for {'2' if name == 'biaxial' else '3'}D packings")
            make = biaxial if d == 2 else triaxial
            targets.append(make(v[0], -p, steps=steps))
        elif name == "shear":
            v = _numbers(item, parts, 1, 2)
            targets.append(simple_shear(v[0], d=d, pressure=v[1] if len(v) > 1 else None,
                                        steps=steps))  # fmt: skip
        else:
            raise LoadError(
                f"unknown path target {name!r}: use isotropic, biaxial, triaxial or shear"
            )
    if not targets:
        raise LoadError("--path has no targets")
    return targets


def _law(args, state) -> tuple[FrictionalLaw, dict]:
    """The frictional law the options name, and its summary."""
    name = args.law
    if name is None:
        name = "file" if state is not None and state.kn is not None else "linear"
    friction = {"mu": args.mu, "mu_r": args.mu_r}
    if name == "file":
        if state is None or state.kn is None or state.ks is None:
            raise OptionError("--law file needs --contacts FILE with kn and ks columns")
        G = None if state.kr is not None else args.G
        law = frictional_law_from_dem(state, G=G, **friction)
        return law, {"stiffness": "file", "G": "file" if G is None else G, **friction}
    G = 0.1 if args.G is None else args.G
    law = FrictionalLaw(kn=args.kn, ks=args.ks, G=G, **friction)
    return law, {"stiffness": "linear", "kn": args.kn, "ks": args.ks, "G": G, **friction}


def run(args: argparse.Namespace) -> int:
    from ..plot import save_figure
    from ..plot_paths import plot_path

    if args.packing == "hexagonal":
        state, packing = None, hexagonal_lattice(args.cells, args.cells)
    else:
        state = read_state(args, dim=args.dim)
        packing = state.packing
    if not isinstance(packing, PeriodicPacking):
        raise LoadError(f"{args.packing}: 'jaxgran load' needs a periodic packing")
    path = parse_path(args.path, packing.dim, args.steps)
    law, law_summary = _law(args, state)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    reference = packing if state is None else state
    res = load_path(reference, law, path, gaps=args.gaps, progress=progress(args))
    res.write_csv(out / "path.csv", overwrite=args.overwrite)
    summary = res.summary()
    summary["path"] = args.path
    summary["law"] = law_summary
    if state is not None:
        summary["source"] = state.source
    atomic_write(out / "path.json", json.dumps(summary, indent=1), overwrite=args.overwrite)
    save_figure(plot_path(res, title=args.path), out / "path.png", overwrite=args.overwrite)
    s = summary
    springs = "law from the file" if law_summary["stiffness"] == "file" else "linear law"
    print(f"{res.steps - 1} increments ({springs}); final sigma {s['final_sigma']}; sliding "
          f"{s['final_sliding_fraction']:.3f}, open {s['final_open_fraction']:.3f}; "
          f"energy balance error {s['max_balance_error']:.2e}; first unstable step "
          f"{s['first_unstable']}; wrote {out}/path.csv, path.json, path.png")  # fmt: skip
    return 0
