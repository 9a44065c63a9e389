"""The compiled multicolour block Gauss-Seidel smoother of the AMG V-cycle (issue 15, item 1,
third pass): jaxgran/discrete/amg_kernels.py and ``AMGSolver(smoother=...)``."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import scipy.sparse as sp

from jaxgran.discrete import (
    SparseOperator,
    amg_kernels,
    assemble_bsr,
    block_pattern,
    prepare,
    solve_discrete,
)
from jaxgran.discrete.amg import AMGSolver, v_cycle
from jaxgran.errors import MissingDependencyError, OptionError, SingularSystemError
from jaxgran.law import LinearContactLaw
from jaxgran.packings import square_disks
from jaxgran.packings.large import large_random_disks, large_random_spheres

NUMBA = "the compiled smoother needs numba (the fast extra, part of the test extra)"
LAW = LinearContactLaw(kn=1.0, ks=0.5, G=0.05)
#: a small AMG with a real hierarchy (a low max_coarse), the compiled smoother
COMPILED = AMGSolver(tol=1e-10, max_coarse=30, smoother="compiled")


def _packing(d, n=400, seed=0):
    return (large_random_disks if d == 2 else large_random_spheres)(n, seed=seed)


def _matrix(p):
    """The stiffness matrix of packing p, BSR (k, k), made regular by a small shift
    (``1e-3`` of its largest diagonal entry: the rigid-body modes are no longer free)."""
    bp = block_pattern(p)
    k = bp.dofs_per_particle
    K = assemble_bsr(bp, p, LAW)
    shift = 1e-3 * float(K.diagonal().max())
    return sp.bsr_matrix(K + shift * sp.eye(bp.size), blocksize=(k, k))


def _loads(p, seed=1):
    f = np.random.default_rng(seed).standard_normal((p.num_particles, p.dim))
    return f - f.mean(axis=0)


def _coupled(A):
    """(row, column) block indices of A's stored off-diagonal blocks."""
    rows = np.repeat(np.arange(A.shape[0] // A.blocksize[0]), np.diff(A.indptr))
    off = rows != A.indices
    return rows[off], A.indices[off]


@pytest.mark.parametrize("parts", [2, 3])
@pytest.mark.parametrize("d", [2, 3])
def test_sweep_order_runs_only_uncoupled_rows_at_once(d, parts):
    """Every block row once; within a phase no two parts are coupled; within a boundary
    phase (a colour) no two rows at all; phase 0 is each part's rows in natural order."""
    pytest.importorskip("numba", reason=NUMBA)
    A = _matrix(_packing(d))
    nb = A.shape[0] // A.blocksize[0]
    rows, cut = amg_kernels.sweep_order(A, parts)
    assert np.array_equal(np.sort(rows), np.arange(nb)) and cut.shape[1] == parts + 1
    assert cut[0, 0] == 0 and cut[-1, -1] == nb and np.all(cut[1:, 0] == cut[:-1, -1])
    phase, part = np.empty(nb, dtype=np.int64), np.empty(nb, dtype=np.int64)
    for q in range(cut.shape[0]):
        for s in range(parts):
            phase[rows[cut[q, s] : cut[q, s + 1]]], part[rows[cut[q, s] : cut[q, s + 1]]] = q, s
    i, j = _coupled(A)
    same = phase[i] == phase[j]
    assert same.any() and np.all(part[i][same] == part[j][same])  # parts uncoupled
    assert np.all(phase[i][same] == 0)  # a boundary colour: no two coupled rows
    assert cut.shape[0] >= 3  # the boundary needs colours
    for s in range(parts):
        assert np.all(np.diff(rows[cut[0, s] : cut[0, s + 1]]) > 0)
    # one part: lexicographic
    rows1, cut1 = amg_kernels.sweep_order(A, 1)
    assert np.array_equal(rows1, np.arange(nb)) and cut1.tolist() == [[0, nb]]


def test_colouring_is_proper_and_covers_every_row():
    pytest.importorskip("numba", reason=NUMBA)
    A = _matrix(_packing(3))
    G = amg_kernels._graph(A)
    colour = amg_kernels.colouring(G)
    assert colour.min() == 0 and colour.max() >= 1
    i, j = _coupled(A)
    assert np.all(colour[i] != colour[j])
    assert np.all(colour <= np.diff(G.indptr) - 1)  # greedy: at most its neighbours


def _reference_sweep(A, x, b, rows):
    """Sequential block Gauss-Seidel over the block rows ``rows`` in that order (numpy)."""
    k = A.blocksize[0]
    X, Bv = x.reshape(-1, k).copy(), b.reshape(-1, k)
    for i in rows:
        lo, hi = A.indptr[i], A.indptr[i + 1]
        r = Bv[i] - np.einsum("pae,pe->a", A.data[lo:hi], X[A.indices[lo:hi]])
        D = A.data[lo:hi][A.indices[lo:hi] == i][0]
        X[i] += np.linalg.solve(D, r)
    return X.ravel()


@pytest.mark.parametrize(("mode", "threads"), [("prange", 2), ("threads", 2), ("threads", 3)])
@pytest.mark.parametrize("d", [2, 3])
def test_compiled_sweep_is_block_gauss_seidel_in_its_order(d, mode, threads):
    pytest.importorskip("numba", reason=NUMBA)
    A = _matrix(_packing(d))
    rng = np.random.default_rng(2)
    b, x0 = rng.standard_normal(A.shape[0]), rng.standard_normal(A.shape[0])
    for sweep in ("forward", "backward"):
        # min_rows=0: the two-thread path even on this small matrix
        gs = amg_kernels.BlockGS(A, sweep, threads, mode, min_rows=0, max_boundary=1.0)
        assert gs.threads == threads and gs.phases >= 3
        x = x0.copy()
        gs(A, x, b)
        ref = _reference_sweep(A, x0, b, gs.rows if sweep == "forward" else gs.rows[::-1])
        assert np.abs(x - ref).max() <= 1e-13 * np.abs(ref).max()
    # one thread: pyamg's lexicographic block Gauss-Seidel
    from pyamg.relaxation.relaxation import block_gauss_seidel

    gs = amg_kernels.BlockGS(A, "backward", threads=1, mode=mode)
    x, ref = x0.copy(), x0.copy()
    gs(A, x, b)
    block_gauss_seidel(A, ref, b, blocksize=A.blocksize[0], sweep="backward")
    assert np.abs(x - ref).max() <= 1e-13 * np.abs(ref).max()


@pytest.mark.parametrize("d", [2, 3])
def test_compiled_v_cycle_is_symmetric(d):
    pytest.importorskip("numba", reason=NUMBA)
    p = _packing(d)
    A = _matrix(p)
    slv = COMPILED.with_packing(np.asarray(p.positions), d)
    ml = slv.setup(A)
    assert len(ml.levels) >= 3
    assert all(isinstance(L.presmoother, amg_kernels.BlockGS) for L in ml.levels[:-1])
    amg_kernels.install(
        ml, 2, min_rows=0, max_boundary=1.0
    )  # the two-thread order on the small levels too
    assert ml.levels[0].presmoother.threads == 2
    M = v_cycle(ml)
    rng = np.random.default_rng(3)
    x, y = rng.standard_normal((2, A.shape[0]))
    Mx, My = M @ x, M @ y
    assert abs(x @ My - y @ Mx) <= 1e-12 * np.linalg.norm(x) * np.linalg.norm(My)
    assert x @ Mx > 0 and y @ My > 0  # positive definite, as CG needs
    # not pyamg's (lexicographic) cycle: the two-part order is a different smoother
    ref = (
        AMGSolver(max_coarse=30, smoother="pyamg").with_packing(np.asarray(p.positions), d).setup(A)
    )
    assert np.abs(v_cycle(ref) @ x - Mx).max() > 1e-6 * np.abs(Mx).max()


@pytest.mark.parametrize("d", [2, 3])
def test_compiled_amg_cg_solves_a_packing_as_the_direct_solver(d):
    pytest.importorskip("numba", reason=NUMBA)
    p = _packing(d, n=600)
    kw = dict(forces=_loads(p), tol=1e-10, warn_imbalance=False)
    ref = solve_discrete(p, LAW, solver="direct", **kw)
    sol = solve_discrete(p, LAW, solver=COMPILED, **kw)
    q = np.concatenate([sol.u, sol.omega], axis=1)
    q_ref = np.concatenate([ref.u, ref.omega], axis=1)
    assert sol.stats.residual <= 1e-10 and "compiled smoother" in sol.stats.info
    assert np.linalg.norm(q - q_ref) <= 1e-7 * np.linalg.norm(q_ref)
    base = solve_discrete(
        p, LAW, solver=AMGSolver(tol=1e-10, max_coarse=30, smoother="pyamg"), **kw
    )
    assert "compiled smoother" not in base.stats.info
    # lexicographic Gauss-Seidel either way here (one thread a level): as many iterations
    assert abs(sol.stats.iterations - base.stats.iterations) <= 1


def test_changed_packing_gets_a_new_colouring():
    """A hierarchy set up on another packing's matrix (other contacts): its own colouring,
    not a stale one, and the right answer."""
    pytest.importorskip("numba", reason=NUMBA)
    p1, p2 = _packing(3, seed=0), _packing(3, seed=5)
    A1, A2 = _matrix(p1), _matrix(p2)
    assert A1.shape != A2.shape or not np.array_equal(A1.indices, A2.indices)
    s1 = COMPILED.with_packing(np.asarray(p1.positions), 3)
    s2 = COMPILED.with_packing(np.asarray(p2.positions), 3)
    ml1, ml2 = s1.setup(A1, keep=True), s2.setup(A2, keep=True)
    amg_kernels.install(ml1, 2, min_rows=0, max_boundary=1.0)
    amg_kernels.install(ml2, 2, min_rows=0, max_boundary=1.0)
    r2, c2 = amg_kernels.sweep_order(ml2.levels[0].A, 2)
    assert np.array_equal(ml2.levels[0].presmoother.rows, r2)
    assert np.array_equal(ml2.levels[0].presmoother.cut, c2)
    b = np.random.default_rng(4).standard_normal(A2.shape[0])
    x, st = s2.solve(SparseOperator(A2), b, hierarchy=ml2)
    assert st.residual <= 1e-10
    assert np.linalg.norm(A2 @ x - b) <= 1e-10 * np.linalg.norm(b)
    # the same packing, other springs: a reused hierarchy (same aggregates), new smoothers
    A1b = _matrix(p1) * 3.0
    ml1b = s1.setup(A1b, keep=True, reuse=ml1)
    assert ml1b.levels[0].presmoother is not ml1.levels[0].presmoother
    b1 = np.random.default_rng(5).standard_normal(A1.shape[0])
    x1, st1 = s1.solve(SparseOperator(A1b), b1, hierarchy=ml1b)
    assert np.linalg.norm(A1b @ x1 - b1) <= 1e-10 * np.linalg.norm(b1)


def test_prepared_update_with_the_compiled_smoother():
    """``PreparedSolver.update`` (setup with reuse) keeps working with the compiled path."""
    pytest.importorskip("numba", reason=NUMBA)
    p = _packing(2, n=500)
    kw = dict(forces=_loads(p), tol=1e-10, warn_imbalance=False)
    prep = prepare(p, LAW, solver=COMPILED, tol=1e-10)
    law2 = LinearContactLaw(kn=2.0, ks=0.3, G=0.1)
    prep2 = prep.update(law=law2, refactor=True)  # the hierarchy set up again, reused
    sol = prep2.solve(forces=kw["forces"], warn_imbalance=False)
    ref = solve_discrete(p, law2, solver="direct", **kw)
    q = np.concatenate([sol.u, sol.omega], axis=1)
    q_ref = np.concatenate([ref.u, ref.omega], axis=1)
    assert np.linalg.norm(q - q_ref) <= 1e-7 * np.linalg.norm(q_ref)


def test_singular_system_still_raises_on_the_compiled_path(monkeypatch):
    """A square lattice with central springs only (ks = 0) shears freely: AMG-CG with the
    compiled smoother runs (installed once) and stops at the blow-up, a mechanism."""
    pytest.importorskip("numba", reason=NUMBA)
    installed = []
    real = amg_kernels.install
    monkeypatch.setattr(amg_kernels, "install", lambda *a, **k: installed.append(real(*a, **k)))
    p = square_disks(20, 20)
    law = LinearContactLaw(kn=1.0, ks=0.0, G=0.05)
    with pytest.raises(SingularSystemError) as info:
        solve_discrete(p, law, forces=_loads(p), solver=COMPILED, warn_imbalance=False)
    assert info.value.kind == "mechanism" and len(installed) == 1 and installed[0]
    # no rotation stiffness at all: found before the hierarchy, as on pyamg's path
    free = LinearContactLaw(kn=1.0, ks=0.0, G=0.0)
    with pytest.raises(SingularSystemError, match="no stiffness"):
        solve_discrete(p, free, forces=_loads(p), solver=COMPILED, warn_imbalance=False)


def test_without_numba_auto_falls_back_and_compiled_raises(monkeypatch):
    p = _packing(2)
    A = _matrix(p)
    slv = AMGSolver(max_coarse=30).with_packing(np.asarray(p.positions), 2)
    monkeypatch.setattr(amg_kernels, "AUTO_MIN_ROWS", 0)  # auto: even this small one
    monkeypatch.setattr(amg_kernels, "available", lambda: False)  # as without numba
    ml = dataclasses.replace(slv, smoother="auto").setup(A)
    assert not any(isinstance(L.presmoother, amg_kernels.BlockGS) for L in ml.levels[:-1])
    with pytest.raises(MissingDependencyError, match="numba"):
        dataclasses.replace(slv, smoother="compiled").setup(A)
    monkeypatch.undo()
    # auto on a small system (under AUTO_MIN_ROWS block rows): pyamg's smoother
    ml = dataclasses.replace(slv, smoother="auto").setup(A)
    assert not isinstance(ml.levels[0].presmoother, amg_kernels.BlockGS)
    assert slv.smoother == "auto"  # the default
    with pytest.raises(OptionError, match="'pyamg', 'compiled' or 'auto'"):
        dataclasses.replace(slv, smoother="fast").setup(A)
    with pytest.raises(OptionError, match="smoother_mode"):
        dataclasses.replace(slv, smoother="auto", smoother_mode="omp").setup(A)
    if amg_kernels.available():  # auto with numba on a large enough system: compiled
        monkeypatch.setattr(amg_kernels, "AUTO_MIN_ROWS", 0)
        ml = dataclasses.replace(slv, smoother="auto").setup(A)
        assert isinstance(ml.levels[0].presmoother, amg_kernels.BlockGS)


@pytest.mark.parametrize("threads", [1, 2])
def test_compiled_bsr_products_equal_scipys(threads):
    """A level's A, and its prolongation P and restriction R (rectangular blocks)."""
    pytest.importorskip("numba", reason=NUMBA)
    p = _packing(3)
    A = _matrix(p)
    ml = COMPILED.with_packing(np.asarray(p.positions), 3).setup(A)
    rng = np.random.default_rng(6)
    for M in (A, ml.levels[0].P, ml.levels[0].R):
        assert M.format == "bsr"
        x = rng.standard_normal(M.shape[1])
        y, ref = amg_kernels.BSRProduct(M, threads)(x), M @ x
        assert np.abs(y - ref).max() <= 1e-13 * np.abs(M).max() * np.abs(x).sum()
