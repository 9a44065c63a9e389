"""Names of earlier versions of :mod:`jaxgran.calibrate`, now thin aliases of the operator
layer (:mod:`jaxgran.operators`), where each of these is written once."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..law import ContactGeometry, LinearContactLaw
from ..operators import constitutive_from_blocks, pair_operator, strain_operator
from ..packing import Packing

__all__ = ["constitutive_from_operator", "motion_operator", "spring_matrices", "strain_operator"]


def motion_operator(packing: Packing) -> jax.Array:
    """(M, d + r, 2k) ``D_c``: :func:`jaxgran.operators.pair_operator` of the packing."""
    return pair_operator(packing.r_ac, packing.r_bc)


def spring_matrices(law: LinearContactLaw, normals: jax.Array) -> jax.Array:
    """(M, d + r, d + r) ``S_c = blockdiag(K^c, G^c)`` of a linear law (eqns 4, 6): its
    :meth:`~jaxgran.LinearContactLaw.stiffness`, which needs only the normals."""
    zeros = jnp.zeros_like(normals)
    m = normals.shape[0]
    ones = jnp.ones(m, normals.dtype)
    geometry = ContactGeometry(normals, normals, zeros, zeros, ones, ones, zeros)
    return law.stiffness(geometry, None)


def constitutive_from_operator(B: jax.Array, S: jax.Array, volume) -> jax.Array:
    """[C] = (1/V) sum_c B_c^T S_c B_c: :func:`jaxgran.operators.constitutive_from_blocks`."""
    return constitutive_from_blocks(B, S, volume)
