"""Regular packings of equal touching disks and spheres.

Each function returns a :class:`~jaxgran.Packing` whose contacts are exactly the touching
neighbours (detected with a gap tolerance of ``1e-9 * radius``), whose volume is the
lattice's own (Voronoi) cell volume times the number of particles, so that the packing
fraction is the lattice's, and whose origin is the centroid of the centres:

=================  =======================  ==================  ============
lattice            cell volume / particle   packing fraction    coordination
=================  =======================  ==================  ============
square (2D)        ``4 r^2``                ``pi/4 = 0.7854``   4
hexagonal (2D)     ``2 sqrt(3) r^2``        ``0.9069``          6
simple cubic       ``8 r^3``                ``pi/6 = 0.5236``   6
FCC, HCP           ``4 sqrt(2) r^3``        ``0.7405``          12
=================  =======================  ==================  ============

Coordinations are those of interior particles; particles on the boundary have fewer.

One family, free or periodic: every generator takes ``periodic=True`` to return the same
sites (same order, same floats) as a :class:`~jaxgran.periodic.PeriodicPacking` whose cell is
the block's repeat box (``diag`` of the counts times the lattice's repeat lengths), so every
particle has the interior coordination. A periodic block must repeat: ``hexagonal_disks``
needs an even ``ny`` and ``hcp`` an even ``ny`` and ``nz``. Periodic contacts are found with
``gap_tolerance`` (default ``2e-6 r``, as :mod:`jaxgran.periodic`'s lattices). The names
:func:`jaxgran.periodic.square_lattice`, :func:`jaxgran.periodic.cubic_lattice` (simple and
fcc) and :func:`jaxgran.periodic.hexagonal_lattice` (rectangular cell) are thin wrappers of
this route.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import PackingError
from ..packing import Packing
from ..periodic_packing import PeriodicPacking

__all__ = ["fcc", "hcp", "hexagonal_disks", "simple_cubic", "square_disks"]

_TOUCH = 1e-9  # relative gap tolerance that detects touching neighbours


def _counts(**sizes) -> None:
    for name, v in sizes.items():
        if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < 1:
            raise PackingError(f"{name} must be a positive integer, got {v!r}")


def _radius(radius) -> float:
    try:
        r = float(radius)
    except (TypeError, ValueError) as exc:
        raise PackingError(f"radius must be a positive number, got {radius!r}") from exc
    if not math.isfinite(r) or r <= 0:
        raise PackingError(f"radius must be positive and finite, got {radius!r}")
    return r


def _build(pos: np.ndarray, r: float, cell: float, box=None, periodic=False, tol=None):
    """``cell``: the cell volume per particle in units of ``r^d``; ``box``: the (d,) repeat
    lengths of the block (the periodic cell's diagonal)."""
    if periodic:
        tol = 2e-6 * r if tol is None else tol
        return PeriodicPacking.from_arrays(pos, r, np.diag(box), gap_tolerance=tol)
    if len(pos) < 2:
        raise PackingError("a lattice packing needs at least 2 particles")
    d = pos.shape[1]
    with np.errstate(over="ignore"):
        volume = cell * np.float64(r) ** d * len(pos)
    if not np.isfinite(volume):
        raise PackingError(
            f"radius {r:g}: the packing's volume (~{cell * len(pos):g} r^{d}) overflows "
            "float64; express the packing in other units (smaller lengths)"
        )
    return Packing.from_arrays(
        pos,
        r,
        gap_tolerance=_TOUCH * r,
        volume=volume,
        origin=pos.mean(axis=0),
    )


def _grid(*ns: int) -> np.ndarray:
    """Integer grid points (prod(ns), len(ns)), the first index varying slowest."""
    return np.stack(np.meshgrid(*[np.arange(n) for n in ns], indexing="ij"), -1).reshape(
        -1, len(ns)
    )


def _even(periodic: bool, **sizes) -> None:
    for name, v in sizes.items():
        if periodic and v % 2:
            raise PackingError(f"a periodic block of this lattice needs an even {name}, got {v}")


def _hex_layer(nx: int, ny: int, r: float) -> np.ndarray:
    """(nx ny, 2) centres of a triangular layer: rows ``2r`` apart in x, every other row
    shifted by ``r``, rows ``sqrt(3) r`` apart in y."""
    ij = _grid(ny, nx)
    j, i = ij[:, 0], ij[:, 1]
    return np.stack([2.0 * r * i + r * (j % 2), math.sqrt(3.0) * r * j], axis=1)


def square_disks(
    nx: int,
    ny: int,
    radius: float = 1.0,
    *,
    periodic: bool = False,
    gap_tolerance: float | None = None,
) -> Packing | PeriodicPacking:
    """``nx x ny`` touching disks on a square lattice (spacing ``2 r``); N = nx ny.

    Contacts: ``(nx - 1) ny + nx (ny - 1)``; packing fraction ``pi / 4``."""
    _counts(nx=nx, ny=ny)
    r = _radius(radius)
    pos = 2.0 * r * _grid(nx, ny).astype(np.float64)
    return _build(pos, r, 4.0, 2.0 * r * np.array([nx, ny]), periodic, gap_tolerance)


def hexagonal_disks(
    nx: int,
    ny: int,
    radius: float = 1.0,
    *,
    periodic: bool = False,
    gap_tolerance: float | None = None,
) -> Packing | PeriodicPacking:
    """``ny`` rows of ``nx`` touching disks on a triangular (hexagonal) lattice; N = nx ny.

    Rows run along x; odd rows are shifted by ``r``. Contacts:
    ``ny (nx - 1) + (ny - 1) (2 nx - 1)``; packing fraction ``pi / (2 sqrt 3) = 0.9069``."""
    _counts(nx=nx, ny=ny)
    _even(periodic, ny=ny)
    r = _radius(radius)
    box = np.array([2.0 * r * nx, math.sqrt(3.0) * r * ny])
    return _build(_hex_layer(nx, ny, r), r, 2.0 * math.sqrt(3.0), box, periodic, gap_tolerance)


def simple_cubic(
    nx: int,
    ny: int,
    nz: int,
    radius: float = 1.0,
    *,
    periodic: bool = False,
    gap_tolerance: float | None = None,
) -> Packing | PeriodicPacking:
    """``nx x ny x nz`` touching spheres on a simple cubic lattice (spacing ``2 r``).

    Contacts: ``(nx-1) ny nz + nx (ny-1) nz + nx ny (nz-1)``; packing fraction ``pi / 6``."""
    _counts(nx=nx, ny=ny, nz=nz)
    r = _radius(radius)
    pos = 2.0 * r * _grid(nx, ny, nz).astype(np.float64)
    return _build(pos, r, 8.0, 2.0 * r * np.array([nx, ny, nz]), periodic, gap_tolerance)


def fcc(
    nx: int,
    ny: int,
    nz: int,
    radius: float = 1.0,
    *,
    periodic: bool = False,
    gap_tolerance: float | None = None,
) -> Packing | PeriodicPacking:
    """Face-centred cubic: ``nx x ny x nz`` conventional cubic cells of edge
    ``a = 2 sqrt(2) r``, 4 spheres each (N = 4 nx ny nz), axes along the cube edges.

    The centres are the points ``(a/2) (i, j, k)`` with ``i + j + k`` even,
    ``0 <= i < 2 nx`` (and so on). Contacts:
    ``2 [(2nx-1)(2ny-1) nz + (2nx-1)(2nz-1) ny + (2ny-1)(2nz-1) nx]``;
    packing fraction ``pi / (3 sqrt 2) = 0.7405``."""
    _counts(nx=nx, ny=ny, nz=nz)
    r = _radius(radius)
    ijk = _grid(2 * nx, 2 * ny, 2 * nz)
    ijk = ijk[ijk.sum(axis=1) % 2 == 0]
    pos = math.sqrt(2.0) * r * ijk.astype(np.float64)  # a / 2 = sqrt(2) r
    box = 2.0 * math.sqrt(2.0) * r * np.array([nx, ny, nz])
    return _build(pos, r, 4.0 * math.sqrt(2.0), box, periodic, gap_tolerance)


def hcp(
    nx: int,
    ny: int,
    nz: int,
    radius: float = 1.0,
    *,
    periodic: bool = False,
    gap_tolerance: float | None = None,
) -> Packing | PeriodicPacking:
    """Hexagonal close packing: ``nz`` triangular layers of ``ny`` rows of ``nx`` spheres
    (as :func:`hexagonal_disks`), stacked ABAB with layer spacing ``2 r sqrt(2/3)``; B layers
    are shifted by ``(r, r / sqrt 3)``. N = nx ny nz; packing fraction ``0.7405``."""
    _counts(nx=nx, ny=ny, nz=nz)
    _even(periodic, ny=ny, nz=nz)
    r = _radius(radius)
    layer = _hex_layer(nx, ny, r)
    dz = 2.0 * r * math.sqrt(2.0 / 3.0)
    shift = np.array([r, r / math.sqrt(3.0)])
    layers = [
        np.column_stack([layer + (shift if k % 2 else 0.0), np.full(len(layer), k * dz)])
        for k in range(nz)
    ]
    box = np.array([2.0 * r * nx, math.sqrt(3.0) * r * ny, nz * dz])
    return _build(np.concatenate(layers), r, 4.0 * math.sqrt(2.0), box, periodic, gap_tolerance)
