"""The machinery of :mod:`jaxgran.sweep`: ``jit(vmap(fn))`` over chunks of a batch, sharded
over every JAX device with ``jax.sharding`` (a 1-D ``Mesh`` over all devices and a
``NamedSharding`` of the batch axis, the batch padded to a multiple of the device count)
when more than one device is present. The same code runs on one CPU, several GPUs, or
several hosts after ``jax.distributed.initialize()`` (global arrays are made with
``jax.make_array_from_callback`` and gathered with ``process_allgather``)."""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable, Sequence

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from .caching import Unkeyed
from .conventions import float64
from .errors import LoadError
from .progress import reporter
from .runtime import warn_if_unconfigured

__all__ = ["RunStats", "batched_map", "stable"]


def stable(model, kind: str, make: Callable) -> Callable:
    """The same function object for the same (cached) model, so that jit caches hit."""
    return _stable_fn(model, kind, Unkeyed(make))


@functools.lru_cache(maxsize=64)
def _stable_fn(model, kind: str, make: Unkeyed) -> Callable:
    return make.value()


@functools.lru_cache(maxsize=64)
def _jitted(fn: Callable, devices: tuple | None):
    """``(jit(vmap(fn)), sharding)``: one a (function, devices), so repeated sweeps reuse
    it; sharded over a 1-D mesh of ``devices`` (None: not sharded, sharding None)."""
    if devices is None:
        return jax.jit(jax.vmap(fn)), None
    sh = NamedSharding(Mesh(np.asarray(devices), ("batch",)), PartitionSpec("batch"))
    return jax.jit(jax.vmap(fn), in_shardings=(sh,), out_shardings=sh), sh


@dataclasses.dataclass(frozen=True)
class RunStats:
    """What one :func:`batched_map` did (``with_stats=True``).

    Fields: ``devices`` (in the mesh, 1 if not sharded), ``sharded``, ``batch`` (B),
    ``chunk`` (points a call), ``chunks`` (calls), ``padded_to`` (the last chunk's padded
    size), ``output_devices`` (devices holding the last chunk's output)."""

    devices: int
    sharded: bool
    batch: int
    chunk: int
    chunks: int
    padded_to: int
    output_devices: int


def _put(x: np.ndarray, sharding) -> jax.Array:
    if jax.process_count() > 1:
        return jax.make_array_from_callback(x.shape, sharding, lambda idx: x[idx])
    return jax.device_put(x, sharding)


def _gather(x) -> np.ndarray:
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        return np.asarray(multihost_utils.process_allgather(x, tiled=True))
    return np.asarray(x)


@float64(transformable=False, use_instead="jax.vmap over jaxgran.constitutive_matrix")
def batched_map(
    fn: Callable,
    batched,
    *,
    shard: bool | str = "auto",
    chunk_size: int | None = None,
    devices: Sequence | None = None,
    progress=None,
    with_stats: bool = False,
):
    """``fn`` applied to every slice of a batched pytree, as numpy arrays (B, ...); with
    ``with_stats=True``, ``(result, RunStats)``.

    Args:
        fn: a pure-JAX function of one unbatched pytree (closed-over arrays are
            replicated).
        batched: a pytree whose every leaf has the leading batch axis B.
        shard: ``"auto"`` — shard the batch over all devices when there are several;
            ``True``/``False`` force it on/off.
        chunk_size: evaluate at most this many points at a time (memory); rounded up to a
            multiple of the device count. Default: all at once.
        devices: the devices of the mesh (default ``jax.devices()``, all hosts').
        progress: None (silent), True (a tqdm bar over the B points on stderr) or a
            callable receiving :class:`jaxgran.progress.ProgressEvent` after every chunk.
        with_stats: also return the :class:`RunStats` of the run (devices, chunks).

    Every chunk is padded (repeating its last point) to a multiple of the device count
    (and, after the first, to the chunk size, so one compilation serves all chunks).
    """
    leaves = jax.tree.leaves(batched)
    if not leaves:
        raise LoadError("batched_map needs at least one batched array")
    warn_if_unconfigured("jaxgran.sweep")  # batched solves: jaxlib's CPU hang (jaxgran.runtime)
    B = int(np.shape(leaves[0])[0])
    if any(np.shape(x)[0] != B for x in leaves):
        raise LoadError("every batched leaf needs the same leading size")
    host = jax.tree.map(lambda x: np.asarray(x), batched)
    devs = list(devices) if devices is not None else jax.devices()
    ndev = len(devs)
    use_shard = (shard == "auto" and ndev > 1) or shard is True
    step = ndev if use_shard else 1
    misses = _jitted.cache_info().misses
    jf, sh = _jitted(fn, tuple(devs) if use_shard else None)
    fresh = _jitted.cache_info().misses > misses
    chunk = B if chunk_size is None else max(1, int(chunk_size))
    chunk = int(math.ceil(chunk / step) * step)
    outs = []
    rep = reporter(progress, "sweep", B, unit="point")
    rep.phase("compiling and evaluating" if fresh else "evaluating")
    size = out_devs = 0
    for start in range(0, B, chunk):
        stop = min(start + chunk, B)
        size = chunk if B > chunk else int(math.ceil((stop - start) / step) * step)
        idx = np.minimum(np.arange(start, start + size), stop - 1)
        part = jax.tree.map(lambda x, idx=idx: x[idx], host)
        if use_shard:
            part = jax.tree.map(lambda x: _put(np.ascontiguousarray(x), sh), part)
        res = jf(part)
        out_devs = len(jax.tree.leaves(res)[0].sharding.device_set)
        outs.append(jax.tree.map(lambda y, n=stop - start: _gather(y)[:n], res))
        rep.advance(stop - start, f"{stop}/{B} points")
    rep.close()
    out = jax.tree.map(lambda *ys: np.concatenate(ys, axis=0), *outs)
    if not with_stats:
        return out
    stats = RunStats(ndev if use_shard else 1, use_shard, B, chunk, len(outs), size, out_devs)
    return out, stats
