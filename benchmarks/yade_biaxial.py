"""jaxgran's quasi-static load path against YADE on the same packing (issue 13, optional).

The comparison: a 3D periodic cell of frictional spheres under triaxial compression at
constant lateral stress (YADE is 3D; a one-layer cell of spheres with blocked out-of-plane
motion would compare a YADE set-up no one runs, so both codes run the 3D test -- jaxgran's
:func:`~jaxgran.incremental.triaxial` -- and the name says "biaxial" after the issue).

1. YADE (Debian's ``yade``, its own Python: ``benchmarks/yade_triax_script.py``) makes a
   periodic cloud of ``n`` spheres (radius 1 mm +-20 %), compacts it without friction to
   the pressure ``p`` = 100 kPa (PeriTriaxController, dynamic cell, Cundall damping 0.7)
   until its unbalanced force is below 1e-4, and writes the state (centres, radii, cell,
   contacts, forces, kn, ks, overlaps) in its layouts;
2. jaxgran reads that state (:func:`jaxgran.io.read_dem`): same positions, radii, contact
   forces; the law is built from the file's per-contact kn, ks
   (:func:`jaxgran.incremental.frictional_law_from_dem`, YADE's Ip2_FrictMat_FrictMat_
   FrictPhys: ``kn = 2 E R1 R2 / (R1 + R2)``, ``ks = 0.5 kn``) with ``mu = 0.5``; YADE's
   Law2_ScGeom_FrictPhys_CundallStrack has no rotation springs, jaxgran takes a token
   ``G = 1e-4 kn R^2`` (elastic, every rotation component): without it twisting about a
   contact normal and rolling without slip are mechanisms of the static problem (YADE's
   dynamics leave them to inertia and damping), and its couples are 1e-4 of ``f R``;
3. YADE switches friction on (``tan(phi) = mu``) and compresses the cell along z at the
   strain rate ``rate`` (inertial number ``rate d sqrt(rho/p)`` ~ 1e-4: quasi-static)
   holding the lateral stresses at ``-p``; jaxgran runs ``triaxial(strain, -p)`` in
   ``steps`` increments on the same state, to the same axial strain (Newton tolerance
   1e-6 of the load scale, far below YADE's unbalanced force 1e-4: at the default 1e-11
   two contacts of the 300-sphere cell kept flipping stick/slip at 0.68 % strain; to 1 %
   one run passed and one, with G changed by 1e-7 relative, diverged at 0.90 % with a
   thousand contacts flipping -- near the cell's limit state -- so the size stops at 0.8 %);
4. both curves (axial and lateral stress, volumetric strain against axial strain), the
   agreement measures (:func:`compare`) and the wall times (YADE's triaxial phase, one
   thread; jaxgran's path, first call with JIT compilation and a second call) go to
   ``benchmarks/results/yade_biaxial.json`` and ``yade_biaxial.png``.

What differs by construction: jaxgran's path is small-displacement (reference geometry,
the contacts of the file only); YADE updates the geometry, makes new contacts and rotates
the shear forces with the contact frame; its quasi-static state is approached by damped
dynamics at a finite strain rate. Both differ by O(strain) relative, so a few per cent at
1 % axial strain.

Usage::

    python benchmarks/yade_biaxial.py            # 300 spheres to 0.8 % axial strain
    python benchmarks/yade_biaxial.py --size small   # the test's: 64 spheres to 0.5 %

Needs ``yade`` on PATH (``apt-get install yade``); without it the script says so and exits
with status 2.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from jaxgran.incremental import frictional_law_from_dem, load_path, triaxial
from jaxgran.io import read_dem

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
YADE_SCRIPT = HERE / "yade_triax_script.py"

BASE = {
    "r": 1e-3, "fuzz": 0.2, "seed": 1, "young": 5e7, "poisson": 0.5, "density": 2600.0,
    "p": 1e5, "mu": 0.5, "dyn_cell": True, "compaction_rate": 10.0, "unbalanced": 1e-4,
    "stress_tol": 1e-4, "damping": 0.7, "dt_factor": 0.5, "max_compaction_steps": 100000,
    "lateral_rate": 1.0, "candidate_gap": 0.05, "newton_tol": 1e-6, "max_cuts": 10,
    "rotation_spring": 1e-4,
}  # fmt: skip
SIZES = {
    "small": {"n": 64, "strain": -0.005, "rate": 0.6, "steps": 10, "record": 100},
    "full": {"n": 300, "strain": -0.008, "rate": 0.3, "steps": 32, "record": 200},
}


def yade_executable() -> str | None:
    """The ``yade`` on PATH, or None."""
    return shutil.which("yade")


def parameters(size: str = "full", **override) -> dict:
    """The run's parameters; the cloud's box holds the spheres at a solid fraction 0.3."""
    par = {**BASE, **SIZES[size], **override}
    solid = par["n"] * 4.0 / 3.0 * math.pi * par["r"] ** 3 * (1 + par["fuzz"] ** 2)
    par.setdefault("box", (solid / 0.3) ** (1.0 / 3.0))
    return par


def run_yade(par: dict, folder: Path, timeout: float = 900.0) -> dict:
    """Run YADE's side in ``folder``: its curve (``yade_curve.json``) plus the process's
    wall time. Raises RuntimeError with YADE's last output lines when it fails."""
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "params.json").write_text(json.dumps({**par, "out": str(folder)}))
    cmd = [yade_executable() or "yade", "-n", "-x", "-j1", str(YADE_SCRIPT),
           str(folder / "params.json")]  # fmt: skip
    t0 = time.perf_counter()
    run = subprocess.run(cmd, cwd=folder, capture_output=True, text=True, timeout=timeout)
    wall = time.perf_counter() - t0
    curve = folder / "yade_curve.json"
    if run.returncode != 0 or not curve.exists():
        tail = "\n".join((run.stdout + run.stderr).strip().splitlines()[-15:])
        raise RuntimeError(f"yade failed (status {run.returncode}):\n{tail}")
    out = json.loads(curve.read_text())
    out["process_wall_s"] = wall
    return out


