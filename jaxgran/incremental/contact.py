"""Frictional contacts with inequalities: no tension, Coulomb sliding, rolling resistance.

Sign convention (as :mod:`jaxgran.conventions`): ``f`` is the contact force on particle a,
``n`` the unit normal from a to b, **tension positive**: ``f_n = f . n > 0`` pulls the two
particles together (tension), ``f_n < 0`` is compression. ``delta`` (d,) and ``theta`` (r,)
are the relative motion of the contact point and the relative rotation (eqns 1-2), counted
from the reference state; ``delta_n = delta . n < 0`` closes the contact.

The law of one contact (small displacements: ``n`` and the contact point stay those of the
reference; geometry, normals and branch vectors are **not** updated)::

    normal      f_n = min(0, f_n0 + kn (delta_n + g))            (no tension, elastic)
    tangential  f_t = P f_t,prev + ks P d(delta)                 (trial, P = I - n n)
                |f_t| <= mu |f_n|                                (Coulomb, return mapping)
    rolling     m_r = m_r,prev + G d(theta_r),  |m_r| <= mu_r R* |f_n|
    twisting    (3D) m_n = m_n,prev + G d(theta_n)               (elastic, not limited)

``f_n0`` is the normal force the reference carries (``<= 0``) and ``g >= 0`` the reference
gap of a candidate contact (a pair not touching yet): it forms -- carries force -- when
``delta_n`` closes the gap, and opens again when ``f_n`` would turn tensile. The normal part
is path-independent (no memory); the tangential force and the rolling couple carry memory.
With ``no_tension=False`` the normal spring is linear (``f_n = f_n0 + kn (delta_n + g)``).

The return mapping (backward Euler, radial return): with the trial ``f_tr``, when
``|f_tr| > c = mu |f_n|`` the force is ``c f_tr / |f_tr|`` and the slip increment is
``d(gamma) = (|f_tr| - c) / ks`` along ``t = f_tr / |f_tr|``. The consistent tangent is the
derivative of the return-mapped force over the deformation increment, by autodiff
(:func:`consistent_tangent`): in 2D it is piecewise constant (stick: ``kn nn + ks ss``;
slip: ``kn nn - mu kn sign(f_t) s n``, non-symmetric).

Energy (derivation)
-------------------
With equilibrium at both ends of an increment and kinematics linear in the dofs, the
trapezoidal external work ``1/2 (F_0 + F_1) . dx`` equals ``sum_c 1/2 (f_0 + f_1) . dz_c``.
For the tangential part ``f_1 = f_0 + ks (dz_t - ds)`` with ``ds = d(gamma) t``, so
``1/2 (f_0 + f_1) . dz_t = (|f_1|^2 - |f_0|^2) / (2 ks) + 1/2 (f_0 + f_1) . ds``: the stored
energy change plus the frictional dissipation
``D = 1/2 d(gamma) (c_1 + f_0 . t)`` (``f_1 . t = c_1 = mu |f_n,1|``), exact for any
increment, including an opening one (``c_1 = 0``: the released elastic energy is dissipated).
The normal part is exact unless the contact opens or closes inside the increment; that
kink term ``1/2 (f_n0 + f_n1) d(delta_n) - (f_n1^2 - f_n0^2) / (2 kn)`` is reported on its own
(``transition``). Stored energy: ``f_n^2/(2 kn) + |f_t|^2/(2 ks) + |m|^2/(2 G)``.

Shapes: M contacts, d = 2 or 3, r = 1 or 3, k = d + r. Every function is transformable.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ..conventions import pytree_dataclass, rotation_dim
from ..errors import ContactLawError
from ..law import ContactLaw, LinearContactLaw

__all__ = [
    "ContactState",
    "FrictionalLaw",
    "consistent_tangent",
    "initial_state",
    "return_map",
]

#: contact status codes
OPEN, STICK, SLIP = 0, 1, 2


class FrictionalLaw(ContactLaw):
    """Linear springs with no tension, Coulomb friction and optional rolling resistance.

    Fields (scalars or (M,) arrays): ``kn``, ``ks`` (force/length), ``G`` (moment/radian,
    every rotation component), ``mu`` (friction coefficient, ``inf``: no sliding), ``mu_r``
    (rolling-resistance coefficient, ``inf``: no limit), ``no_tension`` (1.0: contacts
    open; 0.0: the normal spring also takes tension).

    Its :meth:`energy` is the elastic (stick, closed) energy, so the tangent at the
    reference -- and every upper method of :mod:`jaxgran.law` -- is the linear law's."""

    kn: float = 1.0
    ks: float = 0.0
    G: float = 0.0
    mu: float = float("inf")
    mu_r: float = float("inf")
    no_tension: float = 1.0

    def energy(self, delta, theta, geometry, reference):
        n = geometry.normal
        dn = delta @ n
        dt = delta - dn * n
        return 0.5 * self.kn * dn**2 + 0.5 * self.ks * dt @ dt + 0.5 * self.G * theta @ theta

    def check_size(self, num_contacts: int) -> None:
        for name in ("kn", "ks", "G", "mu", "mu_r", "no_tension"):
            v = getattr(self, name)
            shape = np.shape(v)
            if shape and shape[0] != num_contacts:
                raise ContactLawError(
                    f"FrictionalLaw.{name} has shape {shape}; a per-contact parameter needs "
                    f"leading axis {num_contacts}"
                )
            if isinstance(v, jax.core.Tracer):
                continue
            arr = np.asarray(v, dtype=np.float64).reshape(-1)
            finite_ok = name in ("mu", "mu_r")
            bad = np.isnan(arr) | (~np.isfinite(arr) & (not finite_ok)) | (arr < 0)
            if bad.any():
                where = np.nonzero(bad)[0][:20].tolist()
                raise ContactLawError(
                    f"FrictionalLaw.{name} must be finite and >= 0"
                    + (" (inf allowed)" if finite_ok else "")
                    + (f"; bad at contact(s) {where}" if shape else f"; got {float(arr[0])}")
                )

    def linear(self):
        """The linear law with the same springs (:class:`jaxgran.law.LinearContactLaw`)."""

        return LinearContactLaw(self.kn, self.ks, self.G)


