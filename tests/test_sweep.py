"""jaxgran.sweep: vmapped sweeps equal Python loops, the moduli, batches of packings,
sharding over two (forced host) devices in a subprocess, and the ``sweep`` command."""

import argparse
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import numpy as np
import pytest

from jaxgran import LinearContactLaw
from jaxgran.calibrate import ConstitutiveModel, DiscreteModel
from jaxgran.cli.sweep import add_command as add_sweep_command
from jaxgran.cli.sweep import parse_range
from jaxgran.errors import LoadError, OptionError, OutputExistsError, PackingError
from jaxgran.packings import random_disks
from jaxgran.sweep import (
    law_grid,
    law_samples,
    moduli_from_C,
    stack_packings,
    sweep_constitutive,
    sweep_discrete,
    sweep_moduli,
    sweep_packings,
)

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def packing():
    return random_disks(40, 0.5, target_coordination=4.8, seed=3).packing


def test_law_grid_and_ranges():
    g = law_grid(kn=700.0, ks_over_kn=[0.1, 0.5], G=[0.0, 10.0, 35.0])
    assert g.shape == (2, 3) and len(g) == 6 and list(g.axes) == ["ks_over_kn", "G"]
    assert np.allclose(np.asarray(g.law.ks), [70, 70, 70, 350, 350, 350])
    assert np.allclose(np.asarray(g.law.Gt), [0, 10, 35] * 2)
    assert np.allclose(g.points["ks_over_kn"], [0.1] * 3 + [0.5] * 3)
    s = law_samples(kn=[1.0, 2.0, 3.0], ks=0.5, G=[1.0, 2.0, 3.0])
    assert s.shape == (3,) and np.allclose(np.asarray(s.law.ks), 0.5)
    assert np.allclose(parse_range("0.05:1:20"), np.linspace(0.05, 1, 20))
    assert np.allclose(parse_range("log:1:100:3"), [1, 10, 100])
    assert np.allclose(parse_range("0,10,100"), [0, 10, 100])
    with pytest.raises(OptionError, match="cannot read"):
        parse_range("1:2")
    with pytest.raises(OptionError, match="not both"):
        law_grid(ks=1.0, ks_over_kn=0.5)
    with pytest.raises(LoadError, match="need"):
        law_samples(kn=[1.0, 2.0], ks=[1.0, 2.0, 3.0])


def test_moduli_of_an_isotropic_matrix():
    lam, mu = 3.0, 2.0
    A = np.zeros((4, 4))  # eps order xx, xy, yx, yy; sigma_ji = A eps
    for i, j, k, l in np.ndindex(2, 2, 2, 2):
        A[2 * j + i, 2 * k + l] = lam * (i == j) * (k == l) + mu * (
            (i == k) * (j == l) + (i == l) * (j == k)
        )
    C = np.eye(12)
    C[:4, :4] = A
    m = moduli_from_C(jax.numpy.asarray(C), 2)
    assert float(m["bulk"]) == pytest.approx(lam + mu)
    assert float(m["shear"]) == pytest.approx(mu)
    assert float(m["shear_xy"]) == pytest.approx(mu) and float(m["shear_pure"]) == pytest.approx(mu)
    assert float(m["poisson"]) == pytest.approx(lam / (lam + 2 * mu))
    assert float(m["relaxed_bulk"]) == pytest.approx(lam + mu)  # no coupling: nothing to relax


def test_vmapped_sweep_equals_a_python_loop(packing):
    g = law_grid(kn=700.0, ks_over_kn=np.linspace(0.05, 1.0, 5), G=[0.0, 35.0])
    C, stats = sweep_constitutive(packing, g, with_stats=True)
    assert C.shape == (10, 12, 12) and stats.sharded is False
    model = ConstitutiveModel(packing)
    f = jax.jit(model.__call__)
    for b in range(len(g)):
        law = LinearContactLaw(g.points["kn"][b], g.points["ks"][b], g.points["G"][b])
        ref = np.asarray(f(law))
        assert np.max(np.abs(C[b] - ref)) <= 1e-12 * np.max(np.abs(ref))
    from jaxgran import continuum

    ref = np.asarray(
        continuum.constitutive_matrix(packing, LinearContactLaw(700.0, 0.05 * 700.0, 35.0))
    )
    assert np.max(np.abs(C[1] - ref)) <= 1e-12 * np.max(np.abs(ref))
    # moduli: the A block holds no rotation spring, so they do not change with G
    m, stats = sweep_moduli(packing, g, chunk_size=3, with_stats=True)
    assert stats.chunks == 4
    assert np.allclose(m["C"], C, rtol=0, atol=1e-12 * np.abs(C).max())
    bulk = m["bulk"].reshape(5, 2)
    assert np.allclose(bulk[:, 0], bulk[:, 1], rtol=1e-12)
    shear = m["shear"].reshape(5, 2)[:, 0]
    assert np.all(np.diff(shear) > 0)  # stiffer tangential springs, stiffer in shear
    assert np.all(m["relaxed_bulk"] <= m["bulk"] * (1 + 1e-12))  # condensing can only soften
    single = moduli_from_C(jax.numpy.asarray(C[3]), 2)
    assert float(single["shear"]) == pytest.approx(m["shear"][3], rel=1e-12)


