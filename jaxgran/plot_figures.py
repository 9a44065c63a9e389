"""The paper's figures (Chang & Liao 1990): the packing (Figure 2; 3D as slices), the
contact normals (Figure 3; 3D an equal-area hemisphere), the displacement fields (Figures
5-6) and the rotation field (Figure 7), each drawn on a given ``ax``/``fig`` or a new
figure, which is returned.
"""

from __future__ import annotations

import math

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.collections import LineCollection
from matplotlib.lines import Line2D

from .packing import Packing
from .plot_base import Units, _ax, _disks, _fmt_value, _frame, _limits, _nice, _units

__all__ = [
    "plot_displacement_fields",
    "plot_normal_hemisphere",
    "plot_normal_rose",
    "plot_packing",
    "plot_packing_slices",
    "plot_rotation_fields",
]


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
