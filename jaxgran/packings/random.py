"""Random jammed packings of disks (2D) and spheres (3D) in a rectangular box.

The generator (numpy/scipy; not part of the differentiable JAX core):

1. draws ``n`` random centres in a box of the requested aspect ratio, with radii ``s r_i``
   inflated so the area (volume) fraction is well above jamming;
2. minimizes a soft harmonic overlap energy, particle-particle
   ``1/2 sum (s(r_i + r_j) - |x_j - x_i|)^2`` and particle-wall ``2 sum (s r_i - gap)^2``
   (overlapping pairs only; the walls are 4 times stiffer, so that step 4 is set by a pair
   rather than a wall), by FIRE (Bitzek et al. 2006, with the FIRE 2.0 back-step of
   Guenole et al. 2020), vectorized over a KD-tree neighbour list refreshed when some
   particle has moved more than half the list's skin (:mod:`jaxgran.packings.jam`, the
   jammer shared with :func:`jaxgran.periodic.jam`);
3. deflates (or inflates) the radii a few times, by the mean relative overlap and then by
   secant steps, re-minimizing each time, until the mean overlap of the jammed
   configuration is 2.5e-4 to 1e-3 of the contact distance (just above jamming, so the
   contact network is the jammed one; the largest overlaps are about ten times the mean);
4. scales the whole configuration (centres and box, about the box's lower corner) so that,
   at the true radii, the closest pair (or particle and wall) just touches, to a relative
   1e-12: no overlaps and no particle outside the box. This dilates the jammed state by its
   largest overlap, about 1% (the packing fraction drops by about 2%);
5. chooses the contacts from the surface gaps: the ``round(z N / 2)`` pairs with the smallest
   gaps for a ``target_coordination`` z, or every pair with a gap up to ``gap_tolerance``;
   particles left without contacts (rattlers) are removed.

Everything is deterministic by ``seed`` (``np.random.default_rng(seed)``).
Units are the user's (``radius`` sets the length unit of the result).

Periodic packings (contacts through the cell's images) are :mod:`jaxgran.periodic`'s
(:func:`jaxgran.periodic.random_jammed`).

Wall contacts are not particles, so they are not contacts of the :class:`~jaxgran.Packing`:
a particle that touches a wall holds only its particle-particle contacts.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import numpy as np
from scipy.spatial import cKDTree

from ..errors import PackingError
from ..packing import ContactPointRule, Packing
from .jam import SoftSpheres, fire

__all__ = ["GeneratedPacking", "random_disks", "random_spheres"]

# packing fraction of the first (overcompressed) minimization, and the mean relative overlap
# aimed at when deflating (accepted within a factor 2). Smaller is closer to jamming but
# slower: 1e-4 costs twice the FIRE steps of 5e-4 for a packing fraction higher by 0.01.
_PHI_START = {2: 0.88, 3: 0.70}
_TARGET_OVERLAP = 5e-4
# walls are stiffer than particles (whose overlap is shared by two radii), so that after
# the final scaling the closest pair, rather than a particle and a wall, touches.
_WALL_STIFFNESS = 4.0
_MAX_ROUNDS = 20
_PHI_MAX = {2: math.pi / (2.0 * math.sqrt(3.0)), 3: math.pi / (3.0 * math.sqrt(2.0))}


# --------------------------------------------------------------------------- result


@dataclasses.dataclass(frozen=True, eq=False)
class GeneratedPacking:
    """A generated packing and how it was made.

    Fields (N particles kept, d dimensions):
        packing: the :class:`~jaxgran.Packing` (volume = box volume, origin = box centre;
            its ``gap_tolerance`` is set too, since its contacts are exactly the pairs with a
            gap up to it).
        box: ``(lo, hi)``, two (d,) arrays: the box that holds every particle.
        gap_tolerance: the largest surface gap admitted as a contact (length units).
        gap_tolerance_over_radius: ``gap_tolerance / radius`` (``radius`` the mean radius).
        removed_rattlers: indices, in the generator's original numbering ``0..n-1``, of the
            particles removed for having no contact (empty if ``remove_rattlers=False``).
        seed: the seed that reproduces it.
        radius: the mean radius asked for.
        target_coordination: the z asked for, or ``None``.
        jammed_packing_fraction: the packing fraction of the box in which the closest pair
            just touches (before any dilation to a requested ``packing_fraction`` or box).
        n_generated: the number of particles generated (before rattler removal).
    """

    packing: Packing
    box: tuple[np.ndarray, np.ndarray]
    gap_tolerance: float
    gap_tolerance_over_radius: float
    removed_rattlers: np.ndarray
    seed: int
    radius: float
    target_coordination: float | None
    jammed_packing_fraction: float
    n_generated: int

    @property
    def box_size(self) -> np.ndarray:
        """(d,) the box's edge lengths."""
        return self.box[1] - self.box[0]

    def describe(self) -> str:
        """A one-paragraph human summary."""
        p = self.packing
        kind = "disks" if p.dim == 2 else "spheres"
        size = " x ".join(f"{v:.6g}" for v in self.box_size)
        lo = ", ".join(f"{v:.6g}" for v in self.box[0])
        rm = len(self.removed_rattlers)
        target = (
            f" (target z = {self.target_coordination:g}: the {p.num_contacts} pairs with the "
            "smallest surface gaps)"
            if self.target_coordination is not None
            else ""
        )
        return (
            f"{p.num_particles} {kind} of mean radius {self.radius:g} (seed {self.seed}) in a "
            f"{size} box (lower corner at ({lo})); {p.num_contacts} contacts, mean "
            f"coordination z = {p.coordination_number():.4f}{target}; packing fraction "
            f"{p.packing_fraction():.4f} (jammed, closest pair touching: "
            f"{self.jammed_packing_fraction:.4f}); contacts are pairs with a surface gap up to "
            f"{self.gap_tolerance:.4g} = {self.gap_tolerance_over_radius:.4g} radius; "
            f"{rm} rattler(s) removed out of {self.n_generated} generated."
        )


