"""LIGGGHTS' elastic-plastic spring-dashpot rolling resistance (``epsd``, ``epsd2``): its
rolling stiffness, added to a contact law as a rolling spring.

LIGGGHTS (``pair gran ... rolling_friction epsd`` / ``epsd2``; source
``src/rolling_model_epsd*.h``; docs ``gran_rolling_friction_epsd.html`` and ``..._epsd2``)
adds a torque ``M_r = -k_r dtheta_r`` on the *rolling* part of the relative rotation (the
torsion ``(theta . n) n`` removed, ``torsionTorque off``, the default), limited by
``mu_r |F_n| R*`` (the plastic limit; not part of a tangent). The rolling stiffness:

* ``epsd`` (Ai, Chen, Rotter & Ooi 2011, Powder Technology 206, eqn 14 with the 3D prefactor
  2.25): ``k_r = 2.25 k_n mu_r^2 R*^2``;
* ``epsd2`` (Iwashita & Oda 1998; Wensrich & Katterfeld 2012, Powder Technology 217):
  ``k_r = k_t R*^2``;

with ``R* = r_a r_b / (r_a + r_b)`` and ``k_n``, ``k_t`` the stiffnesses of the normal and
tangential model as LIGGGHTS writes them: for ``model hertz`` the *secant*
``k_n = 4/3 E* sqrt(R* delta)`` and ``k_t = 8 G* sqrt(R* delta)``
(:meth:`jaxgran.laws.HertzMindlin.liggghts_constants`), for a linear law its constants.

The law's energy is the wrapped law's plus ``1/2 k_r |theta_roll|^2`` (2D: theta is the
rolling rotation about z).
"""

from __future__ import annotations

from typing import Literal

import jax
import jax.numpy as jnp

from ..conventions import float64, pytree_dataclass
from ..errors import ContactLawError, OptionError
from ..law import ContactLaw, contact_geometry
from ._common import JitStiffness, check_range, rotation_energy
from .hertz import HertzMindlin

__all__ = ["RollingResistance", "rolling_stiffness"]

MODELS = ("epsd", "epsd2")


def rolling_stiffness(model: str, kn, kt, mu_r, rstar):
    """LIGGGHTS' rolling stiffness ``k_r`` (module docstring)."""
    if model == "epsd":
        return 2.25 * kn * mu_r**2 * rstar**2
    if model == "epsd2":
        return kt * rstar**2
    raise OptionError(f"model must be one of {MODELS}, got {model!r}")


class RollingResistance(JitStiffness, ContactLaw, register=False):
    """``law`` plus LIGGGHTS' ``epsd`` / ``epsd2`` rolling spring (module docstring).

    Fields: law (a contact law with ``liggghts_constants(geometry, reference)``, e.g.
    :class:`~jaxgran.laws.HertzMindlin` or :class:`~jaxgran.laws.YadeLinear`); mu_r the
    coefficient of rolling friction (scalar or (M,); only ``epsd`` uses it); model
    ``"epsd"`` or ``"epsd2"`` (static)."""

    law: ContactLaw
    mu_r: jax.Array = 0.0
    model: Literal["epsd", "epsd2"] = "epsd2"

    def __post_init__(self):
        if self.model not in MODELS:
            raise OptionError(f"model must be one of {MODELS}, got {self.model!r}")
        if not hasattr(self.law, "liggghts_constants"):
            raise ContactLawError(
                f"RollingResistance needs a law with liggghts_constants() (HertzMindlin, "
                f"YadeLinear), got {type(self.law).__name__}"
            )

    @classmethod
    def from_materials(
        cls, packing, E, nu, mu_r=0.0, *, model="epsd2", material=None, mu_r_pairs=None
    ):
        """LIGGGHTS' ``model hertz tangential history rolling_friction <model>`` for
        ``packing``: :meth:`HertzMindlin.from_materials` (``E``, ``nu``, ``material`` as
        there) plus the rolling spring. ``mu_r``: a scalar or (M,); or ``mu_r_pairs`` a
        (T, T) matrix by material (LIGGGHTS' ``coefficientRollingFriction peratomtypepair``)
        with ``material`` ids."""
        base = HertzMindlin.from_materials(packing, E, nu, material=material)
        if mu_r_pairs is not None:
            if material is None:
                raise ContactLawError("mu_r_pairs needs material= (one id a particle)")
            ids = jnp.asarray(material)
            con = jnp.asarray(packing.contacts)
            mu_r = jnp.asarray(mu_r_pairs)[ids[con[:, 0]], ids[con[:, 1]]]
        check_range("mu_r", mu_r, 0.0, float("inf"), lo_open=False)
        return cls(base, mu_r, model)

    def rolling_constant(self, geometry, reference):
        """``k_r`` of every contact."""
        kn, kt = self.law.liggghts_constants(geometry, reference)
        return rolling_stiffness(self.model, kn, kt, self.mu_r, geometry.reduced_radius)

    @float64
    def rolling_constants(self, packing):
        """``k_r`` (M,) at ``packing``'s reference state."""
        g = contact_geometry(packing)
        kr = self.rolling_constant(g, self.law.reference(packing))
        return jnp.broadcast_to(kr, (packing.num_contacts,))

    def energy(self, delta, theta, geometry, reference):
        kr = self.rolling_constant(geometry, reference)
        w = self.law.energy(delta, theta, geometry, reference)
        return w + rotation_energy(theta, geometry.normal, kr, 0.0)

    def geometric_energy(self, dl, geometry, reference):
        return self.law.geometric_energy(dl, geometry, reference)

    def reference(self, packing):
        return self.law.reference(packing)

    def check_size(self, num_contacts: int) -> None:
        self.law.check_size(num_contacts)
        ContactLaw.check_size(self, num_contacts)


pytree_dataclass(RollingResistance, static=("model",))
