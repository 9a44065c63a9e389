"""The optimisation phases of calibration, on the flat parameter vector theta.

* an optax phase (Adam by default, or L-BFGS, or any ``GradientTransformation``) that runs
  until the objective stops falling by 1 % for ``patience`` steps: its job is to reach the
  basin;
* a Levenberg-Marquardt refinement on the residual vector (Marquardt's diagonal scaling),
  which converges to round-off on small residuals;
* Newton's method on the exact Hessian of the objective, where LM has not converged (large
  residuals, e.g. model error: Gauss-Newton converges only linearly there).

:class:`Evaluator` holds the compiled residual, Jacobian and Hessian of one problem
structure (the data are arguments, so repeated calibrations of the same structure compile
once).
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
import optax

from ..caching import Unkeyed
from ..progress import LinePrinter, ProgressEvent
from .parameters import ParameterSpec

__all__ = ["Evaluator", "Printer", "evaluator", "levenberg_marquardt", "newton", "optax_phase"]


class Printer:
    """Progress of the phases: a callable receives ``{"phase", "step", "loss", "theta"}``
    every step; ``True`` writes a line every ``every`` steps (and the last step of each
    phase) to stderr through :class:`jaxgran.progress.LinePrinter`,
    ``calibrate [lm]    3/100    0.52 s  loss 1.234567e-03  kn=1, ks=0.5, G=0.1``."""

    def __init__(self, progress, every: int, spec: ParameterSpec):
        self.cb = progress if callable(progress) else None
        self.lines = LinePrinter(_LINE) if progress and not callable(progress) else None
        self.every = max(int(every), 1)
        self.spec = spec
        self.t0 = time.perf_counter()

    def __call__(self, phase: str, step: int, total: int, loss: float, theta, force=False):
        if self.cb is not None:
            if not force:  # a forced line repeats the last step for the log only
                self.cb({"phase": phase, "step": step, "loss": loss, "theta": np.asarray(theta)})
            return
        if self.lines is None or not (force or step % self.every == 0):
            return
        vals = self.spec.natural(np.asarray(theta))
        shown = ", ".join(
            f"{k}={v:.6g}" if np.ndim(v) == 0 else f"{k}=median {np.median(v):.6g}"
            for k, v in vals.items()
        )
        dt = time.perf_counter() - self.t0
        self.lines(
            ProgressEvent("calibrate", phase, step, total, dt, detail=f"loss {loss:.6e}  {shown}")
        )


#: calibration's log line (:class:`Printer`)
_LINE = "{task} [{message}] {done:>4d}/{total} {elapsed:7.2f} s  {detail}"


class Evaluator:
    """The compiled functions of one problem structure (data are arguments, so repeated
    calibrations of the same structure, e.g. noise trials, compile once).

    ``full(theta) -> (r, J, (pred, energy table))``; ``residual(theta) -> r``; with few
    parameters the residual comes from ``full`` (cached, so an accepted LM step reuses its
    Jacobian)."""

    def __init__(self, evaluate: Callable, n_params: int, n_res: int):
        jac = jax.jacfwd if n_params <= n_res else jax.jacrev
        self._evaluate = evaluate
        self._full = jax.jit(jac(evaluate, has_aux=True))
        self._res = jax.jit(lambda th, data: evaluate(th, data)[0])
        self._vg = jax.jit(
            jax.value_and_grad(lambda th, data: 0.5 * jnp.sum(evaluate(th, data)[0] ** 2))
        )
        self.small = n_params <= 256
        self.data = None
        self.lbfgs = None
        self._hess = None
        self._cache: tuple | None = None

    def set_data(self, data: dict) -> None:
        self.data = data
        self._cache = None

    def full(self, theta):
        theta = np.asarray(theta, dtype=np.float64)
        if self._cache is not None and np.array_equal(self._cache[0], theta):
            return self._cache[1:]
        J, (r, pred, table) = self._full(jnp.asarray(theta), self.data)
        out = (np.asarray(r), np.asarray(J), (np.asarray(pred), np.asarray(table)))
        self._cache = (theta.copy(), *out)
        return out

    def residual(self, theta):
        if self.small:
            return self.full(theta)[0]
        return np.asarray(self._res(jnp.asarray(theta), self.data))

    def hessian(self, theta) -> np.ndarray:
        """The exact Hessian of the objective (compiled on first use)."""
        if self._hess is None:
            obj = lambda th, data: 0.5 * jnp.sum(self._evaluate(th, data)[0] ** 2)
            self._hess = jax.jit(jax.hessian(obj))
        return np.asarray(self._hess(jnp.asarray(theta), self.data))

    def value_and_grad(self, theta):
        if self.small:
            r, J, _ = self.full(theta)
            return 0.5 * float(r @ r), J.T @ r
        v, g = self._vg(jnp.asarray(theta), self.data)
        return float(v), np.asarray(g)

    def loss(self, theta, data):
        """Traceable objective (for optax's L-BFGS line search)."""
        r = self._evaluate(theta, data)[0]
        return 0.5 * jnp.sum(r * r)


@functools.lru_cache(maxsize=16)
def evaluator(key: tuple, make: Unkeyed) -> Evaluator:
    """One :class:`Evaluator` a problem structure ``key`` (``make.value()`` on a miss)."""
    return make.value()


def _jitted_update(opt):
    """``(theta, state, grad) -> (theta, state)``, compiled, of an optax optimizer."""

    @jax.jit
    def update(theta, state, grad):
        updates, state = opt.update(grad, state, theta)
        return optax.apply_updates(theta, updates), state

    return update


@functools.cache
def _adam():
    """The default optimizer and its update, compiled once a process for every calibration."""
    opt = optax.adam(0.05)
    return opt, _jitted_update(opt)


def optax_phase(optimizer, ev: Evaluator, theta, steps, printer, history, phase, patience=0):
    if steps <= 0:
        return np.asarray(theta)
    theta = jnp.asarray(theta)
    if optimizer == "lbfgs":
        if ev.lbfgs is None:  # compiled once per problem structure; data is an argument
            opt = optax.lbfgs()

            def jstep(theta, state, data):
                fn = lambda th: ev.loss(th, data)
                value, grad = optax.value_and_grad_from_state(fn)(theta, state=state)
                updates, state = opt.update(grad, state, theta, value=value, grad=grad, value_fn=fn)
                return optax.apply_updates(theta, updates), state, value

            ev.lbfgs = (opt, jax.jit(jstep))
        opt, jstep = ev.lbfgs

        def step(theta, state):
            return jstep(theta, state, ev.data)

    else:
        opt, update = _adam() if optimizer == "adam" else (optimizer, _jitted_update(optimizer))

        def step(theta, state):
            value, grad = ev.value_and_grad(theta)
            new, state = update(theta, state, jnp.asarray(grad))
            return new, state, value

    state = opt.init(theta)
    best, best_val, last_gain, ref_val = theta, np.inf, 0, np.inf
    for it in range(1, steps + 1):
        new, state, value = step(theta, state)
        value = float(value)
        history.append(value)
        if value < best_val and np.isfinite(value):
            if value < ref_val * (1.0 - 0.01):
                last_gain, ref_val = it, value
            best, best_val = theta, value
        printer(phase, it, steps, value, theta)
        if not np.all(np.isfinite(np.asarray(new))):
            break
        if patience and it - last_gain >= patience:
            printer(phase, it, steps, value, theta, force=True)
            break  # no progress for `patience` steps: leave the rest to the refinement
        theta = new
    return np.asarray(best)  # the best evaluated point (the last update is not evaluated)


def newton(ev: Evaluator, theta, *, xtol, printer, history, max_iter: int = 30):
    """Damped Newton iterations on the exact Hessian with a backtracking line search."""
    theta = np.asarray(theta, dtype=np.float64)
    cost, g = ev.value_and_grad(theta)
    it = 0
    for it in range(1, max_iter + 1):  # noqa: B007
        H = ev.hessian(theta)
        w, V = np.linalg.eigh(0.5 * (H + H.T))
        w = np.maximum(w, 1e-12 * max(float(np.abs(w).max()), 1e-300))  # stay a descent step
        step = -(V / w) @ (V.T @ g)
        t, accepted = 1.0, False
        while t > 1e-6:
            new = theta + t * step
            cn = 0.5 * float(np.sum(ev.residual(new) ** 2))
            if np.isfinite(cn) and cn <= cost:
                accepted = True
                break
            t *= 0.5
        if not accepted:
            return theta, True, it, "Newton: converged (no step decreases the objective)"
        theta = new
        cost, g = ev.value_and_grad(theta)
        history.append(cost)
        printer("newton", it, max_iter, cost, theta)
        if np.linalg.norm(t * step) <= xtol * (1.0 + np.linalg.norm(theta)):
            printer("newton", it, max_iter, cost, theta, force=True)
            return theta, True, it, "Newton: converged (step below xtol)"
    return theta, False, it, "Newton: iteration limit reached"


def levenberg_marquardt(ev: Evaluator, theta, *, max_iter, xtol, printer, history, ftol=1e-14):
    """Levenberg-Marquardt (Marquardt's diagonal scaling) on the residual vector."""
    theta = np.asarray(theta, dtype=np.float64)
    r, J, _ = ev.full(theta)
    cost = 0.5 * float(r @ r)
    lam = 1e-3
    stalled = 0
    converged, it, message = False, 0, "LM: iteration limit reached"
    for it in range(1, max_iter + 1):  # noqa: B007
        g = J.T @ r
        H = J.T @ J
        dg = np.diag(H).copy()
        dg = np.maximum(dg, 1e-12 * max(dg.max(initial=0.0), 1e-300))
        accepted = False
        while lam < 1e16:
            try:
                step = -np.linalg.solve(H + lam * np.diag(dg), g)
            except np.linalg.LinAlgError:
                lam *= 10
                continue
            new = theta + step
            rn = ev.residual(new)
            cn = 0.5 * float(rn @ rn)
            if np.isfinite(cn) and cn <= cost:
                accepted = True
                break
            lam *= 10
        if not accepted:
            converged, message = True, "LM: converged (no step decreases the objective)"
            break
        dcost = cost - cn
        theta, r, cost = new, rn, cn
        lam = max(lam / 10, 1e-15)
        history.append(cost)
        printer("lm", it, max_iter, cost, theta)
        # theta = log(constants): a step is a relative change of the constants (unit-free);
        # |theta| (which the units shift) only where it bounds what theta itself resolves
        if np.linalg.norm(step) <= xtol * (1.0 + np.linalg.norm(theta)):
            converged, message = True, "LM: converged (step below xtol)"
            break
        if cost == 0.0 or np.max(np.abs(g)) == 0.0:
            converged, message = True, "LM: converged (objective or gradient exactly zero)"
            break
        stalled = stalled + 1 if dcost <= ftol * cost else 0
        if stalled >= 3:
            converged, message = True, "LM: converged (objective change below ftol, 3 times)"
            break
        r, J, _ = ev.full(theta)
    printer("lm", it, max_iter, cost, theta, force=True)
    return theta, converged, it, message
