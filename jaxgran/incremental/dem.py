"""A DEM state as the reference of a load path (issue 13).

:func:`~.driver.load_path` takes a :class:`~jaxgran.io.DEMState` (:func:`jaxgran.io.read_dem`)
in place of a packing; :func:`dem_reference` turns it into what the driver needs:

* the packing (free or periodic) with the file's contacts -- the frictional contacts of the
  path, the same pairs throughout;
* the contact forces the file carries (on particle a, tension positive, as
  :mod:`jaxgran.conventions`; the readers convert every code's sign) as the reference
  forces of the contacts (:func:`~.contact.initial_state`); couples are not in DEM files
  and default to zero (``couple=`` gives them);
* the file's overlaps as the normal gaps: a pair with overlap >= 0 touches (gap 0, its
  force carried), one with a negative overlap (a pair the DEM code lists apart) is a
  candidate with gap ``-overlap`` that forms when the gap closes (a contact carrying a
  compressive force touches: gap 0).

:func:`frictional_law_from_dem` builds the :class:`~.contact.FrictionalLaw` from the file's
per-contact ``kn``, ``ks`` (and rolling ``kr`` as ``G`` where written), with a friction
coefficient given here (DEM contact files do not carry it).

Both functions are NumPy at the edge (file data in, arrays out), float64, and not
transformable (nothing here is differentiated: the law's parameters are, through
:mod:`.sensitivity`).

The reference is taken to be in equilibrium under the loads its internal forces define (as
for ``force=``): a DEM state near static equilibrium starts the path with the unbalance it
had; :meth:`jaxgran.io.DEMState.equilibrium_residuals` measures it.
"""

from __future__ import annotations

import numpy as np

from ..errors import ContactLawError, OptionError
from ..io.demstate import DEMState
from .contact import FrictionalLaw

__all__ = ["dem_reference", "frictional_law_from_dem"]


def dem_reference(state: DEMState, force=None, couple=None, gaps="packing"):
    """``(packing, force, couple, gaps)`` of :func:`~.driver.load_path` for a DEM state.

    ``force`` (M, d): the file's contact forces unless given (giving both raises
    OptionError); ``couple`` (M, r) as given (None: zero); ``gaps``: ``"packing"`` -> the
    file's overlaps as gaps (M,) ``max(-overlap, 0)``, ``"zero"`` -> kept (every contact
    touches). A state without contact forces (a particle file alone) starts unloaded."""
    if not isinstance(state, DEMState):
        raise OptionError(f"dem_reference needs a DEMState, got {type(state).__name__}")
    if gaps not in ("packing", "zero"):
        raise OptionError(f"gaps must be 'packing' or 'zero', got {gaps!r}")
    packing = state.packing
    m = int(packing.num_contacts)
    if force is not None and state.force is not None:
        raise OptionError(
            "the DEM state carries its contact forces: pass force= or a DEMState with "
            "forces, not both (dataclasses.replace(state, force=None) drops the file's)"
        )
    f = state.force if force is None else force
    if f is not None and np.shape(f)[0] != m:
        raise ContactLawError(f"force has {np.shape(f)[0]} rows for {m} contacts")
    if gaps == "zero":
        return packing, f, couple, "zero"
    overlap = state.overlap
    if overlap is None:
        return packing, f, couple, "packing"
    overlap = np.asarray(overlap, dtype=np.float64).reshape(-1)
    if overlap.shape[0] != m:
        raise ContactLawError(f"the DEM state has {overlap.shape[0]} overlaps for {m} contacts")
    gap = np.maximum(-overlap, 0.0)
    if f is not None:  # a contact carrying a compressive force touches, whatever the overlap
        fn = np.einsum("ci,ci->c", np.asarray(f, np.float64), np.asarray(packing.normals))
        gap = np.where(fn < 0.0, 0.0, gap)
    return packing, f, couple, gap


def frictional_law_from_dem(
    state: DEMState,
    *,
    mu: float,
    mu_r: float = float("inf"),
    G: float | None = None,
    no_tension: float = 1.0,
) -> FrictionalLaw:
    """A per-contact :class:`~.contact.FrictionalLaw` with the file's ``kn``, ``ks`` (M,)
    and Coulomb ``mu`` (DEM contact files carry no friction coefficient: give it). The
    rotation spring ``G`` is the file's rolling ``kr`` where written (its twisting ``ktw``
    is not separate in FrictionalLaw: one ``G`` for every rotation component), else ``G``
    (default 0: YADE's ``FrictPhys`` and LIGGGHTS without rolling resistance carry none).
    Raises ContactLawError when the file has no kn or ks column."""
    missing = [k for k in ("kn", "ks") if getattr(state, k) is None]
    if missing:
        raise ContactLawError(
            f"the DEM state carries no {' or '.join(missing)}: no law can be built from it "
            "(read a contact file with stiffness columns, or build FrictionalLaw(kn=..., "
            "ks=...) yourself)"
        )
    if G is not None and state.kr is not None:
        raise OptionError("the DEM state carries rolling stiffnesses kr: pass G=None")
    g = state.kr if state.kr is not None else (0.0 if G is None else float(G))
    law = FrictionalLaw(
        kn=np.asarray(state.kn, dtype=np.float64),
        ks=np.asarray(state.ks, dtype=np.float64),
        G=np.asarray(g, dtype=np.float64) if np.ndim(g) else float(g),
        mu=float(mu),
        mu_r=float(mu_r),
        no_tension=float(no_tension),
    )
    law.check_size(int(state.packing.num_contacts))
    return law
