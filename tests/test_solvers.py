"""The linear solvers behind one interface (issue 5): direct (SuperLU), cholmod, amg, cg."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp

from jaxgran.discrete import (
    BlockPattern,
    SparseOperator,
    assemble,
    assemble_bsr,
    block_pattern,
    dense_stiffness,
    get_solver,
    solve_discrete,
    solve_operator,
    stiffness_pattern,
)
from jaxgran.discrete.amg import AMGSolver, rigid_body_modes, v_cycle
from jaxgran.discrete.assembly import contact_blocks, particle_blocks, stiffness_diagonal
from jaxgran.discrete.cholmod import CholmodSolver
from jaxgran.errors import ConvergenceError, MissingDependencyError
from jaxgran.law import LinearContactLaw
from jaxgran.packing import Packing
from jaxgran.packings.large import large_random_disks, large_random_spheres

SOLVERS = ["direct", "cholmod", "amg", "cg"]


def _scaling_module():
    path = Path(__file__).resolve().parents[1] / "benchmarks" / "scaling.py"
    spec = importlib.util.spec_from_file_location("_jaxgran_bench_scaling", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _case(d: int):
    if d == 2:
        p = large_random_disks(150, seed=3)
        law = LinearContactLaw(kn=1.0, ks=0.4, G=0.05)
    else:
        p = large_random_spheres(120, seed=3)
        law = LinearContactLaw(kn=1.0, ks=0.4, G=0.05)
    rng = np.random.default_rng(0)
    k = 3 if d == 2 else 6
    loads = rng.standard_normal((p.num_particles, k))
    return p, law, loads


def _dense_reference(p, law, loads, constrained):
    K = dense_stiffness(p, law)
    free = ~constrained.reshape(-1)
    q = np.zeros(K.shape[0])
    q[free] = np.linalg.solve(K[np.ix_(free, free)], loads.reshape(-1)[free])
    return q


@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("solver", SOLVERS)
def test_every_solver_agrees_with_the_dense_solution(d, solver):
    p, law, loads = _case(d)
    dd = p.dim
    sol = solve_discrete(
        p,
        law,
        forces=loads[:, :dd],
        moments=loads[:, dd:],
        solver=solver,
        tol=1e-12,
        warn_imbalance=False,
    )
    q_ref = _dense_reference(p, law, loads, sol.constrained)
    q = np.concatenate([sol.u, sol.omega], axis=1).reshape(-1)
    assert sol.stats.solver == solver
    assert np.linalg.norm(q - q_ref) / np.linalg.norm(q_ref) < 1e-8
    assert sol.stats.residual < 1e-8
    assert sol.stats.iterations >= 1


def test_amg_reports_iterations_and_residual_and_uses_rigid_body_modes():
    p, law, loads = _case(2)
    K = assemble(stiffness_pattern(p), p, law)
    A = K + 1e-6 * sp.eye(K.shape[0])  # SPD without supports
    b = loads.reshape(-1)
    B = rigid_body_modes(np.asarray(p.positions))
    assert B.shape == (3 * p.num_particles, 3)
    # the rigid-body modes are (numerically) in the null space of K
    assert np.abs(K @ B).max() < 1e-12 * np.abs(K).max() * np.abs(B).max()
    slv = AMGSolver(tol=1e-10).with_packing(p.positions, 2)
    x, st = slv.solve(SparseOperator(A), b)
    assert st.converged and 1 <= st.iterations < 200
    assert np.linalg.norm(A @ x - b) / np.linalg.norm(b) == pytest.approx(st.residual)
    assert st.residual <= 1e-9


@pytest.mark.parametrize("d", [2, 3])
def test_bsr_assembly_equals_the_csr_assembly(d):
    p, _, _ = _case(d)
    # a rattler (no contact: an all-zero diagonal block) and per-contact constants
    X = np.concatenate([np.asarray(p.positions), np.full((1, d), 1e3)])
    R = np.concatenate([np.asarray(p.radii), [1.0]])
    p = Packing.from_arrays(X, R, np.asarray(p.contacts))
    kn = np.exp(np.random.default_rng(2).standard_normal(p.num_contacts))
    law = LinearContactLaw(kn=kn, ks=0.3, G=0.07)
    K = assemble(stiffness_pattern(p), p, law)
    bp = block_pattern(p)
    Kb = assemble_bsr(bp, p, law)
    k = 3 if d == 2 else 6
    assert Kb.format == "bsr" and Kb.blocksize == (k, k)
    assert bp.num_blocks == p.num_particles + 2 * p.num_contacts and Kb.nnz == K.nnz
    assert abs(Kb.tocsr() - K).max() <= 1e-14 * abs(K).max()
    assert np.all(Kb.data[bp.diagonal[-1]] == 0.0)  # the rattler's block
    # block columns sorted in each block row; the contact blocks where the contacts say
    rows = bp.block_rows()
    assert np.all((np.diff(bp.indices) > 0) | (np.diff(rows) > 0))
    a, b = np.asarray(p.contacts).T
    assert np.array_equal(rows[bp.off_ab], a) and np.array_equal(bp.indices[bp.off_ab], b)
    assert np.array_equal(rows[bp.off_ba], b) and np.array_equal(bp.indices[bp.off_ba], a)
    with pytest.raises(ValueError, match="block_pattern"):
        assemble_bsr(block_pattern(_case(d)[0]), p, law)
    # the particles' own blocks (the checks' and the BSR's diagonal): K's, summed once
    blocks = contact_blocks(p, law)
    own = particle_blocks(p, blocks)
    N = p.num_particles
    dense = K.toarray().reshape(N, k, N, k)[np.arange(N), :, np.arange(N), :]
    assert np.abs(own - dense).max() <= 1e-14 * np.abs(dense).max()
    diag = stiffness_diagonal(p, law, blocks=blocks).reshape(N, k)
    assert np.abs(np.einsum("nii->ni", own) - diag).max() <= 1e-14 * np.abs(diag).max()
    again = assemble_bsr(bp, p, law, blocks=blocks, own=own)
    assert np.array_equal(again.data, Kb.data)


@pytest.mark.parametrize("d", [2, 3])
def test_amg_on_blocks_with_partial_supports_agrees_with_dense(d):
    """Held particles and single prescribed dofs masked inside the (k, k) blocks; the
    block pattern reused through ``pattern=``."""
    p, law, loads = _case(d)
    dd = p.dim
    prescribed = {(5, 0): 0.01, (9, dd): -0.02, (17, 1): 0.0}
    kw = dict(
        forces=loads[:, :dd],
        moments=loads[:, dd:],
        fixed=[0, 1],
        prescribed=prescribed,
        tol=1e-12,
        warn_imbalance=False,
    )
    bp = block_pattern(p)
    sol = solve_discrete(p, law, solver="amg", pattern=bp, **kw)
    ref = solve_discrete(p, law, solver="direct", **kw)
    q = np.concatenate([sol.u, sol.omega], axis=1)
    q_ref = np.concatenate([ref.u, ref.omega], axis=1)
    assert np.abs(q - q_ref).max() <= 1e-8 * np.abs(q_ref).max()
    for (i, j), v in prescribed.items():
        assert q[i, j] == v
    assert np.abs(sol.reactions - ref.reactions).max() <= 1e-7 * np.abs(ref.reactions).max()
    assert isinstance(bp, BlockPattern) and sol.stats.residual < 1e-11
    # AMG keeps a BSR matrix as it is (no conversion), and converts CSR to blocks
    slv = AMGSolver().with_packing(p.positions, dd)
    Kb = assemble_bsr(bp, p, law)
    assert slv._matrix(Kb) is Kb
    assert slv._matrix(Kb.tocsr()).blocksize == Kb.blocksize


@pytest.mark.parametrize("d", [2, 3])
def test_lean_v_cycle_equals_pyamgs_preconditioner(d):
    """v_cycle skips pyamg's residual norms, not any work of the cycle: the same numbers."""
    p, law, loads = _case(d)
    bp = block_pattern(p)
    k = bp.dofs_per_particle
    A = sp.bsr_matrix(assemble_bsr(bp, p, law) + 1e-6 * sp.eye(bp.size), blocksize=(k, k))
    ml = AMGSolver(max_coarse=30).with_packing(p.positions, d).setup(A)
    assert len(ml.levels) >= 2
    r = loads.reshape(-1)
    ref = ml.aspreconditioner(cycle="V") @ r
    assert np.abs(v_cycle(ml) @ r - ref).max() <= 1e-13 * np.abs(ref).max()


