"""The command line, in process: every command runs, its files hold the numbers the API
gives, a bad option or an unwritable destination is one line with exit status 2 (found
before the work), and a failed write leaves what was there before."""

import dataclasses
import errno
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from jaxgran.cli import main
from jaxgran.cli.info import format_indices
from jaxgran.io import save_packing
from jaxgran.packing import Packing
from jaxgran.packings import hexagonal_disks, simple_cubic


def _enospc(*args, **kwargs):
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


def _one_line_error(capsys, *words) -> str:
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert len(err.splitlines()) == 1, err
    assert "Traceback" not in err
    for w in words:
        assert w in err, (w, err)
    return err


def _png_pixels(path) -> np.ndarray:
    import matplotlib.image as mpimg

    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", path
    img = mpimg.imread(path)
    assert img.ndim == 3 and min(img.shape[:2]) > 100, (path, img.shape)
    assert float(img[..., :3].std()) > 0.01, f"{path} is blank"
    return img


def _tree(folder):
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


# --------------------------------------------------------------------------- info


def test_format_indices():
    assert format_indices(range(216)) == "216 particles: 0, 1, 2, …, 214, 215"
    assert format_indices([4, 9]) == "2 particles: 4, 9"
    assert format_indices([7]) == "1 particle: 7"
    assert format_indices([]) == "no particles"
    assert format_indices(np.arange(6)) == "6 particles: 0, 1, 2, 3, 4, 5"


@pytest.fixture(scope="module")
def rattler_packing():
    hexp = hexagonal_disks(4, 3, 0.5)
    far = np.array([[20.0 + 3 * i, 20.0] for i in range(7)])
    pos = np.concatenate([np.asarray(hexp.positions), far])
    return Packing.from_arrays(pos, np.full(len(pos), 0.5), gap_tolerance=1e-9)


def test_info_text_json_and_plots(tmp_path, capsys, rattler_packing):
    p = rattler_packing
    save_packing(p, tmp_path / "p.json")
    assert main(["info", str(tmp_path / "p.json")]) == 0
    lines = capsys.readouterr().out.splitlines()
    row = next(ln for ln in lines if ln.startswith("rattlers"))
    assert row.split(None, 1)[1] == "7 particles: 12, 13, 14, …, 17, 18"
    row = next(ln for ln in lines if ln.startswith("contacts"))
    assert int(row.split()[1]) == p.num_contacts

    plots = tmp_path / "plots"
    assert main(["info", str(tmp_path / "p.json"), "--json", "--plots", str(plots)]) == 0
    out = capsys.readouterr().out
    summary = json.loads(out[: out.rindex("}") + 1])
    assert summary["particles"] == 19 and summary["contacts"] == p.num_contacts
    assert summary["mean_coordination"] == pytest.approx(2 * p.num_contacts / 19, abs=1e-12)
    assert summary["rattlers"] == list(range(12, 19))
    fab = np.asarray(p.fabric_tensor())
    assert np.allclose(summary["fabric_tensor"], fab, rtol=0, atol=1e-12 * np.abs(fab).max())
    assert sorted(x.name for x in plots.iterdir()) == ["contact_normals.png", "packing.png"]
    for f in plots.iterdir():
        _png_pixels(f)
    before = _tree(plots)
    # not replaced without --overwrite, and nothing computed before that is known
    assert main(["info", str(tmp_path / "p.json"), "--plots", str(plots)]) == 2
    _one_line_error(capsys, "--overwrite")
    assert _tree(plots) == before


