"""Measurement files: the JSON and CSV formats of :mod:`jaxgran.measurements`' data.

The formats (JSON ``"format": "jaxgran-measurements", "version": 1``, and CSV; the stress
forms; a sample) are described in ``docs/measurements.md``. This module reads and writes
them and nothing else: :func:`parse_measurements` reads a file into a
:class:`MeasurementFile` (the cases as written, and the ``"packing"`` entry as a spec, not
loaded), whose :meth:`MeasurementFile.measurements` builds the cases once the caller has the
packing (and, for loads given as a stress, the caller's ``stress_loads``).
:func:`jaxgran.calibrate.read_measurements` composes the two with loading or generating the
packing. :func:`write_measurements` writes cases atomically (:mod:`jaxgran.io.atomic`).

Reading: every failure is a :class:`~jaxgran.errors.ParseError` naming the file (and the line,
for CSV): bytes that are not UTF-8 (a BOM is accepted), a folder or other non-regular file,
invalid or too deeply nested JSON, ``NaN``/``Infinity`` or numbers beyond float64, entries of
the wrong type (a string where a number belongs, ``1.5`` where a particle index belongs),
infinite measured values.
"""

from __future__ import annotations

import csv
import dataclasses
import json
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np

from ..conventions import rotation_dim, strain_labels, strain_size
from ..errors import LoadError, OutputExistsError, ParseError
from ..measurements import (
    Case,
    DisplacementCase,
    Measurements,
    StrainCase,
    StressStrainCase,
    float_array,
    int_array,
    number,
    per_entry,
    strain_vector,
    stress_from_mapping,
)
from ..stress_vector import conjugate_factors, stress_label_index
from ._common import read_json, read_text
from .atomic import atomic_write

__all__ = ["MeasurementFile", "parse_measurements", "write_measurements"]

StressLoads = Callable[[Any, np.ndarray], tuple]
"""``(packing, conjugate stress (n,)) -> (forces (N, d), moments (N, r))``."""


@dataclasses.dataclass(frozen=True)
class MeasurementFile:
    """A measurement file as read, before the cases meet their packing.

    Fields: path; kind (``"json"`` or ``"csv"``); packing_source (the ``"packing"`` entry,
    or the CSV's ``# packing:`` / ``# generate:`` line, as a dict; ``None`` if absent);
    source_line (its CSV line); description; entries (the JSON case objects, or the CSV's
    ``(name, rows)`` groups)."""

    path: Path
    kind: Literal["json", "csv"]
    packing_source: dict | None
    source_line: int | None
    description: str
    entries: tuple

    def measurements(self, packing=None, *, stress_loads: StressLoads | None = None):
        """:class:`~jaxgran.measurements.Measurements` of the file's cases with ``packing``
        (needed by displacement cases; ``None`` otherwise allowed). ``stress_loads`` gives
        the loads of a displacement case whose loads are a stress."""
        if self.kind == "csv":
            d = _csv_dim(self.entries, packing)
            cases = tuple(_case_from_csv(n, g, packing, d, self.path) for n, g in self.entries)
        else:
            d = packing.dim if packing is not None else _json_dim(self.entries)
            cases = tuple(
                _case_from_json(c, i, packing, d, self.path, stress_loads)
                for i, c in enumerate(self.entries)
            )
        return Measurements(
            cases=cases,
            packing=packing,
            packing_source=self.packing_source,
            description=self.description,
            path=str(self.path),
        )


def parse_measurements(path: str | Path) -> MeasurementFile:
    """Read a measurement file (``.json`` or ``.csv``) into a :class:`MeasurementFile`;
    :class:`~jaxgran.errors.ParseError` naming the file (and line) on malformed input."""
    path = Path(path)
    return _parse_csv(path) if path.suffix.lower() == ".csv" else _parse_json(path)


# --------------------------------------------------------------------------- JSON


def _case_from_json(c: Mapping, i: int, packing, d: int, path, stress_loads) -> Case:
    if not isinstance(c, Mapping):
        raise ParseError(f"case {i} must be an object, got {c!r:.60}", path=path)
    name = str(c.get("name", f"case {i}"))
    route = c.get("route")
    if route is None:
        route = "displacement" if "observed" in c else "stress_strain" if "block" in c else "strain"
    where = f"case {name!r}"
    build = {"strain": _json_strain, "stress_strain": _json_stress_strain}
    try:
        if route in build:
            return build[route](c, d, name, where)
        if route == "displacement":
            return _json_displacement(c, packing, d, name, where, path, stress_loads)
    except LoadError as exc:
        raise ParseError(str(exc), path=path) from exc
    except KeyError as exc:
        raise ParseError(f"{where}: missing entry {exc}", path=path) from exc
    except (TypeError, ValueError, AttributeError) as exc:
        raise ParseError(f"{where}: malformed entry: {exc}", path=path) from exc
    raise ParseError(f"{where}: unknown route {route!r:.40}", path=path)


