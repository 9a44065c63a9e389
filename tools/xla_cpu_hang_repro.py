"""Minimal reproducer of the XLA CPU hang that ``jaxgran.runtime`` works around.

Two independent batched Cholesky solves in one jitted function: with jaxlib 0.10.2 on a
2-core Linux x86-64 machine the result never arrives (the main thread waits in
``tsl::BlockUntilReady`` while XLA's pool threads sleep in ``WaitForWork``), usually within
the first few calls. With ``XLA_FLAGS=--xla_cpu_enable_concurrency_optimized_scheduler=false``
it ran to the end every time. Either batched Cholesky factorisations alone, or batch size
1 or 2, did not hang.

    python tools/xla_cpu_hang_repro.py            # JAX's defaults: hangs -> exit 1 after 15 s
    XLA_FLAGS=--xla_cpu_enable_concurrency_optimized_scheduler=false \\
        python tools/xla_cpu_hang_repro.py        # prints OK

Exit status 0: no hang in 300 calls; 1: a call did not return within 15 s (the thread stacks
are printed by faulthandler).
"""

import faulthandler
import os
import sys

import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)


def main(n: int = 117, batch: int = 5, calls: int = 300) -> int:
    A = np.random.default_rng(0).standard_normal((n, n))
    K = A @ A.T + n * np.eye(n)
    Ks = jnp.asarray(np.stack([K * (1 + 0.1 * i) for i in range(batch)]))
    b = jnp.ones(n)

    def solve(K):
        return jax.scipy.linalg.cho_solve(jax.scipy.linalg.cho_factor(K), b)

    fn = jax.jit(lambda s: jax.vmap(solve)(Ks * s) - jax.vmap(solve)(Ks / s))
    for i in range(calls):
        faulthandler.dump_traceback_later(15, exit=True)  # stacks, then exit status 1
        np.asarray(fn(1.0 + 0.01 * i))
        faulthandler.cancel_dump_traceback_later()
    print(
        f"OK: {calls} calls, XLA_FLAGS={os.environ.get('XLA_FLAGS', '')!r}, jax {jax.__version__}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
