"""The command line: `jaxgran info` on a packing file, and errors as one clear line."""

import json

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
