"""Singular and nearly singular discrete systems through every solver (issue 10, item 3).

Each singular problem must raise the same :class:`SingularSystemError` (same ``kind``) from
SuperLU, CHOLMOD, the matrix-free JAX CG, AMG-CG, ``solver="auto"`` (on the CPU and as it
chooses on an accelerator) and the differentiable JAX CG route (``solve_displacements``);
the nearly singular but regular ones must solve, to the same answer, on every route.
"""

import jax
import numpy as np
import pytest

import jaxgran
import jaxgran.discrete.solvers as solvers_mod
from jaxgran import LinearContactLaw
from jaxgran.discrete import solve_discrete, solve_displacements
from jaxgran.discrete.solve import MAX_GAIN, _gain, _probe_load, probe_tolerance
from jaxgran.errors import OptionError, SingularSystemError
from jaxgran.packing import Packing
from jaxgran.packings import hexagonal_disks, simple_cubic, square_disks

ROUTES = ["direct", "cholmod", "cg", "amg", "auto", "auto-accelerator", "jax-cg"]


def _hex():
    return hexagonal_disks(4, 4)


def _hex_loads():
    F = np.zeros((16, 2))
    F[0], F[3] = (1.0, 0.0), (-1.0, 0.0)  # the reproducer: equal and opposite
    return F


def _cubic():
    return simple_cubic(3, 3, 3)


def _cubic_loads():
    F = np.zeros((27, 3))
    F[0], F[18] = (1.0, 0.0, 0.0), (-1.0, 0.0, 0.0)  # along one x-line of particles
    return F


def _floppy_particle():
    """A 5 x 3 square lattice turned by 45 degrees whose middle particle 7 keeps only its
    two contacts along the row, with ks = 0 on them: it can slide across the row alone."""
    sq = square_disks(5, 3)
    c = np.cos(np.pi / 4)
    rot = np.array([[c, c], [-c, c]])
    pos = np.asarray(sq.positions) @ rot
    con = np.asarray(sq.contacts)
    across = np.isin(con, [6, 8]).any(axis=1) & (con == 7).any(axis=1)
    con = con[~across]
    ks = np.where((con == 7).any(axis=1), 0.0, 100.0)
    p = Packing.from_arrays(pos, 1.0, contacts=con)
    return p, LinearContactLaw(1000.0, ks, 100.0)


def _rattler():
    p = _hex()
    keep = ~(np.asarray(p.contacts) == 5).any(axis=1)
    return p.replace(
        contacts=p.contacts[keep], contact_points=p.contact_points[keep]
    ), LinearContactLaw(1000.0, 100.0, 10.0)


def _two_clusters():
    p = _hex()
    pos = np.asarray(p.positions).copy()
    pos[8:] += np.array([0.0, 40.0])  # rows 2, 3 far away: a second cluster, unsupported
    q = Packing.from_arrays(pos, 1.0, gap_tolerance=1e-9)
    return q, LinearContactLaw(1000.0, 100.0, 10.0)


def _case(name):
    """(packing, law, solve_discrete keywords, expected kind or None for a regular one)."""
    if name == "mechanism":
        return _hex(), LinearContactLaw(1000.0, 0.0, 100.0), {"forces": _hex_loads()}, "mechanism"
    if name == "no-rotation-stiffness":
        return _hex(), LinearContactLaw(1000.0, 0.0, 0.0), {"forces": _hex_loads()}, "mechanism"
    if name == "floppy-particle":
        p, law = _floppy_particle()
        return p, law, {"fixed": [0]}, "mechanism"
    if name == "rattler":
        p, law = _rattler()
        return p, law, {"forces": _hex_loads()}, "rattler"
    if name == "unsupported":
        p, law = _two_clusters()
        return p, law, {"forces": _hex_loads()}, "unsupported"
    if name == "mechanism-3d":  # central springs on a cubic lattice: shear is free
        return (
            _cubic(),
            LinearContactLaw(1000.0, 0.0, 10.0),
            {"forces": _cubic_loads()},
            "mechanism",
        )
    if name == "nearly-2d":  # ks / kn = 1e-6: ill conditioned, but regular
        return _hex(), LinearContactLaw(1000.0, 1e-3, 100.0), {"forces": _hex_loads()}, None
    if name == "nearly-3d":
        return _cubic(), LinearContactLaw(1000.0, 1e-2, 10.0), {"forces": _cubic_loads()}, None
    raise AssertionError(name)