def test_discrete_sweep_equals_a_loop(packing):
    rng = np.random.default_rng(0)
    N = packing.num_particles
    f = rng.standard_normal((N, 2))
    f -= f.mean(axis=0)
    mo = 0.1 * rng.standard_normal((N, 1))
    g = law_samples(kn=[700.0, 900.0, 500.0], ks=[230.0, 100.0, 300.0], G=[35.0, 1.0, 80.0])
    u, w = sweep_discrete(packing, g, f, mo)
    assert u.shape == (3, N, 2) and w.shape == (3, N, 1)
    model = DiscreteModel(packing)
    solve = jax.jit(model.solve_motions)
    for b in range(3):
        law = LinearContactLaw(g.points["kn"][b], g.points["ks"][b], g.points["G"][b])
        ub, wb = (np.asarray(a) for a in solve(law, f, mo))
        assert np.max(np.abs(u[b] - ub)) <= 1e-12 * np.abs(ub).max()
        assert np.max(np.abs(w[b] - wb)) <= 1e-12 * np.abs(wb).max()


def test_sweep_over_packings(packing):
    law = LinearContactLaw(700.0, 230.0, 35.0)
    pks = [random_disks(20, 0.5, target_coordination=4.6, seed=s).packing for s in range(2)]
    pks.append(packing)
    with pytest.raises(PackingError, match="pad=True"):
        stack_packings(pks)
    batched, mask = stack_packings(pks, pad=True)
    assert mask.shape == (3, max(p.num_contacts for p in pks))
    assert mask.sum(axis=1).tolist() == [p.num_contacts for p in pks]
    r = sweep_packings(pks, law)
    for i, p in enumerate(pks):
        C = np.asarray(ConstitutiveModel(p)(law))
        assert np.max(np.abs(r["C"][i] - C)) <= 1e-12 * np.abs(C).max()
        assert r["bulk"][i] == pytest.approx(float(moduli_from_C(C, 2)["bulk"]), rel=1e-12)


SHARDED = textwrap.dedent(
    """
    import dataclasses, json, sys
    import jax
    jax.config.update("jax_enable_x64", True)
    import numpy as np
    from jaxgran.packings import random_disks
    from jaxgran.sweep import law_grid, sweep_constitutive, sweep_discrete, sweep_packings
    from jaxgran import LinearContactLaw
    p = random_disks(24, 0.5, target_coordination=4.6, seed=1).packing
    g = law_grid(kn=700.0, ks_over_kn=np.linspace(0.1, 1.0, 7), G=[0.0, 35.0])  # 14: pads to 14
    a, stats = sweep_constitutive(p, g, shard=True, chunk_size=5, with_stats=True)  # chunks of 6
    info = dataclasses.asdict(stats)
    b = sweep_constitutive(p, g, shard=False)
    f = np.zeros((p.num_particles, 2)); f[0] = [1.0, 0.0]; f[-1] = [-1.0, 0.0]
    ua, wa = sweep_discrete(p, g, f, shard=True)
    ub, wb = sweep_discrete(p, g, f, shard=False)
    pks = [random_disks(20, 0.5, target_coordination=4.6, seed=s).packing for s in range(3)]
    law = LinearContactLaw(700.0, 230.0, 35.0)
    pa = sweep_packings(pks, law, shard=True)["bulk"]
    pb = sweep_packings(pks, law, shard=False)["bulk"]
    print(json.dumps({
        "devices": jax.device_count(), "info": info,
        "C": float(np.abs(a - b).max() / np.abs(b).max()),
        "u": float(np.abs(ua - ub).max() / np.abs(ub).max()),
        "w": float(np.abs(wa - wb).max() / np.abs(wb).max()),
        "packings": float(np.abs(pa - pb).max() / np.abs(pb).max()),
    }))
    """
)


