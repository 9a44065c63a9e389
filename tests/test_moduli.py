"""jaxgran.moduli: one tensor algebra for sweep and homogenize; closed forms."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxgran import homogenize, sweep
from jaxgran.conventions import strain_size
from jaxgran.moduli import (
    block_tensor,
    isotropic_moduli,
    isotropic_tensor,
    mandel,
    moduli,
    moduli_from_C,
    tensor_block,
    voigt,
)

NAMES = {2: ("bulk", "shear", "poisson", "young"), 3: ("bulk", "shear")}


def _random_C(rng, d):
    """A symmetric positive definite [C] (n, n) with couplings between every block."""
    n = strain_size(d)
    B = rng.normal(size=(n, n))
    return B @ B.T + n * np.eye(n)


def _iso_block(K, G, d):
    """[C]'s A block (d^2, d^2) of an isotropic medium: rows conj(eps_ij) = sigma_ji."""
    C = isotropic_tensor(K, G, d)
    A = np.zeros((d * d, d * d))
    for i, j, k, l in np.ndindex(d, d, d, d):
        A[j * d + i, k * d + l] = C[i, j, k, l]
    return A


def _rel(a, b):
    return abs(float(a) - float(b)) / max(abs(float(b)), 1e-300)


@pytest.mark.parametrize("d", [2, 3])
def test_sweep_and_homogenize_give_the_same_moduli(rng, d):
    C = _random_C(rng, d)
    dd = d * d
    A, X, Y = C[:dd, :dd], C[:dd, dd:], C[dd:, dd:]
    A_rel = A - X @ np.linalg.solve(Y, X.T)
    with jax.enable_x64(True):
        m = sweep.moduli_from_C(jnp.asarray(C), d)
    for prefix, blk in (("", A), ("relaxed_", A_rel)):
        h = homogenize.moduli(block_tensor(blk, d))  # numpy route
        for k in NAMES[d]:
            assert _rel(m[prefix + k], getattr(h, k)) < 1e-12, prefix + k


@pytest.mark.parametrize("d", [2, 3])
def test_isotropic_closed_form(d):
    K, G = 2.5, 0.8
    C = isotropic_tensor(K, G, d)
    m = moduli(C)
    assert (m.bulk, m.shear, m.zener) == pytest.approx((K, G, 1.0), rel=1e-14)
    assert m.anisotropy == pytest.approx(0.0, abs=1e-14)
    nu = (K - G) / (K + G) if d == 2 else (3 * K - 2 * G) / (2 * (3 * K + G))
    young = 4 * K * G / (K + G) if d == 2 else 9 * K * G / (3 * K + G)
    assert (m.poisson, m.young) == pytest.approx((nu, young), rel=1e-14)
    # the same medium as [C]: no coupling to the higher-order block, nothing to relax
    n = strain_size(d)
    Cm = 3.0 * np.eye(n)
    Cm[: d * d, : d * d] = _iso_block(K, G, d)
    with jax.enable_x64(True):
        s = moduli_from_C(jnp.asarray(Cm), d)
    for k in ("bulk", "relaxed_bulk"):
        assert float(s[k]) == pytest.approx(K, rel=1e-14)
    for k in ("shear", "relaxed_shear") + (("shear_xy", "shear_pure") if d == 2 else ()):
        assert float(s[k]) == pytest.approx(G, rel=1e-14)
    # Voigt: [[l + 2m, l, 0], [l, l + 2m, 0], [0, 0, m]]; Mandel eigenvalues d K and 2 G
    lam = K - 2 * G / d
    D = np.asarray(s["voigt"])
    assert D[0, 0] == pytest.approx(lam + 2 * G) and D[0, 1] == pytest.approx(lam)
    assert D[-1, -1] == pytest.approx(G) and abs(D[0, -1]) < 1e-14
    ev = np.linalg.eigvalsh(mandel(C))
    np.testing.assert_allclose(ev, sorted([d * K] + [2 * G] * (len(ev) - 1)), rtol=1e-14)


