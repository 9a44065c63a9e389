"""Periodic packings: a cell of disks (2D) or spheres (3D) repeated in every direction.

Shapes: N particles in the cell, M contacts, d dimensions (2 or 3). Signs and dof layout as in
:mod:`jaxgran.conventions`.

The cell
--------
``cell`` (d, d) holds the lattice vectors **as rows**: the images of particle ``p`` sit at
``X^p + k @ cell`` for every integer vector ``k``. An orthogonal box ``diag(Lx, Ly[, Lz])``
is the common case; any non-singular cell is allowed. The volume (an area in 2D) is
``V = |det cell|``.

Contacts through images
-----------------------
A contact ``c`` joins particle ``a`` and the image ``image[c]`` (an integer (d,) vector) of
particle ``b``; its branch vector is ::

    l = X^b + image @ cell - X^a

and its normal ``n = l / |l|`` points from a to that image of b. Pairs are stored with
``a <= b``. ``a == b`` is a particle touching one of its own images (small cells, e.g. one
particle per primitive cell of a lattice); then ``image != 0``, and of the two equivalent
descriptions ``(a, a, k)`` and ``(a, a, -k)`` the one whose first non-zero entry of ``k`` is
positive is kept. The same pair may touch through several images (several contacts, each
with its own ``image``). Contact points ``X^c`` are stored in the frame of particle ``a``
(``r^ac = X^c - X^a``, ``r^bc = X^c - (X^b + image @ cell)``).

Contact detection
-----------------
:func:`detect_periodic_contacts` wraps the centers into the cell, adds ghost copies of the
particles within reach of the cell's faces (as many layers of images as the reach needs, so
tiny and oblique cells work), and queries one KD-tree: O(N log N) time, with O(N^{(d-1)/d})
ghosts for a large cell.

Generators
----------
(:mod:`jaxgran.periodic_generators`) :func:`hexagonal_lattice` (2D triangular lattice,
rectangular cell or one-particle primitive cell), :func:`square_lattice`,
:func:`cubic_lattice` (simple cubic or fcc, 3D),
:func:`jittered_hexagonal` (a perturbed lattice with gap-tolerance contacts) and
:func:`random_jammed` / :func:`jam` (soft harmonic disks or spheres compressed in a periodic
box and relaxed by FIRE over a neighbour list, :mod:`jaxgran.packings.jam`, deterministic by
seed). The lattices of :mod:`jaxgran.packings.lattices` take ``periodic=True``;
:func:`square_lattice`, :func:`cubic_lattice` and the rectangular :func:`hexagonal_lattice`
are thin wrappers of them,
and :func:`remove_rattlers` of :func:`jaxgran.packings.remove_rattlers` (one implementation,
``(packing, info)``, for free and periodic packings).

Layout: the class in :mod:`jaxgran.periodic_packing`, detection in
:mod:`jaxgran.contact_detection`, validation helpers shared with the free packing in
:mod:`jaxgran.packing_checks`, generators in :mod:`jaxgran.periodic_generators`; the public
names are re-exported here.
"""

from __future__ import annotations

from .contact_detection import (  # noqa: F401  (re-exported)
    _canonical,
    _check_cell,
    _sort_contacts,
    _widths,
    _wrap,
    detect_periodic_contacts,
    minimum_images,
)
from .periodic_generators import (
    JamResult,
    cubic_lattice,
    hexagonal_lattice,
    jam,
    jittered_hexagonal,
    random_jammed,
    remove_rattlers,
    square_lattice,
)
from .periodic_packing import PeriodicPacking, max_image_offset, validate_periodic

__all__ = [
    "JamResult",
    "PeriodicPacking",
    "cubic_lattice",
    "detect_periodic_contacts",
    "hexagonal_lattice",
    "jam",
    "jittered_hexagonal",
    "max_image_offset",
    "minimum_images",
    "random_jammed",
    "remove_rattlers",
    "square_lattice",
    "validate_periodic",
]