def _jam(
    rel_radii: np.ndarray, shape: np.ndarray, rng: np.random.Generator, *, max_steps: int
) -> tuple[np.ndarray, np.ndarray, dict]:
    """Jam ``N`` soft particles of radii ``s * rel_radii`` in a box of edges ``L ~ shape``.

    Returns centres (N, d), the box edges L (d,) and statistics. The box is fixed; the
    inflation ``s`` is adjusted until the mean relative overlap is about _TARGET_OVERLAP."""
    d = len(shape)
    unit = math.pi if d == 2 else 4.0 / 3.0 * math.pi
    solid = unit * float(np.sum(rel_radii**d))
    L = shape * (solid / (_PHI_START[d] * float(np.prod(shape)))) ** (1.0 / d)
    s = 1.0
    rad = s * rel_radii
    x = rng.uniform(rad[:, None], L - rad[:, None], size=(len(rad), d))
    system = SoftSpheres(rad, L, skin=0.8, wall_stiffness=_WALL_STIFFNESS)
    steps_total, m = 0, 0.0
    target = _TARGET_OVERLAP
    s_lo, s_hi = 0.0, math.inf  # largest inflation found unjammed, smallest found jammed
    history: list[tuple[float, float]] = []  # (s, m) of jammed states
    rounds = 0
    while True:
        rounds += 1
        ftol = 5e-2 * target * float(np.mean(rad))
        x, _, steps = fire(system, x, ftol=ftol, max_steps=max_steps)
        _, rel = system.overlaps(x)
        steps_total += steps
        m = float(rel.mean()) if rel.size else 0.0
        if 0.5 * target <= m <= 2.0 * target or rounds == _MAX_ROUNDS:
            break
        if m < 0.1 * target:  # unjammed: grow
            s_lo = max(s_lo, s)
            s_new = s * (1.0 + 8.0 * target)
        else:
            if m > target:
                s_hi = min(s_hi, s)
            else:
                s_lo = max(s_lo, s)
            history.append((s, m))
            if len(history) >= 2 and history[-1][1] != history[-2][1]:
                (s1, m1), (s2, m2) = history[-2], history[-1]
                s_new = s2 + (target - m2) * (s2 - s1) / (m2 - m1)  # secant on m(s)
            else:
                s_new = s * (1.0 - m + target)
        if not s_lo < s_new < s_hi:
            s_new = 0.5 * (s_lo + s_hi) if math.isfinite(s_hi) else s * (1.0 + 8.0 * target)
        s = s_new
        rad = s * rel_radii
        system.set_radii(rad)
    info = {"fire_steps": steps_total, "rounds": rounds, "mean_overlap": m, "inflation": s}
    return x, L, info


