"""Independent checks of [C] and of the homogenized tensor: frame invariance (a rotated
packing gives the rotated tensor), the 3D-planar -> 2D reduction (spheres in one plane give
the disks' in-plane block), and the gradient of [C] with respect to the positions against
central finite differences."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxgran.continuum import constitutive_matrix
from jaxgran.conventions import strain_labels
from jaxgran.homogenize import effective_stiffness
from jaxgran.law import LinearContactLaw
from jaxgran.packing import Packing
from jaxgran.periodic import PeriodicPacking, jittered_hexagonal

AX = "xyz"


def rotation(d: int, seed: int) -> np.ndarray:
    """A random proper rotation."""
    rng = np.random.default_rng(seed)
    if d == 2:
        a = rng.uniform(0, 2 * np.pi)
        return np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    Q, R = np.linalg.qr(rng.normal(size=(3, 3)))
    Q = Q * np.sign(np.diag(R))
    return Q if np.linalg.det(Q) > 0 else -Q


def strain_transform(Q: np.ndarray) -> np.ndarray:
    """T with {eps'} = T {eps}: the strain vector of the rotated fields, built from the
    labels (eps_ij a second-order tensor, eps_ijk third-order and symmetric in jk, stored
    for j <= k; kappa_ij = omega_i,j a second-order tensor, its i = z in 2D, unrotated)."""
    d = Q.shape[0]
    labels = strain_labels(d)
    n = len(labels)
    T = np.zeros((n, n))
    for col in range(n):
        e = np.zeros(n)
        e[col] = 1.0
        e2, e3, kap = np.zeros((d, d)), np.zeros((d, d, d)), np.zeros((3, d))
        for v, lab in zip(e, labels, strict=True):
            idx = [AX.index(c) for c in lab.split("_")[1]]
            if lab.startswith("kappa"):
                kap[idx[0], idx[1]] = v
            elif len(idx) == 2:
                e2[idx[0], idx[1]] = v
            else:
                i, j, k = idx
                e3[i, j, k] = e3[i, k, j] = v
        e2 = Q @ e2 @ Q.T
        e3 = np.einsum("ia,jb,kc,abc->ijk", Q, Q, Q, e3)
        Qr = np.eye(3)  # the rotation index: z in 2D (unchanged), all three in 3D
        Qr[:d, :d] = Q if d == 3 else np.eye(d)
        kap = (Qr @ kap) @ Q.T if d == 3 else kap @ Q.T
        for row, lab in enumerate(labels):
            idx = [AX.index(c) for c in lab.split("_")[1]]
            if lab.startswith("kappa"):
                T[row, col] = kap[idx[0], idx[1]]
            elif len(idx) == 2:
                T[row, col] = e2[idx[0], idx[1]]
            else:
                T[row, col] = e3[tuple(idx)]
    return T


def random_packing(d: int, seed: int = 2) -> Packing:
    n, side = (30, 3.4) if d == 2 else (40, 2.9)
    pos = np.random.default_rng(seed).uniform(0, side, (n, d))
    return Packing.from_arrays(pos, 0.5, gap_tolerance=0.3)


def per_contact_law(m: int, d: int, seed: int = 0) -> LinearContactLaw:
    """Random constants per contact; in 3D ks = kt and Gs = Gt (an anisotropic tangential
    law depends on the tangent frame chosen, which no rotation carries along)."""
    rng = np.random.default_rng(seed)
    kn, ks, G = rng.uniform(800, 1200, m), rng.uniform(50, 150, m), rng.uniform(5, 15, m)
    if d == 2:
        return LinearContactLaw(kn, ks, G)
    return LinearContactLaw(kn, ks, G, Gn=rng.uniform(1, 3, m))


def rel(a, b) -> float:
    return float(np.abs(np.asarray(a) - np.asarray(b)).max() / np.abs(np.asarray(b)).max())


# --------------------------------------------------------------------------- frame invariance


def test_strain_transform_is_a_representation():
    """T(Q1 Q2) = T(Q1) T(Q2) and T(I) = I: the transform itself is right before it is used."""
    for d in (2, 3):
        Q1, Q2 = rotation(d, 1), rotation(d, 2)
        n = len(strain_labels(d))
        np.testing.assert_allclose(strain_transform(np.eye(d)), np.eye(n), atol=1e-15)
        np.testing.assert_allclose(
            strain_transform(Q1 @ Q2), strain_transform(Q1) @ strain_transform(Q2), atol=1e-13
        )


@pytest.mark.parametrize("d", [2, 3])
def test_C_of_a_rotated_packing_is_the_rotated_C(d):
    """W is a scalar: the packing rotated by Q under the rotated fields stores the same energy,
    so [C] = T^T [C'] T with {eps'} = T {eps}."""
    p = random_packing(d)
    law = per_contact_law(p.num_contacts, d)
    Q = rotation(d, 5)
    with jax.enable_x64(True):
        pr = p.replace(
            positions=jnp.asarray(np.asarray(p.positions) @ Q.T),
            contact_points=jnp.asarray(np.asarray(p.contact_points) @ Q.T),
            origin=jnp.asarray(Q @ np.asarray(p.origin)),
        )
    C = np.asarray(constitutive_matrix(p, law))
    Cr = np.asarray(constitutive_matrix(pr, law))
    T = strain_transform(Q)
    assert rel(T.T @ Cr @ T, C) < 1e-12
    assert rel(Cr, C) > 1e-3  # the rotation changes the matrix: the check is not empty


def _rotate4(Q, C):
    return np.einsum("ia,jb,kc,ld,abcd->ijkl", Q, Q, Q, Q, C)


def _jittered_cubic(n=2, jitter=0.04, seed=4) -> PeriodicPacking:
    g = np.stack(np.meshgrid(*[np.arange(n)] * 3, indexing="ij"), -1).reshape(-1, 3)
    pos = g + np.random.default_rng(seed).uniform(-jitter, jitter, g.shape)
    return PeriodicPacking.from_arrays(pos, 0.5, np.full(3, float(n)), gap_tolerance=0.15)


def _rotated_cell(pk: PeriodicPacking, Q) -> PeriodicPacking:
    return PeriodicPacking.from_arrays(
        np.asarray(pk.positions) @ Q.T,
        np.asarray(pk.radii),
        np.asarray(pk.cell) @ Q.T,  # lattice vectors as rows
        np.asarray(pk.contacts),
        np.asarray(pk.image),
        contact_points=np.asarray(pk.contact_points) @ Q.T,
        wrap=False,
    )


@pytest.mark.parametrize("d", [2, 3])
def test_homogenized_tensor_of_a_rotated_cell_is_the_rotated_tensor(d):
    pk = jittered_hexagonal(2, 2, jitter=0.05, seed=3) if d == 2 else _jittered_cubic()
    law = per_contact_law(pk.num_contacts, d, seed=1)
    Q = rotation(d, 6)
    e = effective_stiffness(pk, law)
    er = effective_stiffness(_rotated_cell(pk, Q), law)
    C = np.asarray(e.C)
    assert rel(np.asarray(er.C), _rotate4(Q, C)) < 1e-10
    assert rel(np.asarray(er.affine), _rotate4(Q, np.asarray(e.affine))) < 1e-10
    assert rel(np.asarray(er.C), C) > 1e-3
    assert np.abs(np.asarray(e.relaxed)).max() > 1e-3 * np.abs(C).max()  # non-affine cell


# --------------------------------------------------------------------------- 3D planar -> 2D


def _inplane_index():
    """Index in the 3D strain vector of each 2D strain (kappa_zx, kappa_zy are the same)."""
    l3 = strain_labels(3)
    return np.array([l3.index(lab) for lab in strain_labels(2)])


def test_planar_spheres_give_the_disks_C():
    p2 = random_packing(2)  # the packing of the other tests: [C] compiles once for its shape
    M = p2.num_contacts
    law2 = per_contact_law(M, 2)
    pos3 = np.c_[np.asarray(p2.positions), np.zeros(p2.num_particles)]
    p3 = Packing.from_arrays(
        pos3,
        np.asarray(p2.radii),
        np.asarray(p2.contacts),
        volume=float(p2.volume),  # per unit thickness
        origin=np.append(np.asarray(p2.origin), 0.0),
    )
    # ks = kt, Gs = Gt = G: in-plane rolling is the 2D G whatever the tangent frame; the
    # twisting Gn and the out-of-plane springs do not act on in-plane fields
    law3 = LinearContactLaw(law2.kn, law2.ks, law2.G, Gn=np.linspace(1, 3, M))
    C2 = np.asarray(constitutive_matrix(p2, law2))
    C3 = np.asarray(constitutive_matrix(p3, law3))
    i = _inplane_index()
    assert rel(C3[np.ix_(i, i)], C2) < 1e-12
    # in-plane and out-of-plane strains decouple (z -> -z is a symmetry of the layer)
    out = np.setdiff1d(np.arange(36), i)
    odd = [k for k in out if sum(c == "z" for c in strain_labels(3)[k].split("_")[1]) % 2]
    assert np.abs(C3[np.ix_(i, odd)]).max() <= 1e-12 * np.abs(C2).max()


def test_planar_sphere_cell_gives_the_disk_cell_homogenized_tensor():
    pk2 = jittered_hexagonal(2, 2, jitter=0.05, seed=5)
    M = pk2.num_contacts
    law2 = per_contact_law(M, 2, seed=4)
    Lz = 3.0  # no contact through the z faces
    cell3 = np.zeros((3, 3))
    cell3[:2, :2] = np.asarray(pk2.cell)
    cell3[2, 2] = Lz
    z = np.zeros((pk2.num_particles, 1))
    pk3 = PeriodicPacking.from_arrays(
        np.c_[np.asarray(pk2.positions), z],
        np.asarray(pk2.radii),
        cell3,
        np.asarray(pk2.contacts),
        np.c_[np.asarray(pk2.image), np.zeros(M, dtype=int)],
        contact_points=np.c_[np.asarray(pk2.contact_points), np.zeros(M)],
        wrap=False,
    )
    law3 = LinearContactLaw(law2.kn, law2.ks, law2.G, Gn=np.linspace(1, 3, M))
    e2 = effective_stiffness(pk2, law2)
    e3 = effective_stiffness(pk3, law3)
    C2 = np.asarray(e2.C)
    C3 = np.asarray(e3.C)[:2, :2, :2, :2] * Lz  # per unit volume -> per unit area
    assert rel(C3, C2) < 1e-10
    assert np.abs(np.asarray(e2.relaxed)).max() > 1e-3 * np.abs(C2).max()  # non-affine


# --------------------------------------------------------------------------- d[C]/dX


def test_gradient_of_C_with_respect_to_positions_matches_central_differences():
    """jax.grad of a weighted sum of [C] with respect to the centers (contact points on the
    center line, r_a from a, volume and origin held) against central differences along
    random directions; the step is 1e-5 of the particle size, the truncation error
    O(h^2) ~ 1e-10 of the derivative."""
    p = random_packing(2)
    law = per_contact_law(p.num_contacts, 2)
    a, b = np.asarray(p.contacts).T
    ra = np.asarray(p.radii)[a][:, None]
    wts = np.random.default_rng(0).normal(size=(12, 12))

    def s(x):
        n = (x[b] - x[a]) / jnp.linalg.norm(x[b] - x[a], axis=1, keepdims=True)
        q = p.replace(positions=x, contact_points=x[a] + ra * n)
        return jnp.sum(jnp.asarray(wts) * constitutive_matrix(q, law))

    with jax.enable_x64(True):
        x0 = jnp.asarray(p.positions)
        f = jax.jit(s)
        g = np.asarray(jax.jit(jax.grad(s))(x0))
        h = 1e-5 * 2 * float(np.mean(p.radii))
        rng = np.random.default_rng(1)
        for _ in range(3):
            v = rng.normal(size=x0.shape)
            v /= np.linalg.norm(v)
            fd = (float(f(x0 + h * v)) - float(f(x0 - h * v))) / (2 * h)
            assert fd == pytest.approx(float(np.sum(g * v)), rel=1e-7)  # measured <= 1e-9
        # and the derivative is not small: the check has something to find
        assert np.linalg.norm(g) > 1e-3 * abs(float(f(x0))) / (2 * float(np.mean(p.radii)))
