"""Moduli over a grid of spring constants (``jaxgran sweep``): :func:`plot_sweep`."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping

import matplotlib.pyplot as plt
import numpy as np

from .plot_base import Units, _units

__all__ = ["plot_sweep"]


_AXIS_LABELS = {
    "kn": ("$k_n$", "stiffness"),
    "ks": ("$k_s$", "stiffness"),
    "kt": ("$k_t$", "stiffness"),
    "ks_over_kn": ("$k_s / k_n$", None),
    "G": ("$G$", "rotation_stiffness"),
    "Gn": ("$G_n$", "rotation_stiffness"),
    "Gs": ("$G_s$", "rotation_stiffness"),
    "Gt": ("$G_t$", "rotation_stiffness"),
}

_STYLES = [("o", "-"), ("s", "--"), ("^", ":"), ("D", "-."), ("v", (0, (5, 1))), ("P", "-")]


def _axis_label(name: str, u: Units, with_unit: bool = True) -> str:
    sym, kind = _AXIS_LABELS.get(name, (name.replace("_", " "), None))
    if kind is None or not with_unit:
        return sym
    return f"{sym} ({getattr(u, kind)})"


def _ylim_with_margin(ax, values, min_rel_span: float = 0.05, min_abs_span: float = 0.0):
    """Limits holding ``values`` with a 10 % margin, never narrower than ``min_rel_span`` of
    their largest magnitude (or ``min_abs_span``): a 0.4 % spread must not fill the axis."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return
    lo, hi = float(v.min()), float(v.max())
    span = max(hi - lo, min_rel_span * float(np.abs(v).max()), min_abs_span, 1e-300)
    mid = 0.5 * (lo + hi)
    half = 0.5 * span * 1.2
    ax.set_ylim(mid - half, mid + half)


@dataclasses.dataclass(frozen=True)
class _Lines:
    """The lines of :func:`plot_sweep`: grid shape, the selection of the first two axes,
    x (points, lines) and its axis's name, the line axis's name and values, colours, units."""

    shape: tuple
    sel: tuple
    x: np.ndarray
    x_name: str
    line_name: str | None
    line_vals: object
    colors: list
    u: Units


def _sweep_column(top, bot, q: str, moduli: Mapping, lines: _Lines, dim: int) -> None:
    """One modulus ``q`` (bulk or shear): values on ``top``, change vs. the first line (%)
    on ``bot``; the A block with solid marks, the relaxed one with open marks."""
    shape, sel, x, x_name = lines.shape, lines.sel, lines.x, lines.x_name
    line_name = lines.line_name
    line_vals, colors, u = lines.line_vals, lines.colors, lines.u
    n_lines = x.shape[1]
    allv, allrel = [], []
    for prefix, filled in (("", True), ("relaxed_", False)):
        y = np.asarray(moduli[prefix + q]).reshape(shape)[sel]
        if y.ndim == 1:
            y = y[:, None]
        base = y[:, :1]
        rel = 100.0 * (y - base) / np.where(np.abs(base) > 0, np.abs(base), 1.0)
        for j in range(n_lines):
            mk, ls = _STYLES[j % len(_STYLES)]
            name = "A block" if not prefix else "relaxed"
            lab = name
            if line_name is not None:
                lab = f"{name}, {_axis_label(line_name, u, False)} = {line_vals[j]:g}"
            kw = dict(
                color=colors[j],
                marker=mk,
                ls=ls,
                ms=5 + 1.5 * (n_lines - 1 - j),  # earlier lines larger: overlaps show
                mfc=colors[j] if filled else "none",
                lw=1.2,
                alpha=0.9,
                label=lab,
            )
            top.plot(x[:, j], y[:, j], **kw)
            bot.plot(x[:, j], rel[:, j], **kw)
        allv.append(y)
        allrel.append(rel)
    stress = u.stress(dim)
    top.set_ylabel(f"{q} modulus ({stress})")
    bot.set_ylabel(
        f"{q} modulus change vs. {_axis_label(line_name, u, False)} = {line_vals[0]:g} (%)"
        if line_name
        else f"{q} modulus change (%)"
    )
    _ylim_with_margin(top, np.concatenate([a.ravel() for a in allv]), 0.05)
    rel_all = np.concatenate([a.ravel() for a in allrel])
    _ylim_with_margin(bot, rel_all, 0, 1e-3)  # round-off (1e-12 %) stays a flat line
    if line_name is not None:
        bot.text(
            0.02,
            0.95,
            f"largest change {np.nanmax(np.abs(rel_all)):.2g} %",
            transform=bot.transAxes,
            va="top",
            fontsize=8,
            bbox={"facecolor": "white", "edgecolor": "0.7", "alpha": 0.9},
        )
    bot.set_xlabel(_axis_label(x_name, u))
    for a in (top, bot):
        a.grid(alpha=0.3)


def plot_sweep(grid, moduli: Mapping, *, dim: int = 2, title: str = "", units=None, fig=None):
    """Moduli over a grid of spring constants (``jaxgran sweep``).

    ``grid``: a :class:`jaxgran.sweep.LawGrid` (its first axis is the x axis, its second
    one line each; further axes are shown at their first value). ``moduli``: the dict of
    :func:`jaxgran.sweep.sweep_moduli` (``bulk``, ``shear``, ``relaxed_bulk``,
    ``relaxed_shear``, (B,) each).

    Top row: the bulk and shear moduli (A block, solid marks; relaxed, open marks) with
    units, on a range at least 5 % of the value wide (a 0.4 % spread does not fill the
    axis). Bottom row: the change of each curve relative to the first line's value at the
    same x, in percent, so that lines which nearly coincide on the top row are told apart
    (the largest change is written in the panel). Every line has its own colour, marker
    and line style."""
    u = _units(units)
    axes_names = list(grid.axes)
    shape = tuple(grid.shape)
    x_name = axes_names[0] if axes_names else "ks_over_kn"
    line_name = axes_names[1] if len(axes_names) > 1 else None
    rest = tuple(0 for _ in shape[2:])
    sel = (slice(None),) + ((slice(None),) if len(shape) > 1 else ()) + rest
    x = np.asarray(grid.points[x_name]).reshape(shape)[sel]
    if x.ndim == 1:
        x = x[:, None]
    n_lines = x.shape[1]
    line_vals = np.asarray(grid.axes[line_name]) if line_name else [None]
    if fig is None:
        fig = plt.figure(figsize=(11, 7), layout="constrained")
    axs = fig.subplots(2, 2, sharex=True)
    cmap = plt.get_cmap("viridis")
    colors = [cmap(0.85 * j / max(n_lines - 1, 1)) for j in range(n_lines)]
    lines = _Lines(shape, sel, x, x_name, line_name, line_vals, colors, u)
    for col, q in enumerate(("bulk", "shear")):
        _sweep_column(axs[0, col], axs[1, col], q, moduli, lines, dim)
    handles, labels = axs[0, 1].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside right upper", fontsize=7)
    extra = ""
    if len(shape) > 2:
        extra = " (" + ", ".join(f"{n} = {grid.axes[n][0]:g}" for n in axes_names[2:]) + ")"
    fig.suptitle((title or "moduli over the sweep") + extra)
    return fig
