"""The microstructural continuum method (Chang & Liao 1990, sections 3.4 and 4.2), for any
contact law (:class:`jaxgran.law.ContactLaw`).

Shapes: N particles, M contacts, d dimensions (2 or 3), r rotation components (1 in 2D, 3 in
3D), n = 12 (2D) or 36 (3D) entries of the strain vector ``{eps}`` (order in
:mod:`jaxgran.conventions`).

This module is the public face; the work is in three modules:

* :mod:`jaxgran.continuum_matrix` -- the constitutive matrix ``[C] = (1/V) d2W/d{eps}2``
  (eqn 68) by the operator layer (``method="jacobian"``, the default: ``(1/V) sum_c B_c^T
  S_c B_c`` plus the geometric term of a prestressed law), by ``jax.hessian`` of
  :func:`jaxgran.energy.strain_energy_of_strain` (``"hessian"``) or from the paper's
  explicit sums (``"explicit"``, the linear law only), summed in chunks of contacts; the
  tensors A-H (:func:`constitutive_tensors`) and the conjugate stress vector;
* :mod:`jaxgran.continuum_tensors` -- :class:`ConstitutiveTensors` (eqns 59-67), the index
  placement checked against autodiff and the corrections to the seed's eqns 59-67, the
  tensors as blocks of [C] and the explicit sums;
* :mod:`jaxgran.continuum_solve` -- :func:`solve_continuum` (``[C]{eps} = {sigma}``, a
  singular [C] reported by its undetermined strain combinations) and
  :class:`ContinuumSolution` (the fields of eqns 19-20).

Every name that was importable from here still is.
"""

from __future__ import annotations

from .continuum_matrix import DEFAULT_CHUNK as DEFAULT_CHUNK
from .continuum_matrix import MatrixMethod as MatrixMethod
from .continuum_matrix import TensorMethod as TensorMethod
from .continuum_matrix import _constitutive_matrix as _constitutive_matrix
from .continuum_matrix import _sum_over_contacts as _sum_over_contacts
from .continuum_matrix import (
    constitutive_matrix,
    constitutive_tensors,
    continuum_energy,
    stress_vector,
)
from .continuum_solve import ContinuumSolution, solve_continuum
from .continuum_solve import _null_space_report as _null_space_report
from .continuum_tensors import ConstitutiveTensors

__all__ = [
    "ConstitutiveTensors",
    "ContinuumSolution",
    "constitutive_matrix",
    "constitutive_tensors",
    "continuum_energy",
    "solve_continuum",
    "stress_vector",
]
