"""Contact laws as energies (Chang & Liao 1990, eqns 3-6, and beyond).

A contact law is a JAX pytree whose leaves are its parameters and whose method
:meth:`ContactLaw.energy` returns **one contact's energy** from

* its deformation ``delta`` (d,) and ``theta`` (r,) (eqns 1-2, :mod:`jaxgran.kinematics`);
* its geometry, a :class:`ContactGeometry` of that contact (normal, branch vector, radii,
  contact point and its offsets from the two centres);
* its reference state, a :class:`ContactReference` (overlap, the force and couple carried
  before the increment);
* its parameters: the law's own fields, each a scalar or a per-contact array whose leading
  axis is the contact (``(M,)`` or ``(M, ...)``).

Everything else comes from autodiff: the contact force and couple (:func:`contact_forces`,
the gradient over ``(delta, theta)``), the contact stiffness ``S_c`` (:func:`contact_stiffness`,
the Hessian over ``z = (delta, theta)`` at the reference, ``(M, k, k)`` with ``k = d + r``),
and from those every upper method: the discrete stiffness ``K = sum_c D_c^T S_c D_c``, the
continuum ``[C] = (1/V) sum_c B_c^T S_c B_c`` and A-H, calibration, sweeps and periodic
homogenization (:mod:`jaxgran.operators`).

The geometric (prestress) stiffness
-----------------------------------
A contact that carries a normal force ``f_n = f . n`` (tension positive) turns that force
when its branch vector ``l`` turns: to second order the energy gains
``1/2 (f_n / |l|) |dl - (dl . n) n|^2`` where ``dl`` is the change of ``l`` (the relative
motion of the two centres). This is :meth:`ContactLaw.geometric_energy`, whose Hessian over
``dl`` is :func:`geometric_stiffness` ``(M, d, d)``; it vanishes when the reference carries
no force (the default), and generalizes the "negative transverse ks = U'(r)/r" of a
compressed pair potential. A law may override it. The reference force comes from
:meth:`ContactLaw.reference`, which the wrapper :class:`Prestressed` replaces by given forces.

Writing a law
-------------
Subclass :class:`ContactLaw` and declare the parameters as annotated fields; the class
becomes a frozen dataclass and a pytree by itself::

    class CoupledLaw(ContactLaw):
        kn: float = 1.0
        ks: float = 0.0
        G: float = 0.0
        c: float = 0.0        # couples normal stretch and rotation

        def energy(self, delta, theta, geometry, reference):
            dn = delta @ geometry.normal
            dt = delta - dn * geometry.normal
            return (0.5 * self.kn * dn**2 + 0.5 * self.ks * dt @ dt
                    + 0.5 * self.G * theta @ theta + self.c * dn * theta[-1])

It then runs through ``solve_discrete``, ``constitutive_matrix``, ``constitutive_tensors``,
calibration, sweeps and ``homogenize`` unchanged.

Linear law: local frame and constants
-------------------------------------
``n`` is the unit normal from a to b. In 2D, ``s = (-n_y, n_x)`` (``n`` turned +90 degrees)
and the out-of-plane axis ``z`` plays the role of ``t``. In 3D, ``s = e x n / |e x n|``
where ``e`` is the coordinate axis least aligned with ``n``, and ``t = n x s``; when
``ks == kt`` and ``Gs == Gt`` (the default) the choice of ``s`` and ``t`` does not matter.
``K = kn nn + ks ss + kt tt`` (eqn 6), ``G = Gn nn + Gs ss + Gt tt`` (eqn 4). In 2D only
``kn``, ``ks`` and ``G`` (the rolling spring about z, stored as ``Gt``) act.

Shapes: M contacts, d dimensions, r rotation components (1 in 2D, 3 in 3D), k = d + r.
Every public function here is transformable (``jax.jit``, ``jax.grad``, ``jax.vmap``, with x64
on for the transformation) and returns float64: NumPy arrays when called on concrete arrays,
JAX arrays under a transformation (the rule of :mod:`jaxgran.conventions`).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from .conventions import device_resident, float64, pytree_dataclass, rotation_dim
from .errors import ContactLawError

__all__ = [
    "ContactGeometry",
    "ContactLaw",
    "ContactReference",
    "LinearContactLaw",
    "Prestressed",
    "contact_geometry",
    "contact_stiffness",
    "force_and_couple",
    "geometric_stiffness",
    "local_frame",
    "per_contact",
    "reference_state",
    "stiffness_tensors",
    "take_contacts",
]

_FIELDS = ("kn", "ks", "kt", "Gn", "Gs", "Gt")


# --------------------------------------------------------------------------- inputs


@device_resident
@pytree_dataclass
class ContactGeometry:
    """The geometry of M contacts (one contact inside :meth:`ContactLaw.energy`).

    Fields: normal (M, d) unit normal a -> b; branch (M, d) ``l = X^b - X^a`` (through the
    image in a periodic cell); r_ac, r_bc (M, d) contact point minus each centre;
    radius_a, radius_b (M,); contact_point (M, d) ``X^c`` in the user's frame."""

    normal: jax.Array
    branch: jax.Array
    r_ac: jax.Array
    r_bc: jax.Array
    radius_a: jax.Array
    radius_b: jax.Array
    contact_point: jax.Array

    @property
    def reduced_radius(self) -> jax.Array:
        """``R* = r_a r_b / (r_a + r_b)``, (M,) (a scalar for one contact)."""
        return self.radius_a * self.radius_b / (self.radius_a + self.radius_b)

    @property
    def length(self) -> jax.Array:
        """``|l|``, (M,)."""
        return jnp.linalg.norm(self.branch, axis=-1)


