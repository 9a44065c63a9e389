"""The calibration problem: every measured case stacked into one weighted residual vector.

Numpy set-up (which data, which weights, which rigid modes to project out) and pure-JAX
evaluation (:meth:`Problem.predict`, :meth:`Problem.weighted`) through the forward models of
:mod:`.forward`: route (a) strains ``[C]^-1 {sigma}``, route (c) stresses ``[C] {eps}`` (or
its A block), route (b) motions of the discrete solve.

Weighted residuals ``e_i = (y_i - m_i) / s_i``: ``s_i`` the given standard deviation, else
the RMS of the case's data over ``sqrt(weight_i)``; in a free frame the rigid-body part is
projected out.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from ..caching import digest as _digest
from ..conventions import strain_size
from ..errors import LoadError
from ..measurements import DisplacementCase, StrainCase, StressStrainCase
from ..packing import Packing
from .forward import ConstitutiveModel, DiscreteModel, cached_model, fingerprint
from .parameters import ParameterSpec

__all__ = ["Problem", "Segment", "scale_init"]


@dataclasses.dataclass
class Segment:
    """One case's rows of the residual vector."""

    name: str
    route: str
    start: int
    stop: int
    scale: float  # RMS of the case's data
    absolute: bool  # every datum has a std
    Q: np.ndarray | None = None  # orthonormal rigid modes (weighted), free frame


def _sel(a, idx):
    return None if a is None else np.asarray(a, float)[idx]


def _rigid_modes(X: np.ndarray, d: int, r: int) -> tuple[np.ndarray, np.ndarray]:
    """Rigid modes of the observed particles: translations, then rotation(s) (2D: about z);
    ``(Ru (P, d, d + r), Rw (P, r, d + r))``."""
    P, nm = len(X), d + r
    Ru = np.zeros((P, d, nm))
    Rw = np.zeros((P, r, nm))
    for j in range(d):
        Ru[:, j, j] = 1.0
    if d == 2:
        Ru[:, 0, 2], Ru[:, 1, 2], Rw[:, 0, 2] = -X[:, 1], X[:, 0], 1.0
    else:
        for a in range(3):
            ea = np.zeros(3)
            ea[a] = 1.0
            Ru[:, :, d + a] = np.cross(ea[None, :], X)
            Rw[:, a, d + a] = 1.0
    return Ru, Rw


