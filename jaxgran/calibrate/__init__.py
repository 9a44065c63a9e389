"""Calibration: contact-law parameters from measurements, by gradient-based optimisation.

The forward models are jaxgran's own differentiable mechanics, one a route, for any
:class:`~jaxgran.law.ContactLaw` (:mod:`jaxgran.measurements` holds the data classes,
:mod:`jaxgran.io.measurements` the file format):

* (a) :class:`~jaxgran.measurements.StrainCase` — measured strain measures under applied
  stress measures (Table 2-like data). The continuum method ``{eps} = [C](law)^-1 {sigma}``
  with ``[C] = (1/V) sum_c B_c^T S_c B_c`` from the operator layer (:mod:`jaxgran.operators`:
  ``B_c`` the strain operator, ``S_c`` the law's tangent; :class:`ConstitutiveModel`, equal
  to the Hessian route :func:`constitutive_matrix_jax` to round-off, tested).
* (b) :class:`~jaxgran.measurements.DisplacementCase` — measured motions of all or some
  particles under known loads. The discrete method (eqns 7-10) with the particle nearest the
  packing's origin held fixed: ``K_ff(law) q_f = F_f``, ``K`` scattered from the contact
  blocks ``D_c^T S_c D_c`` of :func:`jaxgran.operators.pair_blocks`. The solve is a
  ``jax.lax.custom_linear_solve`` (dense Cholesky, ``solver="dense"``, the default up to
  4000 free dofs, one factor shared by every load case, tangent and adjoint solve; or
  :func:`jaxgran.discrete.differentiable_cg`'s Jacobi-preconditioned CG, ``solver="cg"``,
  matrix-free). Derivatives come from the implicit function theorem — ``dq = K^-1 (dF -
  dK q)`` — never by unrolling the solver, and never forming a dense ``dK``.
* (c) :class:`~jaxgran.measurements.StressStrainCase` — a specimen's macroscopic
  stress-strain pairs: ``{sigma} = [C] {eps}`` (``block="full"``) or the uniform-strain block
  ``sigma = A eps`` (``block="A"``; A holds no rotation spring, so G is not determined).

Parameters are fields of the law, selected by name (``fit=("kn", "c")``), scalars or one
value a contact (``per_contact=("kn",)``); a parameter starting positive is fitted as its
logarithm (it stays positive), any other on a linear scale. A log-normal ``prior`` and a
``smoothness`` penalty over neighbouring contacts (:class:`Priors`) may be added. The
objective is ``1/2 sum e_i^2`` over weighted residuals ``e_i = (y_i - m_i) / s_i`` plus the
prior and smoothness terms. An optax optimiser (Adam by default) runs ``steps`` steps and a
Levenberg-Marquardt refinement converges to round-off; where the residuals stay large (model
error) Newton's method on the exact Hessian finishes the job (:class:`Optimizer`).

Modules: :mod:`.forward` (forward models), :mod:`.parameters` (the fitted parameters),
:mod:`.problem` (cases and residuals), :mod:`.phases` (optimisation), :mod:`.uncertainty`
and :mod:`.result` (the report), :mod:`.synthetic` (synthetic data), :mod:`.config` (the
options), :mod:`.files` (reading measurement files with their packing, the sample file).

Uncertainty and identifiability (at the optimum, in :class:`CalibrationResult`)
----------------------------------------------------------------------------------
With ``J = de/dtheta`` (theta = log p for a positive parameter) the Jacobian of the weighted data residuals:

* covariance ``Cov[log p] = (J^T J / s2 + P)^-1`` (Gauss-Newton; ``P`` the prior's and
  smoothness's curvature), ``s2 = 1`` when every datum has a std, else the residual variance
  ``RSS / dof`` with ``dof = n - tr((J^T J + P)^+ J^T J) - (rigid modes projected out)``
  (the trace is the number of parameters without prior or smoothness); ``Cov[p] =
  diag(p) Cov[log p] diag(p)``; standard errors, relative standard errors and correlations;
* ``fisher_condition_number``: the condition number of ``J^T J / s2 + P`` in log parameters
  (unit free);
* ``error_amplification[k]``: the largest relative error of ``p_k`` that a data error of
  RMS size 1 relative to each case's data RMS can cause, to first order:
  ``sqrt(n) sqrt(diag((Jr^T Jr)^-1))`` with ``Jr`` the Jacobian of the predictions over each
  case's data RMS (n data). It needs no noise and no stds: it is 1 for a constant that scales
  the whole response alone, and about ``1 / (its share of the energy)`` for a constant that
  acts on a small part of it (G under loading case I of the paper, where the rotation
  springs store under 1% of the energy). Independent random noise of relative size ``eta``
  gives a relative standard error of about ``eta * amplification / sqrt(n)``;
* ``energy_fraction``: for each case, the share of the strain energy stored in the springs of
  each constant (``p_k dW/dp_k / W``; they sum to 1 for the calibrated plus fixed constants).

A constant is flagged **poorly determined** (``poorly_determined``, with ``reasons``) when

1. its relative standard error exceeds ``rse_threshold`` (default 0.1), or
2. its error amplification exceeds ``amplification_threshold`` (default 10: a 1% error in
   the data, in the worst pattern, e.g. model error, could give a 10% error), or
3. the Fisher matrix is ill-conditioned (condition number above ``cond_threshold``,
   default 1e3) and the eigenvector of its smallest eigenvalue loads on the constant
   (squared component above 0.5), or the Fisher matrix is singular in a direction that
   involves it (the data carry no information on it: infinite standard error).

Everything is deterministic: no random numbers unless ``restarts > 0`` (seeded).
"""

from .api import calibrate
from .compat import constitutive_from_operator, motion_operator, spring_matrices, strain_operator
from .config import DiscreteOptions, Optimizer, Priors, Progress, Thresholds
from .files import MAX_GENERATED_PARTICLES, load_packing_file, read_measurements, write_example
from .forward import (
    ConstitutiveModel,
    DiscreteModel,
    cached_model,
    constitutive_matrix_jax,
    contact_adjacency,
    reference_particle,
)
from .parameters import ParameterSpec, law_fields
from .result import CalibrationResult
from .synthetic import perturb, synthetic_cases
from .uncertainty import (
    AMPLIFICATION_THRESHOLD,
    COND_THRESHOLD,
    DIVERGENCE_DECADES,
    RSE_THRESHOLD,
    scaled_pinv,
)

_scaled_pinv = scaled_pinv  # the name tests/test_scale_invariance.py imports

__all__ = [
    "AMPLIFICATION_THRESHOLD",
    "COND_THRESHOLD",
    "DIVERGENCE_DECADES",
    "MAX_GENERATED_PARTICLES",
    "RSE_THRESHOLD",
    "CalibrationResult",
    "ConstitutiveModel",
    "DiscreteModel",
    "DiscreteOptions",
    "Optimizer",
    "ParameterSpec",
    "Priors",
    "Progress",
    "Thresholds",
    "cached_model",
    "calibrate",
    "constitutive_from_operator",
    "constitutive_matrix_jax",
    "contact_adjacency",
    "law_fields",
    "load_packing_file",
    "motion_operator",
    "perturb",
    "read_measurements",
    "reference_particle",
    "spring_matrices",
    "strain_operator",
    "synthetic_cases",
    "write_example",
]
