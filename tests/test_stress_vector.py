"""jaxgran.stress_vector: the one place for paper <-> conjugate stress and stress labels."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxgran import loads, measurements
from jaxgran.conventions import rotation_dim, strain_labels, strain_size, stress_labels
from jaxgran.errors import LoadError
from jaxgran.stress_vector import (
    PAPER_TABLE1_ROWS,
    conjugate_factors,
    from_conjugate,
    parse_stress_label,
    stress_label_index,
    to_conjugate,
)


def _random_parts(rng, d):
    r = rotation_dim(d)
    T = rng.normal(size=(d, d, d))
    return rng.normal(size=(d, d)), T + T.transpose(1, 0, 2), rng.normal(size=(d, r))


@pytest.mark.parametrize("d", [2, 3])
def test_the_rule_entry_by_entry(rng, d):
    # written from the strain labels alone: conj(eps_ij) = sigma_ji, conj(eps_ijk) = T_jki
    # (j != k) or T_jji / 2, conj(kappa_ij) = M_ji (2D: kappa_zx -> M_xz, column 0)
    sigma, T, M = _random_parts(rng, d)
    ax = "xyz"
    want = []
    for lab in strain_labels(d):
        idx = [ax.index(c) for c in lab.split("_")[1]]
        if lab.startswith("kappa"):
            want.append(M[idx[1], 0 if d == 2 else idx[0]])
        elif len(idx) == 2:
            want.append(sigma[idx[1], idx[0]])
        else:
            i, j, k = idx
            want.append(T[j, k, i] * (0.5 if j == k else 1.0))
    np.testing.assert_array_equal(to_conjugate(sigma, T, M), want)
    f = conjugate_factors(d)
    assert f.shape == (strain_size(d),) and set(f.tolist()) == {0.5, 1.0}


@pytest.mark.parametrize("d", [2, 3])
def test_numpy_and_jax_give_the_same_numbers(rng, d):
    sigma, T, M = _random_parts(rng, d)
    v_np = to_conjugate(sigma, T, M)
    assert isinstance(v_np, np.ndarray)
    with jax.enable_x64(True):
        v_jx = to_conjugate(*(jnp.asarray(x) for x in (sigma, T, M)))
        v_jit = jax.jit(to_conjugate)(*(jnp.asarray(x) for x in (sigma, T, M)))
        back_jx = from_conjugate(jnp.asarray(v_np), d)
    assert isinstance(v_jx, jax.Array)
    np.testing.assert_array_equal(np.asarray(v_jx), v_np)
    np.testing.assert_array_equal(np.asarray(v_jit), v_np)
    back = from_conjugate(v_np, d)
    for a, b, ref in zip(back, back_jx, (sigma, T, M), strict=True):
        np.testing.assert_array_equal(a, np.asarray(b))
        np.testing.assert_allclose(a, ref, rtol=1e-15, atol=1e-15 * np.abs(ref).max())


def test_shapes_are_checked():
    with pytest.raises(ValueError, match="shapes"):
        to_conjugate(np.zeros((2, 2)), np.zeros((2, 2, 2)), np.zeros((2, 3)))


@pytest.mark.parametrize("d", [2, 3])
def test_labels(d):
    for pos, lab in enumerate(stress_labels(d)):
        assert stress_label_index(lab, d) == pos
    assert stress_label_index("T_yxx", 2) == stress_labels(2).index("T_xyx")
    assert stress_label_index("T_xxy", d) == stress_labels(d).index("T_xxy")
    for bad in ("sigma_xz" if d == 2 else "sigma_xw", "S_xx", "T_xy", "", "sigma_xx "):
        assert stress_label_index(bad, d) is None
    assert parse_stress_label("M_xz", d) == ("M", (0, 0 if d == 2 else 2))
    assert parse_stress_label("T_xyx", d) == ("T", (0, 1, 0))
    with pytest.raises(LoadError, match="in 2D the polar stress is M_iz"):
        parse_stress_label("M_xy", 2)
    with pytest.raises(LoadError, match="cannot read"):
        parse_stress_label("sigmaxx", d)


def test_table1_rows_are_one_object():
    assert loads.PAPER_TABLE1_ROWS is PAPER_TABLE1_ROWS
    assert measurements.TABLE1_ROWS is PAPER_TABLE1_ROWS
    assert sorted(PAPER_TABLE1_ROWS) == sorted(stress_labels(2))
