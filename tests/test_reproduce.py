"""`jaxgran reproduce` end to end on a small packing: the JSON holds every table, the
numbers obey the identities they must, and an existing folder is not overwritten."""

import json
import re

import numpy as np
import pytest

from jaxgran.cli import main
from jaxgran.cli import reproduce as cli_reproduce
from jaxgran.conventions import strain_labels, stress_labels
from jaxgran.paper import EXAMPLE
from jaxgran.reproduce import DEFAULTS, paper_work_check, reproduce


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("repro") / "out"
    # the former default set-up (equal disks, least-norm loads), through the CLI's options
    argv = ["reproduce", "--out", str(out), "--particles", "90", "--seed", "3", "--quiet"]
    rc = main([*argv, "--polydispersity", "0", "--loads", "least_norm"])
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


def test_cli_options_select_the_variant(run):
    _, res = run
    assert res["loads_method"] == "least_norm"
    fb = res["packing"]["fabric"]
    assert set(fb) >= {"anisotropy_a", "psi6_contacts", "psi6_particles"}


def test_tables_print_the_agreement(run):
    out, res = run
    text = (out / "tables.txt").read_text()
    ag = res["agreement"]
    assert f"Agreement with the paper (signs of Table 2: {ag['sign_agreements']} of 48)" in text
    for c in ("I", "II"):
        n = ag["cases"][c]["table2"]["continuum"]["sign_agreements"]
        assert f"{n}/12" in text
    fb = res["packing"]["fabric"]
    assert f"psi6 = {fb['psi6_contacts']:.3f} over contacts" in text


def test_existing_output_is_not_overwritten(run, capsys):
    out, _ = run
    before = (out / "results.json").read_bytes()
    rc = main(["reproduce", "--out", str(out), "--particles", "90", "--quiet", "--no-figures"])
    assert rc == 2
    assert "--overwrite" in capsys.readouterr().err
    assert (out / "results.json").read_bytes() == before


def test_steps_reach_the_callback_and_nothing_is_printed(tmp_path, capsys):
    events = []
    res = reproduce(tmp_path / "out", n_particles=90, seed=3, figures=False, progress=events.append)
    assert capsys.readouterr() == ("", "")  # the library writes nothing itself
    steps = [e for e in events if not e.finished]
    assert [e.done for e in steps] == list(range(1, 7)) and {e.total for e in events} == {6}
    assert {e.task for e in events} == {"reproduce"} and events[-1].finished
    assert steps[0].message == res["packing"]["generator"]
    assert steps[-1].message.startswith("wrote ") and "results.json" in steps[-1].message
    assert all(b.elapsed >= a.elapsed for a, b in zip(events, events[1:], strict=False))


