"""``jaxgran load`` (issue 13): CSV/JSON/PNG outputs, the path syntax, one-line errors."""

import json

import numpy as np

from jaxgran.cli import main
from jaxgran.cli.load import parse_path
from jaxgran.incremental import CellTarget


def test_load_command_writes_csv_json_png(tmp_path, capsys):
    out = tmp_path / "run"
    rc = main(["load", "hexagonal", "--cells", "2", "--path", "isotropic:0.01,shear:0.004:0.01",
               "--steps", "2", "--mu", "0.3", "--out", str(out), "--quiet"])  # fmt: skip
    assert rc == 0
    assert "increments" in capsys.readouterr().out
    summary = json.loads((out / "path.json").read_text())
    assert summary["steps"] == 4 and summary["max_balance_error"] < 1e-8
    # the isotropic state: sigma_00 = -0.01 after the first target, then held by stress control
    np.testing.assert_allclose(summary["final_sigma"][1][1], -0.01, rtol=1e-9)
    rows = np.genfromtxt(out / "path.csv", delimiter=",", names=True)
    assert len(rows) == 5 and rows["sigma_11"][2] == np.float64(rows["sigma_11"][2])
    np.testing.assert_allclose(rows["sigma_00"][2], -0.01, rtol=1e-9)
    assert (out / "path.png").stat().st_size > 10_000


def test_path_syntax():
    t = parse_path("isotropic:0.02, biaxial:-0.01, shear:0.03:0.5", 2, 3)
    assert all(isinstance(x, CellTarget) for x in t)
    assert t[0].stress == {(0, 0): -0.02, (1, 1): -0.02}
    assert t[1].strain == {(1, 1): -0.01} and t[1].stress == {(0, 0): -0.02}
    assert t[2].strain == {(0, 1): 0.03} and t[2].stress == {(1, 1): -0.5}


def test_bad_path_is_one_line(tmp_path, capsys):
    assert main(["load", "--help"]) == 0
    assert "--overwrite" in capsys.readouterr().out
    rc = main(["load", "hexagonal", "--path", "twist:1", "--out", str(tmp_path / "x")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "unknown path target 'twist'" in err[0]
    rc = main(["load", "hexagonal", "--path", "triaxial:0.1", "--out", str(tmp_path / "x")])
    assert rc == 2 and "3D" in capsys.readouterr().err
