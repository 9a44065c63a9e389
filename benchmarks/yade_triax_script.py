"""The YADE side of benchmarks/yade_biaxial.py: run by YADE's own Python,
``yade -n -x -j1 benchmarks/yade_triax_script.py PARAMS.json`` (Debian's ``yade``, 2023.02a).

Reads the parameters (JSON) and, in the folder ``out`` they name:

1. makes a periodic cloud of ``n`` spheres (radius ``r`` +-``fuzz``, seed) and compacts it
   isotropically to the pressure ``p`` without friction (PeriTriaxController, stress
   control on the three axes, Cundall damping), then relaxes it until YADE's unbalanced
   force is below ``unbalanced``;
2. writes the state in the layouts jaxgran reads (:mod:`jaxgran.io.yade`): ``spheres.txt``
   (``#format x_y_z_r``, wrapped centres, ``# PERIODIC::`` the nine numbers of
   ``O.cell.hSize`` row by row) and ``contacts.txt`` (ids, normal, contact point,
   normalForce, shearForce, kn, ks, the penetration depth); with ``candidate_gap`` > 0 also
   the pairs apart by less than ``candidate_gap`` mean radii (no force, a negative
   overlap, YADE's kn and ks of a new contact): jaxgran's candidate contacts, which form
   when the gap closes, as YADE's collider makes new contacts;
3. switches friction on (``tan(phi) = mu``, on the materials and every interaction), resets
   the cell's transformation and compresses along z at the strain rate ``rate`` to the
   axial strain ``strain`` (negative: compression) holding the lateral stresses ``-p``
   (PeriTriaxController: stress control on x and y, strain control on z), recording the
   axial strain ``trsf_zz - 1`` and the Love-Weber stress (``utils.getStress``, tension
   positive as jaxgran) every ``record`` steps;
4. writes ``yade_curve.json`` (strain, stress tensors, unbalanced force, the triaxial
   phase's wall time, steps, time step).

The law is YADE's linear Coulomb contact: FrictMat, Ip2_FrictMat_FrictMat_FrictPhys
(``kn = 2 E R1 R2 / (R1 + R2)``, ``ks = poisson kn``) and Law2_ScGeom_FrictPhys_CundallStrack.
"""

import json
import math
import sys
import time

from yade import Matrix3, Vector3, pack, utils  # noqa: F401  (YADE's Python only)

P = json.load(open(sys.argv[-1]))
OUT = P["out"]

O.periodic = True  # noqa: F821  (O and the engines are YADE's builtins)
L = P["box"]
O.cell.hSize = Matrix3(L, 0, 0, 0, L, 0, 0, 0, L)  # noqa: F821
mat = O.materials.append(  # noqa: F821
    FrictMat(young=P["young"], poisson=P["poisson"], frictionAngle=0.0, density=P["density"])  # noqa: F821
)
sp = pack.SpherePack()
sp.makeCloud((0, 0, 0), (L, L, L), rMean=P["r"], rRelFuzz=P["fuzz"], num=P["n"], periodic=True,
             seed=P["seed"])  # fmt: skip
sp.toSimulation(material=mat)

O.engines = [  # noqa: F821
    ForceResetter(),  # noqa: F821
    InsertionSortCollider([Bo1_Sphere_Aabb()]),  # noqa: F821
    InteractionLoop(  # noqa: F821
        [Ig2_Sphere_Sphere_ScGeom()],  # noqa: F821
        [Ip2_FrictMat_FrictMat_FrictPhys()],  # noqa: F821
        [Law2_ScGeom_FrictPhys_CundallStrack()],  # noqa: F821
    ),
    PeriTriaxController(  # noqa: F821
        label="triax",
        goal=(-P["p"], -P["p"], -P["p"]),
        stressMask=7,
        dynCell=P["dyn_cell"],
        maxStrainRate=(P["compaction_rate"],) * 3,
        maxUnbalanced=1e-2,
        relStressTol=1e-2,
        doneHook="O.pause()",
    ),
    NewtonIntegrator(damping=P["damping"], label="newton"),  # noqa: F821
]
if P.get("cell_mass"):
    triax.mass = P["cell_mass"]  # noqa: F821
O.dt = P["dt_factor"] * utils.PWaveTimeStep()  # noqa: F821

t0 = time.time()
O.run(P["max_compaction_steps"], True)  # noqa: F821  (fast, to 1% of p)
triax.maxUnbalanced, triax.relStressTol = P["unbalanced"], P["stress_tol"]  # noqa: F821
triax.maxStrainRate = (0.1 * P["compaction_rate"],) * 3  # noqa: F821
O.run(P["max_compaction_steps"], True)  # noqa: F821  (slow, to the balance asked)
compaction = {"steps": O.iter, "wall_s": time.time() - t0,  # noqa: F821
              "unbalanced": utils.unbalancedForce(), "stress": [list(r) for r in utils.getStress()]}  # fmt: skip


