"""What every figure of :mod:`jaxgran.plot` shares: unit labels (:class:`Units`), the
drawing helpers (disks, frames, nice reference lengths) and saving (:func:`save_figure`,
PNG, PDF or SVG, atomic; :func:`close_figures`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Mapping
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.collections import EllipseCollection

from .errors import FormatError
from .io.atomic import atomic_path

__all__ = ["FIGURE_FORMATS", "Units", "close_figures", "figure_path", "save_figure"]

FIGURE_FORMATS = ("png", "pdf", "svg")


@dataclasses.dataclass(frozen=True)
class Units:
    """Unit names for the labels: ``length``, ``force`` and ``moment`` (default the paper's
    in, lb, lb-in). Derived: stiffness ``force/length``, rotation stiffness
    ``moment/rad``, stress (force per length in 2D, per area in 3D)."""

    length: str = "in"
    force: str = "lb"
    moment: str = "lb-in"

    @classmethod
    def parse(cls, spec: Units | str | Mapping | None) -> Units:
        """A :class:`Units` from None (the paper's), a Units, a mapping or ``"L,F[,M]"``."""
        if spec is None:
            return cls()
        if isinstance(spec, Units):
            return spec
        if isinstance(spec, Mapping):
            return cls(**spec)
        parts = [p.strip() for p in str(spec).split(",")]
        if len(parts) not in (2, 3) or not all(parts):
            raise FormatError(
                f"units must be 'LENGTH,FORCE' or 'LENGTH,FORCE,MOMENT' (e.g. 'in,lb' or "
                f"'mm,N,N-mm'), got {spec!r}"
            )
        if len(parts) == 2:
            parts.append(f"{parts[1]}-{parts[0]}")
        return cls(*parts)

    @property
    def stiffness(self) -> str:
        return f"{self.force}/{self.length}"

    @property
    def rotation_stiffness(self) -> str:
        return f"{self.moment}/rad"

    def stress(self, dim: int = 2) -> str:
        """Stress (and moduli): force per length in 2D (per unit thickness), per area in 3D."""
        return f"{self.force}/{self.length}" if dim == 2 else f"{self.force}/{self.length}²"


def _units(units) -> Units:
    return Units.parse(units)


def _ax(ax, **kw):
    if ax is None:
        fig, ax = plt.subplots(**kw)
        return fig, ax
    return ax.figure, ax


def _disks(ax, pos, radii, facecolors="none", edgecolor="0.4", lw=0.6, **kw):
    coll = EllipseCollection(
        2 * radii,
        2 * radii,
        np.zeros_like(radii),
        units="xy",
        offsets=pos,
        offset_transform=ax.transData,
        facecolors=facecolors,
        edgecolors=edgecolor,
        linewidths=lw,
        **kw,
    )
    ax.add_collection(coll)
    return coll


def _limits(pos, radii, tips=None, margin: float = 0.25):
    """(xlim, ylim) holding every disk and every arrow tip, with a margin of a quarter of
    the largest radius."""
    r = float(np.max(radii)) if len(radii) else 1.0
    lo = (pos - radii[:, None]).min(axis=0)
    hi = (pos + radii[:, None]).max(axis=0)
    if tips is not None:
        lo = np.minimum(lo, tips.min(axis=0))
        hi = np.maximum(hi, tips.max(axis=0))
    pad = margin * r
    return (lo[0] - pad, hi[0] + pad), (lo[1] - pad, hi[1] + pad)


def _frame(ax, pos, radii, units: Units, tips=None, names=("x", "y")):
    xl, yl = _limits(pos, radii, tips)
    ax.set_xlim(*xl)
    ax.set_ylim(*yl)
    ax.set_aspect("equal")
    ax.set_xlabel(f"{names[0]} ({units.length})")
    ax.set_ylabel(f"{names[1]} ({units.length})")


def _nice(x: float) -> float:
    """The 1-2-5 number nearest below ``x`` (> 0)."""
    if not np.isfinite(x) or x <= 0:
        return 1.0
    e = math.floor(math.log10(x))
    for m in (5, 2, 1):
        if m * 10.0**e <= x:
            return m * 10.0**e
    return 10.0**e  # pragma: no cover


def _fmt_value(x: float) -> str:
    """``2e-4`` as ``2×10⁻⁴`` (mathtext), plain for 0.01 <= x < 1e4."""
    if 0.01 <= abs(x) < 1e4:
        return f"{x:g}"
    m, e = f"{x:.0e}".split("e")
    return rf"${m}\times10^{{{int(e)}}}$"


# --------------------------------------------------------------------------- saving


def figure_path(folder, stem: str, fmt: str = "png") -> Path:
    """``folder / stem.fmt`` after checking ``fmt`` is one of :data:`FIGURE_FORMATS`."""
    fmt = _check_format(fmt)
    return Path(folder) / f"{stem}.{fmt}"


def _check_format(fmt: str) -> str:
    fmt = str(fmt).lower().lstrip(".")
    if fmt not in FIGURE_FORMATS:
        raise FormatError(f"figure format must be one of {', '.join(FIGURE_FORMATS)}, not {fmt!r}")
    return fmt


def save_figure(
    fig, path, *, overwrite: bool = False, dpi: int = 150, format: str | None = None
) -> Path:
    """Save ``fig`` atomically (temporary file, then rename; :mod:`jaxgran.io.atomic`) and
    close it. ``format``: ``png``, ``pdf`` or ``svg`` (default: from the suffix of
    ``path``, PNG without one); a path whose suffix differs gets the format's suffix.
    ``dpi``: resolution of PNGs (and of the raster parts of PDF/SVG). The figure is
    closed, also on an error. Returns the path written."""
    try:  # the figure is closed whatever happens
        path = Path(path)
        if format is None:
            format = path.suffix.lstrip(".") or "png"
        fmt = _check_format(format)
        if path.suffix.lower() != f".{fmt}":
            path = path.with_suffix(f".{fmt}")
        if not (isinstance(dpi, int | float) and 10 <= dpi <= 2400):
            raise FormatError(f"dpi must be a number between 10 and 2400, got {dpi!r}")
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_path(path, overwrite) as tmp:
            fig.savefig(tmp, dpi=dpi, bbox_inches="tight", format=fmt)
    finally:
        plt.close(fig)
    return path


def close_figures(figs: Iterable) -> None:
    """Close figures (release pyplot's hold on them), e.g. those a failed write left unsaved."""
    for fig in figs:
        plt.close(fig)
