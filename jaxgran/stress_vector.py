"""The stress vector's layout, written once: labels, Table 1's rows, paper <-> conjugate.

The energy-conjugate stress vector ``{sigma} = (1/V) dW/d{eps}`` (n = 12 in 2D, 36 in 3D)
has one entry per entry of the strain vector (:func:`jaxgran.conventions.strain_labels`);
:func:`jaxgran.conventions.stress_labels` names the paper's stress measure beside each. The
entry-by-entry rule (see :mod:`jaxgran.conventions`)::

    conj(eps_ij)  = sigma_ji
    conj(eps_ijk) = T_jki        (j != k)      and   T_jji / 2   (j == k)
    conj(kappa_ij) = M_ji

This module turns that rule into index maps once and uses them for both directions, in
numpy or in JAX (the array type of the input decides; both give bit-identical numbers):
:func:`to_conjugate` and :func:`from_conjugate`, on plain ``(sigma, T, M)`` arrays (shapes
``(d, d)``, ``(d, d, d)``, ``(d, r)``; in 2D ``M[:, 0]`` is ``M_iz``).
:func:`jaxgran.stress.paper_to_conjugate` / :func:`~jaxgran.stress.conjugate_to_paper`
wrap them for :class:`~jaxgran.stress.StressMeasures`.

It also holds the parsing of a stress label (``'sigma_xy'``, ``'T_xyx'``, ``'M_xz'``) and
:data:`PAPER_TABLE1_ROWS`, the order in which the paper prints Table 1.

Why a module of its own rather than a section of :mod:`jaxgran.conventions`: conventions
states the orders (pure definitions, no machinery); this is the one piece of machinery that
reads them, used by :mod:`jaxgran.stress`, :mod:`jaxgran.loads` and
:mod:`jaxgran.measurements` (the last without importing JAX's packing code).
"""

from __future__ import annotations

import functools

import jax.numpy as jnp
import numpy as np

from .conventions import AXES, array_module, rotation_dim, stress_labels
from .errors import LoadError

__all__ = [
    "PAPER_TABLE1_ROWS",
    "conjugate_factors",
    "conjugate_map",
    "from_conjugate",
    "parse_stress_label",
    "stress_label_index",
    "to_conjugate",
]

PAPER_TABLE1_ROWS = (
    "sigma_xx", "sigma_yx", "sigma_xy", "sigma_yy", "M_xz", "M_yz",
    "T_xxx", "T_xyx", "T_yyx", "T_xxy", "T_xyy", "T_yyy",
)  # fmt: skip
"""The row order of the paper's Table 1 as printed (and of the transcribed JSON's ``rows``);
the same 12 labels as ``stress_labels(2)`` but with ``M_xz, M_yz`` before the six ``T``."""


# --------------------------------------------------------------------------- labels


def parse_stress_label(lab: str, d: int) -> tuple[str, tuple[int, ...]]:
    """``(measure, indices)`` of a paper stress label: ``'sigma_yx'`` -> ``('sigma', (1, 0))``,
    ``'T_xyx'`` -> ``('T', (0, 1, 0))``, 2D ``'M_xz'`` -> ``('M', (0, 0))`` (the column of
    ``M_iz``), 3D ``'M_xz'`` -> ``('M', (0, 2))``. :class:`LoadError` for anything else."""
    try:
        name, idx = lab.split("_")
        ii = tuple(AXES.index(ch) for ch in idx)
    except ValueError:
        raise LoadError(
            f"cannot read the stress label {lab!r} (e.g. 'sigma_xy', 'T_xyx', 'M_xz')"
        ) from None
    want = {"sigma": 2, "T": 3, "M": 2}.get(name)
    if want is None or len(ii) != want or any(i >= d for i in ii[: want - (name == "M")]):
        raise LoadError(f"{lab!r} is not a {d}D stress label (e.g. 'sigma_xy', 'T_xyx', 'M_xz')")
    if name == "M":
        if d == 2 and ii[1] != 2:
            raise LoadError(f"{lab!r}: in 2D the polar stress is M_iz (e.g. 'M_xz')")
        ii = (ii[0], 0 if d == 2 else ii[1])
    return name, ii


