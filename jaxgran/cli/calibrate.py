"""``jaxgran calibrate DATA``: spring constants from a measurement file."""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from ..calibrate import (
    DiscreteOptions,
    Optimizer,
    Priors,
    Progress,
    calibrate,
    load_packing_file,
    read_measurements,
    write_example,
)
from ..errors import LoadError, OptionError
from ..io.atomic import atomic_write, check_writable
from .common import progress


def add_command(sub) -> argparse.ArgumentParser:
    c = sub.add_parser(
        "calibrate",
        help="infer spring constants from measurements (strains, displacements, stress-strain)",
        description="Calibrate kn, ks, G (3D: kt, Gn, Gs, Gt) from a measurement file "
        "(JSON or CSV, format in docs/measurements.md) and print estimates with standard "
        "errors and an identifiability report.",
    )
    c.add_argument("data", nargs="?", help="measurement file (.json or .csv)")
    c.add_argument(
        "--example",
        metavar="FILE",
        help="write a sample measurement file (JSON) there and stop; see docs/measurements.md",
    )
    c.add_argument("--packing", help="packing file (overrides the one the data names)")
    c.add_argument("--params", default="kn,ks,G", help="constants to calibrate (default kn,ks,G)")
    c.add_argument("--fixed", help="values of the others, e.g. G=100")
    c.add_argument("--init", help="starting values, e.g. kn=500,ks=50,G=10")
    c.add_argument(
        "--route", default="auto", choices=["auto", "strain", "displacement", "stress_strain"]
    )
    c.add_argument("--per-contact", help="constants with one value a contact, e.g. kn")
    c.add_argument("--prior", help="log-normal priors NAME=MEDIAN:LOGSTD, e.g. G=100:0.5")
    c.add_argument("--smoothness", type=float, default=0.0, help="per-contact smoothness weight")
    c.add_argument("--optimizer", default="adam", choices=["adam", "lbfgs"])
    c.add_argument("--steps", type=int, default=200, help="optimiser steps before LM (default 200)")
    c.add_argument("--solver", default="auto", choices=["auto", "dense", "cg"])
    c.add_argument("--out", help="write the full report as JSON here")
    c.add_argument("--overwrite", action="store_true", help="replace --out if it exists")
    c.add_argument("--json", action="store_true", help="print JSON instead of the table")
    c.add_argument("--quiet", action="store_true", help="no progress lines")
    c.add_argument("--progress-every", type=int, default=50)
    c.set_defaults(func=run)
    return c


def _number(text: str, option: str, item: str, *, positive: bool = False) -> float:
    try:
        v = float(text)
    except ValueError:
        v = math.nan
    if not math.isfinite(v) or (positive and v <= 0):
        what = "a positive number" if positive else "a finite number"
        raise OptionError(f"{option}: {item!r} needs {what}, got {text.strip()!r}")
    return v


def parse_assign(text: str | None, *, pair: bool = False, option: str = "--fixed") -> dict:
    """``NAME=VALUE,...`` (or, with ``pair``, ``NAME=MEDIAN:LOGSTD,...``) as a dict of
    finite numbers; anything else is an :class:`OptionError` naming the option."""
    out: dict = {}
    if not text:
        return out
    for item in text.split(","):
        k, _, v = item.partition("=")
        if not v or not k.strip():
            form = "NAME=MEDIAN:LOGSTD" if pair else "NAME=VALUE"
            raise OptionError(f"{option}: expected {form}, got {item!r}")
        if pair:
            med, _, lstd = v.partition(":")
            out[k.strip()] = (
                _number(med, option, item, positive=True),
                _number(lstd or "0.5", option, item, positive=True),
            )
        else:
            out[k.strip()] = _number(v, option, item)
    return out


def _names(text: str | None) -> tuple[str, ...]:
    return tuple(p.strip() for p in (text or "").split(",") if p.strip())


def _calibrate(args: argparse.Namespace):
    """The measurements read and calibrated as the options say."""
    if not math.isfinite(args.smoothness) or args.smoothness < 0:
        raise OptionError(f"--smoothness must be a finite number >= 0, got {args.smoothness}")
    fixed = parse_assign(args.fixed, option="--fixed") or None
    init = parse_assign(args.init, option="--init") or None
    priors = Priors(
        prior=parse_assign(args.prior, pair=True, option="--prior") or None,
        smoothness=args.smoothness,
    )
    if args.out:  # before the work
        check_writable(args.out, args.overwrite)
    packing = load_packing_file(args.packing) if args.packing else None
    meas = read_measurements(args.data, packing=packing)
    if meas.packing is None:
        raise LoadError(f"{args.data} names no packing; pass --packing FILE")
    return calibrate(
        meas.packing,
        meas,
        fit=_names(args.params),
        fixed=fixed,
        init=init,
        route=args.route,
        per_contact=_names(args.per_contact) or None,
        optimizer=Optimizer(args.optimizer, steps=args.steps),
        priors=priors,
        discrete=DiscreteOptions(solver=args.solver),
        progress=Progress(progress(args), every=args.progress_every),  # lines on a terminal
    )


def run(args: argparse.Namespace) -> int:
    if args.example:
        path = write_example(args.example, overwrite=args.overwrite)
        print(f"wrote a sample measurement file {path.resolve()}; calibrate it with")
        print(f"  jaxgran calibrate {args.example}")
        return 0
    if args.data is None:
        raise OptionError("give a measurement file DATA (or --example FILE to write one)")
    res = _calibrate(args)
    doc = res.to_dict()
    doc["data"] = str(Path(args.data).resolve())
    print(json.dumps(doc, indent=2) if args.json else res.summary())
    if args.out:
        out = Path(args.out)
        atomic_write(out, json.dumps(doc, indent=2), overwrite=args.overwrite)
        if not args.json:
            print(f"results in {out.resolve()}")
    return 0
