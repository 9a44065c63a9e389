"""Process-level settings of the XLA CPU runtime, and the one jaxgran's own programs apply.

**The hang this avoids.** With jaxlib 0.10.2 on Linux x86-64 (seen on this project's 2-core
machines), a jitted function holding two independent *batched* Cholesky solves never
returns: the main thread waits for the result (``tsl::BlockUntilReady``) while every thread
of XLA's CPU pool sleeps in ``WaitForWork`` -- a lost wake-up inside XLA's concurrent
execution of independent operations, not in jaxgran. ``tools/xla_cpu_hang_repro.py`` is a
short reproducer in plain JAX (it hangs within a few calls). In jaxgran the pattern is a
vmapped dense :class:`jaxgran.calibrate.DiscreteModel` solve used twice in one jitted
function (central finite differences, for example); the CI run of the
project's first submission lost its 90 minutes to it in
``tests/test_calibrate.py::test_gradient_through_the_discrete_solve_equals_finite_differences``.

``XLA_FLAGS=--xla_cpu_enable_concurrency_optimized_scheduler=false`` (XLA's default
scheduler instead of the one that reorders independent operations to run them at once)
removed it: 5000 calls of the failing jaxgran function and 3 x 300 of the reproducer
without a hang, against a hang within 3 calls each time without it.
(``--xla_cpu_multi_thread_eigen=false``, the workaround other projects report for a
similar wedge, did *not* help here.)

XLA reads ``XLA_FLAGS`` once, when JAX first initialises a backend, so the flag has to be in
the environment before the process's first JAX computation. jaxgran does **not** change it
on import (the process and its settings are the user's). It is applied by:

- the ``jaxgran`` command line (its own process), unless ``XLA_FLAGS`` already names
  ``xla_cpu_enable_concurrency_optimized_scheduler`` or ``JAXGRAN_KEEP_XLA_FLAGS=1`` is set;
- the test suite (``tests/conftest.py``), and so the notebooks it executes;
- a user's script or notebook that calls :func:`configure_xla_cpu` before its first JAX
  computation, or exports the variable itself.

Where jaxgran is about to run such a program on an unconfigured CPU backend it says so once
(:func:`warn_if_unconfigured`, a :class:`RuntimeWarning` naming the remedy).
"""

from __future__ import annotations

import functools
import os
import warnings
from collections.abc import MutableMapping

from .errors import OptionError

__all__ = [
    "numba_available",
    "SCHEDULER_FLAG",
    "OPT_OUT_VARIABLE",
    "configure_xla_cpu",
    "xla_cpu_configured",
    "warn_if_unconfigured",
]

#: The XLA flag that turns off the CPU scheduler whose concurrent execution can hang.
SCHEDULER_FLAG = "--xla_cpu_enable_concurrency_optimized_scheduler=false"
_FLAG_NAME = "xla_cpu_enable_concurrency_optimized_scheduler"
#: Set to ``1`` to keep ``XLA_FLAGS`` as it is in jaxgran's own programs.
OPT_OUT_VARIABLE = "JAXGRAN_KEEP_XLA_FLAGS"

_warned = False


def _backends_initialized() -> bool:
    try:
        from jax._src import xla_bridge
    except ImportError:  # pragma: no cover - jax not importable: nothing initialised
        return False
    fn = getattr(xla_bridge, "backends_are_initialized", None)
    return bool(fn()) if fn is not None else False


def xla_cpu_configured(env: MutableMapping[str, str] | None = None) -> bool:
    """Whether ``env`` (default ``os.environ``) already decides the scheduler:
    ``XLA_FLAGS`` names ``xla_cpu_enable_concurrency_optimized_scheduler`` (either value)."""
    env = os.environ if env is None else env
    return _FLAG_NAME in env.get("XLA_FLAGS", "")


def _left_alone(env: MutableMapping[str, str]) -> bool:
    """The user decided: the flag is set either way, or :data:`OPT_OUT_VARIABLE` is 1."""
    return env.get(OPT_OUT_VARIABLE, "") == "1" or xla_cpu_configured(env)


def configure_xla_cpu(env: MutableMapping[str, str] | None = None, *, late: str = "warn") -> bool:
    """Append :data:`SCHEDULER_FLAG` to ``XLA_FLAGS`` in ``env`` (default ``os.environ``).

    Nothing is changed when ``XLA_FLAGS`` already names the flag or
    :data:`OPT_OUT_VARIABLE` is ``1``. Call it before the first JAX computation of the
    process; called later on ``os.environ`` it warns (``late="warn"``) or does nothing
    (``late="skip"``), since XLA has read its flags already.

    Returns:
        True when the flag was added.
    """
    if late not in ("warn", "skip"):
        raise OptionError(f"late must be 'warn' or 'skip', got {late!r}")
    target = os.environ if env is None else env
    if _left_alone(target):
        return False
    if env is None and _backends_initialized():
        if late == "skip":
            return False
        warnings.warn(
            "jaxgran.runtime.configure_xla_cpu() called after JAX initialised its backends: "
            "XLA has already read XLA_FLAGS, so the flag takes effect only in child processes",
            RuntimeWarning,
            stacklevel=2,
        )
    flags = target.get("XLA_FLAGS", "").strip()
    target["XLA_FLAGS"] = f"{flags} {SCHEDULER_FLAG}".strip()
    return True


def warn_if_unconfigured(where: str) -> bool:
    """Warn once per process when the CPU backend runs without :data:`SCHEDULER_FLAG`.

    Called by jaxgran where it builds a program of the kind that can hang (batched dense
    solves). Does nothing on GPU/TPU backends, when the flag (either value) is set, or with
    :data:`OPT_OUT_VARIABLE` ``=1``. Returns True when it warned."""
    global _warned
    if _warned or _left_alone(os.environ):
        return False
    import jax

    if jax.default_backend() != "cpu":
        return False
    _warned = True
    warnings.warn(
        f"{where}: on the CPU, jaxlib {jax.__version__} can hang for ever in a jitted "
        "function with several batched dense solves (see jaxgran.runtime). Set "
        f"XLA_FLAGS={SCHEDULER_FLAG} before starting Python, or call "
        "jaxgran.runtime.configure_xla_cpu() before the first JAX computation; "
        f"{OPT_OUT_VARIABLE}=1 silences this",
        RuntimeWarning,
        stacklevel=3,
    )
    return True


@functools.cache
def numba_available() -> bool:
    """Whether numba imports (the ``fast`` extra): the compiled kernels of the jammer
    (:mod:`jaxgran.packings.fire_kernels`) and of the AMG smoother
    (:mod:`jaxgran.discrete.amg_kernels`) run only then (an installed numba that fails to
    import, e.g. against another NumPy, counts as absent)."""
    try:
        import numba  # noqa: F401, PLC0415
    except ImportError:
        return False
    return True