class Problem:
    """All cases stacked into one residual vector (numpy set-up, pure-JAX evaluation).

    ``fixed``, ``solver``: route (b)'s held particles and linear solver (:class:`DiscreteModel`).
    """

    def __init__(self, packing: Packing, cases: Sequence, *, fixed, solver):
        self.packing = packing
        d = packing.dim
        self.d, self.n = d, strain_size(d)
        self.cases = list(cases)
        self._fixed, self._solver = fixed, solver
        self.a_stress, self.a_idx = [], []
        self.c_strain, self.c_idx, self.c_full = [], [], []
        self.b_loads, self.b_idx = [], []
        self.model = None
        self.cmodel = cached_model(ConstitutiveModel, packing)
        y, s, expo, segs = [], [], [], []
        pos = 0
        for i, c in enumerate(self.cases):
            name = c.name or f"case {i}"
            if c.dim != d:
                raise LoadError(f"case {name!r} is {c.dim}D but the packing is {d}D")
            vals, std, weight, e, Rm = self._register(c, i, name)
            if len(vals) == 0:
                raise LoadError(f"case {name!r}: nothing measured")
            scale = float(np.sqrt(np.mean(vals**2)))
            if not scale > 0:
                raise LoadError(f"case {name!r}: every measured value is zero")
            absolute = std is not None and bool(np.all(np.isfinite(std)))
            if absolute:
                sig = np.asarray(std, float)
            else:
                wt = np.ones(len(vals)) if weight is None else np.nan_to_num(weight, nan=1.0)
                sig = scale / np.sqrt(wt)
            seg = Segment(name, c.route, pos, pos + len(vals), scale, absolute)
            if isinstance(c, DisplacementCase) and c.frame == "free":
                U, sv, _ = np.linalg.svd(Rm / sig[:, None], full_matrices=False)
                seg.Q = U[:, sv > 1e-10 * sv.max()]
            segs.append(seg)
            y.append(vals)
            s.append(sig)
            expo.append(np.full(len(vals), e))
            pos += len(vals)
        self.y = np.concatenate(y)
        self.sigma = np.concatenate(s)
        self.exponent = np.concatenate(expo)
        self.segments = segs
        self.rigid_removed = sum(0 if g.Q is None else g.Q.shape[1] for g in segs)
        self.absolute = all(g.absolute for g in segs)
        self.scale_vec = np.concatenate([np.full(g.stop - g.start, g.scale) for g in segs])
        self.order = [
            i
            for kind in (StrainCase, StressStrainCase, DisplacementCase)
            for i, c in enumerate(self.cases)
            if isinstance(c, kind)
        ]
        # predictions are computed route by route; permute them into case order
        route_pos = np.concatenate([np.arange(segs[i].start, segs[i].stop) for i in self.order])
        self.perm = np.empty_like(route_pos)
        self.perm[route_pos] = np.arange(len(route_pos))

    def _register(self, c, i: int, name: str):
        """(values, std, weight, exponent, rigid modes) of one case; records its inputs."""
        if isinstance(c, StrainCase):
            obs = np.flatnonzero(np.isfinite(c.strain))
            self.a_stress.append(np.asarray(c.stress, float))
            self.a_idx.append(len(self.a_idx) * self.n + obs)
            return c.strain[obs], _sel(c.std, obs), _sel(c.weight, obs), -1.0, None
        if isinstance(c, StressStrainCase):
            obs = np.flatnonzero(np.isfinite(c.stress))
            eps = np.zeros(self.n)
            eps[: len(c.strain)] = c.strain
            if c.block != "full":
                eps[self.d * self.d :] = 0.0
            self.c_strain.append(eps)
            self.c_full.append(c.block == "full")
            self.c_idx.append(len(self.c_idx) * self.n + obs)
            return c.stress[obs], _sel(c.std, obs), _sel(c.weight, obs), 1.0, None
        if isinstance(c, DisplacementCase):
            N = self.packing.num_particles
            if c.forces.shape[0] != N:
                raise LoadError(
                    f"case {name!r}: loads for {c.forces.shape[0]} particles, the packing has {N}"
                )
            if self.model is None:
                fx = self._fixed
                fx = fx if isinstance(fx, str | int) else tuple(np.atleast_1d(fx).tolist())
                self.model = cached_model(
                    DiscreteModel, self.packing, fixed=fx, solver=self._solver
                )
            vals, std, weight, idx, Rm = self._displacement_obs(c)
            self.b_loads.append(self.model.free_loads(c.forces, c.moments))
            self.b_idx.append(len(self.b_idx) * N * self.model.k + idx)
            return vals, std, weight, -1.0, Rm
        raise LoadError(f"case {i}: not a measurement case: {type(c).__name__}")

    def _displacement_obs(self, c: DisplacementCase):
        d, r, k = self.d, self.model.r, self.model.k
        X = np.asarray(self.packing.X)[np.asarray(c.particles)]
        Ru, Rw = _rigid_modes(X, d, r)
        vals, std, weight, idx, modes = [], [], [], [], []
        for key, kk, off, R, sd, wt in (
            ("u", d, 0, Ru, c.std_u, c.weight_u),
            ("omega", r, d, Rw, c.std_omega, c.weight_omega),
        ):
            v = getattr(c, key)
            if v is None:
                continue
            v = np.asarray(v, float)
            m = np.isfinite(v)
            sd_a = None if sd is None else np.broadcast_to(np.asarray(sd, float), v.shape)
            wt_a = None if wt is None else np.broadcast_to(np.asarray(wt, float), v.shape)
            dof = np.asarray(c.particles)[:, None] * k + off + np.arange(kk)[None, :]
            vals.append(v[m])
            std.append(np.full(m.sum(), np.nan) if sd_a is None else sd_a[m])
            weight.append(np.ones(m.sum()) if wt_a is None else wt_a[m])
            idx.append(dof[m])
            modes.append(R[m])
        std_c = np.concatenate(std)
        return (
            np.concatenate(vals),
            None if np.isnan(std_c).all() else std_c,
            np.concatenate(weight),
            np.concatenate(idx),
            np.concatenate(modes),
        )

    # -- structure (static) and data (arguments of the compiled functions)
    def data(self) -> dict:
        """The arrays that change between calibrations of the same structure."""
        return {
            "y": jnp.asarray(self.y),
            "sigma": jnp.asarray(self.sigma),
            "S": jnp.asarray(np.stack(self.a_stress)) if self.a_stress else None,
            "E": jnp.asarray(np.stack(self.c_strain)) if self.c_strain else None,
            "F": jnp.asarray(np.stack(self.b_loads)) if self.b_loads else None,
            "Q": tuple(jnp.asarray(g.Q) for g in self.segments if g.Q is not None),
        }

    def key(self) -> tuple:
        """Everything the compiled evaluation depends on besides :meth:`data`."""
        segs = tuple((g.start, g.stop, None if g.Q is None else g.Q.shape) for g in self.segments)
        model = None
        if self.model is not None:
            m = self.model
            model = (m.solver, m.tol, m.maxiter, tuple(m.fixed_particles))
        return (
            fingerprint(self.packing),
            _digest(*self.a_idx, *self.c_idx, *self.b_idx, self.perm, np.asarray(self.order)),
            tuple(self.c_full),
            segs,
            model,
        )

    # -- pure JAX
    def predict(self, law_fn: Callable, theta, spec: ParameterSpec, data: dict):
        """Predictions (n,) in case order and the energy table (cases, parameters): the share
        of each case's strain energy stored in each fitted parameter's springs
        (``p_k dW/dp_k / W`` at the predicted state)."""
        law = law_fn(theta)
        parts, states = [], []  # states: (K, M, k) contact deformations, route order
        B = self.cmodel.B
        if self.a_stress or self.c_strain:
            C = self.cmodel(law)
        if self.a_stress:
            eps = jnp.linalg.solve(C, data["S"].T).T
            parts.append(eps.reshape(-1)[jnp.asarray(np.concatenate(self.a_idx))])
            states.append(jnp.einsum("cai,ki->kca", B, eps))
        if self.c_strain:
            E = data["E"]
            dd = self.d * self.d
            CA = C.at[dd:, :].set(0.0).at[:, dd:].set(0.0)
            full = jnp.asarray(np.asarray(self.c_full))[:, None]
            sig = jnp.where(full, E @ C, E @ CA)
            parts.append(sig.reshape(-1)[jnp.asarray(np.concatenate(self.c_idx))])
            states.append(jnp.einsum("cai,ki->kca", B, E))
        if self.b_loads:
            c = self.model.factor(law)  # one factorisation for every case and tangent
            x = jax.vmap(lambda f: self.model.solve(law, f, c))(data["F"])
            q = self.model.to_full(x)
            parts.append(q.reshape(-1)[jnp.asarray(np.concatenate(self.b_idx))])
            states.append(jnp.einsum("cai,kci->kca", self.model.D, self.model.contact_motions(x)))
        pred = jnp.concatenate(parts)[jnp.asarray(self.perm)]
        table = self._energy_table(law_fn, theta, spec, jnp.concatenate(states))
        return pred, table

    def _energy_table(self, law_fn, theta, spec: ParameterSpec, Y):
        """(cases, parameters) ``p_k dW/dp_k / W`` from the contact deformations Y."""

        def S_of(th):
            return self.cmodel.tangent(law_fn(th))[0]

        W = 0.5 * jnp.einsum("kca,cab,kcb->k", Y, S_of(theta), Y)
        cols = []
        for (_, sl), lg in zip(spec.slices().items(), spec.log, strict=True):
            # d/dtheta is p d/dp for a logarithm; on a linear scale the tangent is p itself
            t = jnp.zeros_like(theta).at[sl].set(1.0 if lg else theta[sl])
            dS = jax.jvp(S_of, (theta,), (t,))[1]
            cols.append(0.5 * jnp.einsum("kca,cab,kcb->k", Y, dS, Y) / W)
        return jnp.stack(cols, axis=1)[jnp.asarray(np.argsort(self.order))]

    def weighted_np(self, pred: np.ndarray) -> np.ndarray:
        """numpy twin of :meth:`weighted`."""
        e = (self.y - pred) / self.sigma
        for g in self.segments:
            if g.Q is not None:
                e[g.start : g.stop] -= g.Q @ (g.Q.T @ e[g.start : g.stop])
        return e

    def weighted(self, pred: jax.Array, data: dict) -> jax.Array:
        """Weighted residuals ``(y - pred) / sigma``, rigid modes projected out (free frame)."""
        e = (data["y"] - pred) / data["sigma"]
        Qs = iter(data["Q"])
        for g in self.segments:
            if g.Q is not None:
                Q = next(Qs)
                seg = e[g.start : g.stop]
                e = e.at[g.start : g.stop].add(-Q @ (Q.T @ seg))
        return e


