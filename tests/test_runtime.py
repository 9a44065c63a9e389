"""jaxgran.runtime: the XLA flag that avoids jaxlib's CPU hang with concurrent batched solves.

The regression test runs the plain-JAX reproducer (tools/xla_cpu_hang_repro.py) in a child
process with the flag, as the test suite and the CLI set it: without the flag it hangs
within a few calls on this project's 2-core machines (exit status 1 from faulthandler)."""

import os
import subprocess
import sys
import warnings
from pathlib import Path

import jax.numpy as jnp
import pytest

from jaxgran import runtime
from jaxgran.io import save_packing
from jaxgran.packings import hexagonal_disks

ROOT = Path(__file__).resolve().parents[1]


def test_configure_appends_once_and_keeps_other_flags():
    env = {"XLA_FLAGS": "--xla_force_host_platform_device_count=2"}
    assert runtime.configure_xla_cpu(env) is True
    assert env["XLA_FLAGS"] == (
        "--xla_force_host_platform_device_count=2 "
        "--xla_cpu_enable_concurrency_optimized_scheduler=false"
    )
    assert runtime.configure_xla_cpu(env) is False  # already there: unchanged
    assert env["XLA_FLAGS"].count("concurrency_optimized") == 1
    empty: dict = {}
    assert runtime.configure_xla_cpu(empty) is True
    assert empty["XLA_FLAGS"] == runtime.SCHEDULER_FLAG


def test_user_choice_is_respected():
    mine = {"XLA_FLAGS": "--xla_cpu_enable_concurrency_optimized_scheduler=true"}
    assert runtime.configure_xla_cpu(mine) is False
    assert mine["XLA_FLAGS"].endswith("=true")
    opted_out = {runtime.OPT_OUT_VARIABLE: "1"}
    assert runtime.configure_xla_cpu(opted_out) is False
    assert "XLA_FLAGS" not in opted_out
    with pytest.raises(ValueError, match="late must be"):
        runtime.configure_xla_cpu({}, late="sometimes")


def test_late_configuration_warns_or_skips(monkeypatch):
    jnp.zeros(1).block_until_ready()  # the backend is up: XLA has read its flags
    monkeypatch.delenv("XLA_FLAGS", raising=False)
    monkeypatch.delenv(runtime.OPT_OUT_VARIABLE, raising=False)
    assert runtime.configure_xla_cpu(late="skip") is False
    assert "XLA_FLAGS" not in os.environ
    with pytest.warns(RuntimeWarning, match="only in child processes"):
        assert runtime.configure_xla_cpu() is True
    assert os.environ["XLA_FLAGS"] == runtime.SCHEDULER_FLAG


def test_warn_if_unconfigured_warns_once(monkeypatch):
    monkeypatch.setattr(runtime, "_warned", False)
    monkeypatch.delenv("XLA_FLAGS", raising=False)
    monkeypatch.delenv(runtime.OPT_OUT_VARIABLE, raising=False)
    with pytest.warns(RuntimeWarning, match="configure_xla_cpu") as rec:
        assert runtime.warn_if_unconfigured("here") is True
    assert str(rec[0].message).startswith("here: on the CPU")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert runtime.warn_if_unconfigured("here") is False  # once per process
        monkeypatch.setattr(runtime, "_warned", False)
        monkeypatch.setenv("XLA_FLAGS", runtime.SCHEDULER_FLAG)
        assert runtime.warn_if_unconfigured("here") is False  # configured: silent


def _child_env(**extra) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    env.update(extra)
    return env


def test_the_flag_stops_the_hang_of_the_reproducer():
    env = _child_env(XLA_FLAGS=runtime.SCHEDULER_FLAG, JAX_PLATFORMS="cpu")
    out = subprocess.run(
        [sys.executable, str(ROOT / "tools" / "xla_cpu_hang_repro.py")],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.startswith("OK: 300 calls")


def test_the_command_line_sets_the_flag_in_its_own_process(tmp_path):
    save_packing(hexagonal_disks(3, 2, 0.5), tmp_path / "hex.json")
    code = (
        "import os, sys; from jaxgran.cli import main; "
        f"rc = main(['info', {str(tmp_path / 'hex.json')!r}]); "
        "print('XLA_FLAGS=' + os.environ.get('XLA_FLAGS', '')); sys.exit(rc)"
    )
    for extra, expected in (
        ({}, runtime.SCHEDULER_FLAG),
        ({runtime.OPT_OUT_VARIABLE: "1"}, ""),
        ({"XLA_FLAGS": "--xla_cpu_enable_concurrency_optimized_scheduler=true"}, None),
    ):
        out = subprocess.run(
            [sys.executable, "-c", code],
            env=_child_env(JAX_PLATFORMS="cpu", **extra),
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert out.returncode == 0, out.stderr[-3000:]
        line = out.stdout.strip().splitlines()[-1]
        assert line == "XLA_FLAGS=" + (expected if expected is not None else extra["XLA_FLAGS"])


def test_the_entry_points_at_risk_warn_when_unconfigured(monkeypatch):
    from jaxgran import sweep
    from jaxgran.calibrate import DiscreteModel

    monkeypatch.delenv("XLA_FLAGS", raising=False)
    monkeypatch.delenv(runtime.OPT_OUT_VARIABLE, raising=False)
    monkeypatch.setattr(runtime, "_warned", False)
    packing = hexagonal_disks(3, 2, 0.5)
    with pytest.warns(RuntimeWarning, match=r"DiscreteModel\(solver='dense'\)"):
        DiscreteModel(packing, solver="dense")
    monkeypatch.setattr(runtime, "_warned", False)
    with pytest.warns(RuntimeWarning, match="jaxgran.sweep"):
        out = sweep.batched_map(lambda x: 2.0 * x, jnp.arange(3.0))
    assert out.tolist() == [0.0, 2.0, 4.0]
    monkeypatch.setattr(runtime, "_warned", False)
    monkeypatch.setenv(runtime.OPT_OUT_VARIABLE, "1")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        DiscreteModel(packing, solver="dense")  # opted out: silent
