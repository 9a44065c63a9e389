"""Figures: every plot function runs, every axis carries its quantity and unit, the field
plots have a reference arrow and hold every arrow, the sweep plot keeps its curves apart and
its ranges sensible, and figures are saved as PNG, PDF or SVG at a chosen dpi (also through
the CLI's --format/--dpi/--units)."""

from __future__ import annotations

import re
import struct
from types import SimpleNamespace

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from matplotlib.quiver import QuiverKey  # noqa: E402

from jaxgran import plot  # noqa: E402
from jaxgran.errors import FormatError, OutputExistsError  # noqa: E402
from jaxgran.packings import fcc, hexagonal_disks  # noqa: E402

UNIT = re.compile(r"\(([^()]+)\)\s*$")  # "x (in)" -> "in"


def unit_of(label: str) -> str | None:
    m = UNIT.search(label)
    return m.group(1) if m else None


def data_axes(fig):
    """The figure's visible axes that are not colour bars."""
    return [a for a in fig.axes if a.get_visible() and a.get_label() != "<colorbar>"]


@pytest.fixture(scope="module")
def hex2d():
    return hexagonal_disks(6, 5, radius=0.25)


@pytest.fixture(scope="module")
def fcc3d():
    return fcc(2, 2, 2, radius=0.5)


def test_units_parse():
    assert plot.Units.parse(None) == plot.Units("in", "lb", "lb-in")
    u = plot.Units.parse("mm,N")
    assert (u.length, u.force, u.moment) == ("mm", "N", "N-mm")
    assert u.stiffness == "N/mm" and u.rotation_stiffness == "N-mm/rad"
    assert u.stress(2) == "N/mm" and u.stress(3) == "N/mm²"
    assert plot.Units.parse({"length": "m", "force": "kN"}).moment == "lb-in"
    with pytest.raises(FormatError, match="LENGTH,FORCE"):
        plot.Units.parse("m")


def test_packing_figure_labels_units_and_force_legend(hex2d):
    fig = plot.plot_packing(hex2d, units="mm,N")
    (ax,) = fig.axes
    assert ax.get_xlabel() == "x (mm)" and ax.get_ylabel() == "y (mm)"
    pos, r = np.asarray(hex2d.positions), np.asarray(hex2d.radii)
    assert ax.get_xlim()[0] < (pos[:, 0] - r).min() and ax.get_xlim()[1] > (pos[:, 0] + r).max()
    plt.close(fig)
    f = np.random.default_rng(0).normal(size=(hex2d.num_contacts, 2))
    fig = plot.plot_packing(hex2d, contact_forces=f)
    leg = fig.axes[0].get_legend()
    assert [t.get_text() for t in leg.get_texts()] == ["tension", "compression"]
    fn = np.einsum("ci,ci->c", f, np.asarray(hex2d.normals))
    assert leg.get_title().get_text() == f"normal force, widest = {np.abs(fn).max():.3g} lb"
    plt.close(fig)