def test_info_names_the_dump_frame_and_periodic_axes(tmp_path, capsys):
    rows = ["ITEM: ATOMS id type x y z radius"]
    rows += [f"{i + 1} 1 {1.0 + 2 * i} 1.0 0.0 1.0" for i in range(4)]
    frames = []
    for step in (0, 500):
        frames += ["ITEM: TIMESTEP", str(step), "ITEM: NUMBER OF ATOMS", "4"]
        frames += ["ITEM: BOX BOUNDS pp ff pp", "0 10", "0 20", "-1 1"] + rows
    f = tmp_path / "run.dump"
    f.write_text("\n".join(frames) + "\n")
    assert main(["info", str(f)]) == 0
    row = next(ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("source"))
    assert row.split(None, 1)[1] == (
        "LAMMPS dump: frame 1 (timestep 500); box periodic in x, z (boundary pp ff pp)"
    )
    assert main(["info", str(f), "--frame", "0", "--json"]) == 0
    src = json.loads(capsys.readouterr().out)["source"]
    assert src == {
        "format": "LAMMPS dump",
        "frame": 0,
        "timestep": 0,
        "boundary": ["pp", "ff", "pp"],
        "periodic_axes": ["x", "z"],
    }
    save_packing(hexagonal_disks(2, 2, 0.5), tmp_path / "h.json")
    assert main(["info", str(tmp_path / "h.json"), "--timestep", "3"]) == 2
    _one_line_error(capsys, "LAMMPS dump only")


def test_info_3d(tmp_path, capsys):
    p = simple_cubic(2, 2, 2)
    save_packing(p, tmp_path / "c.npz")
    assert main(["info", str(tmp_path / "c.npz"), "--json", "--plots", str(tmp_path / "pl")]) == 0
    out = capsys.readouterr().out
    summary = json.loads(out[: out.rindex("}") + 1])
    assert summary["dimension"] == 3 and summary["particles"] == 8
    assert summary["contacts"] == p.num_contacts == 12
    _png_pixels(tmp_path / "pl" / "packing.png")


def test_info_plots_bad_destinations(tmp_path, capsys, monkeypatch):
    save_packing(hexagonal_disks(3, 3, 0.5), tmp_path / "h.json")
    f = tmp_path / "a_file"
    f.write_text("mine")
    assert main(["info", str(tmp_path / "h.json"), "--plots", str(f)]) == 2
    _one_line_error(capsys, "a_file", "not a folder")
    assert main(["info", str(tmp_path / "h.json"), "--plots", str(f / "sub")]) == 2
    _one_line_error(capsys, "is a file, not a folder")
    assert main(["info", str(tmp_path / "h.json"), "--plots", str(tmp_path / "no" / "p")]) == 2
    _one_line_error(capsys, "does not exist")
    # a full disk while the plots are written: one line, and no folder half full
    import jaxgran.plot

    monkeypatch.setattr(jaxgran.plot, "save_figure", _enospc)
    assert main(["info", str(tmp_path / "h.json"), "--plots", str(tmp_path / "pl")]) == 2
    _one_line_error(capsys, "No space left on device")
    assert sorted(x.name for x in tmp_path.iterdir()) == ["a_file", "h.json"]
    assert f.read_text() == "mine"


