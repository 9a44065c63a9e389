"""The host routes of the discrete solve (numpy/scipy at the edge): the Jacobi-scaled
system ``S K_ff S y = S b`` assembled and solved by SuperLU (nested-dissection order),
CHOLMOD or AMG, or matrix-free by the CG in JAX; each with the spectral probe of
:mod:`.checks`. :func:`host_solve` returns the dofs and a *resolvent* that solves ``K_ff x = g``
again with the same factor (hierarchy, iteration), which the backward pass of the
differentiable solve (:mod:`.differentiable`) reuses. Also the pattern cache and the JAX
matrix-free pieces (``K q`` as a Hessian-vector product of the strain energy).
Shapes: N particles, M contacts, k = d + r, n = N k."""

from __future__ import annotations

import dataclasses
import functools
import time
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
import scipy.sparse as sp

from ..caching import ByKey, digest
from ..conventions import dofs_per_particle
from ..energy import contact_forces as _contact_forces
from ..energy import energy_split, strain_energy
from ..errors import SingularSystemError, fmt_ids
from ..kinematics import split_dofs
from ..packing import Packing
from .assembly import (
    BlockPattern,
    StiffnessPattern,
    _blocks_impl,
    _check_pattern,
    _law_arrays,
    assemble,
    assemble_bsr,
    block_pattern,
    contact_blocks,
    stiffness_diagonal,
    stiffness_pattern,
)
from .checks import (
    MAX_GAIN,
    MAX_RESIDUAL,
    _certify_iterative,
    _check_stiffness,
    _gain,
    _null_space_particles,
    _probe_error,
    _probe_load,
    _xcap,
)
from .solvers import DirectSolver, MatrixFreeOperator, SolveStats, SparseOperator


def _with(slv, **fields):
    """``slv`` with those of ``fields`` that it has (a dataclass solver), else as it is."""
    if not dataclasses.is_dataclass(slv):
        return slv
    names = {f.name for f in dataclasses.fields(slv)}
    return dataclasses.replace(slv, **{k: v for k, v in fields.items() if k in names})


def _columns(solve: Callable, B: np.ndarray) -> np.ndarray:
    """``solve`` (one right-hand side) applied to each column of B (n,) or (n, m)."""
    if B.ndim == 1:
        return solve(B)
    return np.stack([solve(np.ascontiguousarray(B[:, j])) for j in range(B.shape[1])], 1)


@dataclasses.dataclass
class HostSetup:
    """What a host solve needs beside the law and the loads: the packing, the constrained
    dofs (N, k) and free dofs (n,), the solver, a pattern (or None) and the phase timings."""

    packing: Packing
    constrained: np.ndarray
    slv: object
    pattern: StiffnessPattern | BlockPattern | None
    phases: dict

    @property
    def free(self) -> np.ndarray:
        return ~self.constrained.reshape(-1)


@dataclasses.dataclass
class HostResult:
    """A host solve: q (n,) the dofs (natural order, prescribed values included), Kq (n,)
    ``K q``, the :class:`SolveStats`, and ``resolve(g)``: ``x`` with ``K_ff x_f = g_f`` and
    ``x = 0`` on the constrained dofs (g (n,) or (n, m)), by the same factor or iteration;
    ``matvec(x)``: ``K x`` (n,)."""

    q: np.ndarray
    Kq: np.ndarray
    stats: SolveStats
    resolve: Callable
    matvec: Callable


def host_solve(setup: HostSetup, law, F: np.ndarray, qc: np.ndarray) -> HostResult:
    """Solve ``K_ff q_f = F_f - K_fc q_c`` for a concrete law (every singularity check
    included): blocks, the stiffness checks, then the chosen solver's route."""
    packing, phases = setup.packing, setup.phases
    tp = time.perf_counter()
    blocks = contact_blocks(packing, law)
    phases["blocks"] = time.perf_counter() - tp
    diag = stiffness_diagonal(packing, law, blocks=blocks)
    free = setup.free
    _check_stiffness(packing, blocks, diag, free)
    # every solver works on the Jacobi-scaled system S K S y = S b, q = S y (S = D^(-1/2) on
    # the free dofs, 1 on the constrained): unit-free, so residuals, stopping tests and AMG's
    # hierarchy do not depend on the units of lengths, forces and moments
    sc = np.where(free, 1.0 / np.sqrt(np.where(free, diag, 1.0)), 1.0)
    slv = setup.slv
    if getattr(slv, "near_null_space", None) is not None:
        slv = _with(slv, near_null_space=slv.near_null_space / sc[:, None])
    if isinstance(slv, DirectSolver):
        route = _direct_route
    elif getattr(slv, "needs_matrix", False):  # cholmod, amg: the natural-order matrix
        route = _matrix_route
    else:
        route = _matrix_free_route
    q, stats, resolve_scaled, matvec = route(setup, slv, law, blocks, sc, F, qc)

    def resolve(g):
        g = np.asarray(g, dtype=np.float64)
        mask = free if g.ndim == 1 else free[:, None]
        s = sc if g.ndim == 1 else sc[:, None]
        return np.where(mask, s * resolve_scaled(np.where(mask, s * g, 0.0)), 0.0)

    return HostResult(q=q, Kq=matvec(q), stats=stats, resolve=resolve, matvec=matvec)