# --------------------------------------------------------------------------- public API


def _round_half_up(x: float) -> int:
    return int(math.floor(x + 0.5))


def _check_positive(name: str, value, *, allow_none: bool = False) -> float | None:
    if value is None and allow_none:
        return None
    try:
        v = float(value)
    except (TypeError, ValueError) as exc:
        raise PackingError(f"{name} must be a positive number, got {value!r}") from exc
    if not math.isfinite(v) or v <= 0:
        raise PackingError(f"{name} must be positive and finite, got {value!r}")
    return v


def _touching_scale(P: np.ndarray, rr: np.ndarray, L: np.ndarray, s: float) -> float:
    """Smallest factor k such that centres ``k P`` with radii ``rr`` in the box ``[0, k L]``
    have no overlap and no particle outside (the closest pair or wall then touches)."""
    with np.errstate(divide="ignore"):
        k_wall = max(
            float(np.max(rr[:, None] / np.where(P > 0, P, 0.0))),
            float(np.max(rr[:, None] / np.where(L - P > 0, L - P, 0.0))),
        )
    tree = cKDTree(P)

    def pair_scale(cutoff: float) -> float:
        pairs = tree.query_pairs(cutoff, output_type="ndarray")
        if len(pairs) == 0:
            return 0.0
        dist = np.linalg.norm(P[pairs[:, 1]] - P[pairs[:, 0]], axis=1)
        return float(np.max((rr[pairs[:, 0]] + rr[pairs[:, 1]]) / dist))

    k = max(k_wall, pair_scale(2.0 * float(rr.max()) * s))
    if not math.isfinite(k) or k <= 0:  # pragma: no cover - the jammed state always touches
        raise PackingError("could not scale the jammed configuration (degenerate positions)")
    # every pair that could still overlap at scale k is closer than 2 max(rr) / k
    k = max(k, pair_scale(2.0 * float(rr.max()) / k))
    return k * (1.0 + 1e-12)


def _candidate_pairs(pos: np.ndarray, rad: np.ndarray, gap_max: float):
    """Pairs (a < b) with surface gap <= gap_max, sorted by (gap, a, b); and their gaps.

    The gaps are computed as :func:`jaxgran.packing.detect_contacts` computes them."""
    tree = cKDTree(pos)
    pairs = tree.query_pairs(2.0 * float(rad.max()) + gap_max, output_type="ndarray")
    if len(pairs) == 0:
        return np.zeros((0, 2), dtype=np.int64), np.zeros(0)
    pairs = np.sort(pairs, axis=1).astype(np.int64)
    dist = np.linalg.norm(pos[pairs[:, 1]] - pos[pairs[:, 0]], axis=1)
    gap = dist - rad[pairs[:, 0]] - rad[pairs[:, 1]]
    keep = gap <= gap_max
    pairs, gap = pairs[keep], gap[keep]
    order = np.lexsort((pairs[:, 1], pairs[:, 0], gap))
    return pairs[order], gap[order]


