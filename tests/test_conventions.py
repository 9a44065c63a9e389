import numpy as np
import pytest

from jaxgran.conventions import (
    dofs_per_particle,
    levi_civita,
    strain_blocks,
    strain_labels,
    strain_size,
    strain_vector_to_tensors,
    stress_labels,
    tensors_to_strain_vector,
)
from jaxgran.errors import PackingError


def test_strain_vector_layouts():
    assert strain_labels(2) == (
        "eps_xx", "eps_xy", "eps_yx", "eps_yy",
        "eps_xxx", "eps_xxy", "eps_xyy", "eps_yxx", "eps_yxy", "eps_yyy",
        "kappa_zx", "kappa_zy",
    )  # fmt: skip
    assert strain_size(2) == 12 and strain_size(3) == 36
    lab3 = strain_labels(3)
    assert lab3[:3] == ("eps_xx", "eps_xy", "eps_xz")
    assert lab3[9:15] == ("eps_xxx", "eps_xxy", "eps_xxz", "eps_xyy", "eps_xyz", "eps_xzz")
    assert lab3[27] == "kappa_xx" and lab3[-1] == "kappa_zz"
    assert strain_blocks(3)["eps2"] == slice(9, 27)
    assert dofs_per_particle(2) == 3 and dofs_per_particle(3) == 6


def test_conjugate_stress_labels():
    # the same 12 entries as Table 1 of the paper, which prints M_xz, M_yz before the T
    assert stress_labels(2) == (
        "sigma_xx", "sigma_yx", "sigma_xy", "sigma_yy",
        "T_xxx", "T_xyx", "T_yyx", "T_xxy", "T_xyy", "T_yyy",
        "M_xz", "M_yz",
    )  # fmt: skip
    from jaxgran.loads import PAPER_TABLE1_ROWS

    assert sorted(PAPER_TABLE1_ROWS) == sorted(stress_labels(2))


@pytest.mark.parametrize("d", [2, 3])
def test_strain_vector_round_trip(d):
    v = np.arange(1.0, strain_size(d) + 1)
    e2, e3, k = strain_vector_to_tensors(v, d)
    np.testing.assert_allclose(e3, np.swapaxes(e3, 1, 2))
    np.testing.assert_allclose(tensors_to_strain_vector(e2, e3, k, d), v)


def test_levi_civita():
    e = levi_civita()
    assert e[0, 1, 2] == 1 and e[1, 0, 2] == -1 and e[2, 1, 0] == -1 and e[0, 0, 1] == 0
    a, b = np.array([1.0, 2, 3]), np.array([-2.0, 0.5, 4])
    np.testing.assert_allclose(np.einsum("ijk,j,k->i", e, a, b), np.cross(a, b))


def test_bad_dimension():
    with pytest.raises(PackingError, match="dimension must be 2 or 3"):
        strain_labels(4)


def test_levi_civita_rotation():
    from jaxgran.conventions import levi_civita_2d, levi_civita_rotation

    e = levi_civita()
    np.testing.assert_array_equal(levi_civita_rotation(3), e)
    np.testing.assert_array_equal(levi_civita_rotation(2), e[:2, :2, 2:])  # e_ijz
    assert levi_civita_rotation(2).shape == (2, 2, 1)
    np.testing.assert_array_equal(levi_civita_rotation(2)[..., 0], levi_civita_2d())


# ----------------------------------------------------------------------------- float64


def _decorated():
    import jax.numpy as jnp

    from jaxgran.conventions import float64

    @float64
    def pure(x):
        return jnp.sum(x * x), {"y": 2.0 * x}

    @float64(transformable=False, use_instead="mod.pure_route")
    def edge(x):
        return np.asarray(x) + 1.0

    return pure, edge


