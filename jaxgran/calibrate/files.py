"""Measurement files with their packing: :func:`read_measurements` composes the file layer
(:mod:`jaxgran.io.measurements`, which only parses) with loading or generating the packing
the file names and with the loads of a stress (:func:`jaxgran.loads.loads_for_stress`);
:func:`write_example` writes the sample file of ``jaxgran calibrate --example``."""

from __future__ import annotations

import json
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from .. import packings as gen_mod
from ..conventions import float64, strain_labels
from ..errors import JaxgranError, OptionError, ParseError
from ..io import load_any
from ..io.atomic import atomic_write, check_writable
from ..io.measurements import parse_measurements
from ..law import LinearContactLaw
from ..loads import loads_for_stress
from ..measurements import Measurements, float_array, int_array, number
from ..packing import Packing
from ..paper import paper_tables
from .synthetic import synthetic_cases

__all__ = [
    "MAX_GENERATED_PARTICLES",
    "load_packing_file",
    "packing_from_source",
    "read_measurements",
    "write_example",
]


@float64
def read_measurements(path: str | Path, *, packing=None) -> Measurements:
    """Read a measurement file (``.json`` or ``.csv``; format in ``docs/measurements.md``)
    with its packing.

    ``packing`` overrides the packing the file names (and is needed when it names none
    and a case is a displacement case). Raises :class:`jaxgran.errors.ParseError` naming the
    file (and line, for CSV) on malformed input."""
    doc = parse_measurements(path)
    if packing is None and doc.packing_source is not None:
        packing = packing_from_source(
            doc.packing_source, doc.path.parent, doc.path, doc.source_line
        )
    return doc.measurements(packing, stress_loads=stress_loads)


def stress_loads(packing, target) -> tuple[np.ndarray, np.ndarray]:
    """Forces (N, d) and moments (N, r) whose discrete stress is the conjugate ``target``
    (:func:`jaxgran.loads.loads_for_stress`)."""
    lf = loads_for_stress(packing, target, moments=True, vector="conjugate")
    return np.asarray(lf.forces), np.asarray(lf.moments)


def load_packing_file(path: str | Path):
    """Read a packing file of any format :func:`jaxgran.io.load_any` reads."""
    return load_any(str(path))


MAX_GENERATED_PARTICLES = 20_000
"""The most particles a measurement file may ask a generator for (``"generate"``): a larger
``n`` is refused before anything is generated (a few bytes must not exhaust memory)."""


def _spec_int(spec: dict, key: str, path, line) -> int:
    v = spec.pop(key, None)
    if v is None:
        raise ParseError(f"packing generator: {key!r} is missing", path=path, line=line)
    if isinstance(v, bool) or not isinstance(v, int | float) or v != int(v) or v < 1:
        raise ParseError(
            f"packing generator: {key!r} must be a positive integer, got {v!r}",
            path=path,
            line=line,
        )
    return int(v)


def _specnumber(spec: dict, key: str, path, line) -> float:
    v = spec.pop(key, None)
    if isinstance(v, bool) or not isinstance(v, int | float) or not np.isfinite(v) or v <= 0:
        raise ParseError(
            f"packing generator: {key!r} must be a positive number, got {v!r}",
            path=path,
            line=line,
        )
    return float(v)


def _generated_packing(spec: dict, path, line) -> Any:
    kind = spec.pop("generate")
    fn = getattr(gen_mod, kind, None) if isinstance(kind, str) and kind.isidentifier() else None
    if fn is None or kind.startswith("_") or not callable(fn):
        raise ParseError(f"unknown packing generator {kind!r}", path=path, line=line)
    n = _spec_int(spec, "n", path, line)
    if n > MAX_GENERATED_PARTICLES:
        raise ParseError(
            f"packing generator: n = {n} particles asked; a measurement file may generate at "
            f"most {MAX_GENERATED_PARTICLES} (jaxgran.calibrate.files.MAX_GENERATED_PARTICLES)",
            path=path,
            line=line,
        )
    radius = _specnumber(spec, "radius", path, line)
    try:
        return fn(n, radius, **spec).packing
    except (JaxgranError, TypeError, ValueError, AttributeError, ArithmeticError) as exc:
        raise ParseError(f"generator {kind!r}: {exc}", path=path, line=line) from exc


