"""Figures of a load path (:class:`jaxgran.incremental.PathResult`): stress, volumetric strain,
sliding/open fractions and coordination, fabric, the energy balance, stability.

Each function returns a matplotlib figure (save it with :func:`jaxgran.plot.save_figure`);
:func:`plot_path` draws all panels in one. Axes carry their units (:class:`jaxgran.plot.Units`,
default the paper's in, lb, lb-in); stresses are tension positive, so a compressive stress is
plotted as ``-sigma``. The abscissa is the step (increment) number, or a strain component
with ``x="E_11"``-style names (periodic cells).
"""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

from .errors import OptionError
from .plot import Units

__all__ = ["path_abscissa", "plot_path"]


def path_abscissa(result, x: str = "step"):
    """(values, label) of the abscissa: ``"step"`` or ``"E_ij"`` (periodic cells)."""
    if x == "step":
        return np.arange(result.steps), "step (increment)"
    if x.startswith("E_") and len(x) == 4 and result.E is not None:
        i, j = int(x[2]), int(x[3])
        if i < result.dim and j < result.dim:
            return result.E[:, i, j], f"strain E_{i}{j} = du_{i}/dX_{j} (-)"
    raise OptionError(f"x must be 'step' or 'E_ij' with i, j < {result.dim} (periodic), got {x!r}")


def plot_path(result, *, x: str = "step", units=None, title: str = ""):
    """Six panels: stresses, volumetric strain, fractions and coordination, fabric, the
    energy balance, and the stability measures."""
    u = Units.parse(units)
    xs, xlabel = path_abscissa(result, x)
    d = result.dim
    fig, axes = plt.subplots(2, 3, figsize=(14, 7.5))
    ax = axes[0, 0]
    for i in range(d):
        for j in range(i, d):
            ax.plot(xs, -result.sigma[:, i, j], marker=".", label=f"-sigma_{i}{j}")
    ax.set(xlabel=xlabel, ylabel=f"stress -sigma ({u.stress(d)})", title="stress (compression +)")
    ax.legend(fontsize=8)
    ax = axes[0, 1]
    ax.plot(xs, result.volumetric_strain, marker=".", color="C3")
    ax.set(xlabel=xlabel, ylabel="volumetric strain tr E (-)", title="volumetric strain")
    ax = axes[0, 2]
    ax.plot(xs, result.sliding_fraction, marker=".", label="sliding / closed")
    ax.plot(xs, result.open_fraction, marker=".", label="open / all")
    ax.set(xlabel=xlabel, ylabel="fraction of contacts (-)", title="contact states")
    tw = ax.twinx()
    tw.plot(xs, result.coordination, color="k", ls="--", label="coordination")
    tw.set_ylabel("coordination 2 M_closed / N (-)")
    ax.legend(fontsize=8, loc="upper left")
    ax = axes[1, 0]
    for i in range(d):
        ax.plot(xs, result.fabric[:, i, i], marker=".", label=f"phi_{i}{i}")
    ax.set(xlabel=xlabel, ylabel="fabric <n_i n_j> of closed contacts (-)", title="fabric")
    ax.legend(fontsize=8)
    ax = axes[1, 1]
    e = f"energy ({u.force}·{u.length}{'' if d == 3 else ' per thickness'})"
    ax.plot(xs, result.external_work, label="external work")
    ax.plot(xs, result.stored_energy, label="stored")
    ax.plot(xs, result.dissipation, label="frictional dissipation")
    ax.plot(xs, result.stored_energy + result.dissipation + result.transition, "k:",
            label="stored + dissipated + kink")  # fmt: skip
    ax.set(xlabel=xlabel, ylabel=e, title="energy balance")
    ax.legend(fontsize=8)
    ax = axes[1, 2]
    ax.plot(xs, result.min_eig, marker=".", label="min eig sym(tangent)")
    ax.axhline(0.0, color="0.5", lw=0.8)
    ax.set(xlabel=xlabel, ylabel=f"smallest eigenvalue ({u.stress(d)})", title="stability")
    tw = ax.twinx()
    tw.plot(xs, result.second_order_work, color="C1", ls="--", label="second-order work")
    tw.set_ylabel(f"second-order work d2W ({u.force}·{u.length})")
    k = result.first_unstable
    if k is not None:
        ax.axvline(xs[k], color="r", ls=":", label=f"first non-positive: step {k}")
    ax.legend(fontsize=8, loc="lower left")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return fig