def test_rigid_body_modes_3d_are_null_vectors():
    p, law, _ = _case(3)
    K = assemble(stiffness_pattern(p), p, law)
    B = rigid_body_modes(np.asarray(p.positions))
    assert B.shape == (6 * p.num_particles, 6)
    assert np.abs(K @ B).max() < 1e-12 * np.abs(K).max() * np.abs(B).max()


def test_amg_that_cannot_converge_raises_or_flags():
    p, law, loads = _case(2)
    A = assemble(stiffness_pattern(p), p, law) + 1e-6 * sp.eye(3 * p.num_particles)
    b = loads.reshape(-1)
    with pytest.raises(ConvergenceError) as exc:
        AMGSolver(tol=1e-12, maxiter=1, max_coarse=10).solve(SparseOperator(A), b)
    assert exc.value.iterations == 1
    assert exc.value.residual > 1e-12
    x, st = AMGSolver(tol=1e-12, maxiter=1, max_coarse=10, raise_on_failure=False).solve(
        SparseOperator(A), b
    )
    assert st.status == "failed" and st.iterations == 1 and st.residual > 1e-12
    with pytest.raises(ConvergenceError):
        solve_discrete(
            p,
            law,
            forces=loads[:, :2],
            solver=AMGSolver(tol=1e-12, maxiter=1, max_coarse=10),
            warn_imbalance=False,
        )


