"""The calibrated parameters: which fields of the contact law are fitted, and how.

A :class:`ParameterSpec` maps a flat vector ``theta`` (p,) to a contact law. Each fitted
parameter is a field of the law pytree (``kn``, ``c``, ...), a scalar or one value a contact
(``per_contact``). A parameter whose starting value is positive is fitted as its logarithm
(so it stays positive, and steps are relative changes); any other (a coupling that may
change sign, started at zero) on a linear scale.

Two faces:

* :class:`~jaxgran.LinearContactLaw` (``law=None``, today's face): the names of
  :data:`LINEAR_2D` / :data:`LINEAR_3D`; in 3D ``ks`` ties ``kt`` and ``G`` ties
  ``Gn, Gs, Gt`` unless they are named themselves; ``fixed`` holds the others;
* any other :class:`~jaxgran.law.ContactLaw`: the given law is the template (and the start);
  ``fit`` names its fields, the others keep the template's values.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from ..errors import OptionError
from ..law import ContactLaw, LinearContactLaw

__all__ = [
    "LINEAR_2D",
    "LINEAR_3D",
    "ParameterSpec",
    "law_fields",
    "law_from_constants",
    "make_spec",
]

LINEAR_2D = ("kn", "ks", "G")
"""The constants of the 2D linear law that can be calibrated."""
LINEAR_3D = ("kn", "ks", "kt", "G", "Gn", "Gs", "Gt")
"""The constants of the 3D linear law that can be calibrated."""


@dataclasses.dataclass(frozen=True)
class ParameterSpec:
    """The flat parameter vector theta (p,) of a calibration.

    Fields: names (the fitted parameters), sizes (1 or M each), log (fitted as logarithms),
    fixed (the linear face: ``{name: value}`` of the constants not fitted; else the template
    law), d (dimension), linear_face (the law is built by :func:`law_from_constants`)."""

    names: tuple[str, ...]
    sizes: tuple[int, ...]
    log: tuple[bool, ...]
    fixed: object
    d: int
    linear_face: bool = True

    @property
    def offsets(self) -> list[int]:
        return [0, *np.cumsum(self.sizes).tolist()]

    @property
    def size(self) -> int:
        return int(sum(self.sizes))

    def flat_names(self) -> list[str]:
        out = []
        for n, s in zip(self.names, self.sizes, strict=True):
            out += [n] if s == 1 else [f"{n}[{i}]" for i in range(s)]
        return out

    def slices(self) -> dict[str, slice]:
        o = self.offsets
        return {n: slice(o[i], o[i + 1]) for i, n in enumerate(self.names)}

    def key(self) -> tuple:
        """What compiled functions depend on (names, sizes, scales, the fixed part's shapes)."""
        if self.linear_face:
            fixed = tuple((k, np.shape(v)) for k, v in sorted(self.fixed.items()))
        else:
            leaves, tree = jax.tree_util.tree_flatten(self.fixed)
            fixed = (tree, tuple(np.shape(x) for x in leaves))
        return (self.names, self.sizes, self.log, self.linear_face, fixed)

    def log_mask(self) -> np.ndarray:
        """(p,) True where theta is a logarithm."""
        return np.concatenate([np.full(s, lg) for s, lg in zip(self.sizes, self.log, strict=True)])

    def values(self, theta) -> dict:
        """``{name: value}`` (JAX) of the fitted parameters at ``theta``."""
        out = {}
        for (n, sl), s, lg in zip(self.slices().items(), self.sizes, self.log, strict=True):
            v = jnp.exp(theta[sl]) if lg else theta[sl]
            out[n] = v[0] if s == 1 else v
        return out

    def natural(self, theta) -> dict:
        """``{name: float or (M,) array}`` (numpy) of the fitted parameters at ``theta``."""
        theta = np.asarray(theta, dtype=np.float64)
        out = {}
        for (n, sl), s, lg in zip(self.slices().items(), self.sizes, self.log, strict=True):
            v = np.exp(theta[sl]) if lg else theta[sl]
            out[n] = float(v[0]) if s == 1 else v
        return out

    def derivative(self, theta) -> np.ndarray:
        """(p,) d value / d theta: the value for a logarithm, 1 on a linear scale."""
        theta = np.asarray(theta, dtype=np.float64)
        return np.where(self.log_mask(), np.exp(theta), 1.0)

    def to_theta(self, values: Mapping) -> np.ndarray:
        """theta (p,) from ``{name: value}`` (every fitted name)."""
        out = np.zeros(self.size)
        for (n, sl), lg in zip(self.slices().items(), self.log, strict=True):
            v = np.broadcast_to(np.asarray(values[n], float), (sl.stop - sl.start,))
            out[sl] = np.log(v) if lg else v
        return out

    def law(self, theta, fixed=None) -> ContactLaw:
        """The law at ``theta``; ``fixed`` (default: the spec's) holds what is not fitted (an
        argument, so that compiled functions take it as data)."""
        fixed = self.fixed if fixed is None else fixed
        if self.linear_face:
            vals = dict(fixed)
            vals.update(self.values(theta))
            return law_from_constants(vals, self.d)
        return replace_leaves(fixed, self.values(theta))

    def fixed_law(self, values: Mapping) -> ContactLaw:
        """The law with the fitted parameters at ``values`` (numpy, for checks and results)."""
        if self.linear_face:
            vals = {k: np.asarray(v) for k, v in self.fixed.items()}
            vals.update(values)
            return law_from_constants(vals, self.d)
        return dataclasses.replace(self.fixed, **values)


def replace_leaves(law: ContactLaw, values: Mapping) -> ContactLaw:
    """``law`` with the top-level fields in ``values`` replaced, through the pytree (no
    ``__init__``, so no validation runs on traced values)."""
    leaves, tree = jax.tree_util.tree_flatten_with_path(law)
    out = []
    for path, leaf in leaves:
        name = path[0].name if len(path) == 1 and hasattr(path[0], "name") else None
        out.append(values[name] if name in values else leaf)
    return jax.tree_util.tree_unflatten(tree, out)


def law_from_constants(vals: Mapping, d: int) -> LinearContactLaw:
    """A linear law from named constants; in 3D ``ks`` also sets ``kt`` and ``G`` sets
    ``Gn, Gs, Gt`` unless they are named themselves."""
    if d == 2:
        return LinearContactLaw(vals["kn"], vals["ks"], vals["G"])
    G = vals.get("G")
    return LinearContactLaw(
        vals["kn"],
        vals["ks"],
        G if G is not None else 0.0,
        kt=vals.get("kt", vals["ks"]),
        Gn=vals.get("Gn", G),
        Gs=vals.get("Gs", G),
        Gt=vals.get("Gt", G),
    )


def _check_names(params: tuple, per_contact: tuple, allowed: Sequence[str], what: str) -> None:
    for n in params:
        if n not in allowed:
            raise OptionError(f"unknown constant {n!r}; {what} any of {tuple(allowed)}")
    if len(set(params)) != len(params):
        raise OptionError(f"a constant is listed twice in params={params}")
    for n in per_contact:
        if n not in params:
            raise OptionError(f"per_contact names {n!r}, which is not calibrated (params={params})")


def _linear_fixed(fixed, params: tuple, d: int, allowed) -> dict:
    if isinstance(fixed, LinearContactLaw):
        src = {"kn": fixed.kn, "ks": fixed.ks, "G": fixed.Gt}
        if d == 3:  # a calibrated ks (G) ties kt (Gn, Gs, Gt) unless those are named
            if "ks" not in params:
                src["kt"] = fixed.kt
            if "G" not in params:
                src.update(Gn=fixed.Gn, Gs=fixed.Gs, Gt=fixed.Gt)
        return {k: v for k, v in src.items() if k not in params}
    if not fixed:
        return {}
    out = {k: v for k, v in dict(fixed).items() if k not in params}
    for k in out:
        if k not in allowed:
            raise OptionError(f"unknown fixed constant {k!r}; allowed {allowed}")
    return out


def law_fields(law: ContactLaw) -> tuple[str, ...]:
    """The numeric fields of a law pytree (those a calibration or a sweep can vary; the six
    constants of a :class:`~jaxgran.LinearContactLaw`)."""
    if isinstance(law, LinearContactLaw):
        return ("kn", "ks", "kt", "Gn", "Gs", "Gt")
    return tuple(
        f.name
        for f in dataclasses.fields(law)
        if not isinstance(getattr(law, f.name), ContactLaw | type(None))
        and np.ndim(getattr(law, f.name)) <= 1
    )


def make_spec(params, per_contact, fixed, d: int, M: int, law: ContactLaw | None = None):
    """The :class:`ParameterSpec` of a calibration, or OptionError naming what is wrong.

    ``law=None`` or a :class:`~jaxgran.LinearContactLaw`: the linear face (``law`` then
    plays the role of ``fixed``). Any other law: ``params`` are its fields, ``fixed`` a
    ``{field: value}`` mapping applied to it first."""
    params = tuple(params)
    per_contact = tuple(per_contact or ())
    if isinstance(law, LinearContactLaw):
        fixed = law if fixed is None else fixed
        law = None
    if law is None:
        allowed = LINEAR_2D if d == 2 else LINEAR_3D
        _check_names(params, per_contact, allowed, f"in {d}D calibrate")
        fixed_d = _linear_fixed(fixed, params, d, allowed)
        missing = [n for n in ("kn", "ks", "G") if n not in params and n not in fixed_d]
        if d == 3 and "G" in missing and all(g in params or g in fixed_d for g in LINEAR_3D[4:]):
            missing.remove("G")
        if missing:
            raise OptionError(f"constant(s) {missing} are neither calibrated nor given in fixed=")
        sizes = tuple(M if n in per_contact else 1 for n in params)
        fixed_j = {k: jnp.asarray(v, dtype=jnp.float64) for k, v in fixed_d.items()}
        return ParameterSpec(params, sizes, (True,) * len(params), fixed_j, d, True)
    if not isinstance(law, ContactLaw):
        raise OptionError(f"law must be a ContactLaw, got {type(law).__name__}")
    allowed = law_fields(law)
    _check_names(params, per_contact, allowed, f"of {type(law).__name__} calibrate")
    if fixed:
        if not isinstance(fixed, Mapping):
            raise OptionError("with law=, fixed must be a mapping {field: value}")
        bad = [k for k in fixed if k not in allowed]
        if bad:
            raise OptionError(f"unknown fixed field(s) {bad}; {type(law).__name__} has {allowed}")
        law = dataclasses.replace(law, **{k: np.asarray(v, float) for k, v in fixed.items()})
    sizes = tuple(M if n in per_contact else 1 for n in params)
    log = tuple(bool(np.all(np.asarray(getattr(law, n), float) > 0)) for n in params)
    template = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float64), law)
    return ParameterSpec(params, sizes, log, template, d, False)