def test_normal_rose_names_its_radius_and_keeps_labels_off_the_bars(hex2d):
    fig = plot.plot_normal_rose(hex2d, bins=18)
    (ax,) = fig.axes
    assert ax.get_ylabel() == "fraction of contact normals per 10° bin"
    assert "contact-normal direction" in ax.get_xlabel()
    heights = np.array([b.get_height() for b in ax.patches])
    assert heights.sum() == pytest.approx(1.0)  # fractions of all directions
    # the radial tick labels lie along a bin whose bar and neighbours are the shortest
    angle = np.radians(ax.get_rlabel_position()) % (2 * np.pi)
    b = int(angle // (np.pi / 18))
    lowest_tick = min(t for t in ax.get_yticks() if t > 0)
    assert max(heights[(b + k) % 36] for k in (-1, 0, 1)) < lowest_tick
    plt.close(fig)


def test_hemisphere_rose_is_equal_area(fcc3d):
    fig = plot.plot_normal_rose(fcc3d)  # 3D: the equal-area hemisphere
    ax = next(a for a in fig.axes if a.name == "polar")
    mesh = ax.collections[0]
    dens = np.asarray(mesh.get_array()).reshape(8, 24)
    # equal solid-angle cells: the mean density is exactly one (multiples of uniform)
    assert dens.mean() == pytest.approx(1.0)
    cbar = next(a for a in fig.axes if a is not ax)
    assert cbar.get_ylabel() == "contact-normal density (multiples of uniform)"
    assert "polar angle" in ax.get_ylabel() and "azimuth" in ax.get_xlabel()
    # the 90 degree ring (the equator) at radius 1, 60 degrees at sqrt(1 - cos 60) = sqrt(1/2)
    assert ax.get_yticks() == pytest.approx([np.sqrt(1 - np.cos(np.pi / 6)), np.sqrt(0.5), 1])
    assert ax.get_ylim() == (0, 1)
    plt.close(fig)


def test_slices_of_a_3d_packing(fcc3d):
    fig = plot.plot_packing(fcc3d, units="m,N")  # 3D: slices
    axes = [a for a in fig.axes if a.get_visible()]
    assert len(axes) == 4
    counts = [int(re.search(r"(\d+) spheres", a.get_title()).group(1)) for a in axes]
    assert sum(counts) == fcc3d.num_particles
    for a in axes:
        assert a.get_xlabel() == "x (m)" and a.get_ylabel() == "y (m)"
        assert "≤ z <" in a.get_title() and a.get_title().split(":")[0].endswith(" m")
    plt.close(fig)


def test_displacement_fields_reference_arrow_and_no_clipping(hex2d):
    rng = np.random.default_rng(1)
    n = hex2d.num_particles
    ud = rng.normal(size=(n, 2)) * 1e-3
    uc = ud + rng.normal(size=(n, 2)) * 2e-4
    ud[0] = [-4e-3, 4e-3]  # a long arrow leaving the packing at the top left
    fig = plot.plot_displacement_fields(hex2d, ud, uc, title="case", units="cm,N")
    axes = data_axes(fig)
    assert len(axes) == 2
    pos = np.asarray(hex2d.positions)
    amp = 3.0 * 0.25 / np.linalg.norm(ud, axis=1).max()
    assert f"× {amp:.3g}" in fig.get_suptitle()
    for ax, u in zip(axes, (ud, uc), strict=True):
        assert ax.get_xlabel() == "x (cm)" and ax.get_ylabel() == "y (cm)"
        tips = pos + amp * u
        (x0, x1), (y0, y1) = ax.get_xlim(), ax.get_ylim()
        assert x0 < tips[:, 0].min() and tips[:, 0].max() < x1
        assert y0 < tips[:, 1].min() and tips[:, 1].max() < y1
        keys = [a for a in ax.get_children() if isinstance(a, QuiverKey)]
        assert len(keys) == 1
        key = keys[0]
        assert key.text.get_text().endswith(" cm")
        ref = key.U / amp  # the displacement the reference arrow stands for
        mantissa = ref / 10 ** np.floor(np.log10(ref))
        assert min(abs(mantissa - m) for m in (1, 2, 5)) < 1e-9  # a round 1-2-5 number
        assert 0.1 * 4e-3 * np.sqrt(2) < ref <= np.linalg.norm(ud, axis=1).max()
        assert key.text.get_text() == r"$2\times10^{-3}$ cm"  # 0.8 x 5.7e-3, 1-2-5 below
    plt.close(fig)


def test_rotation_fields_colour_bar(hex2d):
    w = np.linspace(-1e-3, 2e-3, hex2d.num_particles)
    fig = plot.plot_rotation_fields(hex2d, w, 0.5 * w, title="case II")
    cbar = [a for a in fig.axes if a.get_xlabel() == "" and "rotation" in a.get_ylabel()]
    assert len(cbar) == 1 and "(rad" in cbar[0].get_ylabel()
    for ax in fig.axes[:2]:
        assert unit_of(ax.get_xlabel()) == "in" and unit_of(ax.get_ylabel()) == "in"
        assert ax.collections[0].get_clim() == pytest.approx((-2e-3, 2e-3))
    plt.close(fig)


def _fake_sweep(spread=0.004):
    x = np.linspace(0.05, 1, 5)
    Gs = np.array([0.0, 10.0, 100.0])
    X, GG = np.meshgrid(x, Gs, indexing="ij")
    bulk = 700 * (1 + spread * X)  # a 0.4 % spread, the same for every G
    shear = 300 + 400 * X
    grid = SimpleNamespace(
        axes={"ks_over_kn": x, "G": Gs},
        points={"ks_over_kn": X.ravel(), "G": GG.ravel()},
        shape=(5, 3),
    )
    mod = {
        "bulk": bulk.ravel(),
        "shear": shear.ravel(),
        "relaxed_bulk": (bulk * (1 - 1e-4 * (1 + GG / 100))).ravel(),
        "relaxed_shear": (shear * (0.9 + 1e-3 * GG / 100)).ravel(),
    }
    return grid, mod


def test_sweep_plot_curves_apart_units_and_ranges():
    grid, mod = _fake_sweep()
    fig = plot.plot_sweep(grid, mod, dim=2, title="t", units="in,lb")
    axs = np.array(data_axes(fig)).reshape(2, 2)
    top_b, top_s = axs[0]
    assert top_b.get_ylabel() == "bulk modulus (lb/in)"
    assert top_s.get_ylabel() == "shear modulus (lb/in)"
    assert axs[1, 0].get_xlabel() == "$k_s / k_n$" and "(%)" in axs[1, 0].get_ylabel()
    # a 0.4 % spread does not fill the axis: the range is at least 5 % of the value
    lo, hi = top_b.get_ylim()
    assert hi - lo >= 0.05 * 700 * 1.004
    b = np.asarray(mod["bulk"])
    assert lo < b.min() and b.max() < hi
    # one line per (quantity, G): distinct colour, marker and line style among the G lines
    lines = top_b.get_lines()
    assert len(lines) == 6
    styles = {(ln.get_marker(), str(ln.get_linestyle()), ln.get_color()) for ln in lines[:3]}
    assert len(styles) == 3
    labels = [t.get_text() for t in fig.legends[0].get_texts()]
    assert labels[:3] == ["A block, $G$ = 0", "A block, $G$ = 10", "A block, $G$ = 100"]
    # the relative row separates the relaxed shear lines (0.1 % apart) from the A block's
    rel = axs[1, 1].get_lines()[5].get_ydata()  # relaxed, G = 100 vs G = 0
    assert rel == pytest.approx(100 * 1e-3 / 0.9, rel=1e-6)
    assert any("largest change" in t.get_text() for t in axs[1, 1].texts)
    plt.close(fig)


def test_sweep_plot_3d_units_and_kn_axis():
    x = np.array([500.0, 1000.0])
    grid = SimpleNamespace(axes={"kn": x}, points={"kn": x}, shape=(2,))
    mod = {k: np.array([1.0, 2.0]) for k in ("bulk", "shear", "relaxed_bulk", "relaxed_shear")}
    fig = plot.plot_sweep(grid, mod, dim=3, units="m,N")
    axs = data_axes(fig)
    assert axs[0].get_ylabel() == "bulk modulus (N/m²)"
    assert axs[2].get_xlabel() == "$k_n$ (N/m)"
    plt.close(fig)


def _png_size(path):
    with open(path, "rb") as f:
        head = f.read(24)
    assert head[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">II", head[16:24])


def test_save_figure_formats_dpi_and_refusal(tmp_path, hex2d):
    magic = {"png": b"\x89PNG", "pdf": b"%PDF", "svg": b"<?xml"}
    for fmt, head in magic.items():
        p = plot.save_figure(plot.plot_packing(hex2d), tmp_path / "fig", format=fmt)
        assert p == tmp_path / f"fig.{fmt}" and p.read_bytes()[:5].startswith(head)
    assert "x (in)" in (tmp_path / "fig.svg").read_text()
    w1, _ = _png_size(plot.save_figure(plot.plot_packing(hex2d), tmp_path / "a.png", dpi=50))
    w2, _ = _png_size(plot.save_figure(plot.plot_packing(hex2d), tmp_path / "b.png", dpi=100))
    assert w2 == pytest.approx(2 * w1, rel=0.02)  # the tight bounding box pads a little
    with pytest.raises(OutputExistsError):
        plot.save_figure(plot.plot_packing(hex2d), tmp_path / "a.png")
    with pytest.raises(FormatError, match="png, pdf, svg"):
        plot.save_figure(plot.plot_packing(hex2d), tmp_path / "c.jpg")
    with pytest.raises(FormatError, match="dpi"):
        plot.save_figure(plot.plot_packing(hex2d), tmp_path / "c.png", dpi=0)
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "a.png",
        "b.png",
        "fig.pdf",
        "fig.png",
        "fig.svg",
    ]  # fmt: skip  (no temporary files left)
    assert plt.get_fignums() == []  # every saved figure was closed