@pytree_dataclass
class ContactState:
    """What each contact carries between increments (M contacts).

    z: (M, k) total deformation ``(delta, theta)`` since the reference; f: (M, d) force on
    a; m: (M, r) couple on a; fn0: (M,) the reference normal force (<= 0); gap: (M,) the
    reference gap (>= 0) of a candidate contact."""

    z: jax.Array
    f: jax.Array
    m: jax.Array
    fn0: jax.Array
    gap: jax.Array


def initial_state(normals, force=None, couple=None, gap=None) -> ContactState:
    """The reference state: carried ``force`` (M, d) and ``couple`` (M, r) (default zero),
    candidate gaps (M,) (default zero). A reference force with tensile normal part raises."""
    n = np.asarray(normals, dtype=np.float64)
    m, d = n.shape
    r = rotation_dim(d)
    f = np.zeros((m, d)) if force is None else np.asarray(force, np.float64).reshape(m, d)
    c = np.zeros((m, r)) if couple is None else np.asarray(couple, np.float64).reshape(m, r)
    g = np.zeros(m) if gap is None else np.maximum(np.asarray(gap, np.float64).reshape(m), 0.0)
    fn0 = np.einsum("ci,ci->c", f, n)
    scale = max(float(np.abs(f).max(initial=0.0)), 1e-300)
    bad = np.nonzero(fn0 > 1e-12 * scale)[0]
    if len(bad):
        raise ContactLawError(
            f"the reference force of contact(s) {bad[:20].tolist()} is tensile "
            f"(f.n = {fn0[bad[0]]:.3g} > 0; tension positive): no-tension contacts carry "
            "only compression"
        )
    return ContactState(
        z=jnp.zeros((m, d + r)),
        f=jnp.asarray(f),
        m=jnp.asarray(c),
        fn0=jnp.asarray(np.minimum(fn0, 0.0)),
        gap=jnp.asarray(g),
    )


def _radial(trial, cap, stiff):
    """Radial return of ``trial`` (v,) onto ``|x| <= cap``: (x, d(gamma), unit t, sliding)."""
    norm2 = trial @ trial
    pos = norm2 > 0
    norm = jnp.sqrt(jnp.where(pos, norm2, 1.0))
    slide = pos & (norm > cap)
    capped = jnp.where(slide, cap, norm)  # inf-safe: the inf branch is never selected
    x = trial * (capped / norm)
    stiff_safe = jnp.where(stiff > 0, stiff, 1.0)
    dgamma = jnp.where(slide, (norm - capped) / stiff_safe, 0.0)
    t = jnp.where(pos, trial / norm, 0.0)
    return x, dgamma, t, slide


