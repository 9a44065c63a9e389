"""A DEM state read from files: the packing (free or periodic) and, when the DEM code wrote
them, its contacts, contact points, forces, overlaps and per-contact stiffnesses.

:func:`read_dem` reads a particle file of any DEM format (:func:`jaxgran.io.detect_format`)
and, optionally, a contact file (LAMMPS/LIGGGHTS local dump, YADE contact export,
MercuryDPM ``.fstat``). When contacts come from a file they are used as given (no
detection), with the file's contact points, and:

* forces are in jaxgran's convention (:mod:`jaxgran.conventions`): ``force[c]`` acts on
  particle ``a`` of ``packing.contacts[c]``, tension positive. DEM codes report compressive
  normal forces as positive magnitudes, and each its own way round (LIGGGHTS: force on the
  first particle; YADE: ``normalForce``/``shearForce`` on id2; MercuryDPM: magnitudes and a
  normal from j to i); the readers convert, and a pair written ``(b, a)`` is swapped with
  its force negated.
* :meth:`DEMState.law_from_file` builds a per-contact :class:`~jaxgran.law.LinearContactLaw`
  from the file's kn, ks and rolling/twisting kr, ktw; :meth:`DEMState.prestress` wraps a
  law in :class:`~jaxgran.law.Prestressed` with the file's forces (geometric stiffness).
* :meth:`DEMState.equilibrium_residuals` sums the contact forces and moments on every
  particle (gravity, walls and inertia are not in the files: their particles show them).

In a periodic cell the centres are kept as the file writes them; each file contact takes
the image of b nearest to a (exact when the cell is wider than twice the largest contact),
and its contact point is moved by whole cell vectors next to particle a.
"""

from __future__ import annotations

import dataclasses
import os

import numpy as np

from ..errors import ContactLawError, FormatError, ParseError
from ..law import LinearContactLaw, Prestressed
from ..packing import Packing
from ..periodic import PeriodicPacking, minimum_images
from ._dem import (
    DEM_CONTACT_POINT,
    ContactTable,
    ParticleFrame,
    frame_dim,
    frame_packing,
    wants_periodic,
)

__all__ = ["DEMState", "EquilibriumResiduals", "read_dem"]


@dataclasses.dataclass(frozen=True)
class EquilibriumResiduals:
    """Per-particle sums of the contact forces and moments (N particles).

    force (N, d), moment (N, r) (about each particle's centre); scale (N,) the sum of the
    magnitudes of the contact forces on the particle (0 for a particle without contacts);
    relative (N,) ``|force| / scale`` (0 where scale is 0). A particle in static
    equilibrium under contact forces alone has ``relative`` near 0; one loaded by gravity,
    a wall or inertia shows that load."""

    force: np.ndarray
    moment: np.ndarray
    scale: np.ndarray
    relative: np.ndarray

    def worst(self, count: int = 5) -> list[tuple[int, float]]:
        """The ``count`` particles of largest relative residual, ``(index, relative)``."""
        order = np.argsort(-self.relative, kind="stable")[:count]
        return [(int(i), float(self.relative[i])) for i in order]


