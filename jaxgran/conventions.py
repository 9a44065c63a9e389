"""The conventions of jaxgran, written once and used everywhere.

Dimensions and degrees of freedom
---------------------------------
``d`` is the spatial dimension (2 or 3). ``r`` is the number of rotation components:
``r = 1`` in 2D (the rotation ``omega_z`` about the out-of-plane axis) and ``r = 3`` in 3D.
Each particle carries ``d + r`` degrees of freedom, stored particle by particle:
2D ``[u_x, u_y, omega_z]`` (3 a particle), 3D ``[u_x, u_y, u_z, omega_x, omega_y, omega_z]``
(6 a particle). A global vector ``q`` of length ``N (d + r)`` is ``q.reshape(N, d + r)``.

Contacts and signs
------------------
A contact ``c`` joins particles ``a < b`` (``contacts[c] = (a, b)``). Its unit normal ``n``
points from ``a`` to ``b``. The branch (fabric) vector is ``l = X^b - X^a``.
Kinematics (Chang & Liao 1990, eqns 1-2)::

    theta = omega^b - omega^a
    delta = (u^b + omega^b x r^bc) - (u^a + omega^a x r^ac),   r^ac = X^c - X^a, r^bc = X^c - X^b

The contact force ``f^c = K delta`` and couple ``m^c = G theta`` are those that act **on
particle a** (the paper's ``f^ac = -f^bc = f^c``); particle b receives ``-f^c`` and ``-m^c``.
A contact whose particles move apart has ``delta . n > 0`` and ``f^c . n > 0``: **tension is
positive**, and so stresses under compression are negative.

2D cross products
-----------------
A 2D rotation is the z-component of a 3D vector: ``omega x r = omega_z (-r_y, r_x)`` and the
moment of a force ``r x f = r_x f_y - r_y f_x`` (a z-component, shape ``(..., 1)``).

Positions
---------
``X`` always means positions measured from the packing's origin (its centroid by default),
as in the paper. Units are the user's: jaxgran never converts. The paper uses inches,
pounds, lb/in for ``kn, ks`` and lb-in/rad for ``G``.

Strain vector (eqn 68) and its conjugate stress vector
------------------------------------------------------
The strain measures are the micro-strain ``eps_ij = u_i,j + e_ijm omega_m`` (eqn 26), the
second-order micro-strain ``eps_ijk = u_i,jk + e_ijm omega_m,k + e_ikm omega_m,j`` (the
symmetric form of eqn 27; ``eps_ijk = eps_ikj``) and the rotation gradient
``kappa_ij = omega_i,j``. Their vector ``{eps}`` is ordered as:

* 2D (12): ``eps_xx, eps_xy, eps_yx, eps_yy, eps_xxx, eps_xxy, eps_xyy, eps_yxx, eps_yxy,
  eps_yyy, kappa_zx, kappa_zy``;
* 3D (36): ``eps_ij`` row-major (9); ``eps_ijk`` for ``i = x, y, z`` each with
  ``(j, k) = xx, xy, xz, yy, yz, zz`` (18); ``kappa_ij`` row-major (9).

An ``eps_ijk`` with ``j != k`` is one entry that the field uses for both orders.
The contact deformation in terms of the strains (eqns 21, 28, derived from the fields; the
seed's eqn 28 drops the 1/2 on ``J``)::

    delta_i = eps_ij l_j + 1/2 eps_ijk J_jk + e_ijn X^c_n l_k kappa_jk,     theta_i = kappa_ij l_j

The energy-conjugate stress vector ``{sigma} = (1/V) dW/d{eps}`` relates to the paper's
stress measures (eqns 45, 50, 58) entry by entry as::

    conj(eps_ij)  = sigma_ji
    conj(eps_ijk) = T_jki        (j != k)      and   T_jji / 2   (j == k)
    conj(kappa_ij) = M_ji

(the index maps: :mod:`jaxgran.stress_vector`; for StressMeasures
:func:`jaxgran.stress.paper_to_conjugate` and its inverse).

Float64, JAX transformations and return types
---------------------------------------------
The mechanics runs in float64 whatever the user's JAX configuration, and jaxgran never
changes that configuration on import. Every public function carries the :func:`float64`
decorator below, which follows one rule:

* **Called on concrete arrays** (not under ``jit``/``grad``/``vmap``): the body runs inside
  ``jax.enable_x64(True)``; floating inputs of lower precision are promoted to float64 (a
  float32 value is exactly representable, so nothing is lost that the input held); and every
  array in the result, inside records too, comes back as a **NumPy float64 array**
  (``np.ndarray``), so that it stays float64 in the caller's own arithmetic even with x64 off
  (a float64 ``jax.Array`` would be truncated to float32 by the next ``jnp`` operation).
  Data containers marked :func:`device_resident` (``Packing``, ``PeriodicPacking``,
  ``LinearContactLaw``) are returned as they are: their fields are JAX arrays that stay on the
  device so that repeated jitted calls do not copy them.
* **Called under a transformation** with x64 on (``jax.config.update("jax_enable_x64",
  True)`` at the start of the program, or the transformation run inside ``with
  jax.enable_x64(True):``): a *transformable* function is an ordinary JAX function; floating
  tracers are promoted to float64 and the result is JAX arrays (tracers).
* **Called under a transformation with x64 off**: float64 is impossible inside that trace (its
  inputs are already float32), so jaxgran raises :class:`jaxgran.errors.TransformError` saying
  how to enable x64, instead of computing in float32.
* A function that is **not transformable** (it runs NumPy/SciPy code: validation, sparse
  solves, fits, file output) raises :class:`~jaxgran.errors.TransformError` for any tracer
  input, naming the transformable function to use instead.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
from collections.abc import Callable
from typing import TypeVar

import jax
import jax.numpy as jnp
import numpy as np

F = TypeVar("F", bound=Callable)

AXES = "xyz"


# --------------------------------------------------------------------------- float64


def float64(
    fn: F | None = None, *, transformable: bool = True, use_instead: str | None = None
) -> F | Callable[[F], F]:
    """Make ``fn`` compute and return float64 whatever JAX's configuration (module doc).

    Use as ``@float64`` (a transformable function) or ``@float64(transformable=False,
    use_instead="jaxgran.x.y")`` (a function that cannot run under ``jit``/``grad``/``vmap``;
    ``use_instead`` names the transformable route, shown in the error). Methods work too
    (``self`` is one of the inputs). The global config is never changed.

    Raises:
        TransformError: a tracer input to a function that is not transformable, or a tracer
            input while x64 is off (float64 is impossible inside that trace).
    """

    def decorate(f: F) -> F:
        name = _qualified_name(f)

        @functools.wraps(f)
        def wrapper(*args, **kwargs):
            if _has_tracer((args, kwargs)):
                _check_traceable(name, transformable, use_instead)
                args, kwargs = _promote_floats((args, kwargs))
                return f(*args, **kwargs)
            if _staging():  # concrete inputs, but inside the user's jit: ops are staged
                _check_traceable(name, True, None)
                return f(*args, **kwargs)
            with jax.enable_x64(True):
                args, kwargs = _promote_floats((args, kwargs))
                return _to_numpy(f(*args, **kwargs))

        wrapper.__jaxgran_transformable__ = transformable  # type: ignore[attr-defined]
        return wrapper  # type: ignore[return-value]

    return decorate if fn is None else decorate(fn)


def device_resident(cls: type) -> type:
    """Mark a data container (a pytree class) whose JAX-array fields :func:`float64` returns
    as they are instead of converting them to NumPy (they stay on the device)."""
    cls.__jaxgran_device_resident__ = True
    return cls


def is_transformable(fn: Callable) -> bool:
    """Whether ``fn`` (a jaxgran public function) may run under ``jit``/``grad``/``vmap``."""
    return bool(getattr(fn, "__jaxgran_transformable__", False))


def _qualified_name(f: Callable) -> str:
    mod = getattr(f, "__module__", "") or ""
    qual = getattr(f, "__qualname__", getattr(f, "__name__", "function"))
    return f"{mod}.{qual}" if mod else qual


def _leaves(tree) -> list:
    """The pytree leaves of ``tree``, or ``[tree]`` when it cannot be flattened (e.g. a dict
    whose keys do not sort)."""
    try:
        return jax.tree_util.tree_leaves(tree)
    except (TypeError, ValueError):
        return [tree]


def _staging() -> bool:
    """Whether JAX is staging operations into an outer ``jit`` trace (where operations on
    concrete arrays give tracers). Cheap when no transformation is active."""
    clean = getattr(getattr(getattr(jax, "_src", None), "core", None), "trace_state_clean", None)
    if clean is not None and clean():
        return False
    return isinstance(jnp.zeros(()), jax.core.Tracer)


def _has_tracer(tree) -> bool:
    return any(isinstance(x, jax.core.Tracer) for x in _leaves(tree))


def _check_traceable(name: str, transformable: bool, use_instead: str | None) -> None:
    from .errors import TransformError

    if not transformable:
        hint = f"; under a transformation use {use_instead}" if use_instead else ""
        raise TransformError(
            f"{name} is not transformable: it runs NumPy/SciPy code and cannot be called "
            f"under jax.jit, jax.grad or jax.vmap (it got a JAX tracer){hint} "
            "(README, 'JAX transformations')"
        )
    if not jax.config.jax_enable_x64:
        raise TransformError(
            f"{name} was called under a JAX transformation (jit/grad/vmap) with "
            "jax_enable_x64 off: inside that trace the inputs are float32 and float64 is "
            "impossible. Enable x64 for the transformation: "
            'jax.config.update("jax_enable_x64", True) at the start of the program, or run '
            "it inside `with jax.enable_x64(True):` (called on concrete arrays, jaxgran "
            "computes in float64 without it)"
        )


def _needs_promotion(x) -> bool:
    dt = getattr(x, "dtype", None)
    if dt is None or not isinstance(x, jax.Array | np.ndarray | np.generic):
        return False
    return bool(jnp.issubdtype(dt, jnp.floating)) and np.dtype(dt) != np.float64


def _promote(x):
    if not _needs_promotion(x):
        return x
    if isinstance(x, np.ndarray | np.generic):
        return np.asarray(x, dtype=np.float64)
    return jnp.asarray(x, dtype=jnp.float64)


def _promote_floats(tree):
    """``tree`` with floating leaves below float64 promoted; the same objects when none is
    (so that identity-keyed caches of packings keep working)."""
    if not any(_needs_promotion(x) for x in _leaves(tree)):
        return tree
    return _map_arrays(_promote, tree)


def _keep(x) -> bool:
    return bool(getattr(type(x), "__jaxgran_device_resident__", False))


def _map_arrays(fn: Callable, x):
    """``fn`` applied to every array in ``x``, each container rebuilt as it was (a dict keeps
    its key order, which ``jax.tree_util.tree_map`` would sort); device-resident containers
    and objects that are not pytrees are returned as they are."""
    if x is None or _keep(x):
        return x
    if isinstance(x, jax.Array | np.ndarray | np.generic):
        return fn(x)
    if type(x) is dict:
        return {k: _map_arrays(fn, v) for k, v in x.items()}
    if type(x) in (list, tuple):
        return type(x)(_map_arrays(fn, v) for v in x)
    try:  # a registered pytree node: one level of children, then recurse
        children, treedef = jax.tree_util.tree_flatten(x, is_leaf=lambda y: y is not x)
    except (TypeError, ValueError):
        return x
    if jax.tree_util.treedef_is_leaf(treedef):
        return x
    return jax.tree_util.tree_unflatten(treedef, [_map_arrays(fn, c) for c in children])


def _to_numpy(tree):
    """Every concrete ``jax.Array`` in ``tree`` as a NumPy array (device-resident containers
    kept, container layout and dict order unchanged)."""

    def conv(x):
        if isinstance(x, jax.Array) and not isinstance(x, jax.core.Tracer):
            return np.asarray(x)
        return x

    return _map_arrays(conv, tree)


# --------------------------------------------------------------------------- pytrees


def pytree_dataclass(cls=None, *, static: tuple[str, ...] = ()):
    """Freeze ``cls`` as a dataclass and register it as a JAX pytree.

    Fields named in ``static`` are auxiliary data (hashable, not traced); all others are
    leaves. Unflattening bypasses ``__init__``/``__post_init__``, so validation in
    ``__post_init__`` runs only when users construct objects, never under a transformation.
    """

    def wrap(cls):
        cls = dataclasses.dataclass(frozen=True)(cls)
        names = [f.name for f in dataclasses.fields(cls)]
        leaves = tuple(n for n in names if n not in static)
        aux = tuple(n for n in names if n in static)

        def flatten(obj):
            return (
                tuple(getattr(obj, n) for n in leaves),
                tuple(getattr(obj, n) for n in aux),
            )

        def flatten_with_keys(obj):
            return (
                tuple((jax.tree_util.GetAttrKey(n), getattr(obj, n)) for n in leaves),
                tuple(getattr(obj, n) for n in aux),
            )

        def unflatten(aux_data, children):
            obj = object.__new__(cls)
            for n, v in zip(leaves, children, strict=True):
                object.__setattr__(obj, n, v)
            for n, v in zip(aux, aux_data, strict=True):
                object.__setattr__(obj, n, v)
            return obj

        jax.tree_util.register_pytree_with_keys(cls, flatten_with_keys, unflatten, flatten)
        return cls

    return wrap if cls is None else wrap(cls)


# --------------------------------------------------------------------------- dimensions


def rotation_dim(d: int) -> int:
    """Number of rotation components ``r``: 1 in 2D (omega_z), 3 in 3D."""
    check_dim(d)
    return 1 if d == 2 else 3


def dofs_per_particle(d: int) -> int:
    """``d + r``: 3 in 2D, 6 in 3D."""
    return d + rotation_dim(d)


def check_dim(d: int) -> None:
    if d not in (2, 3):
        from .errors import PackingError

        raise PackingError(f"dimension must be 2 or 3, got {d}")


def dof_labels(d: int) -> tuple[str, ...]:
    """Labels of a particle's degrees of freedom in storage order."""
    return (
        ("u_x", "u_y", "omega_z")
        if d == 2
        else ("u_x", "u_y", "u_z", "omega_x", "omega_y", "omega_z")
    )


