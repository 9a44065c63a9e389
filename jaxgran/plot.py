"""The paper's figures and the plots the notebooks need (matplotlib).

Each function draws on a given ``ax`` (or makes a new figure) and returns the figure, so
notebooks show it and the CLI saves it with :func:`save_figure` (atomic; never overwrites
without ``overwrite=True``).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.collections import EllipseCollection, LineCollection

from .errors import OutputExistsError
from .packing import Packing

__all__ = [
    "plot_displacement_fields",
    "plot_normal_rose",
    "plot_packing",
    "plot_rotation_fields",
    "save_figure",
]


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


def _frame(ax, pos, radii):
    pad = float(np.max(radii)) * 1.5
    ax.set_xlim(pos[:, 0].min() - pad, pos[:, 0].max() + pad)
    ax.set_ylim(pos[:, 1].min() - pad, pos[:, 1].max() + pad)
    ax.set_aspect("equal")


def plot_packing(packing: Packing, ax=None, *, contact_forces=None, title=None):
    """Figure 2: the disks and their contact network (2D; 3D shows the x-y projection).

    contact_forces: optional (M, d); line widths then scale with |f . n|, tension red and
    compression blue."""
    fig, ax = _ax(ax, figsize=(6, 6.5))
    pos = np.asarray(packing.positions)[:, :2]
    r = np.asarray(packing.radii)
    _disks(ax, pos, r)
    c = np.asarray(packing.contacts)
    segs = np.stack([pos[c[:, 0]], pos[c[:, 1]]], axis=1)
    if contact_forces is None:
        lines = LineCollection(segs, colors="k", linewidths=0.8)
    else:
        fn = np.einsum("ci,ci->c", np.asarray(contact_forces), np.asarray(packing.normals))
        w = 0.3 + 3.0 * np.abs(fn) / max(np.abs(fn).max(), 1e-300)
        lines = LineCollection(segs, colors=np.where(fn > 0, "tab:red", "tab:blue"), linewidths=w)
    ax.add_collection(lines)
    _frame(ax, pos, r)
    ax.set_title(
        title
        or f"{packing.num_particles} particles, {packing.num_contacts} contacts, "
        f"z = {packing.coordination_number():.2f}"
    )
    ax.set_xlabel("x")
    ax.set_ylabel("y")
    return fig


def plot_normal_rose(packing: Packing, ax=None, *, bins: int = 18, title=None):
    """Figure 3: rose diagram of the contact-normal directions (2D, both senses drawn)."""
    if ax is None:
        fig = plt.figure(figsize=(5, 5))
        ax = fig.add_subplot(projection="polar")
    fig = ax.figure
    theta = np.asarray(packing.normal_angles()) if packing.dim == 2 else None
    if theta is None:
        n = np.asarray(packing.normals)
        theta = np.mod(np.arctan2(n[:, 1], n[:, 0]), np.pi)
    ang = np.concatenate([theta, theta + np.pi])
    counts, edges = np.histogram(ang, bins=2 * bins, range=(0, 2 * np.pi))
    frac = counts / max(len(ang), 1)
    ax.bar(edges[:-1], frac, width=np.diff(edges), align="edge", color="tab:gray", edgecolor="k")
    ax.set_title(title or "contact normal distribution")
    return fig


def plot_displacement_fields(
    packing: Packing,
    u_discrete,
    u_continuum,
    *,
    title: str = "",
    scale: float | None = None,
    fig=None,
):
    """Figures 5-6: particle displacement fields, (A) discrete and (B) continuum, as arrows
    with one amplification shared by both panels. u_*: (N, d)."""
    if fig is None:
        fig = plt.figure(figsize=(11, 5.5))
    axes = fig.subplots(1, 2)
    pos = np.asarray(packing.positions)[:, :2]
    r = np.asarray(packing.radii)
    ud, uc = np.asarray(u_discrete)[:, :2], np.asarray(u_continuum)[:, :2]
    umax = max(np.abs(ud).max(), np.abs(uc).max(), 1e-300)
    amp = scale or (3.0 * float(np.mean(r)) / umax)
    for ax, u, lab in zip(
        axes, (ud, uc), ("(A) discrete method", "(B) continuum method"), strict=True
    ):
        _disks(ax, pos, r, edgecolor="0.8", lw=0.4)
        ax.quiver(
            pos[:, 0], pos[:, 1], u[:, 0] * amp, u[:, 1] * amp,
            angles="xy", scale_units="xy", scale=1.0, width=0.003, color="k",
        )  # fmt: skip
        _frame(ax, pos, r)
        ax.set_title(lab)
    fig.suptitle(f"{title}  (displacements x {amp:.3g})")
    return fig


def plot_rotation_fields(packing: Packing, w_discrete, w_continuum, *, title: str = "", fig=None):
    """Figure 7: particle rotations, (A) discrete and (B) continuum, as disks colored by
    omega_z on one shared, symmetric color scale. w_*: (N,) or (N, 1)."""
    if fig is None:
        fig = plt.figure(figsize=(12, 5.5))
    axes = fig.subplots(1, 2)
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
        _frame(ax, pos, r)
        ax.set_title(lab)
    fig.colorbar(coll, ax=axes, label="omega_z (rad)", shrink=0.8)
    fig.suptitle(title)
    return fig


def save_figure(fig, path, *, overwrite: bool = False, dpi: int = 120) -> Path:
    """Save ``fig`` as PNG atomically (temporary file, then rename) and close it."""
    path = Path(path)
    if path.exists() and not overwrite:
        raise OutputExistsError(f"{path} exists; pass overwrite=True to replace it")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".png")
    os.close(fd)
    try:
        fig.savefig(tmp, dpi=dpi, bbox_inches="tight", format="png")
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes 0600; give the file the usual mode
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
        plt.close(fig)
    return path
