"""The discrete method of Chang & Liao (1990), section 2: particle equilibrium (eqns 7-10).

* :mod:`.assembly` — the stiffness matrix as the Hessian of the strain energy: sparse
  CSR (:func:`stiffness_pattern`, :func:`assemble`) or block BSR (:func:`block_pattern`,
  :func:`assemble_bsr`), dense (:func:`dense_stiffness`) and
  matrix-free (:func:`stiffness_matvec`);
* :mod:`.solvers` — operators and solvers (SuperLU direct, CG in JAX), :class:`SolveStats`,
  and the differentiable :func:`solve_linear`;
* :mod:`.solve` — :func:`solve_discrete` (supports, prescribed motions, singularity
  diagnosis, reactions, energies, stresses) and the pure-JAX :func:`solve_displacements`.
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
    SparseOperator,
    get_solver,
    linear_solve,
    solve_linear,
)

__all__ = [
    "BlockPattern",
    "CGSolver",
    "DirectSolver",
    "DiscreteSolution",
    "LoadImbalance",
    "LoadImbalanceWarning",
    "MatrixFreeOperator",
    "SolveStats",
    "SparseOperator",
    "StiffnessPattern",
    "assemble",
    "assemble_bsr",
    "block_pattern",
    "contact_blocks",
    "dense_stiffness",
    "get_solver",
    "linear_solve",
    "nested_dissection",
    "solve_discrete",
    "solve_displacements",
    "solve_linear",
    "stiffness_diagonal",
    "stiffness_matvec",
    "stiffness_pattern",
]
