"""jaxgran's quasi-static triaxial path against YADE on the same packing (issue 13,
optional: skipped, with its reason, when ``yade`` is not on PATH; ``apt-get install yade``).

The small case of ``benchmarks/yade_biaxial.py``: YADE compacts 64 spheres in a periodic
cell to p = 100 kPa without friction and writes the state; jaxgran reads it; both then
compress along z to -0.5 % at lateral stress -p with mu = 0.5, YADE by damped dynamics at
inertial number ~2e-4, jaxgran in 10 increments. YADE runs single-threaded from a seeded
cloud: the run is deterministic; the tolerances below are what the physics allows, not
what one run showed (it showed ~1e-12, 5e-6, 0.5 %, 1.3 %, 1 %).

* the initial stresses agree to 1e-8 p: one state, the same contact forces and branch
  vectors summed (eqn 45 / YADE's Love-Weber getStress), through a text file written with
  repr (exact);
* the lateral stresses are held within 1e-3 p by both (YADE's servo at relStressTol 1e-4
  plus its dynamic lag; jaxgran's stress control is exact but starts from YADE's state,
  which YADE left within its 1e-4);
* the secant modulus at 0.05 % axial strain agrees within 3 %: the geometric terms jaxgran
  leaves out are O(strain) = 5e-4 relative there; the rest is YADE's dynamics (the stress
  of a damped cell at a finite strain rate lags and fluctuates by O(inertial number) plus
  its unbalanced force ~1e-4);
* the deviator curve agrees within 6 % of its largest value to 0.5 %: besides the
  O(strain) geometry, YADE rotates shear forces with the contact frame, rearranges and
  makes contacts beyond the candidates exported (pairs within 0.05 radii);
* the volumetric strain within 6 % of the axial strain (the same reasons);
* jaxgran's energy balance closes to 10x its Newton tolerance (1e-6 of the load scale,
  the benchmark's: far below YADE's unbalanced force) and YADE's export is in equilibrium (median
  relative unbalance below 1e-2: YADE stopped at an unbalanced force of 1e-4).
"""

import shutil
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))

if shutil.which("yade") is None:
    pytest.skip(
        "yade not installed (apt-get install yade): the YADE comparison is optional",
        allow_module_level=True,
    )

import yade_biaxial  # noqa: E402


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    return yade_biaxial.run("small", folder=tmp_path_factory.mktemp("yade"), repeats=1)


def test_same_initial_state_and_lateral_stress(report):
    c = report["comparison"]
    assert c["initial_stress_difference"] < 1e-8
    assert c["lateral_stress_error_jaxgran"] < 1e-3
    assert c["lateral_stress_error_yade"] < 1e-3
    assert abs(c["strain_end_yade"] - report["parameters"]["strain"]) < 1e-3 * abs(
        report["parameters"]["strain"]
    )
    j = report["jaxgran"]
    # the energy balance closes up to the force Newton leaves (tolerance newton_tol = 1e-6)
    assert j["balance_max"] < 10 * report["parameters"]["newton_tol"]
    assert j["equilibrium_residual_median"] < 1e-2


def test_stress_strain_curves_agree(report):
    c = report["comparison"]
    p = report["parameters"]["p"]
    # the cell stiffens: q rises by a fair fraction of p over the path in both codes
    assert c["q_end_yade"] > 0.3 * p and c["q_end_jaxgran"] > 0.3 * p
    assert c["secant_small_relative_difference"] < 0.03
    assert c["q_curve_max_difference_over_q_max"] < 0.06
    assert c["volumetric_max_difference_over_axial_strain"] < 0.06
