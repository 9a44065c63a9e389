"""`jaxgran reproduce` end to end on a small packing: the JSON holds every table, the
numbers obey the identities they must, and an existing folder is not overwritten."""

import json

import pytest

from jaxgran.cli import main
from jaxgran.conventions import strain_labels, stress_labels


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("repro") / "out"
    rc = main(["reproduce", "--out", str(out), "--particles", "90", "--seed", "3", "--quiet"])
    assert rc == 0
    return out, json.loads((out / "results.json").read_text())


def test_json_holds_every_table(run):
    out, res = run
    for case in ("I", "II"):
        c = res["cases"][case]
        assert list(c["table1_applied_stress"]) == list(stress_labels(2))
        assert [e["strain_vector_entry"] for e in c["table2_strains_times_1e-4"].values()] == list(
            strain_labels(2)
        )
        assert len(c["table2_strains_times_1e-4"]) == 12
        assert set(c["table3"]["goodness_of_fit_R"]) == {"u_x", "u_y", "omega_z"}
        assert set(c["table3"]["work"]) >= {
            "stretch_springs",
            "rotation_springs",
            "total",
            "external_work",
        }
    import matplotlib.image as mpimg

    figures = [
        "figure2_packing.png",
        "figure3_contact_normals.png",
        "figure5_displacements_case_I.png",
        "figure6_displacements_case_II.png",
        "figure7_rotations_case_II.png",
    ]
    assert sorted(res["figures"]) == sorted(figures)
    for name in figures:  # a PNG that decodes to a drawn (not blank) figure
        img = mpimg.imread(out / name)
        assert min(img.shape[:2]) > 100 and float(img[..., :3].std()) > 0.01, name
    # tables.txt prints the JSON's numbers
    lines = (out / "tables.txt").read_text().splitlines()
    for k in ("stretch_springs", "total"):
        row = next(ln for ln in lines if ln.startswith(f"W {k}")).split()
        for col, case in ((2, "I"), (4, "II")):
            want = res["cases"][case]["table3"]["work"][k]["jaxgran"]
            assert float(row[col]) == pytest.approx(want, abs=6e-5), (k, case)
    row = next(ln for ln in lines if ln.startswith("sigma_xy")).split()
    assert float(row[1]) == pytest.approx(
        res["cases"]["I"]["table1_applied_stress"]["sigma_xy"]["jaxgran_applied"], abs=6e-5
    )


def test_numbers_obey_identities(run):
    _, res = run
    for case in ("I", "II"):
        c = res["cases"][case]
        for lab, e in c["table1_applied_stress"].items():
            # the loads reproduce Table 1 exactly, and contact-force stresses equal them
            assert e["jaxgran_applied"] == pytest.approx(e["paper"], abs=1e-9), lab
            assert e["jaxgran_from_contact_forces"] == pytest.approx(
                e["jaxgran_applied"], abs=1e-8
            ), lab
        w = c["table3"]["work"]
        assert w["total"]["jaxgran"] == pytest.approx(w["external_work"]["jaxgran"], rel=1e-9)
        assert c["discrete"]["relative_residual"] < 1e-10
        for k, e in c["table3"]["goodness_of_fit_R"].items():
            assert 0.0 <= e["jaxgran"] <= 1.0, k


def test_existing_output_is_not_overwritten(run, capsys):
    out, _ = run
    before = (out / "results.json").read_bytes()
    rc = main(["reproduce", "--out", str(out), "--particles", "90", "--quiet", "--no-figures"])
    assert rc == 2
    assert "--overwrite" in capsys.readouterr().err
    assert (out / "results.json").read_bytes() == before
