"""The command line: `jaxgran info` on a packing file, and errors as one clear line."""

import json

import pytest

from jaxgran.cli import main
from jaxgran.io import save_packing
from jaxgran.packings import hexagonal_disks


def test_info_prints_summary_and_plots(tmp_path, capsys):
    p = hexagonal_disks(4, 3, 0.5)
    save_packing(p, tmp_path / "hex.json")
    assert (
        main(["info", str(tmp_path / "hex.json"), "--json", "--plots", str(tmp_path / "plots")])
        == 0
    )
    out = capsys.readouterr().out
    summary = json.loads(out[: out.rindex("}") + 1])
    assert summary["particles"] == 12
    assert summary["contacts"] == p.num_contacts
    assert abs(summary["mean_coordination"] - 2 * p.num_contacts / 12) < 1e-12
    assert summary["rattlers"] == []
    assert (tmp_path / "plots" / "packing.png").stat().st_size > 1000
    assert (tmp_path / "plots" / "contact_normals.png").stat().st_size > 1000


def test_bad_file_is_one_line_error(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("x,y,r\n0,0,1\n2,0,oops\n")
    assert main(["info", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "bad.csv" in err and "line 3" in err
    assert "Traceback" not in err


def test_homogenize_command(tmp_path, capsys):
    from jaxgran.periodic import hexagonal_lattice

    path = tmp_path / "hex.npz"
    hexagonal_lattice(4, 2).save_npz(path)
    rc = main(
        [
            "homogenize",
            str(path),
            "--kn",
            "1",
            "--ks",
            "0",
            "--G",
            "0",
            "--rotations",
            "held",
            "--json",
            str(tmp_path / "h.json"),
        ]
    )
    assert rc == 0
    rep = json.loads((tmp_path / "h.json").read_text())
    # central springs on a hexagonal lattice: Poisson ratio 1/3, exact = uniform strain
    assert rep["moduli"]["exact"]["poisson"] == pytest.approx(1 / 3, abs=1e-10)
    assert rep["moduli"]["exact"]["bulk"] == pytest.approx(
        rep["moduli"]["uniform_strain"]["bulk"], rel=1e-10
    )
    assert "poisson" in capsys.readouterr().out
    # the report is not overwritten without --overwrite
    assert main(["homogenize", str(path), "--json", str(tmp_path / "h.json")]) == 2
