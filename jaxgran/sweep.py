"""Parameter sweeps: vmapped (and sharded) evaluation over many spring constants or packings.

* :func:`law_grid` / :func:`law_samples` — a batch of contact laws (a
  :class:`~jaxgran.LinearContactLaw`, or with ``law=`` any :class:`~jaxgran.law.ContactLaw`,
  whose parameters have a leading batch axis B) from a grid (Cartesian product) or from
  samples; any field of a law pytree can be swept (``law_grid(law=CoupledLaw(...),
  c=[0, 10, 40])``);
* :func:`sweep_constitutive` — [C] (B, n, n) for every law (one jitted ``vmap``);
* :func:`sweep_moduli` — macroscopic moduli (:func:`jaxgran.moduli.moduli_from_C`, also
  importable from here) from the symmetric part of the uniform-strain block A of [C] (and
  "relaxed" ones, with the higher-order stresses zero: the Schur complement of A);
* :func:`sweep_discrete` — the discrete method for every law (dense Cholesky; small packings);
* :func:`stack_packings` / :func:`sweep_packings` — the same over a batch of packings
  (equal sizes; for [C] and the moduli, unequal ones padded with massless dummy contacts);
* :func:`batched_map` (:mod:`jaxgran.sweep_map`) — the machinery: ``jit(vmap(fn))`` over
  chunks of the batch, sharded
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
from collections.abc import Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from .calibrate import ConstitutiveModel, DiscreteModel, cached_model, law_fields
from .conventions import float64, rotation_dim
from .errors import LoadError, OptionError, PackingError
from .law import ContactLaw, LinearContactLaw
from .moduli import MODULI_NAMES_2D, MODULI_NAMES_3D, moduli_from_C
from .operators import branch_strain_operator, constitutive_from_blocks, strain_operator, tangent
from .packing import Packing
from .sweep_map import RunStats, batched_map, stable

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
            (B, M) for per-contact fields), or another contact law batched the same way.
        shape: the grid's shape (``(B,)`` for samples); ``B = prod(shape)``.
        axes: ``{name: values}`` the axes of the grid, in order (empty for samples).
        points: ``{name: (B,) values}`` of every named input (``kn``, ``ks``, ``G``,
            ``ks_over_kn``, ...) at every point, in C order of ``shape``.
    """

    law: ContactLaw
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


def law_grid(*, d: int = 2, law: ContactLaw | None = None, **values) -> LawGrid:
    """The Cartesian product of the given values of the constants.

    Keywords (each a number or a 1-D sequence): ``kn`` (default 1), ``ks`` or ``ks_over_kn``
    (ks = ratio * kn), ``G`` or ``G_over_kn`` (G = ratio * kn, in length^2 units), and in
    3D ``kt`` (default ks), ``Gn, Gs, Gt`` (default G). The grid's axes are the keywords with
    more than one value, in the order given; ``d`` is the packing's dimension.

    With ``law`` (any :class:`~jaxgran.law.ContactLaw`), the keywords are its fields and the
    others keep the template's values (:func:`law_from_template`).

    Example: ``law_grid(kn=1000.0, ks_over_kn=np.linspace(0.05, 1, 10), G=[0, 10, 100])``
    has shape (10, 3)."""
    if law is not None and not isinstance(law, LinearContactLaw):
        return _template_grid(law, values, product=True)
    _check_names(values)
    values = {"kn": 1.0, **values} if "kn" not in values else values
    arrays = _arrays(values)
    for k, a in arrays.items():
        if a.ndim != 1 or a.size == 0:
            raise LoadError(f"{k}: give a number or a non-empty 1-D sequence")
    axes, shape, pts = _product(arrays)
    law = _law_from_points(pts, d)
    pts = _derived(pts, law)
    return LawGrid(law=law, shape=shape, axes=axes, points=pts)


def _product(arrays: Mapping[str, np.ndarray]) -> tuple[dict, tuple, dict]:
    """``(axes, shape, points)`` of the Cartesian product of 1-D ``arrays``."""
    axes = {k: a for k, a in arrays.items() if a.size > 1}
    shape = tuple(a.size for a in axes.values()) or (1,)
    mesh = np.meshgrid(*axes.values(), indexing="ij") if axes else []
    B = int(np.prod(shape))
    pts = {}
    for k, a in arrays.items():
        pts[k] = mesh[list(axes).index(k)].reshape(-1) if k in axes else np.full(B, a[0])
    return axes, shape, pts


def law_samples(*, d: int = 2, law: ContactLaw | None = None, **values) -> LawGrid:
    """B laws from equal-length (B,) arrays of the constants (no product), e.g. random
    samples; a scalar is repeated. Keywords as :func:`law_grid` (``law=`` as there)."""
    if law is not None and not isinstance(law, LinearContactLaw):
        return _template_grid(law, values, product=False)
    _check_names(values)
    values = {"kn": 1.0, **values} if "kn" not in values else values
    arrays = _arrays(values)
    B = _common_size(arrays)
    pts = {k: np.broadcast_to(a, (B,)).copy() for k, a in arrays.items()}
    law = _law_from_points(pts, d)
    return LawGrid(law=law, shape=(B,), axes={}, points=_derived(pts, law))


