"""Stress measures of an assembly (Chang & Liao 1990, section 3.3).

From contact forces and couples (on particle a, tension positive; see
:mod:`jaxgran.conventions`):

* stretch stress        ``sigma_ij = (1/V) sum_c l_i f_j``                        (eqn 45)
* first moment of stress ``T_ijk  = (1/V) sum_c J_ij f_k``                         (eqn 50)
* polar stress          ``M_ij    = (1/V) sum_c l_i (m_j + e_jkl X^c_k f_l)``     (eqn 58)

and from external forces ``f^a`` and moments ``m^a`` applied at particle centers:

* ``sigma_ij = (1/V) sum_a X_i f_j`` (eqn 43), ``T_ijk = (1/V) sum_a X_i X_j f_k`` (eqn 48),
  ``M_ij = (1/V) sum_a X_i (m_j + e_jkl X_k f_l)`` (eqn 56).

For a solved state in which every particle is in equilibrium (reactions at supports counted
as external forces) the two routes agree to round-off.

Shapes: ``sigma`` (d, d), ``T`` (d, d, d), ``M`` (d, r) — in 2D ``M[:, 0]`` is ``M_iz``.
The energy-conjugate stress vector ``{sigma} = (1/V) dW/d{eps}`` is related to these by
:func:`paper_to_conjugate` (see :mod:`jaxgran.conventions` for the entry-by-entry rule).

Every public function here is transformable (``jax.jit``, ``jax.grad``, ``jax.vmap``, with x64
on for the transformation) and returns float64: NumPy arrays when called on concrete arrays,
JAX arrays under a transformation (the rule of :mod:`jaxgran.conventions`, "Float64, JAX
transformations and return types").
"""

from __future__ import annotations

from functools import cache

import jax
import jax.numpy as jnp
import numpy as np

from .conventions import float64, moment, pytree_dataclass, strain_labels, stress_labels
from .packing import Packing

__all__ = [
    "StressMeasures",
    "conjugate_to_paper",
    "paper_to_conjugate",
    "stress_from_loads",
    "stress_measures",
]


@pytree_dataclass
class StressMeasures:
    """The paper's stress measures: sigma (d, d), T (d, d, d) (symmetric in its first two
    indices), M (d, r)."""

    sigma: jax.Array
    T: jax.Array
    M: jax.Array

    @property
    def dim(self) -> int:
        return int(self.sigma.shape[0])

    def conjugate_vector(self) -> jax.Array:
        """The energy-conjugate stress vector {sigma} in jaxgran's order (eqn 68)."""
        return paper_to_conjugate(self)

    def table(self) -> dict[str, float]:
        """``{label: value}`` in the order of the strain vector (Table 1 for 2D): the paper's
        stress measure conjugate to each strain entry (``sigma_yx`` beside ``eps_xy``...)."""
        d = self.dim
        out = {}
        sig, T, M = (np.asarray(x) for x in (self.sigma, self.T, self.M))
        ax = "xyz"
        for lab in stress_labels(d):
            name, idx = lab.split("_")
            ii = [ax.index(ch) for ch in idx]
            if name == "sigma":
                out[lab] = float(sig[ii[0], ii[1]])
            elif name == "T":
                out[lab] = float(T[ii[0], ii[1], ii[2]])
            else:
                out[lab] = float(M[ii[0], 0 if d == 2 else ii[1]])
        return out

    def max_abs_difference(self, other: StressMeasures) -> float:
        """Largest entry-wise difference of sigma, T and M (in float64 NumPy)."""
        return float(
            max(
                np.max(np.abs(np.asarray(a, np.float64) - np.asarray(b, np.float64)))
                for a, b in ((self.sigma, other.sigma), (self.T, other.T), (self.M, other.M))
            )
        )


@float64
def stress_measures(packing: Packing, forces: jax.Array, couples: jax.Array) -> StressMeasures:
    """sigma, T, M from contact forces (M, d) and couples (M, r) on particle a (eqns 45, 50, 58)."""
    V = packing.volume
    l = packing.branch_vector
    J = packing.fabric_J
    Xc = packing.contact_X
    sigma = jnp.einsum("ci,cj->ij", l, forces) / V
    T = jnp.einsum("cij,ck->ijk", J, forces) / V
    M = jnp.einsum("ci,cj->ij", l, couples + moment(Xc, forces)) / V
    return StressMeasures(sigma=sigma, T=T, M=M)


