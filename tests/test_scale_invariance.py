"""The same packing in other units gives the same dimensionless answers (issue 10, item 1).

Lengths are scaled by ``lam`` (1e-9 and 1e9) with the force unit kept, so that consistently
``kn, ks -> kn / lam``, ``G -> G lam``, moments ``-> m lam``; then ``u -> u lam``,
``omega -> omega``, contact forces are unchanged, energies ``-> W lam``, the stress measures
(2D: force / length) ``-> sigma / lam``, and with ``D = diag(1 (first-order strains), lam
(second-order strains and rotation gradients))``, ``[C] -> D [C] D / lam`` (from
``w = 1/2 eps C eps`` per unit area). Every comparison is relative to the norm of what it
judges. Packing construction, contact detection, solve_discrete (every solver),
constitutive_matrix, homogenize and the singularity checks are all covered.
"""

import numpy as np
import pytest

import jaxgran
from jaxgran import LinearContactLaw
from jaxgran.errors import SingularSystemError
from jaxgran.homogenize import effective_stiffness
from jaxgran.packing import Packing
from jaxgran.periodic import jittered_hexagonal

SCALES = [1e-9, 1e9]
KN, KS, G, R = 1000.0, 300.0, 40.0, 0.5


def _close(a, b, rtol=1e-9):
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    scale = max(float(np.abs(b).max(initial=0.0)), np.finfo(np.float64).tiny)
    assert np.abs(a - b).max(initial=0.0) <= rtol * scale, np.abs(a - b).max() / scale


def _disordered(lam: float) -> Packing:
    """A jittered hexagonal patch of 36 disks, radius R lam, contacts by a gap tolerance
    of 0.05 R lam (detected, not given)."""
    rng = np.random.default_rng(7)
    j, i = np.divmod(np.arange(36), 6)
    pos = np.stack([2 * R * i + R * (j % 2), np.sqrt(3) * R * j], 1)
    pos = pos + rng.uniform(-0.02, 0.02, pos.shape) * R
    return Packing.from_arrays(pos * lam, R * lam, gap_tolerance=0.05 * R * lam)


def _given(lam: float) -> Packing:
    """The packing of :func:`_disordered` with its contacts given (the same static pytree
    data at every scale, so one compiled solver serves them all)."""
    p = _disordered(lam)
    return Packing.from_arrays(p.positions, p.radii, contacts=p.contacts)


def _law(lam: float) -> LinearContactLaw:
    return LinearContactLaw(KN / lam, KS / lam, G * lam)


def _loads(n: int):
    rng = np.random.default_rng(2)
    f = rng.standard_normal((n, 2))
    f -= f.mean(axis=0)  # no net force; the fixed particle takes the net moment
    return f


@pytest.fixture(scope="module")
def reference():
    p = _given(1.0)
    sol = jaxgran.solve_discrete(p, _law(1.0), forces=_loads(36), warn_imbalance=False)
    return p, sol


@pytest.mark.parametrize("lam", SCALES)
def test_packing_and_contacts_are_unit_free(lam, reference):
    p1 = _disordered(1.0)
    p = _disordered(lam)
    np.testing.assert_array_equal(p.contacts, p1.contacts)
    _close(np.asarray(p.contact_points) / lam, p1.contact_points)
    _close(np.asarray(p.origin) / lam, p1.origin)
    assert float(p.volume) / lam**2 == pytest.approx(float(p1.volume), rel=1e-12)
    _close(p.fabric_tensor(), p1.fabric_tensor(), rtol=1e-12)


@pytest.mark.parametrize("solver", ["direct", "cholmod", "cg", "amg"])
@pytest.mark.parametrize("lam", SCALES)
def test_discrete_solution_is_unit_free(lam, solver, reference):
    _, ref = reference
    p = _given(lam)
    sol = jaxgran.solve_discrete(
        p, _law(lam), forces=_loads(36), solver=solver, warn_imbalance=False
    )
    _close(sol.u / lam, ref.u, rtol=1e-8)
    _close(sol.omega, ref.omega, rtol=1e-8)
    _close(sol.contact_forces, ref.contact_forces, rtol=1e-8)
    assert float(sol.energy_total) / lam == pytest.approx(float(ref.energy_total), rel=1e-8)
    s, s1 = sol.stress_measures(), ref.stress_measures()
    _close(np.asarray(s.sigma) * lam, s1.sigma, rtol=1e-8)