def _common_size(arrays: Mapping[str, np.ndarray]) -> int:
    B = max(a.size for a in arrays.values())
    for k, a in arrays.items():
        if a.size not in (1, B):
            raise LoadError(f"{k} has {a.size} values; every array needs {B} (or 1)")
    return B


def _template_grid(law: ContactLaw, values: Mapping, *, product: bool) -> LawGrid:
    """A grid (or samples) over fields of any law: the others keep the template's values."""
    fields = law_fields(law)
    bad = [k for k in values if k not in fields]
    if bad:
        raise OptionError(f"unknown field(s) {bad}; {type(law).__name__} has {list(fields)}")
    if not values:
        raise OptionError(f"name the field(s) of {type(law).__name__} to sweep: {list(fields)}")
    arrays = {}
    for k, v in values.items():
        a = np.atleast_1d(np.asarray(v))
        if a.dtype.kind not in "iuf" or a.ndim != 1 or a.size == 0 or not np.isfinite(a).all():
            raise OptionError(f"{k}: give a finite number or a non-empty 1-D sequence")
        arrays[k] = a.astype(np.float64)
    if product:
        axes, shape, pts = _product(arrays)
    else:
        B = _common_size(arrays)
        axes, shape = {}, (B,)
        pts = {k: np.broadcast_to(a, (B,)).copy() for k, a in arrays.items()}
    B = int(np.prod(shape))
    batched = law_from_template(law, pts, B)
    return LawGrid(law=batched, shape=shape, axes=axes, points=pts)


def law_from_template(law: ContactLaw, points: Mapping[str, np.ndarray], B: int) -> ContactLaw:
    """``law`` with the fields in ``points`` set to their (B,) values and every other
    numeric field repeated B times (a batch of B laws)."""
    out = {}
    for k in law_fields(law):
        v = np.asarray(points[k] if k in points else getattr(law, k), np.float64)
        out[k] = v if k in points else np.broadcast_to(v, (B,) + np.shape(v)).copy()
    return dataclasses.replace(law, **out)


def _derived(pts: dict, law: LinearContactLaw) -> dict:
    out = dict(pts)
    out.setdefault("ks", np.asarray(law.ks))
    out.setdefault("G", np.asarray(law.Gt))
    out.setdefault("ks_over_kn", np.asarray(law.ks) / np.asarray(law.kn))
    return out


def _as_batch(laws) -> tuple[ContactLaw, int]:
    """``(law, B)``: a batched law (every leaf with the leading batch axis B)."""
    law = laws.law if isinstance(laws, LawGrid) else laws
    if not isinstance(law, ContactLaw):
        raise LoadError("laws must be a LawGrid or a contact law with batched parameters")
    leaves, tree = jax.tree_util.tree_flatten(law)
    sizes = {np.shape(x)[0] for x in leaves if np.ndim(x) >= 1}
    if len(sizes) != 1:
        raise LoadError("every constant of a batched law needs the same leading batch size")
    B = sizes.pop()
    leaves = [np.broadcast_to(np.asarray(x, float), (B,) + np.shape(x)[1:]) for x in leaves]
    return jax.tree_util.tree_unflatten(tree, leaves), B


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
    fn = stable(model, "C", lambda: lambda lw: model(lw))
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

    fn = stable(model, "moduli", make)
    opts = dict(shard=shard, chunk_size=chunk_size, progress=progress)
    out, stats = batched_map(fn, law, **opts, with_stats=True)
    scalars = [np.asarray(v) for k, v in out.items() if np.ndim(v) == 1]
    out["defined"] = np.logical_and.reduce([np.isfinite(v) for v in scalars])
    out["parameters"] = _swept_parameters(laws, law, d)
    return (out, stats) if with_stats else out


def _swept_parameters(laws, law: ContactLaw, d: int) -> dict[str, np.ndarray]:
    """The constants of each point of a sweep, ``{name: (B,) or (B, M)}`` float64."""
    if isinstance(laws, LawGrid):
        return {k: np.asarray(v, np.float64) for k, v in laws.points.items()}
    if isinstance(law, LinearContactLaw):
        names = ("kn", "ks", "G") if d == 2 else _LAW_NAMES
    else:
        names = law_fields(law)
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
        stable(model, "discrete", make),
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
    law: ContactLaw,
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
        if any(np.ndim(x) for x in jax.tree_util.tree_leaves(law)):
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
    """The columns (inputs kn, ks, ks_over_kn, G, or the swept fields of another law, then
    the moduli and the relaxed moduli)
    and the (B, columns) table of a :func:`sweep_moduli` result ``mod`` over ``grid``."""
    names = MODULI_NAMES_2D if d == 2 else MODULI_NAMES_3D
    linear = isinstance(grid.law, LinearContactLaw)
    inputs = ["kn", "ks", "ks_over_kn", "G"] if linear else list(grid.points)
    cols = inputs + list(names) + ["relaxed_" + n for n in names]
    data = [np.asarray(grid.points[c]) for c in inputs]
    data += [np.asarray(mod[c]) for c in cols[len(inputs) :]]
    return cols, np.stack(data, axis=1)