@functools.cache
def _label_positions(d: int) -> dict[str, int]:
    """Every accepted spelling of a stress label -> its position in ``stress_labels(d)``
    (``T_ijk`` is also found as ``T_jik``: the same component)."""
    out = {}
    for pos, lab in enumerate(stress_labels(d)):
        out[lab] = pos
        name, _, idx = lab.partition("_")
        if name == "T":
            out.setdefault(f"T_{idx[1]}{idx[0]}{idx[2]}", pos)
    return out


def stress_label_index(label: str, d: int) -> int | None:
    """Position of a paper stress label in ``stress_labels(d)`` (``T_ijk`` also matches
    ``T_jik``); None for a label that is not one."""
    return _label_positions(d).get(label)


# --------------------------------------------------------------------------- index maps


@functools.cache
def conjugate_map(d: int) -> tuple[tuple[str, str, tuple[int, ...], float], ...]:
    """For each entry of the conjugate vector: ``(label, measure, paper indices, factor)``
    with ``conj = factor * paper`` (``factor`` 0.5 on ``T_jji``, else 1)."""
    out = []
    for lab in stress_labels(d):
        name, ii = parse_stress_label(lab, d)
        out.append((lab, name, ii, 0.5 if name == "T" and ii[0] == ii[1] else 1.0))
    return tuple(out)


def conjugate_factors(d: int) -> np.ndarray:
    """(n,) ``conj = factor * paper value`` entry by entry in ``stress_labels(d)`` order."""
    return np.array([f for *_, f in conjugate_map(d)])


@functools.cache
def _flat_maps(d: int):
    """Positions in ``concat(sigma.ravel(), T.ravel(), M.ravel())`` of each conjugate entry,
    their factors, and for the inverse every position each entry fills (T both i, j orders)."""
    r = rotation_dim(d)
    off = {"sigma": 0, "T": d * d, "M": d * d + d**3}
    shape = {"sigma": (d, d), "T": (d, d, d), "M": (d, r)}
    src, fac, dst_rows, dst_cols = [], [], [], []
    for n_, (_, kind, idx, f) in enumerate(conjugate_map(d)):
        src.append(off[kind] + int(np.ravel_multi_index(idx, shape[kind])))
        fac.append(f)
        targets = [idx] if kind != "T" else [idx, (idx[1], idx[0], idx[2])]
        for t in dict.fromkeys(targets):
            dst_rows.append(off[kind] + int(np.ravel_multi_index(t, shape[kind])))
            dst_cols.append(n_)
    size = d * d + d**3 + d * r
    return np.array(src), np.array(fac), np.array(dst_rows), np.array(dst_cols), size


# --------------------------------------------------------------------------- conversion


def to_conjugate(sigma, T, M):
    """The conjugate stress vector (n,) from the paper's ``sigma`` (d, d), ``T`` (d, d, d)
    and ``M`` (d, r). numpy in, numpy out; a JAX array in (or a tracer), JAX out."""
    d = int(np.shape(sigma)[0])
    r = rotation_dim(d)
    shapes = (np.shape(sigma), np.shape(T), np.shape(M))
    if shapes != ((d, d), (d, d, d), (d, r)):
        raise ValueError(
            f"sigma, T, M of shapes {shapes}; in {d}D they are {(d, d)}, {(d, d, d)}, {(d, r)}"
        )
    src, fac, _, _, _ = _flat_maps(d)
    xp = array_module(sigma, T, M)
    flat = xp.concatenate([xp.ravel(sigma), xp.ravel(T), xp.ravel(M)])
    return flat[src] * fac


def from_conjugate(vec, d: int):
    """Inverse of :func:`to_conjugate`: ``(sigma, T, M)`` from the conjugate vector (n,);
    ``T`` is symmetric in its first two indices. numpy in, numpy out; JAX in, JAX out."""
    r = rotation_dim(d)
    _, fac, rows, cols, size = _flat_maps(d)
    if array_module(vec) is jnp:
        vals = vec / fac
        flat = jnp.zeros(size, dtype=vals.dtype).at[rows].set(vals[cols])
    else:
        vals = np.asarray(vec, dtype=np.float64) / fac
        flat = np.zeros(size)
        flat[rows] = vals[cols]
    sigma = flat[: d * d].reshape(d, d)
    T = flat[d * d : d * d + d**3].reshape(d, d, d)
    M = flat[d * d + d**3 :].reshape(d, r)
    return sigma, T, M
