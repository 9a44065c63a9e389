"""Shared fixtures and process set-up for the test suite.

- XLA's CPU intra-op pool runs single-threaded (``jaxgran.runtime``): jaxlib 0.10.2 now and
  then never returns from a vmapped, differentiated linear solve on 2 cores, and the flag has
  to be in the environment before JAX's first computation. Child processes (the notebook
  kernels, the CLI and sharding subprocesses) inherit it.
- CI runs with no standard input; IPython (the notebook tests) needs ``sys.__stdin__``, so a
  closed fd 0 is given ``/dev/null``.
- Tests run with JAX's 64-bit mode on (the library's entry points enable it locally anyway;
  this makes the helper arithmetic inside tests float64 too). Because that would hide a
  float32 computation, ``test_float64.py`` checks the public face in a subprocess with x64
  off (``float64_checks.py``).
"""

import os
import sys

os.environ.setdefault("MPLBACKEND", "Agg")

from jaxgran.runtime import configure_xla_cpu  # noqa: E402  (initialises no backend)

configure_xla_cpu()

if sys.__stdin__ is None:  # fd 0 closed (CI): give the process and its children /dev/null
    fd = os.open(os.devnull, os.O_RDONLY)
    if fd != 0:
        os.dup2(fd, 0)
        os.close(fd)
    sys.__stdin__ = open(0, closefd=False)  # noqa: SIM115 - lives as long as the process

import jax  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

jax.config.update("jax_enable_x64", True)


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
