import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxgran.errors import ContactLawError
from jaxgran.law import LinearContactLaw, local_frame, stiffness_tensors


def test_2d_tensors_by_hand():
    n = jnp.array([[1.0, 0.0], [0.6, 0.8]])
    K, G = stiffness_tensors(LinearContactLaw(1000.0, 100.0, 7.0), n)
    np.testing.assert_allclose(K[0], [[1000.0, 0.0], [0.0, 100.0]])
    s = np.array([-0.8, 0.6])
    np.testing.assert_allclose(K[1], 1000 * np.outer(n[1], n[1]) + 100 * np.outer(s, s))
    np.testing.assert_allclose(G[:, 0, 0], [7.0, 7.0])


def test_3d_frame_is_orthonormal_and_tensors_spectral(rng):
    n = rng.normal(size=(50, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    s, t = local_frame(jnp.asarray(n))
    frame = np.stack([n, np.asarray(s), np.asarray(t)], 1)
    np.testing.assert_allclose(
        frame @ frame.transpose(0, 2, 1),
        np.broadcast_to(np.eye(3), (50, 3, 3)),
        atol=1e-12 * 1.0,  # of I
    )
    np.testing.assert_allclose(np.linalg.det(frame), 1.0, rtol=1e-12, atol=0)  # right-handed
    law = LinearContactLaw(10.0, 3.0, 2.0, kt=1.0, Gn=0.5, Gs=0.25)
    K, G = stiffness_tensors(law, jnp.asarray(n))
    np.testing.assert_allclose(np.einsum("ci,cij,cj->c", n, K, n), 10.0)
    np.testing.assert_allclose(np.einsum("ci,cij,cj->c", t, K, t), 1.0)
    np.testing.assert_allclose(np.einsum("ci,cij,cj->c", s, G, s), 0.25)
    np.testing.assert_allclose(np.einsum("ci,cij,cj->c", t, G, t), 2.0)


def test_per_contact_constants_and_pytree():
    law = LinearContactLaw(jnp.array([1.0, 2.0]), 0.5, 0.1)
    leaves = jax.tree_util.tree_leaves(law)
    assert len(leaves) == 6
    K, _ = stiffness_tensors(law, jnp.array([[1.0, 0.0], [0.0, 1.0]]))
    np.testing.assert_allclose([K[0, 0, 0], K[1, 1, 1]], [1.0, 2.0])
    # differentiable in the constants
    g = jax.grad(
        lambda kn: stiffness_tensors(law.replace(kn=kn), jnp.array([[1.0, 0.0]]))[0].sum()
    )(3.0)
    assert float(g) == pytest.approx(1.0)
    with pytest.raises(ContactLawError, match="shape"):
        law.check_size(3)


def test_bad_constants():
    with pytest.raises(ContactLawError, match="kn is negative"):
        LinearContactLaw(-1.0, 1.0, 1.0)
    with pytest.raises(ContactLawError, match="NaN"):
        LinearContactLaw(1.0, np.array([1.0, np.nan]), 1.0)
    law = LinearContactLaw(1.0, -0.2, 0.0, allow_negative=True)
    assert float(law.ks) == -0.2


def test_a_law_without_an_energy_is_refused_when_its_class_is_made():
    import pytest

    from jaxgran.errors import ContactLawError
    from jaxgran.law import ContactLaw

    with pytest.raises(ContactLawError, match="must define energy"):

        class NoEnergy(ContactLaw):
            kn: float = 1.0