def _solve(route, packing, law, kw, monkeypatch):
    """(q (N, k)) by one route; the JAX route gets the constraints solve_discrete uses."""
    if route == "jax-cg":
        from jaxgran.discrete.solve import _parse_constraints

        constrained, _ = _parse_constraints(packing, kw.get("fixed", "centroid"), None)
        d, N = packing.dim, packing.num_particles
        F = np.zeros((N, d)) if "forces" not in kw else kw["forces"]
        with jax.enable_x64(True):
            u, om = solve_displacements(
                packing, law, F, np.zeros((N, d * (d - 1) // 2)), constrained
            )
        return np.concatenate([np.asarray(u), np.asarray(om).reshape(N, -1)], axis=1)
    if route == "auto-accelerator":
        monkeypatch.setattr(solvers_mod, "on_accelerator", lambda: True)
        sol = solve_discrete(packing, law, solver="auto", warn_imbalance=False, **kw)
        assert sol.stats.solver == "cg"
        return sol.q
    return solve_discrete(packing, law, solver=route, warn_imbalance=False, **kw).q


SINGULAR = [
    "mechanism",
    "no-rotation-stiffness",
    "floppy-particle",
    "rattler",
    "unsupported",
    "mechanism-3d",
]


@pytest.mark.parametrize("name", SINGULAR)
def test_singular_systems_raise_the_same_error_on_every_route(name, monkeypatch):
    packing, law, kw, kind = _case(name)
    seen = {}
    for route in ROUTES:
        with pytest.raises(SingularSystemError) as info:
            _solve(route, packing, law, kw, monkeypatch)
        monkeypatch.undo()
        seen[route] = info.value.kind
        assert "np.int64" not in str(info.value), str(info.value)
        # every route names the particles involved
        assert 0 < len(info.value.particles) <= packing.num_particles, (route, str(info.value))
    assert set(seen.values()) == {kind}, seen


def test_singular_errors_name_the_particles():
    p, law, kw, _ = _case("floppy-particle")
    with pytest.raises(SingularSystemError, match=r"particle\(s\) \[7\] can move alone") as e:
        solve_discrete(p, law, solver="cg", **kw)
    assert e.value.particles == (7,)
    p, law, kw, _ = _case("rattler")
    with pytest.raises(SingularSystemError, match=r"particle\(s\) \[5\] have no contact"):
        solve_discrete(p, law, solver="amg", **kw)
    # a collective mechanism: the iterative solvers name the particles that move
    p, law, kw, _ = _case("mechanism")
    for route in ("cg", "amg"):
        with pytest.raises(SingularSystemError) as e:
            solve_discrete(p, law, solver=route, **kw)
        assert 0 < len(e.value.particles) < p.num_particles


@pytest.mark.parametrize("name", ["nearly-2d", "nearly-3d"])
def test_nearly_singular_but_regular_systems_solve_on_every_route(name, monkeypatch):
    packing, law, kw, _ = _case(name)
    ref = solve_discrete(packing, law, solver="direct", warn_imbalance=False, **kw)
    assert ref.residual < 1e-10
    q0 = ref.q
    for route in ROUTES[1:]:
        q = _solve(route, packing, law, kw, monkeypatch)
        monkeypatch.undo()
        err = np.abs(q - q0).max() / np.abs(q0).max()
        assert err < 1e-6, (route, err)


def test_probe_certifies_regular_and_flags_singular():
    # the probe's premise on a matrix with a known null vector v: the residual keeps P w
    rng = np.random.default_rng(1)
    n = 40
    Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
    lam = np.linspace(1.0, 10.0, n)
    lam[0] = 0.0
    K = (Q * lam) @ Q.T
    diag = np.diag(K).copy()
    free = np.ones(n, bool)
    w = _probe_load(diag, free)
    y = np.linalg.lstsq(K, w, rcond=None)[0]  # the best any solver can do
    rel = np.linalg.norm(w - K @ y) / np.linalg.norm(w)
    assert rel > 100 * probe_tolerance(n)  # so no solver can certify it
    lam[0] = 1e-3  # regular: solved to round-off, gain about 1 / lambda_min
    K = (Q * lam) @ Q.T
    y = np.linalg.solve(K, _probe_load(np.diag(K), free))
    assert 1.0 < _gain(y, _probe_load(np.diag(K), free), np.diag(K), free) < MAX_GAIN


def test_unknown_solver_is_an_option_error():
    p = _hex()
    law = LinearContactLaw(1000.0, 100.0, 10.0)
    with pytest.raises(OptionError, match="unknown solver 'bogus'"):
        solve_discrete(p, law, solver="bogus")
    with pytest.raises(OptionError):
        solve_discrete(p, law, solver=object())
    with pytest.raises(OptionError, match="method"):
        jaxgran.constitutive_matrix(p, law, method="bogus")


def test_differentiable_cg_breakdown_is_a_singular_system():
    # A = [[1, 1], [1, 1]] is singular and b = (1, -1) lies in its null space: the first
    # search direction has no stiffness (p.Ap = 0), with or without a preconditioner
    import jax.numpy as jnp

    from jaxgran.discrete import differentiable_cg

    A = jnp.array([[1.0, 1.0], [1.0, 1.0]]) * 1e-30  # any scale
    with jax.enable_x64(True):
        b = jnp.array([1.0, -1.0])
        for pre in (None, jnp.full(2, 1e30)):
            with pytest.raises(SingularSystemError, match="broke down"):
                differentiable_cg(lambda x: A @ x, b, preconditioner=pre)


def test_unknown_ordering_is_an_option_error():
    from jaxgran.discrete import stiffness_pattern

    with pytest.raises(OptionError, match="ordering"):
        stiffness_pattern(_hex(), ordering="bogus")


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"forces": {1.7: (1.0, 0.0)}}, "integer index, got 1.7"),
        ({"forces": {True: (1.0, 0.0)}}, "integer index"),
        ({"prescribed": {(1.5, 0): 0.0}}, "integer index, got 1.5"),
        ({"prescribed": {(1, "u_x"): "abc"}}, "must be a number, got 'abc'"),
        ({"prescribed": {(1, "spin"): 0.0}}, "use one of"),
    ],
)
def test_load_keys_and_values_are_checked(kw, match):
    from jaxgran.errors import LoadError

    with pytest.raises(LoadError, match=match):
        solve_discrete(_hex(), LinearContactLaw(1000.0, 100.0, 10.0), **kw)
    # integral spellings of an index still work
    F = {2.0: (1.0, 0.0), "3": (-1.0, 0.0), np.int64(4): (0.0, 0.0)}
    sol = solve_discrete(_hex(), LinearContactLaw(1000.0, 100.0, 10.0), forces=F)
    assert sol.external_forces[2, 0] == 1.0 and sol.external_forces[3, 0] == -1.0