def real():
    return [i for i in O.interactions if i.isReal]  # noqa: F821


with open(f"{OUT}/spheres.txt", "w") as out:
    h = O.cell.hSize  # noqa: F821
    out.write("#format x_y_z_r\n")
    out.write(
        "# PERIODIC:: " + " ".join(repr(float(h[i, j])) for i in range(3) for j in range(3)) + "\n"
    )
    for b in O.bodies:  # noqa: F821
        x = O.cell.wrap(b.state.pos)  # noqa: F821
        out.write(" ".join(repr(float(v)) for v in (*x, b.shape.radius)) + "\n")


def candidates(gap):
    """Pairs not in contact with a gap below ``gap``: (id1, id2, normal, point, gap)."""
    real_pairs = {(min(i.id1, i.id2), max(i.id1, i.id2)) for i in real()}
    h = O.cell.hSize  # noqa: F821
    size = [h[k, k] for k in range(3)]  # an orthogonal cell (PeriTriaxController's)
    bodies = list(O.bodies)  # noqa: F821
    pos = [O.cell.wrap(b.state.pos) for b in bodies]  # noqa: F821
    out = []
    for a in range(len(bodies)):
        for b in range(a + 1, len(bodies)):
            d = [pos[b][k] - pos[a][k] for k in range(3)]
            d = [d[k] - size[k] * round(d[k] / size[k]) for k in range(3)]
            dist = math.sqrt(sum(v * v for v in d))
            ra, rb = bodies[a].shape.radius, bodies[b].shape.radius
            g = dist - ra - rb
            if (a, b) in real_pairs or g >= gap:
                continue
            n = [v / dist for v in d]
            cp = [pos[a][k] + (ra + 0.5 * g) * n[k] for k in range(3)]
            out.append((a, b, n, cp, g, ra, rb))
    return out


with open(f"{OUT}/contacts.txt", "w") as out:
    out.write("#format id1 id2 nx ny nz cpx cpy cpz fnx fny fnz fsx fsy fsz kn ks delta\n")
    for i in real():
        g, p = i.geom, i.phys
        vals = (*g.normal, *g.contactPoint, *p.normalForce, *p.shearForce, p.kn, p.ks,
                g.penetrationDepth)  # fmt: skip
        out.write(f"{i.id1} {i.id2} " + " ".join(repr(float(v)) for v in vals) + "\n")
    E = P["young"]
    for a, b, n, cp, g, ra, rb in candidates(P.get("candidate_gap", 0.0) * P["r"]):
        kn = 2 * E * ra * E * rb / (E * ra + E * rb)  # Ip2_FrictMat_FrictMat_FrictPhys
        vals = (*n, *cp, 0, 0, 0, 0, 0, 0, kn, P["poisson"] * kn, -g)
        out.write(f"{a} {b} " + " ".join(repr(float(v)) for v in vals) + "\n")

# --- triaxial compression at constant lateral stress, with friction
phi = math.atan(P["mu"])
for m in O.materials:  # noqa: F821
    m.frictionAngle = phi
for i in real():
    i.phys.tangensOfFrictionAngle = P["mu"]
O.cell.trsf = Matrix3.Identity  # noqa: F821
triax.goal = (-P["p"], -P["p"], math.log(1.0 + P["strain"]))  # noqa: F821  (YADE: log strain)
triax.stressMask = 3  # noqa: F821
triax.maxStrainRate = (P["lateral_rate"], P["lateral_rate"], P["rate"])  # noqa: F821
triax.maxUnbalanced = 10.0  # noqa: F821  (the axial goal ends it, not the balance)
triax.relStressTol = P["stress_tol"]  # noqa: F821
newton.damping = P["damping"]  # noqa: F821
rec = {"strain": [], "stress": [], "unbalanced": [], "trsf": []}


def record():
    rec["strain"].append(O.cell.trsf[2, 2] - 1.0)  # noqa: F821
    rec["stress"].append([list(r) for r in utils.getStress()])
    rec["unbalanced"].append(utils.unbalancedForce())
    rec["trsf"].append([O.cell.trsf[k, k] for k in range(3)])  # noqa: F821


record()
steps = int(abs(P["strain"]) / (P["rate"] * O.dt)) + 1  # noqa: F821
t0 = time.time()
it0 = O.iter  # noqa: F821
while O.cell.trsf[2, 2] - 1.0 > P["strain"] * (1 - 1e-9) and O.iter - it0 < 3 * steps:  # noqa: F821
    O.run(P["record"], True)  # noqa: F821
    record()
wall = time.time() - t0
json.dump({"compaction": compaction, "strain": rec["strain"], "stress": rec["stress"],
           "unbalanced": rec["unbalanced"], "trsf": rec["trsf"], "wall_s": wall, "steps": O.iter - it0,  # noqa: F821
           "dt": O.dt, "contacts": len(real()), "particles": len(O.bodies)},  # noqa: F821
          open(f"{OUT}/yade_curve.json", "w"))  # fmt: skip