@pytest.mark.parametrize("d", [2, 3])
def test_voigt_formulas(rng, d):
    # independent: the Voigt matrix by the projector with engineering shears, then the
    # textbook Voigt averages of an anisotropic medium
    C = _random_C(rng, d)
    A = C[: d * d, : d * d]
    pairs = [(0, 0), (1, 1), (0, 1)] if d == 2 else [(0, 0), (1, 1), (2, 2), (1, 2), (0, 2), (0, 1)]
    P = np.zeros((d * d, len(pairs)))
    for v, (i, j) in enumerate(pairs):
        P[i * d + j, v] += 0.5 if i != j else 1.0
        P[j * d + i, v] += 0.5 if i != j else 0.0
    D = P.T @ (0.5 * (A + A.T)) @ P
    T = block_tensor(A, d)
    np.testing.assert_allclose(voigt(T), D, rtol=1e-13, atol=1e-13 * np.abs(D).max())
    m = isotropic_moduli(T)
    if d == 2:
        K = (D[0, 0] + D[1, 1] + 2 * D[0, 1]) / 4
        mu_pure = (D[0, 0] + D[1, 1] - 2 * D[0, 1]) / 4
        assert float(m["shear_xy"]) == pytest.approx(D[2, 2], rel=1e-13)
        assert float(m["shear_pure"]) == pytest.approx(mu_pure, rel=1e-13)
        G = 0.5 * (D[2, 2] + mu_pure)
    else:
        K = D[:3, :3].sum() / 9
        G = (np.trace(D[:3, :3]) - D[0, 1] - D[0, 2] - D[1, 2] + 3 * np.trace(D[3:, 3:])) / 15
    assert float(m["bulk"]) == pytest.approx(K, rel=1e-13)
    assert float(m["shear"]) == pytest.approx(G, rel=1e-13)


def test_numpy_and_jax_agree_and_differentiate(rng):
    d = 3
    T = block_tensor(_random_C(rng, d)[:9, :9], d)
    m_np = isotropic_moduli(T)
    with jax.enable_x64(True):
        m_jx = jax.jit(isotropic_moduli)(jnp.asarray(T))
        grad = jax.grad(lambda c: isotropic_moduli(c)["bulk"])(jnp.asarray(T))
    for k, v in m_np.items():
        assert isinstance(v, np.ndarray | np.floating)
        assert _rel(m_jx[k], v) < 1e-13, k
    # dK/dC_ijkl = delta_ij delta_kl / d^2
    I = np.eye(d)
    np.testing.assert_allclose(np.asarray(grad), np.einsum("ij,kl->ijkl", I, I) / d**2)


@pytest.mark.parametrize("d", [2, 3])
def test_block_layout(rng, d):
    # C_ijkl = A_(ji)(kl), written entry by entry in _iso_block; tensor_block inverts it
    C = rng.normal(size=(d, d, d, d))
    A = np.zeros((d * d, d * d))
    for i, j, k, l in np.ndindex(d, d, d, d):
        A[j * d + i, k * d + l] = C[i, j, k, l]
    np.testing.assert_array_equal(block_tensor(A, d), C)
    np.testing.assert_array_equal(tensor_block(C), A)


def test_float64_without_global_x64():
    # the numpy functions of homogenize these replace were float64 whatever JAX's mode
    import subprocess
    import sys
    import textwrap

    code = textwrap.dedent(
        """
        import jax, jax.numpy as jnp, numpy as np
        from jaxgran.moduli import isotropic_moduli, isotropic_tensor, mandel, symmetrize
        assert not jax.config.jax_enable_x64
        with jax.enable_x64(True):
            C = jnp.asarray(isotropic_tensor(2.0, 0.7, 3)) * (1 + 1e-12)
        for out in (mandel(C), symmetrize(C), isotropic_moduli(C)["bulk"], mandel(np.asarray(C))):
            assert out.dtype == np.float64, out.dtype
        assert abs(float(isotropic_moduli(C)["bulk"]) - 2.0 * (1 + 1e-12)) < 1e-15
        print("ok")
        """
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.strip().endswith("ok")