# --------------------------------------------------------------------------- cross products


def cross(w: jax.Array, r: jax.Array) -> jax.Array:
    """``w x r``. 2D: ``w`` has shape (..., 1) (omega_z), ``r`` (..., 2); returns (..., 2).
    3D: both (..., 3); returns (..., 3)."""
    if r.shape[-1] == 2:
        wz = w[..., 0]
        return jnp.stack([-wz * r[..., 1], wz * r[..., 0]], axis=-1)
    return jnp.cross(w, r)


def moment(r: jax.Array, f: jax.Array) -> jax.Array:
    """Moment ``r x f``. 2D: returns the z-component with shape (..., 1); 3D: (..., 3)."""
    if r.shape[-1] == 2:
        return (r[..., 0] * f[..., 1] - r[..., 1] * f[..., 0])[..., None]
    return jnp.cross(r, f)


def levi_civita() -> np.ndarray:
    """The 3x3x3 permutation symbol ``e_ijk``."""
    e = np.zeros((3, 3, 3))
    for i, j, k in itertools.permutations(range(3)):
        e[i, j, k] = np.linalg.det(np.eye(3)[[i, j, k]])
    return e


def levi_civita_2d() -> np.ndarray:
    """``e_ijz`` restricted to the plane: shape (2, 2), ``e[x, y] = 1, e[y, x] = -1``."""
    return np.array([[0.0, 1.0], [-1.0, 0.0]])


