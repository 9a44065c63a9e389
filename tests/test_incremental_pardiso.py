"""The MKL PARDISO LU of the incremental tangent (jaxgran/incremental/lu.py, issue 13's speed).

Checked against independent answers: the factor's solves (plain, transposed, several
right-hand sides, after an in-place numerical refactorization) against the matrix itself
(residuals relative to |A| |x|); a load path with ``factor="pardiso"`` against the SuperLU
route (the same equilibria: stresses to 1e-10 of the load, the same Newton iterations) on a
cell whose contacts slide (a non-symmetric tangent); the adjoint gradient on the PARDISO
factor (transposed solves) against the forward sweep; two identical PARDISO calls give
identical bits (threaded, in MKL's reproducible mode)."""

import numpy as np
import pytest
import scipy.sparse as sp

from jaxgran.errors import OptionError
from jaxgran.incremental import (
    FrictionalLaw,
    Objective,
    PathTape,
    biaxial,
    isotropic,
    load_path,
    path_gradient,
)
from jaxgran.incremental.lu import SuperLUFactor, lu_factor
from jaxgran.periodic import jittered_hexagonal

pytest.importorskip("pypardiso", reason="the PARDISO route needs pypardiso (jaxgran[pardiso])")

P = 0.01


def _matrix(n=60, seed=0):
    """A structurally symmetric, non-symmetric, diagonally dominant sparse matrix."""
    rng = np.random.default_rng(seed)
    R = sp.random(n, n, density=0.08, random_state=seed, format="csr")
    pattern = ((R + R.T) != 0).astype(float)
    A = pattern.multiply(rng.uniform(-1.0, 1.0, (n, n)))
    A = A + sp.diags(np.abs(A).sum(axis=1).A1 + 1.0)
    return sp.csr_matrix(A)


def _rel_residual(A, x, b):
    return np.linalg.norm(A @ x - b) / (abs(A).max() * np.linalg.norm(x, ord=np.inf) * A.shape[0])


def test_pardiso_factor_solves_plain_transposed_several_and_after_refactor():
    A = _matrix()
    b = np.random.default_rng(1).normal(size=(A.shape[0], 3))
    f = lu_factor(A, "pardiso")
    assert np.abs(A - A.T).max() > 0.1  # non-symmetric values on a symmetric pattern
    assert _rel_residual(A, f.solve(b[:, 0]), b[:, 0]) < 1e-14
    assert _rel_residual(A.T, f.solve(b[:, 0], trans=True), b[:, 0]) < 1e-14
    X = f.solve(b)
    assert X.shape == b.shape and _rel_residual(A, X, b) < 1e-14
    # new values on the same pattern: the kept analysis, a new numerical factor
    A2 = A.copy()
    A2.data = A2.data * np.random.default_rng(2).uniform(0.5, 1.5, A2.nnz)
    A2 = A2 + sp.diags(np.abs(A2).sum(axis=1).A1)
    A2 = sp.csr_matrix(A2)
    assert A2.nnz == A.nnz
    f.refactor(A2)
    assert _rel_residual(A2, f.solve(b[:, 1]), b[:, 1]) < 1e-14
    assert _rel_residual(A2.T, f.solve(b[:, 1], trans=True), b[:, 1]) < 1e-14
    # an unsorted-column copy of the same matrix gives the same factor (sorted, not in place)
    order = np.concatenate(
        [np.arange(A2.indptr[i], A2.indptr[i + 1])[::-1] for i in range(A2.shape[0])]
    )
    perm = sp.csr_matrix((A2.data[order], A2.indices[order], A2.indptr), shape=A2.shape)
    assert not perm.has_sorted_indices
    f.refactor(perm)
    assert not perm.has_sorted_indices  # the caller's arrays are not reordered
    assert _rel_residual(A2, f.solve(b[:, 2]), b[:, 2]) < 1e-14
    # the SuperLU factor of the same matrix agrees
    s = SuperLUFactor(A2)
    x_s, x_p = s.solve(b[:, 2]), f.solve(b[:, 2])
    assert np.linalg.norm(x_s - x_p) <= 1e-12 * np.linalg.norm(x_s)


def test_unknown_factor_name_raises():
    with pytest.raises(OptionError, match="superlu"):
        lu_factor(_matrix(), "umfpack")
    cell = jittered_hexagonal(3, 3, jitter=0.02, seed=1)
    law = FrictionalLaw(kn=1.0, ks=0.5, G=0.01, mu=0.3)
    with pytest.raises(OptionError, match="pardiso"):
        load_path(cell, law, [isotropic(P, steps=1)], factor="mumps")


@pytest.fixture(scope="module")
def runs():
    cell = jittered_hexagonal(4, 4, jitter=0.03, gap_tolerance=0.1, seed=2)
    law = FrictionalLaw(kn=1.0, ks=0.5, G=0.05, mu=0.1)
    path = [isotropic(P, steps=1), biaxial(-0.01, -P, steps=4)]
    out = {}
    for f in ("superlu", "pardiso", "pardiso", "pardiso32"):
        tape = PathTape()
        r = load_path(cell, law, path, gaps="zero", tangent_steps=(), tape=tape, factor=f,
                      sensitivities=("mu", "kn"))  # fmt: skip
        out.setdefault(f, []).append((r, tape))
    return out


def test_pardiso_path_equals_superlu_path(runs):
    (rs, _), (rp, _) = runs["superlu"][0], runs["pardiso"][0]
    assert rp.sliding_fraction[-1] > 0.3  # contacts slide: a non-symmetric tangent
    np.testing.assert_array_equal(rp.iterations, rs.iterations)
    assert np.abs(rp.sigma - rs.sigma).max() <= 1e-10 * P


def test_single_precision_pardiso_path_equals_superlu_path(runs):
    (rs, _), (r32, _) = runs["superlu"][0], runs["pardiso32"][0]
    np.testing.assert_array_equal(r32.iterations, rs.iterations)
    assert np.abs(r32.sigma - rs.sigma).max() <= 1e-10 * P


def test_single_precision_factor_is_a_preconditioner_to_the_tolerance():
    A = _matrix(seed=3)
    b = np.random.default_rng(4).normal(size=A.shape[0])
    f = lu_factor(A, "pardiso32")
    x = f.solve(b)
    assert x.dtype == np.float64
    res = _rel_residual(A, x, b)
    assert 1e-12 < res < 1e-5  # single precision: inexact, but close


def test_two_pardiso_calls_give_identical_bits(runs):
    (a, _), (b, _) = runs["pardiso"]
    np.testing.assert_array_equal(a.sigma, b.sigma)
    np.testing.assert_array_equal(a.iterations, b.iterations)


@pytest.mark.parametrize("factor", ["pardiso", "pardiso32"])
def test_adjoint_on_the_pardiso_factor_equals_the_forward_sweep(runs, factor):
    r, tape = runs[factor][0]
    W = np.random.default_rng(0).normal(size=(r.steps, 2, 2))
    got = path_gradient(tape, Objective.over_steps(sigma=W), ("mu", "kn"))
    for p in ("mu", "kn"):
        fwd = float(np.einsum("sij,sij->", W, r.dsigma[p]))
        scale = np.abs(np.einsum("sij,sij->s", np.abs(W), np.abs(r.dsigma[p]))).max()
        assert abs(got[p] - fwd) <= 1e-8 * scale, p
    assert abs(got["mu"]) > 1e-6 * abs(got["kn"])  # sliding matters