def _choose_contacts(
    pos: np.ndarray,
    rad: np.ndarray,
    radius: float,
    target_coordination: float | None,
    gap_tolerance: float,
    remove: bool,
) -> tuple[np.ndarray, float, np.ndarray]:
    """Contacts (M, 2) in the original numbering, the gap tolerance, and the rattler mask."""
    n = len(rad)
    if target_coordination is None:
        pairs, _ = _candidate_pairs(pos, rad, gap_tolerance)
        pairs = pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]
        counts = np.bincount(pairs.ravel(), minlength=n)
        rattlers = (counts == 0) if remove else np.zeros(n, dtype=bool)
        return pairs, gap_tolerance, rattlers
    m_full = _round_half_up(target_coordination * n / 2.0)
    if m_full > n * (n - 1) // 2:
        raise PackingError(
            f"target_coordination={target_coordination} asks for {m_full} contacts, more than "
            f"the {n * (n - 1) // 2} pairs of {n} particles"
        )
    reach = 0.1 * radius
    while True:
        pairs, gaps = _candidate_pairs(pos, rad, reach)
        if len(pairs) >= m_full or len(pairs) == n * (n - 1) // 2:
            break
        reach *= 2.0
    rattlers = np.zeros(n, dtype=bool)
    while True:
        m = _round_half_up(target_coordination * int((~rattlers).sum()) / 2.0)
        if m == 0:
            raise PackingError(f"target_coordination={target_coordination} gives no contact")
        chosen = pairs[:m]
        if not remove:
            break
        new = np.bincount(chosen.ravel(), minlength=n) == 0
        if np.array_equal(new, rattlers):
            break
        rattlers = new
    order = np.lexsort((chosen[:, 1], chosen[:, 0]))
    return chosen[order], float(gaps[m - 1]), rattlers


def _bidisperse(n: int, size_ratio, rng: np.random.Generator) -> np.ndarray:
    """(n,) relative radii of a 1:1 (by number) mixture of two sizes in the ratio
    ``size_ratio`` (> 1) with mean 1, in random order."""
    try:
        q = float(size_ratio)
    except (TypeError, ValueError) as exc:
        raise PackingError(f"size_ratio must be a number > 1, got {size_ratio!r}") from exc
    if not math.isfinite(q) or q <= 1.0:
        raise PackingError(f"size_ratio must be a finite number > 1, got {size_ratio!r}")
    small = 2.0 / (1.0 + q)
    big = rng.permutation(n) < n // 2
    return np.where(big, q * small, small)


def _scalar_options(n, radius, polydispersity, target_coordination, gap_tolerance,
                    packing_fraction):  # fmt: skip
    """The generator's scalar options, checked (PackingError naming the bad one)."""
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 2:
        raise PackingError(f"n must be an integer >= 2, got {n!r}")
    n = int(n)
    radius = _check_positive("radius", radius)
    try:
        poly = float(polydispersity)
    except (TypeError, ValueError) as exc:
        raise PackingError(
            f"polydispersity must be a number in [0, 1), got {polydispersity!r}"
        ) from exc
    if not 0.0 <= poly < 1.0:
        raise PackingError(f"polydispersity must be in [0, 1), got {polydispersity!r}")
    if target_coordination is not None and gap_tolerance is not None:
        raise PackingError("give target_coordination or gap_tolerance, not both")
    target_coordination = _check_positive(
        "target_coordination", target_coordination, allow_none=True
    )
    if gap_tolerance is None:
        gap_tolerance = 0.05 * radius
    else:
        gap_tolerance = float(gap_tolerance)
        if not math.isfinite(gap_tolerance) or gap_tolerance < 0:
            raise PackingError(f"gap_tolerance must be >= 0 and finite, got {gap_tolerance!r}")
    packing_fraction = _check_positive("packing_fraction", packing_fraction, allow_none=True)
    return n, radius, poly, target_coordination, gap_tolerance, packing_fraction