def _json_strain(c: Mapping, d: int, name: str, where: str) -> StrainCase:
    st = c["strain"]
    scale = number(st.get("scale", 1.0), f"{where} strain.scale")
    strain = strain_vector(st["values"], d, what=f"{where} strain") * scale
    n, labels = strain_size(d), strain_labels(d)
    std = per_entry(st.get("std"), (n,), what=f"{where} std", labels=labels)
    weight = per_entry(st.get("weight"), (n,), what=f"{where} weight", labels=labels)
    stress = stress_from_mapping(c["stress"], d, what=f"{where} stress")[0]
    return StrainCase(
        stress=stress,
        strain=strain,
        std=None if std is None else std * scale,
        weight=weight,
        name=name,
    )


def _json_stress_strain(c: Mapping, d: int, name: str, where: str) -> StressStrainCase:
    block = c.get("block", "full")
    st = c["strain"]
    scale = number(st.get("scale", 1.0), f"{where} strain.scale")
    strain = strain_vector(st["values"], d, what=f"{where} strain", fill=0.0) * scale
    vals, std, weight = stress_from_mapping(c["stress"], d, what=f"{where} stress", missing=np.nan)
    if block == "A":
        k = d * d
        vals, std, weight = (None if a is None else a[:k] for a in (vals, std, weight))
        strain = strain[:k]
    return StressStrainCase(
        strain=strain, stress=vals, std=std, weight=weight, block=block, name=name
    )


def _json_loads(c: Mapping, packing, d: int, where: str, path, stress_loads):
    """(forces (N, d), moments (N, r)) of a displacement case: rows, or a stress."""
    N, r = packing.num_particles, rotation_dim(d)
    loads = c.get("loads", {})
    if "stress" not in loads:
        forces = _sparse_rows(loads.get("forces", []), N, d, what=f"{where} loads.forces")
        moments = _sparse_rows(loads.get("moments", []), N, r, what=f"{where} loads.moments")
        return forces, moments
    target = stress_from_mapping(loads["stress"], d, what=f"{where} loads.stress")[0]
    if stress_loads is None:
        raise ParseError(
            f"{where}: loads given as a stress need stress_loads= (the caller's "
            "loads for a stress, e.g. jaxgran.calibrate.read_measurements)",
            path=path,
        )
    return tuple(np.asarray(a, float) for a in stress_loads(packing, target))


def _json_displacement(c: Mapping, packing, d, name, where, path, stress_loads):
    if packing is None:
        raise ParseError(f"{where}: a displacement case needs the packing", path=path)
    N, r = packing.num_particles, rotation_dim(d)
    forces, moments = _json_loads(c, packing, d, where, path, stress_loads)
    ob = c["observed"]
    if not isinstance(ob, Mapping):
        raise LoadError(f"{where}: 'observed' must be an object")
    parts = (
        int_array(ob["particles"], f"{where} observed.particles")
        if "particles" in ob
        else np.arange(N)
    )
    if parts.ndim != 1:
        raise LoadError(f"{where}: observed.particles must be a list of integers")
    scale = number(ob.get("scale", 1.0), f"{where} observed.scale")

    def arr(key, k):
        v = ob.get(key)
        if v is None:
            return None
        a = float_array(v, f"{where} observed.{key}")
        if a.shape != (len(parts), k):
            raise ParseError(
                f"{where}: observed.{key} must have shape ({len(parts)}, {k})", path=path
            )
        return a * scale

    def sc(key):
        v = ob.get(key)
        return None if v is None else float_array(v, f"{where} observed.{key}") * scale

    return DisplacementCase(
        forces=forces,
        moments=moments,
        particles=parts,
        u=arr("u", d),
        omega=arr("omega", r),
        std_u=sc("std_u"),
        std_omega=sc("std_omega"),
        weight_u=ob.get("weight_u"),
        weight_omega=ob.get("weight_omega"),
        frame=c.get("frame", "reference"),
        name=name,
    )


