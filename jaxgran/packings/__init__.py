"""Packing generators: random jammed packings, regular lattices, rattler removal.

These are numpy/scipy edges of the library (not differentiated); they return
:class:`jaxgran.Packing` objects (or a :class:`GeneratedPacking` that holds one).
"""

from .large import large_random_disks, large_random_spheres
from .lattices import fcc, hcp, hexagonal_disks, simple_cubic, square_disks
from .random import GeneratedPacking, random_disks, random_spheres
from .rattlers import find_rattlers, rattler_mask, remove_rattlers

__all__ = [
    "GeneratedPacking",
    "fcc",
    "find_rattlers",
    "hcp",
    "hexagonal_disks",
    "large_random_disks",
    "large_random_spheres",
    "random_disks",
    "random_spheres",
    "rattler_mask",
    "remove_rattlers",
    "simple_cubic",
    "square_disks",
]
