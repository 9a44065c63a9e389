"""Synthetic measurements: what a known law would produce, optionally with noise."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np

from ..conventions import float64
from ..errors import LoadError
from ..law import ContactLaw
from ..measurements import DisplacementCase, StrainCase, StressStrainCase
from ..packing import Packing
from .forward import ConstitutiveModel, DiscreteModel, cached_model

__all__ = ["perturb", "synthetic_cases"]


def perturb(cases: Sequence, noise: float, *, seed: int = 0) -> list:
    """Copies of ``cases`` with independent Gaussian noise on every measured value.

    ``noise`` is a standard deviation relative to the RMS of each case's measured values (per
    quantity: strains, stresses, u, omega); the copies carry that std. Deterministic by
    ``seed``."""
    rng = np.random.default_rng(seed)

    def noisy(v):
        v = np.asarray(v, float)
        sd = noise * float(np.sqrt(np.nanmean(v**2)))
        return v + sd * rng.standard_normal(v.shape), np.full(v.shape, sd)

    out = []
    for c in cases:
        if isinstance(c, StrainCase):
            e, sd = noisy(c.strain)
            out.append(dataclasses.replace(c, strain=e, std=sd))
        elif isinstance(c, StressStrainCase):
            s_, sd = noisy(c.stress)
            out.append(dataclasses.replace(c, stress=s_, std=sd))
        elif isinstance(c, DisplacementCase):
            ch = {}
            if c.u is not None:
                ch["u"], ch["std_u"] = noisy(c.u)
            if c.omega is not None:
                ch["omega"], ch["std_omega"] = noisy(c.omega)
            out.append(dataclasses.replace(c, **ch))
        else:
            raise LoadError(f"not a measurement case: {type(c).__name__}")
    return out


@float64
def synthetic_cases(
    packing: Packing,
    law: ContactLaw,
    *,
    stresses: Sequence | None = None,
    loads: Sequence[tuple] | None = None,
    strains: Sequence | None = None,
    block: Literal["full", "A"] = "full",
    noise: float = 0.0,
    observed: np.ndarray | None = None,
    frame: Literal["reference", "free"] = "reference",
    seed: int = 0,
) -> list:
    """Measurements that ``law`` would produce, optionally with relative Gaussian noise.

    * ``stresses``: conjugate stress vectors (n,) -> :class:`StrainCase` (route a);
    * ``loads``: ``(forces (N, d), moments (N, r))`` pairs -> :class:`DisplacementCase`
      (route b), observing the ``observed`` particles (default all); with ``frame="free"``
      the motions are reported in a translated frame (a seeded random shift);
    * ``strains``: strain vectors -> :class:`StressStrainCase` (route c, ``block``).

    ``noise > 0`` adds noise by :func:`perturb` (same ``seed``)."""
    rng = np.random.default_rng(seed)
    out: list = []
    C = np.asarray(_C_JIT(cached_model(ConstitutiveModel, packing), law))
    for i, s in enumerate(stresses or ()):
        s = np.asarray(s, float)
        out.append(StrainCase(stress=s, strain=np.linalg.solve(C, s), name=f"strain {i}"))
    for i, e in enumerate(strains or ()):
        e = np.asarray(e, float)
        if block == "A":
            dd = packing.dim**2
            out.append(
                StressStrainCase(
                    strain=e[:dd], stress=C[:dd, :dd] @ e[:dd], block="A", name=f"pair {i}"
                )
            )
        else:
            out.append(StressStrainCase(strain=e, stress=C @ e, name=f"pair {i}"))
    if loads:
        model = cached_model(DiscreteModel, packing)
        parts = np.arange(packing.num_particles) if observed is None else np.asarray(observed)
        F = np.stack([model.free_loads(f, m) for f, m in loads])
        X = np.asarray(_SOLVE_JIT(model, law, jnp.asarray(F)))
        for i, (f, m) in enumerate(loads):
            q = np.zeros(packing.num_particles * model.k)
            q[model.free] = X[i]
            q = q.reshape(packing.num_particles, model.k)
            u, w = q[:, : packing.dim], q[:, packing.dim :]
            if frame == "free":
                u = u + rng.standard_normal(packing.dim) * np.abs(u).max()
            out.append(
                DisplacementCase(
                    forces=np.asarray(f, float),
                    moments=np.asarray(m, float),
                    particles=parts,
                    u=u[parts],
                    omega=w[parts],
                    frame=frame,
                    name=f"loads {i}",
                )
            )
    return perturb(out, noise, seed=seed) if noise > 0 else out


def _c_call(model: ConstitutiveModel, law):
    return model(law)


def _solve_many(model: DiscreteModel, law, F):
    c = model.factor(law)
    return jax.vmap(lambda f: model.solve(law, f, c))(F)


_C_JIT = jax.jit(_c_call, static_argnums=0)
_SOLVE_JIT = jax.jit(_solve_many, static_argnums=0)