@pytest.mark.parametrize("lam", SCALES)
def test_constitutive_matrix_is_unit_free(lam, reference):
    p1, _ = reference
    C1 = np.asarray(jaxgran.constitutive_matrix(p1, _law(1.0)))
    C = np.asarray(jaxgran.constitutive_matrix(_given(lam), _law(lam)))
    D = np.array([1.0] * 4 + [lam] * 8)
    _close(C * lam / np.outer(D, D), C1)


@pytest.mark.parametrize("lam", SCALES)
def test_homogenized_stiffness_is_unit_free(lam):
    kw = dict(jitter=0.05, polydispersity=0.1, seed=3)
    ref = effective_stiffness(jittered_hexagonal(3, 3, R, **kw), _law(1.0))
    e = effective_stiffness(jittered_hexagonal(3, 3, R * lam, **kw), _law(lam))
    assert e.stats["dropped"] == ref.stats["dropped"]
    _close(np.asarray(e.C) * lam, ref.C)
    _close(np.asarray(e.relaxed) * lam, ref.relaxed)


@pytest.mark.parametrize("lam", SCALES)
def test_singularity_checks_are_unit_free(lam):
    # ks = 0, G = 0: the rotations have no stiffness at any scale (round-off only)
    p = _given(lam)
    with pytest.raises(SingularSystemError) as e:
        jaxgran.solve_discrete(
            p, LinearContactLaw(KN / lam, 0.0, 0.0), forces=_loads(36), warn_imbalance=False
        )
    assert e.value.kind == "mechanism" and "omega_z" in str(e.value)
    # soft but regular (ks / kn = 1e-4) solves at any scale, on the probed CG route too
    law = LinearContactLaw(KN / lam, 1e-4 * KN / lam, 1e-4 * KN * R * R * lam)
    for solver in ("direct", "cg"):
        sol = jaxgran.solve_discrete(p, law, forces=_loads(36), solver=solver, warn_imbalance=False)
        assert sol.stats.residual < 1e-9


# lengths of 1e-13 put every absolute 1e-12 threshold above the particle size
TINY_AND_HUGE = [1e-13, 1e-100, 1e100]


@pytest.mark.parametrize("lam", TINY_AND_HUGE)
def test_boundary_particles_are_unit_free(lam):
    from jaxgran.loads import boundary_particles
    from jaxgran.packings import hexagonal_disks

    ref = boundary_particles(hexagonal_disks(8, 8))
    p = hexagonal_disks(8, 8, radius=lam)
    np.testing.assert_array_equal(boundary_particles(p), ref)
    np.testing.assert_array_equal(
        boundary_particles(p, width=0.0), boundary_particles(hexagonal_disks(8, 8), width=0.0)
    )


def _periodic3d():
    pos = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.5, 1.0, 0.2]])
    return pos, np.array([0.5, 0.5, 0.6]), np.diag([2.0, 2.2, 2.4])


@pytest.mark.parametrize("lam", TINY_AND_HUGE)
def test_periodic_contacts_and_images_are_unit_free(lam):
    from jaxgran.periodic import PeriodicPacking, detect_periodic_contacts, minimum_images

    hexp = jittered_hexagonal(4, 4, R, jitter=0.05, seed=1)
    pos, rad, cell = (np.asarray(a) for a in (hexp.positions, hexp.radii, hexp.cell))
    con, img = detect_periodic_contacts(pos, rad, cell, 0.05 * R)
    c2, i2 = detect_periodic_contacts(pos * lam, rad * lam, cell * lam, 0.05 * R * lam)
    np.testing.assert_array_equal(c2, con)
    np.testing.assert_array_equal(i2, img)
    # the nearest-image tie test is relative to the cell
    np.testing.assert_array_equal(minimum_images(pos * lam, cell * lam, con), img)
    # 3D: the cell's determinant (lam^3) is judged in the cell's own units
    pos, rad, cell = _periodic3d()
    ref = PeriodicPacking.from_arrays(pos, rad, cell, gap_tolerance=0.05)
    p = PeriodicPacking.from_arrays(pos * lam, rad * lam, cell * lam, gap_tolerance=0.05 * lam)
    np.testing.assert_array_equal(p.contacts, ref.contacts)
    np.testing.assert_array_equal(p.image, ref.image)
    assert float(p.volume) / lam**3 == pytest.approx(float(ref.volume), rel=1e-12)


