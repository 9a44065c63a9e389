"""The linearized system of a packing: unknowns, contact kinematics, forces and tangents.

Unknowns ``x = [q, E]``: ``q`` (N k) the particle motions ``(u, omega)`` particle by
particle (:mod:`jaxgran.conventions`), and for a periodic cell ``E`` (d^2) the macroscopic
displacement gradient ``E_ij = du_i/dX_j`` (row-major), so that (eqns 1-2 through the image)

    z_c = (delta, theta)_c = D_c [q_a, q_b] + B_c E,     B_c: delta_i += E_ij l_j

(:func:`jaxgran.operators.pair_operator` gives ``D_c``). Small displacements: the reference
geometry (normals, contact points, branch vectors) is used throughout and not updated.

The internal force ``F = sum_c A_c^T (f_c, m_c)`` (``A_c = [D_c, B_c]``) is the gradient of
the stored energy; its E part is ``sum_c f_i l_j = V sigma_ji`` (sigma of eqn 45, tension
positive). The tangent ``K = sum_c A_c^T T_c A_c`` (``T_c`` the consistent tangent of
:mod:`.contact`): its particle block is assembled into the CSR pattern of
:func:`jaxgran.discrete.assembly.stiffness_pattern` (computed once: the candidate contacts are
fixed for the whole path, so the pattern always holds), its E columns densely.
"""

from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from ..conventions import dofs_per_particle, float64
from ..discrete.assembly import assemble, stiffness_pattern
from ..errors import PackingError
from ..operators import pair_operator
from ..periodic import PeriodicPacking
from .contact import FrictionalLaw, map_and_tangent

__all__ = ["System", "build_system"]


@dataclasses.dataclass(frozen=True, eq=False)
class System:
    """The fixed (reference) kinematics of a packing; see the module docstring.

    Fields: packing; N, d, k; e (d^2 for a periodic cell, else 0); a, b (M,) the contact
    particles; D (M, k, 2k); B (M, k, e); normals, branch (M, d); rstar (M,); volume;
    pattern (the CSR pattern of the particle block); length (mean branch length, the
    scale that turns E rows into forces)."""

    packing: object
    N: int
    d: int
    k: int
    e: int
    a: np.ndarray
    b: np.ndarray
    D: jax.Array
    B: jax.Array
    normals: jax.Array
    branch: jax.Array
    rstar: jax.Array
    volume: float
    pattern: object
    length: float

    @property
    def periodic(self) -> bool:
        return self.e > 0

    @property
    def size(self) -> int:
        return self.N * self.k + self.e

    @property
    def M(self) -> int:
        return int(self.a.shape[0])

    def weights(self) -> np.ndarray:
        """(size,) row weights: 1 on particle rows, 1/length on E rows (all in force units);
        rotation rows (moments) are also divided by the length."""
        w = np.ones((self.N, self.k))
        w[:, self.d :] = 1.0 / self.length
        return np.concatenate([w.reshape(-1), np.full(self.e, 1.0 / self.length)])


@float64(transformable=False)
def build_system(packing) -> System:
    """The :class:`System` of a free :class:`~jaxgran.Packing` or a
    :class:`~jaxgran.periodic.PeriodicPacking` (no self-image contacts)."""
    d = packing.dim
    k = dofs_per_particle(d)
    con = np.asarray(packing.contacts, dtype=np.int64).reshape(-1, 2)
    if len(con) == 0:
        raise PackingError("the packing has no contacts: nothing carries load")
    periodic = isinstance(packing, PeriodicPacking)
    if periodic and np.any(con[:, 0] == con[:, 1]):
        bad = np.nonzero(con[:, 0] == con[:, 1])[0]
        raise PackingError(
            f"contact(s) {bad[:10].tolist()} join a particle to its own image: use a cell "
            "of at least two particles across each direction",
            contacts=bad,
        )
    r_ac = jnp.asarray(packing.r_ac)
    r_bc = jnp.asarray(packing.r_bc)
    D = pair_operator(r_ac, r_bc)
    l = np.asarray(packing.branch_vector)
    M = len(con)
    e = d * d if periodic else 0
    B = np.zeros((M, k, e))
    if periodic:
        for i in range(d):
            B[:, i, i * d : (i + 1) * d] = l
    radii = np.asarray(packing.radii)
    ra, rb = radii[con[:, 0]], radii[con[:, 1]]
    return System(
        packing=packing,
        N=int(packing.num_particles),
        d=d,
        k=k,
        e=e,
        a=con[:, 0],
        b=con[:, 1],
        D=jnp.asarray(D),
        B=jnp.asarray(B),
        normals=jnp.asarray(packing.normals),
        branch=jnp.asarray(l),
        rstar=jnp.asarray(ra * rb / (ra + rb)),
        volume=float(packing.volume),
        pattern=stiffness_pattern(packing),
        length=float(np.mean(np.linalg.norm(l, axis=1))),
    )


