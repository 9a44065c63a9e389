"""Packing generators: random jammed packings, regular lattices, rattler removal.

These are numpy/scipy edges of the library (not differentiated); they return
:class:`jaxgran.Packing` objects (or a :class:`GeneratedPacking` that holds one).
"""

from .random import GeneratedPacking, random_disks, random_spheres
from .rattlers import rattler_mask, remove_rattlers

__all__ = [
    "GeneratedPacking",
    "random_disks",
    "random_spheres",
    "rattler_mask",
    "remove_rattlers",
]