def _sparse_rows(rows, N: int, k: int, *, what: str) -> np.ndarray:
    out = np.zeros((N, k))
    for j, row in enumerate(rows):
        if not isinstance(row, list | tuple) or len(row) != k + 1:
            raise LoadError(f"{what}: row {j} must be [particle, {k} components], got {row!r:.60}")
        p = int(int_array([row[0]], f"{what}: row {j}: the particle")[0])
        if not 0 <= p < N:
            raise LoadError(f"{what}: row {j}: particle {p} out of range 0..{N - 1}")
        vals = float_array(list(row[1:]), f"{what}: row {j}")
        if not np.isfinite(vals).all():
            raise LoadError(f"{what}: row {j}: loads must be finite numbers")
        out[p] += vals
    return out


def _parse_json(path: Path) -> MeasurementFile:
    doc = read_json(path)
    if (
        not isinstance(doc, dict)
        or doc.get("format", "jaxgran-measurements") != "jaxgran-measurements"
    ):
        raise ParseError('not a jaxgran-measurements file ("format" key)', path=path)
    version = doc.get("version", 1)
    if isinstance(version, bool) or version != 1:
        raise ParseError(f"unsupported version {version!r:.40} (this reader reads 1)", path=path)
    cases_doc = doc.get("cases")
    if not isinstance(cases_doc, list):
        raise ParseError(f"'cases' must be a list of cases, got {cases_doc!r:.40}", path=path)
    if not cases_doc:
        raise ParseError("no cases", path=path)
    for i, c in enumerate(cases_doc):
        if not isinstance(c, Mapping):
            raise ParseError(f"case {i} must be an object, got {c!r:.60}", path=path)
    return MeasurementFile(
        path=path,
        kind="json",
        packing_source=doc.get("packing"),
        source_line=None,
        description=str(doc.get("description", "")),
        entries=tuple(cases_doc),
    )


def _json_dim(cases) -> int:
    for c in cases:
        for key in ("stress", "strain"):
            v = c.get(key, {})
            for sub in ("table", "conjugate", "values"):
                x = v.get(sub) if isinstance(v, Mapping) else None
                if isinstance(x, list) and len(x) in (12, 36):
                    return 2 if len(x) == 12 else 3
                if isinstance(x, Mapping) and any(
                    k.endswith("z") and k.startswith("eps") for k in x
                ):
                    return 3
    return 2


# --------------------------------------------------------------------------- CSV

_CSV_HEADER = ["case", "route", "quantity", "particle", "component", "value", "std"]


def _parse_csv(path: Path) -> MeasurementFile:
    lines = read_text(path).split("\n")  # physical lines (str.splitlines also splits at \x85)
    source, source_line = None, None
    body = []
    for lineno, line in enumerate(lines, start=1):
        s = line.strip()
        if s.startswith("#"):
            key, _, rest = s[1:].partition(":")
            key = key.strip().lower()
            if key == "packing":
                source, source_line = {"file": rest.strip()}, lineno
            elif key == "generate":
                toks = rest.split()
                if not toks:
                    raise ParseError("'# generate:' needs a generator name", path=path, line=lineno)
                source, source_line = {"generate": toks[0]}, lineno
                for t in toks[1:]:
                    k, _, v = t.partition("=")
                    try:
                        source[k] = json.loads(v)
                    except json.JSONDecodeError:
                        source[k] = v
            continue
        if s:
            body.append((lineno, line))
    if not body:
        raise ParseError("empty CSV", path=path)
    header = [h.strip() for h in next(csv.reader([body[0][1]]))]
    if header[: len(_CSV_HEADER) - 1] != _CSV_HEADER[:-1]:
        raise ParseError(f"CSV header must be {','.join(_CSV_HEADER)}", path=path, line=body[0][0])
    groups: dict[str, dict] = {}
    order: list[str] = []
    for lineno, line in body[1:]:
        row = [x.strip() for x in next(csv.reader([line]))]
        row += [""] * (len(_CSV_HEADER) - len(row))
        case, route, qty, part, comp, val, std = row[:7]
        value, sd, pi = _csv_numbers(val, std, part, path, lineno)
        if case not in groups:
            groups[case] = {"route": route, "rows": []}
            order.append(case)
        elif groups[case]["route"] != route:
            raise ParseError(f"case {case!r} has two routes", path=path, line=lineno)
        groups[case]["rows"].append((lineno, qty, pi, comp, value, sd))
    return MeasurementFile(
        path=path,
        kind="csv",
        packing_source=source,
        source_line=source_line,
        description="",
        entries=tuple((name, groups[name]) for name in order),
    )


def _csv_dim(entries, packing) -> int:
    if packing is not None:
        return packing.dim
    rows = (r for _, g in entries for r in g["rows"] if r[1] != "stress")
    return 3 if any(r[3].endswith("z") or r[3] == "z" for r in rows) else 2