def test_float64_concrete_call_is_float64_numpy_without_x64():
    import jax

    pure, _ = _decorated()
    x = np.array([1.0 + 3e-9, 2.0])  # 1 + 3e-9 is 1.0 in float32
    with jax.enable_x64(False):
        s, d = pure(x)
        assert not jax.config.jax_enable_x64  # the local x64 did not leak
    assert isinstance(s, np.ndarray) and s.dtype == np.float64
    assert isinstance(d["y"], np.ndarray) and d["y"].dtype == np.float64
    exact = (1.0 + 3e-9) ** 2 + 4.0
    assert abs(float(s) - exact) <= 1e-15 * exact * 4  # float32 misses by 6e-9 / 5
    # a float32 input is promoted (exactly), and the sum is then taken in float64
    s32, _ = pure(np.array([1.0, 2.0**-20], dtype=np.float32))
    # 1 + 2^-40 is exact in float64; float32 would give 1.0
    assert s32.dtype == np.float64 and float(s32) - 1.0 == 2.0**-40


def test_float64_traced_with_x64_off_is_a_transform_error():
    import jax

    from jaxgran.errors import TransformError

    pure, _ = _decorated()
    with jax.enable_x64(False):
        for transform in (jax.grad, jax.jit, jax.vmap):
            with pytest.raises(TransformError, match="pure was called under.*jax_enable_x64 off"):
                f = transform(lambda x: pure(x)[0])
                f(np.ones(2) if transform is not jax.vmap else np.ones((3, 2)))


def test_float64_traced_with_x64_on_is_plain_jax():
    import jax
    import jax.numpy as jnp

    pure, _ = _decorated()
    g = jax.jit(jax.grad(lambda x: pure(x)[0]))(jnp.array([1.0 + 3e-9, 2.0]))
    assert isinstance(g, jax.Array) and g.dtype == jnp.float64
    np.testing.assert_array_equal(np.asarray(g), [2.0 * (1.0 + 3e-9), 4.0])
    # float32 tracers are promoted: the result is float64
    s = jax.jit(lambda x: pure(x)[0])(jnp.ones(2, jnp.float32))
    assert s.dtype == jnp.float64


def test_float64_not_transformable_names_the_route():
    import jax

    from jaxgran.errors import TransformError

    _, edge = _decorated()
    np.testing.assert_array_equal(edge(np.zeros(2)), [1.0, 1.0])
    for x64 in (True, False):
        with (
            jax.enable_x64(x64),
            pytest.raises(TransformError, match="not transformable.*mod.pure_route"),
        ):
            jax.grad(lambda x: edge(x).sum())(1.0)


def test_float64_keeps_inputs_and_device_resident_containers():
    import jax

    from jaxgran import LinearContactLaw, Packing
    from jaxgran.conventions import float64, is_transformable

    p = Packing.from_arrays([[0.0, 0.0], [2.0, 0.0]], 1.0)
    law = LinearContactLaw(1.0, 0.5, 0.1)

    @float64
    def echo(packing, law):
        return packing, law, packing.branch_vector

    with jax.enable_x64(False):
        q, lw, bv = echo(p, law)
    # the same objects (identity-keyed caches of packings keep working), fields on device
    assert q is p and lw is law and isinstance(q.positions, jax.Array)
    assert isinstance(bv, np.ndarray) and bv.dtype == np.float64
    assert is_transformable(echo) and not is_transformable(_decorated()[1])


# the README's table ("JAX transformations"): the public functions on each side
TRANSFORMABLE = (
    "strain_energy energy_split strain_energy_of_strain contact_forces stress_measures "
    "stress_from_loads paper_to_conjugate conjugate_to_paper constitutive_matrix "
    "constitutive_tensors stress_vector kinematics.contact_deformation "
    "kinematics.contact_deformation_from_strain kinematics.evaluate_fields "
    "kinematics.strain_from_fields kinematics.fields_from_strain law.stiffness_tensors "
    "discrete.solve_displacements fit.fit_fields homogenize.effective_stiffness solve_discrete "
    "law.contact_stiffness law.geometric_stiffness law.force_and_couple operators.tangent "
    "operators.pair_blocks operators.constitutive_from_blocks"
).split()
NOT_TRANSFORMABLE = (
    "solve_continuum fit_polynomial_fields loads_for_stress stress_from_table "
    "calibrate.calibrate sweep.sweep_constitutive sweep.sweep_moduli sweep.sweep_discrete "
    "sweep.sweep_packings homogenize.uniform_strain_tensor "
    "homogenize.cell_constitutive_matrix homogenize.homogenize_report "
    "periodic.hexagonal_lattice periodic.random_jammed"
).split()
GEOMETRY = ("X", "branch_vector", "normals", "fabric_J", "r_ac", "r_bc", "gaps")


