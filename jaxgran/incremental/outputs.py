"""What a load path records at every converged increment, and the stability measures.

Per step (step 0 is the reference): the load factor and target; ``E`` (d, d) (periodic);
``sigma`` (d, d) ``= (1/V) sum_c l_i f_j`` (eqn 45, tension positive); ``T`` (d, d, d) and
``M`` (d, r) (eqns 50, 58; free packings -- in a periodic cell ``M`` holds the couple part
``(1/V) sum_c l_i m_j`` and ``T`` is not defined); the volumetric strain ``tr E``; the sliding
fraction (sliding / closed contacts), the open fraction (open / all candidate contacts); the
coordination ``2 M_closed / N`` and the fabric ``phi_ij = <n_i n_j>`` of closed contacts.

Energy (:mod:`.contact` derives it): per increment the external work ``1/2 (F_0 + F_1) . dx``
from the boundary (loads on free unknowns, reactions on prescribed ones; in a periodic cell
``V sigma : dE``), the change of stored energy, the frictional dissipation from the return
mapping and the opening/closing kink term; ``balance`` is the relative mismatch
``|W - dPsi - D - K| / max(|W|, Psi, D)`` of each increment. The totals are cumulative.

Stability at the tangent steps: the consistent (algorithmic, end of increment) tangent;
in a periodic cell its condensation on E (fluctuations relaxed) gives ``C`` (d, d, d, d) in
:mod:`jaxgran.homogenize`'s index order (``sigma_ij = C_ijkl E_kl``) and ``min_eig`` is the
smallest eigenvalue of its symmetric part on symmetric strains (Mandel basis, stress units);
on a free packing ``min_eig`` is that of the symmetric part of the free-dof tangent (dense,
up to 3000 unknowns, else NaN). The second-order work of each increment is
``(F_1 - F_0) . dx``; ``first_unstable`` is the first step where either is not positive
(relative to its scale), or ``None``.
"""

from __future__ import annotations

import dataclasses
import json

import numpy as np

from ..errors import OptionError
from ..io.atomic import atomic_open
from ..moduli import moduli
from ..packing import Packing
from ..stress import stress_measures
from .contact import OPEN, SLIP, stored_energy

__all__ = ["PathResult", "Recorder"]

_SERIES = (
    "segment", "lam", "iterations", "volumetric_strain", "sliding_fraction", "open_fraction",
    "coordination", "external_work", "stored_energy", "dissipation", "transition", "balance",
    "second_order_work", "min_eig",
)  # fmt: skip