def _one(law, dz, state, normal, rstar):
    """Return mapping of one contact: (f, m, dissipation, transition, status)."""
    d = normal.shape[0]
    n = normal
    P = jnp.eye(d) - jnp.outer(n, n)
    z = state.z + dz
    dn = z[:d] @ n
    fn_el = state.fn0 + law.kn * (dn + state.gap)
    closed = (fn_el <= 0) | (law.no_tension <= 0)
    fn = jnp.where(closed, fn_el, 0.0)
    press = jnp.where(fn < 0, -fn, 0.0)
    # mu = inf never slides, even without compression (no_tension=0 carries tension); the
    # finite stand-in keeps reverse-mode derivatives finite (0 * inf in the unused branch)
    mu = jnp.where(jnp.isinf(law.mu), 0.0, law.mu)
    cap = jnp.where(jnp.isinf(law.mu), jnp.inf, jnp.where(press > 0, mu * press, 0.0))
    ft_prev = P @ state.f
    ft, dg, t, slide = _radial(ft_prev + law.ks * (P @ dz[:d]), cap, law.ks)
    f = fn * n + ft
    # rotations: in 2D the one rolling component; in 3D rolling (perp to n) and twist (along n)
    capr = jnp.where(
        jnp.isinf(law.mu_r),
        jnp.inf,
        jnp.where(press > 0, jnp.where(jnp.isinf(law.mu_r), 0.0, law.mu_r) * rstar * press, 0.0),
    )
    m_prev = state.m
    m_tr = m_prev + law.G * dz[d:]
    if d == 2:
        m, dgr, tr, _ = _radial(m_tr, capr, law.G)
        diss_r = 0.5 * dgr * (m @ tr + m_prev @ tr)
    else:
        Pr = P
        mroll, dgr, tr, _ = _radial(Pr @ m_tr, capr, law.G)
        m = mroll + (n @ m_tr) * n
        diss_r = 0.5 * dgr * (mroll @ tr + (Pr @ m_prev) @ tr)
    diss_t = 0.5 * dg * (ft @ t + ft_prev @ t)
    fn_prev = state.f @ n
    kn_safe = jnp.where(law.kn > 0, law.kn, 1.0)
    trans = 0.5 * (fn_prev + fn) * (dz[:d] @ n) - (fn**2 - fn_prev**2) / (2 * kn_safe)
    status = jnp.where(closed, jnp.where(slide, SLIP, STICK), OPEN)
    return f, m, diss_t + diss_r, trans, status


def _per(law, m):
    return jax.tree_util.tree_map(lambda x: jnp.broadcast_to(jnp.asarray(x, float), (m,)), law)


@jax.jit
def return_map(law: FrictionalLaw, dz, state: ContactState, normals, rstar):
    """Return-mapped forces of every contact for the increment ``dz`` (M, k).

    Returns ``f`` (M, d), ``m`` (M, r), frictional dissipation (M,), the opening/closing
    kink term (M,) and the status (M,) int (0 open, 1 stick, 2 slip)."""
    mm = dz.shape[0]
    return jax.vmap(_one)(_per(law, mm), dz, state, normals, rstar)


def _force_vec(law, dz, state, normal, rstar):
    f, m, *_ = _one(law, dz, state, normal, rstar)
    return jnp.concatenate([f, m])


def _with_aux(law, dz, state, normal, rstar):
    f, m, diss, trans, status = _one(law, dz, state, normal, rstar)
    return jnp.concatenate([f, m]), (f, m, diss, trans, status)


@jax.jit
def map_and_tangent(law: FrictionalLaw, dz, state: ContactState, normals, rstar):
    """:func:`return_map`'s outputs and :func:`consistent_tangent` from one trace."""
    mm = dz.shape[0]
    jac = jax.jacfwd(_with_aux, argnums=1, has_aux=True)
    T, aux = jax.vmap(jac)(_per(law, mm), dz, state, normals, rstar)
    return (*aux, T)


@jax.jit
def consistent_tangent(law: FrictionalLaw, dz, state: ContactState, normals, rstar):
    """(M, k, k) the derivative of the return-mapped ``(f, m)`` over ``dz`` (autodiff)."""
    mm = dz.shape[0]
    jac = jax.jacfwd(_force_vec, argnums=1)
    return jax.vmap(jac)(_per(law, mm), dz, state, normals, rstar)


@jax.jit
def stored_energy(law: FrictionalLaw, f, m, normals):
    """(M,) elastic energy ``f_n^2/(2 kn) + |f_t|^2/(2 ks) + |m|^2/(2 G)``."""
    mm = f.shape[0]
    lw = _per(law, mm)
    fn = jnp.einsum("ci,ci->c", f, normals)
    ft = f - fn[:, None] * normals

    def inv(k):
        return jnp.where(k > 0, 1.0 / jnp.where(k > 0, k, 1.0), 0.0)

    return 0.5 * (
        fn**2 * inv(lw.kn)
        + jnp.einsum("ci,ci->c", ft, ft) * inv(lw.ks)
        + jnp.einsum("ci,ci->c", m, m) * inv(lw.G)
    )
