"""The result of the discrete method: :class:`DiscreteSolution`, :class:`LoadImbalance`."""

from __future__ import annotations

import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

from ..conventions import dofs_per_particle, float64, pytree_dataclass
from ..law import ContactLaw
from ..packing import Packing
from ..stress import StressMeasures, stress_from_loads, stress_measures
from .assembly import _law_arrays
from .routes import _post_jit
from .solvers import SolveStats

__all__ = ["DiscreteSolution", "LoadImbalance", "LoadImbalanceWarning", "host_solution"]

_stress_contacts_jit = jax.jit(stress_measures)
_stress_loads_jit = jax.jit(stress_from_loads)


class LoadImbalanceWarning(UserWarning):
    """The applied loads are not self-equilibrated, so the support that only removes the
    rigid-body modes (``fixed="centroid"``) carries a reaction."""


@pytree_dataclass(static=("balanced",))
class LoadImbalance:
    """Net force (d,) and net moment about the origin (r,) of the applied loads,
    ``sum_a f^a`` and ``sum_a (m^a + X^a x f^a)``. ``balanced``: both vanish (to 1e-9 of the
    loads' own size); if not, the supports carry the difference as reactions. ``None``
    when the loads are traced (under ``jax.grad``/``jit``/``vmap`` the values are unknown)."""

    force: np.ndarray
    moment: np.ndarray
    balanced: bool | None = True


@pytree_dataclass(static=("stats",))
class DiscreteSolution:
    """A solved state of the discrete method (eqns 7-10). A JAX pytree of numpy arrays
    (JAX arrays when :func:`~jaxgran.discrete.solve_discrete` ran under ``jax.grad``,
    ``jit`` or ``vmap``: then every array field below is transformable, and ``stats`` is
    ``None``).

    Fields (N particles, M contacts, k = d + r dofs a particle):
        packing, law: what was solved.
        u: (N, d) particle displacements. omega: (N, r) particle rotations.
        contact_forces: (M, d) contact forces ``f^c`` on particle a (tension positive).
        contact_couples: (M, r) contact couples ``m^c`` on particle a.
        reactions: (N, k) ``R = K q - F`` at constrained dofs (0 at free dofs).
        constrained: (N, k) bool, the constrained (fixed or prescribed) dofs.
        external_forces: (N, d) applied forces plus reaction forces.
        external_moments: (N, r) applied moments plus reaction moments.
        residual: () relative equilibrium residual ``||(K q - F)_free|| / ||F + R||``.
        energy_stretch, energy_rotation, energy_total: () strain energy of the stretch
            springs, of the rotation springs and their sum (Table 3 of the paper).
        external_work: () ``1/2 (F + R) . q`` (equals ``energy_total`` at equilibrium).
        load_imbalance: :class:`LoadImbalance` of the applied loads (reactions excluded).
        stats: the :class:`SolveStats` of the linear solve.
    """

    packing: Packing
    law: ContactLaw
    u: np.ndarray
    omega: np.ndarray
    contact_forces: np.ndarray
    contact_couples: np.ndarray
    reactions: np.ndarray
    constrained: np.ndarray
    external_forces: np.ndarray
    external_moments: np.ndarray
    residual: np.ndarray
    energy_stretch: np.ndarray
    energy_rotation: np.ndarray
    energy_total: np.ndarray
    external_work: np.ndarray
    load_imbalance: LoadImbalance
    stats: SolveStats | None = None

    @property
    def q(self) -> np.ndarray:
        """(N, k) the dofs ``[u, omega]`` of each particle."""
        if isinstance(self.u, jax.core.Tracer) or isinstance(self.omega, jax.core.Tracer):
            return jnp.concatenate([self.u, self.omega], axis=1)
        return np.concatenate([np.asarray(self.u), np.asarray(self.omega)], axis=1)

    @float64
    def stress_measures(self) -> StressMeasures:
        """sigma, T, M from the contact forces and couples (eqns 45, 50, 58)."""
        return _stress_contacts_jit(
            self.packing, jnp.asarray(self.contact_forces), jnp.asarray(self.contact_couples)
        )

    @float64
    def stress_from_loads(self) -> StressMeasures:
        """sigma, T, M from the external forces and moments, reactions included (eqns 43,
        48, 56). Equal to :meth:`stress_measures` at equilibrium."""
        return _stress_loads_jit(
            self.packing, jnp.asarray(self.external_forces), jnp.asarray(self.external_moments)
        )


@float64
def host_solution(
    packing: Packing,
    law: ContactLaw,
    q: np.ndarray,
    Kq: np.ndarray,
    F: np.ndarray,
    constrained: np.ndarray,
    imbalance: LoadImbalance,
    stats: SolveStats,
    phases: dict,
    reused: tuple[str, ...],
    t0: float,
) -> DiscreteSolution:
    """The :class:`DiscreteSolution` (numpy) of a host solve: the dofs q (n,) (natural
    order, prescribed values included), ``K q`` (n,) and the loads F (n,) give the reactions
    ``R = K q - F`` at the constrained dofs, the residual, the contact forces and couples
    (eqns 3-6) and the energies; ``stats`` (of the linear solve) gets the wall time since
    ``t0``, the phase timings (``phases``, to which ``"post"`` is added) and ``reused``.
    The one builder of :func:`~jaxgran.discrete.solve_discrete` and
    :meth:`~jaxgran.discrete.PreparedSolver.solve`."""
    N, d = packing.num_particles, packing.dim
    k = dofs_per_particle(d)
    free = ~np.asarray(constrained).reshape(-1)
    R = np.where(free, 0.0, Kq - F)
    Ftot = F + R
    fn = float(np.linalg.norm(Ftot))
    rn = float(np.linalg.norm(np.where(free, Kq - F, 0.0)))
    residual = 0.0 if rn == 0.0 else (rn / fn if fn > 0 else float("inf"))
    qq = q.reshape(N, k)
    u, omega = qq[:, :d], qq[:, d:]
    tp = time.perf_counter()
    law_a = _law_arrays(law, packing.num_contacts)
    f, m, ws, wr = _post_jit(packing, law_a, jnp.asarray(u), jnp.asarray(omega))
    ws, wr = float(ws), float(wr)
    phases["post"] = time.perf_counter() - tp
    Ft = Ftot.reshape(N, k)
    stats = dataclasses.replace(
        stats,
        wall_time=time.perf_counter() - t0,
        phases=tuple((name, float(v)) for name, v in phases.items()),
        reused=tuple(reused),
    )
    return DiscreteSolution(
        packing=packing,
        law=law,
        u=u.copy(),
        omega=omega.copy(),
        contact_forces=np.asarray(f),
        contact_couples=np.asarray(m),
        reactions=R.reshape(N, k),
        constrained=constrained,
        external_forces=Ft[:, :d].copy(),
        external_moments=Ft[:, d:].copy(),
        residual=np.asarray(residual),
        energy_stretch=np.asarray(ws),
        energy_rotation=np.asarray(wr),
        energy_total=np.asarray(ws + wr),
        external_work=np.asarray(0.5 * float(Ftot @ q)),
        load_imbalance=imbalance,
        stats=stats,
    )