def _box_and_shape(d, n, radius, poly, size_ratio, box, shape, packing_fraction):
    """``(lo, hi, shape)``: the box corners (``hi`` None without a box) and the edge ratios
    (largest 1), checked; refuses a box that cannot hold equal spheres at any fraction."""
    hi = None
    if box is not None and packing_fraction is not None:
        raise PackingError(
            "give box or packing_fraction, not both (n, radius and a box fix the fraction)"
        )
    if box is not None:
        try:
            lo, hi = (np.asarray(b, dtype=np.float64).reshape(-1) for b in box)
        except (TypeError, ValueError) as exc:
            raise PackingError(f"box must be a pair (lo, hi) of {d}-vectors, got {box!r}") from exc
        if lo.shape != (d,) or hi.shape != (d,) or not np.all(np.isfinite(np.r_[lo, hi])):
            raise PackingError(f"box must be a pair (lo, hi) of finite {d}-vectors, got {box!r}")
        if np.any(hi <= lo):
            raise PackingError(f"box needs hi > lo in every direction, got lo={lo}, hi={hi}")
        shape = hi - lo
    else:
        lo = np.zeros(d)
    if shape is None or shape.shape != (d,) or not np.all(np.isfinite(shape)) or np.any(shape <= 0):
        raise PackingError(f"aspect must give {d} positive edge ratios, got {shape!r}")
    shape = shape / shape.max()
    unit = math.pi if d == 2 else 4.0 / 3.0 * math.pi
    kind = "disks" if d == 2 else "spheres"
    # fail fast if even the densest lattice cannot hold them (equal radii only)
    if box is not None and poly == 0 and size_ratio is None:
        phi_box = unit * n * radius**d / float(np.prod(hi - lo))
        if phi_box > _PHI_MAX[d]:
            raise PackingError(
                f"{n} {kind} of radius {radius:g} do not fit in the box {lo.tolist()}..."
                f"{hi.tolist()}: their packing fraction would be {phi_box:.4f}, more "
                f"than the densest packing ({_PHI_MAX[d]:.4f}); use a larger box, or box=None "
                "to let the generator choose it"
            )
    return lo, hi, shape


def _scale(d, n, radius, rr, L, k_min, shape, box, lo, hi, packing_fraction, seed):
    """``(k, phi_jammed)``: the factor from the jammed unit-radius configuration (box ``L``,
    touching at ``k_min``) to the result (the box given, the packing fraction asked for, or
    jammed), and the jammed packing fraction; PackingError when the box or fraction asked
    for is denser than the jammed packing."""
    unit = math.pi if d == 2 else 4.0 / 3.0 * math.pi
    kind = "disks" if d == 2 else "spheres"
    solid = unit * float(np.sum(rr**d))  # in units of radius**d
    phi_jammed = solid / float(np.prod(k_min * L))
    if box is not None:
        k = float(shape[0] / L[0]) * float((hi - lo).max()) / radius
        if k < k_min:
            phi_box = solid * radius**d / float(np.prod(hi - lo))
            raise PackingError(
                f"{n} {kind} of radius {radius:g} do not fit in the box {lo.tolist()}..."
                f"{hi.tolist()}: its packing fraction would be {phi_box:.4f}, denser than the "
                f"jammed one ({phi_jammed:.4f}); use a box at least {k_min / k:.4f} times "
                "larger, or box=None to let the generator choose it"
            )
    elif packing_fraction is not None:
        if packing_fraction > phi_jammed:
            raise PackingError(
                f"packing_fraction={packing_fraction} is denser than the jammed packing "
                f"({phi_jammed:.4f}) for seed {seed}: ask for at most that"
            )
        k = k_min * (phi_jammed / packing_fraction) ** (1.0 / d)
    else:
        k = k_min
    return k, phi_jammed