@float64
def stress_from_loads(packing: Packing, forces: jax.Array, moments: jax.Array) -> StressMeasures:
    """sigma, T, M from external forces (N, d) and moments (N, r) on the particles
    (eqns 43, 48, 56). Include support reactions to compare with :func:`stress_measures`."""
    V = packing.volume
    X = packing.X
    sigma = jnp.einsum("ai,aj->ij", X, forces) / V
    T = jnp.einsum("ai,aj,ak->ijk", X, X, forces) / V
    M = jnp.einsum("ai,aj->ij", X, moments + moment(X, forces)) / V
    return StressMeasures(sigma=sigma, T=T, M=M)


@cache
def _index_maps(d: int):
    """For each strain entry: (kind, paper indices, factor) with conj = factor * paper."""
    ax = "xyz"
    out = []
    for lab in strain_labels(d):
        idx = [ax.index(ch) for ch in lab.split("_")[1]]
        if lab.startswith("kappa"):
            i, j = idx  # conj(kappa_ij) = M_ji
            out.append(("M", (j, 0 if d == 2 else i), 1.0))
        elif len(idx) == 2:
            i, j = idx  # conj(eps_ij) = sigma_ji
            out.append(("sigma", (j, i), 1.0))
        else:
            i, j, k = idx  # conj(eps_ijk) = T_jki (j != k), T_jji / 2 (j == k)
            out.append(("T", (j, k, i), 0.5 if j == k else 1.0))
    return out


@cache
def _flat_maps(d: int):
    """Flat positions in concat(sigma.ravel(), T.ravel(), M.ravel()) of each conjugate entry,
    their factors, and for the inverse every position each entry fills (T both i, j orders)."""
    r = 1 if d == 2 else 3
    off = {"sigma": 0, "T": d * d, "M": d * d + d**3}
    shape = {"sigma": (d, d), "T": (d, d, d), "M": (d, r)}
    src, fac, dst_rows, dst_cols = [], [], [], []
    for n_, (kind, idx, f) in enumerate(_index_maps(d)):
        src.append(off[kind] + int(np.ravel_multi_index(idx, shape[kind])))
        fac.append(f)
        targets = [idx] if kind != "T" else [idx, (idx[1], idx[0], idx[2])]
        for t in set(targets):
            dst_rows.append(off[kind] + int(np.ravel_multi_index(t, shape[kind])))
            dst_cols.append(n_)
    size = d * d + d**3 + d * r
    return np.array(src), np.array(fac), np.array(dst_rows), np.array(dst_cols), size


@float64
def paper_to_conjugate(sm: StressMeasures) -> jax.Array:
    """The energy-conjugate stress vector ``{sigma} = (1/V) dW/d{eps}`` (n,) from the paper's
    sigma, T, M: ``conj(eps_ij) = sigma_ji``, ``conj(eps_ijk) = T_jki`` (j != k) or
    ``T_jji / 2`` (j == k), ``conj(kappa_ij) = M_ji``."""
    src, fac, _, _, _ = _flat_maps(sm.dim)
    flat = jnp.concatenate([jnp.ravel(sm.sigma), jnp.ravel(sm.T), jnp.ravel(sm.M)])
    return flat[src] * fac


@float64
def conjugate_to_paper(vec: jax.Array, d: int) -> StressMeasures:
    """Inverse of :func:`paper_to_conjugate`; T is returned symmetric in its first two indices.

    The vector carries all 12 (2D) or 36 (3D) independent stress components."""
    r = 1 if d == 2 else 3
    _, fac, rows, cols, size = _flat_maps(d)
    vals = jnp.asarray(vec) / fac
    flat = jnp.zeros(size, dtype=vals.dtype).at[rows].set(vals[cols])
    sigma = flat[: d * d].reshape(d, d)
    T = flat[d * d : d * d + d**3].reshape(d, d, d)
    M = flat[d * d + d**3 :].reshape(d, r)
    return StressMeasures(sigma=sigma, T=T, M=M)