def _z(D, B, a, b, x, N, k):
    q = x[: N * k].reshape(N, k)
    E = x[N * k :]
    z = jnp.einsum("cij,cj->ci", D[:, :, :k], q[a]) + jnp.einsum("cij,cj->ci", D[:, :, k:], q[b])
    return z + jnp.einsum("cie,e->ci", B, E) if B.shape[-1] else z


@functools.partial(jax.jit, static_argnames=("N", "k"))
def _evaluate(law, state, D, B, a, b, normals, rstar, dx, N, k):
    """Forces, status, tangent blocks for the increment dx of the unknowns."""
    dz = _z(D, B, a, b, dx, N, k)
    f, m, diss, trans, status, T = map_and_tangent(law, dz, state, normals, rstar)
    fm = jnp.concatenate([f, m], axis=1)
    Fpair = jnp.einsum("cij,ci->cj", D, fm)  # (M, 2k)
    FE = jnp.einsum("cie,ci->e", B, fm)
    # two-stage contractions (T A first): XLA's CPU dot for the three-operand einsums was
    # ~1.6x slower for the whole evaluation (benchmarks/README.md, issue 13)
    TD = jnp.einsum("cab,cbj->caj", T, D)
    TB = jnp.einsum("cab,cbe->cae", T, B)
    Kqq = jnp.einsum("cai,caj->cij", D, TD)
    KqE = jnp.einsum("cai,cae->cie", D, TB)
    KEq = jnp.einsum("cae,cai->cei", B, TD)
    KEE = jnp.einsum("cae,cag->eg", B, TB)
    return dict(
        dz=dz, f=f, m=m, diss=diss, trans=trans, status=status, T=T, Fpair=Fpair, FE=FE,
        Kqq=Kqq, KqE=KqE, KEq=KEq, KEE=KEE,
    )  # fmt: skip


def evaluate(system: System, law: FrictionalLaw, state, dx) -> dict:
    """Return-mapped forces and the consistent tangent for the increment ``dx`` (size,):
    numpy ``F`` (size,) internal force, ``K`` (the particle block, CSR), ``KqE`` (Nk, e),
    ``KEq`` (e, Nk), ``KEE`` (e, e), and the per-contact ``f, m, diss, trans, status``."""
    s = system
    out = _evaluate(
        law, state, s.D, s.B, jnp.asarray(s.a), jnp.asarray(s.b), s.normals, s.rstar,
        jnp.asarray(dx), s.N, s.k,
    )  # fmt: skip
    out = {key: np.asarray(v) for key, v in out.items()}
    k, N = s.k, s.N
    dof = np.concatenate([s.a[:, None] * k + np.arange(k), s.b[:, None] * k + np.arange(k)], 1)
    Fq = np.bincount(dof.reshape(-1), weights=out["Fpair"].reshape(-1), minlength=N * k)
    out["F"] = np.concatenate([Fq, out["FE"]])
    out["K"] = assemble(s.pattern, s.packing, None, blocks=out["Kqq"])
    if s.e:
        # one bincount over (dof, E column) pairs for each of the two coupling blocks
        flat = (dof.reshape(-1, 1) * s.e + np.arange(s.e)).reshape(-1)
        qe = out["KqE"].reshape(-1)
        eq = np.swapaxes(out["KEq"], 1, 2).reshape(-1)
        out["KqE"] = np.bincount(flat, qe, N * k * s.e).reshape(N * k, s.e)
        out["KEq"] = np.bincount(flat, eq, N * k * s.e).reshape(N * k, s.e).T.copy()
    else:
        out["KqE"] = np.zeros((N * k, 0))
        out["KEq"] = np.zeros((0, N * k))
    return out


def deformation(system: System, dx) -> np.ndarray:
    """(M, k) the contact deformations ``A_c dx`` of a change ``dx`` (size,) of the unknowns."""
    s = system
    return np.asarray(_z(s.D, s.B, jnp.asarray(s.a), jnp.asarray(s.b), jnp.asarray(dx), s.N, s.k))


def internal_force(system: System, fm) -> np.ndarray:
    """(size,) ``sum_c A_c^T (f, m)_c`` for contact forces and couples ``fm`` (M, k)."""
    s = system
    fm = np.asarray(fm)
    D, B = np.asarray(s.D), np.asarray(s.B)
    Fpair = np.einsum("cij,ci->cj", D, fm)
    k = s.k
    dof = np.concatenate([s.a[:, None] * k + np.arange(k), s.b[:, None] * k + np.arange(k)], 1)
    Fq = np.bincount(dof.reshape(-1), weights=Fpair.reshape(-1), minlength=s.N * k)
    return np.concatenate([Fq, np.einsum("cie,ci->e", B, fm)])