def test_cholmod_matches_superlu_on_a_matrix():
    p, law, loads = _case(3)
    A = assemble(stiffness_pattern(p), p, law) + 1e-3 * sp.eye(6 * p.num_particles)
    b = loads.reshape(-1)
    x1, s1 = solve_operator(SparseOperator(A), b, "direct")
    x2, s2 = CholmodSolver().solve(SparseOperator(A), b)
    assert s2.solver == "cholmod" and s2.residual < 1e-11
    assert np.linalg.norm(x1 - x2) / np.linalg.norm(x1) < 1e-10


def test_get_solver_names_and_auto():
    assert get_solver("direct").name == "direct"
    assert get_solver("cholmod").name == "cholmod"
    assert get_solver("amg", tol=1e-9, maxiter=7).maxiter == 7
    assert get_solver("cg").name == "cg"
    if importlib.util.find_spec("pypardiso") is not None:
        assert get_solver("pardiso").name == "pardiso"
    with pytest.raises(ValueError, match="unknown solver.*'pardiso'"):
        get_solver("lu")


@pytest.mark.parametrize(
    "backend, installed, size, dim, expected",
    [
        ("cpu", {"amg", "cholmod"}, 100, 2, "direct"),
        ("cpu", {"amg", "cholmod"}, 300_000, 2, "direct"),  # the threshold itself is small
        ("cpu", {"amg", "cholmod"}, 300_001, 2, "amg"),
        ("cpu", {"amg", "cholmod"}, 10**5, 2, "direct"),
        ("cpu", {"amg", "cholmod"}, 10**5, 3, "amg"),
        ("cpu", {"amg", "cholmod"}, 20_000, 3, "direct"),
        ("cpu", {"cholmod"}, 10**7, 2, "cholmod"),
        ("cpu", {"amg", "cholmod", "pardiso"}, 300_001, 2, "pardiso"),
        ("cpu", {"amg", "cholmod", "pardiso"}, 100_001, 2, "pardiso"),
        ("cpu", {"amg", "cholmod", "pardiso"}, 100_000, 2, "direct"),
        ("cpu", {"amg", "cholmod", "pardiso"}, 10**5, 3, "amg"),
        ("cpu", {"pardiso"}, 10**5, 3, "direct"),
        ("cpu", set(), 10**7, 2, "direct"),
        ("gpu", {"amg", "cholmod"}, 100, 2, "cg"),
        ("gpu", set(), 10**7, 3, "cg"),
    ],
)
def test_auto_solver_choice(monkeypatch, backend, installed, size, dim, expected):
    """The documented rule of "auto": cg on an accelerator; on a CPU in 2D pardiso above
    AUTO_PARDISO (1e5) unknowns when installed; else amg, else cholmod, else direct above
    AUTO_LARGE[dim] unknowns (2e4 in 3D, 3e5 in 2D), direct below."""
    import jaxgran.discrete.solvers as solvers

    monkeypatch.setattr(solvers, "available", lambda name: name in installed)
    monkeypatch.setattr(solvers.jax, "default_backend", lambda: backend)
    monkeypatch.setattr(solvers, "_pypardiso", lambda: None)  # "installed" without the wheel
    assert get_solver("auto", size=size, dim=dim).name == expected


