"""jaxgran: JAX-differentiable micromechanics of granular packings with particle rotation.

Public names only; see README.md and :mod:`jaxgran.conventions` for the conventions.
"""

from . import (
    calibrate,
    conventions,
    errors,
    homogenize,
    io,
    laws,
    operators,
    packings,
    periodic,
    sweep,
)
from .continuum import (
    ConstitutiveTensors,
    ContinuumSolution,
    constitutive_matrix,
    constitutive_tensors,
    solve_continuum,
    stress_vector,
)
from .discrete import DiscreteSolution, SolveStats, solve_discrete
from .energy import contact_forces, energy_split, strain_energy, strain_energy_of_strain
from .fit import FitResult, fit_polynomial_fields
from .law import ContactLaw, LinearContactLaw, Prestressed
from .loads import Loads, boundary_particles, loads_for_stress, stress_from_table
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
    "ConstitutiveTensors",
    "ContinuumSolution",
    "DiscreteSolution",
    "FitResult",
    "Loads",
    "SolveStats",
    "boundary_particles",
    "calibrate",
    "homogenize",
    "io",
    "periodic",
    "sweep",
    "constitutive_matrix",
    "constitutive_tensors",
    "fit_polynomial_fields",
    "loads_for_stress",
    "packings",
    "solve_continuum",
    "solve_discrete",
    "stress_from_table",
    "stress_vector",
    "ContactLaw",
    "LinearContactLaw",
    "Packing",
    "Prestressed",
    "laws",
    "operators",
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
