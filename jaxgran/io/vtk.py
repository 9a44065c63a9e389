"""VTK output of a packing for ParaView and friends (needs the optional ``meshio``).

One unstructured grid holds the particles as ``vertex`` cells (their centres are the
points, with point data ``radius``) and the contact network as ``line`` cells joining the
two particles' centres. Cell data (one value a cell; zeros on the particle cells):
``kind`` (0 particle, 1 contact), and with ``contact_forces`` ``contact_force`` (3
components; 2D forces get a zero z), ``normal_force`` (``f . n``, tension positive as in
:mod:`jaxgran.conventions`) and ``force_magnitude``. 2D packings are written in the plane
``z = 0``. Units are the packing's.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..errors import FormatError, MissingDependencyError
from ..packing import Packing
from .atomic import atomic_path

__all__ = ["write_vtk"]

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


def write_vtk(
    packing: Packing,
    path: str | os.PathLike,
    *,
    contact_forces=None,
    overwrite: bool = False,
) -> Path:
    """Write particles and contacts to ``path`` (``.vtu`` XML or ``.vtk`` legacy), atomically.

    Args:
        packing: the packing (N particles, M contacts, d).
        contact_forces: optional (M, d) contact forces (as :mod:`jaxgran.conventions` defines
            them, acting on particle a).
        overwrite: replace an existing file (else :class:`~jaxgran.errors.OutputExistsError`).

    Raises:
        MissingDependencyError: if meshio is not installed (``pip install jaxgran[vtk]``).
        FormatError: for another suffix or contact forces of the wrong shape.
    """
    fmt = _FORMATS.get(Path(path).suffix.lower())
    if fmt is None:
        raise FormatError(f"write_vtk writes .vtu or .vtk files, not {Path(path).name!r}")
    meshio = _meshio()
    n, m, d = packing.num_particles, packing.num_contacts, packing.dim
    pos = _pad3(np.asarray(packing.positions, dtype=np.float64))
    con = np.asarray(packing.contacts, dtype=np.int64).reshape(-1, 2)
    cells = [("vertex", np.arange(n, dtype=np.int64)[:, None])]
    cell_data: dict[str, list[np.ndarray]] = {"kind": [np.zeros(n, dtype=np.int32)]}
    if m:
        cells.append(("line", con))
        cell_data["kind"].append(np.ones(m, dtype=np.int32))
    if contact_forces is not None:
        f = np.asarray(contact_forces, dtype=np.float64)
        if f.shape != (m, d) or not np.all(np.isfinite(f)):
            raise FormatError(f"contact_forces must be finite with shape ({m}, {d}), got {f.shape}")
        l = pos[con[:, 1]] - pos[con[:, 0]]
        normal = l / np.linalg.norm(l, axis=1, keepdims=True) if m else l
        f3 = _pad3(f)
        blocks = {
            "contact_force": (np.zeros((n, 3)), f3),
            "normal_force": (np.zeros(n), np.einsum("ij,ij->i", f3, normal)),
            "force_magnitude": (np.zeros(n), np.linalg.norm(f3, axis=1)),
        }
        for key, (on_particles, on_contacts) in blocks.items():
            cell_data[key] = [on_particles] + ([on_contacts] if m else [])
    mesh = meshio.Mesh(
        pos,
        cells,
        point_data={"radius": np.asarray(packing.radii, dtype=np.float64)},
        cell_data=cell_data,
    )
    with atomic_path(path, overwrite) as tmp:
        meshio.write(tmp, mesh, file_format=fmt)
    return Path(path)