@device_resident
@pytree_dataclass
class ContactReference:
    """The state a contact carries before the increment.

    Fields: overlap (M,) ``r_a + r_b - |l|`` (positive when the particles overlap);
    force (M, d) the contact force on particle a (tension positive, as
    :mod:`jaxgran.conventions`) or ``None`` (no prestress); couple (M, r) or ``None``."""

    overlap: jax.Array
    force: jax.Array | None = None
    couple: jax.Array | None = None


@float64
def contact_geometry(packing) -> ContactGeometry:
    """:class:`ContactGeometry` of a :class:`~jaxgran.Packing` or a periodic packing."""
    a, b = packing.contacts[:, 0], packing.contacts[:, 1]
    radii = jnp.asarray(packing.radii)
    return ContactGeometry(
        normal=packing.normals,
        branch=packing.branch_vector,
        r_ac=packing.r_ac,
        r_bc=packing.r_bc,
        radius_a=radii[a],
        radius_b=radii[b],
        contact_point=jnp.asarray(packing.contact_points),
    )


@float64
def reference_state(packing, force=None, couple=None) -> ContactReference:
    """The reference state of a packing's contacts: overlaps from its gaps; the carried
    ``force`` (M, d) and ``couple`` (M, r) as given (default ``None``: unloaded)."""
    return ContactReference(
        overlap=-packing.gaps,
        force=None if force is None else jnp.asarray(force),
        couple=None if couple is None else jnp.asarray(couple),
    )


def per_contact(tree, m: int):
    """``tree`` with every scalar leaf broadcast to (m,) (per-contact leaves kept)."""
    return jax.tree_util.tree_map(
        lambda x: jnp.broadcast_to(x, (m,)) if jnp.ndim(x) == 0 else jnp.asarray(x), tree
    )


def take_contacts(tree, index):
    """``tree`` restricted to the contacts ``index`` (a slice or an index array): per-contact
    leaves (leading axis M) are indexed, scalar leaves kept. Works on laws, geometries and
    references alike."""
    return jax.tree_util.tree_map(lambda x: x if jnp.ndim(x) == 0 else x[index], tree)


# --------------------------------------------------------------------------- the interface


