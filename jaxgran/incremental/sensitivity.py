"""Derivatives of the path's outputs with respect to the law's parameters.

Implicit differentiation through each converged increment: the increment's equilibrium
``r(x_f; theta, s_prev) = F_target - sum_c A_c^T fm_c(A_c (x - x_prev); theta, s_prev) = 0``
holds at the converged ``x``, so with ``K_ff`` the consistent tangent there

    K_ff dx_f/dtheta = dF_target/dtheta - d(sum_c A_c^T fm_c)/dtheta|_{x_f fixed}

where the right side carries the explicit dependence of the return mapping on ``theta``
(``mu``, ``kn``, ``ks``, ``G``) and on the previous state ``s_prev`` (whose own derivative
comes from the increment before). The new state's derivative follows by one more
Jacobian-vector product of the return mapping (:func:`jax.jvp`). The sweep runs forward
along the path with the factorization of each increment's tangent (a few parameters: one
solve each per increment) and gives the derivative of every recorded stress. For one scalar
objective and many parameters (per contact too) the adjoint sweep of :mod:`.adjoint` is
its transpose: one solve with the transposed tangent per increment, backward along the
path, for all parameters together. Valid where the contact statuses are locally constant
(away from the kinks of the piecewise-linear law, where the derivative jumps).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import OptionError
from .contact import ContactState, _one, _per
from .system import System, _z, internal_force

__all__ = ["Sensitivity", "PARAMETERS"]

PARAMETERS = ("mu", "kn", "ks", "G", "mu_r")


def _fm_state(law, state, dz, normals, rstar):
    f, m, *_ = jax.vmap(_one)(_per(law, dz.shape[0]), dz, state, normals, rstar)
    return jnp.concatenate([f, m], axis=1)


_z_jit = jax.jit(_z, static_argnames=("N", "k"))


def deformation(system: System, dx) -> np.ndarray:
    """(M, k) ``A_c dx``: :func:`.system.deformation` in one jitted call (the eager one
    dispatches every gather on its own: ~50 ms at 1e4 contacts)."""
    s = system
    args = (s.D, s.B, jnp.asarray(s.a), jnp.asarray(s.b), jnp.asarray(dx))
    return np.asarray(_z_jit(*args, N=s.N, k=s.k))


_jvp = jax.jit(
    lambda law, dlaw, state, dstate, dz, ddz, normals, rstar: jax.jvp(
        lambda lw, st, z: _fm_state(lw, st, z, normals, rstar),
        (law, state, dz),
        (dlaw, dstate, ddz),
    )[1]
)


class Sensitivity:
    """Carries ``dx/dp``, the state's and the loads' derivatives along the path."""

    def __init__(self, system: System, law, names):
        for p in names:
            if p not in PARAMETERS:
                raise OptionError(f"unknown parameter {p!r}: use one of {', '.join(PARAMETERS)}")
            if np.ndim(getattr(law, p)) != 0:
                raise OptionError(f"sensitivities need a scalar {p}, not per-contact values")
        self.system = system
        self.names = tuple(names)
        self.law = jax.tree_util.tree_map(lambda v: jnp.asarray(v, float), law)
        zero = jax.tree_util.tree_map(jnp.zeros_like, self.law)
        self.dlaw = {p: dataclasses.replace(zero, **{p: jnp.ones(())}) for p in names}
        M, d, k, n = system.M, system.d, system.k, system.size
        self.dx = {p: np.zeros(n) for p in names}
        self.dloads = {p: np.zeros(n) for p in names}
        self.dstate = {
            p: ContactState(
                z=np.zeros((M, k)),
                f=np.zeros((M, d)),
                m=np.zeros((M, k - d)),
                fn0=np.zeros(M),
                gap=np.zeros(M),
            )  # fmt: skip
            for p in names
        }
        self.dstart = self.dend = self.dx_start = None

    def _dF_internal(self, p):
        st = self.dstate[p]
        return internal_force(self.system, np.concatenate([st.f, st.m], axis=1))

    def start_segment(self, start_loads_from_internal, hold):
        self.dstart = {
            p: np.where(start_loads_from_internal, self._dF_internal(p), self.dloads[p])
            for p in self.names
        }
        self.dend = {p: np.where(hold, self.dstart[p], 0.0) for p in self.names}
        self.dx_start = {p: self.dx[p].copy() for p in self.names}

    def advance(self, state_prev, x_prev, inc, prescribed, lam, free, linear):
        """Update the derivatives for the converged increment ``inc`` from ``state_prev``."""
        s = self.system
        dz = jnp.asarray(inc.out["dz"])
        for p in self.names:
            dF_t = (1.0 - lam) * self.dstart[p] + lam * self.dend[p]
            dxk = np.where(prescribed, self.dx_start[p], 0.0)
            args = (self.law, self.dlaw[p], state_prev, self.dstate[p], dz)
            ddz = jnp.asarray(deformation(s, dxk - self.dx[p]))
            g = internal_force(s, _jvp(*args, ddz, s.normals, s.rstar))
            dxf = linear.solve(inc.out, free, np.where(free, dF_t - g, 0.0))
            dx_new = dxk + dxf
            ddz = deformation(s, dx_new - self.dx[p])
            dfm = np.asarray(_jvp(*args, jnp.asarray(ddz), s.normals, s.rstar))
            old = self.dstate[p]
            self.dstate[p] = ContactState(
                z=np.asarray(old.z) + ddz, f=dfm[:, : s.d], m=dfm[:, s.d :],
                fn0=old.fn0, gap=old.gap,
            )  # fmt: skip
            self.dx[p] = dx_new
            self.dloads[p] = dF_t

    def dsigma(self) -> dict:
        """{parameter: d sigma / d parameter (d, d)} at the current step."""
        l = np.asarray(self.system.branch)
        return {p: l.T @ np.asarray(self.dstate[p].f) / self.system.volume for p in self.names}