@dataclasses.dataclass
class PathResult:
    """The outputs of :func:`~.driver.load_path` (module docstring), one row per step.

    Arrays of length S (steps, the reference included): every name of ``_SERIES``; ``E``
    (S, d, d) or None, ``sigma`` (S, d, d), ``T`` (S, d, d, d) or None, ``M`` (S, d, r),
    ``fabric`` (S, d, d); ``C``: {step: (d, d, d, d)} at the tangent steps (periodic);
    ``dsigma``: {parameter: (S, d, d)} derivatives when sensitivities were asked;
    ``final_state``, ``x`` (final unknowns), ``pinned``."""

    dim: int
    periodic: bool
    series: dict
    E: np.ndarray | None
    sigma: np.ndarray
    T: np.ndarray | None
    M: np.ndarray
    fabric: np.ndarray
    C: dict
    dsigma: dict
    final_state: object
    x: np.ndarray
    pinned: int | None
    status: np.ndarray

    def __getattr__(self, name):
        series = self.__dict__.get("series", {})
        if name in series:
            return series[name]
        raise AttributeError(name)

    @property
    def steps(self) -> int:
        return len(self.sigma)

    @property
    def first_unstable(self) -> int | None:
        """The first step whose min_eig or second-order work is not positive (relative)."""
        me, w2 = self.series["min_eig"], self.series["second_order_work"]
        scale_e = np.nanmax(np.abs(me)) if np.any(np.isfinite(me)) else 1.0
        scale_w = np.nanmax(np.abs(w2)) if np.any(np.isfinite(w2)) else 1.0
        bad = (me <= 1e-9 * scale_e) | (w2 <= 1e-9 * scale_w)
        idx = np.nonzero(bad[1:])[0]
        return int(idx[0] + 1) if len(idx) else None

    def moduli(self, step: int = 0):
        """Bulk, shear, Poisson... (:func:`jaxgran.moduli.moduli`) of the tangent ``C`` at a
        tangent step (periodic cells)."""
        if step not in self.C:
            raise OptionError(f"no tangent at step {step}: the tangent steps are {sorted(self.C)}")
        return moduli(self.C[step])

    def peak_sensitivity(self, i: int = 0, j: int = 1) -> tuple[int, dict]:
        """The step of the peak ``|sigma_ij|`` and the derivatives of ``sigma_ij`` there
        (the derivative of the peak stress, where the peak is a smooth maximum or a
        plateau), ``{parameter: value}``."""
        k = int(np.argmax(np.abs(self.sigma[:, i, j])))
        return k, {p: float(ds[k, i, j]) for p, ds in self.dsigma.items()}

    def table(self) -> dict:
        """Flat columns (CSV): the series, E and sigma entries."""
        d = self.dim
        cols = {"step": np.arange(self.steps)}
        cols.update(self.series)
        for i in range(d):
            for j in range(d):
                if self.E is not None:
                    cols[f"E_{i}{j}"] = self.E[:, i, j]
                cols[f"sigma_{i}{j}"] = self.sigma[:, i, j]
        for p, ds in self.dsigma.items():
            for i in range(d):
                for j in range(d):
                    cols[f"dsigma_{i}{j}_d{p}"] = ds[:, i, j]
        return cols

    def write_csv(self, path, *, overwrite: bool = False) -> None:
        cols = self.table()
        names = list(cols)
        with atomic_open(path, "w", overwrite=overwrite) as fh:
            fh.write(",".join(names) + "\n")
            for r in range(self.steps):
                fh.write(",".join(f"{float(cols[n][r]):.17g}" for n in names) + "\n")

    def summary(self) -> dict:
        s = self.series
        return {
            "dimension": self.dim,
            "periodic": self.periodic,
            "steps": self.steps - 1,
            "final_sigma": self.sigma[-1].tolist(),
            "peak_abs_sigma": float(np.max(np.abs(self.sigma))),
            "external_work": float(s["external_work"][-1]),
            "stored_energy": float(s["stored_energy"][-1]),
            "dissipation": float(s["dissipation"][-1]),
            "transition": float(s["transition"][-1]),
            "max_balance_error": float(np.nanmax(s["balance"][1:])) if self.steps > 1 else 0.0,
            "first_unstable": self.first_unstable,
            "final_sliding_fraction": float(s["sliding_fraction"][-1]),
            "final_open_fraction": float(s["open_fraction"][-1]),
            "C": {str(k): np.asarray(v).tolist() for k, v in self.C.items()},
        }

    def write_json(self, path, *, overwrite: bool = False) -> None:
        with atomic_open(path, "w", overwrite=overwrite) as fh:
            json.dump(self.summary(), fh, indent=1)


def _mandel_basis(d: int) -> np.ndarray:
    """(d^2, nv) columns: the symmetric unit strains (orthonormal, Mandel) as E entries."""
    cols = []
    for i in range(d):
        for j in range(i, d):
            v = np.zeros((d, d))
            if i == j:
                v[i, i] = 1.0
            else:
                v[i, j] = v[j, i] = 1.0 / np.sqrt(2.0)
            cols.append(v.reshape(-1))
    return np.stack(cols, axis=1)