def run_jaxgran(folder: Path, par: dict, repeats: int = 2) -> dict:
    """jaxgran's path on the state YADE wrote: the curve and the wall times of ``repeats``
    calls (the first includes JIT compilation)."""
    state = read_dem(folder / "spheres.txt", contacts=folder / "contacts.txt")
    R = float(np.mean(np.asarray(state.packing.radii)))
    G = par["rotation_spring"] * float(np.mean(state.kn)) * R**2
    law = frictional_law_from_dem(state, mu=par["mu"], G=G)
    path = [triaxial(par["strain"], -par["p"], steps=par["steps"])]
    walls = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        res = load_path(state, law, path, tangent_steps=(), tol=par["newton_tol"],
                        max_cuts=par["max_cuts"])  # fmt: skip
        walls.append(time.perf_counter() - t0)
    resid = state.equilibrium_residuals()
    return {
        "strain": res.E[:, 2, 2].tolist(),
        "stress": res.sigma.tolist(),
        "volumetric_strain": res.volumetric_strain.tolist(),
        "sliding_fraction": res.sliding_fraction.tolist(),
        "open_fraction": res.open_fraction.tolist(),
        "balance_max": float(np.max(res.balance[1:])),
        "wall_s": walls,
        "particles": int(state.packing.num_particles),
        "contacts": int(state.packing.num_contacts),
        "equilibrium_residual_median": float(np.median(resid.relative[resid.scale > 0])),
        "equilibrium_residual_max": float(resid.relative.max()),
    }


def _deviator(stress) -> np.ndarray:
    s = np.asarray(stress)
    return 0.5 * (s[:, 0, 0] + s[:, 1, 1]) - s[:, 2, 2]  # compression positive


