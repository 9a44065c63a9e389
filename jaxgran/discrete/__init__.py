"""The discrete method of Chang & Liao (1990), section 2: particle equilibrium (eqns 7-10).

* :mod:`.assembly` — the stiffness matrix of any :class:`jaxgran.law.ContactLaw` from the
  contact blocks ``D_c^T S_c D_c (+ L^T Kg_c L)``: sparse CSR (:func:`stiffness_pattern`,
  :func:`assemble`) or block BSR (:func:`block_pattern`, :func:`assemble_bsr`), dense
  (:func:`dense_stiffness`) and matrix-free (:func:`stiffness_matvec`);
* :mod:`.solvers` — operators and solvers (SuperLU direct, CG in JAX), :class:`SolveStats`,
  :func:`solve_operator` (an operator and a chosen solver) and the differentiable
  Jacobi-CG :func:`differentiable_cg`;
* :mod:`.prepared` — :func:`prepare` -> :class:`PreparedSolver`: one packing prepared
  (pattern, ordering, factor or AMG hierarchy, spectral check) for many solves and spring
  updates; :mod:`.gpu` — block-Jacobi CG in JAX (the accelerator route);
* :mod:`.solve` — :func:`solve_discrete` (supports, prescribed motions, singularity
  diagnosis, reactions, energies, stresses; transformable: ``jax.grad``/``jacrev``/``vmap``
  /``jit`` with respect to the law, the loads and the prescribed values), built from
  :mod:`.inputs`, :mod:`.checks`, :mod:`.routes` (the host solvers), :mod:`.differentiable`
  (its custom VJP, and the pure-JAX :func:`solve_displacements`, differentiable also with
  respect to the positions) and :mod:`.solution` (:class:`DiscreteSolution`).
"""

from .assembly import (
    BlockPattern,
    StiffnessPattern,
    assemble,
    assemble_bsr,
    block_pattern,
    contact_blocks,
    dense_stiffness,
    stiffness_diagonal,
    stiffness_matvec,
    stiffness_pattern,
)
from .ordering import nested_dissection
from .prepared import PreparedSolver, prepare
from .solve import (
    DiscreteSolution,
    LoadImbalance,
    LoadImbalanceWarning,
    solve_discrete,
    solve_displacements,
)
from .solvers import (
    CGSolver,
    DirectSolver,
    MatrixFreeOperator,
    SolveStats,
    SolveStatus,
    SparseOperator,
    differentiable_cg,
    get_solver,
    solve_operator,
)

__all__ = [
    "BlockPattern",
    "CGSolver",
    "DirectSolver",
    "DiscreteSolution",
    "LoadImbalance",
    "LoadImbalanceWarning",
    "MatrixFreeOperator",
    "PreparedSolver",
    "SolveStats",
    "SolveStatus",
    "SparseOperator",
    "StiffnessPattern",
    "assemble",
    "assemble_bsr",
    "block_pattern",
    "contact_blocks",
    "dense_stiffness",
    "get_solver",
    "solve_operator",
    "nested_dissection",
    "prepare",
    "solve_discrete",
    "solve_displacements",
    "differentiable_cg",
    "stiffness_diagonal",
    "stiffness_matvec",
    "stiffness_pattern",
]