def levi_civita_rotation(d: int) -> np.ndarray:
    """``e_ijm`` with ``i, j`` over the d axes and ``m`` over the r rotation components:
    (d, d, r); 2D ``e_ijz`` (2, 2, 1), 3D :func:`levi_civita`. So ``eps_ij = u_i,j + e_ijm
    omega_m`` reads the same in 2D and 3D."""
    return levi_civita_2d()[:, :, None] if d == 2 else levi_civita()


# --------------------------------------------------------------------------- strain vector


def strain_labels(d: int) -> tuple[str, ...]:
    """Labels of the strain vector ``{eps}`` (eqn 68) in jaxgran's order (see module doc)."""
    check_dim(d)
    ax = AXES[:d]
    first = [f"eps_{i}{j}" for i in ax for j in ax]
    pairs = [(j, k) for jj, j in enumerate(ax) for k in ax[jj:]]
    second = [f"eps_{i}{j}{k}" for i in ax for (j, k) in pairs]
    if d == 2:
        kappa = ["kappa_zx", "kappa_zy"]
    else:
        kappa = [f"kappa_{i}{j}" for i in ax for j in ax]
    return tuple(first + second + kappa)


def strain_size(d: int) -> int:
    """12 in 2D, 36 in 3D."""
    return len(strain_labels(d))


