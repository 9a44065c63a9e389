"""The constitutive matrix [C] (Chang & Liao 1990, eqn 68) and the tensors A-H, for any
contact law (:class:`jaxgran.law.ContactLaw`).

``[C] = (1/V) d2W/d{eps}2`` is the Hessian of the strain energy
:func:`jaxgran.energy.strain_energy_of_strain` of the polynomial fields (n = 12 in 2D, 36 in
3D, order of :func:`jaxgran.conventions.strain_labels`). Three routes, summed over chunks of
contacts (``chunk``, cache-sized; ``lax.scan`` over the full chunks, the contacts sliced by
:func:`jaxgran.law.take_contacts`, one more call for the rest, so memory stays bounded at
1e6 contacts):

* ``"jacobian"`` (default): the operator layer, ``[C] = (1/V) sum_c (B_c^T S_c B_c +
  B^l_c^T Kg_c B^l_c)`` with ``B_c`` :func:`jaxgran.operators.strain_operator` (eqns 21, 28),
  ``S_c`` and ``Kg_c`` :func:`jaxgran.operators.tangent` (the law's autodiff Hessian and,
  for a prestressed reference, the geometric stiffness on
  :func:`jaxgran.operators.branch_strain_operator`), summed by
  :func:`jaxgran.operators.constitutive_from_blocks`;
* ``"hessian"``: ``jax.hessian`` of :func:`jaxgran.energy.strain_energy_of_strain` (a second
  autodiff route, through the energy rather than the operators);
* ``"explicit"``: the paper's route, [C] rebuilt from the explicit sums of eqns 62-67
  (:func:`jaxgran.continuum_tensors.explicit_sums`); closed sums exist for
  :class:`~jaxgran.law.LinearContactLaw` only, so any other law raises
  :class:`~jaxgran.errors.OptionError`. It is the independent check of the other two.

W is quadratic in ``{eps}``, so the Hessian is exact and ``{sigma} = [C]{eps}`` is the
energy-conjugate stress vector ``(1/V) dW/d{eps}`` (:func:`stress_vector`), related to the
paper's sigma, T, M by :func:`jaxgran.stress.paper_to_conjugate`. See
``benchmarks/continuum_tensors.py`` for the timings of the routes.

Every public function here returns float64 and is traceable (``jax.jit``, ``jax.grad``,
``jax.vmap`` over the law's parameters and the packing's positions and contact points).
"""

from __future__ import annotations

from functools import partial
from typing import Literal

import jax
import jax.numpy as jnp

from .continuum_tensors import ConstitutiveTensors, explicit_sums, tensors_from_matrix
from .conventions import float64, strain_size
from .energy import strain_energy_of_strain
from .errors import OptionError
from .law import ContactLaw, LinearContactLaw, take_contacts
from .operators import branch_strain_operator, constitutive_from_blocks, strain_operator, tangent
from .packing import Packing

__all__ = [
    "DEFAULT_CHUNK",
    "constitutive_matrix",
    "constitutive_tensors",
    "continuum_energy",
    "stress_vector",
]

MatrixMethod = Literal["jacobian", "hessian", "explicit"]
TensorMethod = Literal["hessian", "sums", "explicit"]

MATRIX_METHODS = ("jacobian", "hessian", "explicit")
TENSOR_METHODS = ("hessian", "sums", "explicit")

DEFAULT_CHUNK = 1024
"""Contacts per chunk of the per-contact sums (cache-sized; see the benchmark)."""

_PACKING_LEAVES = ("positions", "radii", "contacts", "contact_points", "volume", "origin")
_PER_CONTACT = ("contacts", "contact_points")


# --------------------------------------------------------------------------- chunked sums


def _contact_subset(packing: Packing, index) -> Packing:
    """The packing with only the contacts ``index`` (a slice or an index array), particles
    kept; rebuilt as a pytree (no validation, traceable)."""

    def pick(path, x):
        name = path[0].name
        if name not in _PACKING_LEAVES:  # the Packing pytree layout this relies on
            raise RuntimeError(f"Packing has a new leaf {name!r}; update _contact_subset")
        return x[index] if name in _PER_CONTACT else x

    return jax.tree_util.tree_map_with_path(pick, packing)