def _public(name: str):
    import importlib

    import jaxgran

    obj = jaxgran
    for part in name.split("."):
        obj = getattr(obj, part, None) or importlib.import_module(f"{obj.__name__}.{part}")
    return obj


def test_transformability_is_as_the_readme_says():
    from jaxgran import Packing
    from jaxgran.conventions import is_transformable

    assert [n for n in TRANSFORMABLE if not is_transformable(_public(n))] == []
    assert [n for n in NOT_TRANSFORMABLE if is_transformable(_public(n))] == []
    assert all(is_transformable(getattr(Packing, g).fget) for g in GEOMETRY)


def test_transformable_functions_under_jit_grad_vmap_match_the_concrete_call():
    # (conftest turns x64 on.) A traced packing and law: the geometry, the energy and [C]
    # under jit, vmap and grad equal the concrete float64 results.
    import jax
    import jax.numpy as jnp

    import jaxgran
    from jaxgran.packings import hexagonal_disks

    p = hexagonal_disks(3, 3)
    law = jaxgran.LinearContactLaw(1000.0, 100.0, 10.0)
    u = 1e-3 * np.asarray(p.X)
    w = 1e-4 * np.ones((p.num_particles, 1))
    W = jaxgran.strain_energy(p, law, u, w)
    C = jaxgran.constitutive_matrix(p, law)
    bv = p.branch_vector

    Wj, Cj, bvj = jax.jit(
        lambda p, law: (
            jaxgran.strain_energy(p, law, u, w),
            jaxgran.constitutive_matrix(p, law),
            p.branch_vector,
        )
    )(p, law)
    assert isinstance(Wj, jax.Array) and Wj.dtype == jnp.float64
    assert abs(float(Wj) - float(W)) <= 1e-12 * abs(float(W))
    assert np.max(np.abs(np.asarray(Cj) - C)) <= 1e-12 * np.max(np.abs(C))
    assert np.max(np.abs(np.asarray(bvj) - bv)) <= 1e-12 * np.max(np.abs(bv))
    # vmap over a scale of the motions (W quadratic) and grad in the constants (W linear)
    Wv = jax.vmap(lambda s: jaxgran.strain_energy(p, law, s * u, s * w))(jnp.array([1.0, 3.0]))
    np.testing.assert_allclose(np.asarray(Wv), [float(W), 9 * float(W)], rtol=1e-12)
    dW = jax.grad(
        lambda s: jaxgran.strain_energy(
            p, jaxgran.LinearContactLaw(1000.0 * s, 100.0 * s, 10.0 * s), u, w
        )
    )(1.0)
    assert abs(float(dW) - float(W)) <= 1e-12 * abs(float(W))


def test_float64_keeps_the_layout_of_what_it_returns():
    # dicts keep their key order (a pytree map would sort them), containers their types
    import jax.numpy as jnp

    from jaxgran.conventions import float64

    @float64
    def report(x):
        return {"kn": x[0], "ks": [x[1], (x[2],)], "G": {"z": x, "a": None}}

    out = report(jnp.array([1.0, 2.0, 3.0]))
    assert list(out) == ["kn", "ks", "G"] and list(out["G"]) == ["z", "a"]
    assert isinstance(out["ks"], list) and isinstance(out["ks"][1], tuple)
    assert out["G"]["a"] is None and isinstance(out["G"]["z"], np.ndarray)
    assert float(out["ks"][1][0]) == 3.0