def _generate(
    d: int,
    n: int,
    radius: float,
    shape: np.ndarray | None,
    *,
    target_coordination,
    gap_tolerance,
    packing_fraction,
    seed: int,
    polydispersity: float,
    box,
    size_ratio: float | None = None,
    remove_rattlers: bool,
    contact_point_rule: ContactPointRule,
    max_steps: int = 50_000,
) -> GeneratedPacking:
    n, radius, poly, target_coordination, gap_tolerance, packing_fraction = _scalar_options(
        n, radius, polydispersity, target_coordination, gap_tolerance, packing_fraction
    )
    lo, hi, shape = _box_and_shape(d, n, radius, poly, size_ratio, box, shape, packing_fraction)
    rng = np.random.default_rng(seed)
    rr = 1.0 + poly * rng.uniform(-1.0, 1.0, size=n) if poly > 0 else np.ones(n)
    if size_ratio is not None:
        rr = rr * _bidisperse(n, size_ratio, rng)
    P, L, info = _jam(rr, shape, rng, max_steps=max_steps)
    k_min = _touching_scale(P, rr, L, info["inflation"])

    k, phi_jammed = _scale(d, n, radius, rr, L, k_min, shape, box, lo, hi, packing_fraction, seed)
    pos = lo + (radius * k) * P
    rad = radius * rr
    hi_out = hi.copy() if box is not None else lo + (radius * k) * L
    contacts, tol, rattlers = _choose_contacts(
        pos, rad, radius, target_coordination, gap_tolerance, remove_rattlers
    )
    kept = np.nonzero(~rattlers)[0]
    if len(kept) < 2:
        raise PackingError(
            f"only {len(kept)} particle(s) have a contact at gap tolerance {tol:g}: "
            "raise gap_tolerance or target_coordination"
        )
    new_index = np.full(n, -1, dtype=np.int64)
    new_index[kept] = np.arange(len(kept))
    packing = Packing.from_arrays(
        pos[kept],
        rad[kept],
        contacts=new_index[contacts].reshape(-1, 2),
        contact_point_rule=contact_point_rule,
        volume=float(np.prod(hi_out - lo)),
        origin=0.5 * (lo + hi_out),
    ).replace(gap_tolerance=float(tol))  # the contacts are exactly the pairs with gap <= tol
    return GeneratedPacking(
        packing=packing,
        box=(lo.copy(), hi_out),
        gap_tolerance=float(tol),
        gap_tolerance_over_radius=float(tol) / radius,
        removed_rattlers=np.nonzero(rattlers)[0],
        seed=seed,
        radius=radius,
        target_coordination=target_coordination,
        jammed_packing_fraction=phi_jammed,
        n_generated=n,
    )


_COMMON_DOC = """
    Args:
        n: number of particles generated (N <= n after rattler removal).
        radius: the (mean) radius; sets the length unit of the result.
        target_coordination: z. The contacts are the ``round(z N / 2)`` pairs with the
            smallest surface gaps (``round`` rounds halves up; ``N`` the particles kept), so
            the packing's mean coordination ``2 M / N`` is z to within ``1 / N``. The gap of
            the last pair admitted is reported as ``gap_tolerance``. Excludes
            ``gap_tolerance``.
        gap_tolerance: else the contacts are the pairs with a surface gap up to this length
            (default ``0.05 * radius``).
        packing_fraction: the final packing fraction of the box; at most the jammed one (the
            jammed configuration is dilated, centres and box scaled, radii kept). Default: the
            jammed packing, its closest pair (or a particle and a wall) just touching.
        seed: seed of ``np.random.default_rng``: the same seed gives the same packing.
        polydispersity: radii uniform in ``radius * (1 +- polydispersity)``, in [0, 1).
        size_ratio: a bidisperse mixture (half the particles, by number, large): radii
            ``radius * 2 / (1 + q)`` and ``q`` times that (mean ``radius``), for
            ``size_ratio = q > 1``; with ``polydispersity`` too, each is spread by it.
            Mixtures frustrate the crystallisation of equal disks (a 1:1.4 mixture is the
            classic amorphous one). Default: one size.
        box: ``(lo, hi)``, a fixed box (its shape overrides ``aspect``): the configuration is
            jammed in this box with inflated radii, then the radii are set back to the true
            ones. Raises :class:`~jaxgran.errors.PackingError` if they do not fit (the box is
            denser than the jammed packing). Excludes ``packing_fraction``.
        remove_rattlers: remove the particles left without contacts (their original
            indices are in ``removed_rattlers``).
        contact_point_rule: passed to :meth:`jaxgran.Packing.from_arrays`.

    Returns:
        :class:`GeneratedPacking`; ``.packing`` has volume = the box volume and origin = the
        box centre. Raises :class:`~jaxgran.errors.PackingError` for bad arguments.
"""


