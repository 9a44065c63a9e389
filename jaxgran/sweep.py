"""Parameter sweeps: vmapped (and sharded) evaluation over many spring constants or packings.

* :func:`law_grid` / :func:`law_samples` — a batch of contact laws (a
  :class:`~jaxgran.LinearContactLaw` whose constants have a leading batch axis B) from a grid
  (Cartesian product) or from samples;
* :func:`sweep_constitutive` — [C] (B, n, n) for every law (one jitted ``vmap``);
* :func:`sweep_moduli` — macroscopic moduli (:func:`jaxgran.moduli.moduli_from_C`, also
  importable from here) from the symmetric part of the uniform-strain block A of [C] (and
  "relaxed" ones, with the higher-order stresses zero: the Schur complement of A);
* :func:`sweep_discrete` — the discrete method for every law (dense Cholesky; small packings);
* :func:`stack_packings` / :func:`sweep_packings` — the same over a batch of packings
  (equal sizes; for [C] and the moduli, unequal ones padded with massless dummy contacts);
* :func:`batched_map` — the machinery: ``jit(vmap(fn))`` over chunks of the batch, sharded
  over every JAX device with ``jax.sharding`` (a 1-D ``Mesh`` over all devices and a
  ``NamedSharding`` of the batch axis, the batch padded to a multiple of the device count)
  when more than one device is present. The same code runs on one CPU, several GPUs, or
  several hosts after ``jax.distributed.initialize()`` (global arrays are made with
  ``jax.make_array_from_callback`` and gathered with ``process_allgather``).

Moduli: the Voigt averages of :mod:`jaxgran.moduli` (2D, plane: bulk ``K = (D11 + D22 +
2 D12)/4``, ``shear_xy = D33``, ``shear_pure = (D11 + D22 - 2 D12)/4``, ``shear`` their mean,
Young's modulus ``4 K mu / (K + mu)``, Poisson's ratio ``(K - mu)/(K + mu)``; 3D bulk and
shear), D the Voigt matrix of A with engineering shears. A involves only
the stretch springs (kn, ks), so the A-moduli do not depend on G; the relaxed moduli do.

Shapes: B batch, N particles, M contacts, d, r, n = 12 (2D) or 36 (3D).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Callable, Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from .caching import Unkeyed
from .calibrate import ConstitutiveModel, DiscreteModel, cached_model
from .conventions import float64, rotation_dim
from .errors import LoadError, OptionError, PackingError
from .law import LinearContactLaw
from .moduli import MODULI_NAMES_2D, MODULI_NAMES_3D, moduli_from_C
from .operators import branch_strain_operator, constitutive_from_blocks, strain_operator, tangent
from .packing import Packing
from .progress import reporter
from .runtime import warn_if_unconfigured

__all__ = [
    "LawGrid",
    "RunStats",
    "batched_map",
    "law_grid",
    "law_samples",
    "moduli_from_C",
    "moduli_table",
    "stack_packings",
    "sweep_constitutive",
    "sweep_discrete",
    "sweep_moduli",
    "sweep_packings",
]

_LAW_NAMES = ("kn", "ks", "kt", "Gn", "Gs", "Gt")


# --------------------------------------------------------------------------- batches of laws


@dataclasses.dataclass(frozen=True)
class LawGrid:
    """A batch of B contact laws and the constants that made them.

    Fields:
        law: a :class:`~jaxgran.LinearContactLaw` whose six constants are (B,) arrays (or
            (B, M) for per-contact fields).
        shape: the grid's shape (``(B,)`` for samples); ``B = prod(shape)``.
        axes: ``{name: values}`` the axes of the grid, in order (empty for samples).
        points: ``{name: (B,) values}`` of every named input (``kn``, ``ks``, ``G``,
            ``ks_over_kn``, ...) at every point, in C order of ``shape``.
    """

    law: LinearContactLaw
    shape: tuple[int, ...]
    axes: dict
    points: dict

    def __len__(self) -> int:
        return int(np.prod(self.shape))


def _law_from_points(pts: Mapping[str, np.ndarray], d: int) -> LinearContactLaw:
    B = len(next(iter(pts.values())))
    kn = np.asarray(pts["kn"], float)
    if "ks" in pts:
        ks = np.asarray(pts["ks"], float)
    elif "ks_over_kn" in pts:
        ks = np.asarray(pts["ks_over_kn"], float) * kn
    else:
        ks = np.zeros(B)
    G = np.asarray(pts.get("G", np.zeros(B)), float)
    if "G_over_kn" in pts:
        G = np.asarray(pts["G_over_kn"], float) * kn
    kt = np.asarray(pts.get("kt", ks), float)
    Gn = np.asarray(pts.get("Gn", G), float)
    Gs = np.asarray(pts.get("Gs", G), float)
    Gt = np.asarray(pts.get("Gt", G), float)
    if d == 2:
        kt, Gn, Gs = ks, G, G
    return LinearContactLaw(kn, ks, kt=kt, Gn=Gn, Gs=Gs, Gt=Gt)


_ALLOWED = ("kn", "ks", "ks_over_kn", "kt", "G", "G_over_kn", "Gn", "Gs", "Gt")


def _check_values(arrays: Mapping[str, np.ndarray]) -> None:
    """Every constant finite and >= 0, and kn > 0 (OptionError naming the constant)."""
    for k, a in arrays.items():
        bad = ~np.isfinite(a) | (a < 0) | ((a == 0) if k == "kn" else False)
        if bad.any():
            need = "positive" if k == "kn" else "non-negative"
            raise OptionError(
                f"{k} must be finite and {need}; got {float(a[bad][0])!r} (every modulus of a "
                "packing without normal springs, or with a NaN constant, is undefined)"
            )


def _arrays(values: Mapping) -> dict[str, np.ndarray]:
    arrays = {}
    for k, v in values.items():
        a = np.atleast_1d(np.asarray(v))
        if a.dtype.kind not in "iuf":
            raise OptionError(f"{k} must be numbers, got {v!r:.60}")
        arrays[k] = a.astype(np.float64)
    _check_values(arrays)
    return arrays


def _check_names(values: Mapping) -> None:
    bad = [k for k in values if k not in _ALLOWED]
    if bad:
        raise OptionError(f"unknown constant(s) {bad}; use {list(_ALLOWED)}")
    if "ks" in values and "ks_over_kn" in values:
        raise OptionError("give ks or ks_over_kn, not both")
    if "G" in values and "G_over_kn" in values:
        raise OptionError("give G or G_over_kn, not both")


def law_grid(*, d: int = 2, **values) -> LawGrid:
    """The Cartesian product of the given values of the constants.

    Keywords (each a number or a 1-D sequence): ``kn`` (default 1), ``ks`` or ``ks_over_kn``
    (ks = ratio * kn), ``G`` or ``G_over_kn`` (G = ratio * kn, in length^2 units), and in
    3D ``kt`` (default ks), ``Gn, Gs, Gt`` (default G). The grid's axes are the keywords with
    more than one value, in the order given; ``d`` is the packing's dimension.

    Example: ``law_grid(kn=1000.0, ks_over_kn=np.linspace(0.05, 1, 10), G=[0, 10, 100])``
    has shape (10, 3)."""
    _check_names(values)
    values = {"kn": 1.0, **values} if "kn" not in values else values
    arrays = _arrays(values)
    for k, a in arrays.items():
        if a.ndim != 1 or a.size == 0:
            raise LoadError(f"{k}: give a number or a non-empty 1-D sequence")
    axes = {k: a for k, a in arrays.items() if a.size > 1}
    shape = tuple(a.size for a in axes.values()) or (1,)
    mesh = np.meshgrid(*axes.values(), indexing="ij") if axes else []
    B = int(np.prod(shape))
    pts = {}
    for k, a in arrays.items():
        if k in axes:
            pts[k] = mesh[list(axes).index(k)].reshape(-1)
        else:
            pts[k] = np.full(B, a[0])
    law = _law_from_points(pts, d)
    pts = _derived(pts, law)
    return LawGrid(law=law, shape=shape, axes=axes, points=pts)


def law_samples(*, d: int = 2, **values) -> LawGrid:
    """B laws from equal-length (B,) arrays of the constants (no product), e.g. random
    samples; a scalar is repeated. Keywords as :func:`law_grid`."""
    _check_names(values)
    values = {"kn": 1.0, **values} if "kn" not in values else values
    arrays = _arrays(values)
    B = max(a.size for a in arrays.values())
    for k, a in arrays.items():
        if a.size not in (1, B):
            raise LoadError(f"{k} has {a.size} values; every array needs {B} (or 1)")
    pts = {k: np.broadcast_to(a, (B,)).copy() for k, a in arrays.items()}
    law = _law_from_points(pts, d)
    return LawGrid(law=law, shape=(B,), axes={}, points=_derived(pts, law))


def _derived(pts: dict, law: LinearContactLaw) -> dict:
    out = dict(pts)
    out.setdefault("ks", np.asarray(law.ks))
    out.setdefault("G", np.asarray(law.Gt))
    out.setdefault("ks_over_kn", np.asarray(law.ks) / np.asarray(law.kn))
    return out


def _as_batch(laws) -> tuple[LinearContactLaw, int]:
    law = laws.law if isinstance(laws, LawGrid) else laws
    if not isinstance(law, LinearContactLaw):
        raise LoadError("laws must be a LawGrid or a LinearContactLaw with batched constants")
    sizes = {np.shape(getattr(law, k))[0] for k in _LAW_NAMES if np.ndim(getattr(law, k)) >= 1}
    if len(sizes) != 1:
        raise LoadError("every constant of a batched law needs the same leading batch size")
    B = sizes.pop()
    leaves = {
        k: np.broadcast_to(np.asarray(getattr(law, k), float), (B,) + np.shape(getattr(law, k))[1:])
        for k in _LAW_NAMES
    }
    return jax.tree.unflatten(jax.tree.structure(law), [leaves[k] for k in _LAW_NAMES]), B


# --------------------------------------------------------------------------- machinery


def _stable(model, kind: str, make: Callable) -> Callable:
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


# --------------------------------------------------------------------------- sweeps


@float64(transformable=False, use_instead="jax.vmap over jaxgran.constitutive_matrix")
def sweep_constitutive(
    packing: Packing,
    laws,
    *,
    shard: bool | str = "auto",
    chunk_size: int | None = None,
    with_stats: bool = False,
) -> np.ndarray:
    """[C] (B, n, n) for every law of ``laws`` (a :class:`LawGrid` or batched law);
    ``with_stats``: as for :func:`batched_map`."""
    law, _ = _as_batch(laws)
    model = cached_model(ConstitutiveModel, packing)
    fn = _stable(model, "C", lambda: lambda lw: model(lw))
    return batched_map(fn, law, shard=shard, chunk_size=chunk_size, with_stats=with_stats)


@float64(transformable=False, use_instead="jax.vmap over jaxgran.constitutive_matrix")
def sweep_moduli(
    packing: Packing,
    laws,
    *,
    shard: bool | str = "auto",
    chunk_size: int | None = None,
    progress=None,
    with_stats: bool = False,
) -> dict[str, np.ndarray]:
    """Moduli (B,) of every law (:func:`moduli_from_C`); also ``"C"`` (B, n, n) and
    ``"defined"`` (B,): whether every modulus of that law is finite (a modulus is NaN where
    the packing does not define it, e.g. the relaxed moduli of a packing whose higher-order
    block is singular, such as particles all on a line), and ``"parameters"``: the swept
    constants beside them, ``{name: (B,) or (B, M)}`` (a :class:`LawGrid`'s ``points``, with
    its derived ``ks_over_kn``; else the law's constants, kn, ks, G in 2D and kn, ks, kt, Gn,
    Gs, Gt in 3D). ``progress``: as for :func:`batched_map` (one step a chunk of points), and
    ``with_stats``."""
    law, _ = _as_batch(laws)
    model = cached_model(ConstitutiveModel, packing)
    d = packing.dim

    def make():
        def f(lw):
            C = model(lw)
            return {"C": C, **moduli_from_C(C, d)}

        return f

    fn = _stable(model, "moduli", make)
    opts = dict(shard=shard, chunk_size=chunk_size, progress=progress)
    out, stats = batched_map(fn, law, **opts, with_stats=True)
    scalars = [np.asarray(v) for k, v in out.items() if np.ndim(v) == 1]
    out["defined"] = np.logical_and.reduce([np.isfinite(v) for v in scalars])
    out["parameters"] = _swept_parameters(laws, law, d)
    return (out, stats) if with_stats else out


def _swept_parameters(laws, law: LinearContactLaw, d: int) -> dict[str, np.ndarray]:
    """The constants of each point of a sweep, ``{name: (B,) or (B, M)}`` float64."""
    if isinstance(laws, LawGrid):
        return {k: np.asarray(v, np.float64) for k, v in laws.points.items()}
    names = ("kn", "ks", "G") if d == 2 else _LAW_NAMES
    return {k: np.asarray(getattr(law, k), np.float64) for k in names}


@float64(transformable=False, use_instead="jax.vmap over jaxgran.constitutive_matrix")
def sweep_discrete(
    packing: Packing,
    laws,
    forces,
    moments=None,
    *,
    fixed="centroid",
    solver: str = "dense",
    shard: bool | str = "auto",
    chunk_size: int | None = None,
    progress=None,
) -> tuple[np.ndarray, np.ndarray]:
    """The discrete method for every law: u (B, N, d), omega (B, N, r) under forces (N, d)
    and moments (N, r) (the same loads for every law), the particle nearest the origin held
    (see :class:`~jaxgran.calibrate.DiscreteModel`). Dense Cholesky by default: meant for
    small packings (memory ~ chunk x (3N)^2 x 8 bytes; set ``chunk_size``). ``progress``:
    as for :func:`batched_map`."""
    law, _ = _as_batch(laws)
    d = packing.dim
    N = packing.num_particles
    forces = np.asarray(forces, float)
    moments = np.zeros((N, rotation_dim(d))) if moments is None else np.asarray(moments, float)
    if forces.shape != (N, d) or moments.shape != (N, rotation_dim(d)):
        raise LoadError(f"forces must be ({N}, {d}) and moments ({N}, {rotation_dim(d)})")
    fx = fixed if isinstance(fixed, str | int) else tuple(np.atleast_1d(fixed).tolist())
    model = cached_model(DiscreteModel, packing, fixed=fx, solver=solver)
    b = np.asarray(model.free_loads(forces, moments))

    def make():
        def f(args):
            lw, rhs = args
            q = model.to_full(model.solve(lw, rhs)).reshape(N, -1)
            return q[:, :d], q[:, d:]

        return f

    B = _as_batch(laws)[1]
    rhs = np.broadcast_to(b, (B, len(b)))
    return batched_map(
        _stable(model, "discrete", make),
        (law, rhs),
        shard=shard,
        chunk_size=chunk_size,
        progress=progress,
    )


# --------------------------------------------------------------------------- packings


def stack_packings(packings: Sequence[Packing], *, pad: bool = False) -> tuple[Packing, np.ndarray]:
    """One batched :class:`~jaxgran.Packing` (leaves with a leading axis P) and a contact
    mask (P, M_max).

    Packings of equal N and M stack as they are. With ``pad=True`` smaller ones get dummy
    particles (at the origin) and dummy contacts (between particles 0 and 1) whose mask is 0:
    valid for [C] and the moduli (:func:`sweep_packings`), not for the discrete method."""
    if not packings:
        raise PackingError("no packings to stack")
    d = packings[0].dim
    if any(p.dim != d for p in packings):
        raise PackingError("packings of different dimensions cannot be stacked")
    Nmax = max(p.num_particles for p in packings)
    Mmax = max(p.num_contacts for p in packings)
    same = all(p.num_particles == Nmax and p.num_contacts == Mmax for p in packings)
    if not same and not pad:
        sizes = [(p.num_particles, p.num_contacts) for p in packings]
        raise PackingError(f"packings differ in size (N, M) = {sizes}; pass pad=True")
    cols = {k: [] for k in ("positions", "radii", "contacts", "contact_points", "volume", "origin")}
    mask = np.zeros((len(packings), Mmax))
    for i, p in enumerate(packings):
        N, M = p.num_particles, p.num_contacts
        pos = np.asarray(p.positions)
        org = np.asarray(p.origin)
        pos = np.concatenate([pos, np.repeat(org[None], Nmax - N, axis=0)])
        rad = np.concatenate([np.asarray(p.radii), np.ones(Nmax - N)])
        con = np.concatenate([np.asarray(p.contacts), np.tile([[0, 1]], (Mmax - M, 1))]).astype(
            np.int64
        )
        mid = 0.5 * (pos[0] + pos[1])
        cp = np.concatenate([np.asarray(p.contact_points), np.repeat(mid[None], Mmax - M, axis=0)])
        for k, v in zip(cols, (pos, rad, con, cp, np.asarray(p.volume), org), strict=True):
            cols[k].append(v)
        mask[i, :M] = 1.0
    proto = packings[0]
    leaves = {k: np.stack(v) for k, v in cols.items()}
    batched = jax.tree.unflatten(
        jax.tree.structure(proto), [leaves[k] for k in cols]
    )  # bypasses validation: the dummies are not a valid packing on their own
    return batched, mask


@float64(transformable=False, use_instead="jax.vmap over jaxgran.constitutive_matrix")
def sweep_packings(
    packings: Sequence[Packing] | Packing,
    law: LinearContactLaw,
    *,
    mask: np.ndarray | None = None,
    pad: bool = True,
    shard: bool | str = "auto",
    chunk_size: int | None = None,
) -> dict[str, np.ndarray]:
    """[C] (P, n, n) and the moduli (P,) of each of P packings under one law (scalar
    constants). ``packings``: a sequence (stacked by :func:`stack_packings`) or an already
    batched packing with its ``mask``."""
    if isinstance(packings, Packing) and np.ndim(packings.volume) == 1:
        batched = packings
        if mask is None:
            mask = np.ones((np.shape(packings.volume)[0], np.shape(packings.contacts)[1]))
    else:
        if any(np.ndim(getattr(law, k)) for k in _LAW_NAMES):
            raise LoadError(
                "sweep_packings needs scalar constants (contacts differ between packings)"
            )
        batched, mask = stack_packings(list(packings), pad=pad)
    d = int(np.shape(batched.positions)[-1])

    def f(args):
        p, m = args
        S, Kg = tangent(law, p)
        Bl = None if Kg is None else branch_strain_operator(p)
        Kg = None if Kg is None else Kg * m[:, None, None]
        C = constitutive_from_blocks(strain_operator(p), S * m[:, None, None], p.volume, Bl, Kg)
        return {"C": C, **moduli_from_C(C, d)}

    return batched_map(f, (batched, jnp.asarray(mask)), shard=shard, chunk_size=chunk_size)


# --------------------------------------------------------------------------- tables


def moduli_table(grid: LawGrid, mod: dict, d: int) -> tuple[list[str], np.ndarray]:
    """The columns (inputs kn, ks, ks_over_kn, G, then the moduli and the relaxed moduli)
    and the (B, columns) table of a :func:`sweep_moduli` result ``mod`` over ``grid``."""
    names = MODULI_NAMES_2D if d == 2 else MODULI_NAMES_3D
    cols = ["kn", "ks", "ks_over_kn", "G"] + list(names) + ["relaxed_" + n for n in names]
    data = [np.asarray(grid.points[c]) for c in cols[:4]] + [np.asarray(mod[c]) for c in cols[4:]]
    return cols, np.stack(data, axis=1)
