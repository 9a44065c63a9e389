"""Shared pieces of the DEM laws: per-contact material values, effective moduli, the
rotation-spring energy, and NaN-safe powers.

Shapes: N particles, M contacts, T materials (types), d, r."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import ContactLawError
from ..law import ContactLaw

__all__ = [
    "effective_shear_modulus",
    "effective_young_modulus",
    "pair_values",
    "positive_power",
    "rotation_energy",
]


def effective_young_modulus(young_a, poisson_a, young_b, poisson_b):
    """``E* = 1 / ((1 - nu_a^2) / E_a + (1 - nu_b^2) / E_b)`` (Johnson 1985, eqn 4.22)."""
    return 1.0 / ((1.0 - poisson_a**2) / young_a + (1.0 - poisson_b**2) / young_b)


def effective_shear_modulus(young_a, poisson_a, young_b, poisson_b):
    """``G* = 1 / (2 (2 - nu_a)(1 + nu_a) / E_a + 2 (2 - nu_b)(1 + nu_b) / E_b)``, i.e.
    ``1 / ((2 - nu_a) / G_a + (2 - nu_b) / G_b)`` with ``G = E / (2 (1 + nu))`` (Mindlin
    1949; Johnson 1985, section 7.2; the ``Geff`` of LIGGGHTS' ``tangential history``)."""
    return 1.0 / (
        2.0 * (2.0 - poisson_a) * (1.0 + poisson_a) / young_a
        + 2.0 * (2.0 - poisson_b) * (1.0 + poisson_b) / young_b
    )


def positive_power(x, p):
    """``max(x, 0)^p``, with every derivative finite (also in ``p``, also at ``x <= 0``)."""
    on = x > 0
    safe = jnp.where(on, x, 1.0)
    return jnp.where(on, safe**p, 0.0)


def rotation_energy(theta, normal, rolling, twisting):
    """``1/2 k_r |theta_roll|^2 + 1/2 k_tw (theta . n)^2`` of one contact: in 2D theta (1,)
    is the rolling rotation about z (no twisting); in 3D the twist is ``theta . n`` and the
    rolling part ``theta - (theta . n) n``."""
    if theta.shape[-1] == 1:
        return 0.5 * rolling * theta[0] ** 2
    tw = theta @ normal
    roll = theta - tw * normal
    return 0.5 * rolling * roll @ roll + 0.5 * twisting * tw**2


class JitStiffness:
    """Mixin: :meth:`ContactLaw.stiffness` (the vmapped autodiff Hessian) compiled once per
    law type and shapes instead of run op by op."""

    def stiffness(self, geometry, reference):
        return _stiffness(self, geometry, reference)


@jax.jit
def _stiffness(law, geometry, reference):
    return ContactLaw.stiffness(law, geometry, reference)


def _is_traced(x) -> bool:
    return isinstance(x, jax.core.Tracer)


def _contacts(packing) -> tuple[np.ndarray, np.ndarray]:
    con = np.asarray(packing.contacts)
    return con[:, 0], con[:, 1]


def pair_values(packing, name: str, value, material=None):
    """The values of a material parameter at the two particles of every contact.

    ``value``: a scalar (one material; returned as it is, twice), an (N,) array (one value a
    particle), or with ``material`` (N,) integer ids an (T,) array (one value a material).
    Returns ``(value_a, value_b)``, scalars or (M,) arrays; JAX arrays when the value is
    traced (``jax.grad`` over it works)."""
    n = packing.num_particles
    if material is not None and np.ndim(value) == 0:
        material = None  # one value for every material
    if material is not None:
        ids = np.asarray(material)
        if ids.shape != (n,) or not np.issubdtype(ids.dtype, np.integer):
            raise ContactLawError(
                f"material must be an integer array of shape ({n},) (one id a particle), "
                f"got {ids.dtype} {ids.shape}"
            )
        v = jnp.asarray(value) if _is_traced(value) else np.asarray(value, dtype=np.float64)
        if v.ndim != 1 or ids.min(initial=0) < 0 or ids.max(initial=0) >= v.shape[0]:
            raise ContactLawError(
                f"{name} must hold one value a material (ids 0..{int(ids.max(initial=0))}), "
                f"got shape {tuple(v.shape)}"
            )
        value = v[ids]
    if np.ndim(value) == 0:
        return value, value
    v = jnp.asarray(value) if _is_traced(value) else np.asarray(value, dtype=np.float64)
    if v.shape != (n,):
        raise ContactLawError(
            f"{name} must be a scalar, one value a particle ({n},) or one a material (with "
            f"material=), got shape {tuple(v.shape)}"
        )
    a, b = _contacts(packing)
    return v[a], v[b]


def check_range(name: str, value, lo: float, hi: float, *, lo_open=True, hi_open=True):
    """Raise :class:`ContactLawError` unless every (concrete) value is in (lo, hi)."""
    if _is_traced(value):
        return
    v = np.atleast_1d(np.asarray(value, dtype=np.float64))
    bad = (
        ~np.isfinite(v)
        | ((v <= lo) if lo_open else (v < lo))
        | ((v >= hi) if hi_open else (v > hi))
    )
    if bad.any():
        where = np.nonzero(bad)[0]
        lb, rb = ("(" if lo_open else "["), (")" if hi_open else "]")
        raise ContactLawError(
            f"{name} must be in {lb}{lo:g}, {hi:g}{rb}, got {v[where[0]]!r}"
            + (f" at index(es) {where[:20].tolist()}" if v.size > 1 else "")
        )