def _direct_pattern(setup: HostSetup) -> StiffnessPattern:
    pattern, packing = setup.pattern, setup.packing
    if not isinstance(pattern, StiffnessPattern):  # None, or a BlockPattern (for AMG)
        tp = time.perf_counter()
        pattern = _cached_pattern(packing)
        setup.phases["pattern"] = time.perf_counter() - tp
    else:
        _check_pattern(pattern, packing)
    return pattern


def _direct_factor(slv, A, pattern: StiffnessPattern, free, k: int):
    """SuperLU's factor of A, a failure explained as a mechanism naming the particles."""
    o = pattern.dof_order
    try:
        return slv.factor(A, preordered=not pattern.is_natural)
    except RuntimeError as exc:  # SuperLU: "Factor is exactly singular"
        parts = _null_space_particles(A, free[o], k, o)
        raise SingularSystemError(
            f"the stiffness matrix of the free dofs is singular ({exc}): a mechanism, "
            f"a group of particles that can move without deforming any spring, moving "
            f"mostly particle(s) {fmt_ids(parts)}. Check ks and G (rotations need ks > 0 "
            "or G > 0), and the supports.",
            particles=parts,
            kind="mechanism",
        ) from exc


def _direct_route(setup: HostSetup, slv, law, blocks, sc, F, qc):
    """SuperLU on the nested-dissection ordered, Jacobi-scaled K_ff (identity on the
    constrained dofs), with the probe as a second right-hand side of the same solve."""
    packing, phases, free = setup.packing, setup.phases, setup.free
    n, k = free.shape[0], blocks.shape[-1] // 2
    pattern = _direct_pattern(setup)
    tp = time.perf_counter()
    K = assemble(pattern, packing, law, blocks=blocks)  # in the pattern's order
    o = pattern.dof_order

    def Kmul(q):  # K q in the natural order
        y = np.empty(n)
        y[o] = K @ q[o]
        return y

    fp = free[o]
    rows = pattern.row_indices()
    # K_ff in place, the identity on constrained dofs; K is symmetric, so its CSR arrays
    # read as CSC are the same matrix (no transposition for SuperLU)
    so = sc[o]
    data = K.data * (fp[rows] & fp[pattern.indices]) * so[rows] * so[pattern.indices]
    data[pattern.diagonal_positions[~free]] = 1.0
    A = sp.csc_matrix((data, K.indices, K.indptr), shape=K.shape)
    b = np.where(free, F - Kmul(qc), 0.0)
    phases["assembly"] = time.perf_counter() - tp
    t0 = time.perf_counter()
    fact = _direct_factor(slv, A, pattern, free, k)
    phases["factor"] = time.perf_counter() - t0
    # near-singularity probe: solve for a random load on the free dofs too (one solve
    # with two right-hand sides); a mechanism (a ~zero pivot) blows the answer up by
    # ~1/eps, and its largest entries show where
    tp = time.perf_counter()
    ones = np.ones(n)
    w = _probe_load(ones, free)  # of the scaled system
    bo = (sc * b)[o]
    Y = fact.solve(np.column_stack([bo, w[o]]))
    y = np.empty(n)
    y[o] = Y[:, 1]
    gain = _gain(y, w, ones, free)
    phases["probe"] = time.perf_counter() - tp
    if not np.isfinite(gain) or gain > MAX_GAIN:
        raise _probe_error(y, packing.dim, gain, "the factorization is (nearly) singular")
    tp = time.perf_counter()
    xp, stats = slv.solve_factored(fact, bo, t0=t0, x=np.ascontiguousarray(Y[:, 0]))
    phases["solve"] = time.perf_counter() - tp
    q = np.empty(n)
    q[o] = so * xp
    if stats.residual > MAX_RESIDUAL:
        raise SingularSystemError(
            f"the direct solve left a relative residual of {stats.residual:.3g} (> "
            f"{MAX_RESIDUAL:g}): the system is singular or nearly so (a mechanism). Check "
            "ks and G, and the supports.",
            kind="mechanism",
        )
    q = np.where(free, q, qc)

    def resolve(B):  # the scaled system, natural order; one step of refinement
        Bo = np.ascontiguousarray(B[o])
        X = fact.solve(Bo)
        X = X + fact.solve(np.ascontiguousarray(Bo - fact.A @ X))
        out = np.empty_like(X)
        out[o] = X
        return out

    return q, stats, resolve, Kmul


