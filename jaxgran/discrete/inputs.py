"""Input parsing of :func:`jaxgran.discrete.solve_discrete`: loads, supports and prescribed
motions (numpy, with :class:`jaxgran.errors.LoadError` naming the particle), and the net
load of the applied forces and moments."""

from __future__ import annotations

import warnings
from collections.abc import Mapping

import jax
import jax.numpy as jnp
import numpy as np

from ..conventions import dof_labels, dofs_per_particle
from ..errors import LoadError
from ..packing import Packing
from .solution import LoadImbalance, LoadImbalanceWarning


def _index(value, what: str) -> int:
    """An index from an int, a numpy integer, an integral float (2.0) or a decimal string
    ("2"); anything else (1.7, True, "a") raises LoadError naming ``what``."""
    if isinstance(value, (bool, np.bool_)):
        raise LoadError(f"{what} must be an integer index, got {value!r}")
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)) and float(value).is_integer():
        return int(value)
    if isinstance(value, str) and value.strip().lstrip("+-").isdigit():
        return int(value)
    raise LoadError(f"{what} must be an integer index, got {value!r}")


def _parse_loads(value, name: str, N: int, width: int, d: int) -> np.ndarray:
    """Loads as an (N, width) float array; ``value`` is None, an array or {particle: vec}."""
    out = np.zeros((N, width))
    if value is None:
        return out
    if isinstance(value, Mapping):
        for key, vec in value.items():
            p = _index(key, f"{name}: a key (particle index)")
            if not 0 <= p < N:
                raise LoadError(f"{name}: particle {p} is out of range 0..{N - 1}", particles=[p])
            try:
                v = np.asarray(vec, dtype=np.float64).reshape(-1)
            except (TypeError, ValueError) as exc:
                raise LoadError(
                    f"{name} on particle {p} must be numeric: {exc}", particles=[p]
                ) from exc
            if v.shape != (width,):
                raise LoadError(
                    f"{name} on particle {p} must have {width} component(s) in {d}D, "
                    f"got shape {np.shape(vec)}",
                    particles=[p],
                )
            if not np.all(np.isfinite(v)):
                raise LoadError(
                    f"{name} on particle {p} is NaN or infinite: {v.tolist()}", particles=[p]
                )
            out[p] += v
        return out
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise LoadError(f"{name} must be a numeric ({N}, {width}) array or a dict: {exc}") from exc
    if width == 1 and arr.shape == (N,):
        arr = arr[:, None]
    if arr.shape != (N, width):
        raise LoadError(
            f"{name} must have shape ({N}, {width}) for {N} particles in {d}D, got {arr.shape}"
        )
    bad = np.nonzero(~np.isfinite(arr).all(axis=1))[0]
    if len(bad):
        raise LoadError(
            f"{name} is NaN or infinite at particle(s) {bad[:20].tolist()}"
            + (" ..." if len(bad) > 20 else ""),
            particles=bad,
        )
    return arr


def _nearest_to_origin(packing: Packing) -> int:
    """The particle nearest the origin among those with contacts (any, if none has)."""
    dist = np.linalg.norm(np.asarray(packing.X), axis=1)
    has = packing.contacts_per_particle() > 0
    if has.any():
        dist = np.where(has, dist, np.inf)
    return int(np.argmin(dist))


