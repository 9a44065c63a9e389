"""The FIRE loop of :func:`jaxgran.packings.jam.fire` for a periodic box, compiled with numba
(optional: ``pip install "jaxgran[fast]"``; without numba the numpy loop runs).

The same algorithm and constants as the numpy loop (FIRE, Bitzek et al. 2006, with the
FIRE 2.0 back-step of Guenole et al. 2020 and a semi-implicit Euler step), with each step
one pass over the pairs (forces) and one over the particles (the update), instead of a dozen
numpy passes. The loop leaves when the forces are below the tolerance, when the step budget
is spent, or as soon as some particle has moved more than half the skin since the neighbour
list was built -- before computing forces with a list that may miss a pair; the list is then
rebuilt (:func:`neighbour_pairs`) and the loop re-entered. Float64 throughout; the
trajectory equals the numpy loop's up to round-off (sums in another order).
"""

from __future__ import annotations

import math

import numpy as np

try:  # optional dependency
    import numba
except ImportError:  # pragma: no cover - exercised where numba is absent
    numba = None

__all__ = ["available", "fire_periodic"]


def available() -> bool:
    """Whether numba is installed."""
    return numba is not None


def _forces(x, i, j, shift, sig, eps, exponent, F):
    """F (N, d) <- pair forces of U = (eps/alpha)(1 - r/sigma)^alpha over the list."""
    F[:] = 0.0
    d = x.shape[1]
    for c in range(i.shape[0]):
        a, b = i[c], j[c]
        r2 = 0.0
        for k in range(d):
            t = x[b, k] - x[a, k] - shift[c, k]
            r2 += t * t
        r = math.sqrt(r2)
        h = sig[c] - r
        if h <= 0.0:
            continue
        if exponent == 2.0:
            mag = eps / (sig[c] * sig[c]) * h
        else:
            mag = eps / sig[c] * (h / sig[c]) ** (exponent - 1.0)
        s = mag / max(r, 1e-300)
        for k in range(d):
            f = s * (x[b, k] - x[a, k] - shift[c, k])
            F[b, k] += f
            F[a, k] -= f


def _loop(x, v, F, st, i, j, shift, sig, x_ref, eps, exponent, ftol2, max_steps, half2, dt_max):
    """FIRE steps until converged, out of steps or stale; st = [dt, alpha, npos, steps]."""
    n_min, f_inc, f_dec, a0, f_a = 5, 1.1, 0.5, 0.1, 0.99
    n, d = x.shape
    dt, alpha, npos, steps = st[0], st[1], int(st[2]), int(st[3])
    status = 0  # 0 out of steps, 1 converged, 2 stale list
    while True:
        fmax2 = 0.0
        power = 0.0
        for p in range(n):
            s = 0.0
            for k in range(d):
                s += F[p, k] * F[p, k]
                power += F[p, k] * v[p, k]
            fmax2 = max(fmax2, s)
        if fmax2 < ftol2:
            status = 1
            break
        if steps >= max_steps:
            break
        if power > 0:
            npos += 1
            if npos > n_min:
                dt = min(dt * f_inc, dt_max)
                alpha *= f_a
        else:
            npos = 0
            for p in range(n):
                for k in range(d):
                    x[p, k] -= 0.5 * dt * v[p, k]
                    v[p, k] = 0.0
            dt *= f_dec
            alpha = a0
        vv = 0.0
        ff = 0.0
        for p in range(n):
            for k in range(d):
                v[p, k] += dt * F[p, k]
                vv += v[p, k] * v[p, k]
                ff += F[p, k] * F[p, k]
        vn, fn = math.sqrt(vv), math.sqrt(ff)
        moved = 0.0
        for p in range(n):
            m2 = 0.0
            for k in range(d):
                if fn > 0:
                    v[p, k] = (1.0 - alpha) * v[p, k] + alpha * vn / fn * F[p, k]
                x[p, k] += dt * v[p, k]
                t = x[p, k] - x_ref[p, k]
                m2 += t * t
            moved = max(moved, m2)
        steps += 1
        if moved > half2:
            status = 2
            break
        _forces(x, i, j, shift, sig, eps, exponent, F)
    st[0], st[1], st[2], st[3] = dt, alpha, npos, steps
    return status


if numba is not None:
    _forces = numba.njit(cache=False, fastmath=False)(_forces)
    _loop = numba.njit(cache=False, fastmath=False)(_loop)


def fire_periodic(system, x, *, ftol: float, max_steps: int, dt_start: float, dt_max: float):
    """:func:`jaxgran.packings.jam.fire` for a periodic :class:`SoftSpheres` (module doc).
    Returns (x, forces (N, d), steps) as the numpy loop does."""
    eps = 1.0 if system.energy_scale is None else float(system.energy_scale)
    x = np.array(x, dtype=np.float64)
    v = np.zeros_like(x)
    F = np.empty_like(x)
    st = np.array([dt_start, 0.1, 0.0, 0.0])
    system.pair_geometry(x)  # builds the list if needed
    args = (eps, float(system.exponent), ftol * ftol, int(max_steps), (0.5 * system.skin) ** 2)
    _forces(x, system.i, system.j, system.shift, system.sig, eps, args[1], F)
    while True:
        status = _loop(
            x,
            v,
            F,
            st,
            system.i,
            system.j,
            system.shift,
            system.sig,
            system.x_ref,
            *args,
            float(dt_max),
        )
        if status != 2:
            break
        system._rebuild(x)
        _forces(x, system.i, system.j, system.shift, system.sig, eps, args[1], F)
    steps = int(st[3])
    F_out = system.forces(x)  # the numpy forces, as the numpy loop returns
    return x, F_out, steps + 1 if status == 1 and steps < max_steps else steps