@dataclasses.dataclass(frozen=True)
class DEMState:
    """A packing and what the DEM code wrote about its contacts (module docstring).

    Fields (M contacts, d dimensions): packing (:class:`~jaxgran.Packing` or
    :class:`~jaxgran.periodic.PeriodicPacking`); source (dict: format, frame, timestep,
    periodic axes, files); contacts_from_file; force, normal_force, shear_force (M, d) on
    particle a, tension positive (None when not read); overlap (M,) positive when the
    particles overlap (the file's, else from the geometry); kn, ks, kr, ktw (M,) or None;
    lines (M,) the contact file's line of each contact (None when detected)."""

    packing: Packing | PeriodicPacking
    source: dict
    contacts_from_file: bool = False
    force: np.ndarray | None = None
    normal_force: np.ndarray | None = None
    shear_force: np.ndarray | None = None
    overlap: np.ndarray | None = None
    kn: np.ndarray | None = None
    ks: np.ndarray | None = None
    kr: np.ndarray | None = None
    ktw: np.ndarray | None = None
    lines: np.ndarray | None = None

    @property
    def periodic(self) -> bool:
        return isinstance(self.packing, PeriodicPacking)

    def equilibrium_residuals(self) -> EquilibriumResiduals:
        """Sum of the file's contact forces and moments on every particle (particle a gets
        ``f``, b gets ``-f``; moments ``r_ac x f`` and ``-r_bc x f``). Raises if no forces
        were read."""
        if self.force is None:
            raise FormatError("no contact forces were read (pass a contact file: contacts=)")
        p = self.packing
        n, d = p.num_particles, p.dim
        con = np.asarray(p.contacts)
        f = self.force
        r_ac, r_bc = np.asarray(p.r_ac), np.asarray(p.r_bc)
        F = np.zeros((n, d))
        np.add.at(F, con[:, 0], f)
        np.add.at(F, con[:, 1], -f)
        m_a, m_b = _moment(r_ac, f), _moment(r_bc, -f)
        Mo = np.zeros((n, m_a.shape[1]))
        np.add.at(Mo, con[:, 0], m_a)
        np.add.at(Mo, con[:, 1], m_b)
        mag = np.linalg.norm(f, axis=1)
        scale = np.zeros(n)
        np.add.at(scale, con[:, 0], mag)
        np.add.at(scale, con[:, 1], mag)
        rel = np.divide(np.linalg.norm(F, axis=1), scale, out=np.zeros(n), where=scale > 0)
        return EquilibriumResiduals(force=F, moment=Mo, scale=scale, relative=rel)

    def law_from_file(self, *, G: float | None = None) -> LinearContactLaw:
        """A per-contact :class:`~jaxgran.law.LinearContactLaw` from the file's stiffnesses:
        ``kn``, ``ks`` (both tangential directions), rolling ``kr`` (``Gs``, ``Gt``; in 2D
        the one rotation spring) and twisting ``ktw`` (``Gn``). Missing rotation springs
        are ``G`` (default 0). Raises ContactLawError when kn or ks was not read."""
        missing = [k for k in ("kn", "ks") if getattr(self, k) is None]
        if missing:
            raise ContactLawError(
                f"the contact file carries no {' or '.join(missing)} column: no law can be "
                "built from it (name a law instead, e.g. --law linear --kn ... --ks ...)"
            )
        g0 = 0.0 if G is None else float(G)
        kr = np.full(len(self.kn), g0) if self.kr is None else self.kr
        ktw = np.full(len(self.kn), g0) if self.ktw is None else self.ktw
        return LinearContactLaw(self.kn, self.ks, kr, Gn=ktw, Gs=kr, Gt=kr)

    def prestress(self, law=None) -> Prestressed:
        """``Prestressed(law, force=...)`` with the file's contact forces (on a, tension
        positive); ``law`` defaults to :meth:`law_from_file`."""
        if self.force is None:
            raise FormatError("no contact forces were read (pass a contact file: contacts=)")
        return Prestressed(self.law_from_file() if law is None else law, force=self.force)


def _moment(r: np.ndarray, f: np.ndarray) -> np.ndarray:
    """``r x f`` (M, r): 2D the z-component (M, 1), as :func:`jaxgran.conventions.moment`."""
    if r.shape[1] == 2:
        return (r[:, 0] * f[:, 1] - r[:, 1] * f[:, 0])[:, None]
    return np.cross(r, f)


# --------------------------------------------------------------------------- reading