def _fixed_mask(packing: Packing, fixed) -> np.ndarray:
    """(N, k) bool: the dofs held by ``fixed`` ("centroid", None, indices or an (N,) mask)."""
    N, k = packing.num_particles, dofs_per_particle(packing.dim)
    mask = np.zeros((N, k), dtype=bool)
    if isinstance(fixed, str):
        if fixed != "centroid":
            raise LoadError(f"fixed must be 'centroid', None or particle indices, got {fixed!r}")
        mask[_nearest_to_origin(packing)] = True
    elif fixed is not None:
        idx = np.atleast_1d(np.asarray(fixed))
        if idx.dtype == bool:
            if idx.shape != (N,):
                raise LoadError(f"a boolean fixed mask must have shape ({N},), got {idx.shape}")
            idx = np.nonzero(idx)[0]
        if idx.size and not np.issubdtype(idx.dtype, np.integer):
            raise LoadError(f"fixed must hold particle indices, got {fixed!r}")
        out = idx[(idx < 0) | (idx >= N)]
        if len(out):
            raise LoadError(
                f"fixed names particle(s) {out[:20].tolist()} out of range 0..{N - 1}",
                particles=out,
            )
        mask[idx.astype(np.int64)] = True
    return mask


def _prescribed_key(key, N: int, d: int) -> tuple[int, int]:
    """(particle, dof) of a key of the ``prescribed`` dict (dof an index or a label)."""
    k = dofs_per_particle(d)
    labels = dof_labels(d)
    try:
        p, j = key
    except (TypeError, ValueError) as exc:
        raise LoadError(f"prescribed keys must be (particle, dof) pairs, got {key!r}") from exc
    p = _index(p, f"prescribed: the particle of key {key!r}")
    if isinstance(j, str) and j in labels:
        j = labels.index(j)
    elif isinstance(j, str) and not j.strip().isdigit():
        raise LoadError(
            f"prescribed dof {j!r} of particle {p}: use one of {labels}",
            particles=[p] if 0 <= p < N else [],
        )
    j = _index(j, f"prescribed: the dof of key {key!r}")
    if not 0 <= p < N:
        raise LoadError(f"prescribed: particle {p} is out of range 0..{N - 1}", particles=[p])
    if not 0 <= j < k:
        raise LoadError(
            f"prescribed: dof {j} of particle {p} is out of range 0..{k - 1}", particles=[p]
        )
    return p, j


