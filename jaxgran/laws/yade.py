"""YADE's linear contact laws (FrictMat and CohFrictMat) as energies.

YADE (https://yade-dem.org, ``pkg/dem/FrictPhys.cpp`` and ``pkg/dem/CohesiveFrictional
ContactLaw.cpp``) builds a contact's stiffness from the two materials' ``young`` (E) and
``poisson`` (V, which in YADE is the *ratio ks/kn*, not Poisson's ratio) and the radii
``Da``, ``Db`` of the two spheres:

* ``Ip2_FrictMat_FrictMat_FrictPhys`` and ``Ip2_CohFrictMat_CohFrictMat_CohFrictPhys``::

      kn = 2 Ea Da Eb Db / (Ea Da + Eb Db)                 (harmonic mean of E_i D_i)
      ks = 2 Ea Da Va Eb Db Vb / (Ea Da Va + Eb Db Vb)     (harmonic mean of E_i D_i V_i)

  so for one material ``kn = 2 E Da Db / (Da + Db)`` (``E R`` for equal radii) and
  ``ks = V kn``; ``ks = 0`` when either ``V`` is 0.
* CohFrictMat's moment springs (``alphaKr``, ``alphaKtw``, combined per contact by their
  harmonic mean, 0 when either is 0)::

      kr  = Da Db ks alphaKr,       ktw = Da Db ks alphaKtw

  (the rolling and twisting stiffness, moment per radian; Plassiard, Belheine & Donze 2009,
  "A spherical discrete element model: calibration procedure and incremental response",
  Granular Matter 11).

These are implemented exactly as written above (the expressions of YADE's source, checked
against it). The energy of one contact::

    w = 1/2 kn (delta_0+ - delta . n)^2 + 1/2 ks |delta_t|^2
        + 1/2 kr |theta_roll|^2 + 1/2 ktw (theta . n)^2

with ``delta_0+ = max(delta_0, 0)`` the reference overlap (YADE's normal force is
``kn * penetration``; the gradient at the reference is that force, compression negative),
``delta_t`` the tangential part of the deformation, ``theta . n`` the twist and
``theta_roll`` the rest (2D: theta is the rolling rotation about z; no twist). Its Hessian,
``S_c``, is ``kn nn + ks (I - nn)`` and ``kr``, ``ktw`` on the rotations.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..law import ContactLaw
from ._common import JitStiffness, check_range, pair_values, rotation_energy

__all__ = ["YadeLinear", "harmonic_mean_pair", "yade_constants"]


def harmonic_mean_pair(x, y):
    """``2 x y / (x + y)``, and 0 when either is 0 (YADE's combination of two materials)."""
    both = (x != 0) & (y != 0)
    safe = jnp.where(both, x + y, 1.0)
    return jnp.where(both, 2.0 * x * y / safe, 0.0)


def yade_constants(young_a, poisson_a, young_b, poisson_b, alpha_kr, alpha_ktw, r_a, r_b):
    """``(kn, ks, kr, ktw)`` of YADE's FrictPhys / CohFrictPhys (module docstring).
    ``alpha_kr``, ``alpha_ktw`` are the contact's (already combined) coefficients."""
    kn = harmonic_mean_pair(young_a * r_a, young_b * r_b)
    ks = harmonic_mean_pair(young_a * r_a * poisson_a, young_b * r_b * poisson_b)
    return kn, ks, r_a * r_b * ks * alpha_kr, r_a * r_b * ks * alpha_ktw


class YadeLinear(JitStiffness, ContactLaw):
    """YADE's FrictPhys / CohFrictPhys linear springs (module docstring).

    Fields (scalars or per-contact (M,) arrays, JAX leaves): young_a, poisson_a, young_b,
    poisson_b the two materials' ``young`` and ``poisson`` (YADE's ks/kn ratio);
    alphaKr, alphaKtw the contact's rolling and twisting coefficients. Build from materials
    with :meth:`from_materials`."""

    young_a: jax.Array = 1.0
    poisson_a: jax.Array = 0.0
    young_b: jax.Array = 1.0
    poisson_b: jax.Array = 0.0
    alphaKr: jax.Array = 0.0
    alphaKtw: jax.Array = 0.0

    @classmethod
    def from_materials(cls, packing, young, poisson, alphaKr=0.0, alphaKtw=0.0, *, material=None):
        """The law of ``packing``'s contacts. Each of ``young``, ``poisson``, ``alphaKr``,
        ``alphaKtw`` is a scalar, an (N,) array (one value a particle) or, with
        ``material`` (N,) integer ids, a (T,) array (one value a material); alphaKr and
        alphaKtw of two particles combine by their harmonic mean, as YADE's."""
        check_range("young", young, 0.0, float("inf"))
        check_range("poisson", poisson, 0.0, float("inf"), lo_open=False)
        check_range("alphaKr", alphaKr, 0.0, float("inf"), lo_open=False)
        check_range("alphaKtw", alphaKtw, 0.0, float("inf"), lo_open=False)
        Ea, Eb = pair_values(packing, "young", young, material)
        Va, Vb = pair_values(packing, "poisson", poisson, material)
        kra, krb = pair_values(packing, "alphaKr", alphaKr, material)
        twa, twb = pair_values(packing, "alphaKtw", alphaKtw, material)
        akr = kra if kra is krb else harmonic_mean_pair(kra, krb)
        aktw = twa if twa is twb else harmonic_mean_pair(twa, twb)
        return cls(Ea, Va, Eb, Vb, akr, aktw)

    def constants(self, geometry):
        """``(kn, ks, kr, ktw)`` of every contact (scalars broadcast to (M,))."""
        return yade_constants(
            self.young_a,
            self.poisson_a,
            self.young_b,
            self.poisson_b,
            self.alphaKr,
            self.alphaKtw,
            geometry.radius_a,
            geometry.radius_b,
        )

    def energy(self, delta, theta, geometry, reference):
        n = geometry.normal
        kn, ks, kr, ktw = self.constants(geometry)
        dn = delta @ n
        dt = delta - dn * n
        wn = 0.5 * kn * (jnp.maximum(reference.overlap, 0.0) - dn) ** 2
        return wn + 0.5 * ks * dt @ dt + rotation_energy(theta, n, kr, ktw)

    def liggghts_constants(self, geometry, reference):
        """``(kn, ks)``: the normal and tangential spring constants (for
        :class:`jaxgran.laws.RollingResistance` on a linear law)."""
        kn, ks, _, _ = self.constants(geometry)
        return kn, ks