def scale_init(
    problem: Problem, spec: ParameterSpec, theta0: np.ndarray, pred0: np.ndarray, init: Mapping
) -> np.ndarray:
    """Multiply the parameters not given in ``init`` by the overall factor s that fits best.

    With every parameter scaled by s, predictions of routes (a), (b) scale as 1/s and of (c)
    as s (the energy is linear in every parameter of the linear law; for another law the
    search is a heuristic start); if ``init`` fixes some the fit is only approximate (a 1-D
    search)."""
    e = problem.exponent

    def cost(ls):
        r = problem.weighted_np(pred0 * np.exp(e * ls))
        return float(r @ r)

    log_s = np.linspace(-40, 40, 321) * math.log(10) / 2  # factors 1e-20 .. 1e20
    costs = [cost(ls) for ls in log_s]
    i = int(np.nanargmin(costs))
    lo, hi = log_s[max(i - 1, 0)], log_s[min(i + 1, len(log_s) - 1)]
    for _ in range(60):  # golden section
        a = hi - 0.618 * (hi - lo)
        b = lo + 0.618 * (hi - lo)
        lo, hi = (lo, b) if cost(a) < cost(b) else (a, hi)
    ls = 0.5 * (lo + hi)
    out = theta0.copy()
    for (n, sl), lg in zip(spec.slices().items(), spec.log, strict=True):
        if n not in init:
            out[sl] = out[sl] + ls if lg else out[sl] * math.exp(ls)
    return out