def _prescribed_number(value, p: int, label: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise LoadError(
            f"prescribed {label} of particle {p} must be a number, got {value!r}",
            particles=[p],
        ) from exc
    if not np.isfinite(v):
        raise LoadError(f"prescribed {label} of particle {p} is NaN or infinite", particles=[p])
    return v


def _parse_constraints(packing: Packing, fixed, prescribed) -> tuple[np.ndarray, np.ndarray]:
    """(constrained (N, k) bool, values (N, k) float, 0 where free)."""
    N, d = packing.num_particles, packing.dim
    k = dofs_per_particle(d)
    mask = _fixed_mask(packing, fixed)
    vals = np.zeros((N, k))
    if prescribed is None:
        return mask, vals
    if isinstance(prescribed, Mapping):
        for key, value in prescribed.items():
            p, j = _prescribed_key(key, N, d)
            vals[p, j] = _prescribed_number(value, p, dof_labels(d)[j])
            mask[p, j] = True
        return mask, vals
    try:
        arr = np.asarray(prescribed, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise LoadError(f"prescribed must be a dict or a numeric ({N}, {k}) array: {exc}") from None
    if arr.shape != (N, k):
        raise LoadError(
            f"prescribed must be a dict or an ({N}, {k}) array with NaN at free dofs, "
            f"got shape {arr.shape}"
        )
    inf = np.nonzero(np.isinf(arr).any(axis=1))[0]
    if len(inf):
        raise LoadError(f"prescribed is infinite at particle(s) {inf[:20].tolist()}", particles=inf)
    given = ~np.isnan(arr)
    mask |= given
    vals[given] = arr[given]
    return mask, vals


# --------------------------------------------------------------------------- traced inputs


def traced_loads(value, name: str, N: int, width: int, d: int) -> jax.Array:
    """Loads as an (N, width) JAX array (their values may be tracers); ``value`` is None, an
    array or {particle: vec}. Shapes and indices are checked (values cannot be)."""
    out = jnp.zeros((N, width))
    if value is None:
        return out
    if isinstance(value, Mapping):
        for key, vec in value.items():
            p = _index(key, f"{name}: a key (particle index)")
            if not 0 <= p < N:
                raise LoadError(f"{name}: particle {p} is out of range 0..{N - 1}", particles=[p])
            v = jnp.asarray(vec, dtype=out.dtype).reshape(-1)
            if v.shape != (width,):
                raise LoadError(
                    f"{name} on particle {p} must have {width} component(s) in {d}D, "
                    f"got shape {np.shape(vec)}",
                    particles=[p],
                )
            out = out.at[p].add(v)
        return out
    arr = jnp.asarray(value, dtype=out.dtype)
    if width == 1 and arr.shape == (N,):
        arr = arr[:, None]
    if arr.shape != (N, width):
        raise LoadError(
            f"{name} must have shape ({N}, {width}) for {N} particles in {d}D, got {arr.shape}"
        )
    return arr


def traced_constraints(packing: Packing, fixed, prescribed) -> tuple[np.ndarray, jax.Array]:
    """(constrained (N, k) bool numpy, values (N, k) JAX) where the prescribed values may be
    tracers: ``prescribed`` must then be a dict (its keys say which dofs are held)."""
    N, d = packing.num_particles, packing.dim
    mask = _fixed_mask(packing, fixed)
    vals = jnp.zeros(mask.shape)
    if prescribed is None:
        return mask, vals
    if not isinstance(prescribed, Mapping):
        raise LoadError(
            "under jax.grad/jit/vmap give prescribed as a dict {(particle, dof): value}: "
            "the NaN of a traced array cannot tell which dofs are held"
        )
    for key, value in prescribed.items():
        p, j = _prescribed_key(key, N, d)
        mask[p, j] = True
        vals = vals.at[p, j].set(jnp.asarray(value, vals.dtype).reshape(()))
    return mask, vals


# --------------------------------------------------------------------------- net load


def net_load(packing: Packing, F_u, F_w):
    """The net force (d,) and net moment about the origin (r,) of the applied loads
    (reactions excluded) and whether both vanish to 1e-9 of the loads' own size (``None``
    for traced loads). numpy for numpy loads, JAX for JAX ones."""
    xp = np if isinstance(F_u, np.ndarray) and isinstance(F_w, np.ndarray) else jnp
    X = xp.asarray(packing.X)
    net_f = F_u.sum(axis=0)
    if packing.dim == 2:
        mom = (X[:, 0] * F_u[:, 1] - X[:, 1] * F_u[:, 0])[:, None]
    else:
        mom = xp.cross(X, F_u)
    net_m = (F_w + mom).sum(axis=0)
    if xp is jnp:
        return net_f, net_m, None
    scale_f = np.abs(F_u).sum()
    scale_m = np.abs(F_w).sum() + np.abs(mom).sum()
    balanced = bool(
        np.all(np.abs(net_f) <= 1e-9 * scale_f) and np.all(np.abs(net_m) <= 1e-9 * scale_m)
    )
    return net_f, net_m, balanced


def load_imbalance(packing: Packing, F_u, F_w, warn: bool, stacklevel: int):
    """The :class:`~jaxgran.discrete.solution.LoadImbalance` of the applied loads
    (:func:`net_load`); with ``warn`` a :class:`LoadImbalanceWarning` when they are not
    self-equilibrated (``stacklevel`` as for :func:`warnings.warn`, counted from the
    caller)."""
    net_f, net_m, balanced = net_load(packing, F_u, F_w)
    if warn and balanced is False:
        warnings.warn(
            f"the applied loads are not self-equilibrated (net force {net_f.tolist()}, net "
            f"moment {net_m.tolist()}): the fixed particle nearest the centroid carries the "
            "difference as a reaction (see solution.reactions, solution.load_imbalance)",
            LoadImbalanceWarning,
            stacklevel=stacklevel + 1,
        )
    return LoadImbalance(force=net_f, moment=net_m, balanced=balanced)