def test_sharded_equals_unsharded_on_two_host_devices():
    # keep the suite's XLA flags (jaxgran.runtime's, set by conftest) and add two host devices
    flags = os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform_device_count=2"
    env = dict(os.environ, XLA_FLAGS=flags.strip(), JAX_PLATFORMS="cpu")
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    out = subprocess.run(
        [sys.executable, "-c", SHARDED],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
        cwd=ROOT,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    res = json.loads(out.stdout.strip().splitlines()[-1])
    assert res["devices"] == 2
    info = res["info"]
    assert info["sharded"] and info["devices"] == 2 and info["output_devices"] == 2
    assert info["chunk"] == 6 and info["chunks"] == 3 and info["padded_to"] == 6
    for k in ("C", "u", "w", "packings"):
        assert res[k] <= 1e-12, (k, res[k])


def test_sweep_command(tmp_path, capsys):
    parser = argparse.ArgumentParser()
    add_sweep_command(parser.add_subparsers(dest="command"))
    out = tmp_path / "sw"
    argv = ["sweep", "--particles", "30", "--radius", "0.5", "--coordination", "4.6"]
    argv += ["--kn", "700", "--ks-over-kn", "0.1:1:4", "--G", "0,35", "--out", str(out), "--quiet"]
    args = parser.parse_args(argv)
    assert args.func(args) == 0
    lines = (out / "sweep.csv").read_text().splitlines()
    assert lines[0].startswith("kn,ks,ks_over_kn,G,bulk,shear")
    assert len(lines) == 1 + 8
    doc = json.loads((out / "sweep.json").read_text())
    assert doc["grid"]["shape"] == [4, 2] and len(doc["rows"]) == 8
    png = (out / "sweep.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    import matplotlib.image as mpimg

    img = mpimg.imread(out / "sweep.png")
    assert min(img.shape[:2]) > 100 and float(img[..., :3].std()) > 0.01  # a drawn figure
    table = np.array([[float(v) for v in ln.split(",")] for ln in lines[1:]])
    assert np.allclose(doc["rows"], table, rtol=1e-9)  # the CSV and the JSON agree
    assert np.allclose(table[:, 0], 700.0) and np.allclose(sorted(set(table[:, 3])), [0, 35])
    assert np.allclose(table[:, 2], table[:, 1] / table[:, 0], rtol=1e-9)  # ks/kn column
    with pytest.raises(OutputExistsError, match="--overwrite"):
        args.func(args)
    args = parser.parse_args(argv + ["--overwrite", "--no-plot"])
    assert args.func(args) == 0
    # the old plot is not left beside the new table
    assert sorted(p.name for p in out.iterdir()) == ["sweep.csv", "sweep.json"]
    capsys.readouterr()


def test_sweep_moduli_returns_the_swept_parameters(packing):
    from jaxgran.continuum import constitutive_matrix

    g = law_grid(kn=[500.0, 900.0], ks_over_kn=0.3, G=[0.0, 20.0])
    mod = sweep_moduli(packing, g)
    par = mod["parameters"]
    assert set(par) >= {"kn", "ks", "G", "ks_over_kn"}
    np.testing.assert_array_equal(par["kn"], [500.0, 500.0, 900.0, 900.0])
    np.testing.assert_array_equal(par["G"], [0.0, 20.0, 0.0, 20.0])
    np.testing.assert_allclose(par["ks"], 0.3 * par["kn"], rtol=1e-15)
    # each row's moduli are those of the law its parameters name (not a shuffled order)
    i = 3
    C = constitutive_matrix(packing, LinearContactLaw(par["kn"][i], par["ks"][i], par["G"][i]))
    one = moduli_from_C(C, 2)
    for k in ("bulk", "shear", "relaxed_bulk"):
        assert float(mod[k][i]) == pytest.approx(float(one[k]), rel=1e-10), k
    # a batched law (not a grid): its own constants, as float64 arrays
    law = LinearContactLaw(np.array([1e3, 2e3]), np.array([1e2, 3e2]), np.array([5.0, 7.0]))
    par = sweep_moduli(packing, law)["parameters"]
    assert sorted(par) == ["G", "kn", "ks"] and all(v.dtype == np.float64 for v in par.values())
    np.testing.assert_array_equal(par["ks"], [1e2, 3e2])