def test_info_plots_format_units_2d_and_3d(tmp_path, hex2d, fcc3d, capsys):
    from jaxgran.cli import main
    from jaxgran.io import save_packing

    save_packing(hex2d, tmp_path / "hex.json")
    save_packing(fcc3d, tmp_path / "fcc.json")
    assert main(["info", str(tmp_path / "hex.json"), "--plots", str(tmp_path / "p2"),
                 "--format", "svg", "--units", "mm,N"]) == 0  # fmt: skip
    svg = (tmp_path / "p2" / "packing.svg").read_text()
    assert "x (mm)" in svg and "y (mm)" in svg
    assert "fraction of contact normals" in (tmp_path / "p2" / "contact_normals.svg").read_text()
    assert main(["info", str(tmp_path / "fcc.json"), "--plots", str(tmp_path / "p3"),
                 "--dpi", "40"]) == 0  # fmt: skip
    assert sorted(p.name for p in (tmp_path / "p3").iterdir()) == [
        "contact_normals.png",
        "packing.png",
    ]
    w, _ = _png_size(tmp_path / "p3" / "packing.png")
    assert w < 800  # 40 dpi
    capsys.readouterr()
    bad = ["info", str(tmp_path / "hex.json"), "--plots", str(tmp_path / "p4"), "--format", "jpg"]
    assert main(bad) == 2  # a bad option: one line, exit status 2
    capsys.readouterr()


def test_figure_options_reach_reproduce_and_sweep(tmp_path):
    from jaxgran.cli import build_parser
    from jaxgran.reproduce import reproduce

    p = build_parser()
    for cmd in (["reproduce"], ["sweep"], ["info", "x.json"]):
        a = p.parse_args([*cmd, "--format", "pdf", "--dpi", "300", "--units", "mm,N"])
        assert (a.format, a.dpi, a.units) == ("pdf", 300, "mm,N")
        d = p.parse_args(cmd)
        assert (d.format, d.dpi, d.units) == ("png", 150, "in,lb,lb-in")
    # a bad format is refused before any work is done and nothing is written
    with pytest.raises(FormatError, match="png, pdf, svg"):
        reproduce(tmp_path / "out", figure_format="jpg", progress=False)
    assert not (tmp_path / "out").exists()