def _scaled_bsr(setup: HostSetup, law, blocks, sc):
    """The Jacobi-scaled K_ff as BSR with (k, k) blocks (AMG), and K."""
    packing, pattern = setup.packing, setup.pattern
    N, k = packing.num_particles, blocks.shape[-1] // 2
    free = setup.free
    tp = time.perf_counter()
    if isinstance(pattern, BlockPattern) and pattern.matches(packing):
        bpat = pattern
    else:
        bpat = _cached_block_pattern(packing)
    setup.phases["pattern"] = time.perf_counter() - tp
    K = assemble_bsr(bpat, packing, law, blocks=blocks)
    # zero the rows and columns of constrained dofs, one on their diagonal: only the
    # blocks of particles with a constrained dof are touched
    fr = free.reshape(N, k)
    touched = ~fr.all(axis=1)
    brows = bpat.block_rows()
    sel = np.nonzero(touched[brows] | touched[bpat.indices])[0]
    data = K.data.copy()
    data[sel] *= fr[brows[sel]][:, :, None] & fr[bpat.indices[sel]][:, None, :]
    sb = sc.reshape(N, k)
    data *= sb[brows][:, :, None] * sb[bpat.indices][:, None, :]
    held_p, held_j = np.nonzero(~fr)
    data[bpat.diagonal[held_p], held_j, held_j] = 1.0
    return sp.bsr_matrix((data, K.indices, K.indptr), shape=K.shape), K


def _scaled_csr(setup: HostSetup, law, blocks, sc):
    """The Jacobi-scaled K_ff as natural-order CSR (CHOLMOD, scalar AMG), and K."""
    packing, pattern, free = setup.packing, setup.pattern, setup.free
    tp = time.perf_counter()
    if not isinstance(pattern, StiffnessPattern) or not pattern.is_natural:
        pattern = stiffness_pattern(packing)
    else:
        _check_pattern(pattern, packing)
    setup.phases["pattern"] = time.perf_counter() - tp
    K = assemble(pattern, packing, law, blocks=blocks)
    rows = pattern.row_indices()
    data = K.data * (free[rows] & free[pattern.indices])
    data *= sc[rows] * sc[pattern.indices]
    data[pattern.diagonal_positions[~free]] = 1.0
    return sp.csr_matrix((data, K.indices, K.indptr), shape=K.shape), K


def _matrix_route(setup: HostSetup, slv, law, blocks, sc, F, qc):
    """CHOLMOD or AMG on the assembled, Jacobi-scaled K_ff (:func:`_solve_assembled`)."""
    free, phases = setup.free, setup.phases
    k = blocks.shape[-1] // 2
    tp = time.perf_counter()
    if getattr(slv, "block_size", None) == k:  # amg on the (k, k) blocks: BSR
        A, K = _scaled_bsr(setup, law, blocks, sc)
    else:  # cholmod, scalar amg: CSR
        A, K = _scaled_csr(setup, law, blocks, sc)
    b = np.where(free, F - K @ qc, 0.0)
    phases["assembly"] = time.perf_counter() - tp - phases.get("pattern", 0.0)
    ones = np.ones(free.shape[0])
    x, stats, resolve = _solve_assembled(slv, A, sc * b, ones, free, setup.packing.dim, phases)
    q = np.where(free, sc * x, qc)
    return q, stats, resolve, lambda x: K @ x


