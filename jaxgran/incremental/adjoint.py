"""Gradients of a load path's outputs by an adjoint (reverse) sweep along the path.

The scalar ``J`` (:class:`Objective`: a linear functional of the recorded stresses at one
step or summed over steps, or the peak of a stress component) depends on the law's
parameters ``theta`` (``mu``, ``kn``, ``ks``, ``G``, ``mu_r``; scalar or per contact)
through every converged increment. Increment ``s`` (from the state ``s_{s-1}``, the unknowns
``x_{s-1}``) is the equilibrium, on its free unknowns,

    F_target,f(lam_s) = [A^T fm(theta, s_{s-1}, A (x_s - x_{s-1}))]_f,

``fm`` the return mapping (:mod:`.contact`), ``A`` the contact kinematics (:mod:`.system`),
the prescribed entries of ``x_s`` the target's, ``s_s = (z_{s-1} + dz, fm)``. Its tangent
linearization is the forward sweep of :mod:`.sensitivity` (one solve with ``K_ff`` per
parameter per increment). The adjoint sweep is its transpose, run backward from the last
step: with the cotangents ``(bar fm_s, bar z_s)`` of the state, ``bar x_s`` of the unknowns
and ``bar F_s`` of the loads of step ``s``,

    v   = bar x_s + A^T (bar z_s + T^T bar fm_s)           (T: consistent tangent, (M, k, k))
    K_ff^T y_f = v_f                                       (the transposed tangent: with
                                                            sliding K is not symmetric)
    c   = bar fm_s - A y
    bar theta += (d fm / d theta)^T c,  bar s_{s-1} = (d fm / d s_prev)^T c + (bar z_s, 0)
    w   = A^T (bar z_s + (d fm / d dz)^T c),  bar x_{s-1} = -w,
    bar x_start += [bar x_s + w]_prescribed,  bar F_start, bar F_end += (1 - lam, lam) (bar F_s + y)

(the vector-Jacobian products by :func:`jax.vjp` of the return mapping), and at the start
of a target the loads it starts from (the internal force where a prescribed entry turns free,
else the previous loads) pass their cotangents to the state and loads of that step. One
transposed solve per increment gives the gradient with respect to every parameter -- every
contact's, too (``per_contact=True``: ``dJ/dkn_c`` for each contact at the cost of the
scalar gradient). The solve applies the factorization the increment's Newton iterations
kept (:meth:`.newton.LinearSolver.solve_transposed`: SuperLU ``trans='T'``, GMRES on
``K_ff^T`` where the tangent changed since), so the backward pass factors only where that
GMRES fails or the free set changed at the last iterate; it re-evaluates each increment's
tangent (one :func:`.system.evaluate`).

Use: record the path with a :class:`PathTape` (``load_path(..., tape=PathTape())``), then
:func:`path_gradient`. The tape holds every step's contact state and unknowns and a handle
on each increment's factorization (``keep_factorizations=False`` keeps none: the backward
pass then factors where its own GMRES needs it). Valid, as the forward sweep, where the
contact statuses are locally constant (away from the kinks of the piecewise-linear law);
the derivatives of the reference state (its carried forces) are zero. Not transformable
(numpy and SuperLU at the edges); the gradients equal the forward sweep's.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from ..conventions import float64
from ..errors import OptionError
from ..packing import Packing
from ..progress import reporter
from ..stress import stress_measures
from .contact import _per
from .sensitivity import PARAMETERS, _fm_state, deformation
from .system import evaluate, internal_force

__all__ = ["Objective", "PathTape", "path_gradient"]

_MEASURES = ("sigma", "T", "M", "E")


@jax.jit
def _pullback(law, state, dz, normals, rstar, cot):
    """(d fm / d law)^T cot, (d fm / d state)^T cot, (d fm / d dz)^T cot (M contacts)."""
    _, vjp = jax.vjp(lambda lw, st, z: _fm_state(lw, st, z, normals, rstar), law, state, dz)
    return vjp(cot)


@dataclasses.dataclass(frozen=True)
class Objective:
    """A scalar ``J`` of a load path's recorded outputs (:class:`.outputs.PathResult`):

        J = sum_(s, name) <W_(s, name), name_s>,   name in sigma (d, d), T (d, d, d; free
            packings, eqn 50), M (d, r), E (d, d; periodic cells)

    or, with ``peak = (i, j)``, ``sigma_ij`` at the step where ``|sigma_ij|`` peaks (its
    gradient there is the peak's where the peak is a smooth maximum or a plateau, as
    :meth:`.outputs.PathResult.peak_sensitivity`). Build with :meth:`at`, :meth:`over_steps`,
    :meth:`peak_stress`; ``+`` adds objectives (a peak term counts once).

    Fields: ``terms`` ((step, name, weight array), ...); ``peak`` (i, j) or None."""

    terms: tuple = ()
    peak: tuple | None = None

    @classmethod
    def at(cls, step: int, *, sigma=None, T=None, M=None, E=None) -> Objective:
        """``W : measure`` at one recorded ``step`` (negative counts from the end)."""
        given = dict(sigma=sigma, T=T, M=M, E=E)
        terms = tuple(
            (int(step), k, np.asarray(v, float)) for k, v in given.items() if v is not None
        )
        if not terms:
            raise OptionError("Objective.at: give at least one of sigma=, T=, M=, E= (weights)")
        return cls(terms=terms)

    @classmethod
    def over_steps(cls, *, sigma=None, T=None, M=None, E=None) -> Objective:
        """``sum_s W_s : measure_s``: weights with a leading axis over the recorded steps
        (S, ...) (step 0, the reference, included)."""
        terms = []
        for k, v in dict(sigma=sigma, T=T, M=M, E=E).items():
            if v is not None:
                v = np.asarray(v, float)
                terms += [(s, k, v[s]) for s in range(v.shape[0]) if np.any(v[s])]
        return cls(terms=tuple(terms))

    @classmethod
    def peak_stress(cls, i: int = 0, j: int = 1) -> Objective:
        """``sigma_ij`` at the step of the peak ``|sigma_ij|``."""
        return cls(peak=(int(i), int(j)))

    def __add__(self, other: Objective) -> Objective:
        if self.peak is not None and other.peak is not None:
            raise OptionError("an Objective holds at most one peak term")
        return Objective(self.terms + other.terms, self.peak or other.peak)

    def resolved(self, sigma) -> tuple:
        """The terms with steps made non-negative and the peak resolved on the recorded
        ``sigma`` (S, d, d)."""
        S, d = sigma.shape[0], sigma.shape[1]
        out = []
        for s, name, w in self.terms:
            if name not in _MEASURES:
                raise OptionError(f"unknown measure {name!r}: use one of {', '.join(_MEASURES)}")
            if not -S <= s < S:
                raise OptionError(f"objective step {s} outside the {S} recorded steps")
            out.append((s % S, name, w))
        if self.peak is not None:
            i, j = self.peak
            if not (0 <= i < d and 0 <= j < d):
                raise OptionError(f"peak component ({i}, {j}) outside the {d}x{d} stress")
            k = int(np.argmax(np.abs(sigma[:, i, j])))
            w = np.zeros((d, d))
            w[i, j] = 1.0
            out.append((k, "sigma", w))
        return tuple(out)

    def value(self, result) -> float:
        """``J`` of a :class:`.outputs.PathResult` (e.g. for finite differences)."""
        total = 0.0
        for s, name, w in self.resolved(np.asarray(result.sigma)):
            arr = getattr(result, name)
            if arr is None:
                raise OptionError(f"the path records no {name} (periodic: no T; free: no E)")
            total += float(np.sum(w * np.asarray(arr)[s]))
        return total


class PathTape:
    """Records along :func:`~.driver.load_path` (``tape=``) what the adjoint sweep needs:
    every step's contact state and unknowns, and per increment the prescribed and free
    sets, the load factor, the target and (``keep_factorizations``) a handle on the
    factorization of the tangent kept then. Same calls from the driver as
    :class:`.sensitivity.Sensitivity` (``start_segment``, ``advance``). One path per tape."""

    def __init__(self, keep_factorizations: bool = True):
        self.keep_factorizations = bool(keep_factorizations)
        self.system = self.law = self.linear = None
        self.states, self.xs, self.increments, self.segments = [], [], [], []

    def bind(self, system, law, state, linear) -> None:
        """Called by the driver at the start: the system, law, reference state, solver."""
        if self.system is not None:
            raise OptionError("a PathTape records one load path: make a new one for another")
        self.system, self.law, self.linear = system, law, linear
        self.states, self.xs = [state], [np.zeros(system.size)]

    def start_segment(self, start_loads_from_internal, hold) -> None:
        self.segments.append((len(self.states) - 1, start_loads_from_internal.copy(), hold.copy()))

    def advance(self, state_prev, x_prev, inc, prescribed, lam, free, linear) -> None:
        keep = linear.factorization if self.keep_factorizations else None
        self.increments.append(
            dict(segment=len(self.segments) - 1, prescribed=prescribed.copy(),
                 free=free.copy(), lam=float(lam), factorization=keep)
        )  # fmt: skip
        self.states.append(inc.state)
        self.xs.append(np.asarray(inc.x).copy())

    @property
    def steps(self) -> int:
        return len(self.states)

    def sigma(self) -> np.ndarray:
        """(S, d, d) the recorded stresses (eqn 45), as :class:`.outputs.PathResult`."""
        l = np.asarray(self.system.branch)
        return np.stack([l.T @ np.asarray(st.f) / self.system.volume for st in self.states])


def _measure_cotangents(system, terms):
    """{step: (bar fm (M, k), bar x (size,))}: the gradient of the linear terms over the
    contact forces and couples, and over x (the E entries)."""
    s = system
    free_packing = isinstance(s.packing, Packing)
    l = jnp.asarray(s.branch)

    def measures(f, m):
        if free_packing:
            sm = stress_measures(s.packing, f, m)
            return {"sigma": sm.sigma, "T": sm.T, "M": sm.M}
        return {"sigma": l.T @ f / s.volume, "M": l.T @ m / s.volume}

    by_step = {}
    for step, name, w in terms:
        by_step.setdefault(step, []).append((name, w))
    zero_f, zero_m = jnp.zeros((s.M, s.d)), jnp.zeros((s.M, s.k - s.d))
    out = {}
    for step, items in by_step.items():
        bx = np.zeros(s.size)
        lin = []
        for name, w in items:
            if name == "E":
                if not s.periodic:
                    raise OptionError("an E objective needs a periodic cell")
                bx[s.N * s.k :] += np.asarray(w, float).reshape(s.d * s.d)
            elif name == "T" and not free_packing:
                raise OptionError("T is not defined in a periodic cell (outputs module)")
            else:
                lin.append((name, jnp.asarray(w)))

        def J(f, m, lin=lin):
            meas = measures(f, m)
            return sum(jnp.sum(w * meas[name]) for name, w in lin) if lin else 0.0 * f.sum()

        gf, gm = jax.grad(J, argnums=(0, 1))(zero_f, zero_m)
        out[step] = (np.concatenate([np.asarray(gf), np.asarray(gm)], axis=1), bx)
    return out


def _check(tape, objective, parameters):
    if not isinstance(tape, PathTape) or tape.system is None:
        raise OptionError("path_gradient needs a PathTape that recorded a path: "
                          "load_path(..., tape=PathTape())")  # fmt: skip
    if not isinstance(objective, Objective):
        raise OptionError(f"objective must be an Objective, got {type(objective).__name__}")
    for p in parameters:
        if p not in PARAMETERS:
            raise OptionError(f"unknown parameter {p!r}: use one of {', '.join(PARAMETERS)}")


def _segment_start(s, mask_int, hold, acc, cot):
    """Reverse of :meth:`.sensitivity.Sensitivity.start_segment`: the start loads were the
    internal force (``mask_int``) or the previous loads; held loads end where they start."""
    bstart = acc["start"] + np.where(hold, acc["end"], 0.0)
    cot["fm"] = cot["fm"] + deformation(s, np.where(mask_int, bstart, 0.0))
    cot["F"] = cot["F"] + np.where(mask_int, 0.0, bstart)
    cot["x"] = cot["x"] + acc["x"]


def _increment_back(tape, i, law_b, cot, acc, handles):
    """Reverse of increment ``i`` (from step i to i + 1): updates ``cot`` (the cotangents
    of step i + 1 become those of step i) and the target's ``acc``; returns bar law."""
    s, rec = tape.system, tape.increments[i]
    st_prev, dx = tape.states[i], tape.xs[i + 1] - tape.xs[i]
    out = evaluate(s, tape.law, st_prev, dx)
    bfm, bz, bx = cot["fm"], cot["z"], cot["x"]
    v = bx + internal_force(s, bz + np.einsum("cab,ca->cb", out["T"], bfm))
    free = rec["free"]
    start = handles.get(id(rec["factorization"]), rec["factorization"])
    start = handles.get("last") if start is None else start
    y, used = tape.linear.solve_transposed(out, free, np.where(free, v, 0.0), start)
    handles["last"] = used
    if rec["factorization"] is not None and used is not rec["factorization"]:
        handles[id(rec["factorization"])] = used
    c = bfm - deformation(s, y)
    g_law, g_state, g_dz = _pullback(law_b, st_prev, jnp.asarray(out["dz"]), s.normals,
                                     s.rstar, jnp.asarray(c))  # fmt: skip
    w = internal_force(s, bz + np.asarray(g_dz))
    acc["x"] = acc["x"] + np.where(rec["prescribed"], bx + w, 0.0)
    bF = cot["F"] + y
    acc["start"] = acc["start"] + (1.0 - rec["lam"]) * bF
    acc["end"] = acc["end"] + rec["lam"] * bF
    cot["fm"] = np.concatenate([np.asarray(g_state.f), np.asarray(g_state.m)], axis=1)
    cot["z"] = bz + np.asarray(g_state.z)
    cot["x"] = -w
    cot["F"] = np.zeros(s.size)
    return g_law


