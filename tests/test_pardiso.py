"""The MKL PARDISO route (issue 15, item 1): ``solver="pardiso"``, optional ``jaxgran[pardiso]``.

Checked against SuperLU (an independent factorization) in 2D and 3D, on a bare matrix and
through ``solve_discrete`` / ``prepare``; a singular system raises SingularSystemError."""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from jaxgran.discrete import (
    SparseOperator,
    assemble,
    prepare,
    solve_discrete,
    solve_operator,
    stiffness_pattern,
)
from jaxgran.errors import SingularSystemError
from jaxgran.law import LinearContactLaw
from jaxgran.packing import Packing
from jaxgran.packings.large import large_random_disks, large_random_spheres

HAVE = importlib.util.find_spec("pypardiso") is not None
needs_pardiso = pytest.mark.skipif(
    not HAVE, reason="pypardiso (Intel MKL PARDISO) is not installed: pip install jaxgran[pardiso]"
)


def _case(d: int):
    p = large_random_disks(150, seed=3) if d == 2 else large_random_spheres(120, seed=3)
    law = LinearContactLaw(kn=1.0, ks=0.4, G=0.05)
    k = 3 if d == 2 else 6
    loads = np.random.default_rng(0).standard_normal((p.num_particles, k))
    return p, law, loads


def _q(sol):
    return np.concatenate([sol.u, sol.omega], axis=1).reshape(-1)


@needs_pardiso
@pytest.mark.parametrize("d", [2, 3])
def test_pardiso_matches_superlu_through_solve_discrete(d):
    p, law, loads = _case(d)
    kw = dict(forces=loads[:, :d], moments=loads[:, d:], warn_imbalance=False)
    ref = solve_discrete(p, law, solver="direct", **kw)
    sol = solve_discrete(p, law, solver="pardiso", **kw)
    q, q_ref = _q(sol), _q(ref)
    assert sol.stats.solver == "pardiso"
    assert "PARDISO" in sol.stats.info and "perturbed pivots=0" in sol.stats.info
    assert "analysis ahead" in sol.stats.info  # run from the block pattern, in a thread
    assert q.dtype == np.float64 and sol.contact_forces.dtype == np.float64
    assert np.linalg.norm(q - q_ref) / np.linalg.norm(q_ref) < 1e-9
    assert sol.stats.residual < 1e-11
    scale = np.abs(sol.contact_forces).max()
    assert np.abs(sol.contact_forces - ref.contact_forces).max() < 1e-9 * scale


@needs_pardiso
def test_pardiso_analysis_starts_before_the_input_checks(monkeypatch):
    """solve_discrete and prepare start PARDISO's analysis before the input checks (it
    overlaps them and the contact blocks) and the factor takes it; a failing check still
    raises its own error."""
    import jaxgran.discrete.prepared as prepared_mod
    import jaxgran.discrete.solve as solve_mod
    from jaxgran.discrete.pardiso import PardisoSolver

    calls = []
    analyse, check = PardisoSolver.analyse, solve_mod._check_supports

    def record(name, f):
        return lambda *a, **k: (calls.append(name), f(*a, **k))[1]

    monkeypatch.setattr(PardisoSolver, "analyse", record("analyse", analyse))
    monkeypatch.setattr(solve_mod, "_check_supports", record("checks", check))
    monkeypatch.setattr(prepared_mod, "_check_supports", record("checks", check))
    p, law, loads = _case(2)
    kw = dict(forces=loads[:, :2], moments=loads[:, 2:], warn_imbalance=False)
    sol = solve_discrete(p, law, solver="pardiso", **kw)
    assert calls == ["analyse", "checks"] and "analysis ahead" in sol.stats.info
    calls.clear()
    a = prepare(p, law, solver="pardiso").solve(**kw)
    assert calls == ["analyse", "checks"] and "analysis ahead" in a.stats.info
    assert np.linalg.norm(_q(a) - _q(sol)) <= 1e-12 * np.linalg.norm(_q(sol))
    # a disk far from the rest (a rattler): the support check raises, the analysis aside
    X = np.vstack([np.asarray(p.positions), [[1e3, 1e3]]])
    R = np.append(np.asarray(p.radii), 0.5)
    lone = Packing.from_arrays(X, R, np.asarray(p.contacts))
    more = np.vstack([loads[:, :2], [[1.0, 0.0]]])
    with pytest.raises(SingularSystemError, match=r"\[150\] have no contact"):
        solve_discrete(lone, law, forces=more, solver="pardiso", warn_imbalance=False)


