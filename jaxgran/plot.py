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
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.collections import EllipseCollection, LineCollection
from matplotlib.lines import Line2D

from .errors import FormatError
from .io.atomic import atomic_path
from .packing import Packing

__all__ = [
    "FIGURE_FORMATS",
    "Units",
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


# --------------------------------------------------------------------------- Figure 2


def plot_packing(packing: Packing, ax=None, *, contact_forces=None, title=None, units=None):
    """Figure 2: the disks and their contact network. 3D packings: slices
    (:func:`plot_packing_slices`; ``ax`` is then ignored).

    contact_forces: optional (M, d); line widths then scale with ``|f . n|``, tension red and
    compression blue (the legend gives the largest force)."""
    u = _units(units)
    if packing.dim == 3:
        return plot_packing_slices(packing, contact_forces=contact_forces, title=title, units=u)
    fig, ax = _ax(ax, figsize=(6, 6.5))
    pos = np.asarray(packing.positions)[:, :2]
    r = np.asarray(packing.radii)
    _disks(ax, pos, r)
    _network(ax, packing, pos, np.arange(packing.num_contacts), contact_forces, u)
    _frame(ax, pos, r, u)
    ax.set_title(
        title
        or f"{packing.num_particles} particles, {packing.num_contacts} contacts, "
        f"z = {packing.coordination_number():.2f}"
    )
    return fig


def _network(ax, packing, pos2, which, contact_forces, u: Units):
    c = np.asarray(packing.contacts)[which]
    if len(c) == 0:
        return
    segs = np.stack([pos2[c[:, 0]], pos2[c[:, 1]]], axis=1)
    if contact_forces is None:
        ax.add_collection(LineCollection(segs, colors="k", linewidths=0.8))
        return
    f_all = np.asarray(contact_forces)
    fn_all = np.einsum("ci,ci->c", f_all, np.asarray(packing.normals))
    fmax = max(float(np.abs(fn_all).max()), 1e-300)
    fn = fn_all[which]
    w = 0.3 + 3.0 * np.abs(fn) / fmax
    colors = np.where(fn > 0, "tab:red", "tab:blue")
    ax.add_collection(LineCollection(segs, colors=colors, linewidths=w))
    ax.legend(
        handles=[
            Line2D([], [], color="tab:red", lw=3.3, label="tension"),
            Line2D([], [], color="tab:blue", lw=3.3, label="compression"),
        ],
        title=f"normal force, widest = {fmax:.3g} {u.force}",
        loc="upper right",
        fontsize=7,
        title_fontsize=7,
        framealpha=0.85,
    )


def plot_packing_slices(
    packing: Packing,
    *,
    n_slices: int = 4,
    axis: int = 2,
    contact_forces=None,
    title=None,
    units=None,
    fig=None,
):
    """A 3D packing as ``n_slices`` slabs normal to ``axis`` (default z), side by side:
    each panel draws the spheres whose centres lie in the slab (as circles of their
    radius) and the contacts whose two spheres both do."""
    u = _units(units)
    pos = np.asarray(packing.positions)
    r = np.asarray(packing.radii)
    names = "xyz"
    inplane = [i for i in range(3) if i != axis]
    h = pos[:, axis]
    edges = np.linspace(h.min(), h.max(), n_slices + 1)
    edges[-1] = np.nextafter(edges[-1], np.inf)
    slab = np.clip(np.searchsorted(edges, h, side="right") - 1, 0, n_slices - 1)
    ncol = min(n_slices, 4)
    nrow = math.ceil(n_slices / ncol)
    if fig is None:
        fig = plt.figure(figsize=(3.6 * ncol, 3.9 * nrow + 0.5), layout="constrained")
    axes = np.atleast_1d(fig.subplots(nrow, ncol, sharex=True, sharey=True)).reshape(-1)
    p2 = pos[:, inplane]
    xl, yl = _limits(p2, r)
    con = np.asarray(packing.contacts)
    for s, ax in enumerate(axes):
        if s >= n_slices:
            ax.set_visible(False)
            continue
        inside = slab == s
        _disks(ax, p2[inside], r[inside])
        which = np.flatnonzero(inside[con[:, 0]] & inside[con[:, 1]]) if len(con) else []
        _network(ax, packing, p2, np.asarray(which, dtype=int), contact_forces, u)
        ax.set_xlim(*xl)
        ax.set_ylim(*yl)
        ax.set_aspect("equal")
        ax.set_xlabel(f"{names[inplane[0]]} ({u.length})")
        ax.set_ylabel(f"{names[inplane[1]]} ({u.length})")
        ax.set_title(
            f"{edges[s]:.3g} ≤ {names[axis]} < {edges[s + 1]:.3g} {u.length}: "
            f"{int(inside.sum())} spheres",
            fontsize=8,
        )
    fig.suptitle(
        title
        or f"{packing.num_particles} spheres, {packing.num_contacts} contacts, "
        f"z = {packing.coordination_number():.2f} (slices normal to {names[axis]})"
    )
    return fig


# --------------------------------------------------------------------------- Figure 3


def plot_normal_rose(packing: Packing, ax=None, *, bins: int = 18, title=None):
    """Figure 3: rose diagram of the contact-normal directions (2D; both senses drawn).

    Each bar is the fraction of contact-normal directions in its ``180/bins``-degree bin.
    The radial tick labels sit along the shortest bar so that no bar covers them. 3D
    packings: :func:`plot_normal_hemisphere` (``ax`` then ignored)."""
    if packing.dim == 3:
        return plot_normal_hemisphere(packing, title=title)
    if ax is None:
        fig = plt.figure(figsize=(5.5, 5.5))
        ax = fig.add_subplot(projection="polar")
    fig = ax.figure
    theta = np.asarray(packing.normal_angles())
    ang = np.concatenate([theta, theta + np.pi])
    counts, edges = np.histogram(ang, bins=2 * bins, range=(0, 2 * np.pi))
    frac = counts / max(len(ang), 1)
    ax.bar(edges[:-1], frac, width=np.diff(edges), align="edge", color="0.7", edgecolor="k", lw=0.5)
    top = float(frac.max()) if frac.max() > 0 else 1.0
    ax.set_ylim(0, top * 1.08)
    # the labels go along the bin whose neighbourhood is emptiest
    shortest = int(np.argmin(frac + np.roll(frac, 1) + np.roll(frac, -1)))
    ticks = [t for t in ax.get_yticks() if 0 < t <= top * 1.08]
    if not ticks:
        ticks = [top]
    ax.set_yticks(ticks)
    ax.set_yticklabels([f"{t:.3g}" for t in ticks], fontsize=7)
    ax.set_rlabel_position(np.degrees(0.5 * (edges[shortest] + edges[shortest + 1])))
    for lab in ax.get_yticklabels():
        lab.set_bbox({"facecolor": "white", "edgecolor": "none", "alpha": 0.8, "pad": 0.5})
    deg = 180 / bins
    ax.set_ylabel(f"fraction of contact normals per {deg:g}° bin", labelpad=28)
    ax.set_xlabel("contact-normal direction (° from x)")
    ax.set_title(title or f"contact normal distribution ({packing.num_contacts} contacts)", pad=14)
    return fig


def plot_normal_hemisphere(packing: Packing, *, bins: tuple[int, int] = (8, 24), title=None):
    """3D contact normals on an equal-area (Lambert azimuthal, Schmidt net) projection of
    the upper hemisphere (a normal and its opposite are one direction: ``n_z >= 0``).

    The hemisphere is cut in ``bins = (rings, sectors)`` cells of equal solid angle
    (equal steps of ``cos(polar angle)`` and of azimuth); the colour is the density of
    normals in multiples of the uniform density. A polar angle ``t`` from +z lies at
    radius ``sqrt(1 - cos t)`` (1 at the equator), so areas on the plot are solid angles."""
    ang = np.asarray(packing.normal_angles()).reshape(-1, 2)
    polar, azim = ang[:, 0], np.mod(ang[:, 1], 2 * np.pi)
    nr, na = bins
    cos_edges = np.linspace(1.0, 0.0, nr + 1)
    az_edges = np.linspace(0, 2 * np.pi, na + 1)
    H, _, _ = np.histogram2d(
        np.cos(polar), azim, bins=[cos_edges[::-1], az_edges]
    )  # rows: cos ascending
    H = H[::-1]  # rows from the pole (cos 1) to the equator (cos 0)
    cells = nr * na
    density = H / max(len(polar), 1) * cells  # multiples of uniform
    fig = plt.figure(figsize=(6, 5.2), layout="constrained")
    ax = fig.add_subplot(projection="polar")
    rad_edges = np.sqrt(1.0 - cos_edges)
    T, R = np.meshgrid(az_edges, rad_edges)
    mesh = ax.pcolormesh(T, R, density, cmap="viridis", vmin=0, shading="flat")
    ax.set_ylim(0, 1)
    ring_deg = (30, 60, 90)
    ax.set_yticks([math.sqrt(1 - math.cos(math.radians(t))) for t in ring_deg])
    ax.set_yticklabels([f"{t}°" for t in ring_deg], fontsize=7, color="w")
    ax.set_rlabel_position(100)
    ax.grid(color="w", alpha=0.5)
    ax.set_xlabel("azimuth of the contact normal (° from x)")
    ax.set_ylabel("polar angle from +z (equal-area radius)", labelpad=26)
    cb = fig.colorbar(mesh, ax=ax, shrink=0.85, pad=0.1)
    cb.set_label("contact-normal density (multiples of uniform)")
    ax.set_title(
        title
        or f"contact normals, {packing.num_contacts} contacts\n"
        "equal-area (Lambert/Schmidt) projection of the upper hemisphere",
        fontsize=9,
    )
    return fig


# --------------------------------------------------------------------------- Figures 5-7


def plot_displacement_fields(
    packing: Packing,
    u_discrete,
    u_continuum,
    *,
    title: str = "",
    scale: float | None = None,
    units=None,
    fig=None,
):
    """Figures 5-6: particle displacement fields, (A) discrete and (B) continuum, as arrows
    with one amplification shared by both panels and a reference arrow whose length is
    given in the displacement unit. The axes hold every disk and every arrow tip.
    u_*: (N, d) (3D: the x-y components are drawn)."""
    un = _units(units)
    if fig is None:
        fig = plt.figure(figsize=(11, 6), layout="constrained")
    axes = fig.subplots(1, 2, sharex=True, sharey=True)
    pos = np.asarray(packing.positions)[:, :2]
    r = np.asarray(packing.radii)
    ud, uc = np.asarray(u_discrete)[:, :2], np.asarray(u_continuum)[:, :2]
    umax = max(np.linalg.norm(ud, axis=1).max(), np.linalg.norm(uc, axis=1).max(), 1e-300)
    amp = scale or (3.0 * float(np.mean(r)) / umax)
    tips = np.concatenate([pos + amp * ud, pos + amp * uc])
    ref = _nice(0.8 * umax)
    for ax, u, lab in zip(
        axes, (ud, uc), ("(A) discrete method", "(B) continuum method"), strict=True
    ):
        _disks(ax, pos, r, edgecolor="0.8", lw=0.4)
        q = ax.quiver(
            pos[:, 0], pos[:, 1], u[:, 0] * amp, u[:, 1] * amp,
            angles="xy", scale_units="xy", scale=1.0, width=0.003, color="k",
        )  # fmt: skip
        _frame(ax, pos, r, un, tips=tips)
        ax.quiverkey(
            q,
            0.82,
            1.035,
            ref * amp,
            f"{_fmt_value(ref)} {un.length}",
            labelpos="E",
            coordinates="axes",
            fontproperties={"size": 8},
        )
        ax.set_title(lab, loc="left")
    fig.suptitle(
        f"{title + ': ' if title else ''}particle displacements (arrows × {amp:.3g}; "
        f"largest {umax:.3g} {un.length})"
    )
    return fig


def plot_rotation_fields(
    packing: Packing, w_discrete, w_continuum, *, title: str = "", units=None, fig=None
):
    """Figure 7: particle rotations, (A) discrete and (B) continuum, as disks colored by
    omega_z on one shared, symmetric color scale. w_*: (N,) or (N, 1) (3D: the last
    component, omega_z)."""
    un = _units(units)
    if fig is None:
        fig = plt.figure(figsize=(12, 5.5), layout="constrained")
    axes = fig.subplots(1, 2, sharex=True, sharey=True)
    pos = np.asarray(packing.positions)[:, :2]
    r = np.asarray(packing.radii)
    wd = np.asarray(w_discrete).reshape(len(r), -1)[:, -1]
    wc = np.asarray(w_continuum).reshape(len(r), -1)[:, -1]
    vmax = max(np.abs(wd).max(), np.abs(wc).max(), 1e-300)
    for ax, w, lab in zip(
        axes, (wd, wc), ("(A) discrete method", "(B) continuum method"), strict=True
    ):
        coll = _disks(ax, pos, r, facecolors=None, edgecolor="0.3", lw=0.3, cmap="RdBu_r")
        coll.set_array(w)
        coll.set_clim(-vmax, vmax)
        _frame(ax, pos, r, un)
        ax.set_title(lab, loc="left")
    cb = fig.colorbar(coll, ax=list(axes), shrink=0.8)
    cb.set_label(r"particle rotation $\omega_z$ (rad, counter-clockwise positive)")
    cb.formatter.set_powerlimits((-2, 3))
    cb.update_ticks()
    fig.suptitle(f"{title + ': ' if title else ''}particle rotations")
    return fig


# --------------------------------------------------------------------------- sweeps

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
    for col, q in enumerate(("bulk", "shear")):
        top, bot = axs[0, col], axs[1, col]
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
    handles, labels = axs[0, 1].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside right upper", fontsize=7)
    extra = ""
    if len(shape) > 2:
        extra = " (" + ", ".join(f"{n} = {grid.axes[n][0]:g}" for n in axes_names[2:]) + ")"
    fig.suptitle((title or "moduli over the sweep") + extra)
    return fig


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