def test_bad_file_is_one_line_error(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("x,y,r\n0,0,1\n2,0,oops\n")
    assert main(["info", str(bad)]) == 2
    _one_line_error(capsys, "bad.csv", "line 3")


def test_bad_options_are_one_line(capsys):
    assert main(["reproduce", "--seed", "-1"]) == 2
    _one_line_error(capsys, "--seed", "-1", ">= 0")
    assert main(["homogenize", "random", "--seed", "x"]) == 2
    _one_line_error(capsys, "--seed")
    assert main(["sweep", "--seed", "-2"]) == 2
    _one_line_error(capsys, "--seed")
    assert main(["nonsense"]) == 2
    _one_line_error(capsys, "invalid choice")
    for cmd in ("reproduce", "info", "homogenize", "calibrate", "sweep"):
        assert main([cmd, "--help"]) == 0
        assert "--overwrite" in capsys.readouterr().out, cmd


# --------------------------------------------------------------------------- homogenize


def test_homogenize_command(tmp_path, capsys, monkeypatch):
    from jaxgran import LinearContactLaw
    from jaxgran.homogenize import effective_stiffness
    from jaxgran.periodic import PeriodicPacking, hexagonal_lattice

    path = tmp_path / "hex.npz"
    hexagonal_lattice(4, 2).save_npz(path)
    argv = ["homogenize", str(path), "--kn", "1", "--ks", "0.3", "--G", "0.2"]
    rc = main(argv + ["--rotations", "held", "--json", str(tmp_path / "h.json")])
    assert rc == 0
    out = capsys.readouterr().out
    law_line = next(ln for ln in out.splitlines() if ln.startswith("law:"))
    assert law_line == "law: kn=1, ks=0.3, G=0.2"  # 2D: no kt, Gn, Gs, Gt
    rep = json.loads((tmp_path / "h.json").read_text())
    assert rep["law"] == {"kn": 1.0, "ks": 0.3, "G": 0.2}
    ex = effective_stiffness(
        PeriodicPacking.load_npz(path), LinearContactLaw(1.0, 0.3, 0.2), rotations="held"
    )
    assert np.allclose(rep["C"], np.asarray(ex.C), rtol=1e-12, atol=1e-14 * np.abs(ex.C).max())
    assert rep["moduli"]["exact"]["bulk"] == pytest.approx(ex.moduli().bulk, rel=1e-12)
    # central springs on a hexagonal lattice: Poisson ratio 1/3, exact = uniform strain
    rc = main(
        ["homogenize", str(path), "--kn", "1", "--ks", "0", "--G", "0"]
        + ["--json"]
        + [str(tmp_path / "c.json")]
    )
    rep = json.loads((tmp_path / "c.json").read_text())
    assert rep["moduli"]["exact"]["poisson"] == pytest.approx(1 / 3, abs=1e-10)
    assert rep["moduli"]["exact"]["bulk"] == pytest.approx(
        rep["moduli"]["uniform_strain"]["bulk"], rel=1e-10
    )
    capsys.readouterr()
    # the report is not overwritten without --overwrite; checked before the work
    import jaxgran.homogenize

    monkeypatch.setattr(jaxgran.homogenize, "homogenize_report", _enospc)  # must not run
    before = (tmp_path / "h.json").read_bytes()
    assert main(["homogenize", str(path), "--json", str(tmp_path / "h.json")]) == 2
    _one_line_error(capsys, "--overwrite")
    assert (tmp_path / "h.json").read_bytes() == before
    assert main(["homogenize", str(path), "--json", str(tmp_path / "h.json" / "x.json")]) == 2
    _one_line_error(capsys, "is a file, not a folder")
    monkeypatch.undo()
    # a full disk at the final rename: one line, the old report kept, no temporary left
    import jaxgran.io.atomic as atomic

    monkeypatch.setattr(atomic.os, "replace", _enospc)
    assert main(argv + ["--json", str(tmp_path / "h.json"), "--overwrite"]) == 2
    _one_line_error(capsys, "h.json", "No space left on device")
    monkeypatch.undo()
    assert (tmp_path / "h.json").read_bytes() == before
    assert sorted(x.name for x in tmp_path.iterdir()) == ["c.json", "h.json", "hex.npz"]


def test_homogenize_random(tmp_path, capsys):
    from jaxgran import LinearContactLaw
    from jaxgran.homogenize import effective_stiffness
    from jaxgran.periodic import random_jammed

    out = tmp_path / "r.json"
    argv = ["homogenize", "random", "--particles", "16", "--seed", "1", "--json", str(out)]
    assert main(argv) == 0
    rep = json.loads(out.read_text())
    pk = random_jammed(16, dim=2, seed=1).packing
    ex = effective_stiffness(pk, LinearContactLaw(1.0, 0.5, 0.1))  # the command's defaults
    assert rep["packing"]["contacts"] == pk.num_contacts
    assert np.allclose(rep["C"], np.asarray(ex.C), rtol=1e-10, atol=1e-14 * np.abs(ex.C).max())
    assert f"{rep['moduli']['exact']['bulk']:18.6g}" in capsys.readouterr().out


# --------------------------------------------------------------------------- calibrate


@pytest.fixture(scope="module")
def example(tmp_path_factory):
    folder = tmp_path_factory.mktemp("calib")
    assert main(["calibrate", "--example", str(folder / "m.json")]) == 0
    return folder / "m.json"


def test_calibrate_example_reads_back_and_calibrates(example, tmp_path, capsys):
    from jaxgran.calibrate import calibrate
    from jaxgran.measurements import read_measurements

    meas = read_measurements(example)
    assert [c.name for c in meas.cases] == ["I", "II", "shear"]
    assert all(c.route == "strain" for c in meas.cases)
    assert meas.packing.num_particles > 30
    res = calibrate(None, meas, progress=False)
    for k, v in {"kn": 1000.0, "ks": 100.0, "G": 100.0}.items():
        assert abs(res.estimates[k] / v - 1) < 0.05, (k, res.estimates[k])
    capsys.readouterr()
    out = tmp_path / "r.json"
    assert main(["calibrate", str(example), "--quiet", "--out", str(out)]) == 0
    table = capsys.readouterr().out
    doc = json.loads(out.read_text())
    for k in ("kn", "ks", "G"):
        assert doc["estimates"][k] == pytest.approx(res.estimates[k], rel=1e-6), k
        row = next(ln for ln in table.splitlines() if ln.split()[:1] == [k])
        assert float(row.split()[1]) == pytest.approx(res.estimates[k], rel=1e-5)
    # --example never replaces a file
    before = example.read_bytes()
    assert main(["calibrate", "--example", str(example)]) == 2
    _one_line_error(capsys, "--overwrite")
    assert example.read_bytes() == before

    # a diverged estimate: columns stay aligned, the row and a warning say so
    bad = dataclasses.replace(
        res,
        values=np.array([res.values[0], res.values[1], 1.68e34]),
        standard_errors=np.array([1.0, 1.0, 2.5e56]),
        relative_standard_errors=np.array([0.01, 0.01, 1.49e22]),
        error_amplification=np.array([1.0, 1.0, np.inf]),
    )
    text = bad.summary()
    rows = text.splitlines()[1:5]
    header = rows[0]
    ends = [header.index(h) + len(h) for h in ("estimate", "std error", "rel. SE", "err. amp.")]
    for ln in rows[1:]:
        for e in ends:  # every number ends where its column ends, one space before it
            assert ln[e - 1] != " " and ln[e] == " ", (ln, e)
    assert "diverged" in rows[3] and "1.49e+24%" in rows[3] and "inf" in rows[3]
    assert "diverged" not in rows[1] and "G diverged" in text


def test_calibrate_bad_options_and_destinations(example, tmp_path, capsys):
    for opts, words in (
        (["--smoothness", "nan"], ("--smoothness", "nan")),
        (["--fixed", "G=abc"], ("--fixed", "G=abc")),
        (["--fixed", "G=nan"], ("--fixed",)),
        (["--prior", "G=1:abc"], ("--prior", "abc")),
        (["--prior", "G=-1:0.5"], ("--prior", "positive")),
        (["--init", "kn"], ("--init", "NAME=VALUE")),
        (["--out", str(tmp_path / "missing" / "r.json")], ("does not exist",)),
        (["--out", str(example / "r.json")], ("is a file, not a folder",)),
    ):
        assert main(["calibrate", str(example), "--quiet"] + opts) == 2, opts
        _one_line_error(capsys, *words)
    assert main(["calibrate"]) == 2
    _one_line_error(capsys, "--example")


# --------------------------------------------------------------------------- reproduce


def test_reproduce_inputs_checked_first(tmp_path, capsys):
    save_packing(simple_cubic(2, 2, 2), tmp_path / "c.npz")
    assert (
        main(["reproduce", "--packing", str(tmp_path / "c.npz"), "--out", str(tmp_path / "o")]) == 2
    )
    _one_line_error(capsys, "paper's example is 2D")
    f = tmp_path / "a_file"
    f.write_text("x")
    for out, words in (
        (f, ("not a folder",)),
        (f / "o", ("is a file",)),
        (tmp_path / "n" / "o", ("does not exist",)),
    ):
        assert main(["reproduce", "--out", str(out), "--quiet"]) == 2
        _one_line_error(capsys, *words)
    assert sorted(x.name for x in tmp_path.iterdir()) == ["a_file", "c.npz"]


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_reproduce_folder_is_complete_or_left_as_it_was(tmp_path, capsys, monkeypatch):
    import jaxgran.plot
    from jaxgran import LinearContactLaw
    from jaxgran.paper import EXAMPLE
    from jaxgran.reproduce import paper_loads, paper_packing, solve_case

    out = tmp_path / "out"
    base = ["reproduce", "--out", str(out), "--particles", "60", "--quiet"]
    assert main(base + ["--seed", "0"]) == 0
    res = json.loads((out / "results.json").read_text())
    # the JSON against the API: the same packing, loads and discrete solution
    pk = paper_packing(60, seed=0).packing
    assert res["packing"]["contacts"] == pk.num_contacts
    assert res["packing"]["mean_coordination"] == pytest.approx(pk.coordination_number())
    loads = paper_loads(pk, "I")
    law = LinearContactLaw(EXAMPLE["kn"], EXAMPLE["ks"], EXAMPLE["G"])
    sol, fit, _ = solve_case(pk, law, loads)
    w = res["cases"]["I"]["table3"]["work"]
    assert w["stretch_springs"]["jaxgran"] == pytest.approx(float(sol.energy_stretch), rel=1e-8)
    assert w["rotation_springs"]["jaxgran"] == pytest.approx(float(sol.energy_rotation), rel=1e-8)
    assert res["cases"]["I"]["discrete"]["loaded_particles"] == list(map(int, loads.particles))
    R = res["cases"]["I"]["table3"]["goodness_of_fit_R"]
    assert R["u_x"]["jaxgran"] == pytest.approx(float(fit.goodness_of_fit["u_x"]), rel=1e-8)
    # tables.txt prints the same numbers
    tables = (out / "tables.txt").read_text()
    row = next(ln for ln in tables.splitlines() if ln.startswith("W total"))
    assert float(row.split()[2]) == pytest.approx(w["total"]["jaxgran"], abs=1e-4)
    assert sorted(res["figures"]) == sorted(n for n in os.listdir(out) if n.endswith(".png"))
    for name in res["figures"]:
        _png_pixels(out / name)
    seed0 = _tree(out)

    # interrupted: the third figure of a seed-1 run hits a full disk
    real, n = jaxgran.plot.save_figure, []

    def third_fails(fig, path, **kw):
        n.append(path)
        if len(n) == 3:
            _enospc()
        return real(fig, path, **kw)

    monkeypatch.setattr(jaxgran.plot, "save_figure", third_fails)
    assert main(base + ["--seed", "1", "--overwrite"]) == 2
    _one_line_error(capsys, "No space left on device")
    monkeypatch.undo()
    assert len(n) == 3
    assert _tree(out) == seed0  # seed-0 figures beside seed-0 results, as before
    assert sorted(x.name for x in tmp_path.iterdir()) == ["out"]

    # a kill left a staging folder and a hidden temporary: the rerun goes ahead, and a run
    # without figures leaves no seed-0 figure beside its seed-1 results
    stale = tmp_path / f".out.staging-{_dead_pid()}-0123456789ab"
    stale.mkdir()
    (stale / "results.json").write_text("{}")
    (out / ".results.json.0123456789ab.tmp.json").write_text("{")
    (out / "notes.txt").write_text("the user's")
    assert main(base + ["--seed", "1", "--overwrite", "--no-figures"]) == 0
    assert sorted(os.listdir(out)) == ["notes.txt", "results.json", "tables.txt"]
    assert (out / "notes.txt").read_text() == "the user's"
    res1 = json.loads((out / "results.json").read_text())
    assert res1["packing"]["box"] != res["packing"]["box"]  # another packing: seed 1
    assert sorted(x.name for x in tmp_path.iterdir()) == ["out"]
    capsys.readouterr()


# --------------------------------------------------------------------------- sweep


def test_sweep_command_through_main(tmp_path, capsys, monkeypatch):
    from jaxgran import LinearContactLaw
    from jaxgran.packings import random_disks
    from jaxgran.sweep import law_grid, sweep_moduli

    out = tmp_path / "sw"
    argv = ["sweep", "--particles", "30", "--radius", "0.5", "--coordination", "4.6"]
    argv += ["--kn", "700", "--ks-over-kn", "0.2,0.8", "--G", "0,35", "--out", str(out)]
    assert main(argv + ["--quiet"]) == 0
    lines = (out / "sweep.csv").read_text().splitlines()
    cols = lines[0].split(",")
    table = np.array([[float(v) for v in ln.split(",")] for ln in lines[1:]])
    pk = random_disks(30, 0.5, target_coordination=4.6, seed=0).packing
    grid = law_grid(
        d=2, kn=np.array([700.0]), ks_over_kn=np.array([0.2, 0.8]), G=np.array([0.0, 35.0])
    )
    mod = sweep_moduli(pk, grid)
    assert table.shape == (4, len(cols))
    for c in ("kn", "ks", "G"):
        assert np.allclose(table[:, cols.index(c)], np.asarray(grid.points[c]), rtol=1e-9)
    for c in ("bulk", "shear", "relaxed_bulk"):
        assert np.allclose(table[:, cols.index(c)], np.asarray(mod[c]), rtol=1e-8), c
    one = LinearContactLaw(700.0, 0.8 * 700.0, 35.0)
    from jaxgran.continuum import constitutive_matrix
    from jaxgran.sweep import moduli_from_C

    ref = moduli_from_C(constitutive_matrix(pk, one), 2)  # one point, by the plain route
    ks, G = table[:, cols.index("ks")], table[:, cols.index("G")]
    (i,) = np.flatnonzero((ks == 560.0) & (G == 35.0))
    assert table[i, cols.index("bulk")] == pytest.approx(float(ref["bulk"]), rel=1e-8)
    doc = json.loads((out / "sweep.json").read_text())
    assert doc["columns"] == cols and np.allclose(doc["rows"], table, rtol=1e-9)
    assert doc["grid"] == {"shape": [2, 2], "axes": {"ks_over_kn": [0.2, 0.8], "G": [0.0, 35.0]}}
    _png_pixels(out / "sweep.png")
    before = _tree(out)
    # a full disk while the PNG is written: the old CSV, JSON and PNG are all kept
    import jaxgran.plot

    monkeypatch.setattr(jaxgran.plot, "save_figure", _enospc)
    assert main(argv + ["--quiet", "--overwrite", "--G", "5"]) == 2
    _one_line_error(capsys, "No space left on device")
    monkeypatch.undo()
    assert _tree(out) == before
    assert sorted(x.name for x in tmp_path.iterdir()) == ["sw"]
    assert main(argv + ["--quiet"]) == 2
    _one_line_error(capsys, "--overwrite")
    # kn = 0 defines no stiffness: a one-line option error before any work, nothing written
    # (undefined moduli of a valid law, e.g. a collinear packing, are null in sweep.json:
    # tests/test_bad_input.py::test_sweep_cli_writes_valid_json_for_undefined_moduli)
    nan_out = tmp_path / "nan"
    argv0 = argv[:7] + ["--kn", "0", "--ks", "0,1", "--G", "1", "--out", str(nan_out)]
    assert main(argv0 + ["--quiet", "--no-plot"]) == 2
    _one_line_error(capsys, "kn")
    assert not nan_out.exists()
    assert main(argv[:-1] + [str(out / "sweep.csv" / "x"), "--quiet"]) == 2
    _one_line_error(capsys, "is a file, not a folder")


# --------------------------------------------------------------------------- DEM files

DEM = __import__("pathlib").Path(__file__).parent / "fixtures" / "dem"
PGL = "pos id force force_normal force_tangential delta contactPoint"


def test_info_reads_dem_files_by_content(tmp_path, capsys):
    """A .liggghts dump (refused before: 'unknown packing format'), its periodic box, the
    file's contacts and their equilibrium residuals."""
    f = tmp_path / "run.liggghts"
    f.write_bytes((DEM / "liggghts_pp.dump").read_bytes())
    assert main(["info", str(f), "--frame", "0"]) == 0
    out = capsys.readouterr().out
    row = next(ln for ln in out.splitlines() if ln.startswith("source"))
    assert row.split(None, 1)[1] == (
        "LAMMPS dump: frame 0 (timestep 0); box periodic in x, y, z (boundary pp pp pp); "
        "a periodic packing"
    )
    argv = ["info", str(f), "--contacts", str(DEM / "liggghts_pp.contacts")]
    assert main([*argv, "--contact-columns", PGL, "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["dem"]["contacts_from_file"] == 3 and rep["source"]["timestep"] == 1
    assert [w["relative"] for w in rep["dem"]["equilibrium"]["worst"]] == [1.0, 1.0, 1.0]
    assert main(argv) == 2  # c_pgl[k] columns, not named
    _one_line_error(capsys, "no id1 column", "columns=")
    assert main(["info", str(DEM / "yade_spheres.txt"), "--radius", "1"]) == 2
    _one_line_error(capsys, "radius= is for LAMMPS dumps")


def test_tensors_command(tmp_path, capsys):
    """[C], A-H and moduli of a YADE state with the law built from its contact file."""
    from jaxgran.continuum import constitutive_matrix, constitutive_tensors
    from jaxgran.io import read_dem
    from jaxgran.moduli import moduli_from_C

    sp, cf = DEM / "yade_spheres.txt", DEM / "yade_contacts.txt"
    out = tmp_path / "t.json"
    assert main(["tensors", str(sp), "--contacts", str(cf), "--json", str(out)]) == 0
    text = capsys.readouterr().out
    assert "law LinearContactLaw" in text and "[C] (eqn 68)" in text
    rep = json.loads(out.read_text())
    s = read_dem(sp, contacts=cf)
    law = s.law_from_file()
    C = np.asarray(constitutive_matrix(s.packing, law))
    np.testing.assert_allclose(rep["C"], C, rtol=0, atol=1e-13 * np.abs(C).max())
    A = np.asarray(constitutive_tensors(s.packing, law).A)
    np.testing.assert_allclose(rep["tensors"]["A"], A, rtol=0, atol=1e-13 * np.abs(A).max())
    mods = moduli_from_C(C, 3)
    assert rep["moduli"]["bulk"] == pytest.approx(float(mods["bulk"]), rel=1e-12)
    # the linear law by flags differs (kn 1): the law really comes from the options
    assert main(["tensors", str(sp), "--json", str(out), "--overwrite", "--law", "linear"]) == 0
    rep2 = json.loads(out.read_text())
    assert rep2["moduli"]["bulk"] != pytest.approx(rep["moduli"]["bulk"])
    assert main(["tensors", str(sp), "--law", "file"]) == 2
    _one_line_error(capsys, "--law file needs --contacts")


def test_homogenize_accepts_a_periodic_dump(tmp_path, capsys):
    """The same cell as a LAMMPS pp dump and as PeriodicPacking.save_npz: one report."""
    from jaxgran.periodic import cubic_lattice

    p = cubic_lattice(2, 0.5, kind="fcc")
    npz = tmp_path / "c.npz"
    p.save_npz(npz)
    L = float(np.asarray(p.cell)[0, 0])
    pos = np.asarray(p.positions)
    rows = [f"{i + 1} 1 {x!r} {y!r} {z!r} 0.5" for i, (x, y, z) in enumerate(pos.tolist())]
    dump = tmp_path / "fcc.dump"
    dump.write_text(
        "\n".join(
            ["ITEM: TIMESTEP", "100", "ITEM: NUMBER OF ATOMS", str(len(pos))]
            + ["ITEM: BOX BOUNDS pp pp pp"]
            + [f"0.0 {L!r}"] * 3
            + ["ITEM: ATOMS id type x y z radius", *rows]
        )
        + "\n"
    )
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    assert main(["homogenize", str(npz), "--json", str(a), "--quiet"]) == 0
    tol = ["--gap-tolerance", "1e-9"]  # touching spheres: gaps of round-off
    assert main(["homogenize", str(dump), "--json", str(b), "--quiet", *tol]) == 0
    ra, rb = json.loads(a.read_text()), json.loads(b.read_text())
    assert rb["packing"]["contacts"] == ra["packing"]["contacts"] == 6 * len(pos)
    Ca, Cb = np.asarray(ra["C"]), np.asarray(rb["C"])
    np.testing.assert_allclose(Cb, Ca, rtol=0, atol=1e-10 * np.abs(Ca).max())
    capsys.readouterr()
    assert main(["homogenize", str(DEM / "yade_spheres.txt")]) == 2
    _one_line_error(capsys, "needs a periodic packing", "no axis")


def test_law_option_names_the_dem_laws(capsys):
    """--law hertz-mindlin runs when jaxgran.laws is present; else one line naming it."""
    import importlib.util

    argv = ["tensors", str(DEM / "yade_spheres.txt"), "--law", "hertz-mindlin"]
    assert main(argv) == 2
    _one_line_error(capsys, "--law hertz-mindlin needs --E and --nu")
    code = main([*argv, "--E", "7e10", "--nu", "0.25"])
    if importlib.util.find_spec("jaxgran.laws") is None:
        assert code == 2
        _one_line_error(capsys, "needs jaxgran.laws")
    else:
        assert code == 0 and "modulus" in capsys.readouterr().out


def test_as_linear_recovers_spring_constants():
    """The projection of a law's tangent onto springs (for commands whose core takes the
    linear law): CoupledLaw with c = 0 gives back kn, ks, G exactly; c != 0 is refused."""
    from coupled_law import CoupledLaw

    from jaxgran.cli.common import as_linear
    from jaxgran.errors import ContactLawError
    from jaxgran.io import read_dem

    p = read_dem(DEM / "yade_spheres.txt").packing
    lin = as_linear(CoupledLaw(kn=100.0, ks=40.0, G=3.0, c=0.0), p)
    for name, want in (("kn", 100.0), ("ks", 40.0), ("kt", 40.0), ("Gn", 3.0), ("Gt", 3.0)):
        np.testing.assert_allclose(np.asarray(getattr(lin, name)), want, rtol=1e-14)
    with pytest.raises(ContactLawError, match="couples"):
        as_linear(CoupledLaw(kn=100.0, ks=40.0, G=3.0, c=1.0), p)


def test_info_plots_of_a_periodic_dump(tmp_path, capsys):
    """The plots of a periodic cell hold every contact: the unfolded view has the cell's
    contacts, with the same normals (those through the images join a ghost of b)."""
    from jaxgran.cli.info import unfolded
    from jaxgran.periodic import hexagonal_lattice

    p = hexagonal_lattice(2, 2, 0.5)
    u = unfolded(p)
    assert u.num_contacts == p.num_contacts
    key = lambda n: np.round(np.asarray(n), 12).tolist()  # noqa: E731
    assert sorted(key(u.normals)) == sorted(key(p.normals))
    assert (
        main(
            ["info", str(DEM / "liggghts_pp.dump"), "--frame", "0", "--plots", str(tmp_path / "f")]
        )
        == 0
    )
    assert {q.name for q in (tmp_path / "f").iterdir()} == {"packing.png", "contact_normals.png"}
    _png_pixels(tmp_path / "f" / "packing.png")
