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
