"""Shared fixtures. Tests run with JAX's 64-bit mode on (the library's entry points enable it
locally anyway; this makes the helper arithmetic inside tests float64 too)."""

import os

os.environ.setdefault("MPLBACKEND", "Agg")

import jax  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

jax.config.update("jax_enable_x64", True)


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
