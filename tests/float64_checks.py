"""Checks of float64 at jaxgran's public face, run by ``tests/test_float64.py`` in a fresh
process WITHOUT JAX's 64-bit mode (the suite's ``conftest.py`` turns it on globally, which
would hide a float32 computation). Prints one JSON object and nothing else on stdout.

For each public name the check records the types and dtypes of every array it returned
(``leaves``) and ``err``: the error of a quantity that float32 gets wrong, relative to what
it judges. Most use a relative perturbation ``H = 3e-9`` of an input, below float32's
resolution (half an ulp of 1 is 6e-8): for a function linear in that input,
``f(x (1 + H)) - f(x) = H f(x)``; in float32 the two inputs round to the same number and the
difference is 0 (``err = 1``), in float64 ``err`` is round-off over ``H`` (~1e-7 x the
condition number).
"""

from __future__ import annotations

import dataclasses
import json
import sys
import traceback
import warnings

import jax
import numpy as np

H = 3e-9
report: dict = {"x64_before_import": bool(jax.config.jax_enable_x64)}

import jaxgran  # noqa: E402
from jaxgran import LinearContactLaw, Packing  # noqa: E402
from jaxgran.errors import TransformError  # noqa: E402

report["x64_after_import"] = bool(jax.config.jax_enable_x64)


def leaves(obj, seen=None) -> list[str]:
    """``"type:dtype"`` of every floating array inside ``obj`` (pytrees, dataclasses,
    dicts), skipping the device-resident inputs (packing, law) the results carry."""
    out: list[str] = []
    if isinstance(obj, Packing | LinearContactLaw | jaxgran.periodic.PeriodicPacking):
        return out
    if isinstance(obj, jax.Array | np.ndarray | np.generic):
        if np.issubdtype(obj.dtype, np.floating):
            out.append(
                f"{'numpy' if isinstance(obj, np.ndarray | np.generic) else 'jax'}:{obj.dtype}"
            )
        return out
    if isinstance(obj, dict):
        for v in obj.values():
            out += leaves(v)
    elif isinstance(obj, list | tuple):
        for v in obj:
            out += leaves(v)
    elif dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        for f in dataclasses.fields(obj):
            out += leaves(getattr(obj, f.name))
    elif type(obj).__module__.startswith("jaxgran") and hasattr(obj, "__dict__"):
        for v in vars(obj).values():
            out += leaves(v)
    return out


