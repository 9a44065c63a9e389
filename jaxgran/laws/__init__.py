"""Tangent laws of DEM codes and soft-sphere potentials, as contact laws of the one-core
interface (:class:`jaxgran.law.ContactLaw`: an energy a contact, everything else by
autodiff), each with its formula and its source in its module's docstring.

* :class:`HertzMindlin` (:mod:`.hertz`): ``k_n = 2 E* sqrt(R* delta)``,
  ``k_t = 8 G* sqrt(R* delta)`` from each contact's overlap and the materials' E and nu;
* :class:`YadeLinear` (:mod:`.yade`): YADE's FrictMat / CohFrictMat springs
  (``kn`` from E and the radii, ``ks = poisson kn``, ``kr``, ``ktw`` from alphaKr, alphaKtw);
* :class:`RollingResistance` (:mod:`.liggghts`): LIGGGHTS' ``epsd`` / ``epsd2`` rolling
  stiffness added to a law;
* :class:`SoftSpherePotential` (:mod:`.pair_potentials`): ``U = eps/alpha (1 - r/sigma)^alpha``;
* :func:`state_forces`, :func:`prestressed` (:mod:`.prestress`): the forces of the state and
  the law that carries them (the geometric stiffness).

Every law is a pytree whose leaves are its material parameters (scalars or one value a
contact), so ``jax.grad`` of any result over E, nu, alphaKr, mu_r, ... works: they can be
calibrated by the gradient machinery.
"""

from ._common import effective_shear_modulus, effective_young_modulus
from .hertz import HertzMindlin, yade_mindlin_shear
from .liggghts import RollingResistance, rolling_stiffness
from .pair_potentials import SoftSpherePotential
from .prestress import prestressed, state_forces
from .yade import YadeLinear, yade_constants

__all__ = [
    "HertzMindlin",
    "RollingResistance",
    "SoftSpherePotential",
    "YadeLinear",
    "effective_shear_modulus",
    "effective_young_modulus",
    "prestressed",
    "rolling_stiffness",
    "state_forces",
    "yade_constants",
    "yade_mindlin_shear",
]