def random_disks(
    n: int,
    radius: float = 0.25,
    *,
    target_coordination: float | None = None,
    gap_tolerance: float | None = None,
    packing_fraction: float | None = None,
    aspect: float = 7.0 / 8.1,
    seed: int = 0,
    polydispersity: float = 0.0,
    box: tuple[Sequence[float], Sequence[float]] | None = None,
    remove_rattlers: bool = True,
    contact_point_rule: ContactPointRule = "center_line",
    size_ratio: float | None = None,
) -> GeneratedPacking:
    """A random jammed packing of ``n`` disks in a rectangular box (see the module doc).

    The box has width / height = ``aspect`` (the paper's example is 276 disks of radius
    0.25 in, 695 contacts, z = 5.03, in a box called "7 x 8.1 in" that cannot hold them at
    area fraction 0.96; here the box is chosen from the jammed state and reported).
    """
    try:
        shape = np.array([float(aspect), 1.0])
    except (TypeError, ValueError) as exc:
        raise PackingError(f"aspect must be a positive number, got {aspect!r}") from exc
    return _generate(
        2,
        n,
        radius,
        shape,
        target_coordination=target_coordination,
        gap_tolerance=gap_tolerance,
        packing_fraction=packing_fraction,
        seed=seed,
        polydispersity=polydispersity,
        box=box,
        remove_rattlers=remove_rattlers,
        contact_point_rule=contact_point_rule,
        size_ratio=size_ratio,
    )


def random_spheres(
    n: int,
    radius: float = 0.5,
    *,
    target_coordination: float | None = None,
    gap_tolerance: float | None = None,
    packing_fraction: float | None = None,
    aspect: Sequence[float] | None = None,
    seed: int = 0,
    polydispersity: float = 0.0,
    box: tuple[Sequence[float], Sequence[float]] | None = None,
    remove_rattlers: bool = True,
    contact_point_rule: ContactPointRule = "center_line",
    size_ratio: float | None = None,
) -> GeneratedPacking:
    """A random jammed packing of ``n`` spheres in a box with edge ratios ``aspect``
    (a 3-tuple; ``None`` for a cube). See :func:`random_disks` and the module doc."""
    try:
        shape = np.ones(3) if aspect is None else np.asarray(aspect, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise PackingError(f"aspect must be 3 positive edge ratios, got {aspect!r}") from exc
    return _generate(
        3,
        n,
        radius,
        shape.reshape(-1) if shape.ndim else shape,
        target_coordination=target_coordination,
        gap_tolerance=gap_tolerance,
        packing_fraction=packing_fraction,
        seed=seed,
        polydispersity=polydispersity,
        box=box,
        remove_rattlers=remove_rattlers,
        contact_point_rule=contact_point_rule,
        size_ratio=size_ratio,
    )


random_disks.__doc__ += _COMMON_DOC
random_spheres.__doc__ += _COMMON_DOC