def stress_labels(d: int) -> tuple[str, ...]:
    """The paper's stress measure conjugate to each entry of ``{eps}`` (same order).

    ``sigma_ji`` for ``eps_ij``, ``T_jki`` for ``eps_ijk`` and ``M_ji`` for ``kappa_ij``.
    (Table 1 of the paper lists the same 12 entries for 2D, but with ``M_xz, M_yz`` before
    the six ``T``: see ``jaxgran.stress_vector.PAPER_TABLE1_ROWS``.)"""
    out = []
    for kind, idx in _strain_entries(d):
        a = [AXES[i] for i in idx]
        if kind == "kappa":
            out.append(f"M_{a[1]}{a[0]}")
        elif len(idx) == 2:
            out.append(f"sigma_{a[1]}{a[0]}")
        else:
            out.append(f"T_{a[1]}{a[2]}{a[0]}")
    return tuple(out)


@functools.cache
def _strain_entries(d: int) -> tuple[tuple[str, tuple[int, ...]], ...]:
    """``(kind, axis indices)`` of each entry of ``{eps}``, read off its label once:
    ``("eps", (i, j))``, ``("eps", (i, j, k))`` or ``("kappa", (i, j))`` (2D: i = z = 2)."""
    out = []
    for lab in strain_labels(d):
        kind, idx = lab.split("_")
        out.append((kind, tuple(AXES.index(ch) for ch in idx)))
    return tuple(out)