def _indices(table: ContactTable, ids: np.ndarray | None, n: int, path) -> np.ndarray:
    """Particle indices (M, 2) of the table's ids (``ids`` sorted; None: ids are indices)."""
    raw = table.ids
    if ids is None:
        bad = np.nonzero(((raw < 0) | (raw >= n)).any(axis=1))[0]
        idx = raw
    else:
        pos = np.clip(np.searchsorted(ids, raw), 0, n - 1)
        idx = pos
        bad = np.nonzero((ids[pos] != raw).any(axis=1))[0]
    if len(bad):
        k = int(bad[0])
        raise ParseError(
            f"contact names particle id(s) {raw[k].tolist()} that the particle file does not "
            f"hold ({n} particles)",
            path=path,
            line=int(table.lines[k]),
        )
    same = np.nonzero(idx[:, 0] == idx[:, 1])[0]
    if len(same):
        raise ParseError(
            "contact joins a particle to itself", path=path, line=int(table.lines[same[0]])
        )
    return idx.astype(np.int64)


def _oriented(table: ContactTable, idx: np.ndarray, d: int) -> tuple[np.ndarray, dict]:
    """Pairs ordered a < b; vectors on the first particle negated where swapped."""
    swap = idx[:, 0] > idx[:, 1]
    con = np.sort(idx, axis=1)
    sign = np.where(swap, -1.0, 1.0)[:, None]
    out = {}
    for key in ("force", "normal_force", "shear_force"):
        v = getattr(table, key)
        out[key] = None if v is None else (sign * v)[:, :d]
    for key in ("overlap", "kn", "ks", "kr", "ktw"):
        out[key] = getattr(table, key)
    return con, out


def _check_duplicates(con: np.ndarray, table: ContactTable, path) -> None:
    order = np.lexsort((con[:, 1], con[:, 0]))
    s = con[order]
    dup = np.nonzero((s[1:] == s[:-1]).all(axis=1))[0]
    if len(dup):
        k = int(order[dup[0] + 1])
        raise ParseError(
            f"contact between particles {con[k].tolist()} is written twice",
            path=path,
            line=int(table.lines[k]),
        )


def contacts_packing(
    path, contacts_path, frame: ParticleFrame, table: ContactTable, *, dim, periodic, rule
) -> DEMState:
    """The packing of a frame with the contact table's contacts (module docstring)."""
    pos, d = frame_dim(path, frame, dim, "particle")
    idx = _indices(table, frame.ids, len(pos), contacts_path)
    con, vals = _oriented(table, idx, d)
    _check_duplicates(con, table, contacts_path)
    kw = dict(dim=dim, periodic=periodic, contact_point_rule=rule, contacts=con)
    point = None if table.point is None else table.point[:, :d]
    if wants_periodic(contacts_path, frame, d, periodic):
        cell = frame.cell[:d, :d]
        img = minimum_images(pos, cell, con)
        if point is not None:  # next to particle a (whole cell vectors)
            xa = pos[con[:, 0]]
            point = point - np.round((point - xa) @ np.linalg.inv(cell)) @ cell
        packing = frame_packing(path, frame, **kw, image=img, contact_points=point)
    else:
        vol = "hull" if frame.cell is None else "box"
        packing = frame_packing(path, frame, **kw, contact_points=point, volume=vol)
    return _state(packing, vals, table)


def _state(packing, vals: dict, table: ContactTable) -> DEMState:
    n = np.asarray(packing.normals)
    f, fn, fs = vals["force"], vals["normal_force"], vals["shear_force"]
    if f is None and fn is not None:
        f = fn + (0.0 if fs is None else fs)
    if f is not None and fn is None:
        fn = np.sum(f * n, axis=1)[:, None] * n
        fs = f - fn
    overlap = vals["overlap"]
    if overlap is None:
        overlap = -np.asarray(packing.gaps)
    return DEMState(
        packing=packing,
        source={},
        contacts_from_file=True,
        force=f,
        normal_force=fn,
        shear_force=fs,
        overlap=np.asarray(overlap, dtype=np.float64),
        kn=vals["kn"],
        ks=vals["ks"],
        kr=vals["kr"],
        ktw=vals["ktw"],
        lines=table.lines,
    )