@needs_pardiso
def test_pardiso_on_a_bare_matrix_and_several_right_hand_sides():
    from jaxgran.discrete.pardiso import PardisoSolver

    p, law, loads = _case(3)
    A = assemble(stiffness_pattern(p), p, law) + 1e-3 * sp.eye(6 * p.num_particles)
    b = loads.reshape(-1)
    x1, _ = solve_operator(SparseOperator(A), b, "direct")
    x2, s2 = solve_operator(SparseOperator(A), b, "pardiso")
    assert s2.solver == "pardiso" and s2.residual < 1e-11 and x2.dtype == np.float64
    assert np.linalg.norm(x1 - x2) / np.linalg.norm(x1) < 1e-10
    fact = PardisoSolver().factor(A)
    B = np.stack([b, 2.0 * b + 1.0], axis=1)
    X = fact.solve(B)
    assert X.shape == B.shape and X.flags.c_contiguous
    assert np.linalg.norm(A @ X - B) / np.linalg.norm(B) < 1e-10
    assert fact.nnz >= sp.triu(A).nnz and fact.perturbed == 0
    fact.free()


@needs_pardiso
def test_pardiso_prepared_solver_reuses_its_factor():
    p, law, loads = _case(2)
    ps = prepare(p, law, solver="pardiso")
    a = ps.solve(loads[:, :2], loads[:, 2:], warn_imbalance=False)
    ref = solve_discrete(
        p, law, forces=loads[:, :2], moments=loads[:, 2:], solver="direct", warn_imbalance=False
    )
    assert np.linalg.norm(_q(a) - _q(ref)) / np.linalg.norm(_q(ref)) < 1e-9
    # new springs, refactored (its own analysis: the update has no analysis ahead)
    law2 = LinearContactLaw(kn=2.0, ks=0.3, G=0.08)
    b = ps.update(law2, refactor=True).solve(loads[:, :2], loads[:, 2:], warn_imbalance=False)
    ref2 = solve_discrete(
        p, law2, forces=loads[:, :2], moments=loads[:, 2:], solver="direct", warn_imbalance=False
    )
    assert np.linalg.norm(_q(b) - _q(ref2)) / np.linalg.norm(_q(ref2)) < 1e-9
    assert "PARDISO" in b.stats.info and "analysis ahead" not in b.stats.info


@needs_pardiso
def test_pardiso_raises_singular_system_error():
    from jaxgran.discrete.pardiso import PardisoSolver

    # a matrix that is not positive definite: zero pivot (a rank-one block) -> PARDISO error -4
    A = sp.csr_matrix(np.array([[1.0, 1.0, 0.0], [1.0, 1.0, 0.0], [0.0, 0.0, 2.0]]))
    with pytest.raises(SingularSystemError, match="not positive definite"):
        PardisoSolver().factor(A)
    # a square of four disks with normal springs and rolling springs but no shear springs,
    # one disk held: each disk is held on its own (two orthogonal normals and G), but the
    # square turns rigidly about the held disk without stretching a spring (a mechanism
    # only the factor or its probe can see)
    X = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    square = Packing.from_arrays(X, 0.5, np.array([[0, 1], [1, 2], [2, 3], [0, 3]]))
    law = LinearContactLaw(kn=1.0, ks=0.0, G=0.05)
    loads = np.random.default_rng(1).standard_normal((4, 2))
    with pytest.raises(SingularSystemError):
        solve_discrete(square, law, forces=loads, fixed=[0], solver="pardiso",
                       warn_imbalance=False)  # fmt: skip
    with pytest.raises(SingularSystemError):
        prepare(square, law, fixed=[0], solver="pardiso")