def test_cli_step_lines_on_a_terminal(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(cli_reproduce, "progress", lambda args: True)  # as on a terminal
    argv = ["reproduce", "--out", str(tmp_path / "o"), "--particles", "90", "--no-figures"]
    assert main(argv) == 0
    out, err = capsys.readouterr()
    lines = err.splitlines()
    assert len(lines) == 6, err
    for i, ln in enumerate(lines, 1):  # `[3/6]    1.2 s  case I: ...`, as before issue 11
        assert re.fullmatch(rf"\[{i}/6\] [ \d]{{3}}\d\.\d s  \S.*", ln), ln
    assert lines[-1].endswith("tables.txt") and "Table 1" in out


# --------------------------------------------------------------------------- the default run
# The README ("The paper's example, and what differs") states these for the default set-up
# (276 disks, radii 0.25 in +- 20 %, seed 0, forces only on the boundary particles). The
# bounds hold for every seed 0-4 of tools/study_paper_example.py, so that they do not hang
# on the exact packing (a CPU with other round-off may jam another one).


@pytest.fixture(scope="module")
def default(tmp_path_factory):
    out = tmp_path_factory.mktemp("default") / "out"
    return reproduce(out, figures=False, progress=False)


def test_default_is_the_studied_set_up(default):
    assert default["loads_method"] == DEFAULTS["loads"] == "forces_only"
    assert DEFAULTS["polydispersity"] == 0.2
    assert "radius 0.25" in default["packing"]["generator"]
    assert default["packing"]["particles"] == EXAMPLE["particles"]
    assert abs(default["packing"]["mean_coordination"] - 5.03) < 2.0 / EXAMPLE["particles"]
    for c in ("I", "II"):  # forces only: the fixed particle carries V (sigma_xy - sigma_yx)
        t1 = default["cases"][c]["table1_applied_stress"]
        net = default["packing"]["volume"] * (t1["sigma_xy"]["paper"] - t1["sigma_yx"]["paper"])
        disc = default["cases"][c]["discrete"]
        assert disc["loads_net_moment"][0] == pytest.approx(net, rel=1e-9, abs=1e-12)
        assert disc["reaction_at_reference"][2] == pytest.approx(-net, rel=1e-6)


def test_default_fabric_is_random_and_isotropic(default):
    fb = default["packing"]["fabric"]
    M = default["packing"]["contacts"]
    # README: psi6 0.07-0.12 over contacts, a 0.008-0.021, psi6 0.62-0.68 per particle;
    # random normals give psi6 and a/2 of order 1/sqrt(M) = 0.038; equal disks 0.83-0.94
    # per particle
    assert fb["psi6_contacts"] < 6.0 / np.sqrt(M)
    assert fb["anisotropy_a"] < 2.0 * 6.0 / np.sqrt(M)
    assert fb["psi6_particles"] < 0.75


def test_default_agreement_with_the_paper(default):
    ag = default["agreement"]
    assert ag["of"] == 48
    assert ag["sign_agreements"] >= 40  # README: 48 for seed 0, 40-48 over seeds 0-4
    I, II = ag["cases"]["I"], ag["cases"]["II"]
    for a in (I, II):
        assert a["table1_max_abs_difference"] < 1e-9
    # README: total work / paper 0.69-0.75 (I), 0.90-1.09 (II)
    assert 0.6 < I["table3"]["work_total_ratio_to_paper"] < 0.85
    assert 0.8 < II["table3"]["work_total_ratio_to_paper"] < 1.2
    # README: stretch share 0.99 (I; paper 0.995) and 0.80-0.83 (II; paper 0.963)
    assert I["table3"]["stretch_fraction"]["jaxgran"] > 0.98
    assert 0.75 < II["table3"]["stretch_fraction"]["jaxgran"] < 0.9
    # README: R(u) 0.96-0.995 in case I, above 0.999 in case II (paper 0.986-0.9995)
    R = {c: default["cases"][c]["table3"]["goodness_of_fit_R"] for c in ("I", "II")}
    assert all(0.95 < R["I"][k]["jaxgran"] < 1.0 for k in ("u_x", "u_y"))
    assert all(0.995 < R["II"][k]["jaxgran"] <= 1.0 for k in ("u_x", "u_y"))
    # discrete vs continuum, first-order strains, case I: README 0.16-0.21 (paper 0.14)
    assert I["discrete_vs_continuum"]["eps_ij"]["jaxgran"] < 0.25


def test_agreement_numbers_are_those_of_the_tables(default):
    for c, case in default["cases"].items():
        a = default["agreement"]["cases"][c]
        t2 = case["table2_strains_times_1e-4"]
        for col, key in (
            ("continuum", "jaxgran_continuum"),
            ("discrete_fit", "jaxgran_discrete_fit"),
        ):
            paper = "paper_" + col.split("_")[0]
            signs = sum((e[key] > 0) == (e[paper] > 0) for e in t2.values())
            assert a["table2"][col]["sign_agreements"] == signs
            for row, e in t2.items():
                assert a["table2"][col]["ratio_to_paper"][row] == pytest.approx(e[key] / e[paper])
        e = t2["eps_yy"]
        pc, pd = e["paper_continuum"], e["paper_discrete"]
        # the paper's case I eps_yy: 13.96 vs 15.84, about 12 %
        assert a["discrete_vs_continuum"]["rows"]["eps_yy"]["paper"] == pytest.approx(
            abs(pc - pd) / abs(pd)
        )
    assert default["agreement"]["cases"]["I"]["discrete_vs_continuum"]["rows"]["eps_yy"][
        "paper"
    ] == pytest.approx(0.12, abs=0.01)


def test_paper_work_is_about_V_sigma_eps_not_half():
    # README: the paper's Table 3 work is V {sigma}.{eps} of its Tables 1-2 (discrete column,
    # V = 7 x 8.1 in) to within 10 %, twice the strain energy of linear springs
    for c, row in paper_work_check().items():
        assert 0.9 < row["V_sigma_eps_discrete"] / row["work_total"] < 1.1, c
