"""External loads on boundary particles that produce prescribed stress measures
(Chang & Liao 1990, eqns 43, 48, 56), and classic traction loadings.

Shapes: N particles, d dimensions, r rotation components (1 in 2D, 3 in 3D), ``Nb`` loaded
(boundary) particles. Forces ``f^a`` and moments ``m^a`` act at particle centers; the stress
measures of loads are :func:`jaxgran.stress.stress_from_loads`::

    sigma_ij = (1/V) sum_a X_i f_j                       (43)
    T_ijk    = (1/V) sum_a X_i X_j f_k                   (48)
    M_ij     = (1/V) sum_a X_i (m_j + e_jkl X_k f_l)     (56)

Which targets loads can produce
-------------------------------
``T_ijk`` is symmetric in ``i, j`` by definition, so only its independent components count
(the conjugate vector of :func:`jaxgran.stress.paper_to_conjugate` holds exactly those).
Overall equilibrium (``sum f = 0``, ``sum (m + X x f) = 0``) constrains the targets when
the loads are forces only: the net moment of the forces is ``V e_ijk sigma_jk``, so
``sigma`` must be symmetric, and ``M_ij = e_jkl T_ikl`` (in 2D: ``M_xz = T_xxy - T_xyx``,
``M_yz = T_xyy - T_yyx``). The paper's Table 1 has ``sigma_xy != sigma_yx``: it needs
applied moments too (``moments=True``), which carry the net moment ``V (sigma_yx -
sigma_xy)`` (2D) and make ``M`` independent of ``T``.

Table 1's row order
-------------------
The paper prints Table 1 as ``sigma_xx, sigma_yx, sigma_xy, sigma_yy, M_xz, M_yz, T_xxx,
T_xyx, T_yyx, T_xxy, T_xyy, T_yyy`` (:data:`PAPER_TABLE1_ROWS`, the ``rows`` of the
transcribed table in ``jaxgran/data``); jaxgran's conjugate order
(:func:`jaxgran.conventions.stress_labels`) puts ``M_xz, M_yz`` last. The two differ: pass
the table's own labels (``stress_from_table(values, 2, labels=PAPER_TABLE1_ROWS)``) or a
``{label: value}`` mapping. (In the printed order the values obey ``M_xz = T_xxy - T_xyx``
and ``M_yz = T_xyy - T_yyx`` in both cases, as loads of forces only would give.)

The work is in three modules: :mod:`jaxgran.loads_stress` (tables, :class:`Loads`, the
least-norm and tributary-weighted loads for a target), :mod:`jaxgran.loads_traction`
(traction loadings) and :mod:`jaxgran.loads_boundary` (the hull, boundary particles,
tributary lengths). Every public name stays importable from here.
"""

from __future__ import annotations

from .loads_boundary import boundary_particles, tributary_lengths
from .loads_stress import Loads, loads_for_stress, stress_from_table, tributary_loads_for_stress
from .loads_traction import linear_traction_loads, uniform_stress_loads
from .stress_vector import PAPER_TABLE1_ROWS

__all__ = [
    "PAPER_TABLE1_ROWS",
    "Loads",
    "boundary_particles",
    "linear_traction_loads",
    "loads_for_stress",
    "stress_from_table",
    "tributary_lengths",
    "tributary_loads_for_stress",
    "uniform_stress_loads",
]
