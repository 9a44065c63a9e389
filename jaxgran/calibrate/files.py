"""Measurement files with their packing: the sample file of ``jaxgran calibrate --example``."""

from __future__ import annotations

import json
import tempfile
from pathlib import Path

import numpy as np

from ..conventions import strain_labels
from ..errors import OptionError
from ..io.atomic import atomic_write, check_writable
from ..law import LinearContactLaw
from ..measurements import read_measurements
from ..paper import paper_tables
from .synthetic import synthetic_cases

__all__ = ["write_example"]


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