def compare(yade: dict, jg: dict, par: dict) -> dict:
    """Agreement measures, each relative to the scale it judges: the initial stresses
    (same state) relative to p; the lateral stresses held, relative to p; the secant
    modulus of q at a tenth of the axial strain and at its end, relative to YADE's; the
    deviator curve (YADE interpolated at jaxgran's strains) relative to YADE's largest q;
    the volumetric strain relative to the axial strain."""
    p, eps = par["p"], abs(par["strain"])
    ey, ej = -np.asarray(yade["strain"]), -np.asarray(jg["strain"])
    qy, qj = _deviator(yade["stress"]), _deviator(jg["stress"])
    qy_at = np.interp(ej, ey, qy)
    vy = np.sum(np.asarray(yade["trsf"]) - 1.0, axis=1)
    vy_at = np.interp(ej, ey, vy)
    sy, sj = np.asarray(yade["stress"]), np.asarray(jg["stress"])
    k1 = max(1, par["steps"] // 10)
    lat_j = np.abs(sj[:, [0, 1], [0, 1]] + p).max() / p
    lat_y = np.abs(sy[:, [0, 1], [0, 1]] + p).max() / p
    return {
        "initial_stress_difference": float(np.abs(sy[0] - sj[0]).max() / p),
        "lateral_stress_error_jaxgran": float(lat_j),
        "lateral_stress_error_yade": float(lat_y),
        "secant_strain_small": float(ej[k1]),
        "secant_modulus_small_jaxgran": float((qj[k1] - qj[0]) / ej[k1]),
        "secant_modulus_small_yade": float((qy_at[k1] - qy[0]) / ej[k1]),
        "secant_small_relative_difference": float(
            abs((qj[k1] - qj[0]) - (qy_at[k1] - qy[0])) / abs(qy_at[k1] - qy[0])
        ),
        "q_end_jaxgran": float(qj[-1]),
        "q_end_yade": float(qy_at[-1]),
        "q_end_relative_difference": float(abs(qj[-1] - qy_at[-1]) / abs(qy_at[-1])),
        "q_curve_max_difference_over_q_max": float(np.abs(qj - qy_at).max() / np.abs(qy).max()),
        "volumetric_max_difference_over_axial_strain": float(np.abs(jg["volumetric_strain"]
                                                                    - vy_at).max() / eps),
        "strain_end_yade": float(-ey[-1]),
    }  # fmt: skip


def plot(yade: dict, jg: dict, par: dict, path: Path) -> None:
    """Side by side: deviator and lateral stress (kPa), volumetric strain (%), against the
    axial strain (%), both codes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ey, ej = -100 * np.asarray(yade["strain"]), -100 * np.asarray(jg["strain"])
    sy, sj = np.asarray(yade["stress"]), np.asarray(jg["stress"])
    fig, ax = plt.subplots(1, 2, figsize=(11, 4.2))
    ax[0].plot(ey, -sy[:, 2, 2] / 1e3, "-", color="C0", label="YADE  -sigma_zz")
    ax[0].plot(ej, -sj[:, 2, 2] / 1e3, "o", color="C1", ms=4, label="jaxgran  -sigma_zz")
    ax[0].plot(ey, -0.5 * (sy[:, 0, 0] + sy[:, 1, 1]) / 1e3, "-", color="C2",
               label="YADE  -(sigma_xx+sigma_yy)/2")  # fmt: skip
    ax[0].plot(ej, -0.5 * (sj[:, 0, 0] + sj[:, 1, 1]) / 1e3, "x", color="C3", ms=4,
               label="jaxgran  -(sigma_xx+sigma_yy)/2")  # fmt: skip
    ax[0].set_xlabel("axial strain -E_zz (%)")
    ax[0].set_ylabel("stress, compression positive (kPa)")
    ax[0].legend(fontsize=8)
    vy = 100 * np.sum(np.asarray(yade["trsf"]) - 1.0, axis=1)
    ax[1].plot(ey, vy, "-", color="C0", label="YADE")
    ax[1].plot(ej, 100 * np.asarray(jg["volumetric_strain"]), "o", color="C1", ms=4,
               label="jaxgran")  # fmt: skip
    ax[1].set_xlabel("axial strain -E_zz (%)")
    ax[1].set_ylabel("volumetric strain tr E (%, extension positive)")
    ax[1].legend(fontsize=8)
    fig.suptitle(f"triaxial compression at lateral stress {par['p'] / 1e3:g} kPa: "
                 f"{jg['particles']} spheres, mu = {par['mu']}")  # fmt: skip
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run(size: str = "full", folder: Path | None = None, repeats: int = 2, **override) -> dict:
    """Both codes on one state; the report (curves, measures, wall times; ``repeats``
    calls of jaxgran's path)."""
    par = parameters(size, **override)
    with tempfile.TemporaryDirectory(prefix="jaxgran_yade_") as tmp:
        work = Path(tmp) if folder is None else Path(folder)
        yade = run_yade(par, work)
        jg = run_jaxgran(work, par, repeats=repeats)
    t_y = yade["wall_s"]
    version = subprocess.run([yade_executable() or "yade", "--version"], capture_output=True,
                             text=True).stdout.strip().splitlines()  # fmt: skip
    return {
        "parameters": par,
        "yade": yade,
        "jaxgran": jg,
        "comparison": compare(yade, jg, par),
        "wall": {
            "yade_triaxial_s": t_y,
            "yade_process_s": yade["process_wall_s"],
            "jaxgran_first_s": jg["wall_s"][0],
            "jaxgran_second_s": jg["wall_s"][-1],
            "ratio_jaxgran_first_over_yade": jg["wall_s"][0] / t_y,
            "ratio_jaxgran_second_over_yade": jg["wall_s"][-1] / t_y,
        },
        "machine": {
            "platform": platform.platform(),
            "cpus": os.cpu_count(),
            "load_average": os.getloadavg(),
            "yade": version[-1] if version else None,
            "yade_threads": 1,
            "python": sys.version.split()[0],
        },
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", choices=sorted(SIZES), default="full")
    ap.add_argument("--n", type=int, help="spheres (default: the size's)")
    ap.add_argument("--folder", help="keep YADE's files here (default: a temporary folder)")
    args = ap.parse_args(argv)
    if yade_executable() is None:
        print("yade is not on PATH: apt-get install yade (the comparison is optional)")
        return 2
    over = {} if args.n is None else {"n": args.n}
    rep = run(args.size, folder=args.folder, **over)
    RESULTS.mkdir(exist_ok=True)
    name = "yade_biaxial" if args.size == "full" and not over else f"yade_biaxial_{args.size}"
    (RESULTS / f"{name}.json").write_text(json.dumps(rep, indent=1))
    plot(rep["yade"], rep["jaxgran"], rep["parameters"], RESULTS / f"{name}.png")
    c, w = rep["comparison"], rep["wall"]
    print(f"{rep['jaxgran']['particles']} spheres, {rep['jaxgran']['contacts']} contacts, "
          f"axial strain {rep['parameters']['strain']}")  # fmt: skip
    for k, v in c.items():
        print(f"  {k:48s} {v: .4g}")
    for k, v in w.items():
        print(f"  {k:48s} {v: .4g}")
    print(f"  load average {rep['machine']['load_average']}; wrote {RESULTS / name}.json, .png")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
