"""Polynomial fit of particle motions (eqns 69-71): exact fields are recovered with R = 1,
R behaves as a correlation coefficient, degenerate inputs fail clearly, and the core is
differentiable."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxgran.conventions import rotation_dim, strain_size
from jaxgran.fit import FitError, field_labels, fit_fields, fit_polynomial_fields
from jaxgran.kinematics import evaluate_fields, fields_from_strain
from jaxgran.packing import Packing


def packing(rng, d, n=40, shift=3.0):
    # centers off the origin on purpose: X is measured from the packing's origin
    pos = rng.uniform(0, 4.0, (n, d)) + shift
    return Packing.from_arrays(pos, 0.5, gap_tolerance=0.3)


@jax.jit
def field_values(eps, w0, a, X):
    return evaluate_fields(fields_from_strain(eps, X.shape[1], omega_mean=w0, a=a), X)


@pytest.mark.parametrize("d", [2, 3])
def test_exact_polynomial_fields_are_recovered_with_R_one(rng, d):
    p = packing(rng, d)
    r = rotation_dim(d)
    eps = rng.normal(size=strain_size(d)) * 1e-3
    w0, a = rng.normal(size=r) * 1e-3, rng.normal(size=d) * 1e-3
    u, w = field_values(jnp.asarray(eps), jnp.asarray(w0), jnp.asarray(a), p.X)
    fit = fit_polynomial_fields(p, u, w)
    np.testing.assert_allclose(fit.strain, eps, rtol=0, atol=1e-12 * np.abs(eps).max())
    np.testing.assert_allclose(fit.fields.a, a, atol=1e-11 * np.abs(a).max())
    np.testing.assert_allclose(fit.fields.omega_mean, w0, atol=1e-11 * np.abs(w0).max())
    np.testing.assert_allclose(fit.R, np.ones(d + r), rtol=1e-10, atol=0)  # dimensionless
    np.testing.assert_allclose(fit.R2, np.ones(d + r), rtol=1e-10, atol=0)
    assert list(fit.goodness_of_fit) == list(field_labels(d))
    assert fit.labels == (("u_x", "u_y", "omega_z") if d == 2 else field_labels(3))
    np.testing.assert_allclose(fit.u_fit, u, atol=1e-12 * np.abs(u).max())


def test_true_second_derivatives_not_eqn_69_coefficients(rng):
    # u_x = x^2 has u_x,xx = 2 (eqn 69 as printed would report its coefficient, 1)
    p = packing(rng, 2)
    X = np.asarray(p.X)
    u = np.c_[X[:, 0] ** 2, np.zeros(len(X))]
    fit = fit_polynomial_fields(p, u, np.zeros(len(X)))
    assert float(fit.fields.hess_u[0, 0, 0]) == pytest.approx(2.0, abs=1e-12)
    assert float(fit.strain[4]) == pytest.approx(2.0, abs=1e-12)  # eps_xxx


def test_R_is_the_correlation_coefficient(rng):
    p = packing(rng, 2, n=60)
    X = np.asarray(p.X)
    N = len(X)
    y = 0.3 * X[:, 0] + 0.1 * X[:, 1] ** 3  # a cubic part the quadratic cannot follow
    noise = rng.normal(size=N) * 0.05
    u = np.c_[y + noise, noise]
    fit = fit_polynomial_fields(p, u, np.zeros(N))
    # by hand: R^2 = 1 - SS_res / SS_tot of the least-squares quadratic
    Phi = np.c_[np.ones(N), X, 0.5 * X[:, 0] ** 2, X[:, 0] * X[:, 1], 0.5 * X[:, 1] ** 2]
    yy = u[:, 0]
    res = yy - Phi @ np.linalg.lstsq(Phi, yy, rcond=None)[0]
    r2 = 1 - res @ res / np.sum((yy - yy.mean()) ** 2)
    assert float(fit.R2[0]) == pytest.approx(r2, rel=1e-12)
    assert float(fit.R[0]) == pytest.approx(np.sqrt(r2), rel=1e-12)
    assert 0.0 <= float(fit.R[1]) < 0.8  # noise only: little correlation
    assert float(fit.R[2]) == 1.0  # omega = 0 everywhere: constant and reproduced


def test_constant_component_has_R_one_and_weights(rng):
    p = packing(rng, 2)
    N = p.num_particles
    u = np.full((N, 2), 0.25)
    fit = fit_polynomial_fields(p, u, np.full(N, -0.1))
    np.testing.assert_allclose(fit.R, [1.0, 1.0, 1.0])
    # a zero-weighted outlier is ignored
    u2 = u.copy()
    u2[3] = [5.0, -5.0]
    w = np.ones(N)
    w[3] = 0.0
    fit2 = fit_polynomial_fields(p, u2, np.zeros(N), weights=w)
    np.testing.assert_allclose(fit2.fields.a, [0.25, 0.25], rtol=1e-12, atol=0)
    np.testing.assert_allclose(fit2.R, [1.0, 1.0, 1.0])


def test_degenerate_inputs_fail_clearly(rng):
    p = Packing.from_arrays(rng.uniform(0, 3, (5, 2)), 0.2, contacts=np.zeros((0, 2)))
    with pytest.raises(FitError, match=r"5 particle\(s\).*6 monomials"):
        fit_polynomial_fields(p, np.zeros((5, 2)), np.zeros((5, 1)))
    p3 = Packing.from_arrays(rng.uniform(0, 3, (9, 3)), 0.2, contacts=np.zeros((0, 2)))
    with pytest.raises(FitError, match=r"9 particle\(s\).*10 monomials"):
        fit_polynomial_fields(p3, np.zeros((9, 3)), np.zeros((9, 3)))
    # all on a line: the monomials are not determined
    line = np.c_[np.linspace(0, 5, 12), np.linspace(0, 2.5, 12)]
    pl = Packing.from_arrays(line, 0.1, contacts=np.zeros((0, 2)), volume=1.0)
    with pytest.raises(FitError, match="line"):
        fit_polynomial_fields(pl, np.zeros((12, 2)), np.zeros(12))
    pk = packing(rng, 2)
    with pytest.raises(FitError, match="shape"):
        fit_polynomial_fields(pk, np.zeros((3, 2)), np.zeros(pk.num_particles))
    bad = np.zeros((pk.num_particles, 2))
    bad[4, 1] = np.nan
    with pytest.raises(FitError, match="particle"):
        fit_polynomial_fields(pk, bad, np.zeros(pk.num_particles))


def test_fit_core_is_differentiable(rng):
    p = packing(rng, 2)
    N = p.num_particles
    u = jnp.asarray(rng.normal(size=(N, 2)))
    w = jnp.asarray(rng.normal(size=(N, 1)))

    @jax.jit
    def gradx(uu):
        return fit_fields(p.X, uu, w, jnp.ones(N))[0].grad_u[0, 0]

    g = jax.jit(jax.grad(gradx))(u)
    # the fit is linear in u: the gradient is the row of the pseudo-inverse, and a
    # directional derivative matches a finite difference exactly
    du = jnp.asarray(rng.normal(size=(N, 2)))
    fd = gradx(u + du) - gradx(u)
    assert float(jnp.sum(g * du)) == pytest.approx(float(fd), rel=1e-10)
