"""Linear contact law: stretch springs K and rotation springs G (Chang & Liao 1990, eqns 3-6).

Shapes: M contacts, d dimensions, r rotation components (1 in 2D, 3 in 3D).

Local frame
-----------
``n`` is the unit normal from a to b. In 2D, ``s = (-n_y, n_x)`` (``n`` turned +90 degrees)
and the out-of-plane axis ``z`` plays the role of ``t``. In 3D, ``s = e x n / |e x n|``
where ``e`` is the coordinate axis least aligned with ``n``, and ``t = n x s``; when
``ks == kt`` and ``Gs == Gt`` (the default) the choice of ``s`` and ``t`` does not matter.

Constants
---------
``K = kn nn + ks ss + kt tt`` (eqn 6), ``G = Gn nn + Gs ss + Gt tt`` (eqn 4). In 2D only
``kn``, ``ks`` and ``G`` (the rolling spring about z, stored as ``Gt``) act. Each constant is
a scalar or an (M,) array (one value a contact) and is a pytree leaf, so it can be
differentiated, vmapped and swept.

Every public function here is transformable (``jax.jit``, ``jax.grad``, ``jax.vmap``, with x64
on for the transformation) and returns float64: NumPy arrays when called on concrete arrays,
JAX arrays under a transformation (the rule of :mod:`jaxgran.conventions`, "Float64, JAX
transformations and return types").
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .conventions import device_resident, float64
from .errors import ContactLawError

__all__ = ["LinearContactLaw", "local_frame", "stiffness_tensors"]

_FIELDS = ("kn", "ks", "kt", "Gn", "Gs", "Gt")


@device_resident
class LinearContactLaw:
    """Linear stretch and rotation springs at every contact. A JAX pytree.

    Args:
        kn, ks: normal and tangential stretch spring constants (force/length).
        G: rotation spring constant (moment/radian). In 2D the one rolling spring about z;
            in 3D the default for ``Gn``, ``Gs`` and ``Gt``.
        kt: second tangential stretch constant in 3D (default ``ks``).
        Gn, Gs, Gt: 3D twisting (about n) and rolling (about s, t) constants (default ``G``).
        allow_negative: accept negative constants (needed for prestress terms, e.g. the
            transverse stiffness U'(r)/r of a compressed soft-sphere contact). Default False.

    Every constant is a scalar or an (M,) array.
    """

    __slots__ = (*_FIELDS, "allow_negative")

    def __init__(
        self,
        kn=1.0,
        ks=0.0,
        G=0.0,
        *,
        kt=None,
        Gn=None,
        Gs=None,
        Gt=None,
        allow_negative: bool = False,
    ):
        vals = dict(
            kn=kn,
            ks=ks,
            kt=ks if kt is None else kt,
            Gn=G if Gn is None else Gn,
            Gs=G if Gs is None else Gs,
            Gt=G if Gt is None else Gt,
        )
        for name, v in vals.items():
            object.__setattr__(self, name, v)
        object.__setattr__(self, "allow_negative", bool(allow_negative))
        self._validate()

    def __setattr__(self, name, value):
        raise AttributeError("LinearContactLaw is immutable; use .replace(...)")

    def _validate(self) -> None:
        for name in _FIELDS:
            v = getattr(self, name)
            if isinstance(v, jax.core.Tracer):
                continue
            try:
                arr = np.asarray(v, dtype=np.float64)
            except (TypeError, ValueError) as exc:
                raise ContactLawError(f"{name} must be a number or an array: {exc}") from exc
            if arr.ndim > 1:
                raise ContactLawError(
                    f"{name} must be a scalar or a (M,) array, got shape {arr.shape}"
                )
            bad = ~np.isfinite(np.atleast_1d(arr))
            if bad.any():
                raise ContactLawError(
                    f"{name} is NaN or infinite"
                    + (f" at contact(s) {np.nonzero(bad)[0][:20].tolist()}" if arr.ndim else "")
                )
            if not self.allow_negative and (np.atleast_1d(arr) < 0).any():
                where = np.nonzero(np.atleast_1d(arr) < 0)[0]
                raise ContactLawError(
                    f"{name} is negative"
                    + (f" at contact(s) {where[:20].tolist()}" if arr.ndim else f" ({float(arr)})")
                    + "; pass allow_negative=True for prestress terms"
                )

    @property
    def G(self):
        """The 2D rotation spring constant (about z), alias of ``Gt``."""
        return self.Gt

    def replace(self, **changes) -> LinearContactLaw:
        """A copy with some constants changed (``G`` sets ``Gt`` only)."""
        vals = {k: getattr(self, k) for k in _FIELDS}
        if "G" in changes:
            vals["Gt"] = changes.pop("G")
        allow = changes.pop("allow_negative", self.allow_negative)
        vals.update(changes)
        kn, ks = vals.pop("kn"), vals.pop("ks")
        return LinearContactLaw(kn, ks, allow_negative=allow, **vals)

    def check_size(self, num_contacts: int) -> None:
        """Raise if a per-contact constant does not have one value a contact."""
        for name in _FIELDS:
            shape = np.shape(getattr(self, name))
            if shape not in ((), (num_contacts,)):
                raise ContactLawError(
                    f"{name} has shape {shape}; per-contact constants need shape ({num_contacts},)"
                )

    def __repr__(self) -> str:
        def fmt(v):
            s = np.shape(v)
            return f"array{s}" if s else f"{float(v):g}"

        inner = ", ".join(f"{k}={fmt(getattr(self, k))}" for k in _FIELDS)
        return f"LinearContactLaw({inner})"


def _flatten(law):
    return tuple(getattr(law, k) for k in _FIELDS), law.allow_negative


def _flatten_with_keys(law):
    return tuple(
        (jax.tree_util.GetAttrKey(k), getattr(law, k)) for k in _FIELDS
    ), law.allow_negative


def _unflatten(aux, children):
    obj = object.__new__(LinearContactLaw)
    for k, v in zip(_FIELDS, children, strict=True):
        object.__setattr__(obj, k, v)
    object.__setattr__(obj, "allow_negative", aux)
    return obj


jax.tree_util.register_pytree_with_keys(LinearContactLaw, _flatten_with_keys, _unflatten, _flatten)


@float64
def local_frame(normals: jax.Array) -> tuple[jax.Array, jax.Array | None]:
    """Tangent vectors of each contact's local frame (see module docstring).

    normals: (M, d). Returns ``s`` (M, d) and ``t`` (M, 3) in 3D or ``None`` in 2D."""
    n = normals
    if n.shape[-1] == 2:
        return jnp.stack([-n[:, 1], n[:, 0]], axis=1), None
    idx = jnp.argmin(jnp.abs(n), axis=1)
    e = jax.nn.one_hot(idx, 3, dtype=n.dtype)
    s = jnp.cross(e, n)
    s = s / jnp.linalg.norm(s, axis=1, keepdims=True)
    t = jnp.cross(n, s)
    return s, t


@float64
def stiffness_tensors(law: LinearContactLaw, normals: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Per-contact stiffness tensors ``K^c`` (M, d, d) (eqn 6) and ``G^c`` (M, r, r) (eqn 4).

    In 2D ``G^c`` is the (M, 1, 1) rolling constant about z."""
    m = normals.shape[0]
    d = normals.shape[1]

    def per(v):
        return jnp.broadcast_to(jnp.asarray(v, dtype=normals.dtype), (m,))[:, None, None]

    n = normals
    s, t = local_frame(n)
    nn = n[:, :, None] * n[:, None, :]
    ss = s[:, :, None] * s[:, None, :]
    if d == 2:
        K = per(law.kn) * nn + per(law.ks) * ss
        G = per(law.Gt)
        return K, G
    tt = t[:, :, None] * t[:, None, :]
    K = per(law.kn) * nn + per(law.ks) * ss + per(law.kt) * tt
    G = per(law.Gn) * nn + per(law.Gs) * ss + per(law.Gt) * tt
    return K, G