@float64(transformable=False)
def path_gradient(tape: PathTape, objective: Objective, parameters=("mu", "kn", "ks", "G"),
                  *, per_contact: bool = False, progress=None) -> dict:  # fmt: skip
    """``{parameter: dJ/dparameter}`` by the adjoint sweep (module docstring).

    Args:
        tape: a :class:`PathTape` that recorded the path (``load_path(..., tape=tape)``).
        objective: the :class:`Objective` ``J``.
        parameters: names among ``mu``, ``kn``, ``ks``, ``G``, ``mu_r``.
        per_contact: ``True``: (M,) gradients ``dJ/dp_c`` for every contact (the scalar
            gradient is their sum); else a float for a scalar parameter and (M,) for a
            per-contact one.
        progress: ``progress=`` as :mod:`jaxgran.progress` (one unit per increment).

    Returns floats or (M,) arrays; one transposed solve per increment for all of them."""
    _check(tape, objective, parameters)
    s = tape.system
    law_f = jax.tree_util.tree_map(lambda v: jnp.asarray(v, float), tape.law)
    law_b = _per(law_f, s.M)
    seeds = _measure_cotangents(s, objective.resolved(tape.sigma()))
    zero = np.zeros((s.M, s.k))
    cot = {"fm": zero, "z": zero, "x": np.zeros(s.size), "F": np.zeros(s.size)}
    grad = jax.tree_util.tree_map(np.zeros_like, law_b)
    acc, current, handles = None, None, {"last": tape.linear.factorization}
    rep = reporter(progress, "adjoint sweep", len(tape.increments), unit="increment")
    for i in range(len(tape.increments) - 1, -1, -1):
        if i + 1 in seeds:
            cot["fm"] = cot["fm"] + seeds[i + 1][0]
            cot["x"] = cot["x"] + seeds[i + 1][1]
        seg = tape.increments[i]["segment"]
        if seg != current:
            acc = {"start": np.zeros(s.size), "end": np.zeros(s.size), "x": np.zeros(s.size)}
            current = seg
        g = _increment_back(tape, i, law_b, cot, acc, handles)
        grad = jax.tree_util.tree_map(lambda a, b: a + np.asarray(b), grad, g)
        first, mask_int, hold = tape.segments[seg]
        if first == i:
            _segment_start(s, mask_int, hold, acc, cot)
        rep.advance(1)
    rep.close()
    result = {}
    for p in parameters:
        gp = np.asarray(getattr(grad, p))
        result[p] = gp if (per_contact or np.ndim(getattr(tape.law, p)) != 0) else float(gp.sum())
    return result