@functools.cache
def _strain_expansion(d: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Constant matrices mapping {eps} to full tensors: eps2 = P2 @ v, eps3 = P3 @ v, kappa = Pk @ v.

    Shapes: P2 (d*d, n), P3 (d*d*d, n), Pk (r*d, n) with n = strain_size(d)."""
    labels = strain_labels(d)
    n = len(labels)
    r = rotation_dim(d)
    P2 = np.zeros((d * d, n))
    P3 = np.zeros((d * d * d, n))
    Pk = np.zeros((r * d, n))
    for col, (kind, idx) in enumerate(_strain_entries(d)):
        if kind == "kappa":
            i, j = idx
            row_i = 0 if d == 2 else i
            Pk[row_i * d + j, col] = 1.0
        elif len(idx) == 2:
            i, j = idx
            P2[i * d + j, col] = 1.0
        else:
            i, j, k = idx
            P3[(i * d + j) * d + k, col] = 1.0
            P3[(i * d + k) * d + j, col] = 1.0
    return P2, P3, Pk


def strain_vector_to_tensors(vec: jax.Array, d: int) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Split ``{eps}`` (n,) into ``eps_ij`` (d, d), full symmetric ``eps_ijk`` (d, d, d) and
    ``kappa`` (r, d) (in 2D one row, ``kappa_z.``). Works under jit/vmap/grad."""
    P2, P3, Pk = _strain_expansion(d)
    r = rotation_dim(d)
    eps2 = (jnp.asarray(P2) @ vec).reshape(d, d)
    eps3 = (jnp.asarray(P3) @ vec).reshape(d, d, d)
    kappa = (jnp.asarray(Pk) @ vec).reshape(r, d)
    return eps2, eps3, kappa


def tensors_to_strain_vector(eps2, eps3, kappa, d: int) -> jax.Array:
    """Inverse of :func:`strain_vector_to_tensors` (``eps3`` is read at j <= k)."""
    P2, P3, Pk = _strain_expansion(d)
    # each column of P3 has one (diagonal) or two (off-diagonal) ones: average them.
    P3n = P3 / np.maximum(P3.sum(axis=0, keepdims=True), 1.0)
    return (
        jnp.asarray(P2).T @ jnp.ravel(eps2)
        + jnp.asarray(P3n).T @ jnp.ravel(eps3)
        + jnp.asarray(Pk).T @ jnp.ravel(kappa)
    )


def strain_blocks(d: int) -> dict[str, slice]:
    """Slices of ``{eps}``: ``"eps"`` (micro-strain), ``"eps2"`` (second order), ``"kappa"``."""
    n1 = d * d
    n2 = d * d * (d + 1) // 2
    n3 = strain_size(d) - n1 - n2
    return {"eps": slice(0, n1), "eps2": slice(n1, n1 + n2), "kappa": slice(n1 + n2, n1 + n2 + n3)}


# --------------------------------------------------------------------------- array namespace


def array_module(*arrays):
    """``jax.numpy`` if any of ``arrays`` is a JAX array (or tracer), else ``numpy``: the
    layout and tensor helpers written once for both (numpy in, numpy out; JAX in, JAX out;
    the same operations, so the same numbers)."""
    return jnp if any(isinstance(a, jax.Array) for a in arrays) else np
