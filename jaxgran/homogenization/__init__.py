"""The pieces of :mod:`jaxgran.homogenize` (its public names are re-exported there):

* :mod:`.cell` -- the cell problem on the operator layer: per-contact blocks over
  ``[q_a, q_b, vec E]`` (:func:`jaxgran.operators.cell_blocks` of
  :func:`jaxgran.operators.tangent`), the fluctuation stiffness scattered by
  :func:`jaxgran.discrete.assembly.assemble`, the reduction (dropped and pinned dofs) and the
  factor/solve through :class:`jaxgran.discrete.solvers.DirectSolver`;
* :mod:`.exact` -- :func:`effective_stiffness` and :class:`EffectiveStiffness`;
* :mod:`.estimates` -- the continuum estimates (uniform strain, polynomial fields) and the
  comparison with the exact answer.
"""
