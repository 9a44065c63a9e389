"""``jaxgran tensors FILE``: the constitutive matrix [C] (eqn 68), the tensors A-H (eqns
59-67) and the moduli of a packing or DEM state, by the microstructural continuum method.

The packing is read as :func:`jaxgran.io.read_dem` reads it (any format; DEM options of
:func:`jaxgran.cli.common.add_dem_options`); the law is ``--law`` (default: the
stiffnesses of ``--contacts`` when it carries kn and ks, else the linear springs ``--kn
--ks --G``). A periodic cell is unfolded contact by contact
(:func:`jaxgran.homogenize.cell_as_packing`), so its [C] is the polynomial method's of the
cell. Moduli: :func:`jaxgran.moduli.moduli_from_C` (the uniform-strain block A, and
``relaxed_``: the higher-order stresses T and M set to zero).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from ..continuum import constitutive_matrix, constitutive_tensors
from ..conventions import strain_labels
from ..homogenize import cell_as_packing
from ..io.atomic import atomic_write, check_writable
from ..moduli import MODULI_NAMES_2D, MODULI_NAMES_3D, mandel, moduli_from_C
from ..periodic import PeriodicPacking
from .common import add_dem_options, add_law_options, as_linear, build_law, read_state, source_line


def add_command(sub) -> argparse.ArgumentParser:
    t = sub.add_parser(
        "tensors", help="[C], the tensors A-H and the moduli of a packing or DEM state"
    )
    t.add_argument("packing", help="a packing or DEM file (any format jaxgran reads)")
    add_dem_options(t)
    add_law_options(t)
    t.add_argument("--json", metavar="FILE", help="write [C], A-H and the moduli as JSON")
    t.add_argument("--overwrite", action="store_true")
    t.set_defaults(func=run)
    return t


def tensors_report(state, law) -> dict:
    """[C], A-H, the moduli and the source of ``state`` under ``law`` (JSON-ready)."""
    packing = state.packing
    flat = cell_as_packing(packing) if isinstance(packing, PeriodicPacking) else packing
    lin = as_linear(law, packing)
    C = np.asarray(constitutive_matrix(flat, lin))
    ten = constitutive_tensors(flat, lin)
    d = packing.dim
    mods = moduli_from_C(C, d)
    names = MODULI_NAMES_2D if d == 2 else MODULI_NAMES_3D
    return {
        "source": state.source,
        "particles": int(packing.num_particles),
        "contacts": int(packing.num_contacts),
        "law": type(law).__name__,
        "strain_labels": list(strain_labels(d)),
        "C": C.tolist(),
        "tensors": {k: np.asarray(getattr(ten, k)).tolist() for k in "ABCEFH"},
        "mandel_A": mandel(np.asarray(ten.A)).tolist(),
        "moduli": {p + k: float(mods[p + k]) for p in ("", "relaxed_") for k in names},
    }


def format_report(rep: dict) -> str:
    lines = [
        f"source: {source_line(rep['source'])}",
        f"{rep['particles']} particles, {rep['contacts']} contacts; law {rep['law']}",
        "",
        f"{'modulus':16s}{'uniform strain':>18s}{'relaxed (T=M=0)':>18s}",
    ]
    mods = rep["moduli"]
    for k in (k for k in mods if not k.startswith("relaxed_")):
        lines.append(f"{k:16s}{mods[k]:18.6g}{mods['relaxed_' + k]:18.6g}")
    lines += ["", "A (eqn 62), Mandel form:"]
    lines += ["  " + " ".join(f"{v:13.6g}" for v in row) for row in rep["mandel_A"]]
    lines += ["", "tensors A-H (eqns 62-67): shape, Frobenius norm"]
    for k, v in rep["tensors"].items():
        a = np.asarray(v)
        lines.append(f"  {k}: {a.shape}, {np.linalg.norm(a):.6g}")
    labels = rep["strain_labels"]
    lines += ["", "[C] (eqn 68), rows and columns " + " ".join(labels) + ":"]
    lines += ["  " + " ".join(f"{v:11.4g}" for v in row) for row in rep["C"]]
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    if args.json:  # before the work
        check_writable(args.json, args.overwrite)
    state = read_state(args)
    law = build_law(args, state)
    rep = tensors_report(state, law)
    print(format_report(rep))
    if args.json:
        atomic_write(args.json, json.dumps(rep, indent=2), overwrite=args.overwrite)
        print(f"report in {Path(args.json).resolve()}")
    return 0