@needs_pardiso
def test_pardiso_upper_triangle_of_the_block_matrix_and_a_user_permutation():
    from jaxgran.discrete import assemble_bsr, block_pattern
    from jaxgran.discrete.ordering import nested_dissection
    from jaxgran.discrete.pardiso import PardisoFactorization, _bsr_upper

    p, law, loads = _case(2)
    pattern = block_pattern(p)
    A = assemble_bsr(pattern, p, law)  # + a shift on the diagonal: positive definite
    A.data[pattern.diagonal] += 1e-3 * np.abs(A.data).max() * np.eye(3)
    # the upper block triangle PARDISO reads (whole diagonal blocks, then the blocks right
    # of them, columns sorted), entry for entry the blocks of A: with the transposes of the
    # blocks right of the diagonal, the whole of A again
    data, indptr, indices = _bsr_upper(A)
    N = p.num_particles
    rows = np.repeat(np.arange(N), np.diff(indptr))
    assert indptr.dtype == indices.dtype == np.int32 and len(indptr) == N + 1
    assert (indices >= rows).all() and (indices[indptr[:-1]] == np.arange(N)).all()
    inner = np.ones(len(indices), bool)
    inner[indptr[:-1]] = False  # each row's first block
    assert (np.diff(indices)[inner[1:]] > 0).all()  # sorted block columns in every row
    U = sp.bsr_matrix((data.reshape(-1, 3, 3), indices, indptr), shape=A.shape).toarray()
    D = sp.bsr_matrix((data.reshape(-1, 3, 3)[indptr[:-1]], np.arange(N), np.arange(N + 1)),
                      shape=A.shape).toarray()  # fmt: skip
    assert np.array_equal(U + U.T - D, A.toarray())
    # a block row without its diagonal block: no upper block triangle (the CSR route,
    # where the zero diagonal is a zero pivot)
    B = np.arange(1.0, 10.0).reshape(3, 3)
    hole = sp.bsr_matrix((np.stack([B, B.T, np.eye(3)]), [1, 0, 1], [0, 1, 3]), shape=(6, 6))
    assert _bsr_upper(hole) is None
    with pytest.raises(SingularSystemError):
        PardisoFactorization(hole)
    b = loads.reshape(-1)
    x_ref = spla.spsolve(sp.csc_matrix(A), b)
    fact = PardisoFactorization(A)
    assert fact.iparm[36] == 3 and fact.nnz >= len(data)  # BSR input, nnz(L) in entries
    assert np.linalg.norm(fact.solve(b) - x_ref) / np.linalg.norm(x_ref) < 1e-10
    # a geometric nested dissection as the user permutation (dofs of a particle together)
    order = nested_dissection(np.asarray(p.positions), np.asarray(p.contacts))
    perm = (order[:, None] * 3 + np.arange(3)).reshape(-1)
    fp = PardisoFactorization(A, perm=perm)
    assert fp.iparm[4] == 1 and fp.iparm[36] == 0
    assert np.linalg.norm(fp.solve(b) - x_ref) / np.linalg.norm(x_ref) < 1e-10
    with pytest.raises(ValueError, match="perm must have shape"):
        PardisoFactorization(A, perm=perm[:-1])


@needs_pardiso
def test_pardiso_analysis_ahead_is_taken_once_and_only_for_its_structure():
    from jaxgran.discrete import assemble_bsr, block_pattern
    from jaxgran.discrete.pardiso import PardisoSolver

    p, law, loads = _case(2)
    q, _, _ = _case(3)
    pattern = block_pattern(p)
    A = assemble_bsr(pattern, p, law)
    A.data[pattern.diagonal] += 1e-3 * np.abs(A.data).max() * np.eye(3)
    b = loads.reshape(-1)
    x_ref = spla.spsolve(sp.csc_matrix(A), b)
    slv = PardisoSolver()
    ahead = slv.analyse(pattern)
    fact = slv.factor(A, analysis=ahead)
    assert fact.analysis_wait is not None and fact.analysis_wait >= 0
    assert np.linalg.norm(fact.solve(b) - x_ref) / np.linalg.norm(x_ref) < 1e-10
    with pytest.raises(RuntimeError, match="taken already"):
        ahead.take()
    # an analysis of another structure is not used (the factorization runs its own)
    other = slv.analyse(block_pattern(q))
    fact2 = slv.factor(A, analysis=other)
    assert fact2.analysis_wait is None
    assert np.linalg.norm(fact2.solve(b) - x_ref) / np.linalg.norm(x_ref) < 1e-10