def _csv_numbers(val: str, std: str, part: str, path, lineno: int):
    """(value, std or None, particle or None) of a CSV row; ParseError naming the line for a
    token that is not a finite number (NaN and infinities included) or not an integer."""
    try:
        value = float(val)
        sd = float(std) if std else None
        pi = int(part) if part else None
    except ValueError as exc:
        raise ParseError(f"bad number: {exc}", path=path, line=lineno) from exc
    if not np.isfinite(value) or (sd is not None and not np.isfinite(sd)):
        raise ParseError(
            f"value {val!r} and std {std!r} must be finite numbers (leave a missing std empty, "
            "and leave out a quantity that was not measured)",
            path=path,
            line=lineno,
        )
    return value, sd, pi


def _case_from_csv(name: str, g: dict, packing, d: int, path) -> Case:
    route, _, option = g["route"].partition(":")
    if route in ("strain", "stress_strain"):
        return _csv_continuum(name, g, route, option, d, path)
    if route == "displacement":
        return _csv_displacement(name, g, option, packing, d, path)
    raise ParseError(f"case {name!r}: unknown route {g['route']!r}", path=path)


def _csv_continuum(name: str, g: dict, route: str, option: str, d: int, path) -> Case:
    n = strain_size(d)
    elabels = strain_labels(d)
    factors = conjugate_factors(d)
    stress = np.full(n, np.nan)
    stress_std = np.full(n, np.nan)
    strain = np.full(n, np.nan)
    strain_std = np.full(n, np.nan)
    for lineno, qty, _, comp, value, sd in g["rows"]:
        if qty == "stress":
            i = stress_label_index(comp, d)
            if i is None:
                raise ParseError(f"unknown stress label {comp!r}", path=path, line=lineno)
            stress[i] = value * factors[i]
            stress_std[i] = np.nan if sd is None else sd * factors[i]
        elif qty == "strain":
            if comp not in elabels:
                raise ParseError(f"unknown strain label {comp!r}", path=path, line=lineno)
            i = elabels.index(comp)
            strain[i] = value
            strain_std[i] = np.nan if sd is None else sd
        else:
            raise ParseError(
                f"quantity {qty!r} does not belong to route {route!r}", path=path, line=lineno
            )
    try:
        if route == "strain":
            std = strain_std if np.isfinite(strain_std[np.isfinite(strain)]).all() else None
            return StrainCase(
                stress=np.nan_to_num(stress, nan=0.0), strain=strain, std=std, name=name
            )
        block = option or "full"
        std = stress_std if np.isfinite(stress_std[np.isfinite(stress)]).all() else None
        strain = np.nan_to_num(strain, nan=0.0)
        if block == "A":
            return StressStrainCase(
                strain=strain[: d * d],
                stress=stress[: d * d],
                std=None if std is None else std[: d * d],
                block="A",
                name=name,
            )
        return StressStrainCase(strain=strain, stress=stress, std=std, block="full", name=name)
    except LoadError as exc:
        raise ParseError(str(exc), path=path) from exc


def _csv_displacement(name: str, g: dict, option: str, packing, d: int, path) -> Case:
    r = rotation_dim(d)
    ax = "xyz"
    if packing is None:
        raise ParseError(f"case {name!r}: a displacement case needs the packing", path=path)
    N = packing.num_particles
    forces, moments = np.zeros((N, d)), np.zeros((N, r))
    obs: dict[int, dict] = {}
    for lineno, qty, pi, comp, value, sd in g["rows"]:
        if pi is None or not 0 <= pi < N:
            raise ParseError(f"particle index {pi} out of range 0..{N - 1}", path=path, line=lineno)
        if comp not in ax[:d] and not (qty in ("moment", "omega") and comp in ax):
            raise ParseError(f"bad component {comp!r}", path=path, line=lineno)
        k = ax.index(comp)
        if qty in ("moment", "omega"):
            k = 0 if d == 2 else k
        if qty == "force":
            forces[pi, k] += value
        elif qty == "moment":
            moments[pi, k] += value
        elif qty in ("u", "omega"):
            o = obs.setdefault(
                pi,
                {
                    "u": np.full(d, np.nan),
                    "omega": np.full(r, np.nan),
                    "su": np.full(d, np.nan),
                    "sw": np.full(r, np.nan),
                },
            )
            o[qty][k] = value
            o["su" if qty == "u" else "sw"][k] = np.nan if sd is None else sd
        else:
            raise ParseError(
                f"quantity {qty!r} does not belong to route displacement",
                path=path,
                line=lineno,
            )
    parts = np.asarray(sorted(obs), dtype=np.int64)
    u = np.stack([obs[p]["u"] for p in parts]) if len(parts) else np.zeros((0, d))
    w = np.stack([obs[p]["omega"] for p in parts]) if len(parts) else np.zeros((0, r))
    su = np.stack([obs[p]["su"] for p in parts]) if len(parts) else None
    sw = np.stack([obs[p]["sw"] for p in parts]) if len(parts) else None
    has_w = np.isfinite(w).any()
    std_u = su if su is not None and np.isfinite(su[np.isfinite(u)]).all() else None
    std_w = sw if sw is not None and has_w and np.isfinite(sw[np.isfinite(w)]).all() else None
    try:
        return DisplacementCase(
            forces=forces,
            moments=moments,
            particles=parts,
            u=u if np.isfinite(u).any() else None,
            omega=w if has_w else None,
            std_u=std_u,
            std_omega=std_w,
            frame="free" if option == "free" else "reference",
            name=name,
        )
    except LoadError as exc:
        raise ParseError(str(exc), path=path) from exc