def _sum_over_contacts(fn, packing: Packing, law: ContactLaw, chunk: int):
    """``sum`` of ``fn(packing_c, law_c)`` (a pytree of arrays) over chunks of ``chunk``
    contacts: ``lax.scan`` over the full chunks, then one call for the rest. ``law_c`` is
    :func:`jaxgran.law.take_contacts` of the law (per-contact parameters sliced, scalars
    kept), so any law works, whatever its energy at zero parameters. Traceable."""
    m = packing.contacts.shape[0]
    if m <= chunk:
        return fn(packing, law)
    full, rest = divmod(m, chunk)

    def part(index):
        return fn(_contact_subset(packing, index), take_contacts(law, index))

    def body(acc, start):
        out = part(start + jnp.arange(chunk))
        return jax.tree_util.tree_map(jnp.add, acc, out), None

    shapes = jax.eval_shape(part, jnp.arange(chunk))
    zero = jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), shapes)
    acc, _ = jax.lax.scan(body, zero, jnp.arange(full) * chunk)
    if rest:
        acc = jax.tree_util.tree_map(jnp.add, acc, part(slice(full * chunk, m)))
    return acc


# --------------------------------------------------------------------------- [C]


def _C_jacobian(packing: Packing, law: ContactLaw) -> jax.Array:
    """``sum_c B_c^T S_c B_c (+ B^l_c^T Kg_c B^l_c)`` of one chunk, without the 1/V (n, n):
    the operator layer (:mod:`jaxgran.operators`)."""
    B = strain_operator(packing)
    S, Kg = tangent(law, packing)
    Bl = None if Kg is None else branch_strain_operator(packing)
    return constitutive_from_blocks(B, S, 1.0, Bl, Kg)


def _C_hessian(packing: Packing, law: ContactLaw) -> jax.Array:
    """``d2W/d{eps}2`` of one chunk (n, n): ``jax.hessian`` of the strain energy."""
    n = strain_size(packing.dim)
    zero = jnp.zeros(n, packing.positions.dtype)
    return jax.hessian(lambda e: strain_energy_of_strain(packing, law, e))(zero)


@partial(jax.jit, static_argnames=("chunk",))
def _tensors_sums(packing, law, chunk: int) -> ConstitutiveTensors:
    out = _sum_over_contacts(explicit_sums, packing, law, chunk)
    return ConstitutiveTensors(*(x / packing.volume for x in out))


@partial(jax.jit, static_argnames=("method", "chunk"))
def _constitutive_matrix(packing, law, method: str, chunk: int):
    if method == "explicit":
        C = _tensors_sums(packing, law, chunk).matrix()
    else:
        fn = _C_jacobian if method == "jacobian" else _C_hessian
        C = _sum_over_contacts(fn, packing, law, chunk) / packing.volume
    return 0.5 * (C + C.T)


def _check_inputs(packing: Packing, law: ContactLaw) -> None:
    if not isinstance(packing, Packing):
        raise TypeError(f"packing must be a Packing, got {type(packing).__name__}")
    if not isinstance(law, ContactLaw):
        raise TypeError(f"law must be a jaxgran.law.ContactLaw, got {type(law).__name__}")
    law.check_size(packing.num_contacts)


def _check_method(method, accepted: tuple[str, ...], law: ContactLaw) -> None:
    """OptionError for an unknown method, and for the explicit sums of a law that has none."""
    if method not in accepted:
        raise OptionError(f"method must be one of {', '.join(map(repr, accepted))}, got {method!r}")
    if method in ("explicit", "sums") and type(law) is not LinearContactLaw:
        autodiff = [m for m in accepted if m not in ("explicit", "sums")]
        raise OptionError(
            f"method={method!r} (the explicit sums of eqns 62-67) exists for LinearContactLaw "
            f"only; {type(law).__name__} has no closed sums: use the autodiff method "
            + " or ".join(map(repr, autodiff))
        )