class ContactLaw:
    """Base class of contact laws: one contact's energy, everything else by autodiff.

    A subclass declares its parameters as annotated fields and implements :meth:`energy`;
    it becomes a frozen dataclass and a JAX pytree (pass ``register=False`` in the class
    statement to register it yourself). Each parameter is a scalar or a per-contact array
    with leading axis M. See the module docstring for an example."""

    def __init_subclass__(cls, register: bool = True, **kwargs):
        super().__init_subclass__(**kwargs)
        if cls.energy is ContactLaw.energy:
            raise ContactLawError(
                f"{cls.__name__} must define energy(self, delta, theta, geometry, reference): "
                "the energy of one contact, from which everything else is derived"
            )
        if register:
            pytree_dataclass(cls)
        device_resident(cls)

    # -- what a law defines ---------------------------------------------------------------

    def energy(self, delta, theta, geometry: ContactGeometry, reference: ContactReference):
        """One contact's energy (a scalar). delta (d,), theta (r,); ``geometry``,
        ``reference`` and the parameters are those of this one contact. Every subclass defines
        it (checked when the class is created)."""
        raise ContactLawError(f"{type(self).__name__} does not define energy()")

    def geometric_energy(self, dl, geometry: ContactGeometry, reference: ContactReference):
        """The second-order energy of the carried force turning with the branch vector,
        ``1/2 (f_n / |l|) |dl_perp|^2`` (module docstring); dl (d,) is the change of l."""
        n = geometry.normal
        fn = jnp.dot(reference.force, n)
        perp = dl - jnp.dot(dl, n) * n
        return 0.5 * fn / jnp.linalg.norm(geometry.branch) * jnp.dot(perp, perp)

    def reference(self, packing) -> ContactReference:
        """The reference state this law is linearized about (default: unloaded)."""
        return reference_state(packing)

    # -- derived, vectorized over contacts ------------------------------------------------

    def energies(self, delta, theta, geometry: ContactGeometry, reference: ContactReference):
        """(M,) the energy of every contact; delta (M, d), theta (M, r)."""
        m = delta.shape[0]
        return jax.vmap(type(self).energy)(
            per_contact(self, m), delta, theta, geometry, per_contact(reference, m)
        )

    def stiffness(self, geometry: ContactGeometry, reference: ContactReference) -> jax.Array:
        """``S_c`` (M, k, k): the Hessian of :meth:`energy` over ``z = (delta, theta)`` at
        the reference (``delta = theta = 0``)."""
        m, d = geometry.normal.shape
        r = rotation_dim(d)

        def energy(law, z, g, ref):
            return law.energy(z[:d], z[d:], g, ref)

        z0 = jnp.zeros((m, d + r), geometry.normal.dtype)
        hess = jax.hessian(energy, argnums=1)
        return jax.vmap(hess)(per_contact(self, m), z0, geometry, per_contact(reference, m))

    def check_size(self, num_contacts: int) -> None:
        """Raise :class:`ContactLawError` unless every parameter is a scalar or has leading
        axis ``num_contacts``, and is finite."""
        leaves = jax.tree_util.tree_flatten_with_path(self)[0]
        for path, v in leaves:
            name = jax.tree_util.keystr(path).lstrip(".")
            shape = np.shape(v)
            if shape and shape[0] != num_contacts:
                raise ContactLawError(
                    f"{type(self).__name__}.{name} has shape {shape}; a per-contact "
                    f"parameter needs leading axis {num_contacts} (one value a contact)"
                )
            if isinstance(v, jax.core.Tracer):
                continue
            bad = ~np.isfinite(np.asarray(v, dtype=np.float64).reshape(-1))
            if bad.any():
                raise ContactLawError(
                    f"{type(self).__name__}.{name} is NaN or infinite"
                    + (f" at contact(s) {np.nonzero(bad)[0][:20].tolist()}" if shape else "")
                )

    def replace(self, **changes):
        """A copy with some parameters changed."""
        return dataclasses.replace(self, **changes)


