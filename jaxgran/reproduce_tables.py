"""The paper's Tables 1-3 in ``jaxgran reproduce``: Table 2's quantities, the agreement of
a run with the paper as numbers (:func:`agreement`), the paper's own tables checked against
each other (:func:`paper_work_check`) and the tables as text (:func:`format_tables`).
"""

from __future__ import annotations

import numpy as np

from .conventions import float64
from .kinematics import fields_from_strain
from .loads import stress_from_table
from .paper import EXAMPLE, paper_tables
from .stress import paper_to_conjugate

__all__ = [
    "CASES",
    "TABLE2_GROUPS",
    "TABLE2_ROWS",
    "agreement",
    "format_tables",
    "paper_work_check",
    "table2_quantities",
]

CASES = ("I", "II")

TABLE2_GROUPS = {"eps_ij": slice(0, 4), "u_i,jk": slice(4, 10), "kappa_zi": slice(10, 12)}
"""Table 2's rows by kind: first-order strain, second derivatives, rotation gradient."""

TABLE2_ROWS = (
    "eps_xx", "eps_xy", "eps_yx", "eps_yy",
    "u_x,xx", "u_x,xy", "u_x,yy", "u_y,xx", "u_y,xy", "u_y,yy",
    "kappa_zx", "kappa_zy",
)  # fmt: skip
"""Table 2's quantities as the paper's text names them: the micro-strain eps_ij (e.g.
``eps_xy = u_x,y + omega_z``), the second derivatives of the displacement ``u_i,jk``
(obtained from eqns 26-27 -- the text says so) and the rotation gradient."""


@float64
def table2_quantities(eps) -> np.ndarray:
    """The 12 quantities of Table 2 (``TABLE2_ROWS``) from a 2D strain vector (12,):
    ``u_i,jk = eps_ijk - e_ijz kappa_zk - e_ikz kappa_zj`` (true second derivatives; the
    paper's eqn 69 writes the x^2 coefficient as u_x,xx, which may hide a factor 2)."""
    eps = np.asarray(eps, dtype=np.float64)
    h = np.asarray(fields_from_strain(eps, 2).hess_u)
    second = [h[i, j, k] for i in range(2) for (j, k) in ((0, 0), (0, 1), (1, 1))]
    return np.concatenate([eps[:4], second, eps[10:]])


def _relative_difference(cont, disc) -> float:
    """``||C - D|| / ||D||``: the continuum strains against the discrete fit's."""
    c, d = np.asarray(cont, dtype=np.float64), np.asarray(disc, dtype=np.float64)
    return float(np.linalg.norm(c - d) / max(np.linalg.norm(d), 1e-300))


def _sign_agreements(ours, paper) -> int:
    """How many entries have the paper's sign."""
    return int(np.sum(np.sign(np.asarray(ours)) == np.sign(np.asarray(paper))))


def _case_agreement(case: dict) -> dict:
    """Agreement of one loading case with the paper (see :func:`agreement`)."""
    t1 = case["table1_applied_stress"]
    t2 = case["table2_strains_times_1e-4"]
    rows = list(t2)
    keys = ("jaxgran_continuum", "jaxgran_discrete_fit", "paper_continuum", "paper_discrete")
    C, D, PC, PD = (np.array([t2[r][k] for r in rows]) for k in keys)
    table2 = {}
    for name, ours, paper in (("continuum", C, PC), ("discrete_fit", D, PD)):
        table2[name] = {
            "sign_agreements": _sign_agreements(ours, paper),
            "of": len(rows),
            "ratio_to_paper": {r: float(o / p) for r, o, p in zip(rows, ours, paper, strict=True)},
            "median_ratio_eps_ij": float(np.median(ours[:4] / paper[:4])),
        }
    groups = dict(TABLE2_GROUPS, all=slice(0, len(rows)))
    dvc = {
        g: {
            "jaxgran": _relative_difference(C[sl], D[sl]),
            "paper": _relative_difference(PC[sl], PD[sl]),
        }
        for g, sl in groups.items()
    }
    dvc["rows"] = {
        r: {
            "jaxgran": float(abs(C[i] - D[i]) / max(abs(D[i]), 1e-300)),
            "paper": float(abs(PC[i] - PD[i]) / max(abs(PD[i]), 1e-300)),
        }
        for i, r in enumerate(rows)
    }
    t3 = case["table3"]
    w = t3["work"]
    return {
        "table1_max_abs_difference": max(
            abs(e["jaxgran_applied"] - e["paper"]) for e in t1.values()
        ),
        "table2": table2,
        "discrete_vs_continuum": dvc,
        "table3": {
            "R_ratio_to_paper": {
                k: e["jaxgran"] / e["paper"] for k, e in t3["goodness_of_fit_R"].items()
            },
            "work_total_ratio_to_paper": w["total"]["jaxgran"] / w["total"]["paper"],
            "stretch_fraction": {
                "jaxgran": w["stretch_springs"]["jaxgran"] / w["total"]["jaxgran"],
                "paper": w["stretch_springs"]["paper"] / w["total"]["paper"],
            },
        },
    }