def packing_from_source(spec: Mapping, base: Path, path, line: int | None = None) -> Any:
    """The packing a measurement file names (its ``"packing"`` entry): a file (relative to
    ``base``), a generator of :mod:`jaxgran.packings` or explicit arrays; ParseError naming
    the file and line otherwise."""
    if not isinstance(spec, Mapping):
        raise ParseError(
            f"'packing' must be an object ('file', 'generate' or 'positions'), got {spec!r:.60}",
            path=path,
            line=line,
        )
    spec = dict(spec)
    if "file" in spec:
        if not isinstance(spec["file"], str) or not spec["file"]:
            raise ParseError(
                f"packing file must be a path, got {spec['file']!r}", path=path, line=line
            )
        f = Path(spec["file"])
        if not f.is_absolute():
            f = base / f
        return load_packing_file(f)
    if "generate" in spec:
        return _generated_packing(spec, path, line)
    if "positions" in spec:
        try:
            contacts = spec.get("contacts")
            return Packing.from_arrays(
                float_array(spec["positions"], "packing.positions"),
                float_array(spec.get("radii"), "packing.radii"),
                None if contacts is None else int_array(contacts, "packing.contacts"),
                volume=spec.get("volume"),
                origin=spec.get("origin"),
                gap_tolerance=number(spec.get("gap_tolerance", 0.0), "packing.gap_tolerance"),
            )
        except (JaxgranError, TypeError, ValueError) as exc:
            raise ParseError(f"packing: {exc}", path=path, line=line) from exc
    raise ParseError("packing: give 'file', 'generate' or 'positions'", path=path, line=line)


def write_example(path, *, overwrite: bool = False) -> Path:
    """Write a sample measurement file (``jaxgran calibrate --example FILE``): a generated
    packing, the paper's two loading cases of Table 1 and a shear case, with the strains
    that kn = 1000, ks = 100, G = 100 produce, 1 % noise and its standard deviations. It
    reads back with :func:`~jaxgran.measurements.read_measurements` and calibrates; the
    format is described in docs/measurements.md."""
    path = check_writable(path, overwrite)
    if path.suffix.lower() != ".json":
        raise OptionError(f"--example writes JSON: give a FILE.json, got {path.name!r}")
    labels = list(strain_labels(2))
    t1 = paper_tables()["table1_applied_stress"]
    shear = {"sigma_xy": 1.0, "sigma_yx": 1.0}
    rows = t1["rows"]
    doc = {
        "format": "jaxgran-measurements",
        "version": 1,
        "description": "sample written by `jaxgran calibrate --example`: the strains that "
        "kn = 1000 lb/in, ks = 100 lb/in, G = 100 lb-in/rad produce under Table 1's loading "
        "cases and a shear, with 1 % noise; calibrate it with `jaxgran calibrate FILE`",
        "packing": {
            "generate": "random_disks",
            "n": 60,
            "radius": 0.25,
            "target_coordination": 4.6,
            "seed": 0,
        },
        "cases": [
            {"name": c, "route": "strain", "stress": dict(zip(rows, t1[f"case_{c}"], strict=True))}
            for c in ("I", "II")
        ]
        + [{"name": "shear", "route": "strain", "stress": shear}],
    }
    for c in doc["cases"]:  # placeholders, so that the file reads; replaced just below
        c["strain"] = {"values": [0.0] * len(labels), "scale": 1e-4}
    with tempfile.TemporaryDirectory() as tmp:
        draft = Path(tmp) / "draft.json"
        draft.write_text(json.dumps(doc))
        meas = read_measurements(draft)
    law = LinearContactLaw(1000.0, 100.0, 100.0)
    clean = synthetic_cases(meas.packing, law, stresses=[c.stress for c in meas.cases])
    rng = np.random.default_rng(0)
    for c, syn in zip(doc["cases"], clean, strict=True):
        e = np.asarray(syn.strain) * 1e4
        std = 0.01 * np.abs(e) + 1e-3 * np.abs(e).max()
        noisy = e + std * rng.standard_normal(e.shape)
        c["strain"] = {
            "values": {k: round(float(v), 6) for k, v in zip(labels, noisy, strict=True)},
            "std": {k: round(float(v), 6) for k, v in zip(labels, std, strict=True)},
            "scale": 1e-4,
        }
    atomic_write(path, json.dumps(doc, indent=1) + "\n", overwrite=overwrite)
    return path