@float64
def contact_stiffness(law: ContactLaw, geometry: ContactGeometry, reference: ContactReference):
    """``S_c`` (M, k, k), k = d + r: the Hessian of the law's energy over (delta, theta)."""
    return law.stiffness(geometry, reference)


@float64
def geometric_stiffness(law: ContactLaw, geometry: ContactGeometry, reference: ContactReference):
    """(M, d, d) Hessian of :meth:`ContactLaw.geometric_energy` over ``dl``, or ``None``
    when the reference carries no force."""
    if reference.force is None:
        return None
    m, d = geometry.normal.shape
    dl0 = jnp.zeros((m, d), geometry.normal.dtype)
    hess = jax.hessian(lambda law, dl, g, ref: law.geometric_energy(dl, g, ref), argnums=1)
    return jax.vmap(hess)(per_contact(law, m), dl0, geometry, per_contact(reference, m))


@float64
def force_and_couple(law: ContactLaw, delta, theta, geometry, reference):
    """Contact force f^c (M, d) and couple m^c (M, r) on particle a: the gradient of the
    law's energy over (delta, theta) (eqns 3, 5 for the linear law)."""
    m = delta.shape[0]
    grad = jax.grad(lambda law, dd, tt, g, ref: law.energy(dd, tt, g, ref), argnums=(1, 2))
    return jax.vmap(grad)(per_contact(law, m), delta, theta, geometry, per_contact(reference, m))


# --------------------------------------------------------------------------- wrappers


class Prestressed(ContactLaw):
    """``law`` linearized about a state that carries contact forces (and couples): its
    energy is ``law``'s, its reference carries ``force`` (M, d) and ``couple`` (M, r), so
    the geometric stiffness (module docstring) enters every method."""

    law: ContactLaw
    force: jax.Array
    couple: jax.Array | None = None

    def energy(self, delta, theta, geometry, reference):
        return self.law.energy(delta, theta, geometry, reference)

    def energies(self, delta, theta, geometry, reference):
        return self.law.energies(delta, theta, geometry, reference)

    def geometric_energy(self, dl, geometry, reference):
        return self.law.geometric_energy(dl, geometry, reference)

    def stiffness(self, geometry, reference):
        return self.law.stiffness(geometry, reference)

    def reference(self, packing) -> ContactReference:
        return reference_state(packing, self.force, self.couple)

    def check_size(self, num_contacts: int) -> None:
        self.law.check_size(num_contacts)
        ContactLaw.check_size(self, num_contacts)


# --------------------------------------------------------------------------- linear law


class LinearContactLaw(ContactLaw, register=False):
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

    def energy(self, delta, theta, geometry, reference):
        """``1/2 delta.K.delta + 1/2 theta.G.theta`` of one contact (eqns 3-6)."""
        K, G = stiffness_tensors(self, geometry.normal[None])
        return 0.5 * delta @ K[0] @ delta + 0.5 * theta @ G[0] @ theta

    def energies(self, delta, theta, geometry, reference):
        K, G = stiffness_tensors(self, geometry.normal)
        return 0.5 * jnp.einsum("...i,...ij,...j->...", delta, K, delta) + 0.5 * jnp.einsum(
            "...i,...ij,...j->...", theta, G, theta
        )

    def stiffness(self, geometry, reference):
        """``S_c = diag(K^c, G^c)`` (M, k, k), written out (equal to the autodiff Hessian)."""
        K, G = stiffness_tensors(self, geometry.normal)
        m, d = K.shape[0], K.shape[1]
        r = G.shape[1]
        zero = jnp.zeros((m, d, r), K.dtype)
        top = jnp.concatenate([K, zero], axis=2)
        bottom = jnp.concatenate([jnp.swapaxes(zero, 1, 2), G], axis=2)
        return jnp.concatenate([top, bottom], axis=1)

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
