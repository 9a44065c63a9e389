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