# --------------------------------------------------------------------------- writing


def _nan_list(a) -> list:
    a = np.asarray(a, dtype=np.float64)
    return (
        [None if not np.isfinite(x) else float(x) for x in a.ravel()]
        if a.ndim <= 1
        else [_nan_list(row) for row in a]
    )


def write_measurements(
    cases: Sequence[Case],
    path: str | Path,
    *,
    packing_source: dict | None = None,
    description: str = "",
    overwrite: bool = False,
) -> Path:
    """Write cases as a JSON measurement file that :func:`read_measurements` reads back.

    ``packing_source`` is the ``"packing"`` entry (e.g. ``{"file": "packing.npz"}`` or a
    generator spec). Refuses to replace an existing file unless ``overwrite``."""
    path = Path(path)
    if path.exists() and not overwrite:
        raise OutputExistsError(f"{path} exists; pass overwrite=True to replace it")
    docs = [_case_doc(c) for c in cases]
    doc = {"format": "jaxgran-measurements", "version": 1, "description": description}
    if packing_source is not None:
        doc["packing"] = packing_source
    doc["cases"] = docs
    atomic_write(path, json.dumps(doc, indent=1), overwrite=overwrite)
    return path


def _case_doc(c) -> dict:
    """The JSON object of one case."""
    if isinstance(c, StrainCase):
        e = {"values": _nan_list(c.strain)}
        if c.std is not None:
            e["std"] = _nan_list(c.std)
        if c.weight is not None:
            e["weight"] = _nan_list(c.weight)
        return {
            "name": c.name,
            "route": "strain",
            "stress": {"conjugate": _nan_list(c.stress)},
            "strain": e,
        }
    if isinstance(c, StressStrainCase):
        k = len(c.stress)
        strain = np.zeros(12 if k in (4, 12) else 36)
        strain[: len(c.strain)] = c.strain
        s: dict = {
            "conjugate": _nan_list(np.concatenate([c.stress, np.full(len(strain) - k, np.nan)]))
        }
        for fld in ("std", "weight"):
            v = getattr(c, fld)
            if v is not None:
                s[fld] = _nan_list(np.concatenate([v, np.full(len(strain) - k, np.nan)]))
        return {
            "name": c.name,
            "route": "stress_strain",
            "block": c.block,
            "strain": {"values": _nan_list(strain)},
            "stress": s,
        }
    if isinstance(c, DisplacementCase):
        f = np.asarray(c.forces)
        m = np.asarray(c.moments)
        nzf = np.flatnonzero(np.abs(f).sum(1))
        nzm = np.flatnonzero(np.abs(m).sum(1))
        ob: dict = {"particles": np.asarray(c.particles).tolist()}
        for key in ("u", "omega"):
            if getattr(c, key) is not None:
                ob[key] = _nan_list(getattr(c, key))
        for key in ("std_u", "std_omega", "weight_u", "weight_omega"):
            v = getattr(c, key)
            if v is not None:
                ob[key] = np.asarray(v, float).tolist()
        return {
            "name": c.name,
            "route": "displacement",
            "frame": c.frame,
            "loads": {
                "forces": [[int(i), *map(float, f[i])] for i in nzf],
                "moments": [[int(i), *map(float, m[i])] for i in nzm],
            },
            "observed": ob,
        }
    raise LoadError(f"cannot write {type(c).__name__}")
