""":func:`calibrate`: the problem, the parameters, the phases and the report composed."""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence

import jax.numpy as jnp
import numpy as np

from ..caching import Unkeyed
from ..caching import digest as _digest
from ..conventions import float64
from ..errors import ConvergenceError, LoadError, OptionError
from ..law import ContactLaw, LinearContactLaw
from ..measurements import DisplacementCase, Measurements, StrainCase, StressStrainCase
from ..packing import Packing
from .config import (
    DiscreteOptions,
    Optimizer,
    Priors,
    Progress,
    Thresholds,
    finite_values,
    from_keywords,
)
from .forward import contact_adjacency
from .parameters import ParameterSpec, law_fields, make_spec
from .phases import Evaluator, Printer, evaluator, levenberg_marquardt, newton, optax_phase
from .problem import Problem, scale_init
from .result import CalibrationResult
from .uncertainty import diverged, thresholds_report, uncertainty

__all__ = ["calibrate"]

_ROUTES = ("strain", "displacement", "stress_strain")


def _as_cases(data) -> tuple[list, Packing | None]:
    if isinstance(data, Measurements):
        return list(data.cases), data.packing
    if isinstance(data, StrainCase | DisplacementCase | StressStrainCase):
        return [data], None
    cases = list(data)
    if not cases:
        raise LoadError("no measurement cases")
    return cases, None


def _select(cases: list, route) -> list:
    if route == "auto":
        return cases
    keep = {route} if isinstance(route, str) else set(route)
    unknown = keep - set(_ROUTES)
    if unknown:
        raise OptionError(f"unknown route(s) {sorted(unknown)}")
    cases = [c for c in cases if c.route in keep]
    if not cases:
        raise LoadError(f"no case of route(s) {sorted(keep)} in the data")
    return cases


def _check_values(init, fixed, law) -> None:
    """Starting and fixed values: finite (and, on the linear face, positive / >= 0)."""
    generic = law is not None and not isinstance(law, LinearContactLaw)
    for k, v in dict(init or {}).items():
        what = f"init[{k!r}] (a starting value" + ("" if generic else ", on a log scale") + ")"
        finite_values(v, what, positive=None if generic else True)
    if isinstance(fixed, Mapping):
        for k, v in fixed.items():
            finite_values(v, f"fixed[{k!r}]", positive=None if generic else False)


def _regularization(spec: ParameterSpec, priors: Priors, packing: Packing):
    """``(extra(theta) -> residuals, their count, key)`` of the prior and smoothness."""
    prior = dict(priors.prior or {})
    smooth = priors.weights(spec.names)
    for n in prior:
        if n not in spec.names:
            raise OptionError(f"prior on {n!r}, which is not calibrated")
        if not spec.log[spec.names.index(n)]:
            raise OptionError(f"prior on {n!r}: a log-normal prior needs a positive parameter")
    sizes = dict(zip(spec.names, spec.sizes, strict=True))
    smoothed = [n for n in spec.names if sizes[n] > 1 and smooth[n] > 0]
    edges = contact_adjacency(packing) if smoothed else np.zeros((0, 2), np.int64)
    slices = spec.slices()

    def extra(theta):
        parts = [(theta[slices[n]] - math.log(med)) / lstd for n, (med, lstd) in prior.items()]
        if len(edges):
            for n in smoothed:
                t = theta[slices[n]]
                parts.append(math.sqrt(smooth[n]) * (t[edges[:, 0]] - t[edges[:, 1]]))
        return jnp.concatenate(parts) if parts else jnp.zeros(0)

    n_extra = sum(sizes[n] for n in prior) + len(edges) * len(smoothed)
    key = (tuple(sorted(prior.items())), tuple(sorted(smooth.items())), _digest(edges))
    return extra, n_extra, key


def _evaluator_for(problem: Problem, spec: ParameterSpec, priors: Priors) -> Evaluator:
    extra, n_extra, reg_key = _regularization(spec, priors, problem.packing)

    def evaluate(theta, data):
        def law_fn(th):
            return spec.law(th, data["fixed"])

        pred, table = problem.predict(law_fn, theta, spec, data)
        r = jnp.concatenate([problem.weighted(pred, data), extra(theta)])
        return r, (r, pred, table)

    key = (problem.key(), spec.key(), reg_key)
    n_res = len(problem.y) + n_extra
    ev = evaluator(key, Unkeyed(lambda: Evaluator(evaluate, spec.size, n_res)))
    ev.set_data({**problem.data(), "fixed": spec.fixed})
    return ev


