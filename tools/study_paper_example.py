"""Which set-up of the paper's example comes closest to the paper? Runs ``reproduce``
(no figures) for each variant and seed, prints one row each and writes
benchmarks/results/paper_example_variants.json.

Run: python tools/study_paper_example.py [--seeds 0 1 2 3 4] [--variants NAME ...]
(rows of the variants not run are kept from the existing JSON).

Criterion: the number of Table 2 entries with the paper's sign (of 48: two cases,
continuum and discrete fit), summed over the seeds; ties broken by the energies' mean
``|log(W / W_paper)|``.
"""

import argparse
import json
import math
import tempfile
import time
from pathlib import Path

from jaxgran.runtime import configure_xla_cpu

VARIANTS = {
    "equal, least norm": {"polydispersity": 0.0, "loads": "least_norm"},
    "equal, tributary": {"polydispersity": 0.0, "loads": "tributary"},
    "poly 0.1, least norm": {"polydispersity": 0.1, "loads": "least_norm"},
    "poly 0.2, least norm": {"polydispersity": 0.2, "loads": "least_norm"},
    "poly 0.2, tributary": {"polydispersity": 0.2, "loads": "tributary"},
    "bidisperse 1.2, least norm": {"polydispersity": 0.0, "size_ratio": 1.2, "loads": "least_norm"},
    "bidisperse 1.4, least norm": {"polydispersity": 0.0, "size_ratio": 1.4, "loads": "least_norm"},
    "bidisperse 1.4, tributary": {"polydispersity": 0.0, "size_ratio": 1.4, "loads": "tributary"},
    "equal, gap <= 0.05 r, least norm": {
        "polydispersity": 0.0,
        "gap_tolerance": 0.05,
        "loads": "least_norm",
    },
    "equal, forces only": {"polydispersity": 0.0, "loads": "forces_only"},
    "poly 0.2, forces only": {"polydispersity": 0.2, "loads": "forces_only"},
    "bidisperse 1.4, forces only": {
        "polydispersity": 0.0,
        "size_ratio": 1.4,
        "loads": "forces_only",
    },
}


def summarize(res: dict) -> dict:
    """The numbers of one run that the study compares."""
    ag = res["agreement"]
    pk = res["packing"]
    row = {
        "z": pk["mean_coordination"],
        "psi6_contacts": pk["fabric"]["psi6_contacts"],
        "psi6_particles": pk["fabric"]["psi6_particles"],
        "anisotropy_a": pk["fabric"]["anisotropy_a"],
        "signs": ag["sign_agreements"],
    }
    for c, a in ag["cases"].items():
        row[f"signs_{c}_C"] = a["table2"]["continuum"]["sign_agreements"]
        row[f"signs_{c}_D"] = a["table2"]["discrete_fit"]["sign_agreements"]
        row[f"W_{c}_ratio"] = a["table3"]["work_total_ratio_to_paper"]
        row[f"stretch_share_{c}"] = a["table3"]["stretch_fraction"]["jaxgran"]
        t3 = res["cases"][c]["table3"]["goodness_of_fit_R"]
        row[f"R_{c}_ux"] = t3["u_x"]["jaxgran"]
        row[f"R_{c}_uy"] = t3["u_y"]["jaxgran"]
        dvc = a["discrete_vs_continuum"]
        row[f"CvsD_{c}_all"] = dvc["all"]["jaxgran"]
        row[f"CvsD_{c}_eps"] = dvc["eps_ij"]["jaxgran"]
        row[f"CvsD_{c}_eps_paper"] = dvc["eps_ij"]["paper"]
        row[f"CvsD_{c}_all_paper"] = dvc["all"]["paper"]
    return row


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS))
    ap.add_argument("--out", default="benchmarks/results/paper_example_variants.json")
    args = ap.parse_args()
    configure_xla_cpu()
    from jaxgran.reproduce import reproduce

    out = Path(args.out)
    old = json.loads(out.read_text())["rows"] if out.exists() else []
    rows = [r for r in old if r["variant"] not in args.variants and r["variant"] in VARIANTS]
    head = (
        f"{'variant':34s}{'seed':>5s}{'psi6 c/p':>11s}{'a':>6s}{'signs':>6s}{'I C/D':>7s}"
        f"{'II C/D':>7s}{'W_I':>6s}{'W_II':>6s}{'R_I ux/uy':>11s}{'R_II ux/uy':>11s}"
        f"{'C-D eps I/II':>13s}{'C-D all I/II':>13s}"
    )
    print(head)
    with tempfile.TemporaryDirectory() as tmp:
        for name in args.variants:
            for seed in args.seeds:
                t = time.perf_counter()
                res = reproduce(
                    Path(tmp) / "run",
                    seed=seed,
                    overwrite=True,
                    figures=False,
                    progress=False,
                    **VARIANTS[name],
                )
                r = {"variant": name, "seed": seed, **summarize(res)}
                r["seconds"] = time.perf_counter() - t
                rows.append(r)
                print(
                    f"{name:34s}{seed:5d}{r['psi6_contacts']:6.2f}/{r['psi6_particles']:.2f}"
                    f"{r['anisotropy_a']:6.3f}{r['signs']:6d}"
                    f"{r['signs_I_C']:4d}/{r['signs_I_D']:<2d}{r['signs_II_C']:4d}/{r['signs_II_D']:<2d}"
                    f"{r['W_I_ratio']:6.2f}{r['W_II_ratio']:6.2f}"
                    f"{r['R_I_ux']:6.3f}/{r['R_I_uy']:.3f}{r['R_II_ux']:6.3f}/{r['R_II_uy']:.3f}"
                    f"{r['CvsD_I_eps']:7.2f}/{r['CvsD_II_eps']:.2f}"
                    f"{r['CvsD_I_all']:7.2f}/{r['CvsD_II_all']:.2f}",
                    flush=True,
                )
    rows.sort(key=lambda r: (list(VARIANTS).index(r["variant"]), r["seed"]))
    p = rows[0]
    print(
        f"paper: C-D eps I/II {p['CvsD_I_eps_paper']:.2f}/{p['CvsD_II_eps_paper']:.2f}, "
        f"all {p['CvsD_I_all_paper']:.2f}/{p['CvsD_II_all_paper']:.2f}; "
        "R_I 0.995/0.986, R_II 0.998/1.000"
    )
    ranking = []
    for name in dict.fromkeys(r["variant"] for r in rows):
        rs = [r for r in rows if r["variant"] == name]
        signs = sum(r["signs"] for r in rs)
        logw = sum(abs(math.log(r["W_I_ratio"])) + abs(math.log(r["W_II_ratio"])) for r in rs)
        ranking.append((-signs, logw / (2 * len(rs)), name))
    ranking.sort()
    print("ranking (signs summed over seeds, then mean |log W/W_paper|):")
    for neg, logw, name in ranking:
        print(f"  {name:34s} signs {-neg:4d}   mean |log W ratio| {logw:.3f}")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"rows": rows, "ranking": [r[2] for r in ranking]}, indent=2) + "\n")
    print("wrote", out)


if __name__ == "__main__":
    main()