def _matrix_free_route(setup: HostSetup, slv, law, blocks, sc, F, qc):
    """The CG in JAX on ``S K_ff S`` as a Hessian-vector product, probe included."""
    packing, free, phases = setup.packing, setup.free, setup.phases
    n, k, d = free.shape[0], blocks.shape[-1] // 2, packing.dim
    ones = np.ones(n)
    args = (packing, _law_arrays(law, packing.num_contacts), jnp.asarray(free))
    Kqc = np.asarray(_hvp_jit(args, jnp.asarray(qc)))
    b = sc * np.where(free, F - Kqc, 0.0)
    op = MatrixFreeOperator(_scaled_masked_hvp, (args, jnp.asarray(sc)), n, ones)
    tp = time.perf_counter()
    slv = _with(slv, dofs_per_node=k)
    x, stats = _with(slv, xcap=_xcap(b, ones, free)).solve(op, b)
    phases["solve"] = time.perf_counter() - tp
    _certify_iterative(
        lambda w, t, cap: _with(slv, tol=t, xcap=cap).solve(op, w), ones, free, d, phases
    )
    q = np.where(free, sc * x, qc)

    def resolve(B):
        return _columns(lambda c: slv.solve(op, c)[0], B)

    return q, stats, resolve, lambda x: np.asarray(_hvp_jit(args, jnp.asarray(x)))


def _solve_assembled(slv, A: sp.spmatrix, b: np.ndarray, diag, free, d: int, phases: dict):
    """``A x = b`` by a matrix solver (CHOLMOD, AMG), with the probe of the spectral check
    (CHOLMOD: a second right-hand side of the same factor; AMG: a second solve with the
    same hierarchy, :func:`_certify_iterative`); a residual above MAX_RESIDUAL is a (near)
    mechanism. Records the ``factor``/``setup``, ``solve`` and ``probe`` phases. Returns
    ``(x, stats, resolve)``, ``resolve(B)`` solving ``A X = B`` again with the same factor or
    hierarchy (B (n,) or (n, m); for the backward pass of the differentiable solve)."""
    k = dofs_per_particle(d)
    op = SparseOperator(A)
    if hasattr(slv, "factor"):  # CHOLMOD
        tp = time.perf_counter()
        try:
            fact = slv.factor(A)
        except SingularSystemError as exc:  # not positive definite: say who moves
            parts = _null_space_particles(A, free, k)
            raise SingularSystemError(
                f"{exc}; moving mostly particle(s) {fmt_ids(parts)}",
                particles=parts,
                kind="mechanism",
            ) from exc
        phases["factor"] = time.perf_counter() - tp
        tp = time.perf_counter()
        w = _probe_load(diag, free)
        y = fact.solve(np.ascontiguousarray(w))
        gain = _gain(y, w, diag, free)
        phases["probe"] = time.perf_counter() - tp
        if not np.isfinite(gain) or gain > MAX_GAIN:
            raise _probe_error(y, d, gain, "the factorization is (nearly) singular")
        tp = time.perf_counter()
        x, stats = slv.solve(op, b, factorization=fact)
        phases["solve"] = time.perf_counter() - tp

        def resolve(B):
            return fact.solve(np.ascontiguousarray(B))
    elif hasattr(slv, "setup"):  # AMG: one hierarchy for the solve and the probe
        tp = time.perf_counter()
        ml = slv.setup(slv._matrix(A))
        phases["setup"] = time.perf_counter() - tp
        slv = _with(slv, dofs_per_node=k)
        tp = time.perf_counter()
        x, stats = _with(slv, xcap=_xcap(b, diag, free)).solve(op, b, hierarchy=ml)
        phases["solve"] = time.perf_counter() - tp
        _certify_iterative(
            lambda w, t, cap: _with(slv, tol=t, xcap=cap).solve(op, w, hierarchy=ml),
            diag,
            free,
            d,
            phases,
        )

        def resolve(B):
            return _columns(lambda c: slv.solve(op, c, hierarchy=ml)[0], B)
    else:  # another matrix solver: its own solve and the probe
        tp = time.perf_counter()
        x, stats = slv.solve(op, b)
        phases["solve"] = time.perf_counter() - tp
        _certify_iterative(lambda w, t, cap: slv.solve(op, w), diag, free, d, phases)

        def resolve(B):
            return _columns(lambda c: slv.solve(op, c)[0], B)

    if stats.residual > MAX_RESIDUAL:
        raise SingularSystemError(
            f"the {stats.solver} solve left a relative residual of {stats.residual:.3g} "
            f"(> {MAX_RESIDUAL:g}): the system is singular or nearly so (a mechanism).",
            kind="mechanism",
        )
    return x, stats, resolve