@float64
def paper_work_check() -> dict:
    """The paper's own Tables 1-3 against each other: for each case, ``V {sigma}.{eps}``
    with Table 1's stresses (conjugate vector), Table 2's strains (continuum and discrete
    columns, read as :data:`TABLE2_ROWS`) and V the stated 7 x 8.1 in box, beside Table 3's
    total work. The strain energy of linear springs is half of it, ``W = V {sigma}.{eps} /
    2`` (eqn 68; ``W = 1/2 sum f.u`` of the loads)."""
    tables = paper_tables()
    t1, t2 = tables["table1_applied_stress"], tables["table2_strains_times_1e-4"]
    V = float(np.prod(EXAMPLE["box"]))
    # table2_quantities is linear in the strain vector: invert it column by column
    A = np.stack([table2_quantities(e) for e in np.eye(len(TABLE2_ROWS))], axis=1)
    out = {}
    for c in CASES:
        target = stress_from_table(dict(zip(t1["rows"], t1[f"case_{c}"], strict=True)), 2)
        sig = np.asarray(paper_to_conjugate(target))
        row = {"V": V, "work_total": tables["table3"]["work_lb_in"][f"case_{c}"][2]}
        for col in ("continuum", "discrete"):
            eps = np.linalg.solve(A, 1e-4 * np.asarray(t2[f"case_{c}_{col}"]))
            row[f"V_sigma_eps_{col}"] = float(V * sig @ eps)
        out[c] = row
    return out


def agreement(results: dict) -> dict:
    """The run's agreement with the paper, as numbers, from ``results`` (Tables 1-3 beside
    the paper's values, as :func:`reproduce` stores them):

    * Table 1: the largest ``|applied - paper|`` (the loads reproduce it exactly);
    * Table 2, continuum and discrete fit: how many of the 12 entries have the paper's sign,
      each entry's ratio to the paper's, and the median ratio of the four ``eps_ij``;
    * discrete vs continuum: ``||C - D|| / ||D||`` over each kind of row
      (:data:`TABLE2_GROUPS`) and all rows, and ``|C - D| / |D|`` row by row, beside the
      same numbers of the paper's Table 2 (e.g. case I ``eps_yy``: the paper's 13.96 vs
      15.84 differ by 12 %);
    * Table 3: ``R`` over the paper's, total work over the paper's, the stretch springs'
      share of the work beside the paper's;
    * ``sign_agreements``: the total over both cases and both columns, ``of`` 48.
    """
    cases = {c: _case_agreement(results["cases"][c]) for c in results["cases"]}
    total = sum(a["table2"][k]["sign_agreements"] for a in cases.values() for k in a["table2"])
    of = sum(a["table2"][k]["of"] for a in cases.values() for k in a["table2"])
    return {
        "cases": cases,
        "sign_agreements": total,
        "of": of,
        "paper_work_check": paper_work_check(),
    }


# --------------------------------------------------------------------------- text


