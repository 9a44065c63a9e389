"""Rattler removal: particles held by too few contacts.

A rattler is a particle with fewer than ``min_contacts`` contacts. Removing one lowers its
neighbours' counts, so removal is repeated until no particle is left below the threshold.

How many contacts hold a particle depends on the contact law. With jaxgran's linear law
(normal stiffness ``kn``, tangential ``ks`` and rolling ``G`` all > 0) one contact already
fixes all ``d + r`` degrees of freedom of a particle relative to its neighbour (in 2D and
3D), so the default ``min_contacts=1`` removes exactly the particles the stiffness matrix
cannot hold. With ``G = 0`` a single contact leaves the particle free to roll around its
neighbour, and with ``ks = 0`` (frictionless) a particle needs ``d + 1`` contacts (3 in 2D,
4 in 3D) not all on one side to be held: pass ``min_contacts`` accordingly.

One implementation, one return convention, for free and periodic packings alike:
:func:`find_rattlers` does the iterative removal on a contact list, and
:func:`remove_rattlers` returns ``(packing, info)`` for either kind. A free
:class:`~jaxgran.Packing` loses the rattlers (particles renumbered; default ``min_contacts=1``);
a :class:`~jaxgran.periodic.PeriodicPacking` keeps every particle of its cell and loses only
the rattlers' contacts (default ``min_contacts = d + 1``, the frictionless minimum, as
:func:`jaxgran.periodic.jam` uses). :func:`jaxgran.periodic.remove_rattlers` is a thin wrapper
that returns the periodic packing alone (its older convention, kept for its callers).
"""

from __future__ import annotations

import numpy as np

from ..errors import PackingError
from ..packing import Packing

__all__ = ["find_rattlers", "rattler_mask", "remove_rattlers"]


def rattler_mask(contacts: np.ndarray, n: int, min_contacts: int = 1) -> tuple[np.ndarray, int]:
    """Which particles iterative removal drops, and in how many rounds.

    contacts: (M, 2) int; n: the number of particles N. Returns ``(removed, rounds)`` with
    ``removed`` a bool (N,) mask and ``rounds`` the number of removal rounds that removed
    something (0 if none)."""
    if min_contacts < 0:
        raise PackingError(f"min_contacts must be >= 0, got {min_contacts}")
    con = np.asarray(contacts, dtype=np.int64).reshape(-1, 2)
    removed = np.zeros(n, dtype=bool)
    alive = np.ones(len(con), dtype=bool)
    rounds = 0
    while True:
        counts = np.bincount(con[alive].ravel(), minlength=n)
        drop = (counts < min_contacts) & ~removed
        if not drop.any():
            return removed, rounds
        rounds += 1
        removed |= drop
        alive &= ~(removed[con[:, 0]] | removed[con[:, 1]])


def find_rattlers(contacts: np.ndarray, n: int, min_contacts: int = 1) -> dict:
    """The rattler report of a contact list: contacts (M, 2) int, n particles.

    Returns a dict with ``"removed"`` (the rattlers' indices, sorted), ``"rounds"`` (removal
    rounds that removed something), ``"kept"`` (the other particles' indices, sorted),
    ``"removed_contacts"`` (indices of the contacts touching a rattler, sorted) and
    ``"kept_contacts"`` (a bool (M,) mask, the complement) and ``"min_contacts"``."""
    con = np.asarray(contacts, dtype=np.int64).reshape(-1, 2)
    removed, rounds = rattler_mask(con, n, min_contacts)
    keep_c = ~(removed[con[:, 0]] | removed[con[:, 1]])
    return {
        "removed": np.nonzero(removed)[0],
        "rounds": rounds,
        "kept": np.nonzero(~removed)[0],
        "removed_contacts": np.nonzero(~keep_c)[0],
        "kept_contacts": keep_c,
        "min_contacts": int(min_contacts),
    }


def remove_rattlers(packing, min_contacts: int | None = None) -> tuple:
    """Drop particles with fewer than ``min_contacts`` contacts, iteratively.

    Free :class:`~jaxgran.Packing` (default ``min_contacts=1``): the rattlers and their
    contacts go; the rest are renumbered (order kept). The volume, origin, contact points,
    contact-point rule and gap tolerance are kept.
    :class:`~jaxgran.periodic.PeriodicPacking` (default ``min_contacts = d + 1``): only the
    rattlers' contacts go; every particle stays (indices unchanged), rattlers contact-free.

    Returns ``(packing, report)``; ``report`` is :func:`find_rattlers`'s: ``"removed"`` (the
    rattlers' indices in the input numbering, sorted), ``"rounds"`` (removal rounds that
    removed something), ``"kept"`` (the other particles' input indices: for a free packing
    new index ``i`` is old ``kept[i]``), ``"removed_contacts"`` (input indices of the dropped
    contacts), ``"kept_contacts"`` (bool (M,)) and ``"min_contacts"``. Nothing to remove:
    the same object comes back.
    """
    periodic = hasattr(packing, "cell") and hasattr(packing, "with_contacts")
    if min_contacts is None:
        min_contacts = packing.dim + 1 if periodic else 1
    n = packing.num_particles
    con = np.asarray(packing.contacts, dtype=np.int64)
    report = find_rattlers(con, n, min_contacts)
    removed, kept, keep_c = report["removed"], report["kept"], report["kept_contacts"]
    if len(removed) == 0:
        return packing, report
    if periodic:
        return packing.with_contacts(keep_c), report
    if len(kept) == 0:
        raise PackingError(
            f"every particle has fewer than {min_contacts} contact(s) after removal: "
            "nothing would be left",
            particles=np.arange(n),
        )
    new_index = np.full(n, -1, dtype=np.int64)
    new_index[kept] = np.arange(len(kept))
    # index in numpy (indexing JAX arrays compiles a gather for every new shape)
    out = Packing.from_arrays(
        np.asarray(packing.positions)[kept],
        np.asarray(packing.radii)[kept],
        new_index[con[keep_c]].reshape(-1, 2),
        contact_points=np.asarray(packing.contact_points)[keep_c],
        volume=float(np.asarray(packing.volume)),
        origin=np.asarray(packing.origin),
    ).replace(contact_point_rule=packing.contact_point_rule, gap_tolerance=packing.gap_tolerance)
    return out, report