class Recorder:
    """Accumulates the outputs step by step (used by :func:`~.driver.load_path`)."""

    def __init__(self, system, law, tangent_steps):
        self.system, self.law = system, law
        self.tangent_steps = tangent_steps
        self.rows = {k: [] for k in _SERIES}
        self.E, self.sigma, self.T, self.M, self.fabric = [], [], [], [], []
        self.C, self.dsigma = {}, {}
        self.count = 0
        self.totals = np.zeros(4)  # W, -, D, kink
        self._F_old = None
        self._psi_old = 0.0
        self.status = None

    def _wants_tangent(self) -> bool:
        t = self.tangent_steps
        return t == "all" or (t is not None and t != "none" and self.count in tuple(t))

    def _stability(self, out, prescribed, linear):
        s = self.system
        frozen = np.zeros(s.size, bool)
        diag = np.abs(out["K"].diagonal())
        w = s.weights()[: s.N * s.k]
        ds = diag * w * w
        frozen[: s.N * s.k] = ds <= 1e-12 * ds.max(initial=1e-300)
        if s.periodic:
            free = np.ones(s.size, bool)
            free[s.N * s.k :] = True
            free[: s.N * s.k] = ~frozen[: s.N * s.k] & ~prescribed[: s.N * s.k]
            H = linear._factor(out, free)[4]
            d = s.d
            C = H.reshape(d, d, d, d).transpose(1, 0, 2, 3) / s.volume
            P = _mandel_basis(d)
            Hs = P.T @ (0.5 * (H + H.T)) @ P / s.volume
            return C, float(np.linalg.eigvalsh(Hs)[0])
        free = ~prescribed & ~frozen
        idx = np.nonzero(free)[0]
        if len(idx) > 3000 or len(idx) == 0:
            return None, float("nan")
        A = out["K"][idx][:, idx].toarray()
        return None, float(np.linalg.eigvalsh(0.5 * (A + A.T))[0])

    def record(self, x, out, state, prescribed, loads, prev, linear, sens, *,
               segment=-1, lam=0.0, iterations=0):  # fmt: skip
        s, law = self.system, self.law
        f, m = np.asarray(state.f), np.asarray(state.m)
        psi = float(np.sum(stored_energy(law, f, m, s.normals)))
        Fb = np.where(prescribed, out["F"], loads)
        if prev is None:
            W = D = K = w2 = 0.0
            bal = 0.0
        else:
            x_old = prev[0]
            # at the previous step loads and reactions equal the internal forces (to tol)
            Fb_old = self._F_old
            dx = x - x_old
            W = 0.5 * float((Fb_old + Fb) @ dx)
            D = float(np.sum(out["diss"]))
            K = float(np.sum(out["trans"]))
            w2 = float((Fb - Fb_old) @ dx)
            scale = max(abs(W), psi, self._psi_old, abs(D), 1e-300)
            bal = abs(W - (psi - self._psi_old) - D - K) / scale
        self.totals += [W, 0.0, D, K]
        self._F_old, self._psi_old = out["F"].copy(), psi
        status = out["status"]
        self.status = status
        closed = status != OPEN
        nclosed = int(closed.sum())
        n = np.asarray(s.normals)
        fab = np.einsum("ci,cj->ij", n[closed], n[closed]) / max(nclosed, 1)
        l = np.asarray(s.branch)
        sigma = l.T @ f / s.volume
        if isinstance(s.packing, Packing):
            sm = stress_measures(s.packing, f, m)
            self.T.append(np.asarray(sm.T))
            self.M.append(np.asarray(sm.M))
            self.E.append(None)
        else:
            self.M.append(l.T @ m / s.volume)
            self.E.append(x[s.N * s.k :].reshape(s.d, s.d).copy())
        C, me = (None, float("nan"))
        if self._wants_tangent():
            C, me = self._stability(out, prescribed, linear)
            if C is not None:
                self.C[self.count] = C
        E = self.E[-1]
        row = dict(
            segment=segment, lam=lam, iterations=iterations,
            volumetric_strain=float(np.trace(E)) if E is not None else float("nan"),
            sliding_fraction=float(np.sum(status == SLIP)) / max(nclosed, 1),
            open_fraction=float(np.sum(~closed)) / len(status),
            coordination=2.0 * nclosed / s.N,
            external_work=self.totals[0], stored_energy=psi, dissipation=self.totals[2],
            transition=self.totals[3], balance=bal, second_order_work=w2, min_eig=me,
        )  # fmt: skip
        for k, v in row.items():
            self.rows[k].append(v)
        self.sigma.append(sigma)
        self.fabric.append(fab)
        if sens is not None:
            for p, ds in sens.dsigma().items():
                self.dsigma.setdefault(p, []).append(ds)
        self.count += 1

    def result(self, *, final_state, x, pinned) -> PathResult:
        s = self.system
        periodic = s.periodic
        return PathResult(
            dim=s.d,
            periodic=periodic,
            series={k: np.asarray(v, dtype=float) for k, v in self.rows.items()},
            E=np.stack(self.E) if periodic else None,
            sigma=np.stack(self.sigma),
            T=None if periodic else np.stack(self.T),
            M=np.stack(self.M),
            fabric=np.stack(self.fabric),
            C=self.C,
            dsigma={p: np.stack(v) for p, v in self.dsigma.items()},
            final_state=final_state,
            x=x,
            pinned=pinned,
            status=self.status,
        )
