"""Quasi-static incremental loading with Coulomb sliding, contact opening and rolling
resistance (issue 13): small displacements about a reference state that carries forces.

* :mod:`.contact`: the frictional contact law (no tension, Coulomb return mapping and its
  consistent tangent by autodiff, rolling resistance, gaps that close), sign convention
  and energy accounting;
* :mod:`.system`: unknowns ``x = [q, E]``, contact kinematics, forces and tangents;
* :mod:`.paths`: targets (strain / stress / mixed control of a periodic cell; motions and
  loads of particles of a free packing) and the builders isotropic, biaxial, triaxial,
  simple shear;
* :mod:`.newton`: one increment (Newton, status iterations, line search);
* :mod:`.driver`: :func:`load_path`, increment control;
* :mod:`.dem`: a DEM state (:func:`jaxgran.io.read_dem`) as the reference of a path;
* :mod:`.outputs`: stresses, fractions, fabric, energy balance, tangents and stability;
* :mod:`.sensitivity`: derivatives with respect to mu, kn, ks, G by implicit differentiation
  through every converged increment (the forward sweep: one solve per parameter);
* :mod:`.adjoint`: gradients of a scalar objective (a stress at a step, a weighted sum over
  steps, the peak stress) with respect to every parameter, per contact too, by the adjoint
  sweep backward along the path (one transposed solve per increment);
* :mod:`.calibration`: :func:`calibrate_path`, mu and the springs from a measured
  stress-strain curve (Levenberg-Marquardt of :mod:`jaxgran.calibrate` on the forward
  sensitivities).
"""

from .adjoint import Objective, PathTape, path_gradient
from .calibration import (
    PathCalibrationResult,
    StressStrainCurve,
    calibrate_path,
    path_residuals,
)
from .contact import ContactState, FrictionalLaw, initial_state
from .dem import dem_reference, frictional_law_from_dem
from .driver import load_path, prestress
from .outputs import PathResult
from .paths import (
    CellTarget,
    ParticleTarget,
    biaxial,
    isotropic,
    simple_shear,
    triaxial,
)

__all__ = [
    "CellTarget",
    "ContactState",
    "FrictionalLaw",
    "Objective",
    "ParticleTarget",
    "PathCalibrationResult",
    "PathResult",
    "PathTape",
    "StressStrainCurve",
    "biaxial",
    "calibrate_path",
    "dem_reference",
    "frictional_law_from_dem",
    "initial_state",
    "isotropic",
    "load_path",
    "path_gradient",
    "path_residuals",
    "prestress",
    "simple_shear",
    "triaxial",
]
