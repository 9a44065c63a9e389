"""The pieces the host solve of the discrete method shares: :class:`HostSetup` (what a
solve needs beside the law and the loads), the pattern cache (nested-dissection CSR for
SuperLU, BSR for AMG, by content), and the JAX pieces (``K q`` as a Hessian-vector product
of the strain energy, the post-processing of a solved state, the fields of a traced solve).
The routes themselves (SuperLU, CHOLMOD, AMG, the CGs: assembly -> factor / hierarchy ->
solve) are :mod:`.prepared_system`'s, driven by :mod:`.prepared`.
Shapes: N particles, M contacts, k = d + r, n = N k."""

from __future__ import annotations

import dataclasses
import functools
import threading

import jax
import jax.numpy as jnp
import numpy as np

from ..caching import ByKey, digest
from ..conventions import dofs_per_particle, rotation_dim
from ..energy import contact_forces as _contact_forces
from ..energy import energy_split, strain_energy
from ..kinematics import split_dofs
from ..packing import Packing
from .assembly import (
    BlockPattern,
    StiffnessPattern,
    _blocks_impl,
    block_pattern,
    stiffness_pattern,
)


def _with(slv, **fields):
    """``slv`` with those of ``fields`` that it has (a dataclass solver), else as it is."""
    if not dataclasses.is_dataclass(slv):
        return slv
    names = {f.name for f in dataclasses.fields(slv)}
    return dataclasses.replace(slv, **{k: v for k, v in fields.items() if k in names})


@dataclasses.dataclass
class HostSetup:
    """What a host solve needs beside the law and the loads: the packing, the constrained
    dofs (N, k) and free dofs (n,), the solver, a pattern (or None), the phase timings and
    the iterative solvers' tolerance."""

    packing: Packing
    constrained: np.ndarray
    slv: object
    pattern: StiffnessPattern | BlockPattern | None
    phases: dict
    tol: float = 1e-10
    ahead: object = None  # the solver's analysis, started before the checks, or None

    @property
    def free(self) -> np.ndarray:
        return ~self.constrained.reshape(-1)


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


def analysis_ahead(packing: Packing, slv, pattern=None):
    """A solver's analysis of the packing's block structure, started now in a thread
    (``slv.analyse``: PARDISO's ordering and symbolic factorization read the structure
    only), or None when the solver has none or the user gave a pattern. Started before the
    input checks and the contact blocks, which it overlaps; a check that fails leaves it to
    finish in its thread and be released (it reads nothing the checks guard: the contacts
    were checked when the packing was made)."""
    if pattern is not None or not getattr(slv, "block_size", None):
        return None
    analyse = getattr(slv, "analyse", None)
    return None if analyse is None else analyse(_cached_block_pattern(packing))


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

#: particles from which :func:`compile_post_ahead` compiles the post-processing in a thread
#: (its compile, 0.6 s in 2D and 1.2 s in 3D, then overlaps the factor or AMG setup)
POST_AHEAD_MIN = 20_000


def _compile_post(packing: Packing, law_a) -> None:
    try:
        with jax.enable_x64(True):  # the config is thread-local: as the call will see it
            N, d = packing.num_particles, packing.dim
            spec = [jax.ShapeDtypeStruct((N, n), jnp.float64) for n in (d, rotation_dim(d))]
            _post_jit.lower(packing, law_a, *spec).compile()
    except Exception:  # noqa: BLE001 (a failure shows at the real call, which compiles again)
        return


def compile_post_ahead(packing: Packing, law_a) -> threading.Thread | None:
    """Compile the post-processing (contact forces, couples and energies,
    :func:`_post_impl`) for this packing's shapes in a background thread, so that it
    overlaps the factorization or the AMG setup (XLA compiles without the GIL) and the
    solution's post phase then finds it compiled; None below :data:`POST_AHEAD_MIN`
    particles (compiled at the call, as before). ``law_a``: the law with per-contact
    float64 arrays (:func:`.assembly._law_arrays`)."""
    leaves = jax.tree_util.tree_leaves((packing, law_a))
    if packing.num_particles < POST_AHEAD_MIN or any(
        isinstance(x, jax.core.Tracer) for x in leaves
    ):
        return None
    thread = threading.Thread(target=_compile_post, args=(packing, law_a), daemon=False)
    thread.start()
    return thread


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