@pytest.mark.parametrize("lam", [1e-150, 1e150])
def test_periodic_cell_volume_outside_float64_is_a_packing_error(lam):
    from jaxgran.errors import PackingError
    from jaxgran.periodic import PeriodicPacking

    pos, rad, cell = _periodic3d()
    with pytest.raises(PackingError, match="other units"):
        PeriodicPacking.from_arrays(pos * lam, rad * lam, cell * lam)


@pytest.mark.parametrize("name", ["simple_cubic", "fcc", "hcp"])
def test_3d_lattices_at_huge_radii(name):
    from jaxgran import packings
    from jaxgran.errors import PackingError

    make = getattr(packings, name)
    ref, big = make(2, 2, 2), make(2, 2, 2, radius=1e100)
    np.testing.assert_array_equal(big.contacts, ref.contacts)
    assert float(big.volume) / 1e300 == pytest.approx(float(ref.volume), rel=1e-12)
    with pytest.raises(PackingError, match="radius 1e\\+140.*other units"):
        make(2, 2, 2, radius=1e140)


@pytest.mark.parametrize("lam", SCALES)
def test_continuum_null_space_report_is_unit_free(lam):
    # ks = 0, G = 0: [C] has rank 9, its null space mixes first- and second-order strains
    # (whose units differ by a length): the report must name the same combinations in any units
    from jaxgran.continuum import _null_space_report

    def labels(lam):
        law = LinearContactLaw(KN / lam, 0.0, 0.0)
        C = np.asarray(jaxgran.constitutive_matrix(_given(lam), law))
        words, rank = _null_space_report(C, 2, 1e-10)
        return rank, [" ".join(t.split()[1::2]) for t in words]

    ref = labels(1.0)
    assert ref[0] == 9 and len(ref[1]) == 3
    assert labels(lam) == ref


@pytest.mark.parametrize("lam", [1e-300, 1e-200, 1e200])
def test_calibration_pseudo_inverse_is_relative(lam):
    # the Fisher information of any magnitude (the residuals' units are the user's)
    from jaxgran.calibrate import _scaled_pinv

    rng = np.random.default_rng(0)
    J = rng.standard_normal((20, 3)) * np.array([1.0, 1e-3, 1e3])
    F = J.T @ J
    inv, infinite = _scaled_pinv(F)
    inv2, infinite2 = _scaled_pinv(F * lam)
    np.testing.assert_array_equal(infinite2, infinite)
    _close(inv2 * lam, inv, rtol=1e-12)


@pytest.mark.parametrize("lam", [1e-13, 1.0, 1e13])
def test_dem_reader_judges_a_flat_z_relative_to_the_coordinates(tmp_path, lam):
    from jaxgran.errors import ParseError
    from jaxgran.io import read_yade_text

    f = tmp_path / "s.txt"
    rows = [(0, 0, 0.5, 1), (2, 0, 0.5, 1), (1, 1.7, 0.5, 1)]
    f.write_text("".join(" ".join(f"{v * lam!r}" for v in r) + "\n" for r in rows))
    assert read_yade_text(f, dim=2).num_contacts == 3
    rows[2] = (1, 1.7, 1.5, 1)  # z off by a radius
    f.write_text("".join(" ".join(f"{v * lam!r}" for v in r) + "\n" for r in rows))
    with pytest.raises(ParseError, match="z equal"):
        read_yade_text(f, dim=2)
