"""Property-based robustness: random and malformed packings fed to the constructor,
solve_discrete and constitutive_matrix give a documented error or a correct answer --
never a crash inside JAX, never a NaN."""

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import jaxgran
from jaxgran.errors import JaxgranError

SETTINGS = settings(
    max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True
)


@st.composite
def raw_packings(draw):
    d = draw(st.sampled_from([2, 3]))
    n = draw(st.sampled_from([5, 7]))
    # positions from a drawn seed: spread-out packings (hypothesis' own shrinking would pile
    # every particle on the origin), plus drawn corruptions below
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    pos = rng.uniform(0.0, draw(st.floats(1.5, 4.0)), (n, d))
    radii = np.full(n, draw(st.floats(0.5, 1.2)))
    corrupt = draw(st.sampled_from(["none", "none", "nan", "radius", "contact", "selfcontact"]))
    contacts = None
    if corrupt == "nan":
        pos[draw(st.integers(0, n - 1)), 0] = np.nan
    elif corrupt == "radius":
        radii[draw(st.integers(0, n - 1))] = -draw(st.floats(0.0, 1.0))
    elif corrupt == "contact":
        contacts = np.array([[0, n + draw(st.integers(0, 5))]])
    elif corrupt == "selfcontact":
        contacts = np.array([[1, 1]])
    return pos, radii, contacts, draw(st.floats(0.0, 1.0))


def _finite(x):
    return np.all(np.isfinite(np.asarray(x)))


@SETTINGS
@given(raw_packings())
def test_random_packings_give_documented_errors_or_correct_answers(data):
    pos, radii, contacts, tol = data
    try:
        p = jaxgran.Packing.from_arrays(pos, radii, contacts, gap_tolerance=tol)
    except JaxgranError:
        return  # documented error (PackingError for NaN, radius, contacts, degenerate volume)
    assert _finite(p.volume) and float(p.volume) > 0
    law = jaxgran.LinearContactLaw(1000.0, 100.0, 10.0)
    rng = np.random.default_rng(0)
    forces = rng.normal(size=(p.num_particles, p.dim))
    try:
        sol = jaxgran.solve_discrete(p, law, forces=forces, warn_imbalance=False)
    except JaxgranError:
        pass  # rattlers, unsupported clusters: SingularSystemError naming the particles
    else:
        assert _finite(sol.u) and _finite(sol.omega) and _finite(sol.contact_forces)
        assert sol.residual < 1e-8
        assert abs(float(sol.energy_total) - float(sol.external_work)) <= 1e-8 * max(
            abs(float(sol.external_work)), 1e-300
        )
    if p.num_contacts:
        C = np.asarray(jaxgran.constitutive_matrix(p, law))
        assert _finite(C)
        np.testing.assert_allclose(C, C.T, atol=1e-9 * np.abs(C).max())
        assert np.linalg.eigvalsh(C).min() >= -1e-9 * np.abs(C).max()


@SETTINGS
@given(st.sampled_from(["kn", "ks", "G"]), st.sampled_from([np.nan, np.inf, -1.0]))
def test_bad_spring_constants_are_named(name, value):
    kw = {"kn": 1.0, "ks": 1.0, "G": 1.0, name: value}
    try:
        jaxgran.LinearContactLaw(**kw)
    except JaxgranError as exc:
        assert name in str(exc)
    else:
        raise AssertionError("bad constant accepted")
