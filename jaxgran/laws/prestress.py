"""The contact forces of a law's reference state and the prestressed law that carries them.

For a law whose energy is the total one (Hertz-Mindlin, YADE's springs with their reference
overlap, pair potentials) the gradient of the energy at the reference (``delta = theta =
0``) is the force and couple the state carries (on particle a, tension positive).
:func:`prestressed` wraps the law in :class:`jaxgran.law.Prestressed` with those forces, so
that the geometric stiffness ``(f_n / |l|)(I - nn)`` of the carried normal forces enters
every method (:mod:`jaxgran.law`, "The geometric (prestress) stiffness").
"""

from __future__ import annotations

import jax.numpy as jnp

from ..conventions import float64, rotation_dim
from ..law import ContactLaw, Prestressed, contact_geometry, force_and_couple

__all__ = ["prestressed", "state_forces"]


@float64
def state_forces(law: ContactLaw, packing):
    """``(force (M, d), couple (M, r))``: the gradient of ``law``'s energy at ``packing``'s
    reference state, on particle a (tension positive)."""
    m, d = packing.num_contacts, packing.dim
    dtype = jnp.asarray(packing.normals).dtype
    return force_and_couple(
        law,
        jnp.zeros((m, d), dtype),
        jnp.zeros((m, rotation_dim(d)), dtype),
        contact_geometry(packing),
        law.reference(packing),
    )


def prestressed(law: ContactLaw, packing, force=None) -> Prestressed:
    """``Prestressed(law, force)`` with ``force`` (M, d) given (e.g. a DEM state's contact
    forces) or, by default, the law's own :func:`state_forces`."""
    if force is None:
        force, _ = state_forces(law, packing)
    return Prestressed(law, jnp.asarray(force))
