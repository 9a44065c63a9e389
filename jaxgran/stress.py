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

import jax
import jax.numpy as jnp
import numpy as np

from .conventions import float64, moment, pytree_dataclass
from .packing import Packing
from .stress_vector import conjugate_map, from_conjugate, to_conjugate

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
        parts = {"sigma": self.sigma, "T": self.T, "M": self.M}
        parts = {k: np.asarray(v) for k, v in parts.items()}
        return {lab: float(parts[k][ii]) for lab, k, ii, _ in conjugate_map(self.dim)}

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


@float64
def paper_to_conjugate(sm: StressMeasures) -> jax.Array:
    """The energy-conjugate stress vector ``{sigma} = (1/V) dW/d{eps}`` (n,) from the paper's
    sigma, T, M: ``conj(eps_ij) = sigma_ji``, ``conj(eps_ijk) = T_jki`` (j != k) or
    ``T_jji / 2`` (j == k), ``conj(kappa_ij) = M_ji`` (:func:`jaxgran.stress_vector.to_conjugate`)."""
    return to_conjugate(*(jnp.asarray(x) for x in (sm.sigma, sm.T, sm.M)))


@float64
def conjugate_to_paper(vec: jax.Array, d: int) -> StressMeasures:
    """Inverse of :func:`paper_to_conjugate`; T is returned symmetric in its first two indices.

    The vector carries all 12 (2D) or 36 (3D) independent stress components."""
    sigma, T, M = from_conjugate(jnp.asarray(vec), d)
    return StressMeasures(sigma=sigma, T=T, M=M)
