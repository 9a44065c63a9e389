"""The accelerator route (issue 15, item 3) on the CPU: the matrix-free operators equal the
assembled matrix, the block Jacobi preconditioner inverts each particle's block, block CG
gives the direct answer with supports and prescribed motions, a mechanism raises
SingularSystemError, and the benchmark records its device."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxgran.discrete import (
    assemble,
    contact_blocks,
    solve_discrete,
    stiffness_diagonal,
    stiffness_pattern,
)
from jaxgran.discrete.assembly import _law_arrays
from jaxgran.discrete.gpu import BlockCGSolver, block_jacobi_inverse, pair_block_operator
from jaxgran.discrete.prepared import prepare
from jaxgran.errors import SingularSystemError
from jaxgran.law import LinearContactLaw
from jaxgran.packings import hexagonal_disks
from jaxgran.packings.large import large_random_disks, large_random_spheres


def _case(d):
    p = large_random_disks(80, seed=5) if d == 2 else large_random_spheres(50, seed=5)
    return p, LinearContactLaw(kn=1.0, ks=0.3, G=0.04)


def _scaled_masked(p, law, free):
    """S K_ff S + I_constrained, dense, from the assembled matrix (the reference)."""
    K = assemble(stiffness_pattern(p), p, law).toarray()
    sc = np.where(free, 1.0 / np.sqrt(np.diag(K)), 1.0)
    A = (sc[:, None] * K * sc[None, :]) * np.outer(free, free)
    A[~free, ~free] = 1.0
    return A, sc


@pytest.mark.parametrize("d", [2, 3])
@pytest.mark.parametrize("matvec", ["blocks", "hvp"])
def test_operators_equal_the_assembled_matrix(d, matvec):
    p, law = _case(d)
    k = 3 if d == 2 else 6
    n = p.num_particles * k
    free = np.ones(n, bool)
    free[:k] = False  # particle 0 held
    free[5 * k + 1] = False  # and one dof of particle 5
    A, sc = _scaled_masked(p, law, free)
    blocks = contact_blocks(p, law)
    with jax.enable_x64(True):
        op = pair_block_operator(
            blocks,
            p.contacts,
            free,
            sc,
            matvec=matvec,
            packing=p,
            law=_law_arrays(law, p.num_contacts),
        )
        x = np.random.default_rng(0).standard_normal(n)
        y = np.asarray(op.matvec(jnp.asarray(x)))
    np.testing.assert_allclose(y, A @ x, rtol=0, atol=1e-12 * np.abs(A).max() * np.abs(x).max())
    # the block Jacobi inverse inverts each particle's own (k, k) block of A
    binv = np.asarray(op.binv)
    for i in range(p.num_particles):
        blk = A[i * k : (i + 1) * k, i * k : (i + 1) * k]
        np.testing.assert_allclose(binv[i] @ blk, np.eye(k), atol=1e-10)


def test_block_jacobi_inverse_of_held_and_lone_particles():
    H = np.zeros((1, 6, 6))
    H[0] = np.eye(6) * 2.0
    held = np.zeros(9)
    held[6:] = 1.0  # particle 2 has no contact and is held
    binv = block_jacobi_inverse(H, np.array([[0, 1]]), 3, held)
    np.testing.assert_allclose(binv[0], np.eye(3) / 2.0)
    np.testing.assert_allclose(binv[2], np.eye(3))


@pytest.mark.parametrize("d", [2, 3])
def test_block_cg_with_supports_and_prescribed_motions(d):
    p, law = _case(d)
    rng = np.random.default_rng(3)
    f = rng.standard_normal((p.num_particles, d))
    kw = dict(fixed=[0, 1], prescribed={(4, 0): 0.01, (6, 1): -0.02})
    ref = solve_discrete(p, law, forces=f, solver="direct", **kw)
    sol = prepare(p, law, solver="block_cg", tol=1e-11, **kw).solve(f)
    scale = np.abs(ref.q).max()
    assert np.abs(sol.q - ref.q).max() <= 1e-8 * scale
    assert sol.stats.solver == "block_cg"
    np.testing.assert_allclose(
        sol.reactions, ref.reactions, atol=1e-7 * np.abs(ref.reactions).max()
    )


def test_block_cg_breakdown_and_blowup_are_singular():
    """The hexagonal lattice with ks = 0: the solver itself (no probe) stops at a breakdown
    or past xcap and names particles; through prepare the probe raises as well."""
    p = hexagonal_disks(4, 4)
    law = LinearContactLaw(1000.0, 0.0, 100.0)
    with pytest.raises(SingularSystemError):
        prepare(p, law, solver="block_cg").solve(np.eye(16, 2), warn_imbalance=False)
    k = 3
    n = p.num_particles * k
    blocks = contact_blocks(p, law)
    diag = stiffness_diagonal(p, law, blocks=blocks)
    free = np.ones(n, bool)
    free[:k] = False
    sc = np.where(free, 1.0 / np.sqrt(diag), 1.0)
    w = np.where(free, np.random.default_rng(0).standard_normal(n), 0.0)
    with jax.enable_x64(True):
        op = pair_block_operator(blocks, p.contacts, free, sc)
        with pytest.raises(SingularSystemError) as info:
            BlockCGSolver(tol=1e-12, xcap=1e8, dofs_per_node=k).solve(op, w)
    assert len(info.value.particles) > 0


def test_benchmark_records_the_device(tmp_path):
    path = Path(__file__).resolve().parents[1] / "benchmarks" / "gpu_route.py"
    spec = importlib.util.spec_from_file_location("_jaxgran_bench_gpu", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    out = tmp_path / "gpu.json"
    mod.main(["--sizes", "2:60", "--no-amg", "--out", str(out)])
    data = json.loads(out.read_text())
    assert data["meta"]["backend"] == jax.default_backend()
    assert data["meta"]["devices"] == [str(dv) for dv in jax.devices()]
    row = data["rows"][0]
    assert row["block_cg"]["err_vs_direct"] <= 1e-6
