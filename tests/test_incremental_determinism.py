"""load_path is deterministic: the same call gives the same result, bit for bit.

The path below (a 50-disk jittered periodic hexagonal cell consolidated in ONE increment,
then sheared biaxially) has a status iteration in its first increment (~10 Newton iterations
with contacts sliding and opening). The linear solver may answer a Newton step
by its kept factorization + GMRES or by a fresh factorization; the two agree only to
round-off, and the status iteration amplifies that into a different converged equilibrium
(on a 32-disk cell: final sigma_yy differing at 1e-4 relative, or a singular tangent; on
this one, at round-off). The choice used to be made by timing GMRES against the
factorization (``time.perf_counter``), so one process gave alternating answers. It now
counts GMRES iterations (``LinearSolver.refactor_steps``). This cell is used because it
converges whichever way each step is solved (the 32-disk consolidation depends on the
solve path: a robustness limit of the status iteration, reported).

The comparison is bitwise (``assert_array_equal``), not to a tolerance: the runs are in one
process on one machine with identical inputs, so any difference at all shows state or
timing leaking into the result, and in this chaotic regime a round-off difference never
stays at round-off. The runs use three clocks (the real one, a uniform fake one and an
erratic fake one) so that a timing-dependent decision cannot pass by luck on a quiet
machine. Nothing is compared against stored numbers (those would depend on the CPU).
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from jaxgran.incremental import FrictionalLaw, biaxial, isotropic, load_path
from jaxgran.periodic_generators import jittered_hexagonal


def _run():
    cell = jittered_hexagonal(5, 5, jitter=0.02, seed=1)
    law = FrictionalLaw(kn=1.0, ks=0.5, G=0.01, mu=0.3)
    path = [isotropic(0.01, steps=1), biaxial(-0.008, -0.01, steps=8)]
    return load_path(cell, law, path, tangent_steps=())


def _fake_clock(step):
    now = [0.0]

    def perf_counter():
        now[0] += step()
        return now[0]

    return perf_counter


@pytest.fixture(scope="module")
def runs():
    out = [_run()]
    rng = np.random.default_rng(3)
    clocks = [_fake_clock(lambda: 1e-3), _fake_clock(lambda: float(rng.exponential(1.0)))]
    with pytest.MonkeyPatch.context() as mp:
        for clock in clocks:
            mp.setattr(time, "perf_counter", clock)
            out.append(_run())
    return out


def test_the_path_exercises_status_iterations(runs):
    r = runs[0]
    it = np.asarray(r.series["iterations"])
    # the consolidation increment needs many Newton iterations and the shear makes slip
    assert it[1] >= 5
    assert np.max(r.sliding_fraction) > 0.0
    # converged: every increment balances to the Newton tolerance's order
    assert np.max(np.asarray(r.balance)[1:]) < 1e-6


@pytest.mark.parametrize("i", [1, 2])
def test_same_call_same_result(runs, i):
    a, b = runs[0], runs[i]
    np.testing.assert_array_equal(a.series["iterations"], b.series["iterations"])
    np.testing.assert_array_equal(a.sliding_fraction, b.sliding_fraction)
    np.testing.assert_array_equal(a.sigma, b.sigma)
    np.testing.assert_array_equal(np.asarray(a.final_state.f), np.asarray(b.final_state.f))
