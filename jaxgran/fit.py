"""Least-squares polynomial fields of discrete particle motions (Chang & Liao 1990, eqns 69-71).

Shapes: N particles, d dimensions, r rotation components (1 in 2D, 3 in 3D).

The fields are those of eqns 19-20 (and of :class:`jaxgran.kinematics.PolynomialFields`),
written with true derivatives::

    u_i     = a_i + u_i,j X_j + 1/2 u_i,jk X_j X_k          (quadratic; eqns 69-70)
    omega_i = omega_i + omega_i,j X_j                        (linear; eqn 71)

with ``X`` measured from the packing's origin. In 2D that is ``u_x = a_x + u_x,x x + u_x,y y
+ 1/2 u_x,xx x^2 + u_x,xy xy + 1/2 u_x,yy y^2``: the paper's eqn 69 prints ``u_x,xx x^2``
without the 1/2, which would make its "u_x,xx" half the second derivative; we fit true
derivatives (consistent with eqn 19 and with the strain vector, eqn 27). In 3D all six
quadratic monomials are used. The fitted coefficients give the strain vector ``{eps}`` by
:func:`jaxgran.kinematics.strain_from_fields` (eqns 26-27).

Goodness of fit
---------------
For each field component (``u_x, u_y, omega_z`` in 2D; ``u_x, u_y, u_z, omega_x, omega_y,
omega_z`` in 3D; Table 3) we report the (multiple) correlation coefficient

    R = sqrt(1 - SS_res / SS_tot),   SS_res = sum w (y - y_fit)^2,  SS_tot = sum w (y - ybar)^2

(``ybar`` the weighted mean), and ``R2 = R^2`` (the coefficient of determination) beside it.
We call R what the paper calls R: the paper says "goodness of fit, R (R = 1 represents a
perfect fit)", and statistics packages of the time printed the multiple correlation
coefficient as R and its square as R-square; the paper does not define it, and its values
(0.995, 0.6188, ...) are plausible for either, so ``R2`` is there to compare. A component
that is constant over the particles (``SS_tot = 0`` to round-off, i.e. at most
``1e-26 sum w y^2``) has R = 1 if the fit reproduces it (``SS_res`` at most that same bound)
and R = 0 otherwise.

The fit is linear least squares by a QR factorization in JAX (monomials of the positions
scaled by their largest magnitude), so it can be jitted and differentiated (calibration may
differentiate through it); the input checks are plain numpy.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .conventions import AXES, float64, pytree_dataclass, rotation_dim
from .errors import FitError
from .kinematics import PolynomialFields, evaluate_fields, strain_from_fields
from .packing import Packing

__all__ = ["FitError", "FitResult", "fit_polynomial_fields", "field_labels"]


def field_labels(d: int) -> tuple[str, ...]:
    """``("u_x", "u_y", "omega_z")`` in 2D, ``("u_x", ..., "omega_z")`` (6) in 3D."""
    u = tuple(f"u_{a}" for a in AXES[:d])
    w = ("omega_z",) if d == 2 else tuple(f"omega_{a}" for a in AXES)
    return u + w


def _pairs(d: int) -> list[tuple[int, int]]:
    return [(j, k) for j in range(d) for k in range(j, d)]


def num_monomials(d: int) -> tuple[int, int]:
    """Monomials of the quadratic u and the linear omega: (6, 3) in 2D, (10, 4) in 3D."""
    return 1 + d + d * (d + 1) // 2, 1 + d


@pytree_dataclass(static=("labels",))
class FitResult:
    """A least-squares polynomial fit of particle motions (eqns 69-71).

    Fields:
        fields: the fitted :class:`~jaxgran.kinematics.PolynomialFields` (true derivatives,
            X from the packing's origin).
        strain: (n,) the strain vector ``{eps}`` of the fields (eqns 26-27).
        R: (d + r,) correlation coefficient of each component (module docstring).
        R2: (d + r,) coefficient of determination ``R^2``.
        rms: (d + r,) weighted root-mean-square residual of each component.
        u_fit: (N, d), omega_fit: (N, r) the fitted fields at the particle centers.
        labels: the component names, ``field_labels(d)``.
    """

    fields: PolynomialFields
    strain: jax.Array
    R: jax.Array
    R2: jax.Array
    rms: jax.Array
    u_fit: jax.Array
    omega_fit: jax.Array
    labels: tuple[str, ...] = ()

    @property
    def goodness_of_fit(self) -> dict[str, float]:
        """``{component: R}`` (Table 3 of the paper)."""
        return {k: float(v) for k, v in zip(self.labels, np.asarray(self.R), strict=True)}


def _design(X: jax.Array, quadratic: bool) -> jax.Array:
    """Monomials ``[1, X_j, (1/2) X_j^2 or X_j X_k (j < k)]`` (P, m)."""
    d = X.shape[1]
    cols = [jnp.ones(X.shape[0], X.dtype)] + [X[:, j] for j in range(d)]
    if quadratic:
        cols += [(0.5 if j == k else 1.0) * X[:, j] * X[:, k] for j, k in _pairs(d)]
    return jnp.stack(cols, axis=1)


def _lstsq(Phi: jax.Array, Y: jax.Array) -> jax.Array:
    Q, Rm = jnp.linalg.qr(Phi)
    return jax.scipy.linalg.solve_triangular(Rm, Q.T @ Y, lower=False)


def _goodness(Y, Yfit, w):
    sw = jnp.sum(w)
    ybar = jnp.sum(w[:, None] * Y, axis=0) / sw
    ss_tot = jnp.sum(w[:, None] * (Y - ybar) ** 2, axis=0)
    ss_res = jnp.sum(w[:, None] * (Y - Yfit) ** 2, axis=0)
    # round-off: (1e-13)^2 of the data's own weighted sum of squares (relative, any units)
    tiny = 1e-26 * jnp.sum(w[:, None] * Y**2, axis=0)
    const = ss_tot <= tiny
    safe_tot = jnp.where(const, 1.0, ss_tot)
    r2 = jnp.where(const, jnp.where(ss_res <= tiny, 1.0, 0.0), 1.0 - ss_res / safe_tot)
    r2 = jnp.clip(r2, 0.0, 1.0)
    return jnp.sqrt(r2), r2, jnp.sqrt(ss_res / sw)


@float64
def fit_fields(X: jax.Array, u: jax.Array, omega: jax.Array, w: jax.Array):
    """Pure-JAX core of :func:`fit_polynomial_fields` (no checks): X (N, d) from the
    origin, u (N, d), omega (N, r), weights w (N,). Returns ``(fields, R, R2, rms)``."""
    d = X.shape[1]
    L = jnp.maximum(jnp.max(jnp.abs(X)), 1e-300)  # the packing's size; 1e-300: only all X = 0
    Xs = X / L
    sw = jnp.sqrt(w)[:, None]
    cu = _lstsq(sw * _design(Xs, True), sw * u)  # (mu, d), coefficients in scaled X
    cw = _lstsq(sw * _design(Xs, False), sw * omega)  # (1 + d, r)
    a = cu[0]
    grad_u = cu[1 : 1 + d].T / L
    hess = jnp.zeros((d, d, d), X.dtype)
    for q, (j, k) in enumerate(_pairs(d)):
        c = cu[1 + d + q] / L**2
        hess = hess.at[:, j, k].set(c).at[:, k, j].set(c)
    fields = PolynomialFields(
        a=a, grad_u=grad_u, hess_u=hess, omega_mean=cw[0], grad_omega=cw[1:].T / L
    )
    uf, wf = evaluate_fields(fields, X)
    Y = jnp.concatenate([u, omega], axis=1)
    Yf = jnp.concatenate([uf, wf], axis=1)
    R, R2, rms = _goodness(Y, Yf, w)
    return fields, R, R2, rms, uf, wf


@jax.jit
def _fit_fields_jit(X, u, omega, w):
    out = fit_fields(X, u, omega, w)
    return (*out, strain_from_fields(out[0]))


def _as_array(name: str, x, shape: tuple[int, ...]) -> np.ndarray:
    try:
        a = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise FitError(f"{name} must be a numeric array of shape {shape}: {exc}") from exc
    if len(shape) == 2 and shape[1] == 1 and a.shape == (shape[0],):
        a = a.reshape(shape)  # 2D omega given as (N,)
    if a.shape != shape:
        raise FitError(f"{name} must have shape {shape}, got {a.shape}")
    bad = np.flatnonzero(~np.isfinite(a).reshape(shape[0], -1).all(axis=1))
    if len(bad):
        raise FitError(f"{name} has NaN or infinite values at particle(s) {bad[:20].tolist()}")
    return a


@float64(transformable=False, use_instead="jaxgran.fit.fit_fields")
def fit_polynomial_fields(packing: Packing, u, omega, *, weights=None) -> FitResult:
    """Fit a quadratic displacement and a linear rotation field to particle motions.

    Args:
        packing: the packing (positions ``X`` from its origin).
        u: (N, d) particle displacements. omega: (N, r) rotations ((N,) accepted in 2D).
        weights: (N,) non-negative weights of the particles in the least squares (default
            all 1; a zero weight leaves a particle out).

    Returns a :class:`FitResult`: the fields, their strain vector, R and R^2 of each
    component (module docstring).

    Raises:
        FitError: wrong shapes or NaN; fewer weighted particles than monomials (6 for the
            quadratic u in 2D, 10 in 3D); positions that do not determine the monomials.
    """
    if not isinstance(packing, Packing):
        raise TypeError(f"packing must be a Packing, got {type(packing).__name__}")
    N, d = packing.num_particles, packing.dim
    r = rotation_dim(d)
    un = _as_array("u", u, (N, d))
    wn = _as_array("omega", omega, (N, r))
    if weights is None:
        w = np.ones(N)
    else:
        w = _as_array("weights", weights, (N,))
        if (w < 0).any():
            raise FitError(
                f"weights must be non-negative; particle(s) {np.flatnonzero(w < 0)[:20].tolist()}"
            )
    mu, mw = num_monomials(d)
    used = int(np.count_nonzero(w > 0))
    if used < mu:
        raise FitError(
            f"too few particles for the fit: {used} particle(s) with positive weight, but the "
            f"quadratic displacement field has {mu} monomials a component in {d}D (and the "
            f"linear rotation field {mw}); need at least {mu}"
        )
    X = np.asarray(packing.X)
    L = max(np.abs(X).max(), 1e-300)
    Phi = np.sqrt(w)[:, None] * np.asarray(_design(jnp.asarray(X / L), True))
    sv = np.linalg.svd(Phi, compute_uv=False)
    if sv[-1] <= 1e-10 * sv[0]:
        raise FitError(
            f"the {used} weighted particle positions do not determine the {mu} monomials of a "
            f"quadratic field in {d}D (smallest/largest singular value {sv[-1] / sv[0]:.2e}): "
            "are they all on a line (2D) / plane (3D) or a conic?"
        )
    fields, R, R2, rms, uf, wf, strain = _fit_fields_jit(
        jnp.asarray(X), jnp.asarray(un), jnp.asarray(wn), jnp.asarray(w)
    )
    return FitResult(
        fields=fields,
        strain=strain,
        R=R,
        R2=R2,
        rms=rms,
        u_fit=uf,
        omega_fit=wf,
        labels=field_labels(d),
    )