def rel(a, b) -> float:
    """max |a - b| / max |b| in float64 NumPy."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


def linear(f0, f1) -> float:
    """Error of ``f1 - f0 = H f0`` relative to ``H |f0|`` (f linear in the perturbed input)."""
    f0, f1 = np.asarray(f0, np.float64), np.asarray(f1, np.float64)
    return float(np.max(np.abs((f1 - f0) - H * f0)) / (H * np.max(np.abs(f0))))


def scaled(law: LinearContactLaw, s: float) -> LinearContactLaw:
    return LinearContactLaw(law.kn * s, law.ks * s, law.G * s)


# ---------------------------------------------------------------------------- set-up

tri = Packing.from_arrays([[0.0, 0.0], [2.0, 0.0], [1.0, 1.7]], 1.0, gap_tolerance=0.1)
law = LinearContactLaw(1000.0, 100.0, 10.0)
u0 = np.array([[0.0, 0.0], [1e-3, 2e-4], [-3e-4, 5e-4]])
w0 = np.array([[1e-4], [-2e-4], [3e-4]])
F0 = np.array([[0.0, 0.0], [1e-3, 0.0], [0.0, 2e-3]])
two = Packing.from_arrays([[0.0, 0.0], [2.0, 0.0]], 1.0, volume=1.0)
f_issue = np.array([[1.0 + 1e-9, 0.0]])  # the issue's example: sigma_xx = 2 + 2e-9
hexp = jaxgran.packings.hexagonal_disks(4, 4)
eps0 = np.linspace(-1.0, 1.0, 12) * 1e-3


def check_packing():
    p = Packing.from_arrays([[0.0, 0.0], [2.0 * (1 + H), 0.0]], 1.0, gap_tolerance=1e-6)
    bv = p.branch_vector
    err = abs(float(bv[0, 0]) - 2.0 - 2 * H) / (2 * H)
    return [bv, p.normals, p.fabric_J, p.r_ac, p.X, p.gaps], err, [p.positions, p.contact_points]


def check_law():
    K, G = jaxgran.law.stiffness_tensors(scaled(law, 1 + H), np.array([[1.0, 0.0]]))
    return [K, G], linear(np.array([1000.0, 10.0]), np.array([K[0, 0, 0], G[0, 0, 0]]))


def check_strain_energy():
    a = jaxgran.strain_energy(tri, law, u0, w0)
    b = jaxgran.strain_energy(tri, scaled(law, 1 + H), u0, w0)
    return [a, b], linear(a, b)


def check_energy_split():
    a = jaxgran.energy_split(tri, law, u0, w0)
    b = jaxgran.energy_split(tri, scaled(law, 1 + H), u0, w0)
    return [a, b], linear(a, b)


def check_strain_energy_of_strain():
    a = jaxgran.strain_energy_of_strain(tri, law, eps0)
    b = jaxgran.strain_energy_of_strain(tri, scaled(law, 1 + H), eps0)
    return [a, b], linear(a, b)


def check_contact_forces():
    a = jaxgran.contact_forces(tri, law, u0, w0)
    b = jaxgran.contact_forces(tri, law, u0 * (1 + H), w0 * (1 + H))
    return [a, b], max(linear(a[0], b[0]), linear(a[1], b[1]))


def check_stress_measures():
    sm = jaxgran.stress_measures(two, f_issue, np.zeros((1, 1)))
    return [sm], abs(float(sm.sigma[0, 0] - 2) - 2e-9) / 2e-9


def check_stress_from_loads():
    F = np.concatenate([-f_issue, f_issue])
    sm = jaxgran.stress_from_loads(two, F, np.zeros((2, 1)))
    return [sm], abs(float(sm.sigma[0, 0] - 2) - 2e-9) / 2e-9


def _sm(s: float):
    sig = np.array([[1.0, 0.5], [0.25, -2.0]]) * s
    T = np.arange(1.0, 9.0).reshape(2, 2, 2) * s
    T = 0.5 * (T + T.transpose(1, 0, 2))
    return jaxgran.StressMeasures(sigma=sig, T=T, M=np.array([[3.0], [-1.0]]) * s)


def check_paper_to_conjugate():
    a, b = jaxgran.paper_to_conjugate(_sm(1.0)), jaxgran.paper_to_conjugate(_sm(1 + H))
    return [a, b], linear(a, b)


def check_conjugate_to_paper():
    v = np.linspace(1.0, 2.0, 12)
    a, b = jaxgran.conjugate_to_paper(v, 2), jaxgran.conjugate_to_paper(v * (1 + H), 2)
    return [a, b], max(linear(a.sigma, b.sigma), linear(a.T, b.T), linear(a.M, b.M))


def check_solve_discrete():
    a = jaxgran.solve_discrete(tri, law, forces=F0, fixed=[0])
    b = jaxgran.solve_discrete(tri, law, forces=F0 * (1 + H), fixed=[0])
    sa, sb = a.stress_measures(), b.stress_from_loads()
    return [a, b, sa, sb], max(linear(a.q, b.q), linear(sa.sigma, sb.sigma))


def check_constitutive_matrix():
    a = jaxgran.constitutive_matrix(tri, law)
    b = jaxgran.constitutive_matrix(tri, scaled(law, 1 + H))
    return [a, b], linear(a, b)


def check_constitutive_tensors():
    a = jaxgran.constitutive_tensors(tri, law)
    b = jaxgran.constitutive_tensors(tri, scaled(law, 1 + H))
    return [a, b], max(linear(getattr(a, k), getattr(b, k)) for k in "ABCEFH")


def check_stress_vector():
    a = jaxgran.stress_vector(tri, law, eps0)
    b = jaxgran.stress_vector(tri, law, eps0 * (1 + H))
    return [a, b], linear(a, b)


def check_solve_continuum():
    s0 = np.linspace(1.0, 2.0, 12)
    # three contacts leave [C] singular: the least-norm strains, linear in the stress too
    a = jaxgran.solve_continuum(tri, law, s0, allow_singular=True)
    b = jaxgran.solve_continuum(tri, law, s0 * (1 + H), allow_singular=True)
    return [a, b], max(linear(a.strain, b.strain), linear(a.u, b.u))


def check_fit_polynomial_fields():
    X = np.asarray(hexp.X)
    u = np.stack([1e-3 * X[:, 0] + 2e-4 * X[:, 1] ** 2, -5e-4 * X[:, 1]], 1)
    w = 1e-4 * X[:, :1]
    a = jaxgran.fit_polynomial_fields(hexp, u, w)
    b = jaxgran.fit_polynomial_fields(hexp, u * (1 + H), w * (1 + H))
    return [a, b], max(linear(a.strain, b.strain), linear(a.u_fit, b.u_fit))


def check_loads_for_stress():
    sig = np.array([[-1.0, 0.2], [0.2, -0.5]])
    zT, zM = np.zeros((2, 2, 2)), np.zeros((2, 1))
    a = jaxgran.loads_for_stress(hexp, jaxgran.StressMeasures(sigma=sig, T=zT, M=zM))
    b = jaxgran.loads_for_stress(hexp, jaxgran.StressMeasures(sigma=sig * (1 + H), T=zT, M=zM))
    return [a, b], linear(a.forces, b.forces)


def check_stress_from_table():
    v = np.linspace(1.0, 2.0, 12)
    a, b = jaxgran.stress_from_table(v), jaxgran.stress_from_table(v * (1 + H))
    return [a, b], max(linear(a.sigma, b.sigma), linear(a.T, b.T), linear(a.M, b.M))


def check_boundary_particles():
    # the 4 x 4 lattice: its 12 outer particles; a float32 hull would not change this, so the
    # value checked is the integer set (the dtype check is that of an index array)
    b = jaxgran.boundary_particles(hexp)
    X = np.asarray(hexp.positions)
    outer = {
        i
        for i in range(len(X))
        if np.isclose(X[i, 1], X[:, 1].min()) or np.isclose(X[i, 1], X[:, 1].max())
    }
    ok = outer <= set(np.asarray(b).tolist()) and np.issubdtype(np.asarray(b).dtype, np.integer)
    return [], 0.0 if ok else 1.0


def check_random_disks():
    gen = jaxgran.packings.random_disks(30, 0.25, target_coordination=4.0, seed=0)
    p = gen.packing
    pos, rad, con = (np.asarray(x) for x in (p.positions, p.radii, p.contacts))
    gaps_np = np.linalg.norm(pos[con[:, 1]] - pos[con[:, 0]], axis=1) - rad[con].sum(1)
    # scale: the coordinates, which float32 rounds at ~6e-8 of their size
    scale = float(np.abs(pos).max())
    return [p.gaps], float(np.max(np.abs(p.gaps - gaps_np))) / (1e-9 * scale), [p.positions]


def check_lattices():
    p = jaxgran.packings.hexagonal_disks(2, 2, radius=1.0)
    bv = p.branch_vector  # contacts between rows have |l_y| = sqrt(3) r
    row = float(np.abs(np.asarray(bv)[:, 1]).max())
    return [bv], abs(row - np.sqrt(3.0)) / (np.sqrt(3.0) * 1e-9), [p.positions]


def check_io():
    import tempfile
    from pathlib import Path

    p = Packing.from_arrays([[0.0, 0.0], [2.0 * (1 + H), 0.0]], 1.0, gap_tolerance=1e-6)
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "p.npz"
        jaxgran.io.save_packing(p, path)
        q = jaxgran.io.load_packing(path)
    err = abs(float(q.branch_vector[0, 0]) - 2.0 - 2 * H) / (2 * H)
    return [q.branch_vector], err, [q.positions]


def check_sweep():
    s = np.array([1.0, 1.0 + H])
    laws = LinearContactLaw(1000.0 * s, 100.0 * s, 10.0 * s)  # [C] is linear in the constants
    out = jaxgran.sweep.sweep_constitutive(tri, laws, shard=False)
    C = np.asarray(out)
    return [out], linear(C[0], C[1])


def check_periodic():
    # the primitive cell [[a, 0], [a/2, a sqrt(3)/2]]: V = a^2 sqrt(3)/2, a branch vector
    # to a neighbour's image has y-component a sqrt(3)/2 (float32 rounds both at 1.6e-8)
    cell = jaxgran.periodic.hexagonal_lattice(1, 1, radius=0.5, primitive=True)
    V, bv = float(cell.volume), np.asarray(cell.branch_vector)
    exact = np.sqrt(3.0) / 2
    err = max(abs(V - exact), abs(float(np.abs(bv[:, 1]).max()) - exact)) / (1e-9 * exact)
    return [cell.branch_vector, cell.volume, cell.normals], err, [cell.positions]


def check_homogenize():
    cell = jaxgran.periodic.hexagonal_lattice(1, 1)
    a = jaxgran.homogenize.effective_stiffness(cell, law)
    b = jaxgran.homogenize.effective_stiffness(cell, scaled(law, 1 + H))
    return [a, b], linear(a.C, b.C)


def check_calibrate():
    # noise-free stress-strain data of kn = 1000 (1 + H), which float32 cannot hold: its
    # nearest value, 1000, is off by H kn (err 1); float64 recovers kn to round-off
    kn = 1000.0 * (1 + H)
    strains = [np.eye(12)[i] * 1e-3 for i in (0, 3, 1, 10)]
    cases = jaxgran.calibrate.synthetic_cases(tri, law.replace(kn=kn), strains=strains)
    res = jaxgran.calibrate.calibrate(tri, cases, params=("kn",), fixed={"ks": 100.0, "G": 10.0})
    return [res], abs(float(res.law.kn) - kn) / (H * kn)


def check_contact_law():
    """A law written as an energy (the ContactLaw interface), prestressed: S_c and Kg."""
    force = -np.asarray(tri.normals)

    def S(s):
        return jaxgran.operators.tangent(jaxgran.Prestressed(scaled(law, s), force * s), tri)

    (S0, K0), (S1, K1) = S(1.0), S(1 + H)
    return [S0, K0], max(linear(S0, S1), linear(K0, K1))


def check_laws():
    """A DEM tangent law (Hertz-Mindlin): [C] is linear in E* at a fixed state."""
    pk = jaxgran.Packing.from_arrays([[0.0, 0.0], [1.98, 0.0], [1.0, 1.7]], 1.0)
    a = jaxgran.constitutive_matrix(pk, jaxgran.laws.HertzMindlin.from_materials(pk, 1e6, 0.0))
    b = jaxgran.constitutive_matrix(
        pk, jaxgran.laws.HertzMindlin.from_materials(pk, 1e6 * (1 + H), 0.0)
    )
    return [a, b], linear(a, b)


CHECKS = {
    name[len("check_") :]: fn for name, fn in dict(globals()).items() if name.startswith("check_")
}


def transform_checks() -> dict:
    """What jit/grad/vmap meet with x64 off, and the route that works (x64 on)."""
    out: dict = {}

    def outcome(fn):
        try:
            val = fn()
        except TransformError as exc:
            return {"error": "TransformError", "message": str(exc)}
        except Exception as exc:  # noqa: BLE001 - recorded for the test to judge
            return {"error": type(exc).__name__, "message": str(exc)[:500]}
        return {"value": np.asarray(val, np.float64).tolist(), "dtype": str(np.asarray(val).dtype)}

    def W(s):
        return jaxgran.strain_energy(tri, LinearContactLaw(1000.0 * s, 100.0 * s, 10.0 * s), u0, w0)

    out["grad_energy_x64_off"] = outcome(lambda: jax.grad(W)(1.0))
    out["jit_closure_x64_off"] = outcome(lambda: jax.jit(lambda s: s * W(1.0))(2.0))
    out["vmap_energy_x64_off"] = outcome(
        lambda: jax.vmap(lambda u: jaxgran.strain_energy(tri, law, u, w0))(np.stack([u0, u0]))
    )
    out["grad_C_x64_off"] = outcome(
        lambda: jax.grad(
            lambda kn: jaxgran.constitutive_matrix(tri, LinearContactLaw(kn, 100.0, 10.0))[0, 0]
        )(1000.0)
    )
    out["solve_discrete_traced_x64_off"] = outcome(
        lambda: jax.grad(
            lambda s: jaxgran.solve_discrete(tri, law, forces=s * F0, fixed=[0]).u[1, 0]
        )(1.0)
    )
    out["energy_value"] = float(jaxgran.strain_energy(tri, law, u0, w0))
    out["C00"] = float(jaxgran.constitutive_matrix(tri, law)[0, 0])
    out["u10"] = float(jaxgran.solve_discrete(tri, law, forces=F0, fixed=[0]).u[1, 0])
    with jax.enable_x64(True):
        # W is linear in the constants: dW/ds at s = 1 is W; C likewise in kn
        out["grad_energy_x64_on"] = outcome(lambda: jax.grad(W)(1.0))
        out["jit_energy_x64_on"] = outcome(lambda: jax.jit(W)(1.0 + H) - jax.jit(W)(1.0))
        out["vmap_energy_x64_on"] = outcome(
            lambda: jax.vmap(lambda s: jaxgran.strain_energy(tri, law, s * u0, s * w0))(
                np.array([1.0, 2.0])
            )
        )
        out["grad_C_x64_on"] = outcome(
            lambda: jax.grad(lambda s: jaxgran.constitutive_matrix(tri, scaled(law, s))[0, 0])(1.0)
        )
        out["solve_discrete_traced_x64_on"] = outcome(
            lambda: jax.grad(
                lambda s: jaxgran.solve_discrete(tri, law, forces=s * F0, fixed=[0]).u[1, 0]
            )(1.0)
        )
    return out


def main() -> None:
    results = {}
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for name, fn in CHECKS.items():
            try:
                out = fn()
                fields = out[2] if len(out) > 2 else []
                results[name] = {
                    "leaves": leaves(out[0]),
                    "fields": [f"{type(x).__name__}:{x.dtype}" for x in fields],
                    "err": float(out[1]),
                }
            except Exception:  # noqa: BLE001 - reported to the test, which fails on it
                results[name] = {"exception": traceback.format_exc()[-3000:]}
        report["x64_after_calls"] = bool(jax.config.jax_enable_x64)
        report["transforms"] = transform_checks()
    report["checks"] = results
    report["truncation_warnings"] = sorted(
        {f"{w.filename}:{w.lineno}: {w.message}" for w in caught if "truncated" in str(w.message)}
    )
    report["x64_at_end"] = bool(jax.config.jax_enable_x64)
    json.dump(report, sys.stdout)


if __name__ == "__main__":
    main()
