"""The test law of issue 11: the linear law written as an explicit energy, plus a coupling
term between normal stretch and rotation with parameter ``c``.

    w = 1/2 kn (delta.n)^2 + 1/2 ks |delta_t|^2 + 1/2 G |theta|^2 + c (delta.n) theta_n

with ``theta_n = theta_z`` in 2D and ``theta . n`` (the twist) in 3D. With ``c = 0`` it is
``LinearContactLaw(kn, ks, G)`` (2D; 3D with ``kt = ks`` and ``Gn = Gs = Gt = G``). It is
positive definite for ``c^2 < kn G``. Shared by the test files that run it through every
method; defined once here.
"""

from __future__ import annotations

import jax.numpy as jnp

from jaxgran.law import ContactLaw


class CoupledLaw(ContactLaw):
    kn: float = 1.0
    ks: float = 0.0
    G: float = 0.0
    c: float = 0.0

    def energy(self, delta, theta, geometry, reference):
        n = geometry.normal
        dn = jnp.dot(delta, n)
        dt = delta - dn * n
        theta_n = theta[0] if theta.shape[0] == 1 else jnp.dot(theta, n)
        return (
            0.5 * self.kn * dn**2
            + 0.5 * self.ks * jnp.dot(dt, dt)
            + 0.5 * self.G * jnp.dot(theta, theta)
            + self.c * dn * theta_n
        )