def _pattern_key(packing: Packing) -> ByKey:
    """``packing`` keyed by what its patterns depend on: the contacts and the positions (the
    nested-dissection ordering is geometric), the number of particles and the dimension. A
    packing made by ``replace`` of other fields (spring constants, loads) has the same key."""
    key = (packing.num_particles, packing.dim, digest(packing.contacts, packing.positions))
    return ByKey(packing, key)


# the patterns (nested-dissection CSR for the direct solver, BSR for AMG) of the last two
# packings solved, e.g. reused in a sweep over spring constants or loads; a cache entry holds
# its packing until it is evicted
@functools.lru_cache(maxsize=2)
def _nd_pattern(packing: ByKey) -> StiffnessPattern:
    return stiffness_pattern(packing.value, ordering="nested_dissection")


@functools.lru_cache(maxsize=2)
def _bsr_pattern(packing: ByKey) -> BlockPattern:
    return block_pattern(packing.value)


def _cached_pattern(packing: Packing) -> StiffnessPattern:
    """The nested-dissection stiffness pattern of ``packing`` (cached by content)."""
    return _nd_pattern(_pattern_key(packing))


def _cached_block_pattern(packing: Packing) -> BlockPattern:
    """The BSR pattern of ``packing`` (cached by content)."""
    return _bsr_pattern(_pattern_key(packing))


# --------------------------------------------------------------------------- JAX pieces


def _hvp(args, x):
    packing, law, _ = args
    d = packing.dim
    grad_W = jax.grad(lambda q: strain_energy(packing, law, *split_dofs(q, d)))
    return jax.jvp(grad_W, (jnp.zeros_like(x),), (x,))[1]


def _masked_hvp(args, x):
    """K restricted to the free dofs, the identity on the constrained ones."""
    free = args[2]
    y = _hvp(args, jnp.where(free, x, 0.0))
    return jnp.where(free, y, x)


def _scaled_masked_hvp(args_sc, y):
    """``S K_ff S y`` (the identity on the constrained dofs), ``S`` the Jacobi scaling."""
    args, sc = args_sc
    return sc * _masked_hvp(args, sc * y)


_hvp_jit = jax.jit(_hvp)


def _post_impl(packing, law, u, omega):
    f, m = _contact_forces(packing, law, u, omega)
    ws, wr = energy_split(packing, law, u, omega)
    return f, m, ws, wr


_post_jit = jax.jit(_post_impl)


def pair_dofs(packing: Packing) -> jax.Array:
    """(M, 2k) the global dofs [u_a, omega_a, u_b, omega_b] of every contact."""
    k = dofs_per_particle(packing.dim)
    con = jnp.asarray(packing.contacts)
    ar = jnp.arange(k)
    return jnp.concatenate([con[:, :1] * k + ar, con[:, 1:] * k + ar], axis=1)


def block_matvec(packing: Packing, blocks: jax.Array, q: jax.Array) -> jax.Array:
    """``K q`` (n,) summed from the contact blocks (M, 2k, 2k), in JAX."""
    idx = pair_dofs(packing)
    y = jnp.einsum("cij,cj->ci", blocks, q[idx])
    return jax.ops.segment_sum(y.reshape(-1), idx.reshape(-1), q.shape[0])


def _norm(x):
    """|x| with a finite derivative at x = 0."""
    s = jnp.sum(x * x)
    return jnp.where(s > 0, jnp.sqrt(jnp.where(s > 0, s, 1.0)), 0.0)


def _fields_impl(packing, law, q, F, free):
    """The derived fields of a traced solve in one function (one jit, so few compilations
    under ``grad``): reactions (n,), F + R (n,), residual, u, omega, contact forces and
    couples, the stretch and rotation energies and the external work."""
    Kq = block_matvec(packing, _blocks_impl(packing, law), q)
    R = jnp.where(free, 0.0, Kq - F)
    Ftot = F + R
    rn, fn = _norm(jnp.where(free, Kq - F, 0.0)), _norm(Ftot)
    residual = jnp.where(
        rn == 0.0, 0.0, jnp.where(fn > 0, rn / jnp.where(fn > 0, fn, 1.0), jnp.inf)
    )
    u, omega = split_dofs(q, packing.dim)
    f, m, ws, wr = _post_impl(packing, law, u, omega)
    return R, Ftot, residual, u, omega, f, m, ws, wr, 0.5 * (Ftot @ q)


_fields_jit = jax.jit(_fields_impl)