def _start(problem: Problem, spec: ParameterSpec, ev: Evaluator, init: Mapping | None):
    """theta0: ``init``, else (linear face) ``kn : ks : G = 1 : 0.5 : r^2`` or (another law)
    the law's own values, scaled by the best overall factor where every parameter is fitted
    (every prediction is homogeneous in them)."""
    init = dict(init or {})
    if spec.linear_face:
        rbar = float(np.mean(np.asarray(problem.packing.radii)))
        base = {"kn": 1.0, "ks": 0.5, "kt": 0.5, "G": rbar**2}
        base.update(Gn=rbar**2, Gs=rbar**2, Gt=rbar**2)
        homogeneous = True
    else:
        base = {n: np.asarray(getattr(spec.fixed, n)) for n in spec.names}
        homogeneous = set(spec.names) >= set(law_fields(spec.fixed))
    theta0 = spec.to_theta({n: init.get(n, base[n]) for n in spec.names})
    if problem.model is not None:
        problem.model.check(spec.fixed_law(spec.natural(theta0)))
    if homogeneous and any(n not in init for n in spec.names):
        pred0 = ev.full(theta0)[2][0]
        theta0 = scale_init(problem, spec, theta0, pred0, init)
    return theta0


def _run_start(ev: Evaluator, th, opt: Optimizer, printer: Printer, small: bool):
    """One start: the optax phase, then LM (then Newton if LM did not converge)."""
    history: list[float] = []
    phases = [(opt.name, 0)]
    th = optax_phase(opt.method, ev, th, opt.steps, printer, history, opt.name, opt.patience)
    conv, iters, msg = False, 0, "no refinement"
    if opt.refine:
        phases.append(("lm", len(history)))
        th, conv, iters, msg = levenberg_marquardt(
            ev, th, max_iter=opt.max_iter, xtol=opt.xtol, printer=printer, history=history
        )
        if not conv and small:
            # large residuals (model error): Gauss-Newton converges only linearly; finish
            # with Newton's method on the exact Hessian, which converges quadratically
            phases.append(("newton", len(history)))
            th, conv, k, msg = newton(ev, th, xtol=opt.xtol, printer=printer, history=history)
            iters += k
    r = ev.residual(th)
    return 0.5 * float(r @ r), np.asarray(th), history, phases, conv, iters, msg


def _optimize(ev: Evaluator, spec: ParameterSpec, theta0, opt: Optimizer, printer: Printer):
    starts = [theta0]
    rng = np.random.default_rng(opt.seed)
    logs = spec.log_mask()
    for _ in range(int(opt.restarts)):
        u = rng.uniform(-math.log(10), math.log(10), size=spec.size)
        starts.append(np.where(logs, theta0 + u, theta0 * np.exp(u)))
    best = None
    for k, th in enumerate(starts):
        out = _run_start(ev, th, opt, printer, spec.size <= 256)
        if best is None or out[0] < best[0]:
            best = out[:-1] + (out[-1] + (f" (start {k})" if opt.restarts else ""),)
    if not np.isfinite(best[0]):
        raise ConvergenceError("calibration diverged (non-finite objective)", iterations=best[5])
    return best[1:]


def _flag_diverged(report: dict, ran_off: dict) -> None:
    old = dict(report["reasons"])
    report["reasons"] = {
        **{n: "; ".join(filter(None, (why, old.pop(n, "")))) for n, why in ran_off.items()},
        **old,
    }
    report["poorly_determined"] = tuple(dict.fromkeys([*ran_off, *report["poorly_determined"]]))


def _result(problem, spec, ev, theta0, best, thresholds: Thresholds, seconds) -> CalibrationResult:
    theta, history, phases, conv, iters, msg = best
    n_data = len(problem.y)
    r_all, J_all, (_, table) = ev.full(theta)
    report = uncertainty(problem, spec, r_all, J_all, theta, n_data, thresholds.values())
    ran_off = diverged(spec, np.asarray(theta0), np.asarray(theta))
    if ran_off:
        conv = False
        msg = f"diverged ({', '.join(ran_off)} not determined by the data); {msg}"
        _flag_diverged(report, ran_off)
    fractions = []
    for row in table:
        fr = {n: float(v) for n, v in zip(spec.names, row, strict=True)}
        fr["fixed constants"] = 1.0 - float(np.sum(row))
        fractions.append(fr)
    est = spec.natural(theta)
    return CalibrationResult(
        estimates=est,
        law=spec.fixed_law(est),
        loss_history=np.asarray(history),
        phases=phases,
        converged=conv,
        iterations=iters,
        message=msg,
        cases=tuple(g.name for g in problem.segments),
        routes=tuple(sorted({g.route for g in problem.segments})),
        energy_fraction=fractions,
        seconds=seconds,
        thresholds=thresholds_report(thresholds),
        diverged=tuple(ran_off),
        **report,
    )