def read_dem(
    path: str | os.PathLike,
    *,
    contacts: str | os.PathLike | None = None,
    frame: int | None = None,
    timestep: int | None = None,
    radius: float | None = None,
    dim: int | None = None,
    gap_tolerance: float = 0.0,
    contact_point_rule=DEM_CONTACT_POINT,
    periodic: bool | str = "auto",
    columns=None,
) -> DEMState:
    """Read a DEM state: the particle file ``path`` (any format :func:`detect_format`
    recognises; ``frame``/``timestep`` choose a dump's frame, MercuryDPM's by index) and,
    optionally, the ``contacts`` file of the same frame (LAMMPS/LIGGGHTS local dump, chosen
    by the particle frame's timestep; YADE contact export; MercuryDPM ``.fstat``, chosen by
    the ``.data`` time; ``columns`` names a local dump's ``c_ID[k]`` entries).

    ``periodic="auto"`` (default) makes a periodic packing when the file's box is periodic
    in every axis (LAMMPS ``pp``, YADE ``PERIODIC::``); ``radius`` is for dumps without a
    size column; ``contact_point_rule`` defaults to the middle of the overlap; without a
    contact file, contacts are the pairs whose gap is at most ``gap_tolerance``.
    The report ``source`` holds the format, frame, timestep (or time), whether the packing
    is periodic, the periodic axes and the file names."""
    from .dem import contact_table, load_any, particle_frame
    from .detect import detect_format

    fmt = detect_format(path)
    if fmt in ("npz", "periodic-npz", "json", "csv"):  # jaxgran's own files: no DEM frame
        if timestep is not None or frame is not None:
            raise FormatError(
                f"frame= and timestep= choose a frame of a LAMMPS dump only (or of a DEM "
                f"file), not of {fmt}"
            )
        if contacts is not None:
            raise FormatError(f"contacts= is for DEM particle files, not {fmt}")
        packing = load_any(path)
        src = {"format": fmt, "file": os.fspath(path), "periodic": fmt == "periodic-npz"}
        src["periodic_axes"] = list("xyz"[: packing.dim]) if src["periodic"] else []
        return DEMState(packing=packing, source=src, overlap=-np.asarray(packing.gaps))
    fr = particle_frame(
        path, frame=frame, timestep=timestep, radius=radius, periodic=periodic, fmt=fmt
    )
    if contacts is None:
        packing = frame_packing(
            path,
            fr,
            dim=dim if dim is not None or fr.meta.get("has_z", True) else 2,
            periodic=periodic,
            contact_point_rule=contact_point_rule,
            gap_tolerance=gap_tolerance,
            volume="box" if fr.cell is not None else "hull",
        )
        state = DEMState(packing=packing, source={}, overlap=-np.asarray(packing.gaps))
    else:
        table = contact_table(contacts, fr, columns=columns)
        if dim is None and not fr.meta.get("has_z", True):
            dim = 2
        state = contacts_packing(
            path, contacts, fr, table, dim=dim, periodic=periodic, rule=contact_point_rule
        )
    return dataclasses.replace(state, source=_source(path, contacts, fr, state))


def _source(path, contacts, fr: ParticleFrame, state: DEMState) -> dict:
    d = state.packing.dim
    src = {
        "format": fr.meta["format"],
        "file": os.fspath(path),
        "frame": fr.meta.get("frame"),
        "timestep": fr.meta.get("timestep"),
        "periodic": state.periodic,
        "periodic_axes": [ax for ax, b in zip("xyz", fr.periodic[:d], strict=False) if b],
    }
    if fr.meta.get("time") is not None:
        src["time"] = fr.meta["time"]
    if fr.meta.get("boundary"):
        src["boundary"] = list(fr.meta["boundary"])
    if contacts is not None:
        src["contacts"] = os.fspath(contacts)
    return src
