"""The Hertz-Mindlin contact law of DEM codes as an energy (no-slip tangent).

Normal part (Hertz; Johnson 1985, *Contact Mechanics*, section 4.2, eqns 4.22-4.23): two
elastic spheres pressed together by an overlap ``delta`` carry the normal force
``F = 4/3 E* sqrt(R*) delta^(3/2)``, the derivative of the energy ::

    w_n = 8/15 E* sqrt(R*) delta^(5/2),      delta = delta_0 - delta_c . n

where ``delta_0`` is the contact's reference overlap (``r_a + r_b - |l|``) and
``delta_c . n`` the normal part of the contact deformation (positive in stretch, tension
positive: :mod:`jaxgran.conventions`). Its second derivative at the reference is the
tangent normal stiffness ``k_n = 2 E* sqrt(R* delta_0)`` (the entry ``S_c[n, n]``).

Tangential part (Mindlin 1949, no slip; Johnson 1985, section 7.2, eqn 7.35 at zero
tangential load): ``w_t = 1/2 k_t |delta_t|^2`` with ``delta_t = delta_c - (delta_c . n) n``
and ``k_t = 8 G* sqrt(R* delta_0)`` fixed by the reference overlap.

Constants: ``E* = 1 / ((1 - nu_a^2)/E_a + (1 - nu_b^2)/E_b)``,
``G* = 1 / (2 (2 - nu_a)(1 + nu_a)/E_a + 2 (2 - nu_b)(1 + nu_b)/E_b)``,
``R* = r_a r_b / (r_a + r_b)``.

DEM codes: LIGGGHTS ``pair gran model hertz tangential history`` (and LAMMPS
``pair granular hertz/material ... tangential mindlin``) use these ``E*`` ("Yeff"),
``G*`` ("Geff") and ``R*``, with ``k_t = 8 G* sqrt(R* delta)`` and the normal force
``k_n delta`` written with the *secant* ``k_n = 4/3 E* sqrt(R* delta)``: the tangent
stiffness here is 3/2 of that secant, as it must be for ``F ~ delta^(3/2)``. YADE's
``Ip2_FrictMat_FrictMat_MindlinPhys`` builds ``kno = 4/3 E* sqrt(R*)`` and
``kso = 2 sqrt(4 R*) G / (2 - nu)`` with the *averages* ``G = (G_a + G_b)/2``,
``nu = (nu_a + nu_b)/2``: the same ``k_t`` as here for particles of one material, not for
two (:func:`yade_mindlin_shear` gives YADE's value for comparison).

Optional rotation springs (``rolling``, ``twisting``, default 0, moment per radian) act on
``theta``: ``1/2 k_r |theta_roll|^2 + 1/2 k_tw (theta . n)^2`` (2D: the rolling spring about
z only).

The energy is the total one: its gradient at the reference is the contact's Hertz force
(compression negative), :func:`jaxgran.laws.state_forces`; its Hessian is ``S_c``. Wrap it
in :class:`jaxgran.law.Prestressed` with those forces (:func:`jaxgran.laws.prestressed`)
for the geometric stiffness of the carried forces.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..conventions import float64
from ..law import ContactLaw, contact_geometry
from ._common import (
    JitStiffness,
    check_range,
    effective_shear_modulus,
    effective_young_modulus,
    pair_values,
    positive_power,
    rotation_energy,
)

__all__ = ["HertzMindlin", "yade_mindlin_shear"]


class HertzMindlin(JitStiffness, ContactLaw):
    """Hertz normal and Mindlin no-slip tangential stiffness (module docstring).

    Fields (scalars or per-contact (M,) arrays; JAX leaves, so ``jax.grad`` over them
    works): young_a, poisson_a, young_b, poisson_b the materials of the contact's two
    particles; rolling, twisting optional rotation springs (moment/radian).
    Build from materials with :meth:`from_materials`."""

    young_a: jax.Array = 1.0
    poisson_a: jax.Array = 0.0
    young_b: jax.Array = 1.0
    poisson_b: jax.Array = 0.0
    rolling: jax.Array = 0.0
    twisting: jax.Array = 0.0

    @classmethod
    def from_materials(cls, packing, E, nu, *, material=None, rolling=0.0, twisting=0.0):
        """The law of ``packing``'s contacts from Young's moduli ``E`` and Poisson's ratios
        ``nu``: scalars (one material), (N,) arrays (one value a particle) or, with
        ``material`` (N,) integer ids, (T,) arrays (one value a material). ``rolling``,
        ``twisting``: scalars or (M,). Raises ContactLawError for E <= 0 or nu outside
        (-1, 0.5]."""
        check_range("E", E, 0.0, float("inf"))
        check_range("nu", nu, -1.0, 0.5, hi_open=False)
        Ea, Eb = pair_values(packing, "E", E, material)
        va, vb = pair_values(packing, "nu", nu, material)
        return cls(Ea, va, Eb, vb, rolling, twisting)

    @property
    def effective_young(self):
        """``E*`` (scalar or (M,))."""
        return effective_young_modulus(self.young_a, self.poisson_a, self.young_b, self.poisson_b)

    @property
    def effective_shear(self):
        """``G*`` (scalar or (M,))."""
        return effective_shear_modulus(self.young_a, self.poisson_a, self.young_b, self.poisson_b)

    def energy(self, delta, theta, geometry, reference):
        n = geometry.normal
        dn = delta @ n
        dt = delta - dn * n
        rstar = geometry.reduced_radius
        overlap = reference.overlap - dn
        wn = 8.0 / 15.0 * self.effective_young * jnp.sqrt(rstar) * positive_power(overlap, 2.5)
        kt = 8.0 * self.effective_shear * jnp.sqrt(rstar * jnp.maximum(reference.overlap, 0.0))
        wt = 0.5 * kt * dt @ dt
        return wn + wt + rotation_energy(theta, n, self.rolling, self.twisting)

    @float64
    def tangent_constants(self, packing):
        """``(k_n, k_t)`` (M,) of the module docstring at ``packing``'s overlaps (zero where
        the particles do not overlap)."""
        g = contact_geometry(packing)
        root = jnp.sqrt(g.reduced_radius * jnp.maximum(-jnp.asarray(packing.gaps), 0.0))
        return 2.0 * self.effective_young * root, 8.0 * self.effective_shear * root

    def liggghts_constants(self, geometry, reference):
        """LIGGGHTS' ``(kn, kt)`` of ``model hertz``: the secant ``4/3 E* sqrt(R* delta)``
        and ``8 G* sqrt(R* delta)`` (what its rolling-resistance models scale)."""
        root = jnp.sqrt(geometry.reduced_radius * jnp.maximum(reference.overlap, 0.0))
        return 4.0 / 3.0 * self.effective_young * root, 8.0 * self.effective_shear * root


def yade_mindlin_shear(young_a, poisson_a, young_b, poisson_b, rstar, overlap):
    """YADE's ``Ip2_FrictMat_FrictMat_MindlinPhys`` shear stiffness
    ``kso sqrt(delta) = 2 sqrt(4 R*) G / (2 - nu) sqrt(delta)`` with the averaged
    ``G = (G_a + G_b)/2``, ``nu = (nu_a + nu_b)/2`` (module docstring)."""
    G = 0.5 * (young_a / (2.0 * (1.0 + poisson_a)) + young_b / (2.0 * (1.0 + poisson_b)))
    nu = 0.5 * (poisson_a + poisson_b)
    return 2.0 * jnp.sqrt(4.0 * rstar) * G / (2.0 - nu) * jnp.sqrt(overlap)