def test_solve_operator_of_a_singular_matrix_is_a_singular_system():
    import scipy.sparse as sp

    from jaxgran.discrete import SparseOperator, solve_operator

    A = SparseOperator(sp.csc_matrix(np.array([[1.0, 1.0], [1.0, 1.0]])))
    with pytest.raises(SingularSystemError):
        solve_operator(A, np.array([1.0, 0.0]), solver="direct")


def test_the_floppy_check_determinants_equal_lapacks():
    # the rule of Sarrus of the floppy-particle check against LU, on unit-diagonal PSD
    # blocks down to rank 2 (the candidates below FLOPPY k^2 must be the same)
    from jaxgran.discrete.checks import FLOPPY, _det

    rng = np.random.default_rng(0)
    X = rng.standard_normal((400, 3, 3))
    c = rng.standard_normal((200, 2))
    X[:200, :, 2] = np.einsum("nij,nj->ni", X[:200, :, :2], c)  # rank 2
    A = X @ np.swapaxes(X, 1, 2)
    s = 1.0 / np.sqrt(np.einsum("nii->ni", A))
    A = A * s[:, :, None] * s[:, None, :]  # unit diagonal, eigenvalues in [0, 3]
    ref = np.linalg.det(A)
    assert np.abs(_det(A) - ref).max() <= 1e-14 * np.abs(ref).max()
    assert ((_det(A) <= 9 * FLOPPY) == (ref <= 9 * FLOPPY)).all()
    assert (_det(A[:200]) <= 9 * FLOPPY).all() and (_det(A[200:]) > 9 * FLOPPY).all()
    B = rng.standard_normal((5, 6, 6))  # other sizes: LAPACK itself
    assert np.array_equal(_det(B), np.linalg.det(B))