@float64(transformable=False)
def calibrate(
    packing: Packing | None,
    data,
    *,
    law: ContactLaw | None = None,
    fit: Sequence[str] | None = None,
    params: Sequence[str] | None = None,
    fixed: LinearContactLaw | Mapping | None = None,
    init: Mapping | None = None,
    route: str | Sequence[str] = "auto",
    per_contact: Sequence[str] | None = None,
    optimizer: Optimizer | str | object = "adam",
    priors: Priors | None = None,
    discrete: DiscreteOptions | None = None,
    thresholds: Thresholds | None = None,
    progress: Progress | bool | Callable[[dict], None] = False,
    **legacy,
) -> CalibrationResult:
    """Infer contact-law parameters from measurements (routes (a), (b), (c); see the
    package docstring).

    Args:
        packing: the packing (``None`` if ``data`` is a :class:`Measurements` holding one).
        data: a case, a sequence of cases, or :class:`~jaxgran.measurements.Measurements`.
        law: the contact law whose parameters are fitted: ``None`` (default) or a
            :class:`~jaxgran.LinearContactLaw` — the linear face below — or any
            :class:`~jaxgran.law.ContactLaw`, whose fields not fitted keep their values and
            whose fitted fields start at their values (unless ``init`` says otherwise).
        fit: the parameters to calibrate, by field name (``params`` is the same, its
            earlier name). Linear face (default ``kn, ks, G``): 2D ``kn, ks, G``; 3D also
            ``kt, Gn, Gs, Gt`` (``ks`` ties ``kt`` and ``G`` ties ``Gn, Gs, Gt`` unless
            named). Another law: any of its numeric fields (default all). A parameter
            starting positive is fitted as its logarithm, any other on a linear scale.
        fixed: values of the parameters not calibrated (a linear law or ``{name: value}``;
            with ``law=``, ``{field: value}`` applied to it).
        init: starting values ``{name: value}``; default (linear face): ``kn : ks : G = 1 :
            0.5 : r^2`` (r the mean radius) scaled by the best overall factor.
        route: ``"auto"`` (every case by its own forward model) or one or more of
            ``"strain"``, ``"displacement"``, ``"stress_strain"``.
        per_contact: parameters calibrated with one value a contact (M values).
        optimizer: an :class:`Optimizer` (phases, steps, refinement, restarts) or, as
            before, its method (``"adam"``, ``"lbfgs"``, an optax transformation).
        priors: a :class:`Priors` (log-normal priors, smoothness).
        discrete: a :class:`DiscreteOptions` (route (b)'s solver and held particles).
        thresholds: a :class:`Thresholds` (identifiability flags).
        progress: a :class:`Progress`, or its report (``True``: lines on stderr; a callable
            receives ``{"phase", "step", "loss", "theta"}`` every step).
        **legacy: the keywords of earlier versions (``steps``, ``patience``, ``refine``,
            ``max_iter``, ``xtol``, ``restarts``, ``seed``, ``prior``, ``smoothness``,
            ``solver``, ``fixed_particles``, ``rse_threshold``, ``amplification_threshold``,
            ``cond_threshold``, ``progress_every``), which set the fields of the objects.

    Returns:
        :class:`CalibrationResult`.
    """
    t_start = time.perf_counter()
    cfg = from_keywords(optimizer, priors, discrete, thresholds, progress, legacy)
    _check_values(init, fixed, law)
    cases, pk = _as_cases(data)
    packing = packing if packing is not None else pk
    if packing is None:
        raise LoadError("calibrate needs a packing (none given and the data names none)")
    cases = _select(cases, route)
    if fit is not None and params is not None and tuple(fit) != tuple(params):
        raise OptionError("give fit= or params= (the same option), not both")
    names = fit if fit is not None else params
    generic = law is not None and not isinstance(law, LinearContactLaw)
    if names is None:
        names = law_fields(law) if generic else ("kn", "ks", "G")
    spec = make_spec(names, per_contact, fixed, packing.dim, packing.num_contacts, law)
    disc = cfg["discrete"]
    problem = Problem(packing, cases, fixed=disc.fixed_particles, solver=disc.solver)
    ev = _evaluator_for(problem, spec, cfg["priors"])
    theta0 = _start(problem, spec, ev, init)
    printer = Printer(cfg["progress"].report, cfg["progress"].every, spec)
    best = _optimize(ev, spec, theta0, cfg["optimizer"], printer)
    seconds = time.perf_counter() - t_start
    return _result(problem, spec, ev, theta0, best, cfg["thresholds"], seconds)