def test_missing_optional_package_raises_missing_dependency(monkeypatch):
    import builtins

    real = builtins.__import__

    def fake(name, *args, **kwargs):
        if name in ("pyamg", "cholespy", "pypardiso"):
            raise ImportError(f"No module named {name!r}")
        return real(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", fake)
    real_spec = importlib.util.find_spec  # pypardiso is found, not imported (its import is slow)
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda n, *a: None if n == "pypardiso" else real_spec(n, *a)
    )
    with pytest.raises(MissingDependencyError, match=r"pip install jaxgran\[amg\]"):
        get_solver("amg")
    with pytest.raises(MissingDependencyError, match=r"pip install jaxgran\[cholmod\]"):
        get_solver("cholmod")
    with pytest.raises(MissingDependencyError, match=r"pip install jaxgran\[pardiso\]"):
        get_solver("pardiso")


@pytest.mark.parametrize("d", [2, 3])
def test_numpy_baseline_assembly_equals_assemble(d):
    p, law, _ = _case(d)
    law = LinearContactLaw(
        kn=np.linspace(1.0, 2.0, p.num_contacts),
        ks=0.4,
        G=np.linspace(0.01, 0.1, p.num_contacts),
    )
    mod = _scaling_module()
    K0 = assemble(stiffness_pattern(p), p, law)
    K1 = mod.numpy_assemble(p, law)
    assert abs(K0 - K1).max() <= 1e-12 * abs(K0).max()


def test_large_generators_are_deterministic_and_sized():
    p1 = large_random_disks(2000, seed=5)
    p2 = large_random_disks(2000, seed=5)
    assert np.array_equal(np.asarray(p1.contacts), np.asarray(p2.contacts))
    assert 1990 <= p1.num_particles <= 2000
    z = 2 * p1.num_contacts / p1.num_particles
    assert z == pytest.approx(5.0, abs=0.05)
    s = large_random_spheres(2000, seed=5)
    assert 2 * s.num_contacts / s.num_particles == pytest.approx(6.0, abs=0.1)
    p3 = large_random_disks(2000, seed=6)
    assert not np.array_equal(np.asarray(p1.positions), np.asarray(p3.positions))


def test_amg_threaded_products_give_the_same_solve(monkeypatch):
    """AMGSolver(threads=2) splits the large products into row blocks run in threads
    (RowSplit): the same iterations and the same solution to round-off; RowSplit's
    product equals A @ x for CSR and BSR."""
    from concurrent.futures import ThreadPoolExecutor

    from jaxgran.discrete.amg import RowSplit

    p = large_random_disks(3000, seed=1)
    law = LinearContactLaw(kn=1.0, ks=0.4, G=0.05)
    K = assemble_bsr(block_pattern(p), p, law)
    n = K.shape[0]
    A = sp.bsr_matrix(K + 1e-3 * K.diagonal().max() * sp.identity(n), blocksize=(3, 3))
    x = np.random.default_rng(0).standard_normal(n)
    with ThreadPoolExecutor(2) as ex:
        for M in (A, A.tocsr()):
            for parts in (2, 3):
                y = RowSplit(M, parts).dot(x, ex)
                np.testing.assert_allclose(y, M @ x, rtol=0, atol=1e-13 * np.abs(M @ x).max())
    base = AMGSolver(tol=1e-10, max_coarse=50).with_packing(np.asarray(p.X), 2)
    ml = base.setup(A)
    import jaxgran.discrete.amg as amg_mod

    x1, s1 = base.solve(SparseOperator(A), x, hierarchy=ml)
    monkeypatch.setattr(amg_mod, "THREAD_MIN_NNZ", 0)  # split every level, whatever its size
    x2, s2 = AMGSolver(**{**base.__dict__, "threads": 2}).solve(SparseOperator(A), x, hierarchy=ml)
    assert s1.iterations == s2.iterations
    assert np.abs(x1 - x2).max() <= 1e-9 * np.abs(x1).max()
