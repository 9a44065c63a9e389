"""Soft-sphere pair potentials ``U(r) = (eps/alpha) (1 - r/sigma)^alpha`` (``r < sigma``,
``sigma = r_a + r_b``) as a contact law: jax-md's ``energy.soft_sphere`` convention
(Schoenholz & Cubuk 2020; ``alpha = 2`` harmonic, ``alpha = 5/2`` Hertzian), and the energy
of :func:`jaxgran.periodic.jam` for ``alpha = 2`` (its ``U = eps/2 (1 - r/sigma)^2``).

A central force depends on the distance ``r`` only. To first order in the contact
deformation the distance changes by ``delta . n``, so the law's energy is ::

    w = U(|l| + delta . n)

(particles held from rotating: ``delta = u_b - u_a``), whose Hessian is ``U''(r) nn``; the
rest of the Hessian of ``U(|l + dl|)``, ``(U'(r)/r)(I - nn)``, is the geometric stiffness of
the carried force ``f . n = U'(r)`` (tension positive; negative in compression) turning with
the branch vector: :class:`jaxgran.law.Prestressed` with the forces :func:`state_forces`
returns (:func:`jaxgran.laws.prestressed`). Together they reproduce the exact second
derivative of the total pair energy over particle motions and an affine strain (tested to
1e-8 against a dense ``jax.hessian`` in ``tests/test_soft_sphere_moduli.py``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..law import ContactLaw
from ._common import JitStiffness, positive_power

__all__ = ["SoftSpherePotential"]


class SoftSpherePotential(JitStiffness, ContactLaw):
    """``U(r) = (epsilon/alpha) (1 - r/sigma)^alpha`` between two particles (module doc).

    Fields (scalars or (M,), JAX leaves): epsilon the energy scale, alpha the exponent
    (> 1, e.g. 2 or 2.5). ``sigma`` is ``r_a + r_b`` of each contact."""

    epsilon: jax.Array = 1.0
    alpha: jax.Array = 2.0

    def potential(self, r, sigma):
        """``U(r)``."""
        return self.epsilon / self.alpha * positive_power(1.0 - r / sigma, self.alpha)

    def energy(self, delta, theta, geometry, reference):
        r = jnp.linalg.norm(geometry.branch) + delta @ geometry.normal
        return self.potential(r, geometry.radius_a + geometry.radius_b)
