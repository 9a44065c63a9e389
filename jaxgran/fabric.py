"""Fabric measures of a contact network: anisotropy and bond-orientational order.

For contact normals ``n^c`` (M contacts; a normal and its opposite are one direction):

* the fabric tensor ``phi_ij = (1/M) sum_c n_i n_j`` (trace 1, isotropic ``I / d``);
* 2D: the second-order Fourier fit of the normal density (Rothenburg & Bathurst 1989),
  ``E(theta) = (1 + a cos 2(theta - theta_a)) / (2 pi)``, whose coefficient is
  ``a = 2 |<exp(2 i theta)>| = 2 (phi_1 - phi_2)`` (principal values of phi) and whose
  direction ``theta_a`` is the major principal direction of phi;
* 3D: the second-order spherical-harmonic fit ``E(n) = (1 + a_ij n_i n_j) / (4 pi)`` with
  ``a_ij = (15 / 2) dev(phi)`` (Ouadfel & Rothenburg 2001), summarised by
  ``a = sqrt(3/2 a_ij a_ij)``;
* 2D: the six-fold bond-orientational order ``psi_6 = |<exp(6 i theta)>|`` over the
  contacts (1 for a hexagonal lattice, 0 for a square one), and per particle
  ``psi_6^a = |(1/z_a) sum_{b ~ a} exp(6 i theta_ab)|`` (Nelson & Halperin 1979), averaged
  over the particles that have contacts.

For ``M`` normals drawn independently from the uniform distribution, ``<exp(k i theta)>``
(k != 0) has mean 0 and ``E |.|^2 = 1 / M``: anisotropy and psi_6 of a random isotropic
network are of order ``1 / sqrt(M)``.
"""

from __future__ import annotations

import numpy as np

from .conventions import float64

__all__ = [
    "bond_order",
    "fabric_anisotropy",
    "fabric_measures",
    "particle_bond_order",
]


def _angles(normals: np.ndarray) -> np.ndarray:
    n = np.asarray(normals, dtype=np.float64)
    if n.ndim != 2 or n.shape[1] != 2:
        raise ValueError(f"2D contact normals of shape (M, 2) expected, got {n.shape}")
    return np.arctan2(n[:, 1], n[:, 0])


@float64
def _normals(obj) -> np.ndarray:
    """Normals (M, d) of a packing (anything with ``normals``; computed in float64) or an
    array."""
    n = getattr(obj, "normals", obj)
    return np.asarray(n, dtype=np.float64)


@float64
def fabric_anisotropy(obj) -> dict:
    """Second-order fabric anisotropy of a packing's (or an (M, d) array's) normals.

    Returns ``{"a": a, "deviatoric_norm": |dev phi|_F, "direction_deg": theta_a}``
    (2D: ``a = 2 (phi_1 - phi_2)``, ``theta_a`` in [0, 180); 3D: ``a = sqrt(3/2 a_ij
    a_ij)``, ``a_ij = 15/2 dev phi``, ``direction_deg`` the polar angle of the major
    principal direction from z). ``a = 0`` for an isotropic fabric."""
    n = _normals(obj)
    M, d = n.shape
    phi = n.T @ n / max(M, 1)
    dev = phi - np.trace(phi) / d * np.eye(d)
    w, v = np.linalg.eigh(phi)
    major = v[:, -1]
    if d == 2:
        a = 2.0 * float(w[-1] - w[0])
        direction = float(np.degrees(np.mod(np.arctan2(major[1], major[0]), np.pi)))
    else:
        aij = 7.5 * dev
        a = float(np.sqrt(1.5 * np.sum(aij * aij)))
        direction = float(np.degrees(np.arccos(min(abs(major[2]), 1.0))))
    return {"a": a, "deviatoric_norm": float(np.linalg.norm(dev)), "direction_deg": direction}


@float64
def bond_order(obj, k: int = 6) -> complex:
    """``<exp(k i theta)>`` over the contacts of a 2D packing (or (M, 2) normals); its
    modulus is the k-fold order of the contact network (k even: a normal and its
    opposite count alike)."""
    theta = _angles(_normals(obj))
    if len(theta) == 0:
        return complex(0.0)
    return complex(np.mean(np.exp(1j * k * theta)))


@float64
def particle_bond_order(packing, k: int = 6) -> np.ndarray:
    """(N,) complex ``psi_k^a = (1/z_a) sum_{b ~ a} exp(k i theta_ab)`` of a 2D packing
    (NaN for a particle without contacts)."""
    theta = _angles(_normals(packing))
    con = np.asarray(packing.contacts)
    N = int(packing.num_particles)
    e = np.exp(1j * k * theta)  # k even: the same seen from a or from b
    s = np.zeros(N, dtype=complex)
    np.add.at(s, con[:, 0], e)
    np.add.at(s, con[:, 1], e)
    z = np.bincount(con.ravel(), minlength=N)
    out = np.full(N, np.nan + 0j)
    has = z > 0
    out[has] = s[has] / z[has]
    return out


@float64
def fabric_measures(packing) -> dict:
    """Fabric anisotropy (``fabric_anisotropy``) and, in 2D, the six-fold order of the
    contacts (``psi6_contacts``) and the mean per-particle ``|psi_6^a|``
    (``psi6_particles``), as plain floats."""
    out = {f"anisotropy_{k}": v for k, v in fabric_anisotropy(packing).items()}
    if int(np.asarray(packing.positions).shape[1]) == 2:
        out["psi6_contacts"] = abs(bond_order(packing, 6))
        p = np.abs(particle_bond_order(packing, 6))
        p = p[np.isfinite(p)]
        out["psi6_particles"] = float(p.mean()) if len(p) else float("nan")
    return out
