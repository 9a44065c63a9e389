"""The paper's figures and the plots the notebooks and the CLI need (matplotlib).

Each function draws on a given ``ax``/``fig`` (or makes a new figure) and returns the
:class:`matplotlib.figure.Figure`, so notebooks show it and the CLI saves it with
:func:`save_figure` (PNG, PDF or SVG, atomic; never overwrites without ``overwrite=True``).

Every axis carries its quantity and unit. Units are labels only (jaxgran computes in the
user's units): ``units=`` takes a :class:`Units`, a string ``"LENGTH,FORCE[,MOMENT]"``
(e.g. ``"mm,N"``) or None for the paper's in, lb, lb-in.

* :func:`plot_packing` — Figure 2 (2D); 3D packings as slices (:func:`plot_packing_slices`);
* :func:`plot_normal_rose` — Figure 3 (2D rose); 3D an equal-area (Lambert/Schmidt)
  projection of the upper hemisphere (:func:`plot_normal_hemisphere`);
* :func:`plot_displacement_fields` — Figures 5-6 with a reference arrow;
* :func:`plot_rotation_fields` — Figure 7;
* :func:`plot_sweep` — moduli over a grid of spring constants (``jaxgran sweep``).

The figures are in :mod:`jaxgran.plot_figures` and :mod:`jaxgran.plot_sweeps`, what they
share (units, drawing helpers, saving) in :mod:`jaxgran.plot_base`; every name stays
importable from here.
"""

from __future__ import annotations

from .plot_base import FIGURE_FORMATS, Units, close_figures, figure_path, save_figure
from .plot_figures import (
    plot_displacement_fields,
    plot_normal_hemisphere,
    plot_normal_rose,
    plot_packing,
    plot_packing_slices,
    plot_rotation_fields,
)
from .plot_sweeps import plot_sweep

__all__ = [
    "FIGURE_FORMATS",
    "Units",
    "close_figures",
    "figure_path",
    "plot_displacement_fields",
    "plot_normal_hemisphere",
    "plot_normal_rose",
    "plot_packing",
    "plot_packing_slices",
    "plot_rotation_fields",
    "plot_sweep",
    "save_figure",
]
