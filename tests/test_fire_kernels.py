"""The compiled (numba) force step of the fast periodic jammer against the numpy step:
the same forces, energy and FIRE steps bit for bit (the kernel sums in bincount's order);
the ``kernel`` option's errors."""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

from jaxgran.errors import OptionError
from jaxgran.packings import fire_kernels
from jaxgran.packings.periodic_fire import PeriodicHarmonic, fire, spatial_order

NUMBA = "numba (the `fast` extra) is not installed: the compiled force step is not tested"


def _state(n: int, d: int, seed: int, phi: float = 1.0):
    """n bidisperse particles placed at random (many overlaps, also pairs seen through the
    periodic images and positions outside the box) in a box of packing fraction phi."""
    rng = np.random.default_rng(seed)
    rad = np.where(np.arange(n) % 2, 0.7, 0.5)
    vol = np.pi * rad**2 if d == 2 else 4.0 / 3.0 * np.pi * rad**3
    L = np.full(d, (vol.sum() / phi) ** (1.0 / d)) * rng.uniform(0.9, 1.1, d)
    X = rng.uniform(-0.5, 1.5, (d, n)) * L[:, None]
    return rad, L, X


@pytest.mark.parametrize("d", [2, 3])
def test_numba_forces_and_energy_are_the_numpy_ones_bit_for_bit(d):
    pytest.importorskip("numba", reason=NUMBA)
    rad, L, X = _state(600, d, seed=d)
    ref = PeriodicHarmonic(rad, L, 0.3, 2.5, kernel="numpy")
    new = PeriodicHarmonic(rad, L, 0.3, 2.5, kernel="numba")
    assert new.kernel == "numba" and ref.kernel == "numpy"
    F_ref, F = ref.forces(X), new.forces(X)
    _, dist, h = ref._geometry(X)
    assert np.count_nonzero(h) > 300 and np.count_nonzero(h == 0) > 100  # both kinds of pair
    assert np.any(new.shift != 0.0)  # pairs through the images
    assert np.abs(F_ref).max() > 0.1
    assert np.array_equal(F, F_ref)
    for name in ("i", "j", "shift", "sig", "k"):  # the compiled rebuild's list is numpy's
        assert np.array_equal(getattr(new, name), getattr(ref, name))
    assert new.energy(X) == ref.energy(X) > 0.0
    with ThreadPoolExecutor(1) as workers:  # the two-halves split: the same bits too
        F2_ref, F2 = ref.forces(X, workers), new.forces(X, workers)
    assert np.array_equal(F2, F2_ref)
    np.testing.assert_allclose(F2, F, rtol=0, atol=1e-13 * np.abs(F).max())  # sums regrouped
    # the kernel's overlaps are the numpy ones, the forces minus the energy's gradient
    args = (new.i, new.j, new.shift, new.sig, new.k)
    F_k, h_k = fire_kernels.pair_forces(X, *args, overlaps=True)
    assert np.array_equal(h_k, h) and np.array_equal(F_k, F)
    e = 1e-6 * float(L.min())
    p = int(np.argmax(np.abs(F[0])))
    Xp, Xm = X.copy(), X.copy()
    Xp[0, p] += e
    Xm[0, p] -= e
    num = -(new.energy(Xp) - new.energy(Xm)) / (2 * e)
    assert num == pytest.approx(F[0, p], rel=1e-6)


def test_numba_fire_takes_the_numpy_steps():
    """FIRE from the same start (the jammer's fast route: particles in cell order) with
    the compiled step and the numpy one: the same steps, positions and forces, bit for bit."""
    pytest.importorskip("numba", reason=NUMBA)
    n = 500
    rad, L, _ = _state(n, 2, seed=4, phi=0.88)
    x = np.random.default_rng(4).uniform(0.0, 1.0, (n, 2)) * L
    order = spatial_order(x, L, 4.0 * float(rad.mean()))
    X0 = x[order].T.copy()
    out = {}
    for kernel in ("numpy", "numba"):
        system = PeriodicHarmonic(rad[order], L, 0.48, 1.0, kernel=kernel)
        out[kernel] = fire(system, X0, ftol=1e-10, max_steps=50_000), system
    (X_a, F_a, s_a), a = out["numpy"]
    (X_b, F_b, s_b), b = out["numba"]
    assert 100 < s_a < 50_000 and s_b == s_a
    assert a.rebuilds == b.rebuilds > 1 and a.evaluations == b.evaluations == s_a
    assert np.array_equal(X_b, X_a) and np.array_equal(F_b, F_a)
    assert np.sqrt(np.einsum("an,an->n", F_b, F_b)).max() < 1e-10


def test_kernel_option_errors(monkeypatch):
    rad, L, _ = _state(50, 2, seed=0, phi=0.5)
    with pytest.raises(OptionError, match="'auto', 'numba', 'numpy'.*got 'cuda'"):
        PeriodicHarmonic(rad, L, 0.3, 1.0, kernel="cuda")
    assert PeriodicHarmonic(rad, L, 0.3, 1.0, kernel="numpy").kernel == "numpy"
    auto = PeriodicHarmonic(rad, L, 0.3, 1.0).kernel
    assert auto == ("numba" if fire_kernels.available() else "numpy")
    if fire_kernels.available():
        with pytest.raises(OptionError, match="d = 2 or 3, got d = 4"):
            PeriodicHarmonic(np.full(20, 0.5), np.full(4, 5.0), 0.3, 1.0, kernel="numba")
        assert PeriodicHarmonic(np.full(20, 0.5), np.full(4, 5.0), 0.3, 1.0).kernel == "numpy"
    monkeypatch.setattr(fire_kernels, "available", lambda: False)  # as without numba
    assert PeriodicHarmonic(rad, L, 0.3, 1.0).kernel == "numpy"
    with pytest.raises(OptionError, match="needs numba"):
        PeriodicHarmonic(rad, L, 0.3, 1.0, kernel="numba")