@float64
def constitutive_matrix(
    packing: Packing,
    law: ContactLaw,
    *,
    method: MatrixMethod = "jacobian",
    chunk: int = DEFAULT_CHUNK,
) -> jax.Array:
    """The constitutive matrix ``[C] = (1/V) d2W/d{eps}2`` (n, n) of eqn 68.

    Args:
        packing: the packing (M contacts). law: any :class:`~jaxgran.law.ContactLaw`
            (parameters scalars or per-contact arrays; :class:`~jaxgran.law.Prestressed`
            adds the geometric stiffness of the carried forces).
        method: ``"jacobian"`` (default): ``(1/V) sum_c B_c^T S_c B_c`` (+ the geometric
            term) through :mod:`jaxgran.operators`; ``"hessian"``: ``jax.hessian`` of
            :func:`jaxgran.energy.strain_energy_of_strain`; ``"explicit"``: from the paper's
            sums of eqns 62-67 (LinearContactLaw only, else OptionError). All sum over chunks
            of ``chunk`` contacts and agree to round-off (module docstring).
        chunk: contacts per chunk (memory and cache; the result does not depend on it).

    Returns a symmetric (n, n) float64 array (n = 12 in 2D, 36 in 3D), rows and columns in
    the order of :func:`jaxgran.conventions.strain_labels`; positive semidefinite for a law
    whose contact stiffness is. Jit-compiled, and traceable: it works inside ``jax.grad``,
    ``jax.jit`` and ``jax.vmap`` over the law's parameters (and the packing's positions and
    contact points), e.g. ``jax.grad(lambda kn: constitutive_matrix(p,
    LinearContactLaw(kn, ks, G))[0, 0])``.
    """
    _check_inputs(packing, law)
    _check_method(method, MATRIX_METHODS, law)
    n = strain_size(packing.dim)
    if packing.num_contacts == 0:
        return jnp.zeros((n, n))
    return _constitutive_matrix(packing, law, method, int(max(1, chunk)))


@float64
def constitutive_tensors(
    packing: Packing,
    law: ContactLaw,
    method: TensorMethod = "hessian",
    *,
    chunk: int = DEFAULT_CHUNK,
) -> ConstitutiveTensors:
    """The full-index constitutive tensors A, B, C, E, F, H (eqns 59-67;
    :mod:`jaxgran.continuum_tensors`).

    Args:
        law: any :class:`~jaxgran.law.ContactLaw` for ``"hessian"``.
        method: ``"hessian"`` (default): blocks of the autodiff [C]
            (:func:`constitutive_matrix`) through the chain rule of the linear map full
            tensors -> ``{eps}``, rescaled to the paper's stress measures
            (:func:`~jaxgran.continuum_tensors.tensors_from_matrix`); ``"sums"`` (or
            ``"explicit"``): the explicit sums of eqns 62-67 with the corrections of
            :mod:`jaxgran.continuum_tensors` (LinearContactLaw only, else OptionError). The
            two agree to round-off.
        chunk: contacts per chunk of the sums.
    """
    _check_inputs(packing, law)
    _check_method(method, TENSOR_METHODS, law)
    d = packing.dim
    if method == "hessian":
        return tensors_from_matrix(constitutive_matrix(packing, law, chunk=chunk), d=d)
    if packing.num_contacts == 0:
        return tensors_from_matrix(jnp.zeros((strain_size(d),) * 2), d=d)
    return _tensors_sums(packing, law, int(max(1, chunk)))


# --------------------------------------------------------------------------- stress, energy


@float64
def stress_vector(packing: Packing, law: ContactLaw, eps) -> jax.Array:
    """The energy-conjugate stress vector ``{sigma} = (1/V) dW/d{eps}`` (n,) at strains ``eps``.

    Entry by entry it is ``conj(eps_ij) = sigma_ji``, ``conj(eps_ijk) = T_jki`` (j != k) or
    ``T_jji / 2`` (j == k), ``conj(kappa_ij) = M_ji`` of the paper's stress measures (eqns 45,
    50, 58) of the contact forces of the fields: see :func:`jaxgran.stress.paper_to_conjugate`
    and :func:`jaxgran.stress.conjugate_to_paper`. Equal to ``constitutive_matrix @ eps``."""
    _check_inputs(packing, law)
    return _stress_vector(packing, law, jnp.asarray(eps, jnp.float64))


@jax.jit
def _stress_vector(packing, law, eps):
    return jax.grad(lambda e: strain_energy_of_strain(packing, law, e))(eps) / packing.volume


@float64
def continuum_energy(C: jax.Array, eps, volume) -> jax.Array:
    """``W = 1/2 V {eps}.[C].{eps}`` (scalar)."""
    eps = jnp.asarray(eps, jnp.float64)
    return 0.5 * jnp.asarray(volume) * eps @ jnp.asarray(C) @ eps
