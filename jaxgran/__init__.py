"""jaxgran: JAX-differentiable micromechanics of granular packings with particle rotation.

Public names only; see README.md and :mod:`jaxgran.conventions` for the conventions.
"""

from . import conventions, errors
from .energy import contact_forces, energy_split, strain_energy, strain_energy_of_strain
from .law import LinearContactLaw
from .packing import Packing
from .stress import (
    StressMeasures,
    conjugate_to_paper,
    paper_to_conjugate,
    stress_from_loads,
    stress_measures,
)

__version__ = "0.1.0"

__all__ = [
    "LinearContactLaw",
    "Packing",
    "StressMeasures",
    "conjugate_to_paper",
    "contact_forces",
    "conventions",
    "energy_split",
    "errors",
    "paper_to_conjugate",
    "strain_energy",
    "strain_energy_of_strain",
    "stress_from_loads",
    "stress_measures",
]
