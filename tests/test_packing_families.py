"""Free and periodic packings share one rattler removal and one lattice family."""

import numpy as np
import pytest

from jaxgran import Packing
from jaxgran import periodic as per
from jaxgran.packings import find_rattlers, remove_rattlers
from jaxgran.periodic import PeriodicPacking, jittered_hexagonal


def _brute_rattlers(contacts, n, k):
    """Remove, one particle at a time, any particle with fewer than k live contacts."""
    alive_p = set(range(n))
    alive_c = set(range(len(contacts)))
    changed = True
    while changed:
        changed = False
        for p in sorted(alive_p):
            if sum((contacts[c][0] == p) + (contacts[c][1] == p) for c in alive_c) < k:
                alive_p.discard(p)
                alive_c = {c for c in alive_c if p not in contacts[c]}
                changed = True
    return sorted(alive_p), sorted(set(range(len(contacts))) - alive_c)


def _legacy_periodic_remove(packing, k):
    """periodic.remove_rattlers as it was before the unification (the particles stay)."""
    con = np.asarray(packing.contacts)
    keep = np.ones(len(con), dtype=bool)
    while True:
        cnt = np.bincount(con[keep].ravel(), minlength=packing.num_particles)
        weak = cnt < k
        drop = keep & (weak[con[:, 0]] | weak[con[:, 1]])
        if not drop.any():
            return packing.with_contacts(keep)
        keep &= ~drop


def _check_info(info, contacts, n, k):
    kept, dropped = _brute_rattlers([tuple(c) for c in np.asarray(contacts)], n, k)
    np.testing.assert_array_equal(info["kept"], kept)
    np.testing.assert_array_equal(info["removed"], sorted(set(range(n)) - set(kept)))
    np.testing.assert_array_equal(info["removed_contacts"], dropped)
    np.testing.assert_array_equal(np.nonzero(~info["kept_contacts"])[0], dropped)
    assert info["min_contacts"] == k


@pytest.mark.parametrize("k", [1, 2, 3])
def test_free_rattlers_match_brute_force(k):
    pos = np.array([[0, 0], [2, 0], [1, 1.7], [1, 3.7], [1, 5.7], [6, 6]], dtype=float)
    con = np.array([[0, 1], [0, 2], [1, 2], [2, 3], [3, 4]])
    p = Packing.from_arrays(pos, 1.0, con, volume=40.0, origin=[1.0, 2.0])
    if k == 3:
        with pytest.raises(Exception, match="nothing would be left"):
            remove_rattlers(p, min_contacts=k)
        return
    q, info = remove_rattlers(p, min_contacts=k)
    _check_info(info, con, 6, k)
    assert q.num_particles == len(info["kept"])
    np.testing.assert_array_equal(np.asarray(q.positions), pos[info["kept"]])
    assert find_rattlers(con, 6, k)["rounds"] == info["rounds"]


@pytest.mark.parametrize("k", [None, 2, 4])
def test_periodic_rattlers_old_and_new_agree(k):
    pk = jittered_hexagonal(4, 3, jitter=0.08, polydispersity=0.2, seed=3, gap_tolerance=0.02)
    kk = pk.dim + 1 if k is None else k
    old = _legacy_periodic_remove(pk, kk)
    new, info = remove_rattlers(pk, min_contacts=k)
    wrapped = per.remove_rattlers(pk, min_contacts=k)
    assert isinstance(new, PeriodicPacking) and isinstance(wrapped, PeriodicPacking)
    for q in (new, wrapped):
        assert q.num_particles == pk.num_particles  # periodic: the particles stay
        for f in ("positions", "radii", "cell", "contacts", "image", "contact_points"):
            np.testing.assert_array_equal(np.asarray(getattr(q, f)), np.asarray(getattr(old, f)))
    _check_info(info, pk.contacts, pk.num_particles, kk)
    if k is None:
        assert len(info["removed"]) > 0  # the case has rattlers