def format_tables(results: dict) -> str:
    """Tables 1, 2 and 3 of the run beside the paper's values, as text."""
    lines = []
    pk = results["packing"]
    lines.append("jaxgran reproduce: Chang & Liao (1990), section 4")
    if "generator" in pk:
        lines.append(pk["generator"])
    lines.append(
        f"packing: {pk['particles']} particles, {pk['contacts']} contacts, "
        f"z = {pk['mean_coordination']:.3f}, V = {pk['volume']:.4g}"
    )
    if "fabric" in pk:
        fb = pk["fabric"]
        lines.append(
            f"fabric: anisotropy a = {fb['anisotropy_a']:.3f} (0 isotropic), six-fold order "
            f"psi6 = {fb['psi6_contacts']:.3f} over contacts, {fb['psi6_particles']:.3f} per "
            "particle (1 hexagonal, 0 square)"
        )
    sc = results["spring_constants"]
    lines.append(f"springs: kn = {sc['kn']:g}, ks = {sc['ks']:g}, G = {sc['G']:g}")
    if "loads_method" in results:
        lines.append(f"loads: {results['loads_method']}")
    lines.append("")
    lines.append("Table 1. Applied stress (applied = this run's loads; paper = Table 1)")
    lines.append(
        f"{'':10s}" + "".join(f"{'case ' + c + ' applied':>16s}{'paper':>10s}" for c in CASES)
    )
    for lab in results["stress_labels"]:
        row = f"{lab:10s}"
        for c in CASES:
            e = results["cases"][c]["table1_applied_stress"][lab]
            row += f"{e['jaxgran_applied']:16.4f}{e['paper']:10.4f}"
        lines.append(row)
    lines.append("")
    lines.append(
        "Table 2. Strains x 1e-4: continuum (C) and discrete fit (D); paper values in brackets"
    )
    lines.append(
        f"{'':10s}{'paper row':>18s}"
        + "".join(f"{c + ' C':>9s}{'[paper]':>9s}{c + ' D':>9s}{'[paper]':>9s}" for c in CASES)
    )
    for lab in TABLE2_ROWS:
        e0 = results["cases"]["I"]["table2_strains_times_1e-4"][lab]
        row = f"{lab:10s}{e0['paper_label']:>18s}"
        for c in CASES:
            e = results["cases"][c]["table2_strains_times_1e-4"][lab]
            row += (
                f"{e['jaxgran_continuum']:9.2f}{e['paper_continuum']:9.2f}"
                f"{e['jaxgran_discrete_fit']:9.2f}{e['paper_discrete']:9.2f}"
            )
        lines.append(row)
    lines.append("")
    lines.append("Table 3. Goodness of fit R and work done")
    lines.append(f"{'':18s}" + "".join(f"{'case ' + c:>12s}{'paper':>10s}" for c in CASES))
    for k in ("u_x", "u_y", "omega_z"):
        row = f"R {k:16s}"
        for c in CASES:
            e = results["cases"][c]["table3"]["goodness_of_fit_R"][k]
            row += f"{e['jaxgran']:12.4f}{e['paper']:10.4f}"
        lines.append(row)
    for k in ("stretch_springs", "rotation_springs", "total"):
        row = f"W {k:16s}"
        for c in CASES:
            e = results["cases"][c]["table3"]["work"][k]
            row += f"{e['jaxgran']:12.4f}{e['paper']:10.4f}"
        lines.append(row)
    row = f"{'external work':18s}"
    for c in CASES:
        row += f"{results['cases'][c]['table3']['work']['external_work']['jaxgran']:12.4f}{'':10s}"
    lines.append(row)
    if "agreement" in results:
        lines.append("")
        lines.extend(_format_agreement(results["agreement"]))
    return "\n".join(lines) + "\n"


def _format_agreement(ag: dict) -> list[str]:
    """The agreement section of :func:`format_tables`."""
    cs = ag["cases"]
    lines = [
        f"Agreement with the paper (signs of Table 2: {ag['sign_agreements']} of {ag['of']})",
        f"{'':48s}" + "".join(f"{'case ' + c:>16s}" for c in cs),
    ]

    def row(label, fn):
        lines.append(f"{label:48s}" + "".join(f"{fn(a):>16s}" for a in cs.values()))

    row("Table 1: max |applied - paper|", lambda a: f"{a['table1_max_abs_difference']:.1e}")
    for k, name in (("continuum", "continuum"), ("discrete_fit", "discrete fit")):
        row(
            f"Table 2: signs as the paper's, {name}",
            lambda a, k=k: f"{a['table2'][k]['sign_agreements']}/{a['table2'][k]['of']}",
        )
        row(
            f"Table 2: median ratio to paper, eps_ij, {name}",
            lambda a, k=k: f"{a['table2'][k]['median_ratio_eps_ij']:.2f}",
        )
    for g in (*TABLE2_GROUPS, "all"):
        row(
            f"||C - D|| / ||D||, {g} [paper]",
            lambda a, g=g: (
                f"{a['discrete_vs_continuum'][g]['jaxgran']:.2f} "
                f"[{a['discrete_vs_continuum'][g]['paper']:.2f}]"
            ),
        )
    row(
        "|C - D| / |D|, eps_yy [paper]",
        lambda a: (
            f"{a['discrete_vs_continuum']['rows']['eps_yy']['jaxgran']:.2f} "
            f"[{a['discrete_vs_continuum']['rows']['eps_yy']['paper']:.2f}]"
        ),
    )
    for k in ("u_x", "u_y", "omega_z"):
        row(f"Table 3: R {k} / paper", lambda a, k=k: f"{a['table3']['R_ratio_to_paper'][k]:.3f}")
    row("Table 3: total work / paper", lambda a: f"{a['table3']['work_total_ratio_to_paper']:.3f}")
    row(
        "Table 3: stretch share of work [paper]",
        lambda a: (
            f"{a['table3']['stretch_fraction']['jaxgran']:.3f} "
            f"[{a['table3']['stretch_fraction']['paper']:.3f}]"
        ),
    )
    pw = ag["paper_work_check"]
    label = "paper's own V {sigma}.{eps} (D) / its work"
    ratios = [pw[c]["V_sigma_eps_discrete"] / pw[c]["work_total"] for c in cs]
    lines.append(f"{label:48s}" + "".join(f"{v:>16.3f}" for v in ratios))
    return lines
