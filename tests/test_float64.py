"""Every public name computes and returns float64 WITHOUT JAX's 64-bit mode, importing or
calling jaxgran leaves that mode off, and jit/grad/vmap meet a clear rule.

``conftest.py`` turns x64 on for the whole suite, which hid float32 computations in the
public stress and energy functions. These checks therefore run in one fresh subprocess with
x64 off (``tests/float64_checks.py``, which prints JSON); each test below judges one part of
its report. A check's ``err`` is the error of a quantity float32 gets wrong, relative to the
quantity it judges: 1 (or more) in float32, round-off over a 3e-9 perturbation (< 1e-6) in
float64; the bound 1e-4 sits between the two by orders of magnitude on any CPU.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).with_name("float64_checks.py")
ERR_BOUND = 1e-4

# every public name of README's table and jaxgran.__all__ -> the check that covers it
CHECKED = {
    "Packing": "packing",
    "LinearContactLaw": "law",
    "strain_energy": "strain_energy",
    "energy_split": "energy_split",
    "strain_energy_of_strain": "strain_energy_of_strain",
    "contact_forces": "contact_forces",
    "stress_measures": "stress_measures",
    "stress_from_loads": "stress_from_loads",
    "StressMeasures": "paper_to_conjugate",
    "paper_to_conjugate": "paper_to_conjugate",
    "conjugate_to_paper": "conjugate_to_paper",
    "solve_discrete": "solve_discrete",
    "DiscreteSolution": "solve_discrete",
    "SolveStats": "solve_discrete",
    "constitutive_matrix": "constitutive_matrix",
    "constitutive_tensors": "constitutive_tensors",
    "ConstitutiveTensors": "constitutive_tensors",
    "stress_vector": "stress_vector",
    "solve_continuum": "solve_continuum",
    "ContinuumSolution": "solve_continuum",
    "fit_polynomial_fields": "fit_polynomial_fields",
    "FitResult": "fit_polynomial_fields",
    "loads_for_stress": "loads_for_stress",
    "Loads": "loads_for_stress",
    "stress_from_table": "stress_from_table",
    "boundary_particles": "boundary_particles",
    "packings": "random_disks",
    "packings.random_disks": "random_disks",
    "packings.lattices": "lattices",
    "io": "io",
    "sweep": "sweep",
    "periodic": "periodic",
    "homogenize": "homogenize",
    "calibrate": "calibrate",
    "ContactLaw": "contact_law",
    "Prestressed": "contact_law",
    "operators": "contact_law",
    "laws": "laws",
}
# names that compute no arrays of their own
NOT_ARRAYS = {"conventions", "errors"}


@pytest.fixture(scope="module")
def report() -> dict:
    env = {k: v for k, v in os.environ.items() if k != "JAX_ENABLE_X64"}
    env["PYTHONPATH"] = os.pathsep.join(
        [str(SCRIPT.parent.parent), *filter(None, [env.get("PYTHONPATH")])]
    )
    out = subprocess.run(
        [sys.executable, str(SCRIPT)], capture_output=True, text=True, timeout=600, env=env
    )
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout)


def test_every_public_name_is_checked():
    import jaxgran

    assert set(jaxgran.__all__) - NOT_ARRAYS <= set(CHECKED), sorted(
        set(jaxgran.__all__) - NOT_ARRAYS - set(CHECKED)
    )


def test_x64_stays_off(report):
    # importing jaxgran and calling every public function leaves the global config alone
    assert report["x64_before_import"] is False
    assert report["x64_after_import"] is False
    assert report["x64_after_calls"] is False
    assert report["x64_at_end"] is False


def test_no_float64_truncation_warnings(report):
    assert report["truncation_warnings"] == []


@pytest.mark.parametrize("check", sorted(set(CHECKED.values())))
def test_public_name_is_float64(report, check):
    res = report["checks"][check]
    assert "exception" not in res, res.get("exception")
    # what jaxgran returns outside a transformation: NumPy float64 arrays
    assert set(res["leaves"]) <= {"numpy:float64"}, res["leaves"]
    # the fields of the device-resident containers: float64 JAX arrays
    assert all(f.endswith(":float64") for f in res["fields"]), res["fields"]
    # a value float32 gets wrong (err >= 1 in float32)
    assert res["err"] <= ERR_BOUND, res["err"]


def test_issue_example_sigma_xx(report):
    # two disks, f = (1 + 1e-9, 0), V = 1: sigma_xx - 2 = 2e-9 (float32 gives 0.0)
    for name in ("stress_measures", "stress_from_loads"):
        assert report["checks"][name]["err"] <= ERR_BOUND


@pytest.mark.parametrize(
    "case, function",
    [
        ("grad_energy_x64_off", "strain_energy"),
        ("jit_closure_x64_off", "strain_energy"),
        ("vmap_energy_x64_off", "strain_energy"),
        ("grad_C_x64_off", "constitutive_matrix"),
    ],
)
def test_transform_with_x64_off_is_a_clear_error(report, case, function):
    # float64 is impossible inside a float32 trace: a TransformError naming the function and
    # the two routes that enable x64 (not a float32 result, nor "pad operand ... dtype")
    res = report["transforms"][case]
    assert res.get("error") == "TransformError", res
    msg = res["message"]
    assert function in msg and "jax_enable_x64" in msg and "jax.enable_x64(True)" in msg


def test_solve_discrete_is_transformable_with_x64_on(report):
    # solve_discrete is differentiable (issue 11): with x64 off the trace would be float32, so
    # it refuses with the x64 message; with x64 on, d u / d s of the loads s F0 is u (linear)
    off = report["transforms"]["solve_discrete_traced_x64_off"]
    assert off.get("error") == "TransformError", off
    assert "jax_enable_x64" in off["message"] and "jax.enable_x64(True)" in off["message"]
    on = report["transforms"]["solve_discrete_traced_x64_on"]
    assert on.get("dtype") == "float64", on
    u10 = report["transforms"]["u10"]
    assert abs(on["value"] - u10) <= 1e-10 * abs(u10)


def test_transforms_with_x64_on_are_float64(report):
    t = report["transforms"]
    W, C00 = t["energy_value"], t["C00"]
    # W and [C] are linear in the spring constants: d/ds of W(s law) and C(s law) at s = 1
    g = t["grad_energy_x64_on"]
    assert g["dtype"] == "float64" and abs(g["value"] - W) <= 1e-12 * abs(W)
    gc = t["grad_C_x64_on"]
    assert gc["dtype"] == "float64" and abs(gc["value"] - C00) <= 1e-12 * abs(C00)
    # jit: W((1 + 3e-9) law) - W(law) = 3e-9 W, which float32 would give as 0
    j = t["jit_energy_x64_on"]
    assert j["dtype"] == "float64" and abs(j["value"] - 3e-9 * W) <= ERR_BOUND * 3e-9 * W
    # vmap over a scale s of (u, omega): W is quadratic, W(2) = 4 W(1)
    v = t["vmap_energy_x64_on"]
    assert v["dtype"] == "float64"
    assert abs(v["value"][0] - W) <= 1e-12 * W and abs(v["value"][1] - 4 * W) <= 1e-12 * W
