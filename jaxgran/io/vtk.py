"""VTK output of a packing and its solved state for ParaView and friends (needs the optional
``meshio``).

One unstructured grid holds the particles as ``vertex`` cells (their centres are the
points) and the contact network as ``line`` cells joining the two particles' centres.

Point data (one value a particle):

* ``radius``;
* with a state: ``u`` (displacement, 3 components), ``omega`` (rotation, 3 components; a
  2D ``omega_z`` is written as ``(0, 0, omega_z)``);
* with contact forces: ``stress`` (the particle's stress, a 3 x 3 tensor written row-major
  as 9 components, :func:`particle_stress`) and ``stress_trace`` (``sigma_ii``).

Cell data (one value a cell; zeros on the particle cells): ``kind`` (0 particle, 1
contact), and with contact forces ``contact_force`` (3 components; 2D forces get a zero z),
``normal_force`` (``f . n``, tension positive as in :mod:`jaxgran.conventions`) and
``force_magnitude``; with contact couples ``contact_couple`` (3 components; 2D ``m_z`` as
``(0, 0, m_z)``).

2D packings are written in the plane ``z = 0``. Units are the packing's.

:func:`write_vtk_series` writes a sequence of states (a load path) as one ``.vtu`` file a
step and a ParaView ``.pvd`` collection that lists them with their times.
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..errors import FormatError, MissingDependencyError
from ..packing import Packing
from .atomic import atomic_path, atomic_write, check_output_folder, check_writable

__all__ = ["particle_stress", "write_vtk", "write_vtk_series"]

_FORMATS = {".vtu": "vtu", ".vtk": "vtk"}


def _meshio():
    try:
        import meshio
    except ImportError as exc:
        raise MissingDependencyError(
            "writing VTK files needs the optional dependency meshio: pip install jaxgran[vtk]"
        ) from exc
    return meshio


def _pad3(a: np.ndarray) -> np.ndarray:
    return a if a.shape[1] == 3 else np.column_stack([a, np.zeros(len(a))])


def _rot3(a: np.ndarray) -> np.ndarray:
    """Rotations or couples as 3-vectors: a 2D z-component (n, 1) becomes (0, 0, z)."""
    if a.shape[1] == 3:
        return a
    return np.column_stack([np.zeros((len(a), 2)), a[:, 0]])


def _field(name: str, value, rows: int, widths: tuple[int, ...]) -> np.ndarray:
    a = np.asarray(value, dtype=np.float64)
    if a.ndim == 1 and 1 in widths:
        a = a[:, None]
    if a.ndim != 2 or a.shape[0] != rows or a.shape[1] not in widths:
        want = " or ".join(f"({rows}, {w})" for w in widths)
        raise FormatError(f"{name} must have shape {want}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise FormatError(f"{name} holds NaN or infinite values")
    return a


def particle_stress(packing: Packing, contact_forces) -> np.ndarray:
    """(N, d, d) the stress of each particle from its contact forces (Love-Weber):
    ``sigma^p_ij = (1/V_p) sum_c r^pc_i f^(c on p)_j`` with ``r^pc`` from the particle's centre
    to the contact point, ``f^(c on a) = f^c`` and ``f^(c on b) = -f^c`` (tension positive,
    first index the branch direction as in eqn 45), and ``V_p`` the particle's own volume
    (``pi r^2`` in 2D, ``4/3 pi r^3`` in 3D). Hence ``sum_p V_p sigma^p = V sigma`` (eqn 45).
    Rattlers get zero."""
    d, n, m = packing.dim, packing.num_particles, packing.num_contacts
    f = _field("contact_forces", contact_forces, m, (d,))
    con = np.asarray(packing.contacts, dtype=np.int64).reshape(-1, 2)
    r = np.asarray(packing.radii, dtype=np.float64)
    vol = np.pi * r**2 if d == 2 else 4.0 / 3.0 * np.pi * r**3
    S = np.zeros((n, d, d))
    if m:
        np.add.at(S, con[:, 0], np.einsum("ci,cj->cij", np.asarray(packing.r_ac), f))
        np.add.at(S, con[:, 1], np.einsum("ci,cj->cij", np.asarray(packing.r_bc), -f))
    return S / vol[:, None, None]


def _mesh(packing: Packing, u, omega, contact_forces, contact_couples):
    meshio = _meshio()
    n, m, d = packing.num_particles, packing.num_contacts, packing.dim
    r = 1 if d == 2 else 3
    pos = _pad3(np.asarray(packing.positions, dtype=np.float64))
    con = np.asarray(packing.contacts, dtype=np.int64).reshape(-1, 2)
    cells = [("vertex", np.arange(n, dtype=np.int64)[:, None])]
    cell_data: dict[str, list[np.ndarray]] = {"kind": [np.zeros(n, dtype=np.int32)]}
    point_data = {"radius": np.asarray(packing.radii, dtype=np.float64)}
    if m:
        cells.append(("line", con))
        cell_data["kind"].append(np.ones(m, dtype=np.int32))
    if u is not None:
        point_data["u"] = _pad3(_field("u", u, n, (d,)))
    if omega is not None:
        point_data["omega"] = _rot3(_field("omega", omega, n, (r,)))
    blocks = {}
    if contact_forces is not None:
        f = _field("contact_forces", contact_forces, m, (d,))
        l = pos[con[:, 1]] - pos[con[:, 0]]
        normal = l / np.linalg.norm(l, axis=1, keepdims=True) if m else l
        f3 = _pad3(f)
        blocks["contact_force"] = (np.zeros((n, 3)), f3)
        blocks["normal_force"] = (np.zeros(n), np.einsum("ij,ij->i", f3, normal))
        blocks["force_magnitude"] = (np.zeros(n), np.linalg.norm(f3, axis=1))
        S = particle_stress(packing, f)
        S3 = np.zeros((n, 3, 3))
        S3[:, :d, :d] = S
        point_data["stress"] = S3.reshape(n, 9)
        point_data["stress_trace"] = np.trace(S, axis1=1, axis2=2)
    if contact_couples is not None:
        c = _rot3(_field("contact_couples", contact_couples, m, (r,)))
        blocks["contact_couple"] = (np.zeros((n, 3)), c)
    for key, (on_particles, on_contacts) in blocks.items():
        cell_data[key] = [on_particles] + ([on_contacts] if m else [])
    return meshio, meshio.Mesh(pos, cells, point_data=point_data, cell_data=cell_data)


def _state_fields(solution, u, omega, contact_forces, contact_couples):
    if solution is not None:
        u = solution.u if u is None else u
        omega = solution.omega if omega is None else omega
        contact_forces = solution.contact_forces if contact_forces is None else contact_forces
        contact_couples = solution.contact_couples if contact_couples is None else contact_couples
    return u, omega, contact_forces, contact_couples


def write_vtk(
    packing: Packing,
    path: str | os.PathLike,
    *,
    solution=None,
    u=None,
    omega=None,
    contact_forces=None,
    contact_couples=None,
    overwrite: bool = False,
) -> Path:
    """Write particles and contacts (and a solved state) to ``path`` (``.vtu`` XML or
    ``.vtk`` legacy), atomically. The arrays written are listed in the module docstring.

    Args:
        packing: the packing (N particles, M contacts, d; r = 1 rotation in 2D, 3 in 3D).
        solution: optional :class:`jaxgran.discrete.DiscreteSolution` (or anything with
            ``u``, ``omega``, ``contact_forces``, ``contact_couples``): its fields are
            written unless given explicitly below.
        u: optional (N, d) displacements. omega: optional (N, r) rotations.
        contact_forces: optional (M, d) contact forces (as :mod:`jaxgran.conventions` defines
            them, acting on particle a); they also give the particle stresses.
        contact_couples: optional (M, r) contact couples (on particle a).
        overwrite: replace an existing file (else :class:`~jaxgran.errors.OutputExistsError`).

    Raises:
        MissingDependencyError: if meshio is not installed (``pip install jaxgran[vtk]``).
        FormatError: for another suffix or fields of the wrong shape or not finite.
    """
    fmt = _FORMATS.get(Path(path).suffix.lower())
    if fmt is None:
        raise FormatError(f"write_vtk writes .vtu or .vtk files, not {Path(path).name!r}")
    fields = _state_fields(solution, u, omega, contact_forces, contact_couples)
    meshio, mesh = _mesh(packing, *fields)
    with atomic_path(path, overwrite) as tmp:
        meshio.write(tmp, mesh, file_format=fmt)
    return Path(path)


def write_vtk_series(
    packing: Packing,
    states: Sequence,
    path: str | os.PathLike,
    *,
    times: Sequence[float] | None = None,
    overwrite: bool = False,
    progress=None,
) -> Path:
    """Write a load path: one ``.vtu`` file a state and a ParaView collection ``path``
    (``.pvd``) listing them with their times.

    The step files go to the folder ``<stem>_steps`` beside ``path`` (``<stem>_0000.vtu``,
    ...), referred to by relative paths; the ``.pvd`` is written last, so it never lists a
    missing file. Every file is written atomically.

    Args:
        packing: the packing every state belongs to.
        states: a sequence of solutions (``u``, ``omega``, ``contact_forces``,
            ``contact_couples`` attributes, e.g. :class:`~jaxgran.discrete.DiscreteSolution`)
            or of dicts with any of those keys.
        times: the time (or load factor) of each state (default 0, 1, 2, ...).
        overwrite: replace existing files (else :class:`~jaxgran.errors.OutputExistsError`,
            checked for every file before anything is written).
        progress: None, True (a bar on stderr) or a callable (:mod:`jaxgran.progress`).

    Returns the path of the ``.pvd`` file.
    """
    from ..progress import reporter

    path = Path(path)
    if path.suffix.lower() != ".pvd":
        raise FormatError(f"write_vtk_series writes a .pvd collection, not {path.name!r}")
    states = list(states)
    if not states:
        raise FormatError("write_vtk_series needs at least one state")
    times = list(range(len(states))) if times is None else [float(t) for t in times]
    if len(times) != len(states):
        raise FormatError(f"{len(times)} times for {len(states)} states")
    folder = path.parent / f"{path.stem}_steps"
    steps = [folder / f"{path.stem}_{i:04d}.vtu" for i in range(len(states))]
    check_writable(path, overwrite)  # and the step files, in a folder that may not exist yet
    check_output_folder(folder, overwrite=overwrite, owned={s.name for s in steps})
    folder.mkdir(parents=True, exist_ok=True)
    root = ET.Element("VTKFile", type="Collection", version="0.1", byte_order="LittleEndian")
    coll = ET.SubElement(root, "Collection")
    with reporter(progress, "write_vtk_series", len(states), unit="state") as rep:
        for i, (state, t, step) in enumerate(zip(states, times, steps, strict=True)):
            get = state.get if isinstance(state, dict) else lambda k, s=state: getattr(s, k, None)
            write_vtk(
                packing,
                step,
                u=get("u"),
                omega=get("omega"),
                contact_forces=get("contact_forces"),
                contact_couples=get("contact_couples"),
                overwrite=overwrite,
            )
            ET.SubElement(
                coll,
                "DataSet",
                timestep=repr(float(t)),
                group="",
                part="0",
                file=step.relative_to(path.parent).as_posix(),
            )
            rep.advance(1, f"step {i + 1}/{len(states)}")
    ET.indent(root)
    text = '<?xml version="1.0"?>\n' + ET.tostring(root, encoding="unicode") + "\n"
    atomic_write(path, text, overwrite=overwrite)
    return path
