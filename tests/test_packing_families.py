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


# --------------------------------------------------------------------------- lattices


def _legacy_square_lattice(nx, ny, radius):
    a = 2.0 * radius
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    pos = np.stack([i.ravel() * a, j.ravel() * a], axis=1)
    return PeriodicPacking.from_arrays(
        pos, radius, np.diag([nx * a, ny * a]), gap_tolerance=1e-6 * a
    )


def _legacy_simple_cubic_lattice(n, radius):
    a = 2.0 * radius
    g = np.arange(n) * a
    corners = np.array(np.meshgrid(g, g, g, indexing="ij")).reshape(3, -1).T
    pos = (corners[:, None, :] + np.zeros((1, 3))[None]).reshape(-1, 3)
    return PeriodicPacking.from_arrays(pos, radius, np.eye(3) * n * a, gap_tolerance=1e-6 * radius)


_FIELDS = ("positions", "radii", "contacts", "image", "cell", "contact_points")


def _same(p, q, fields=_FIELDS):
    assert type(p) is type(q)
    for f in fields:
        if hasattr(p, f):
            np.testing.assert_array_equal(np.asarray(getattr(p, f)), np.asarray(getattr(q, f)))
    np.testing.assert_array_equal(np.asarray(p.volume), np.asarray(q.volume))
    assert p.gap_tolerance == q.gap_tolerance


@pytest.mark.parametrize("radius", [0.5, 0.3, 1.7])
@pytest.mark.parametrize("n", [(1, 1), (2, 3), (4, 2)])
def test_periodic_square_lattice_is_the_free_family_route(n, radius):
    from jaxgran.packings import square_disks

    old = _legacy_square_lattice(*n, radius)
    _same(per.square_lattice(*n, radius), old)
    _same(square_disks(*n, radius, periodic=True, gap_tolerance=1e-6 * (2.0 * radius)), old)


@pytest.mark.parametrize("radius", [0.5, 0.3, 1.7])
@pytest.mark.parametrize("n", [1, 2, 3])
def test_periodic_simple_cubic_lattice_is_the_free_family_route(n, radius):
    from jaxgran.packings import simple_cubic

    old = _legacy_simple_cubic_lattice(n, radius)
    _same(per.cubic_lattice(n, radius), old)
    _same(simple_cubic(n, n, n, radius, periodic=True, gap_tolerance=1e-6 * radius), old)


@pytest.mark.parametrize(
    "name,counts,z",
    [
        ("square_disks", (3, 4), 4),
        ("hexagonal_disks", (3, 4), 6),
        ("simple_cubic", (2, 3, 2), 6),
        ("fcc", (2, 2, 2), 12),
        ("hcp", (3, 4, 2), 12),
    ],
)
@pytest.mark.parametrize("radius", [1.0, 0.35])
def test_free_and_periodic_share_the_sites(name, counts, z, radius):
    import jaxgran.packings as pk

    free = getattr(pk, name)(*counts, radius)
    again = getattr(pk, name)(*counts, radius, periodic=False)
    _same(free, again, ("positions", "radii", "contacts", "contact_points", "origin"))
    peri = getattr(pk, name)(*counts, radius, periodic=True)
    assert isinstance(peri, PeriodicPacking)
    # the same sites, wrapped into the cell (hcp's shifted rows at the box's edge; the
    # periodic constructor's wrap may move a coordinate by an ulp)
    box = np.diag(np.asarray(peri.cell))
    shift = (np.asarray(free.positions) - np.asarray(peri.positions)) / box
    np.testing.assert_allclose(shift, np.round(shift), rtol=0, atol=1e-12)
    np.testing.assert_array_equal(np.asarray(peri.radii), np.asarray(free.radii))
    # the cell is the block's repeat box: its volume is the free packing's (lattice) volume
    assert float(peri.volume) == pytest.approx(float(free.volume), rel=1e-12)
    np.testing.assert_array_equal(peri.contacts_per_particle(), z)  # no boundary: all interior
    # the free contacts are among the periodic ones
    assert {tuple(c) for c in np.asarray(free.contacts)} <= {
        tuple(c) for c in np.asarray(peri.contacts)
    }


@pytest.mark.parametrize("radius", [0.5, 0.3])
def test_periodic_hexagonal_and_fcc_agree_with_the_family_route_up_to_order(radius):
    import jaxgran.packings as pk

    for old, new in [
        (per.hexagonal_lattice(3, 2, radius), pk.hexagonal_disks(3, 4, radius, periodic=True)),
        (per.cubic_lattice(2, radius, kind="fcc"), pk.fcc(2, 2, 2, radius, periodic=True)),
    ]:
        np.testing.assert_array_equal(np.asarray(old.cell), np.asarray(new.cell))
        po, pn = np.asarray(old.positions), np.asarray(new.positions)
        po, pn = po[np.lexsort(po.T)], pn[np.lexsort(pn.T)]
        np.testing.assert_allclose(pn, po, rtol=0, atol=1e-14 * radius)
        assert old.num_contacts == new.num_contacts


def test_periodic_blocks_must_repeat():
    import jaxgran.packings as pk
    from jaxgran.errors import PackingError

    with pytest.raises(PackingError, match="even ny"):
        pk.hexagonal_disks(2, 3, periodic=True)
    with pytest.raises(PackingError, match="even nz"):
        pk.hcp(2, 2, 3, periodic=True)
