"""The microstructural continuum solution (Chang & Liao 1990, eqn 68 and eqns 19-20):
solve ``[C]{eps} = {sigma}`` for the strains, with the undetermined strain combinations of a
singular [C] named in words, and the continuum fields at the particle centres.

Shapes: N particles, d, r, n = 12 (2D) or 36 (3D) entries of ``{eps}``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from .continuum_matrix import _check_inputs, constitutive_matrix
from .conventions import float64, pytree_dataclass, strain_labels, strain_size
from .errors import JaxgranError, LoadError, OptionError, SingularSystemError
from .kinematics import PolynomialFields, evaluate_fields
from .kinematics import fields_from_strain as _fields_from_strain
from .law import ContactLaw
from .packing import Packing
from .stress import StressMeasures, paper_to_conjugate

__all__ = ["ContinuumSolution", "solve_continuum"]

_evaluate_fields = jax.jit(evaluate_fields)
_paper_to_conjugate = jax.jit(paper_to_conjugate)


def _echelon(vecs: list[np.ndarray]) -> list[np.ndarray]:
    """A reduced row-echelon basis of span(vecs): each vector leads with +1 at its own label
    (the first labels it can), which reads as "these strains are free". The vectors must be
    dimensionless (every component in the same units): each is scaled to a largest entry of 1
    and the pivot and zeroing thresholds are relative to that."""
    if not vecs:
        return []
    A = np.array(vecs, dtype=np.float64)
    A = A / np.abs(A).max(axis=1, keepdims=True)
    out_rows, col = 0, 0
    k, n = A.shape
    while out_rows < k and col < n:  # thresholds relative to the rows' largest entry (1)
        piv = out_rows + int(np.argmax(np.abs(A[out_rows:, col])))
        if abs(A[piv, col]) < 1e-8:
            col += 1
            continue
        A[[out_rows, piv]] = A[[piv, out_rows]]
        A[out_rows] /= A[out_rows, col]
        for r_ in range(k):
            if r_ != out_rows:
                A[r_] -= A[r_, col] * A[out_rows]
        out_rows += 1
        col += 1
    A[np.abs(A) < 1e-10] = 0.0
    return [row for row in A[:out_rows]]


def _null_space_report(C: np.ndarray, d: int, rtol: float) -> tuple[list[str], int]:
    """Undetermined strain combinations of a (near) singular [C], in words."""
    labels = strain_labels(d)
    diag = np.abs(np.diag(C))
    # [C] is a sum of per-contact PSD terms, so a diagonal entry has no cancellation: it is
    # 0 exactly (no spring works on that strain) or a true stiffness; 1e-300 of the largest
    # only tells the exact zeros. Small directions are judged by the eigenvalues of Cs,
    # relative to the largest (rtol); a zero row's round-off couplings are scaled by 0
    scale = np.where(
        diag > 1e-300 * max(diag.max(), 1e-300), 1.0 / np.sqrt(np.maximum(diag, 1e-300)), 0.0
    )
    Cs = scale[:, None] * C * scale[None, :]
    w, v = np.linalg.eigh(Cs)
    zero_diag = np.flatnonzero(scale == 0.0)
    big = max(np.abs(w).max(), 1e-300)
    null = [k for k in range(len(w)) if abs(w[k]) <= rtol * big]
    # the echelon form and the choice of terms are made in the dimensionless strains of Cs
    # (any units); a zero row of [C] is its own null vector, e_i in either
    back = np.where(scale == 0.0, 1.0, scale)  # dimensionless -> strain units
    vecs = [np.where(scale == 0.0, 0.0, v[:, k]) for k in null]
    for i in zero_diag:
        e = np.zeros(len(labels))
        e[i] = 1.0
        vecs.append(e)
    words = []
    seen = set()
    for row in _echelon([x for x in vecs if np.any(x)]):
        lead = int(np.flatnonzero(row)[0])
        vec = row * back / back[lead]  # strain units, still +1 at the leading label
        big = np.abs(row) > 1e-3 * np.abs(row).max()  # relative to the row (dimensionless)
        terms = [f"{vec[i]:+.3g} {labels[i]}" for i in range(len(vec)) if big[i]]
        text = " ".join(terms)
        if text not in seen:
            seen.add(text)
            words.append(text)
    rank = len(labels) - len(null)  # zero rows of [C] are zero rows of Cs: among `null`
    return words, rank


def _check_nonsingular(C: np.ndarray, d: int, rtol: float) -> None:
    labels = strain_labels(d)
    if not np.all(np.isfinite(C)):
        raise JaxgranError("[C] has NaN or infinite entries: check the packing geometry and law")
    words, rank = _null_space_report(C, d, rtol)
    if words:
        raise SingularSystemError(
            f"the constitutive matrix [C] is singular (rank {rank} of {len(labels)}): the "
            "stresses cannot determine the strain combination(s) "
            + "; ".join(f"[{w}]" for w in words[:6])
            + (f" and {len(words) - 6} more" if len(words) > 6 else "")
            + ". These strains cost no energy (e.g. no tangential or rotation springs, too few "
            "contacts, or contacts all along a line); pass allow_singular=True for the "
            "least-norm strains",
            kind="mechanism",
        )


@pytree_dataclass
class ContinuumSolution:
    """The microstructural continuum solution of ``[C]{eps} = {sigma}`` (eqn 68).

    Fields:
        packing: the packing it was solved for.
        C: (n, n) the constitutive matrix.
        stress: (n,) the conjugate stress vector solved for.
        strain: (n,) the strain vector ``{eps}`` (order of
            :func:`jaxgran.conventions.strain_labels`).
        fields: :class:`~jaxgran.kinematics.PolynomialFields` with ``a = 0`` and
            ``omega_mean = 0`` (eqns 19-20 relative to the origin, i.e. ``u_i,j = eps_ij``).
        u: (N, d) and omega: (N, r) the fields at the particle centers.
        energy: () ``1/2 V {eps}.[C].{eps}``.
        residual: () ``max |[C]{eps} - {sigma}| / max |{sigma}|``.
    """

    packing: Packing
    C: jax.Array
    stress: jax.Array
    strain: jax.Array
    fields: PolynomialFields
    u: jax.Array
    omega: jax.Array
    energy: jax.Array
    residual: jax.Array

    @float64
    def fields_holding(self, particle: int) -> PolynomialFields:
        """The polynomial fields of the same strains plus the rigid motion that holds
        ``particle`` fixed (``u = 0`` and ``omega = 0`` at its center), as the discrete
        method's ``fixed="centroid"`` does (values at the centers: :meth:`fields_relative_to`).

        A rigid motion is ``u -> u + a + phi x X``, ``omega -> omega + phi``: subtracting only
        ``u(X_p)`` and ``omega(X_p)`` would change ``eps_ij`` (its skew part, eqn 32) by
        ``e_ijm omega_m(X_p)``; the rigid motion keeps every strain."""
        n = self.packing.num_particles
        if not 0 <= int(particle) < n:
            raise IndexError(f"particle {particle} out of range 0..{n - 1}")
        Xp = jnp.asarray(self.packing.X)[int(particle)]
        return _relative_fields(self.strain, self.fields.grad_omega, Xp)

    @float64
    def fields_relative_to(self, particle: int) -> tuple[jax.Array, jax.Array]:
        """u (N, d) and omega (N, r) at the particle centers relative to ``particle``
        (see :meth:`fields_holding`): compare with the discrete solution that
        fixes that particle."""
        return _evaluate_fields(self.fields_holding(particle), self.packing.X)


def _as_conjugate(stress, d: int) -> jax.Array:
    if isinstance(stress, StressMeasures):
        if stress.dim != d:
            raise LoadError(f"stress measures are {stress.dim}D, the packing is {d}D")
        vec = _paper_to_conjugate(stress)
    else:
        try:
            vec = jnp.asarray(stress, jnp.float64)
        except (TypeError, ValueError) as exc:
            raise LoadError(f"stress must be numbers: {exc}") from None
        n = strain_size(d)
        if vec.shape != (n,):
            raise LoadError(
                f"stress must be a StressMeasures or a conjugate stress vector of shape ({n},), "
                f"got shape {vec.shape}"
            )
    bad = np.flatnonzero(~np.isfinite(np.asarray(vec)))
    if len(bad):
        labels = strain_labels(d)
        raise LoadError(
            "the stress has NaN or infinite entries, conjugate to "
            + ", ".join(labels[i] for i in bad[:12])
        )
    return vec


# how far from symmetric a user's [C] may be, relative to its largest entry
_SYMMETRY_RTOL = 1e-8


def _check_user_C(C, d: int) -> np.ndarray:
    """A user's [C]: (n, n), finite, symmetric and positive semi-definite, each judged
    relative to the matrix's own scale (its largest entry; its largest Jacobi-scaled
    eigenvalue); OptionError naming what is wrong."""
    n = strain_size(d)
    try:
        Cn = np.asarray(C, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise OptionError(f"C must be a numeric ({n}, {n}) matrix: {exc}") from None
    if Cn.shape != (n, n):
        raise OptionError(f"C must have shape ({n}, {n}) for a {d}D packing, got {Cn.shape}")
    if not np.isfinite(Cn).all():
        raise OptionError("C has NaN or infinite entries")
    big = np.abs(Cn).max()
    if big == 0:
        raise OptionError("C is zero")
    asym = np.abs(Cn - Cn.T).max()
    if asym > _SYMMETRY_RTOL * big:
        i, j = np.unravel_index(np.argmax(np.abs(Cn - Cn.T)), Cn.shape)
        labels = strain_labels(d)
        raise OptionError(
            f"C is not symmetric: |C[{labels[i]}, {labels[j]}] - C[{labels[j]}, {labels[i]}]| = "
            f"{asym:.3g}, {asym / big:.2g} of its largest entry (a stiffness matrix is the "
            "Hessian of an energy)"
        )
    diag = np.diag(Cn)
    if (diag < -_SYMMETRY_RTOL * big).any():
        k = int(np.argmin(diag))
        raise OptionError(
            f"C is indefinite: its diagonal entry for {strain_labels(d)[k]} is {diag[k]:.3g} < 0"
        )
    s = np.where(diag > 0, 1.0 / np.sqrt(np.where(diag > 0, diag, 1.0)), 1.0)
    w = np.linalg.eigvalsh(0.5 * (Cn + Cn.T) * s[:, None] * s[None, :])
    if w[0] < -_SYMMETRY_RTOL * max(w[-1], 0.0) or w[-1] <= 0:
        raise OptionError(
            f"C is indefinite: its (Jacobi-scaled) eigenvalues range from {w[0]:.3g} to "
            f"{w[-1]:.3g}; a stiffness matrix is positive semi-definite"
        )
    return Cn


def _check_rtol(rtol) -> float:
    try:
        r = float(rtol)
    except (TypeError, ValueError):
        raise OptionError(f"rtol must be a number in (0, 1), got {rtol!r}") from None
    if not 0.0 < r < 1.0:
        raise OptionError(f"rtol must be a number in (0, 1), got {rtol!r}")
    return r


@float64(transformable=False, use_instead="jaxgran.constitutive_matrix and jnp.linalg.solve")
def solve_continuum(
    packing: Packing,
    law: ContactLaw,
    stress: StressMeasures | jax.Array,
    *,
    C: jax.Array | None = None,
    allow_singular: bool = False,
    rtol: float = 1e-10,
) -> ContinuumSolution:
    """Solve ``[C]{eps} = {sigma}`` (eqn 68) for the strains and the continuum fields.

    Args:
        packing, law: the packing and any contact law ([C] by :func:`constitutive_matrix`).
        stress: the paper's stress measures (:class:`~jaxgran.stress.StressMeasures`,
            converted by :func:`~jaxgran.stress.paper_to_conjugate`) or the conjugate stress
            vector (n,).
        C: a precomputed [C] to reuse; it must be (n, n), finite, symmetric and positive
            semi-definite (each relative to its own scale), else OptionError.
        allow_singular: if [C] is singular, return the least-norm strains instead of
            raising.
        rtol: eigenvalues of the Jacobi-scaled [C] below ``rtol`` x the largest count as zero
            (a number in (0, 1), else OptionError).

    Raises:
        LoadError: the stress has the wrong shape or NaN / infinite entries.
        SingularSystemError: [C] is singular (``kind="mechanism"``); the message names the
            undetermined strain combinations (null-space vectors, by label).

    The fields are ``u_i = eps_ij X_j + 1/2 u_i,jk X_j X_k`` and ``omega_i = kappa_ij X_j``
    (eqns 19-20 with ``a = 0``, ``omega_mean = 0``): relative to the origin (the centroid).
    Use :meth:`ContinuumSolution.fields_relative_to` for the fields relative to a particle.
    """
    _check_inputs(packing, law)
    d = packing.dim
    rtol = _check_rtol(rtol)
    sig = _as_conjugate(stress, d)
    Cm = constitutive_matrix(packing, law) if C is None else jnp.asarray(_check_user_C(C, d))
    Cn = np.asarray(Cm)
    if allow_singular:
        eps = jnp.asarray(np.linalg.lstsq(Cn, np.asarray(sig), rcond=rtol)[0])
    else:
        _check_nonsingular(Cn, d, rtol)
        eps = _solve_scaled(Cm, sig)
    fields, u, omega, energy, res = _solution_parts(Cm, sig, eps, packing.X, packing.volume)
    return ContinuumSolution(
        packing=packing,
        C=Cm,
        stress=sig,
        strain=eps,
        fields=fields,
        u=u,
        omega=omega,
        energy=energy,
        residual=res,
    )


@jax.jit
def _solve_scaled(Cm, sig):
    # Jacobi scaling: the blocks carry different length units
    dg = jnp.abs(jnp.diag(Cm))
    s = jnp.where(dg > 0, 1.0 / jnp.sqrt(jnp.where(dg > 0, dg, 1.0)), 1.0)
    return s * jnp.linalg.solve(s[:, None] * Cm * s[None, :], s * sig)


@jax.jit
def _solution_parts(Cm, sig, eps, X, volume):
    d = X.shape[1]
    res = jnp.max(jnp.abs(Cm @ eps - sig)) / jnp.maximum(jnp.max(jnp.abs(sig)), 1e-300)
    fields = _fields_from_strain(eps, d)
    u, omega = evaluate_fields(fields, X)
    return fields, u, omega, 0.5 * volume * eps @ Cm @ eps, res


@jax.jit
def _relative_fields(eps, kappa, Xp):
    d = Xp.shape[0]
    w = -(kappa @ Xp)  # omega(X_p) = 0
    f0 = _fields_from_strain(eps, d, omega_mean=w)
    u_p, _ = evaluate_fields(f0, Xp[None, :])
    return _fields_from_strain(eps, d, omega_mean=w, a=-u_p[0])
